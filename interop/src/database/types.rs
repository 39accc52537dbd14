//! Typed rows of the COLMAP database tables.
//!
//! Cameras, rigs and frames are the scene types ([`Camera`], [`Rig`](gluemap_core::scene::Rig),
//! [`Frame`](gluemap_core::scene::Frame)); the other
//! tables have their own row types here. Unset values that COLMAP stores as NULL are `None`.

use gluemap_core::scene::{Camera, CameraId, DataId, ImageId, Rigid3};
use nalgebra::{Matrix3, Vector3};

use super::error::DecodeError;

/// A row of `cameras`: the scene camera (id, model, size, params, `prior_focal_length`).
pub type CameraRow = Camera;

/// A row of `images`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ImageRow {
    pub image_id: ImageId,
    pub name: String,
    pub camera_id: CameraId,
}

/// A row of `keypoints`: `rows × cols` row-major `f32`, `cols` = 2 (x, y), 4 (x, y, scale,
/// orientation) or 6 (x, y, a11, a12, a21, a22), in COLMAP pixel coordinates (centre of the
/// top-left pixel = (0.5, 0.5)).
#[derive(Debug, Clone, PartialEq)]
pub struct Keypoints {
    pub rows: usize,
    pub cols: usize,
    pub data: Vec<f32>,
}

/// Keypoint widths COLMAP reads (`FeatureKeypointsFromBlob`).
pub const KEYPOINT_COLS: &[i64] = &[2, 4, 6];

impl Keypoints {
    /// Keypoints with only positions (`cols` = 2).
    pub fn from_xy(xy: &[[f32; 2]]) -> Self {
        Self { rows: xy.len(), cols: 2, data: xy.iter().flatten().copied().collect() }
    }

    /// Checked constructor: `data.len() == rows * cols` and `cols` ∈ {2, 4, 6}
    /// (any `cols` ≤ 6 of those is accepted when `rows` = 0).
    pub fn new(rows: usize, cols: usize, data: Vec<f32>) -> Result<Self, DecodeError> {
        let k = Self { rows, cols, data };
        k.check()?;
        Ok(k)
    }

    /// Checks the invariants of [`Keypoints::new`].
    pub fn check(&self) -> Result<(), DecodeError> {
        let (rows, cols) = (self.rows as i64, self.cols as i64);
        let cols_ok = KEYPOINT_COLS.contains(&cols) || (self.rows == 0 && self.cols == 0);
        if !cols_ok {
            return Err(DecodeError::UnsupportedCols { what: "keypoints", cols, allowed: KEYPOINT_COLS });
        }
        match self.rows.checked_mul(self.cols) {
            Some(n) if n == self.data.len() => Ok(()),
            Some(n) => Err(DecodeError::Invalid(format!(
                "keypoints: data has {} values, rows={} x cols={} = {}",
                self.data.len(),
                rows,
                cols,
                n
            ))),
            None => Err(DecodeError::DimensionsTooLarge { what: "keypoints", rows, cols }),
        }
    }

    pub fn len(&self) -> usize {
        self.rows
    }

    pub fn is_empty(&self) -> bool {
        self.rows == 0
    }

    /// Row `i` (all `cols` values), None when out of range.
    pub fn row(&self, i: usize) -> Option<&[f32]> {
        if i >= self.rows || self.cols == 0 {
            return None;
        }
        let start = i.checked_mul(self.cols)?;
        self.data.get(start..start.checked_add(self.cols)?)
    }

    /// Position `(x, y)` of keypoint `i`, None when out of range.
    pub fn xy(&self, i: usize) -> Option<[f32; 2]> {
        let r = self.row(i)?;
        Some([*r.first()?, *r.get(1)?])
    }

    /// All positions, in order.
    pub fn iter_xy(&self) -> impl Iterator<Item = [f32; 2]> + '_ {
        (0..self.rows).filter_map(move |i| self.xy(i))
    }

    /// All positions as `f64` (what COLMAP's `DatabaseCache` feeds to SfM).
    pub fn xy_f64(&self) -> Vec<[f64; 2]> {
        self.iter_xy().map(|[x, y]| [x as f64, y as f64]).collect()
    }
}

/// COLMAP's `FeatureExtractorType`, the `descriptors.type` column (4.x).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum DescriptorType {
    Undefined = -1,
    Sift = 0,
    AlikedN16Rot = 1,
    AlikedN32 = 2,
    LomaB = 3,
    LomaB128 = 4,
}

impl DescriptorType {
    pub fn from_i32(v: i32) -> Option<Self> {
        Some(match v {
            -1 => Self::Undefined,
            0 => Self::Sift,
            1 => Self::AlikedN16Rot,
            2 => Self::AlikedN32,
            3 => Self::LomaB,
            4 => Self::LomaB128,
            _ => return None,
        })
    }

