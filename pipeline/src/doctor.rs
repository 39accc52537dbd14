//! `gluemap doctor`: what can run here, and why not. Every plugin of every slot (built in, or
//! loaded from a `.so`), the Python bridge (`libgluemap_python_bridge.so`: found, and which
//! Python it embeds), and for each Python adapter (`gluemap_adapters`) whether it is usable in
//! the configured environment now: package missing, weights missing, no CUDA, versions. The
//! adapters' side runs in that environment as `python -m gluemap_adapters.doctor --json`
//! (python/adapters/gluemap_adapters/doctor.py); nothing is imported into this process.

use std::path::{Path, PathBuf};
use std::process::Command;

use gluemap_core::pipeline::config::PipelineConfig;
use gluemap_core::plugin::PluginRegistry;
use serde::Serialize;

/// The bridge's file name (plugins/python-bridge, a cdylib).
pub const BRIDGE_FILE: &str = "libgluemap_python_bridge.so";

/// One plugin of one slot.
#[derive(Debug, Clone, Serialize)]
pub struct PluginCheck {
    pub slot: String,
    pub name: String,
    /// `"built-in"` or the `.so` it was loaded from.
    pub origin: String,
    pub description: String,
}

/// The Python bridge library.
#[derive(Debug, Clone, Serialize)]
pub struct BridgeCheck {
    /// Where it was found (a config's `[plugins] load`, else beside the `gluemap` executable).
    pub path: Option<PathBuf>,
    /// The libpython it links (e.g. `libpython3.11.so.1.0`): the interpreter it embeds.
    pub embeds: Option<String>,
    pub problem: Option<String>,
}

/// The Python environment the adapters would run in, and what they report.
#[derive(Debug, Clone, Serialize)]
pub struct PythonCheck {
    pub executable: PathBuf,
    /// Why this interpreter: `--python`, the config's `python_executable`, `$VIRTUAL_ENV`, PATH.
    pub chosen_by: String,
    /// `gluemap_adapters.doctor`'s report (`python_version`, `adapters`: one entry each with
    /// `usable`, `reasons`, `notes`, `facts`), or None with `problem` set.
    pub report: Option<serde_json::Value>,
    pub problem: Option<String>,
}

#[derive(Debug, Clone, Serialize)]
pub struct DoctorReport {
    pub plugins: Vec<PluginCheck>,
    pub bridge: BridgeCheck,
    pub python: PythonCheck,
}

/// What the doctor looks at: an optional config (its `[plugins] load`, and its `[local]` Python
/// backend's options), and an interpreter named on the command line.
#[derive(Debug, Default)]
pub struct DoctorInputs<'a> {
    pub config: Option<&'a PipelineConfig>,
    pub registry: Option<&'a PluginRegistry>,
    pub python: Option<PathBuf>,
}

/// The in-repo adapter package, for a binary used from its build tree.
pub fn default_adapters_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join("python").join("adapters")
}

/// The options table of every slot the config fills with a Python bridge (`"python"`), with
/// its section: local reconstructor, tracker, retriever, pair scorer.
fn python_slot_options(cfg: &PipelineConfig) -> Vec<(&'static str, &toml::Table)> {
    [
        (cfg.local.backend == "python", "[local.options]", &cfg.local.options),
        (cfg.local.tracker == "python", "[local.tracker_options]", &cfg.local.tracker_options),
        (cfg.retrieval.retriever == "python", "[retrieval.options]", &cfg.retrieval.options),
        (cfg.pair_scoring.scorer == "python", "[pair_scoring.options]", &cfg.pair_scoring.options),
    ]
    .into_iter()
    .filter(|(used, _, _)| *used)
    .map(|(_, section, options)| (section, options))
    .collect()
}

fn resolve(base: &Path, p: &str) -> PathBuf {
    if Path::new(p).is_absolute() {
        PathBuf::from(p)
    } else {
        base.join(p)
    }
}

/// The interpreter: `--python`, else the config's `python_executable` (`[local.options]`, then
/// `[local.tracker_options]`, `[retrieval.options]`, `[pair_scoring.options]`), else `$VIRTUAL_ENV`'s,
/// else `python3` on PATH.
fn choose_python(inputs: &DoctorInputs<'_>) -> (PathBuf, String) {
    if let Some(p) = &inputs.python {
        return (p.clone(), "--python".into());
    }
    if let Some(cfg) = inputs.config {
        for (section, opts) in python_slot_options(cfg) {
            if let Some(exe) = opts.get("python_executable").and_then(|v| v.as_str()) {
                return (resolve(&cfg.base_dir, exe), format!("{section} python_executable"));
            }
        }
    }
    if let Some(venv) = std::env::var_os("VIRTUAL_ENV") {
        return (PathBuf::from(venv).join("bin").join("python"), "$VIRTUAL_ENV".into());
    }
    (PathBuf::from("python3"), "python3 on PATH".into())
}

