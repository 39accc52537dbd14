//! Scene kinds and the options of a synthetic scene.

use std::fmt;
use std::str::FromStr;

use gluemap_core::scene::CameraModelId;

use crate::SynthError;

/// The six synthetic scenes, one per challenge named in the GLUEMAP paper (§1, §5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum SceneKind {
    /// Object-centric, CO3D-like: cameras on a ring around an object; low overlap with few views.
    Turntable,
    /// Four identical facades around a square: symmetry (Doppelgangers).
    Courtyard,
    /// Indoor, mostly textureless walls with a few posters: low texture.
    Room,
    /// Several similar rooms in a row, sparse views: SMERF-like low overlap plus symmetry.
    Apartment,
    /// A long trajectory along a street: large view-graph radius (LaMAR-like).
    Street,
    /// Forward-facing capture of a cluttered scene: LLFF-like, low parallax.
    Forward,
}

pub const ALL_SCENE_KINDS: [SceneKind; 6] = [
    SceneKind::Turntable,
    SceneKind::Courtyard,
    SceneKind::Room,
    SceneKind::Apartment,
    SceneKind::Street,
    SceneKind::Forward,
];

impl SceneKind {
    pub fn name(self) -> &'static str {
        match self {
            SceneKind::Turntable => "turntable",
            SceneKind::Courtyard => "courtyard",
            SceneKind::Room => "room",
            SceneKind::Apartment => "apartment",
            SceneKind::Street => "street",
            SceneKind::Forward => "forward",
        }
    }

    /// Default number of images.
    pub fn default_num_images(self) -> usize {
        match self {
            SceneKind::Turntable => 24,
            SceneKind::Courtyard => 48,
            SceneKind::Room => 40,
            SceneKind::Apartment => 32,
            SceneKind::Street => 60,
            SceneKind::Forward => 20,
        }
    }

    /// Horizontal field of view in degrees (sets the focal length).
    pub fn horizontal_fov_deg(self) -> f64 {
        match self {
            SceneKind::Turntable => 50.0,
            SceneKind::Courtyard => 65.0,
            SceneKind::Room | SceneKind::Apartment => 75.0,
            SceneKind::Street => 70.0,
            SceneKind::Forward => 55.0,
        }
    }
}

impl fmt::Display for SceneKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for SceneKind {
    type Err = SynthError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        ALL_SCENE_KINDS.iter().copied().find(|k| k.name() == s).ok_or_else(|| SynthError::UnknownKind(s.to_string()))
    }
}

/// Camera models a synthetic camera may use (those whose distortion our renderer inverts
/// robustly over the whole image).
pub const SUPPORTED_CAMERA_MODELS: [CameraModelId; 5] = [
    CameraModelId::SimplePinhole,
    CameraModelId::Pinhole,
    CameraModelId::SimpleRadial,
    CameraModelId::Radial,
    CameraModelId::OpenCv,
];

/// Everything that defines a synthetic scene and its images. Same options → identical files.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneOptions {
    pub kind: SceneKind,
    pub num_images: usize,
    /// Image size in pixels.
    pub width: u32,
    pub height: u32,
    /// Seed of every random choice (trajectory jitter, textures, noise, exposure).
    pub seed: u64,
    /// The camera model of the (single, shared) camera.
    pub camera_model: CameraModelId,
    /// First radial distortion coefficient `k1` of the distorted models (ignored by the pinhole
    /// ones); RADIAL and OPENCV use `k2 = −k1 / 4` as well. Negative = barrel.
    pub radial_k1: f64,
    /// Standard deviation of additive Gaussian image noise, in 8-bit grey levels.
    pub noise_sigma: f64,
    /// Standard deviation of a Gaussian blur, in pixels (0 = none).
    pub blur_sigma: f64,
    /// Per-image exposure change: the image is scaled by `exp(x · N(0, 1))`.
    pub exposure_jitter: f64,
    /// Supersampling: `s × s` rays per pixel for the colour image (anti-aliasing).
    pub supersample: u32,
}

impl Default for SceneOptions {
    /// `turntable` with its defaults (see [`SceneOptions::new`] for the other kinds).
    fn default() -> Self {
        Self::new(SceneKind::Turntable)
    }
}

