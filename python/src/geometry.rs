//! `Rotation3d` and `Rigid3d`, pycolmap's names and conventions: a quaternion is `(x, y, z, w)`,
//! `cam_from_world * x_world = x_cam`, `a * b` composes (`a_from_c = a_from_b * b_from_c`),
//! `matrix()` of a `Rigid3d` is the 3 × 4 `[R | t]`.

use gluemap_core::scene::Rigid3;
use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;

use crate::errors;

#[pyclass(module = "gluemap", name = "Rotation3d")]
#[derive(Clone, Debug)]
pub struct Rotation3d {
    pub q: UnitQuaternion<f64>,
}

/// A 3 × 3 array from a numpy array or a nested sequence.
fn matrix3(obj: &Bound<'_, PyAny>) -> PyResult<Matrix3<f64>> {
    let rows: Vec<Vec<f64>> = match obj.extract::<PyReadonlyArray2<f64>>() {
        Ok(a) => a.as_array().outer_iter().map(|r| r.to_vec()).collect(),
        Err(_) => obj.extract()?,
    };
    if rows.len() != 3 || rows.iter().any(|r| r.len() != 3) {
        return Err(errors::input("expected a 3 × 3 rotation matrix"));
    }
    Ok(Matrix3::from_fn(|r, c| rows[r][c]))
}

/// A length-`N` vector from a numpy array or a sequence.
pub fn vector<const N: usize>(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<[f64; N]> {
    let v: Vec<f64> = match obj.extract::<PyReadonlyArray1<f64>>() {
        Ok(a) => a.as_array().to_vec(),
        Err(_) => obj.extract().map_err(|_| errors::input(format!("{what}: expected {N} numbers")))?,
    };
    v.try_into().map_err(|v: Vec<f64>| errors::input(format!("{what}: expected {N} numbers, got {}", v.len())))
}

#[pymethods]
impl Rotation3d {
    /// `Rotation3d()` is the identity; `Rotation3d(quat)` takes `(x, y, z, w)` (normalized);
    /// `Rotation3d(matrix)` a 3 × 3 rotation matrix.
    #[new]
    #[pyo3(signature = (value=None))]
    fn new(value: Option<&Bound<'_, PyAny>>) -> PyResult<Self> {
        let Some(value) = value else { return Ok(Self { q: UnitQuaternion::identity() }) };
        if let Ok(m) = matrix3(value) {
            return Ok(Self { q: UnitQuaternion::from_matrix(&m) });
        }
        let [x, y, z, w] = vector::<4>(value, "Rotation3d")?;
        let q = Quaternion::new(w, x, y, z);
        if !(q.norm() > 0.0 && q.norm().is_finite()) {
            return Err(errors::input("Rotation3d: the quaternion must be finite and non-zero"));
        }
        Ok(Self { q: UnitQuaternion::from_quaternion(q) })
    }

    /// The quaternion `(x, y, z, w)`.
    #[getter]
    fn quat<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        let c = self.q.coords; // nalgebra stores (i, j, k, w)
        vec![c[0], c[1], c[2], c[3]].into_pyarray(py)
    }

    fn matrix<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let m = self.q.to_rotation_matrix().into_inner();
        Array2::from_shape_fn((3, 3), |(r, c)| m[(r, c)]).into_pyarray(py)
    }

    fn inverse(&self) -> Self {
        Self { q: self.q.inverse() }
    }

    /// Rotation angle in radians.
    fn angle(&self) -> f64 {
        self.q.angle()
    }

    fn __mul__(&self, other: &Bound<'_, PyAny>) -> PyResult<Py<PyAny>> {
        let py = other.py();
        if let Ok(r) = other.extract::<Rotation3d>() {
            return Ok(Py::new(py, Self { q: self.q * r.q })?.into_any());
        }
        map_points(py, other, |x| self.q * x)
    }

    fn __repr__(&self) -> String {
        let c = self.q.coords;
        format!("Rotation3d(xyzw=[{:.6}, {:.6}, {:.6}, {:.6}])", c[0], c[1], c[2], c[3])
    }
}

