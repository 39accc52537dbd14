//! COLMAP sparse models from Python: `Reconstruction` (read / write binary or text, the 4.x
//! layout with rigs and frames, or 3.x), its `Camera`s, `Image`s and `Point3D`s, bulk numpy
//! views, and the exports. Objects handed out are copies: change a model through its setters
//! (`set_cam_from_world`, `set_camera`), as the Rust model owns the links between records.

use std::collections::BTreeMap;
use std::path::PathBuf;

use gluemap_core::scene::{Camera as CoreCamera, CameraModelId, Image as CoreImage, Point3D as CorePoint3D};
use gluemap_core::scene::{Reconstruction as CoreReconstruction, Rigid3};
use gluemap_interop::model::{read_model as core_read_model, write_model, ModelFormat};
use nalgebra::{Vector2, Vector3};
use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;

use crate::errors;
use crate::geometry::Rigid3d;

#[pyclass(module = "gluemap", name = "Camera")]
#[derive(Clone, Debug)]
pub struct Camera {
    pub inner: CoreCamera,
}

#[pymethods]
impl Camera {
    /// `Camera(model, width, height, params, camera_id=1)`: `model` a COLMAP model name
    /// (`"SIMPLE_RADIAL"`, `"OPENCV"`, …), `params` in COLMAP's order.
    #[new]
    #[pyo3(signature = (model, width, height, params, camera_id=1))]
    fn new(model: &str, width: u64, height: u64, params: Vec<f64>, camera_id: u32) -> PyResult<Self> {
        let model: CameraModelId = model.parse().map_err(errors::input)?;
        let mut inner = CoreCamera::new(camera_id, model, 1.0, width, height);
        inner.params = params;
        inner.validate().map_err(|e| errors::input(format!("camera {camera_id}: {e}")))?;
        Ok(Self { inner })
    }

    #[getter]
    fn camera_id(&self) -> u32 {
        self.inner.camera_id
    }
    #[getter]
    fn model(&self) -> &'static str {
        self.inner.model.name()
    }
    #[getter]
    fn width(&self) -> u64 {
        self.inner.width
    }
    #[getter]
    fn height(&self) -> u64 {
        self.inner.height
    }
    #[getter]
    fn params<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.inner.params.clone().into_pyarray(py)
    }
    #[setter]
    fn set_params(&mut self, params: Vec<f64>) -> PyResult<()> {
        let mut c = self.inner.clone();
        c.params = params;
        c.validate().map_err(errors::input)?;
        self.inner = c;
        Ok(())
    }
    /// Parameter names in COLMAP's order, e.g. `"f, cx, cy, k"` (pycolmap's `params_info`).
    #[getter]
    fn params_info(&self) -> String {
        self.inner.model.param_names().join(", ")
    }
    fn mean_focal_length(&self) -> f64 {
        self.inner.mean_focal_length()
    }
    /// The 3 × 3 pinhole part `K` (focal lengths and principal point; distortion left out).
    fn calibration_matrix<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let c = &self.inner;
        let f = c.model.focal_length_idxs().iter().map(|&i| c.params[i]).collect::<Vec<_>>();
        let (fx, fy) = (f[0], *f.get(1).unwrap_or(&f[0]));
        let [cx, cy] = c.principal_point();
        Array2::from_shape_vec((3, 3), vec![fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]).expect("3x3").into_pyarray(py)
    }
    /// Projects camera-frame points `(N, 3)` to pixels `(N, 2)` (COLMAP's convention: the
    /// centre of the top-left pixel is (0.5, 0.5)); NaN where a point cannot be projected.
    fn img_from_cam<'py>(
        &self,
        py: Python<'py>,
        points: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let a = points.as_array();
        if a.ncols() != 3 {
            return Err(errors::input(format!("img_from_cam: expected (N, 3) points, got {:?}", points.shape())));
        }
        let mut out = Array2::<f64>::from_elem((a.nrows(), 2), f64::NAN);
        for (i, r) in a.outer_iter().enumerate() {
            if let Some(p) = self.inner.img_from_cam(&Vector3::new(r[0], r[1], r[2])) {
                out[(i, 0)] = p.x;
                out[(i, 1)] = p.y;
            }
        }
        Ok(out.into_pyarray(py))
    }
    /// Pixels `(N, 2)` to normalized image coordinates `(N, 2)` (undistorted, z = 1); NaN where
    /// the undistortion does not converge.
    fn cam_from_img<'py>(
        &self,
        py: Python<'py>,
        points: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let a = points.as_array();
        if a.ncols() != 2 {
            return Err(errors::input(format!("cam_from_img: expected (N, 2) pixels, got {:?}", points.shape())));
        }
        let mut out = Array2::<f64>::from_elem((a.nrows(), 2), f64::NAN);
        for (i, r) in a.outer_iter().enumerate() {
            if let Ok(n) = self.inner.cam_from_img(&Vector2::new(r[0], r[1])) {
                out[(i, 0)] = n.x;
                out[(i, 1)] = n.y;
            }
        }
        Ok(out.into_pyarray(py))
    }
    fn __repr__(&self) -> String {
        let c = &self.inner;
        format!(
            "Camera(camera_id={}, model={}, width={}, height={}, params=[{}])",
            c.camera_id,
            c.model.name(),
            c.width,
            c.height,
            c.params_to_string()
        )
    }
}