impl SceneOptions {
    /// The defaults for a kind: its default image count, 640×480, seed 0, PINHOLE, no noise.
    pub fn new(kind: SceneKind) -> Self {
        Self {
            kind,
            num_images: kind.default_num_images(),
            width: 640,
            height: 480,
            seed: 0,
            camera_model: CameraModelId::Pinhole,
            radial_k1: -0.08,
            noise_sigma: 0.0,
            blur_sigma: 0.0,
            exposure_jitter: 0.0,
            supersample: 2,
        }
    }

    /// Rejects options that cannot make a scene, naming the option.
    pub fn validate(&self) -> Result<(), SynthError> {
        let bad = |option: &'static str, problem: String| Err(SynthError::BadOption { option, problem });
        if self.num_images == 0 {
            return bad("num_images", "must be at least 1".into());
        }
        if self.num_images > 1_000_000 {
            return bad("num_images", format!("{} is more than the supported 1,000,000", self.num_images));
        }
        if self.width < 8 || self.height < 8 || self.width > 16384 || self.height > 16384 {
            return bad("size", format!("{}x{} is outside 8x8 ..= 16384x16384", self.width, self.height));
        }
        if !SUPPORTED_CAMERA_MODELS.contains(&self.camera_model) {
            let names: Vec<&str> = SUPPORTED_CAMERA_MODELS.iter().map(|m| m.name()).collect();
            return bad("camera_model", format!("{} is not one of {}", self.camera_model, names.join(", ")));
        }
        if !(self.radial_k1.is_finite() && self.radial_k1.abs() <= 0.3) {
            return bad("radial_k1", format!("{} is outside [-0.3, 0.3]", self.radial_k1));
        }
        for (option, v, max) in [
            ("noise_sigma", self.noise_sigma, 64.0),
            ("blur_sigma", self.blur_sigma, 20.0),
            ("exposure_jitter", self.exposure_jitter, 2.0),
        ] {
            if !(v.is_finite() && (0.0..=max).contains(&v)) {
                return bad(option, format!("{v} is outside [0, {max}]"));
            }
        }
        if !(1..=4).contains(&self.supersample) {
            return bad("supersample", format!("{} is outside 1..=4", self.supersample));
        }
        Ok(())
    }

    /// The camera's parameters in COLMAP order: focal length from the kind's field of view,
    /// principal point at the image centre, the distortion from [`Self::radial_k1`].
    pub fn camera_params(&self) -> Vec<f64> {
        let (w, h) = (self.width as f64, self.height as f64);
        let f = 0.5 * w / (0.5 * self.kind.horizontal_fov_deg().to_radians()).tan();
        let (cx, cy) = (0.5 * w, 0.5 * h);
        let k1 = self.radial_k1;
        match self.camera_model {
            CameraModelId::SimplePinhole => vec![f, cx, cy],
            CameraModelId::SimpleRadial => vec![f, cx, cy, k1],
            CameraModelId::Radial => vec![f, cx, cy, k1, -0.25 * k1],
            // A slightly different fy and a small tangential term, so every OPENCV parameter is used.
            CameraModelId::OpenCv => vec![f, f * 1.002, cx, cy, k1, -0.25 * k1, 2e-4, -1e-4],
            _ => vec![f, f, cx, cy],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kinds_roundtrip_and_unknown_is_an_error() {
        for k in ALL_SCENE_KINDS {
            assert_eq!(k.name().parse::<SceneKind>().unwrap(), k);
            assert_eq!(k.to_string(), k.name());
        }
        assert!(matches!("castle".parse::<SceneKind>(), Err(SynthError::UnknownKind(_))));
    }

    #[test]
    fn validation_names_the_option() {
        let mut o = SceneOptions::new(SceneKind::Room);
        assert!(o.validate().is_ok());
        o.num_images = 0;
        assert!(matches!(o.validate(), Err(SynthError::BadOption { option: "num_images", .. })));
        let mut o = SceneOptions::new(SceneKind::Room);
        o.camera_model = CameraModelId::OpenCvFisheye;
        assert!(matches!(o.validate(), Err(SynthError::BadOption { option: "camera_model", .. })));
        for m in SUPPORTED_CAMERA_MODELS {
            let o = SceneOptions { camera_model: m, ..SceneOptions::new(SceneKind::Room) };
            assert_eq!(o.camera_params().len(), m.num_params());
        }
    }
}
