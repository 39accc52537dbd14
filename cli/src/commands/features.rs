//! `gluemap features --images DIR --database DB`: SIFT keypoints and descriptors of every image
//! into a COLMAP database, as pycolmap 4.2.1's `extract_features` writes them — a thin wrapper
//! over the pipeline's `features` stage (`gluemap_pipeline::features::extract_features`).
//!
//! * Images: the files under `DIR` (recursively) with a JPEG/PNG/TIFF extension, or the names
//!   listed in `--image-list`; names are relative to `DIR` with `/` separators and processed in
//!   sorted order (COLMAP's `ImageReader`), so image ids follow the sorted names.
//! * Per image (COLMAP's `ImageReader` defaults): a camera of `--camera-model` (SIMPLE_RADIAL)
//!   with focal length = the EXIF focal length (then `prior_focal_length = 1`) or
//!   `1.2 · max(w, h)`, principal point at the centre; one trivial rig per camera and one frame
//!   per image (pycolmap 4.2.1 writes the same). `--camera-mode single` shares the first image's
//!   camera, `per-folder` one camera per sub-folder.
//! * Keypoints are COLMAP's 6-column affine rows `(x, y, a11, a12, a21, a22)` with
//!   `a11 = s·cos θ, a12 = −s·sin θ, a21 = s·sin θ, a22 = s·cos θ` (`FeatureKeypoint(x, y, scale,
//!   orientation)`); descriptors are SIFT `u8` rows.
//! * Resumable: images already in the database with keypoints are skipped. Each image's rows
//!   (camera, rig, frame, image, keypoints, descriptors) are written in one transaction, so an
//!   interrupted run leaves a consistent database.
//! * Bad images (unreadable, not an image, truncated, too small/large) are skipped and listed
//!   in one warning at the end (exit 0), or with `--on-bad-image stop` the run stops at the
//!   first one (exit 2, naming it; nothing of that image is written).
//! * `--extractor NAME` picks the feature-extractor plugin by name (the pipeline's registry:
//!   `sift`, or a `.so` from `--load`, created from `--extractor-options`, a TOML table, as
//!   `[features] options`).

use std::path::PathBuf;
use std::time::Instant;

use clap::{Args, ValueEnum};
use gluemap_core::pipeline::config::PipelineConfig;
use gluemap_core::plugin::PluginRegistry;
use gluemap_core::scene::CameraModelId;
use gluemap_pipeline::features::{self as stage, FeatureExtractionOptions};
use gluemap_pipeline::image_list::{list_images, read_image_list};
use gluemap_pipeline::progress::Progress;

use crate::exit::{CliError, InputContext};

