//! What the Python bridge plugins share (`plugins/python-bridge`: the local reconstructor,
//! `plugins/python-retriever`, `plugins/python-pair-scorer`, `plugins/python-tracker`): the embedded interpreter set up for the
//! configured environment, the in-repo adapter package `gluemap_adapters` (python/adapters) on
//! its path, and Python exceptions as text with their traceback.
//!
//! A bridge's options (`[local.options]`, `[retrieval.options]`) name the `adapter` and may set
//! `python_path` (folders put first on `sys.path`, relative to the config file) and
//! `python_executable` (an interpreter whose `sys.path` is appended, and which subprocesses
//! started from Python run: `sys.executable`); the host adds `base_dir`. Every other key is the
//! adapter's.

use std::path::{Path, PathBuf};

use pyo3::prelude::*;

/// The keys the bridges read themselves; the rest goes to the adapter.
pub const BRIDGE_KEYS: &[&str] = &["adapter", "python_path", "python_executable"];

/// A Python exception as text: its type and message first, then the traceback.
pub fn describe(py: Python<'_>, err: &PyErr) -> String {
    let tb = err.traceback(py).and_then(|tb| tb.format().ok()).unwrap_or_default();
    let kind = err.get_type(py).name().map(|n| n.to_string()).unwrap_or_else(|_| "Exception".into());
    format!("{kind}: {}\n{tb}", err.value(py))
}

/// The in-repo adapter package, for a bridge used from its build tree.
pub fn default_adapters_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join("..").join("python").join("adapters")
}

