//! `python`: the Python bridge, a local-reconstructor plugin (C ABI v5, kind 5) that embeds a
//! Python interpreter and hands each star to an adapter of the in-repo package
//! `gluemap_adapters` (python/adapters): the feedforward backends (π³, VGGT, MapAnything) and their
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

use std::time::Instant;

use gluemap_core::plugin::abi::{LocalReconstructorPlugin, MemberDepth, PluginState, StarImage, StarMemberOutput};
use gluemap_python_embed::{describe, star_image_dicts, Adapter};
use numpy::{PyArray2, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;

/// The Python backend: an adapter object of `gluemap_adapters` (closed when destroyed: the Ray
/// executor stops its actors and the Ray instance it started).
pub struct PythonBackend {
    adapter: Adapter,
}

impl PluginState for PythonBackend {
    fn create(config: &toml::Table) -> Result<Self, String> {
        Ok(Self { adapter: Adapter::create(config, "create_local_reconstructor", "pi3", "local")? })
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
            let list = star_image_dicts(py, images)?;
            let t = Instant::now();
            let out = self.adapter.object.bind(py).call_method1("reconstruct_star", (list,))?;
            let adapter_seconds = t.elapsed().as_secs_f64();
            let members = out.try_iter()?.map(|d| member(py, &d?)).collect::<PyResult<Vec<_>>>()?;
            Ok((members, adapter_seconds))
        })
        .map(|(members, adapter_seconds)| {
            let total = start.elapsed().as_secs_f64();
            if std::env::var_os("GLUEMAP_BRIDGE_TIMING").is_some() {
                eprintln!(
                    "python bridge {}: star of {} images: {:.3} ms total, {:.3} ms in the adapter, {:.3} ms bridge",
                    self.adapter.name,
                    images.len(),
                    1e3 * total,
                    1e3 * adapter_seconds,
                    1e3 * (total - adapter_seconds)
                );
            }
            members
        })
        .map_err(|e| Python::attach(|py| format!("python adapter {}: {}", self.adapter.name, describe(py, &e))))
    }
}

gluemap_core::export_local_reconstructor_plugin!(
    PythonBackend,
    c"python",
    c"Python bridge: a gluemap_adapters feedforward adapter (pi3, vggt, mapanything, and the standin-… stand-ins) in an embedded interpreter"
);
