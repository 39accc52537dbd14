//! `gluemap features --images DIR --database DB`: SIFT keypoints and descriptors of every image
//! into a COLMAP database, as pycolmap 4.2.1's `extract_features` writes them.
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

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::mpsc::sync_channel;
use std::time::Instant;

use clap::{Args, ValueEnum};
use gluemap_core::pipeline::stages::{FeatureExtractor, Features};
use gluemap_core::scene::{Camera, CameraId, CameraModelId, ImageId, RigId, SensorId};
use gluemap_interop::database::{Database, DbError, Descriptors, ImageRow, Keypoints};
use gluemap_interop::images::{has_image_extension, read_image, DecodeLimits, ExifInfo};
use gluemap_sift::{Sift, SiftOptions};
use rayon::prelude::*;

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
    /// One camera per image, one for all images, or one per sub-folder.
    #[arg(long, value_enum, default_value_t = CameraMode::PerImage)]
    camera_mode: CameraMode,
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
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum OnBadImage {
    Skip,
    Stop,
}

/// COLMAP's `ImageReaderOptions::default_focal_length_factor`.
pub const DEFAULT_FOCAL_LENGTH_FACTOR: f64 = 1.2;

/// The images under `dir` with an image extension, as sorted relative names with `/`.
pub fn list_images(dir: &Path) -> Result<Vec<String>, CliError> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let rd =
            std::fs::read_dir(&d).map_err(|e| CliError::input(anyhow::anyhow!("cannot list {}: {e}", d.display())))?;
        for entry in rd {
            let entry = entry.map_err(|e| CliError::input(anyhow::anyhow!("cannot list {}: {e}", d.display())))?;
            let path = entry.path();
            let ft = entry.file_type().map_err(|e| CliError::input(anyhow::anyhow!("{}: {e}", path.display())))?;
            if ft.is_dir() || (ft.is_symlink() && path.is_dir()) {
                stack.push(path);
            } else if has_image_extension(&path) {
                out.push(relative_name(dir, &path)?);
            }
        }
    }
    out.sort();
    Ok(out)
}

fn relative_name(root: &Path, path: &Path) -> Result<String, CliError> {
    let rel = path
        .strip_prefix(root)
        .map_err(|_| CliError::input(anyhow::anyhow!("{} is outside {}", path.display(), root.display())))?;
    let parts: Option<Vec<&str>> = rel.components().map(|c| c.as_os_str().to_str()).collect();
    match parts {
        Some(p) => Ok(p.join("/")),
        None => Err(CliError::input(anyhow::anyhow!("{}: the file name is not valid UTF-8", path.display()))),
    }
}

/// Names from an `--image-list` file: one per line, blank lines and `#` comments ignored.
fn read_image_list(file: &Path) -> Result<Vec<String>, CliError> {
    let text = std::fs::read_to_string(file)
        .map_err(|e| CliError::input(anyhow::anyhow!("--image-list {}: {e}", file.display())))?;
    let mut names: Vec<String> = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(|l| l.replace('\\', "/"))
        .collect();
    names.sort();
    names.dedup();
    Ok(names)
}

/// COLMAP's keypoint row `(x, y, a11, a12, a21, a22)` of a keypoint with scale `s`, orientation θ.
pub fn affine_row(x: f32, y: f32, scale: f32, orientation: f32) -> [f32; 6] {
    let (sin, cos) = orientation.sin_cos();
    [x, y, scale * cos, -scale * sin, scale * sin, scale * cos]
}

fn keypoints_of(features: &Features) -> Keypoints {
    let mut data = Vec::with_capacity(features.keypoints.len() * 6);
    for k in &features.keypoints {
        data.extend_from_slice(&affine_row(k.xy.x, k.xy.y, k.scale, k.orientation));
    }
    Keypoints { rows: features.keypoints.len(), cols: 6, data }
}

/// What a worker produced for one image.
struct Extracted {
    width: u32,
    height: u32,
    exif: ExifInfo,
    features: Features,
}

/// A bad image: its name and why.
struct BadImage {
    name: String,
    reason: String,
}