/// `sys.path` of another interpreter (a venv's), so its installed packages import here.
fn sys_path_of(executable: &Path) -> Result<Vec<String>, String> {
    let out = std::process::Command::new(executable)
        .args(["-c", "import json, sys; print(json.dumps(sys.path))"])
        .output()
        .map_err(|e| format!("python_executable {}: {e}", executable.display()))?;
    if !out.status.success() {
        return Err(format!(
            "python_executable {}: exited with {}: {}",
            executable.display(),
            out.status,
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    serde_json::from_slice(&out.stdout).map_err(|e| format!("python_executable {}: {e}", executable.display()))
}

fn strings(config: &toml::Table, key: &str) -> Result<Vec<String>, String> {
    match config.get(key) {
        None => Ok(Vec::new()),
        Some(toml::Value::String(s)) => Ok(vec![s.clone()]),
        Some(toml::Value::Array(a)) => a
            .iter()
            .map(|v| v.as_str().map(str::to_owned).ok_or_else(|| format!("{key}: every entry must be a string")))
            .collect(),
        Some(v) => Err(format!("{key} = {v}: must be a string or a list of strings")),
    }
}

/// Makes libpython's symbols global. The host loads a plugin with `RTLD_LOCAL`, so the
/// interpreter it links is local to it, and the extension modules Python then loads (numpy's
/// `_multiarray_umath`, …) could not resolve `PyObject_*`. Re-opening the library that holds
/// `Py_IsInitialized` with `RTLD_GLOBAL` promotes the already-loaded copy.
fn promote_libpython() -> Result<(), String> {
    let mut info: libc::Dl_info = unsafe { std::mem::zeroed() };
    let symbol = pyo3::ffi::Py_IsInitialized as *const libc::c_void;
    if unsafe { libc::dladdr(symbol, &mut info) } == 0 || info.dli_fname.is_null() {
        return Err("cannot find the loaded libpython (dladdr failed)".into());
    }
    let handle = unsafe { libc::dlopen(info.dli_fname, libc::RTLD_NOW | libc::RTLD_GLOBAL) };
    if handle.is_null() {
        let path = unsafe { std::ffi::CStr::from_ptr(info.dli_fname) }.to_string_lossy().into_owned();
        return Err(format!("cannot re-open {path} with RTLD_GLOBAL"));
    }
    Ok(())
}

/// Starts (or joins) the embedded interpreter for a bridge's options, and builds the adapter:
/// `gluemap_adapters.<factory>(adapter, options)` (e.g. `create_local_reconstructor`). Returns
/// the adapter's name and object; errors carry the Python traceback.
pub fn create_adapter(config: &toml::Table, factory: &str, example: &str) -> Result<(String, Py<PyAny>), String> {
    let adapter = config
        .get("adapter")
        .and_then(|v| v.as_str())
        .ok_or_else(|| format!("adapter is missing: name a gluemap_adapters adapter (e.g. \"{example}\")"))?
        .to_string();
    // The host passes the config file's folder: relative paths are relative to it.
    let base = config.get("base_dir").and_then(|v| v.as_str()).map(PathBuf::from).unwrap_or_default();
    let resolve = |p: &str| if Path::new(p).is_absolute() { PathBuf::from(p) } else { base.join(p) };
    let mut front: Vec<String> =
        strings(config, "python_path")?.iter().map(|p| resolve(p).to_string_lossy().into_owned()).collect();
    front.push(default_adapters_dir().to_string_lossy().into_owned());
    let executable = config.get("python_executable").and_then(|v| v.as_str()).map(resolve);
    let back = match &executable {
        Some(exe) => sys_path_of(exe)?,
        None => Vec::new(),
    };
    let mut options = config.clone();
    for k in BRIDGE_KEYS {
        options.remove(*k);
    }
    let options_json = serde_json::to_string(&options).map_err(|e| e.to_string())?;
    promote_libpython()?;
    Python::initialize();
    Python::attach(|py| -> PyResult<Py<PyAny>> {
        let sys = py.import("sys")?;
        // Embedded, `sys.executable` is the host program: subprocesses Python starts (Ray's
        // workers, multiprocessing) must run the configured environment's interpreter.
        if let Some(exe) = &executable {
            let exe = exe.to_string_lossy().into_owned();
            sys.setattr("executable", &exe)?;
            sys.setattr("_base_executable", &exe)?;
        }
        let sys_path = sys.getattr("path")?;
        let present: Vec<String> = sys_path.extract()?;
        for p in front.iter().rev().filter(|p| !present.contains(p)) {
            sys_path.call_method1("insert", (0, p))?;
        }
        let present: Vec<String> = sys_path.extract()?;
        for p in back.iter().filter(|p| !present.contains(p)) {
            sys_path.call_method1("append", (p,))?;
        }
        let options = py.import("json")?.call_method1("loads", (options_json,))?;
        let module = py.import("gluemap_adapters")?;
        Ok(module.call_method1(factory, (adapter.as_str(), options))?.unbind())
    })
    .map(|obj| (adapter.clone(), obj))
    .map_err(|e| Python::attach(|py| format!("python adapter {adapter}: {}", describe(py, &e))))
}

/// An adapter object of `gluemap_adapters` held by a bridge plugin; its `close()` (when it has
/// one: the Ray executor stops its actors) runs when the plugin is destroyed.
pub struct Adapter {
    pub object: Py<PyAny>,
    pub name: String,
}

impl Adapter {
    /// [`create_adapter`], with a missing `adapter` key reported under `[<section>.options]`.
    pub fn create(config: &toml::Table, factory: &str, example: &str, section: &str) -> Result<Self, String> {
        let (name, object) = create_adapter(config, factory, example).map_err(|e| {
            if e.starts_with("adapter is missing") {
                format!("[{section}.options] {e}")
            } else {
                e
            }
        })?;
        Ok(Self { object, name })
    }
}

impl Drop for Adapter {
    fn drop(&mut self) {
        Python::attach(|py| {
            let adapter = self.object.bind(py);
            if adapter.hasattr("close").unwrap_or(false) {
                if let Err(e) = adapter.call_method0("close") {
                    eprintln!("python adapter {}: close() failed: {}", self.name, describe(py, &e));
                }
            }
        });
    }
}

/// The run's image folder the host adds to retriever and pair-scorer options (`images_dir`).
pub fn images_dir(config: &toml::Table) -> PathBuf {
    config.get("images_dir").and_then(|v| v.as_str()).unwrap_or_default().into()
}

/// A star's images as the adapters take them: one dict per image (`image_id`, `camera_id`,
/// `name`, `path`, `width`, `height`, `prior_focal_length` or None), the centre first.
pub fn star_image_dicts<'py>(
    py: Python<'py>,
    images: &[gluemap_core::plugin::abi::StarImage<'_>],
) -> PyResult<Bound<'py, pyo3::types::PyList>> {
    let list = pyo3::types::PyList::empty(py);
    for im in images {
        let d = pyo3::types::PyDict::new(py);
        d.set_item("image_id", im.image_id)?;
        d.set_item("camera_id", im.camera_id)?;
        d.set_item("name", im.name)?;
        d.set_item("path", im.path)?;
        d.set_item("width", im.width)?;
        d.set_item("height", im.height)?;
        d.set_item("prior_focal_length", im.prior_focal_length)?;
        list.append(d)?;
    }
    Ok(list)
}