    pub fn id(self) -> i32 {
        self as i32
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Undefined => "UNDEFINED",
            Self::Sift => "SIFT",
            Self::AlikedN16Rot => "ALIKED_N16ROT",
            Self::AlikedN32 => "ALIKED_N32",
            Self::LomaB => "LOMA_B",
            Self::LomaB128 => "LOMA_B128",
        }
    }
}

/// A row of `descriptors`: `rows × cols` row-major bytes. SIFT stores `u8` values (cols = 128);
/// other types store their values' bytes (e.g. ALIKED: `f32` LE, so cols = 4 × dims).
/// `type_` is the raw `descriptors.type` value (see [`DescriptorType`]); 3.x databases have
/// no such column and read as SIFT (0), as COLMAP's migration does.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Descriptors {
    pub rows: usize,
    pub cols: usize,
    pub data: Vec<u8>,
    pub type_: i32,
}

impl Descriptors {
    /// SIFT descriptors (type 0).
    pub fn sift(rows: usize, cols: usize, data: Vec<u8>) -> Result<Self, DecodeError> {
        let d = Self { rows, cols, data, type_: DescriptorType::Sift.id() };
        d.check()?;
        Ok(d)
    }

    /// Checks `data.len() == rows * cols`.
    pub fn check(&self) -> Result<(), DecodeError> {
        match self.rows.checked_mul(self.cols) {
            Some(n) if n == self.data.len() => Ok(()),
            Some(n) => Err(DecodeError::Invalid(format!(
                "descriptors: data has {} bytes, rows={} x cols={} = {}",
                self.data.len(),
                self.rows,
                self.cols,
                n
            ))),
            None => Err(DecodeError::DimensionsTooLarge { what: "descriptors", rows: self.rows as i64, cols: self.cols as i64 }),
        }
    }

    pub fn len(&self) -> usize {
        self.rows
    }

    pub fn is_empty(&self) -> bool {
        self.rows == 0
    }

    /// Row `i`, None when out of range.
    pub fn row(&self, i: usize) -> Option<&[u8]> {
        if i >= self.rows {
            return None;
        }
        let start = i.checked_mul(self.cols)?;
        self.data.get(start..start.checked_add(self.cols)?)
    }

    pub fn descriptor_type(&self) -> Option<DescriptorType> {
        DescriptorType::from_i32(self.type_)
    }
}

/// A `matches` blob: pairs `(point2D_idx1, point2D_idx2)` of keypoint indices.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Matches(pub Vec<[u32; 2]>);

impl Matches {
    pub fn len(&self) -> usize {
        self.0.len()
    }

    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// The same matches seen from the other image (columns swapped).
    pub fn swapped(&self) -> Self {
        Matches(self.0.iter().map(|&[a, b]| [b, a]).collect())
    }
}

/// COLMAP's `TwoViewGeometry::ConfigurationType` (the `config` column); defined in
/// [`gluemap_core::geometry`], re-exported here.
pub use gluemap_core::geometry::TwoViewGeometryConfig;

/// Decoding of the `config` column into [`TwoViewGeometryConfig`].
pub trait TwoViewGeometryConfigExt: Sized {
    fn from_i64(v: i64) -> Result<Self, DecodeError>;
}

impl TwoViewGeometryConfigExt for TwoViewGeometryConfig {
    fn from_i64(v: i64) -> Result<Self, DecodeError> {
        TwoViewGeometryConfig::from_id(v).ok_or(DecodeError::UnknownConfig(v))
    }
}

/// A row of `two_view_geometries`, in the orientation it was read or is to be written
/// (image 1 → image 2). Stored orientation is always `image_id1 < image_id2`.
///
/// On disk: `F`, `E`, `H` are 9 × f64 **row-major**; `qvec` is (w, x, y, z) and `tvec` 3 × f64
/// of `cam2_from_cam1`; `camera1`/`camera2` (COLMAP ≥ 4.2) are the cameras the geometry was
/// estimated with, in the layout of [`super::blob::decode_camera_blob`]. NULL ⇔ `None`.
#[derive(Debug, Clone, PartialEq)]
pub struct TwoViewGeometry {
    pub config: TwoViewGeometryConfig,
    pub inlier_matches: Matches,
    pub f: Option<Matrix3<f64>>,
    pub e: Option<Matrix3<f64>>,
    pub h: Option<Matrix3<f64>>,
    pub cam2_from_cam1: Option<Rigid3>,
    pub camera1: Option<Camera>,
    pub camera2: Option<Camera>,
}

impl TwoViewGeometry {
    /// A geometry with only a config and inliers (everything else unset).
    pub fn new(config: TwoViewGeometryConfig, inlier_matches: Matches) -> Self {
        Self { config, inlier_matches, f: None, e: None, h: None, cam2_from_cam1: None, camera1: None, camera2: None }
    }

