//! `python` tracker: the Python bridge's tracker plugin (C ABI v5, kind 6). It embeds a Python
//! interpreter (`gluemap_python_embed`) and asks a tracker adapter of `gluemap_adapters`
//! (python/adapters: `vggsfm`, `standin-vggsfm`) for the deep tracks of each star (paper §3.4).
//! Built as a `cdylib` and loaded only when a config names it:
//!
//! ```toml
//! [plugins]
//! load = ["target/release/libgluemap_python_tracker.so"]
//! [local]
//! tracker = "python"
//! [local.tracker_options]
//! adapter = "vggsfm"
//! weights = "/models/vggsfm/vggsfm_v2_tracker.pt"
//! source = "/src/vggsfm"                   # a checkout of github.com/facebookresearch/vggsfm
//! python_executable = ".venv/bin/python"
//! num_queries = 1024
//! ```
//!
//! The adapter's `track(images, queries)` gets the star's image dicts (the centre first; see
//! [`gluemap_python_embed::star_image_dicts`]) and the centre's candidate query points (its SIFT
//! keypoints, a `(Q, 2)` float64 array in COLMAP pixels) and returns `(tracks, visible)`:
//! `(N, T, 2)` points in each image's original pixels and an `(N, T)` visibility mask (row `n`
//! is image `n` of the star). Each column becomes a track of its visible points; the host drops
//! tracks seen in fewer than two images. A Python exception becomes the star's error with its
//! traceback.

use gluemap_core::plugin::abi::{PluginState, StarImage, TrackerPlugin};
use gluemap_python_embed::{describe, star_image_dicts, Adapter};
use numpy::{PyArray2, PyArrayMethods, PyUntypedArrayMethods, ToPyArray};
use pyo3::prelude::*;

pub struct PythonTracker {
    adapter: Adapter,
}

impl PluginState for PythonTracker {
    fn create(config: &toml::Table) -> Result<Self, String> {
        Ok(Self { adapter: Adapter::create(config, "create_tracker", "vggsfm", "local.tracker")? })
    }
}

/// One track per column of `tracks` / `visible` (shapes checked against the star's `n` images).
fn columns(
    ids: &[u32],
    tracks: &[f64],
    visible: &[bool],
    shape: &[usize],
    vis_shape: &[usize],
) -> Result<Vec<Vec<(u32, [f64; 2])>>, String> {
    let n = ids.len();
    let (&[tn, t, 2], &[vn, vt]) = (shape, vis_shape) else {
        return Err(format!("tracks must be (N, T, 2) and visible (N, T); got {shape:?} and {vis_shape:?}"));
    };
    if tn != n || vn != n || vt != t {
        return Err(format!("{n} images: tracks {shape:?} and visible {vis_shape:?} do not match (N = {n})"));
    }
    Ok((0..t)
        .map(|j| {
            (0..n)
                .filter(|&i| visible[i * t + j])
                .map(|i| (ids[i], [tracks[2 * (i * t + j)], tracks[2 * (i * t + j) + 1]]))
                .collect()
        })
        .collect())
}

impl TrackerPlugin for PythonTracker {
    fn track(&self, images: &[StarImage<'_>], queries: &[[f64; 2]]) -> Result<Vec<Vec<(u32, [f64; 2])>>, String> {
        let ids: Vec<u32> = images.iter().map(|im| im.image_id).collect();
        Python::attach(|py| -> PyResult<Result<Vec<Vec<(u32, [f64; 2])>>, String>> {
            let list = star_image_dicts(py, images)?;
            let flat: Vec<f64> = queries.iter().flatten().copied().collect();
            let q = flat.to_pyarray(py).reshape([queries.len(), 2])?;
            let out = self.adapter.object.bind(py).call_method1("track", (list, q))?;
            let (tracks, visible): (Bound<'_, PyAny>, Bound<'_, PyAny>) = out.extract()?;
            let np = py.import("numpy")?;
            let tracks = np.call_method1("ascontiguousarray", (tracks, "float64"))?;
            let visible = np.call_method1("ascontiguousarray", (visible, "bool"))?;
            let shape: Vec<usize> = tracks.getattr("shape")?.extract()?;
            let vis_shape: Vec<usize> = visible.getattr("shape")?.extract()?;
            // Both flattened to 2-D views so that one array type reads them (no copy).
            let t2 = tracks.call_method1("reshape", ((-1i64, 2i64),))?.cast_into::<PyArray2<f64>>()?;
            let v2 = visible.call_method1("reshape", ((-1i64, 1i64),))?.cast_into::<PyArray2<bool>>()?;
            let (t2, v2) = (t2.readonly(), v2.readonly());
            debug_assert_eq!(t2.shape()[1], 2);
            Ok(columns(&ids, t2.as_slice()?, v2.as_slice()?, &shape, &vis_shape))
        })
        .map_err(|e| Python::attach(|py| format!("python tracker {}: {}", self.adapter.name, describe(py, &e))))?
        .map_err(|e| format!("python tracker {}: {e}", self.adapter.name))
    }
}

gluemap_core::export_tracker_plugin!(
    PythonTracker,
    c"python",
    c"Python bridge tracker: a gluemap_adapters tracker (vggsfm, and the stand-in standin-vggsfm) in an embedded interpreter"
);

#[cfg(test)]
mod tests {
    use super::columns;

    #[test]
    fn each_column_is_a_track_of_its_visible_points() {
        // 2 images, 3 query columns; column 1 is hidden in image 8.
        let tracks = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 1.5, 2.5, 0.0, 0.0, 5.5, 6.5];
        let visible = [true, true, true, true, false, true];
        let got = columns(&[7, 8], &tracks, &visible, &[2, 3, 2], &[2, 3]).unwrap();
        assert_eq!(got[0], vec![(7, [1.0, 2.0]), (8, [1.5, 2.5])]);
        assert_eq!(got[1], vec![(7, [3.0, 4.0])]);
        assert_eq!(got[2], vec![(7, [5.0, 6.0]), (8, [5.5, 6.5])]);
        assert!(columns(&[7, 8, 9], &tracks, &visible, &[2, 3, 2], &[2, 3]).unwrap_err().contains("N = 3"));
        assert!(columns(&[7, 8], &tracks, &visible, &[2, 6], &[2, 3]).is_err());
    }
}
