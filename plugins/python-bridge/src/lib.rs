//! `python`: the Python bridge, a local-reconstructor plugin (C ABI v3, kind 5) that embeds a
//! Python interpreter and hands each star to an adapter of the in-repo package
//! `gluemap_adapters` (python/adapters): the feedforward backends (π³ today) and their
//! stand-ins. Built as a `cdylib` and loaded only when a config names it, so the
//! `gluemap` binary itself never links libpython:
//!
//! ```toml
//! [plugins]
//! load = ["target/release/libgluemap_python_bridge.so"]
//! [local]
//! backend = "python"
//! [local.options]
//! adapter = "standin-gt"            # gluemap_adapters.ADAPTERS
//! python_path = ["python/adapters"] # prepended to sys.path (relative to the config file)
//! python_executable = ".venv/bin/python"  # optional: that environment's sys.path is added
//! # … every other key goes to the adapter as its options dict
//! ```
//!
//! The adapter's `reconstruct_star(images)` gets one dict per image (`image_id`, `camera_id`,
//! `name`, `path`, `width`, `height`, `prior_focal_length` or None; the centre first) and returns
//! one dict per member: `image_id`, `rotation_wxyz` (4), `translation` (3) of `cam_from_star`,
//! `focal_length` (pixels of the original image), `overlap`, optionally
//! `triangulation_angle_deg`, and `depth` / `confidence` (H × W float32, C-contiguous numpy
//! arrays, passed to the host without a copy; others are converted once). A Python exception
//! becomes the star's error with its traceback; nothing unwinds into the host.

use std::path::{Path, PathBuf};
use std::time::Instant;

use gluemap_core::plugin::abi::{LocalReconstructorPlugin, MemberDepth, PluginState, StarImage, StarMemberOutput};
use numpy::{PyArray2, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

/// The Python backend: an adapter object of `gluemap_adapters`.
pub struct PythonBackend {
    adapter: Py<PyAny>,
    name: String,
}

/// A Python exception as text: its type and message first, then the traceback.
fn describe(py: Python<'_>, err: &PyErr) -> String {
    let tb = err.traceback(py).and_then(|tb| tb.format().ok()).unwrap_or_default();
    let kind = err.get_type(py).name().map(|n| n.to_string()).unwrap_or_else(|_| "Exception".into());
    format!("{kind}: {}\n{tb}", err.value(py))
}

/// The in-repo adapter package, for a bridge used from its build tree.
fn default_adapters_dir() -> PathBuf {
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

/// Makes libpython's symbols global. The host loads this plugin with `RTLD_LOCAL`, so the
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

impl PluginState for PythonBackend {
    fn create(config: &toml::Table) -> Result<Self, String> {
        let adapter = config
            .get("adapter")
            .and_then(|v| v.as_str())
            .ok_or("[local.options] adapter is missing: name a gluemap_adapters adapter (e.g. \"standin-gt\")")?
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
        for k in ["adapter", "python_path", "python_executable"] {
            options.remove(k);
        }
        let options_json = serde_json::to_string(&options).map_err(|e| e.to_string())?;
        promote_libpython()?;
        Python::initialize();
        Python::attach(|py| -> PyResult<Self> {
            let sys = py.import("sys")?;
            // Embedded, `sys.executable` is the host program: subprocesses Python starts (Ray's
            // workers, multiprocessing) must run the configured environment's interpreter.
            if let Some(exe) = &executable {
                let exe = exe.to_string_lossy().into_owned();
                sys.setattr("executable", &exe)?;
                sys.setattr("_base_executable", &exe)?;
            }
            let sys_path = sys.getattr("path")?;
            for p in front.iter().rev() {
                sys_path.call_method1("insert", (0, p))?;
            }
            let present: Vec<String> = sys_path.extract()?;
            for p in back.iter().filter(|p| !present.contains(p)) {
                sys_path.call_method1("append", (p,))?;
            }
            let options = py.import("json")?.call_method1("loads", (options_json,))?;
            let module = py.import("gluemap_adapters")?;
            let obj = module.call_method1("create_local_reconstructor", (adapter.as_str(), options))?;
            Ok(Self { adapter: obj.unbind(), name: adapter.clone() })
        })
        .map_err(|e| Python::attach(|py| format!("python adapter {adapter}: {}", describe(py, &e))))
    }
}

/// The adapter's `close()`, when it has one (the Ray executor stops its actors and the Ray
/// instance it started), when gluemap destroys the backend.
impl Drop for PythonBackend {
    fn drop(&mut self) {
        Python::attach(|py| {
            let adapter = self.adapter.bind(py);
            if adapter.hasattr("close").unwrap_or(false) {
                if let Err(e) = adapter.call_method0("close") {
                    eprintln!("python adapter {}: close() failed: {}", self.name, describe(py, &e));
                }
            }
        });
    }
}

/// A numpy float32 array kept alive while the host reads it (no copy).
struct NumpyF32 {
    _array: Py<PyArray2<f32>>,
    data: *const f32,
    len: usize,
}

// The array is immutable to us and kept alive by `_array`; the pointer is only read.
unsafe impl Send for NumpyF32 {}

impl AsRef<[f32]> for NumpyF32 {
    fn as_ref(&self) -> &[f32] {
        unsafe { std::slice::from_raw_parts(self.data, self.len) }
    }
}

/// A C-contiguous float32 view of `obj` (converted by numpy only when it is not one already).
fn f32_array<'py>(py: Python<'py>, obj: &Bound<'py, PyAny>, what: &str) -> PyResult<(NumpyF32, u32, u32)> {
    let np = py.import("numpy")?;
    let arr = np.call_method1("ascontiguousarray", (obj, "float32"))?;
    let arr = arr
        .cast_into::<PyArray2<f32>>()
        .map_err(|_| pyo3::exceptions::PyValueError::new_err(format!("{what} must be a 2-D (H, W) array")))?;
    let shape = arr.shape().to_vec();
    let ro = arr.readonly();
    let slice = ro.as_slice()?;
    let (data, len) = (slice.as_ptr(), slice.len());
    drop(ro);
    Ok((NumpyF32 { _array: arr.unbind(), data, len }, shape[1] as u32, shape[0] as u32))
}

fn member(py: Python<'_>, d: &Bound<'_, PyAny>) -> PyResult<StarMemberOutput> {
    let get = |k: &str| d.get_item(k);
    let opt = |k: &str| -> PyResult<Option<Bound<'_, PyAny>>> {
        match d.call_method1("get", (k,)) {
            Ok(v) if v.is_none() => Ok(None),
            Ok(v) => Ok(Some(v)),
            Err(e) => Err(e),
        }
    };
    let rotation: Vec<f64> = get("rotation_wxyz")?.extract()?;
    let translation: Vec<f64> = get("translation")?.extract()?;
    let (Ok(rotation_wxyz), Ok(translation)) = (<[f64; 4]>::try_from(rotation), <[f64; 3]>::try_from(translation))
    else {
        return Err(pyo3::exceptions::PyValueError::new_err("rotation_wxyz needs 4 numbers and translation 3"));
    };
    let depth = match (opt("depth")?, opt("confidence")?) {
        (Some(z), Some(c)) => {
            let (z, w, h) = f32_array(py, &z, "depth")?;
            let (c, wc, hc) = f32_array(py, &c, "confidence")?;
            if (w, h) != (wc, hc) {
                return Err(pyo3::exceptions::PyValueError::new_err("depth and confidence differ in shape"));
            }
            Some(MemberDepth { width: w, height: h, depth: Box::new(z), confidence: Box::new(c) })
        }
        (None, None) => None,
        _ => return Err(pyo3::exceptions::PyValueError::new_err("give both depth and confidence, or neither")),
    };
    Ok(StarMemberOutput {
        image_id: get("image_id")?.extract()?,
        rotation_wxyz,
        translation,
        focal_length: get("focal_length")?.extract()?,
        overlap: get("overlap")?.extract()?,
        triangulation_angle_deg: opt("triangulation_angle_deg")?.map(|v| v.extract()).transpose()?,
        depth,
    })
}

