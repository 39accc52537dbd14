//! COLMAP camera models: ids, names and parameter layouts exactly as COLMAP 4.x defines them.
//!
//! Projection (`img_from_cam`), unprojection (`cam_from_img`) and their Jacobians live in
//! [`super::projection`]. The parameter order of every model is COLMAP's, so a parameter
//! vector read from a COLMAP file is used as is.

use std::fmt;
use std::str::FromStr;

/// A COLMAP camera model, with COLMAP's numeric id as discriminant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum CameraModelId {
    SimplePinhole = 0,
    Pinhole = 1,
    SimpleRadial = 2,
    Radial = 3,
    OpenCv = 4,
    OpenCvFisheye = 5,
    FullOpenCv = 6,
    SimpleRadialFisheye = 8,
    RadialFisheye = 9,
    ThinPrismFisheye = 10,
}

/// Every supported model, in id order.
pub const ALL_CAMERA_MODELS: [CameraModelId; 10] = [
    CameraModelId::SimplePinhole,
    CameraModelId::Pinhole,
    CameraModelId::SimpleRadial,
    CameraModelId::Radial,
    CameraModelId::OpenCv,
    CameraModelId::OpenCvFisheye,
    CameraModelId::FullOpenCv,
    CameraModelId::SimpleRadialFisheye,
    CameraModelId::RadialFisheye,
    CameraModelId::ThinPrismFisheye,
];

/// COLMAP model names for ids this build does not implement, so errors can name them.
fn unsupported_model_name(id: i32) -> Option<&'static str> {
    match id {
        7 => Some("FOV"),
        11 => Some("RAD_TAN_THIN_PRISM_FISHEYE"),
        12 => Some("SIMPLE_DIVISION"),
        13 => Some("DIVISION"),
        14 => Some("SIMPLE_FISHEYE"),
        15 => Some("FISHEYE"),
        16 => Some("EUCM"),
        17 => Some("EQUIRECTANGULAR"),
        _ => None,
    }
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CameraModelError {
    #[error("unknown camera model id {0}")]
    UnknownId(i32),
    #[error("camera model {name} (id {id}) is not supported by this build of gluemap")]
    UnsupportedId { id: i32, name: &'static str },
    #[error("unknown camera model name '{0}'")]
    UnknownName(String),
}

impl CameraModelId {
    pub fn from_id(id: i32) -> Result<Self, CameraModelError> {
        ALL_CAMERA_MODELS.iter().copied().find(|m| m.id() == id).ok_or_else(|| match unsupported_model_name(id) {
            Some(name) => CameraModelError::UnsupportedId { id, name },
            None => CameraModelError::UnknownId(id),
        })
    }

    pub fn id(self) -> i32 {
        self as i32
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::SimplePinhole => "SIMPLE_PINHOLE",
            Self::Pinhole => "PINHOLE",
            Self::SimpleRadial => "SIMPLE_RADIAL",
            Self::Radial => "RADIAL",
            Self::OpenCv => "OPENCV",
            Self::OpenCvFisheye => "OPENCV_FISHEYE",
            Self::FullOpenCv => "FULL_OPENCV",
            Self::SimpleRadialFisheye => "SIMPLE_RADIAL_FISHEYE",
            Self::RadialFisheye => "RADIAL_FISHEYE",
            Self::ThinPrismFisheye => "THIN_PRISM_FISHEYE",
        }
    }

    /// Parameter names in COLMAP's order (COLMAP's `params_info`).
    pub fn param_names(self) -> &'static [&'static str] {
        match self {
            Self::SimplePinhole => &["f", "cx", "cy"],
            Self::Pinhole => &["fx", "fy", "cx", "cy"],
            Self::SimpleRadial => &["f", "cx", "cy", "k"],
            Self::Radial => &["f", "cx", "cy", "k1", "k2"],
            Self::OpenCv => &["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2"],
            Self::OpenCvFisheye => &["fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4"],
            Self::FullOpenCv => &["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"],
            Self::SimpleRadialFisheye => &["f", "cx", "cy", "k"],
            Self::RadialFisheye => &["f", "cx", "cy", "k1", "k2"],
            Self::ThinPrismFisheye => &["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "sx1", "sy1"],
        }
    }

    pub fn num_params(self) -> usize {
        self.param_names().len()
    }

    /// Indices of the focal length parameter(s) (one for the SIMPLE_* and RADIAL* models).
    pub fn focal_length_idxs(self) -> &'static [usize] {
        match self {
            Self::SimplePinhole
            | Self::SimpleRadial
            | Self::Radial
            | Self::SimpleRadialFisheye
            | Self::RadialFisheye => &[0],
            _ => &[0, 1],
        }
    }

    /// Indices of the principal point `(cx, cy)`.
    pub fn principal_point_idxs(self) -> [usize; 2] {
        match self.focal_length_idxs().len() {
            1 => [1, 2],
            _ => [2, 3],
        }
    }

    /// Indices of the distortion ("extra") parameters.
    pub fn extra_params_idxs(self) -> std::ops::Range<usize> {
        let first = self.principal_point_idxs()[1] + 1;
        first..self.num_params()
    }

    /// True for the fisheye models (equidistant projection of the viewing angle).
    pub fn is_fisheye(self) -> bool {
        matches!(self, Self::OpenCvFisheye | Self::SimpleRadialFisheye | Self::RadialFisheye | Self::ThinPrismFisheye)
    }

    /// Default parameters COLMAP uses for a new camera (`InitializeWithMaxFocalLength`-style:
    /// focal `f`, principal point at the image centre, zero distortion).
    pub fn default_params(self, focal_length: f64, width: u64, height: u64) -> Vec<f64> {
        let mut p = vec![0.0; self.num_params()];
        for &i in self.focal_length_idxs() {
            p[i] = focal_length;
        }
        let [cx, cy] = self.principal_point_idxs();
        p[cx] = width as f64 / 2.0;
        p[cy] = height as f64 / 2.0;
        p
    }
}

impl fmt::Display for CameraModelId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for CameraModelId {
    type Err = CameraModelError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        ALL_CAMERA_MODELS
            .iter()
            .copied()
            .find(|m| m.name() == s)
            .ok_or_else(|| CameraModelError::UnknownName(s.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_and_names_roundtrip() {
        for m in ALL_CAMERA_MODELS {
            assert_eq!(CameraModelId::from_id(m.id()).unwrap(), m);
            assert_eq!(m.name().parse::<CameraModelId>().unwrap(), m);
            let extra = m.extra_params_idxs();
            assert!(extra.start <= m.num_params());
        }
        assert_eq!(CameraModelId::OpenCv.num_params(), 8);
        assert_eq!(CameraModelId::ThinPrismFisheye.num_params(), 12);
        assert!(matches!(CameraModelId::from_id(7), Err(CameraModelError::UnsupportedId { name: "FOV", .. })));
        assert!(matches!(CameraModelId::from_id(99), Err(CameraModelError::UnknownId(99))));
    }
}
