//! COLMAP databases from Python: `Database(path)` opens one read-only, `Database(path,
//! writable=True)` for writing, `Database.create(path)` makes a new one (COLMAP 4.x schema;
//! 3.x files are read). Rows come back as numpy arrays (keypoints `(N, cols)` float32,
//! descriptors `(N, 128)` uint8, matches `(M, 2)` uint32) and plain dicts; cameras as
//! `gluemap.Camera`, relative poses as `gluemap.Rigid3d`.

use std::path::PathBuf;
use std::sync::Mutex;

use gluemap_interop::database::{
    image_ids_from_pair_id, Database as CoreDatabase, Descriptors, Keypoints, Matches, TwoViewGeometry,
};
use nalgebra::Matrix3;
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray2, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::errors;
use crate::geometry::Rigid3d;
use crate::model::Camera;

#[pyclass(module = "gluemap", name = "Database")]
pub struct Database {
    db: Mutex<Option<CoreDatabase>>,
    path: PathBuf,
}

fn matrix<'py>(py: Python<'py>, m: &Matrix3<f64>) -> Bound<'py, PyArray2<f64>> {
    Array2::from_shape_fn((3, 3), |(r, c)| m[(r, c)]).into_pyarray(py)
}

impl Database {
    fn with<T>(&self, f: impl FnOnce(&CoreDatabase) -> Result<T, gluemap_interop::database::DbError>) -> PyResult<T> {
        let guard = self.db.lock().map_err(|_| errors::failure("database lock poisoned"))?;
        let db =
            guard.as_ref().ok_or_else(|| errors::input(format!("{}: the database is closed", self.path.display())))?;
        f(db).map_err(errors::input)
    }
}

#[pymethods]
impl Database {
    /// Opens an existing database (read-only unless `writable`).
    #[new]
    #[pyo3(signature = (path, writable=false))]
    fn new(py: Python<'_>, path: PathBuf, writable: bool) -> PyResult<Self> {
        let db = py
            .detach(|| if writable { CoreDatabase::open(&path) } else { CoreDatabase::open_read_only(&path) })
            .map_err(errors::input)?;
        Ok(Self { db: Mutex::new(Some(db)), path })
    }

    /// Creates a new, empty database (COLMAP 4.x schema); refused when `path` exists.
    #[staticmethod]
    fn create(py: Python<'_>, path: PathBuf) -> PyResult<Self> {
        if path.exists() {
            return Err(errors::input(format!(
                "{}: exists; open it with Database(path, writable=True)",
                path.display()
            )));
        }
        let db = py.detach(|| CoreDatabase::create(&path)).map_err(errors::input)?;
        Ok(Self { db: Mutex::new(Some(db)), path })
    }