impl LocalReconstructorPlugin for PythonBackend {
    fn reconstruct(&self, images: &[StarImage<'_>]) -> Result<Vec<StarMemberOutput>, String> {
        let start = Instant::now();
        Python::attach(|py| -> PyResult<(Vec<StarMemberOutput>, f64)> {
            let list = PyList::empty(py);
            for im in images {
                let d = PyDict::new(py);
                d.set_item("image_id", im.image_id)?;
                d.set_item("camera_id", im.camera_id)?;
                d.set_item("name", im.name)?;
                d.set_item("path", im.path)?;
                d.set_item("width", im.width)?;
                d.set_item("height", im.height)?;
                d.set_item("prior_focal_length", im.prior_focal_length)?;
                list.append(d)?;
            }
            let t = Instant::now();
            let out = self.adapter.bind(py).call_method1("reconstruct_star", (list,))?;
            let adapter_seconds = t.elapsed().as_secs_f64();
            let members = out.try_iter()?.map(|d| member(py, &d?)).collect::<PyResult<Vec<_>>>()?;
            Ok((members, adapter_seconds))
        })
        .map(|(members, adapter_seconds)| {
            let total = start.elapsed().as_secs_f64();
            if std::env::var_os("GLUEMAP_BRIDGE_TIMING").is_some() {
                eprintln!(
                    "python bridge {}: star of {} images: {:.3} ms total, {:.3} ms in the adapter, {:.3} ms bridge",
                    self.name,
                    images.len(),
                    1e3 * total,
                    1e3 * adapter_seconds,
                    1e3 * (total - adapter_seconds)
                );
            }
            members
        })
        .map_err(|e| Python::attach(|py| format!("python adapter {}: {}", self.name, describe(py, &e))))
    }
}

gluemap_core::export_local_reconstructor_plugin!(
    PythonBackend,
    c"python",
    c"Python bridge: a gluemap_adapters adapter (pi3, and the stand-ins standin-pi3, standin-gt) in an embedded interpreter"
);