fn extract_one(
    root: &Path,
    name: &str,
    extractor: &dyn FeatureExtractor,
    limits: &DecodeLimits,
) -> Result<Extracted, String> {
    let path = root.join(name);
    let img = read_image(&path, limits).map_err(|e| e.to_string())?;
    let features =
        extractor.extract(&img.gray).map_err(|e| format!("{}: feature extraction failed: {e}", path.display()))?;
    let n = features.keypoints.len();
    if features.descriptor_dim == 0 || features.descriptors.len() != n * features.descriptor_dim {
        return Err(format!(
            "{}: the extractor returned {n} keypoints but {} descriptor bytes of dimension {}",
            path.display(),
            features.descriptors.len(),
            features.descriptor_dim
        ));
    }
    Ok(Extracted { width: img.gray.width, height: img.gray.height, exif: img.exif, features })
}

/// Cameras shared between images (`single` / `per-folder` modes), keyed by folder ("" for single).
struct CameraPolicy {
    mode: CameraMode,
    model: CameraModelId,
    /// Shared cameras with their trivial rig.
    shared: HashMap<String, (Camera, RigId)>,
}

impl CameraPolicy {
    fn key(&self, name: &str) -> Option<String> {
        match self.mode {
            CameraMode::PerImage => None,
            CameraMode::Single => Some(String::new()),
            CameraMode::PerFolder => Some(name.rsplit_once('/').map(|(d, _)| d.to_string()).unwrap_or_default()),
        }
    }

    /// A new camera for an image of this size (COLMAP's `ImageReader` defaults).
    fn new_camera(&self, width: u32, height: u32, exif: &ExifInfo) -> Camera {
        let (focal, prior) = match exif.focal_length_px {
            Some(f) if f.is_finite() && f > 0.0 => (f, true),
            _ => (DEFAULT_FOCAL_LENGTH_FACTOR * width.max(height) as f64, false),
        };
        let mut cam = Camera::new(0, self.model, focal, width as u64, height as u64);
        cam.has_prior_focal_length = prior;
        cam
    }
}

/// Writes one image's rows in one transaction; returns its id.
fn write_image(
    db: &Database,
    policy: &mut CameraPolicy,
    name: &str,
    existing: Option<&ImageRow>,
    ex: &Extracted,
) -> Result<Result<ImageId, String>, DbError> {
    let key = policy.key(name);
    if let (Some(k), None) = (&key, existing) {
        if let Some((cam, _)) = policy.shared.get(k) {
            if (cam.width, cam.height) != (ex.width as u64, ex.height as u64) {
                return Ok(Err(format!(
                    "{name}: the image is {}x{} px but the shared camera {} is {}x{} (--camera-mode {:?})",
                    ex.width, ex.height, cam.camera_id, cam.width, cam.height, policy.mode
                )));
            }
        }
    }
    let keypoints = keypoints_of(&ex.features);
    let descriptors =
        Descriptors::sift(ex.features.keypoints.len(), ex.features.descriptor_dim, ex.features.descriptors.clone())
            .map_err(|e| DbError::InvalidInput {
                path: db.path().to_path_buf(),
                table: "descriptors",
                key: name.to_string(),
                source: Box::new(e),
            })?;
    let mut new_shared: Option<(String, (Camera, RigId))> = None;
    let image_id = db.transaction(|db| {
        let image_id = match existing {
            Some(row) => row.image_id,
            None => {
                let shared = key.as_ref().and_then(|k| policy.shared.get(k));
                let (camera_id, rig_id) = match shared {
                    Some((cam, rig_id)) => (cam.camera_id, *rig_id),
                    None => {
                        let mut cam = policy.new_camera(ex.width, ex.height, &ex.exif);
                        cam.camera_id = db.add_camera(&cam)?;
                        let rig_id = db.add_rig(&Database::trivial_rig(0, cam.camera_id))?;
                        if let Some(k) = &key {
                            new_shared = Some((k.clone(), (cam.clone(), rig_id)));
                        }
                        (cam.camera_id, rig_id)
                    }
                };
                let image_id = db.add_image(name, camera_id)?;
                let row = ImageRow { image_id, name: name.to_string(), camera_id };
                db.add_frame(&Database::trivial_frame(0, rig_id, &row))?;
                image_id
            }
        };
        db.write_keypoints(image_id, &keypoints)?;
        db.write_descriptors(image_id, &descriptors)?;
        Ok(image_id)
    })?;
    if let Some((k, cam)) = new_shared {
        policy.shared.insert(k, cam);
    }
    Ok(Ok(image_id))
}