/// Applies `f` to a point `(3,)` or to every row of an `(N, 3)` array.
fn map_points(py: Python<'_>, obj: &Bound<'_, PyAny>, f: impl Fn(Vector3<f64>) -> Vector3<f64>) -> PyResult<Py<PyAny>> {
    if let Ok(a) = obj.extract::<PyReadonlyArray2<f64>>() {
        if a.shape()[1] != 3 {
            return Err(errors::input(format!("expected points of shape (N, 3), got {:?}", a.shape())));
        }
        let a = a.as_array();
        let n = a.nrows();
        let mut out = Array2::<f64>::zeros((n, 3));
        for (i, row) in a.outer_iter().enumerate() {
            let y = f(Vector3::new(row[0], row[1], row[2]));
            for k in 0..3 {
                out[(i, k)] = y[k];
            }
        }
        return Ok(out.into_pyarray(py).into_any().unbind());
    }
    let [x, y, z] = vector::<3>(obj, "point")?;
    let v = f(Vector3::new(x, y, z));
    Ok(vec![v.x, v.y, v.z].into_pyarray(py).into_any().unbind())
}

#[pyclass(module = "gluemap", name = "Rigid3d")]
#[derive(Clone, Debug)]
pub struct Rigid3d {
    pub inner: Rigid3,
}

impl From<Rigid3> for Rigid3d {
    fn from(inner: Rigid3) -> Self {
        Self { inner }
    }
}

#[pymethods]
impl Rigid3d {
    /// `Rigid3d(rotation=Rotation3d | quat xyzw | 3×3, translation=(3,))`; both default to identity / zero.
    /// `Rigid3d(matrix)` with a 3 × 4 `[R | t]` also works.
    #[new]
    #[pyo3(signature = (rotation=None, translation=None))]
    fn new(rotation: Option<&Bound<'_, PyAny>>, translation: Option<&Bound<'_, PyAny>>) -> PyResult<Self> {
        if let (Some(m), None) = (rotation, translation) {
            if let Ok(a) = m.extract::<PyReadonlyArray2<f64>>() {
                if a.shape() == [3, 4] {
                    let a = a.as_array();
                    let r = Matrix3::from_fn(|i, j| a[(i, j)]);
                    let t = Vector3::new(a[(0, 3)], a[(1, 3)], a[(2, 3)]);
                    return Ok(Rigid3::from_matrix(&r, t).into());
                }
            }
        }
        let q = match rotation {
            None => UnitQuaternion::identity(),
            Some(r) => match r.extract::<Rotation3d>() {
                Ok(r) => r.q,
                Err(_) => Rotation3d::new(Some(r))?.q,
            },
        };
        let t = match translation {
            None => Vector3::zeros(),
            Some(t) => Vector3::from(vector::<3>(t, "translation")?),
        };
        Ok(Rigid3::new(q, t).into())
    }

    #[getter]
    fn rotation(&self) -> Rotation3d {
        Rotation3d { q: self.inner.rotation }
    }

    #[getter]
    fn translation<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.inner.translation_array().to_vec().into_pyarray(py)
    }

    /// The 3 × 4 matrix `[R | t]`.
    fn matrix<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let m = self.inner.matrix3x4();
        Array2::from_shape_fn((3, 4), |(r, c)| m[(r, c)]).into_pyarray(py)
    }

    fn inverse(&self) -> Self {
        self.inner.inverse().into()
    }

    /// The position of the origin of the source frame's inverse: for `cam_from_world`, the
    /// camera centre in world coordinates (`-Rᵀ t`).
    fn center<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        let c = self.inner.center();
        vec![c.x, c.y, c.z].into_pyarray(py)
    }

    /// `a * b` composes; `a * x` maps a point `(3,)` or points `(N, 3)`.
    fn __mul__(&self, other: &Bound<'_, PyAny>) -> PyResult<Py<PyAny>> {
        let py = other.py();
        if let Ok(b) = other.extract::<Rigid3d>() {
            return Ok(Py::new(py, Rigid3d::from(self.inner * b.inner))?.into_any());
        }
        map_points(py, other, |x| self.inner.transform_point(&x))
    }

    fn __repr__(&self) -> String {
        let c = self.inner.rotation.coords;
        let t = self.inner.translation;
        format!(
            "Rigid3d(rotation_xyzw=[{:.6}, {:.6}, {:.6}, {:.6}], translation=[{:.6}, {:.6}, {:.6}])",
            c[0], c[1], c[2], c[3], t.x, t.y, t.z
        )
    }
}