#[pyclass(module = "gluemap", name = "Image")]
#[derive(Clone, Debug)]
pub struct Image {
    inner: CoreImage,
    pose: Option<Rigid3>,
}

#[pymethods]
impl Image {
    #[getter]
    fn image_id(&self) -> u32 {
        self.inner.image_id
    }
    #[getter]
    fn name(&self) -> String {
        self.inner.name.clone()
    }
    #[getter]
    fn camera_id(&self) -> u32 {
        self.inner.camera_id
    }
    #[getter]
    fn frame_id(&self) -> u32 {
        self.inner.frame_id
    }
    #[getter]
    fn has_pose(&self) -> bool {
        self.pose.is_some()
    }
    /// The pose (`x_cam = R x_world + t`), or None for an unregistered image.
    fn cam_from_world(&self) -> Option<Rigid3d> {
        self.pose.map(Rigid3d::from)
    }
    /// The camera centre in world coordinates, or None.
    fn projection_center<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray1<f64>>> {
        self.pose.map(|p| {
            let c = p.center();
            vec![c.x, c.y, c.z].into_pyarray(py)
        })
    }
    /// The 2D points `(N, 2)`, COLMAP pixel convention.
    #[getter]
    fn points2D<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let p = &self.inner.points2d;
        Array2::from_shape_fn((p.len(), 2), |(i, k)| p[i].xy[k]).into_pyarray(py)
    }
    /// The 3D point id of each 2D point `(N,)`, -1 where none.
    #[getter]
    fn point3D_ids<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<i64>> {
        self.inner.points2d.iter().map(|p| p.point3d_id.map_or(-1, |id| id as i64)).collect::<Vec<_>>().into_pyarray(py)
    }
    fn num_points2D(&self) -> usize {
        self.inner.points2d.len()
    }
    fn num_points3D(&self) -> usize {
        self.inner.num_points3d()
    }
    fn __repr__(&self) -> String {
        format!(
            "Image(image_id={}, name={:?}, camera_id={}, has_pose={}, num_points2D={})",
            self.inner.image_id,
            self.inner.name,
            self.inner.camera_id,
            if self.pose.is_some() { "True" } else { "False" },
            self.inner.points2d.len()
        )
    }
}

#[pyclass(module = "gluemap", name = "Point3D")]
#[derive(Clone, Debug)]
pub struct Point3D {
    inner: CorePoint3D,
}

