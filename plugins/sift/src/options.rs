//! Extraction options: pycolmap 4.2.1 `SiftExtractionOptions()` plus the two
//! `FeatureExtractionOptions` fields that matter on the CPU (`max_image_size`, `num_threads`).

use crate::SiftError;

/// Descriptor normalisation (COLMAP `SiftExtractionOptions::Normalization`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Normalization {
    /// L1-normalise, then element-wise square root (RootSIFT, Arandjelović & Zisserman 2012).
    #[default]
    L1Root,
    /// L2-normalise.
    L2,
}

/// SIFT extraction options. [`Default`] equals pycolmap 4.2.1's `SiftExtractionOptions()` with
/// `max_image_size = 3200` and `num_threads = -1`.
#[derive(Debug, Clone, PartialEq)]
pub struct SiftOptions {
    /// COLMAP's level-wise truncation threshold (see [`crate::extract`]); 8192.
    pub max_num_features: usize,
    /// Index of the first octave; -1 doubles the image first.
    pub first_octave: i32,
    pub num_octaves: usize,
    /// Scale levels per octave `S`.
    pub octave_resolution: usize,
    /// DoG peak threshold `t_p` (on images in [0, 1]); 0.02/3.
    pub peak_threshold: f64,
    /// Edge threshold `t_e` (ratio of principal curvatures); 10.
    pub edge_threshold: f64,
    /// Orientations kept per keypoint (the first ones in VLFeat's order); 2.
    pub max_num_orientations: usize,
    /// Orientation fixed to 0.
    pub upright: bool,
    pub normalization: Normalization,
    /// Images whose larger side exceeds this are downscaled first (keypoints are reported in the
    /// original pixels); 0 disables the limit.
    pub max_image_size: usize,
    /// Threads used inside one extraction; ≤ 0 runs on the calling rayon pool.
    pub num_threads: i32,
}

impl Default for SiftOptions {
    fn default() -> Self {
        Self {
            max_num_features: 8192,
            first_octave: -1,
            num_octaves: 4,
            octave_resolution: 3,
            peak_threshold: 0.02 / 3.0,
            edge_threshold: 10.0,
            max_num_orientations: 2,
            upright: false,
            normalization: Normalization::L1Root,
            max_image_size: 3200,
            num_threads: -1,
        }
    }
}

impl SiftOptions {
    /// Checks the ranges COLMAP's `SiftExtractionOptions::Check` enforces (plus a bound on the
    /// upsampling so that `first_octave` cannot request gigantic images).
    pub fn validate(&self) -> Result<(), SiftError> {
        let bad = |m: &str| Err(SiftError::InvalidOptions(m.to_string()));
        if self.max_num_features == 0 {
            return bad("max_num_features must be > 0");
        }
        if !(-3..=8).contains(&self.first_octave) {
            return bad("first_octave must lie in [-3, 8]");
        }
        if self.num_octaves == 0 || self.num_octaves > 16 {
            return bad("num_octaves must lie in [1, 16]");
        }
        if self.octave_resolution == 0 || self.octave_resolution > 64 {
            return bad("octave_resolution must lie in [1, 64]");
        }
        if !(self.peak_threshold.is_finite() && self.peak_threshold > 0.0) {
            return bad("peak_threshold must be > 0");
        }
        if !(self.edge_threshold.is_finite() && self.edge_threshold > 0.0) {
            return bad("edge_threshold must be > 0");
        }
        if self.max_num_orientations == 0 || self.max_num_orientations > 4 {
            return bad("max_num_orientations must lie in [1, 4]");
        }
        Ok(())
    }
}
