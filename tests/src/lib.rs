//! Shared helpers for the workspace-level integration tests.
//!
//! * [`shared_data_dir`] finds `../shared/data` (override: `GLUEMAP_DATA`).
//! * [`pycolmap_python`] finds a Python interpreter with pycolmap 4.2.1
//!   (override: `GLUEMAP_PYTHON`; default: `<repo>/.venv/bin/python`, which `.ci/run` creates).
//!   Tests that cross-check against pycolmap call [`require_pycolmap`]: outside CI a missing
//!   pycolmap skips the test with a loud message; under CI (`CI=true`) it fails the test, so a
//!   broken install can never turn the cross-checks into silent passes.

use std::path::{Path, PathBuf};
use std::process::Command;

/// The repository root (the workspace directory).
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("tests/ has a parent").to_path_buf()
}

/// `../shared/data` next to the repository, or `$GLUEMAP_DATA`.
pub fn shared_data_dir() -> PathBuf {
    if let Ok(p) = std::env::var("GLUEMAP_DATA") {
        return PathBuf::from(p);
    }
    repo_root().join("..").join("shared").join("data")
}

/// Scenes under the shared data dir that have a `gt/` model, sorted by name.
pub fn gt_scenes() -> Vec<(String, PathBuf)> {
    let mut out = Vec::new();
    if let Ok(rd) = std::fs::read_dir(shared_data_dir()) {
        for e in rd.flatten() {
            let gt = e.path().join("gt");
            if gt.join("cameras.txt").exists() || gt.join("cameras.bin").exists() {
                out.push((e.file_name().to_string_lossy().into_owned(), gt));
            }
        }
    }
    out.sort();
    out
}

/// True under CI (`CI=true` or `CI=1`): missing data or tools fail a test instead of skipping it.
pub fn under_ci() -> bool {
    std::env::var("CI").map(|v| v == "true" || v == "1").unwrap_or(false)
}

/// The GT scenes ([`gt_scenes`]); when there are none, a panic under CI, else a `SKIPPED` line
/// and an empty list — a test must not pass by looping over nothing.
pub fn require_gt_scenes(test: &str) -> Vec<(String, PathBuf)> {
    let scenes = gt_scenes();
    if scenes.is_empty() {
        let msg = format!("{test}: no GT scenes under {} (set GLUEMAP_DATA)", shared_data_dir().display());
        if under_ci() {
            panic!("{msg}; they are required under CI");
        }
        eprintln!("SKIPPED {msg}");
    }
    scenes
}

/// A Python interpreter that can `import pycolmap`, if there is one.
pub fn pycolmap_python() -> Option<PathBuf> {
    let candidates: Vec<PathBuf> = match std::env::var("GLUEMAP_PYTHON") {
        Ok(p) => vec![PathBuf::from(p)],
        Err(_) => vec![repo_root().join(".venv/bin/python")],
    };
    candidates.into_iter().find(|py| {
        Command::new(py).args(["-c", "import pycolmap, numpy"]).output().map(|o| o.status.success()).unwrap_or(false)
    })
}

/// The pycolmap interpreter, or None after printing why the test is skipped.
/// Panics under CI (`CI=true`), where pycolmap must be installed by `.ci/run`.
pub fn require_pycolmap(test: &str) -> Option<PathBuf> {
    match pycolmap_python() {
        Some(p) => Some(p),
        None => {
            if under_ci() {
                panic!("{test}: pycolmap is required under CI but no interpreter with it was found (GLUEMAP_PYTHON / .venv)");
            }
            eprintln!("SKIPPED {test}: no Python with pycolmap (run .ci/run once, or set GLUEMAP_PYTHON)");
            None
        }
    }
}

/// Runs a Python script file with arguments; panics with its stderr on failure.
pub fn run_python(python: &Path, script: &Path, args: &[&str]) -> String {
    let out = Command::new(python).arg(script).args(args).output().expect("failed to start python");
    if !out.status.success() {
        panic!(
            "python {} {:?} failed:\nstdout:\n{}\nstderr:\n{}",
            script.display(),
            args,
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Path of a committed helper script under `tests/python/`.
pub fn python_script(name: &str) -> PathBuf {
    repo_root().join("tests").join("python").join(name)
}

/// The `gluemap` binary of the profile the calling test was built with
/// (`target/<profile>/gluemap`), built once per test process with
/// `cargo build --workspace --bin gluemap`: `cargo test -p gluemap-tests` alone does not build
/// another package's binary. `--workspace` resolves features as `cargo test --workspace` does
/// (checked with `--unit-graph`), so after that command (CI) this is a no-op; `-p gluemap-cli`
/// resolved them for the CLI alone and rebuilt the whole stack into the same binary path.
pub fn gluemap_binary() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test>-… → target/<profile>/gluemap
    let profile_dir = exe.parent().and_then(Path::parent).expect("target/<profile>").to_path_buf();
    let bin = profile_dir.join(format!("gluemap{}", std::env::consts::EXE_SUFFIX));
    static BUILD: std::sync::Once = std::sync::Once::new();
    BUILD.call_once(|| {
        let profile = profile_dir.file_name().and_then(|s| s.to_str()).unwrap_or("debug").to_string();
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let mut cmd = Command::new(cargo);
        cmd.current_dir(repo_root()).args(["build", "-q", "--workspace", "--bin", "gluemap"]);
        if profile != "debug" {
            cmd.args(["--profile", &profile]);
        }
        assert!(cmd.status().expect("cargo build gluemap-cli").success(), "building the gluemap binary failed");
    });
    assert!(bin.exists(), "{} missing", bin.display());
    bin
}

/// Runs the `gluemap` binary with `args`, echoing its exit code and stderr into the test log.
pub fn run_gluemap(args: &[&str]) -> std::process::Output {
    let out = Command::new(gluemap_binary()).args(args).output().expect("run gluemap");
    eprintln!("gluemap {args:?} → {:?}\n{}", out.status.code(), String::from_utf8_lossy(&out.stderr));
    out
}

/// Every file under `dir` (relative path → bytes), sorted: two output folders compare equal
/// exactly when they hold the same files with the same bytes.
pub fn tree_bytes(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push((p.strip_prefix(dir).unwrap().display().to_string(), std::fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

/// The cached stars of a pipeline output (`<out>/cache/local/stars/*.json`), by file name.
pub fn cached_stars(out: &Path) -> Vec<serde_json::Value> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(out.join("cache/local/stars"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "json"))
        .collect();
    files.sort();
    files.iter().map(|p| serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap()).collect()
}