#[derive(Args, Debug)]
pub struct FeaturesArgs {
    /// Folder of input images (searched recursively).
    #[arg(long, value_name = "DIR")]
    images: PathBuf,
    /// COLMAP database to create or extend.
    #[arg(long, value_name = "DB")]
    database: PathBuf,
    /// Camera model of new cameras (COLMAP name).
    #[arg(long, default_value = "SIMPLE_RADIAL")]
    camera_model: String,
    /// One camera per image, one for all images, one per sub-folder, or one per image size.
    #[arg(long, value_enum, default_value_t = CameraMode::PerImage)]
    camera_mode: CameraMode,
    /// Known intrinsics of new cameras, comma-separated in the model's order (COLMAP's camera_params).
    #[arg(long, default_value = "")]
    camera_params: String,
    /// Folder of masks: <masks>/<image name>.png; keypoints on 0 pixels are dropped.
    #[arg(long, value_name = "DIR")]
    masks: Option<PathBuf>,
    /// Feature-extractor plugin: sift (built in) or the name of a plugin from `--load`.
    #[arg(long, default_value = "sift")]
    extractor: String,
    /// The extractor plugin's options, a TOML table as `[features] options`, e.g. 'max_num_features = 2048'.
    #[arg(long, value_name = "TOML", default_value = "")]
    extractor_options: String,
    /// Plugin libraries (.so) to load, as `[plugins] load` in a pipeline config (repeatable).
    #[arg(long, value_name = "FILE")]
    load: Vec<PathBuf>,
    /// Maximum number of features per image (COLMAP's SiftExtraction.max_num_features).
    #[arg(long, default_value_t = 8192)]
    max_num_features: usize,
    /// Images larger than this (longest side, px) are downscaled for extraction; keypoints are
    /// stored in original pixels.
    #[arg(long, default_value_t = 3200)]
    max_image_size: usize,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// What to do with an image that cannot be read.
    #[arg(long, value_enum, default_value_t = OnBadImage::Skip)]
    on_bad_image: OnBadImage,
    /// Only these images: a text file with one name (relative to --images) per line.
    #[arg(long, value_name = "FILE")]
    image_list: Option<PathBuf>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum CameraMode {
    PerImage,
    Single,
    PerFolder,
    /// One camera per image size.
    Shared,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum OnBadImage {
    Skip,
    Stop,
}

pub fn run(args: FeaturesArgs) -> Result<(), CliError> {
    let start = Instant::now();
    if !args.images.is_dir() {
        return Err(CliError::input(anyhow::anyhow!("--images {}: not a directory", args.images.display())));
    }
    let model: CameraModelId = args.camera_model.parse().bad_input()?;
    if args.max_num_features == 0 || args.max_image_size == 0 {
        return Err(CliError::usage("--max-num-features and --max-image-size must be positive"));
    }
    let names = match &args.image_list {
        Some(f) => read_image_list(f).bad_input()?,
        None => list_images(&args.images).bad_input()?,
    };
    if names.is_empty() {
        return Err(CliError::input(anyhow::anyhow!(
            "--images {}: no JPEG/PNG/TIFF images found",
            args.images.display()
        )));
    }
    let mut cfg = PipelineConfig::default();
    cfg.features.max_num_features = args.max_num_features as u32;
    cfg.features.max_image_size = args.max_image_size as u32;
    let options = FeatureExtractionOptions {
        camera_model: model,
        camera_mode: match args.camera_mode {
            CameraMode::PerImage => stage::CameraMode::PerImage,
            CameraMode::Single => stage::CameraMode::Single,
            CameraMode::PerFolder => stage::CameraMode::PerFolder,
            CameraMode::Shared => stage::CameraMode::PerSize,
        },
        camera_params: stage::parse_camera_params(&args.camera_params, model)
            .map_err(|e| CliError::usage(&format!("--camera-params: {e}")))?,
        masks: args.masks.clone(),
        on_bad_image: match args.on_bad_image {
            OnBadImage::Skip => stage::OnBadImage::Skip,
            OnBadImage::Stop => stage::OnBadImage::Stop,
        },
        ..FeatureExtractionOptions::default()
    };
    if let Some(m) = &args.masks {
        if !m.is_dir() {
            return Err(CliError::input(anyhow::anyhow!("--masks {}: not a directory", m.display())));
        }
    }
    cfg.features.extractor = args.extractor.clone();
    cfg.features.options = toml::from_str(&args.extractor_options)
        .map_err(|e| CliError::usage(&format!("--extractor-options: not a TOML table: {e}")))?;
    let registry = PluginRegistry::with_dynamic(&args.load, std::path::Path::new(".")).bad_input()?;
    let extractor = registry.create_feature_extractor(&cfg.features.extractor, &cfg).bad_input()?;
    let threads =
        args.threads.unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)).max(1);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().failed()?;
    let summary = pool
        .install(|| {
            let db = stage::open_or_create_database(&args.database)?;
            let summary =
                stage::extract_features(&db, &args.images, &names, extractor.as_ref(), &options, &Progress::default())?;
            db.close().map_err(|e| gluemap_pipeline::PipelineError::failed("features", e))?;
            Ok(summary)
        })
        .map_err(pipeline_error)?;
    tracing::info!(
        "features: {} images: {} extracted ({} keypoints), {} already in the database, {} bad; {:.1} s",
        summary.num_images,
        summary.extracted,
        summary.num_keypoints,
        summary.already_in_database,
        summary.bad_images.len(),
        start.elapsed().as_secs_f64()
    );
    if !summary.bad_images.is_empty() {
        let list: Vec<String> = summary.bad_images.iter().map(|(n, r)| format!("  {n}: {r}")).collect();
        tracing::warn!("skipped {} bad image(s) (nothing was written for them):\n{}", list.len(), list.join("\n"));
    }
    Ok(())
}

/// A pipeline error with its exit code.
pub fn pipeline_error(e: gluemap_pipeline::PipelineError) -> CliError {
    if e.is_bad_input() {
        CliError::input(e)
    } else {
        CliError::failure(e)
    }
}