    /// The same geometry seen from image 2 (COLMAP's `TwoViewGeometry::Invert` plus the camera
    /// swap of 4.2): `F ← Fᵀ`, `E ← Eᵀ`, `H ← H⁻¹` (None when H is singular),
    /// `cam2_from_cam1 ← its inverse`, inlier columns swapped, `camera1 ↔ camera2`.
    pub fn inverted(&self) -> Self {
        Self {
            config: self.config,
            inlier_matches: self.inlier_matches.swapped(),
            f: self.f.map(|m| m.transpose()),
            e: self.e.map(|m| m.transpose()),
            h: self.h.and_then(|m| m.try_inverse()),
            cam2_from_cam1: self.cam2_from_cam1.map(|p| p.inverse()),
            camera1: self.camera2.clone(),
            camera2: self.camera1.clone(),
        }
    }
}

/// COLMAP's `PosePrior::CoordinateSystem`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PosePriorCoordinateSystem {
    Undefined = -1,
    Wgs84 = 0,
    Cartesian = 1,
}

impl PosePriorCoordinateSystem {
    pub fn from_i64(v: i64) -> Result<Self, DecodeError> {
        match v {
            -1 => Ok(Self::Undefined),
            0 => Ok(Self::Wgs84),
            1 => Ok(Self::Cartesian),
            _ => Err(DecodeError::UnknownCoordinateSystem(v)),
        }
    }

    pub fn id(self) -> i32 {
        self as i32
    }
}

/// A row of `pose_priors` (4.x layout). `position` and `gravity` are 3 × f64,
/// `position_covariance` 9 × f64 **column-major** (Eigen's storage, as COLMAP writes it).
/// COLMAP writes NaN values (not NULL) for unset priors. NULL reads as `None` here (COLMAP
/// itself reads a NULL blob as zeros) and `None` is written as NULL.
///
/// 3.x databases key priors by image; they read as COLMAP's migration writes them:
/// `pose_prior_id = corr_data_id = image_id`, sensor = the image's camera, gravity = NaN,
/// and a NaN covariance where the column is missing.
#[derive(Debug, Clone, PartialEq)]
pub struct PosePrior {
    pub pose_prior_id: u32,
    pub corr_data_id: DataId,
    pub position: Option<Vector3<f64>>,
    pub position_covariance: Option<Matrix3<f64>>,
    pub gravity: Option<Vector3<f64>>,
    pub coordinate_system: PosePriorCoordinateSystem,
}

impl PosePrior {
    /// True when a position is stored and finite (COLMAP's `HasPosition`).
    pub fn has_position(&self) -> bool {
        self.position.is_some_and(|p| p.iter().all(|v| v.is_finite()))
    }

    /// True when a gravity direction is stored and finite.
    pub fn has_gravity(&self) -> bool {
        self.gravity.is_some_and(|g| g.iter().all(|v| v.is_finite()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    #[test]
    fn keypoint_helpers() {
        let k = Keypoints::new(2, 4, vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]).unwrap();
        assert_eq!(k.xy(1), Some([5.0, 6.0]));
        assert_eq!(k.xy(2), None);
        assert_eq!(k.iter_xy().collect::<Vec<_>>(), vec![[1.0, 2.0], [5.0, 6.0]]);
        assert_eq!(k.row(0), Some(&[1.0f32, 2.0, 3.0, 4.0][..]));
        assert!(Keypoints::new(2, 3, vec![0.0; 6]).is_err());
        assert!(Keypoints::new(2, 2, vec![0.0; 3]).is_err());
        assert_eq!(Keypoints::from_xy(&[[1.0, 2.0]]).xy_f64(), vec![[1.0, 2.0]]);
    }

    #[test]
    fn config_ids_are_colmaps() {
        assert_eq!(TwoViewGeometryConfig::from_i64(9).unwrap(), TwoViewGeometryConfig::CalibratedRig);
        assert_eq!(TwoViewGeometryConfig::PlanarOrPanoramic.id(), 6);
        assert!(matches!(TwoViewGeometryConfig::from_i64(10), Err(DecodeError::UnknownConfig(10))));
    }

    #[test]
    fn inversion_is_an_involution() {
        let mut g = TwoViewGeometry::new(TwoViewGeometryConfig::Calibrated, Matches(vec![[1, 2], [3, 4]]));
        g.f = Some(Matrix3::new(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 9.0));
        g.h = Some(Matrix3::new(2.0, 0.0, 0.0, 0.0, 4.0, 0.0, 0.0, 0.0, 1.0));
        g.cam2_from_cam1 = Some(Rigid3::new(UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3), Vector3::new(1.0, 2.0, 3.0)));
        let inv = g.inverted();
        assert_eq!(inv.inlier_matches, Matches(vec![[2, 1], [4, 3]]));
        assert_eq!(inv.f.unwrap()[(0, 1)], 3.0);
        assert_eq!(inv.h.unwrap()[(0, 0)], 0.5);
        let back = inv.inverted();
        assert_eq!(back.f, g.f);
        assert_eq!(back.h, g.h);
        let d = back.cam2_from_cam1.unwrap().translation - g.cam2_from_cam1.unwrap().translation;
        assert!(d.norm() < 1e-12);
    }
}
