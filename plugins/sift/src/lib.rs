//! SIFT feature extractor: Lowe's detector and descriptor with COLMAP's (VLFeat's) defaults,
//! a built-in plugin of the feature-extractor slot (`gluemap_core::pipeline::stages::FeatureExtractor`).
//!
//! The extractor reproduces COLMAP's CPU SIFT (`SiftCPUFeatureExtractor::Extract`, which drives
//! VLFeat's `vl_sift_*` functions), the reference being pycolmap 4.2.1:
//!
//! 1. Gaussian scale space (Lowe 2004 §3; VLFeat `vl_sift_process_first_octave` /
//!    `vl_sift_process_next_octave`), [`scale_space`] and [`extract`]: octaves `o = o_min..o_min+O-1`,
//!    levels `G_s = g_{σ(s)} * I`, `σ(s) = σ₀ 2^{s/S}`, `σ₀ = 1.6·2^{1/S}`, `s = -1..=S+1`.
//! 2. DoG extrema and their quadratic refinement (Lowe 2004 §4; `vl_sift_detect`), [`detect`]:
//!    peak threshold `t_p`, edge threshold `(D_xx+D_yy)²/det H < (t_e+1)²/t_e`.
//! 3. Orientations from a 36-bin gradient histogram (Lowe 2004 §5;
//!    `vl_sift_calc_keypoint_orientations`), [`orientation`].
//! 4. 4×4×8 descriptors (Lowe 2004 §6; `vl_sift_calc_keypoint_descriptor`), COLMAP's RootSIFT
//!    (`L1RootNormalizeFeatureDescriptors`), bytes `min(255, round(512 v))` and the UBC element order
//!    (`TransformVLFeatToUBCFeatureDescriptors`), [`descriptor`].
//! 5. COLMAP's `max_num_features` rule, which drops whole (octave, level) groups from the finest
//!    one up and so usually returns somewhat more than `max_num_features` features, [`extract`].
//!
//! VLFeat's approximations (`vl_fast_atan2_f`, `vl_fast_sqrt_f`, `fast_expn`) and its mixed
//! single/double precision are reproduced operation by operation ([`fastmath`]), so results agree
//! with pycolmap to floating-point round-off (see README.md for the measured agreement).
//!
//! Speed: every image-sized pass (blur, up/downsampling, gradients, extremum scan) runs in rayon
//! row bands with loops LLVM vectorizes (an AVX2 copy is chosen at run time on x86-64); the
//! extremum scan, the descriptor's sampling and its histogram accumulation have hand-written AVX2
//! code that gives the scalar code's bits (tested); orientations and descriptors run in parallel
//! per keypoint, and only for the levels that survive the `max_num_features` truncation.
//!
//! Pixel convention of the output: COLMAP's (centre of the top-left pixel at (0.5, 0.5)), in the
//! pixels of the image passed in (downscaling to `max_image_size` happens inside).

pub mod descriptor;
pub mod detect;
pub mod extract;
mod fastmath;
pub mod options;
pub mod orientation;
pub mod scale_space;

use std::path::PathBuf;
use std::sync::Arc;

use gluemap_core::pipeline::stages::{FeatureExtractor, Features, GrayImage, StageError};

pub use options::{Normalization, SiftOptions};

/// Why an extraction could not run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SiftError {
    #[error("invalid SIFT options: {0}")]
    InvalidOptions(String),
    #[error("invalid image: {0}")]
    InvalidImage(String),
    #[error("cannot create the SIFT thread pool: {0}")]
    ThreadPool(String),
}

/// The SIFT extractor (COLMAP CPU SIFT). Cheap to share between threads.
#[derive(Debug, Clone)]
pub struct Sift {
    options: SiftOptions,
    pool: Option<Arc<rayon::ThreadPool>>,
    /// Image buffers reused across extractions (see [`Sift::release_buffers`]).
    buffers: Arc<scale_space::BufferPool>,
}