/// `python -m gluemap_adapters.doctor --json` in that environment, with the config's adapter
/// options (so the weights it names are the ones checked).
fn probe_python(inputs: &DoctorInputs<'_>) -> PythonCheck {
    let (executable, chosen_by) = choose_python(inputs);
    let mut path: Vec<PathBuf> = Vec::new();
    let mut options = serde_json::Map::new();
    // The options of every Python slot the config uses.
    let slots = inputs.config.map_or_else(Vec::new, python_slot_options);
    for (_, opts) in slots {
        let Some(cfg) = inputs.config else { break };
        match opts.get("python_path") {
            Some(toml::Value::String(s)) => path.push(resolve(&cfg.base_dir, s)),
            Some(toml::Value::Array(a)) => {
                path.extend(a.iter().filter_map(|v| v.as_str()).map(|s| resolve(&cfg.base_dir, s)))
            }
            _ => {}
        }
        if let Some(adapter) = opts.get("adapter").and_then(|v| v.as_str()) {
            let mut own = opts.clone();
            for k in ["adapter", "python_path", "python_executable"] {
                own.remove(k);
            }
            own.insert("base_dir".into(), toml::Value::String(cfg.base_dir.to_string_lossy().into_owned()));
            if let Ok(v) = serde_json::to_value(&own) {
                options.insert(adapter.to_string(), v);
            }
        }
    }
    path.push(default_adapters_dir());
    if let Some(existing) = std::env::var_os("PYTHONPATH") {
        path.extend(std::env::split_paths(&existing));
    }
    let pythonpath = std::env::join_paths(&path).unwrap_or_default();
    let out = Command::new(&executable)
        .args(["-m", "gluemap_adapters.doctor", "--json", "--options"])
        .arg(serde_json::Value::Object(options).to_string())
        .env("PYTHONPATH", pythonpath)
        .output();
    let (report, problem) = match out {
        Err(e) => (None, Some(format!("cannot run {}: {e}", executable.display()))),
        Ok(o) if !o.status.success() => (
            None,
            Some(format!(
                "{} -m gluemap_adapters.doctor failed ({}): {}",
                executable.display(),
                o.status,
                String::from_utf8_lossy(&o.stderr).trim()
            )),
        ),
        Ok(o) => match serde_json::from_slice::<serde_json::Value>(&o.stdout) {
            Ok(v) => (Some(v), None),
            Err(e) => (None, Some(format!("gluemap_adapters.doctor printed no JSON report: {e}"))),
        },
    };
    PythonCheck { executable, chosen_by, report, problem }
}

/// The `libpythonX.Y.so…` name inside a library's bytes (its DT_NEEDED entry).
fn embedded_libpython(so: &Path) -> Option<String> {
    let bytes = std::fs::read(so).ok()?;
    let needle = b"libpython3.";
    let start = bytes.windows(needle.len()).position(|w| w == needle)?;
    let end = bytes[start..].iter().position(|&b| b == 0).map(|n| start + n)?;
    String::from_utf8(bytes[start..end].to_vec()).ok()
}

fn find_bridge(plugins: &[PluginCheck]) -> BridgeCheck {
    let loaded = plugins
        .iter()
        .find(|p| p.name == "python" && p.slot == "local-reconstructor" && p.origin != "built-in")
        .map(|p| PathBuf::from(&p.origin));
    let beside_exe = || {
        let exe = std::env::current_exe().ok()?;
        let dir = exe.parent()?;
        [dir.join(BRIDGE_FILE), dir.join("deps").join(BRIDGE_FILE)].into_iter().find(|p| p.exists())
    };
    match loaded.or_else(beside_exe) {
        Some(path) => BridgeCheck { embeds: embedded_libpython(&path), path: Some(path), problem: None },
        None => BridgeCheck {
            path: None,
            embeds: None,
            problem: Some(format!(
                "{BRIDGE_FILE} not found beside the gluemap executable: build it with `cargo build --release -p gluemap-python-bridge` and name it in [plugins] load"
            )),
        },
    }
}

/// Everything the doctor checks.
pub fn diagnose(inputs: &DoctorInputs<'_>) -> DoctorReport {
    let empty = PluginRegistry::new();
    let registry = inputs.registry.unwrap_or(&empty);
    let plugins: Vec<PluginCheck> = registry
        .list()
        .into_iter()
        .map(|p| PluginCheck {
            slot: p.kind.to_string(),
            name: p.name,
            origin: p.path.map_or_else(|| "built-in".to_string(), |p| p.display().to_string()),
            description: p.description,
        })
        .collect();
    let bridge = find_bridge(&plugins);
    let python = probe_python(inputs);
    DoctorReport { plugins, bridge, python }
}