#[pymethods]
impl Point3D {
    #[getter]
    fn xyz<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        vec![self.inner.xyz.x, self.inner.xyz.y, self.inner.xyz.z].into_pyarray(py)
    }
    #[getter]
    fn color<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<u8>> {
        self.inner.color.to_vec().into_pyarray(py)
    }
    /// Mean reprojection error in pixels; -1 when unknown.
    #[getter]
    fn error(&self) -> f64 {
        self.inner.error
    }
    /// The observations `(M, 2)`: rows `(image_id, point2D_idx)`.
    #[getter]
    fn track<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<u32>> {
        let t = &self.inner.track;
        Array2::from_shape_fn((t.len(), 2), |(i, k)| if k == 0 { t[i].image_id } else { t[i].point2d_idx })
            .into_pyarray(py)
    }
    fn track_length(&self) -> usize {
        self.inner.track.len()
    }
    fn __repr__(&self) -> String {
        let x = self.inner.xyz;
        format!(
            "Point3D(xyz=[{:.4}, {:.4}, {:.4}], track_length={}, error={:.3})",
            x.x,
            x.y,
            x.z,
            self.inner.track.len(),
            self.inner.error
        )
    }
}

#[pyclass(module = "gluemap", name = "Reconstruction")]
#[derive(Clone, Debug, Default)]
pub struct Reconstruction {
    pub inner: CoreReconstruction,
}

impl From<CoreReconstruction> for Reconstruction {
    fn from(inner: CoreReconstruction) -> Self {
        Self { inner }
    }
}

pub fn read_core(py: Python<'_>, path: PathBuf) -> PyResult<CoreReconstruction> {
    py.detach(|| core_read_model(&path)).map_err(errors::input)
}

/// A model argument: a `Reconstruction`, or the path of a model or of a folder of components.
pub fn models_arg(py: Python<'_>, obj: &Bound<'_, PyAny>) -> PyResult<Vec<CoreReconstruction>> {
    if let Ok(r) = obj.extract::<PyRef<'_, Reconstruction>>() {
        return Ok(vec![r.inner.clone()]);
    }
    if let Ok(path) = obj.extract::<PathBuf>() {
        return py.detach(|| gluemap_interop::model::read_components(&path)).map_err(errors::input);
    }
    let items: Vec<PyRef<'_, Reconstruction>> = obj.extract().map_err(|_| {
        errors::input("expected a Reconstruction, a list of them, or the path of a model or of a folder of models")
    })?;
    Ok(items.iter().map(|r| r.inner.clone()).collect())
}

#[pymethods]
impl Reconstruction {
    /// `Reconstruction()` is empty; `Reconstruction(path)` reads a COLMAP model (binary or text).
    #[new]
    #[pyo3(signature = (path=None))]
    fn new(py: Python<'_>, path: Option<PathBuf>) -> PyResult<Self> {
        match path {
            None => Ok(Self::default()),
            Some(p) => Ok(read_core(py, p)?.into()),
        }
    }
    fn read(&mut self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        self.inner = read_core(py, path)?;
        Ok(())
    }
    /// Writes the binary model into `path` (created if missing); the previous files there are
    /// replaced whole.
    fn write(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        self.write_binary(py, path)
    }
    fn write_binary(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        py.detach(|| write_model(&self.inner, &path, ModelFormat::Binary)).map_err(errors::failure)
    }
    fn write_text(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        py.detach(|| write_model(&self.inner, &path, ModelFormat::Text)).map_err(errors::failure)
    }