impl Sift {
    /// An extractor with the given options. With `num_threads > 0` it owns a rayon pool of that
    /// size; otherwise it runs on the caller's pool.
    ///
    /// # Panics
    /// Never; invalid options and pool failures are reported by [`Sift::try_new`] and, for `new`,
    /// at extraction time.
    pub fn new(options: SiftOptions) -> Self {
        match Self::try_new(options.clone()) {
            Ok(s) => s,
            Err(_) => Self { options, pool: None, buffers: Arc::default() },
        }
    }

    /// Like [`Sift::new`] but reports invalid options and thread-pool failures immediately.
    pub fn try_new(options: SiftOptions) -> Result<Self, SiftError> {
        options.validate()?;
        let pool = if options.num_threads > 0 {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(options.num_threads as usize)
                .thread_name(|i| format!("sift-{i}"))
                .build()
                .map_err(|e| SiftError::ThreadPool(e.to_string()))?;
            Some(Arc::new(pool))
        } else {
            None
        };
        Ok(Self { options, pool, buffers: Arc::default() })
    }

    pub fn options(&self) -> &SiftOptions {
        &self.options
    }

    /// Extracts features from a row-major single-channel image with values in [0, 1] (COLMAP: the
    /// 8-bit grey image divided by 255).
    pub fn extract_features(&self, width: usize, height: usize, data: &[f32]) -> Result<Features, SiftError> {
        let run = || extract::extract(width, height, data, &self.options, &self.buffers);
        match &self.pool {
            Some(pool) => pool.install(run),
            None => run(),
        }
    }

    /// Frees the image buffers kept for reuse. An extractor keeps the buffers of its extractions
    /// (up to 24, about the working set of two concurrent extractions: ~1 GB each at 3200 px) so
    /// that the next image does not page-fault fresh memory; clones share them.
    pub fn release_buffers(&self) {
        self.buffers.clear();
    }

    /// Extracts features from a [`GrayImage`].
    pub fn extract_gray(&self, image: &GrayImage) -> Result<Features, SiftError> {
        self.extract_features(image.width as usize, image.height as usize, &image.data)
    }
}

impl Default for Sift {
    fn default() -> Self {
        Self::new(SiftOptions::default())
    }
}

impl FeatureExtractor for Sift {
    fn name(&self) -> &str {
        "sift"
    }

    fn extract(&self, image: &GrayImage) -> Result<Features, StageError> {
        self.extract_gray(image).map_err(|e| match e {
            SiftError::InvalidImage(message) => StageError::BadInput { path: PathBuf::from("<gray image>"), message },
            other => StageError::Failed { stage: "sift", message: other.to_string() },
        })
    }
}

/// Registers `sift` as the built-in feature extractor (idempotent); it reads `[features]`.
pub fn register_builtin() {
    gluemap_core::plugin::register_builtin(gluemap_core::plugin::BuiltinPlugin {
        name: "sift",
        description: "SIFT with COLMAP's features (Rust, CPU)",
        factory: gluemap_core::plugin::BuiltinFactory::FeatureExtractor(create_from_config),
    });
}

/// SIFT from `[features]`; extraction runs on the caller's rayon pool.
fn create_from_config(
    cfg: &gluemap_core::pipeline::config::PipelineConfig,
) -> Result<Box<dyn FeatureExtractor>, gluemap_core::plugin::PluginError> {
    let f = &cfg.features;
    let options = SiftOptions {
        max_num_features: f.max_num_features as usize,
        first_octave: f.first_octave,
        octave_resolution: f.num_octave_levels as usize,
        peak_threshold: f.peak_threshold,
        edge_threshold: f.edge_threshold,
        max_num_orientations: f.max_num_orientations as usize,
        max_image_size: f.max_image_size as usize,
        num_threads: 0,
        ..SiftOptions::default()
    };
    Sift::try_new(options)
        .map(|s| Box::new(s) as Box<dyn FeatureExtractor>)
        .map_err(|e| gluemap_core::plugin::PluginError::Create { name: "sift".into(), message: e.to_string() })
}