fn open_or_create(path: &Path) -> Result<Database, CliError> {
    if path.exists() {
        let db = Database::open(path).bad_input()?;
        if !db.schema().is_current() {
            return Err(CliError::input(anyhow::anyhow!(
                "{}: the database has the {} schema; convert it first with `gluemap db import`",
                path.display(),
                db.version()
            )));
        }
        Ok(db)
    } else {
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            if !parent.is_dir() {
                return Err(CliError::input(anyhow::anyhow!(
                    "--database {}: the folder {} does not exist",
                    path.display(),
                    parent.display()
                )));
            }
        }
        Database::create(path).bad_input()
    }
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
        Some(f) => read_image_list(f)?,
        None => list_images(&args.images)?,
    };
    if names.is_empty() {
        return Err(CliError::input(anyhow::anyhow!(
            "--images {}: no JPEG/PNG/TIFF images found",
            args.images.display()
        )));
    }
    let db = open_or_create(&args.database)?;

    // Resume: skip images that already have keypoints; reuse rows without them.
    let existing: BTreeMap<String, ImageRow> =
        db.read_all_images().failed()?.into_iter().map(|r| (r.name.clone(), r)).collect();
    let mut policy = CameraPolicy { mode: args.camera_mode, model, shared: HashMap::new() };
    if args.camera_mode != CameraMode::PerImage && !existing.is_empty() {
        // Resuming: shared cameras (and their rigs) come from the images already written.
        let cams: HashMap<CameraId, Camera> =
            db.read_all_cameras().failed()?.into_iter().map(|c| (c.camera_id, c)).collect();
        let rigs = db.read_all_rigs().failed()?;
        for row in existing.values() {
            let rig = rigs.iter().find(|r| r.ref_sensor_id == SensorId::camera(row.camera_id));
            if let (Some(k), Some(cam), Some(rig)) = (policy.key(&row.name), cams.get(&row.camera_id), rig) {
                policy.shared.entry(k).or_insert_with(|| (cam.clone(), rig.rig_id));
            }
        }
    }
    let mut todo: Vec<(String, Option<ImageRow>)> = Vec::new();
    let mut skipped = 0usize;
    for name in &names {
        match existing.get(name) {
            Some(row) if db.num_keypoints_for_image(row.image_id).failed()?.is_some() => skipped += 1,
            row => todo.push((name.clone(), row.cloned())),
        }
    }

    let threads =
        args.threads.unwrap_or_else(|| std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)).max(1);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().failed()?;
    // SIFT runs on the caller's (this) pool: image-level and in-image parallelism share it.
    let sift_options = SiftOptions {
        max_num_features: args.max_num_features,
        max_image_size: args.max_image_size,
        num_threads: 0,
        ..SiftOptions::default()
    };
    let extractor = Sift::try_new(sift_options).bad_input()?;
    let limits = DecodeLimits::default();

    let progress = indicatif::ProgressBar::new(todo.len() as u64);
    progress.set_style(
        indicatif::ProgressStyle::with_template("features {bar:30} {pos}/{len} images, {elapsed} (eta {eta}) {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    // Bounded in-flight memory: chunks of 2·threads images; at most one chunk waits for the writer.
    let chunk = (2 * threads).max(2);
    let mut bad: Vec<BadImage> = Vec::new();
    let mut written = 0usize;
    let mut num_keypoints = 0usize;
    let mut stop_error: Option<CliError> = None;
    std::thread::scope(|scope| -> Result<(), CliError> {
        let (tx, rx) = sync_channel::<Vec<Result<Extracted, String>>>(1);
        let root = &args.images;
        let todo_ref = &todo;
        let extractor_ref = &extractor;
        let pool_ref = &pool;
        let limits_ref = &limits;
        scope.spawn(move || {
            for part in todo_ref.chunks(chunk) {
                let results: Vec<Result<Extracted, String>> = pool_ref.install(|| {
                    part.par_iter()
                        .with_max_len(1)
                        .map(|(name, _)| extract_one(root, name, extractor_ref, limits_ref))
                        .collect()
                });
                if tx.send(results).is_err() {
                    return; // the writer stopped
                }
            }
        });
        let mut index = 0usize;
        for results in rx.iter() {
            for result in results {
                let (name, row) = &todo[index];
                index += 1;
                let outcome = match result {
                    Ok(ex) => match write_image(&db, &mut policy, name, row.as_ref(), &ex).failed()? {
                        Ok(_) => {
                            written += 1;
                            num_keypoints += ex.features.keypoints.len();
                            Ok(())
                        }
                        Err(reason) => Err(reason),
                    },
                    Err(reason) => Err(reason),
                };
                progress.inc(1);
                if let Err(reason) = outcome {
                    if args.on_bad_image == OnBadImage::Stop {
                        stop_error =
                            Some(CliError::input(anyhow::anyhow!("bad image {name}: {reason} (--on-bad-image stop)")));
                        return Ok(()); // dropping rx stops the producer
                    }
                    progress.set_message(format!("{} bad", bad.len() + 1));
                    bad.push(BadImage { name: name.clone(), reason });
                }
            }
        }
        Ok(())
    })?;
    progress.finish_and_clear();
    db.close().failed()?;
    if let Some(e) = stop_error {
        return Err(e);
    }
    tracing::info!(
        "features: {} images: {written} extracted ({num_keypoints} keypoints), {skipped} already in the database, {} bad; {:.1} s",
        names.len(),
        bad.len(),
        start.elapsed().as_secs_f64()
    );
    if !bad.is_empty() {
        let list: Vec<String> = bad.iter().map(|b| format!("  {}: {}", b.name, b.reason)).collect();
        tracing::warn!("skipped {} bad image(s) (nothing was written for them):\n{}", bad.len(), list.join("\n"));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn affine_rows_are_colmaps() {
        // pycolmap 4.2.1 writes (x, y, s cosθ, −s sinθ, s sinθ, s cosθ).
        let r = affine_row(10.0, 20.0, 2.0, std::f32::consts::FRAC_PI_2);
        assert_eq!(r[0..2], [10.0, 20.0]);
        assert!(r[2].abs() < 1e-6 && (r[3] + 2.0).abs() < 1e-6 && (r[4] - 2.0).abs() < 1e-6 && r[5].abs() < 1e-6);
        let s = (r[2] * r[5] - r[3] * r[4]).sqrt();
        assert!((s - 2.0).abs() < 1e-6);
    }

    #[test]
    fn listing_is_sorted_relative_and_filtered() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir(dir.path().join("sub")).unwrap();
        for f in ["b.jpg", "a.PNG", "sub/c.tif", "notes.txt", "db.db"] {
            std::fs::write(dir.path().join(f), b"x").unwrap();
        }
        assert_eq!(list_images(dir.path()).ok().unwrap(), vec!["a.PNG", "b.jpg", "sub/c.tif"]);
    }

    #[test]
    fn camera_defaults_follow_colmaps_image_reader() {
        let p =
            CameraPolicy { mode: CameraMode::PerFolder, model: CameraModelId::SimpleRadial, shared: HashMap::new() };
        let c = p.new_camera(1536, 1024, &ExifInfo::default());
        assert_eq!(c.params, vec![1.2 * 1536.0, 768.0, 512.0, 0.0]);
        assert!(!c.has_prior_focal_length);
        let c = p.new_camera(100, 50, &ExifInfo { focal_length_px: Some(90.0), orientation: None });
        assert!(c.has_prior_focal_length && c.params[0] == 90.0);
        assert_eq!(p.key("a/b/c.jpg").as_deref(), Some("a/b"));
        assert_eq!(p.key("c.jpg").as_deref(), Some(""));
    }
}