    fn close(&self) -> PyResult<()> {
        let mut guard = self.db.lock().map_err(|_| errors::failure("database lock poisoned"))?;
        if let Some(db) = guard.take() {
            db.close().map_err(errors::failure)?;
        }
        Ok(())
    }
    fn __enter__(slf: Py<Self>) -> Py<Self> {
        slf
    }
    fn __exit__(
        &self,
        _t: Option<&Bound<'_, PyAny>>,
        _v: Option<&Bound<'_, PyAny>>,
        _tb: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<bool> {
        self.close()?;
        Ok(false)
    }

    #[getter]
    fn path(&self) -> PathBuf {
        self.path.clone()
    }
    fn num_cameras(&self) -> PyResult<u64> {
        self.with(|db| db.num_cameras())
    }
    fn num_images(&self) -> PyResult<u64> {
        self.with(|db| db.num_images())
    }
    fn num_keypoints(&self) -> PyResult<u64> {
        self.with(|db| db.num_keypoints())
    }
    fn num_verified_image_pairs(&self) -> PyResult<u64> {
        self.with(|db| db.num_verified_image_pairs())
    }

    /// `{camera_id: Camera}`.
    fn cameras(&self) -> PyResult<std::collections::BTreeMap<u32, Camera>> {
        let cams = self.with(|db| db.read_all_cameras())?;
        Ok(cams.into_iter().map(|c| (c.camera_id, Camera { inner: c })).collect())
    }
    /// `{image_id: {"name": str, "camera_id": int}}`.
    fn images<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let images = self.with(|db| db.read_all_images())?;
        let d = PyDict::new(py);
        for im in images {
            let row = PyDict::new(py);
            row.set_item("name", im.name)?;
            row.set_item("camera_id", im.camera_id)?;
            d.set_item(im.image_id, row)?;
        }
        Ok(d)
    }
    /// `(N, cols)` float32 (cols 2, 4 or 6: x, y[, scale, orientation | affine]), COLMAP pixel
    /// convention; None when the image has no keypoints row.
    fn keypoints<'py>(&self, py: Python<'py>, image_id: u32) -> PyResult<Option<Bound<'py, PyArray2<f32>>>> {
        let kp = self.with(|db| db.read_keypoints(image_id))?;
        Ok(kp.map(|k| Array2::from_shape_vec((k.rows, k.cols), k.data).expect("checked shape").into_pyarray(py)))
    }
    /// `(N, 128)` uint8; None when missing.
    fn descriptors<'py>(&self, py: Python<'py>, image_id: u32) -> PyResult<Option<Bound<'py, PyArray2<u8>>>> {
        let d = self.with(|db| db.read_descriptors(image_id))?;
        Ok(d.map(|d| Array2::from_shape_vec((d.rows, d.cols), d.data).expect("checked shape").into_pyarray(py)))
    }
    /// Raw matches of a pair `(M, 2)` uint32 (keypoint indices of image 1, image 2); None when missing.
    fn matches<'py>(
        &self,
        py: Python<'py>,
        image_id1: u32,
        image_id2: u32,
    ) -> PyResult<Option<Bound<'py, PyArray2<u32>>>> {
        let m = self.with(|db| db.read_matches(image_id1, image_id2))?;
        Ok(m.map(|m| matches_array(py, &m)))
    }
    /// The verified image pairs `[(image_id1, image_id2)]`, image_id1 < image_id2.
    fn two_view_geometry_pairs(&self) -> PyResult<Vec<(u32, u32)>> {
        let stats = self.with(|db| db.read_two_view_geometry_stats())?;
        stats.keys().map(|&p| image_ids_from_pair_id(p)).collect::<Result<Vec<_>, _>>().map_err(errors::input)
    }
    /// `{"config": int (COLMAP's TwoViewGeometry::ConfigurationType), "inlier_matches": (M, 2),
    /// "F", "E", "H": 3 × 3 or None, "cam2_from_cam1": Rigid3d or None}` in the orientation
    /// asked for; None when the pair has none.
    fn two_view_geometry<'py>(
        &self,
        py: Python<'py>,
        image_id1: u32,
        image_id2: u32,
    ) -> PyResult<Option<Bound<'py, PyDict>>> {
        let Some(g) = self.with(|db| db.read_two_view_geometry(image_id1, image_id2))? else { return Ok(None) };
        let d = PyDict::new(py);
        d.set_item("config", g.config as i32)?;
        d.set_item("inlier_matches", matches_array(py, &g.inlier_matches))?;
        d.set_item("F", g.f.as_ref().map(|m| matrix(py, m)))?;
        d.set_item("E", g.e.as_ref().map(|m| matrix(py, m)))?;
        d.set_item("H", g.h.as_ref().map(|m| matrix(py, m)))?;
        d.set_item("cam2_from_cam1", g.cam2_from_cam1.map(Rigid3d::from).map(|r| Py::new(py, r)).transpose()?)?;
        Ok(Some(d))
    }

    /// Adds a camera (its `camera_id` is ignored; the new id is returned).
    fn add_camera(&self, camera: Camera) -> PyResult<u32> {
        self.with(|db| db.add_camera(&camera.inner))
    }
    fn add_image(&self, name: &str, camera_id: u32) -> PyResult<u32> {
        self.with(|db| db.add_image(name, camera_id))
    }
    /// Keypoints `(N, 2 | 4 | 6)` float32 of an image (COLMAP pixel convention).
    fn write_keypoints(&self, image_id: u32, keypoints: PyReadonlyArray2<'_, f32>) -> PyResult<()> {
        let shape = keypoints.shape().to_vec();
        let data: Vec<f32> = keypoints.as_array().iter().copied().collect();
        let kp = Keypoints::new(shape[0], shape[1], data).map_err(errors::input)?;
        self.with(|db| db.write_keypoints(image_id, &kp))
    }
    /// SIFT descriptors `(N, 128)` uint8 of an image.
    fn write_descriptors(&self, image_id: u32, descriptors: PyReadonlyArray2<'_, u8>) -> PyResult<()> {
        let shape = descriptors.shape().to_vec();
        let data: Vec<u8> = descriptors.as_array().iter().copied().collect();
        let d = Descriptors::sift(shape[0], shape[1], data).map_err(errors::input)?;
        self.with(|db| db.write_descriptors(image_id, &d))
    }
    /// Raw matches `(M, 2)` uint32 of a pair.
    fn write_matches(&self, image_id1: u32, image_id2: u32, matches: PyReadonlyArray2<'_, u32>) -> PyResult<()> {
        let m = matches_from(&matches)?;
        self.with(|db| db.write_matches(image_id1, image_id2, &m))
    }
    /// Verified inlier matches `(M, 2)` of a pair with a configuration (COLMAP's ids; 2 =
    /// calibrated, 3 = uncalibrated, …) and no models.
    #[pyo3(signature = (image_id1, image_id2, inlier_matches, config=3))]
    fn write_two_view_geometry(
        &self,
        image_id1: u32,
        image_id2: u32,
        inlier_matches: PyReadonlyArray2<'_, u32>,
        config: i64,
    ) -> PyResult<()> {
        use gluemap_interop::database::TwoViewGeometryConfigExt;
        let config = gluemap_interop::database::TwoViewGeometryConfig::from_i64(config).map_err(errors::input)?;
        let g = TwoViewGeometry::new(config, matches_from(&inlier_matches)?);
        self.with(|db| db.write_two_view_geometry(image_id1, image_id2, &g))
    }
    fn __repr__(&self) -> String {
        format!("Database({:?})", self.path)
    }
}

fn matches_array<'py>(py: Python<'py>, m: &Matches) -> Bound<'py, PyArray2<u32>> {
    Array2::from_shape_fn((m.0.len(), 2), |(i, k)| m.0[i][k]).into_pyarray(py)
}

fn matches_from(a: &PyReadonlyArray2<'_, u32>) -> PyResult<Matches> {
    if a.shape()[1] != 2 {
        return Err(errors::input(format!("matches: expected shape (M, 2), got {:?}", a.shape())));
    }
    Ok(Matches(a.as_array().outer_iter().map(|r| [r[0], r[1]]).collect()))
}