    /// `{camera_id: Camera}` (copies).
    #[getter]
    fn cameras(&self) -> BTreeMap<u32, Camera> {
        self.inner.cameras.iter().map(|(&id, c)| (id, Camera { inner: c.clone() })).collect()
    }
    /// `{image_id: Image}` (copies; poses from their frames).
    #[getter]
    fn images(&self) -> BTreeMap<u32, Image> {
        self.inner.images.keys().map(|&id| (id, self.image_copy(id))).collect()
    }
    /// `{point3D_id: Point3D}` (copies; for many points `point_array()` is faster).
    #[getter]
    #[allow(non_snake_case)]
    fn points3D(&self) -> BTreeMap<u64, Point3D> {
        self.inner.points3d.iter().map(|(&id, p)| (id, Point3D { inner: p.clone() })).collect()
    }
    fn camera(&self, camera_id: u32) -> PyResult<Camera> {
        self.inner
            .cameras
            .get(&camera_id)
            .map(|c| Camera { inner: c.clone() })
            .ok_or_else(|| errors::input(format!("no camera {camera_id}")))
    }
    fn image(&self, image_id: u32) -> PyResult<Image> {
        if !self.inner.images.contains_key(&image_id) {
            return Err(errors::input(format!("no image {image_id}")));
        }
        Ok(self.image_copy(image_id))
    }
    #[allow(non_snake_case)]
    fn point3D(&self, point3D_id: u64) -> PyResult<Point3D> {
        self.inner
            .points3d
            .get(&point3D_id)
            .map(|p| Point3D { inner: p.clone() })
            .ok_or_else(|| errors::input(format!("no point3D {point3D_id}")))
    }
    fn find_image_with_name(&self, name: &str) -> Option<Image> {
        self.inner.images.values().find(|i| i.name == name).map(|i| self.image_copy(i.image_id))
    }
    fn num_cameras(&self) -> usize {
        self.inner.cameras.len()
    }
    fn num_images(&self) -> usize {
        self.inner.images.len()
    }
    fn num_reg_images(&self) -> usize {
        self.inner.registered_image_ids().len()
    }
    #[allow(non_snake_case)]
    fn num_points3D(&self) -> usize {
        self.inner.points3d.len()
    }
    fn reg_image_ids(&self) -> Vec<u32> {
        self.inner.registered_image_ids()
    }
    fn compute_mean_track_length(&self) -> f64 {
        self.inner.mean_track_length()
    }
    /// Mean of the points' stored reprojection errors (pixels); NaN without points.
    fn compute_mean_reprojection_error(&self) -> f64 {
        self.inner.mean_stored_reprojection_error().unwrap_or(f64::NAN)
    }
    /// Sets (or with None clears) an image's pose; the image's frame carries it.
    #[pyo3(signature = (image_id, cam_from_world))]
    fn set_cam_from_world(&mut self, image_id: u32, cam_from_world: Option<Rigid3d>) -> PyResult<()> {
        if !self.inner.images.contains_key(&image_id) {
            return Err(errors::input(format!("no image {image_id}")));
        }
        match cam_from_world {
            Some(p) => {
                if !self.inner.set_cam_from_world(image_id, p.inner) {
                    return Err(errors::input(format!("image {image_id}: its frame cannot take a pose")));
                }
            }
            None => {
                let frame_id = self.inner.images[&image_id].frame_id;
                if let Some(f) = self.inner.frames.get_mut(&frame_id) {
                    f.rig_from_world = None;
                }
            }
        }
        Ok(())
    }
    /// Replaces the camera with `camera.camera_id` (it must exist: images refer to it).
    fn set_camera(&mut self, camera: Camera) -> PyResult<()> {
        let id = camera.inner.camera_id;
        let slot = self.inner.cameras.get_mut(&id).ok_or_else(|| errors::input(format!("no camera {id}")))?;
        *slot = camera.inner;
        Ok(())
    }

    /// All 3D points at once: `{"ids": (N,) uint64, "xyz": (N, 3), "color": (N, 3) uint8,
    /// "error": (N,), "track_length": (N,)}`, in id order.
    fn point_array<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, pyo3::types::PyDict>> {
        let pts = &self.inner.points3d;
        let n = pts.len();
        let ids: Vec<u64> = pts.keys().copied().collect();
        let mut xyz = Array2::<f64>::zeros((n, 3));
        let mut color = Array2::<u8>::zeros((n, 3));
        let mut error = Array1::<f64>::zeros(n);
        let mut len = Array1::<u64>::zeros(n);
        for (i, p) in pts.values().enumerate() {
            for k in 0..3 {
                xyz[(i, k)] = p.xyz[k];
                color[(i, k)] = p.color[k];
            }
            error[i] = p.error;
            len[i] = p.track.len() as u64;
        }
        let d = pyo3::types::PyDict::new(py);
        d.set_item("ids", ids.into_pyarray(py))?;
        d.set_item("xyz", xyz.into_pyarray(py))?;
        d.set_item("color", color.into_pyarray(py))?;
        d.set_item("error", error.into_pyarray(py))?;
        d.set_item("track_length", len.into_pyarray(py))?;
        Ok(d)
    }
    /// The registered images' poses at once: `{"image_ids": (M,) uint32, "names": [str],
    /// "camera_ids": (M,) uint32, "cam_from_world": (M, 3, 4)}`, in id order.
    fn pose_array<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, pyo3::types::PyDict>> {
        let ids = self.inner.registered_image_ids();
        let mut mats = Array3::<f64>::zeros((ids.len(), 3, 4));
        for (i, id) in ids.iter().enumerate() {
            let m = self.inner.cam_from_world(*id).expect("registered").matrix3x4();
            for r in 0..3 {
                for c in 0..4 {
                    mats[(i, r, c)] = m[(r, c)];
                }
            }
        }
        let d = pyo3::types::PyDict::new(py);
        d.set_item("names", ids.iter().map(|id| self.inner.images[id].name.clone()).collect::<Vec<_>>())?;
        d.set_item(
            "camera_ids",
            ids.iter().map(|id| self.inner.images[id].camera_id).collect::<Vec<_>>().into_pyarray(py),
        )?;
        d.set_item("image_ids", ids.clone().into_pyarray(py))?;
        d.set_item("cam_from_world", mats.into_pyarray(py))?;
        Ok(d)
    }