impl DoctorReport {
    /// `(slot, adapter, usable, reasons)` of the Python adapters, empty when the probe failed.
    pub fn adapters(&self) -> Vec<(String, String, bool, Vec<String>)> {
        let Some(list) = self.python.report.as_ref().and_then(|r| r["adapters"].as_array()) else { return Vec::new() };
        list.iter()
            .map(|a| {
                let reasons = a["reasons"]
                    .as_array()
                    .map_or_else(Vec::new, |r| r.iter().filter_map(|x| x.as_str().map(str::to_owned)).collect());
                (
                    a["slot"].as_str().unwrap_or("?").to_string(),
                    a["adapter"].as_str().unwrap_or("?").to_string(),
                    a["usable"].as_bool().unwrap_or(false),
                    reasons,
                )
            })
            .collect()
    }

    /// The report in words, as `gluemap doctor` prints it.
    pub fn to_text(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let _ = writeln!(s, "plugins (every slot; built-ins always usable):");
        let mut slots: Vec<&str> = Vec::new();
        for p in &self.plugins {
            if !slots.contains(&p.slot.as_str()) {
                slots.push(&p.slot);
            }
        }
        for slot in slots {
            let names: Vec<String> = self
                .plugins
                .iter()
                .filter(|p| p.slot == slot)
                .map(|p| if p.origin == "built-in" { p.name.clone() } else { format!("{} ({})", p.name, p.origin) })
                .collect();
            let _ = writeln!(s, "  {slot:<20} {}", names.join(", "));
        }
        let _ = writeln!(s, "python bridge:");
        match (&self.bridge.path, &self.bridge.problem) {
            (Some(p), _) => {
                let embeds = self.bridge.embeds.as_deref().unwrap_or("an unknown libpython");
                let _ = writeln!(s, "  {} (embeds {embeds})", p.display());
            }
            (None, Some(problem)) => {
                let _ = writeln!(s, "  not usable: {problem}");
            }
            (None, None) => {}
        }
        let py = &self.python;
        let version = py.report.as_ref().and_then(|r| r["python_version"].as_str()).unwrap_or("?");
        let _ = writeln!(
            s,
            "python environment: {} (Python {version}; chosen by {})",
            py.executable.display(),
            py.chosen_by
        );
        if let (Some(embeds), Some(r)) = (&self.bridge.embeds, &py.report) {
            let v = r["python_version"].as_str().unwrap_or("");
            let minor: String = v.split('.').take(2).collect::<Vec<_>>().join(".");
            if !minor.is_empty() && !embeds.contains(&format!("libpython{minor}")) {
                let _ = writeln!(
                    s,
                    "  warning: the bridge embeds {embeds} but this environment is Python {v}: its compiled packages will not import"
                );
            }
        }
        if let Some(problem) = &py.problem {
            let _ = writeln!(s, "  not usable: {problem}");
        }
        if let Some(list) = py.report.as_ref().and_then(|r| r["adapters"].as_array()) {
            let _ = writeln!(
                s,
                "python adapters (`adapter = …` in [local.options], [local.tracker_options], [retrieval.options] or [pair_scoring.options]):"
            );
            for a in list {
                let name = a["adapter"].as_str().unwrap_or("?");
                let slot = a["slot"].as_str().unwrap_or("?");
                let usable = a["usable"].as_bool().unwrap_or(false);
                let _ = writeln!(s, "  {name:<20} {slot:<20} {}", if usable { "usable" } else { "NOT usable" });
                for (key, mark) in [("reasons", "-"), ("notes", "·")] {
                    for line in a[key].as_array().into_iter().flatten().filter_map(|x| x.as_str()) {
                        let _ = writeln!(s, "      {mark} {line}");
                    }
                }
                let facts = &a["facts"];
                let shown: Vec<String> = ["torch", "cuda", "upstream", "weights"]
                    .iter()
                    .filter_map(|k| facts.get(*k).filter(|v| !v.is_null()).map(|v| format!("{k} {v}")))
                    .collect();
                if !shown.is_empty() {
                    let _ = writeln!(s, "      · {}", shown.join(", "));
                }
            }
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn libpython_name_is_read_from_the_library_bytes() {
        let dir = tempfile::tempdir().unwrap();
        let so = dir.path().join("lib.so");
        std::fs::write(&so, b"\x7fELF\0junk\0libpython3.11.so.1.0\0more").unwrap();
        assert_eq!(embedded_libpython(&so).as_deref(), Some("libpython3.11.so.1.0"));
        std::fs::write(&so, b"\x7fELF\0nothing here\0").unwrap();
        assert_eq!(embedded_libpython(&so), None);
    }

    #[test]
    fn an_interpreter_that_cannot_run_is_reported_not_fatal() {
        let inputs = DoctorInputs { python: Some(PathBuf::from("/nonexistent/python")), ..Default::default() };
        let report = diagnose(&inputs);
        assert!(report.python.problem.as_deref().unwrap().contains("cannot run /nonexistent/python"));
        assert!(report.adapters().is_empty());
        assert!(report.plugins.iter().all(|p| p.origin == "built-in"));
        assert!(report.to_text().contains("not usable: cannot run /nonexistent/python"));
    }
}