    /// Binary PLY of the 3D points (COLMAP's `model_converter --output_type PLY`).
    fn export_ply(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        py.detach(|| gluemap_interop::ply::write_points_ply(&self.inner, &path)).map_err(errors::failure)
    }
    /// nerfstudio's `transforms.json` + `sparse_pc.ply` in `output`; `images` linked as
    /// `output/images` when given (docs/export.md).
    #[pyo3(signature = (output, images=None))]
    fn export_nerfstudio(&self, py: Python<'_>, output: PathBuf, images: Option<PathBuf>) -> PyResult<()> {
        py.detach(|| gluemap_interop::nerfstudio::write_nerfstudio(&self.inner, &output, images.as_deref()))
            .map_err(errors::input)
    }
    /// COLMAP's image_undistorter: `output/images` undistorted to PINHOLE cameras and
    /// `output/sparse`; returns the undistorted model.
    fn export_undistorted(&self, py: Python<'_>, images: PathBuf, output: PathBuf) -> PyResult<Reconstruction> {
        let opts = gluemap_interop::undistort::UndistortOptions::default();
        let und = py.detach(|| gluemap_interop::undistort::write_undistorted(&self.inner, &images, &output, &opts));
        und.map(Reconstruction::from).map_err(errors::input)
    }

    fn summary(&self) -> String {
        let r = &self.inner;
        format!(
            "Reconstruction: {} cameras, {} images ({} registered), {} points, mean track length {:.3}, mean reprojection error {:.3} px",
            r.cameras.len(),
            r.images.len(),
            r.registered_image_ids().len(),
            r.points3d.len(),
            r.mean_track_length(),
            r.mean_stored_reprojection_error().unwrap_or(f64::NAN)
        )
    }
    fn __repr__(&self) -> String {
        format!(
            "Reconstruction(num_reg_images={}, num_cameras={}, num_points3D={})",
            self.num_reg_images(),
            self.inner.cameras.len(),
            self.inner.points3d.len()
        )
    }
}

impl Reconstruction {
    fn image_copy(&self, id: u32) -> Image {
        Image { inner: self.inner.images[&id].clone(), pose: self.inner.cam_from_world(id) }
    }
}

/// `read_model(path)`: one COLMAP model (binary or text).
#[pyfunction]
pub fn read_model(py: Python<'_>, path: PathBuf) -> PyResult<Reconstruction> {
    Ok(read_core(py, path)?.into())
}

/// `read_components(path)`: a model, or a mapper's folder of models `0, 1, …` (e.g.
/// `<output>/sparse`), as a list, largest first as written.
#[pyfunction]
pub fn read_components(py: Python<'_>, path: PathBuf) -> PyResult<Vec<Reconstruction>> {
    let models = py.detach(|| gluemap_interop::model::read_components(&path)).map_err(errors::input)?;
    Ok(models.into_iter().map(Reconstruction::from).collect())
}
