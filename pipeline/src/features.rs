//! Stage `features`: keypoints and descriptors of every image into the COLMAP database, as
//! pycolmap 4.2.1's `extract_features` writes them (`gluemap features` is a thin wrapper).
//!
//! * Images are processed in sorted-name order ([`crate::image_list`]), so image ids follow it.
//! * Per new camera (COLMAP's `ImageReader` defaults): a camera of the configured model with
//!   focal length = the EXIF focal length (then `has_prior_focal_length`) or
//!   `1.2 · max(w, h)`, principal point at the centre — or the user's known parameters
//!   ([`FeatureExtractionOptions::camera_params`], also a prior). One trivial rig per camera and
//!   one frame per image. [`CameraMode`] decides which images share a camera.
//! * Keypoints are COLMAP's 6-column affine rows `(x, y, a11, a12, a21, a22)` with
//!   `a11 = s·cos θ, a12 = −s·sin θ, a21 = s·sin θ, a22 = s·cos θ`; descriptors are `u8` rows.
//! * Masks (COLMAP's convention): `<masks>/<image name>.png`, same size as the image; keypoints
//!   on a pixel whose mask value is 0 are dropped. An image without a mask file is not masked.
//! * Resumable: images already in the database with keypoints are skipped. Each image's rows
//!   (camera, rig, frame, image, keypoints, descriptors) are written in one transaction, so an
//!   interrupted run leaves a consistent database.
//! * Bad images (unreadable, not an image, truncated, too small/large, size clash with a shared
//!   camera) are skipped and returned in [`FeatureSummary::bad_images`], or with
//!   [`OnBadImage::Stop`] the run stops at the first one (bad input, nothing of it written).

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::mpsc::sync_channel;

use gluemap_core::pipeline::stages::{FeatureExtractor, Features, ImageFile};
use gluemap_core::scene::{Camera, CameraId, CameraModelId, ImageId, RigId, SensorId};
use gluemap_interop::database::{Database, DbError, Descriptors, ImageRow, Keypoints};
use gluemap_interop::images::{read_image, DecodeLimits, ExifInfo};
use rayon::prelude::*;

use crate::error::{PipelineError, ResultExt};
use crate::progress::Progress;

/// COLMAP's `ImageReaderOptions::default_focal_length_factor`.
pub const DEFAULT_FOCAL_LENGTH_FACTOR: f64 = 1.2;

const STAGE: &str = "features";

/// Which images share a camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CameraMode {
    /// One camera per image (COLMAP's PER_IMAGE).
    PerImage,
    /// One camera for all images (COLMAP's SINGLE); an image of another size is a bad image.
    Single,
    /// One camera per sub-folder (COLMAP's PER_FOLDER).
    PerFolder,
    /// One camera per image size (`[features] intrinsics_mode = "shared"`).
    PerSize,
}

impl CameraMode {
    /// From `[features] intrinsics_mode` / `--camera-mode`.
    pub fn parse(s: &str) -> Result<Self, String> {
        match s {
            "per-image" | "per_image" => Ok(Self::PerImage),
            "single" => Ok(Self::Single),
            "per-folder" | "per_folder" => Ok(Self::PerFolder),
            "shared" | "per-size" => Ok(Self::PerSize),
            other => Err(format!("unknown camera mode '{other}' (shared, single, per-folder, per-image)")),
        }
    }
}

/// What to do with an image that cannot be read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OnBadImage {
    Skip,
    Stop,
}

#[derive(Debug, Clone)]
pub struct FeatureExtractionOptions {
    pub camera_model: CameraModelId,
    pub camera_mode: CameraMode,
    /// Known intrinsics for new cameras (COLMAP's `ImageReaderOptions::camera_params`), in the
    /// model's parameter order; they are a prior (`has_prior_focal_length`).
    pub camera_params: Option<Vec<f64>>,
    pub masks: Option<PathBuf>,
    pub on_bad_image: OnBadImage,
    pub limits: DecodeLimits,
}

impl Default for FeatureExtractionOptions {
    fn default() -> Self {
        Self {
            camera_model: CameraModelId::SimpleRadial,
            camera_mode: CameraMode::PerImage,
            camera_params: None,
            masks: None,
            on_bad_image: OnBadImage::Skip,
            limits: DecodeLimits::default(),
        }
    }
}

/// What the stage did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FeatureSummary {
    pub num_images: usize,
    pub extracted: usize,
    pub already_in_database: usize,
    pub num_keypoints: usize,
    pub masked_keypoints: usize,
    /// `(name, reason)` of every image that was skipped.
    pub bad_images: Vec<(String, String)>,
}

/// Parses COLMAP's comma-separated `camera_params` string ("" = none) for `model`.
pub fn parse_camera_params(text: &str, model: CameraModelId) -> Result<Option<Vec<f64>>, String> {
    let text = text.trim();
    if text.is_empty() {
        return Ok(None);
    }
    let params: Result<Vec<f64>, _> = text.split(',').map(|v| v.trim().parse::<f64>()).collect();
    let params = params.map_err(|e| format!("camera_params '{text}': {e}"))?;
    if params.len() != model.num_params() || params.iter().any(|v| !v.is_finite()) {
        return Err(format!(
            "camera_params '{text}': {model} needs {} finite values ({})",
            model.num_params(),
            model.param_names().join(", ")
        ));
    }
    Ok(Some(params))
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
    masked: usize,
}

/// Drops the keypoints (and their descriptors) on mask pixels with value 0.
fn apply_mask(features: &mut Features, mask: &gluemap_core::pipeline::stages::GrayImage) -> usize {
    let dim = features.descriptor_dim;
    let before = features.keypoints.len();
    let mut keep_kp = Vec::with_capacity(before);
    let mut keep_desc = Vec::with_capacity(features.descriptors.len());
    for (i, k) in features.keypoints.iter().enumerate() {
        // COLMAP pixel (x, y) lies in the pixel with index (floor(x), floor(y)).
        let (col, row) = (k.xy.x.floor() as i64, k.xy.y.floor() as i64);
        let inside = col >= 0 && row >= 0 && (col as u32) < mask.width && (row as u32) < mask.height;
        let keep = inside && mask.data[row as usize * mask.width as usize + col as usize] > 0.0;
        if keep {
            keep_kp.push(*k);
            keep_desc.extend_from_slice(&features.descriptors[i * dim..(i + 1) * dim]);
        }
    }
    features.keypoints = keep_kp;
    features.descriptors = keep_desc;
    before - features.keypoints.len()
}

fn extract_one(
    root: &Path,
    name: &str,
    extractor: &dyn FeatureExtractor,
    options: &FeatureExtractionOptions,
) -> Result<Extracted, String> {
    let path = root.join(name);
    let img = read_image(&path, &options.limits).map_err(|e| e.to_string())?;
    let mut features = extractor
        .extract_file(&img.gray, &ImageFile { name, path: &path })
        .map_err(|e| format!("{}: feature extraction failed: {e}", path.display()))?;
    let n = features.keypoints.len();
    if features.descriptor_dim == 0 || features.descriptors.len() != n * features.descriptor_dim {
        return Err(format!(
            "{}: the extractor returned {n} keypoints but {} descriptor bytes of dimension {}",
            path.display(),
            features.descriptors.len(),
            features.descriptor_dim
        ));
    }
    let mut masked = 0;
    if let Some(masks) = &options.masks {
        let mask_path = masks.join(format!("{name}.png"));
        if mask_path.is_file() {
            let mask = read_image(&mask_path, &options.limits).map_err(|e| format!("mask: {e}"))?;
            if (mask.gray.width, mask.gray.height) != (img.gray.width, img.gray.height) {
                return Err(format!(
                    "mask {} is {}x{} px but the image is {}x{}",
                    mask_path.display(),
                    mask.gray.width,
                    mask.gray.height,
                    img.gray.width,
                    img.gray.height
                ));
            }
            masked = apply_mask(&mut features, &mask.gray);
        }
    }
    Ok(Extracted { width: img.gray.width, height: img.gray.height, exif: img.exif, features, masked })
}

/// Cameras shared between images, keyed by folder / size ("" for single).
struct CameraPolicy<'a> {
    options: &'a FeatureExtractionOptions,
    shared: HashMap<String, (Camera, RigId)>,
}

impl CameraPolicy<'_> {
    fn key(&self, name: &str, width: u64, height: u64) -> Option<String> {
        match self.options.camera_mode {
            CameraMode::PerImage => None,
            CameraMode::Single => Some(String::new()),
            CameraMode::PerFolder => Some(name.rsplit_once('/').map(|(d, _)| d.to_string()).unwrap_or_default()),
            CameraMode::PerSize => Some(format!("{width}x{height}")),
        }
    }

    /// A new camera for an image of this size (COLMAP's `ImageReader` defaults).
    fn new_camera(&self, width: u32, height: u32, exif: &ExifInfo) -> Camera {
        let model = self.options.camera_model;
        if let Some(params) = &self.options.camera_params {
            let mut cam = Camera::new(0, model, 1.0, width as u64, height as u64);
            cam.params = params.clone();
            cam.has_prior_focal_length = true;
            return cam;
        }
        let (focal, prior) = match exif.focal_length_px {
            Some(f) if f.is_finite() && f > 0.0 => (f, true),
            _ => (DEFAULT_FOCAL_LENGTH_FACTOR * width.max(height) as f64, false),
        };
        let mut cam = Camera::new(0, model, focal, width as u64, height as u64);
        cam.has_prior_focal_length = prior;
        cam
    }
}

/// Writes one image's rows in one transaction; the inner error is a bad-image reason.
fn write_image(
    db: &Database,
    policy: &mut CameraPolicy<'_>,
    name: &str,
    existing: Option<&ImageRow>,
    ex: &Extracted,
) -> Result<Result<ImageId, String>, DbError> {
    let key = policy.key(name, ex.width as u64, ex.height as u64);
    if let (Some(k), None) = (&key, existing) {
        if let Some((cam, _)) = policy.shared.get(k) {
            if (cam.width, cam.height) != (ex.width as u64, ex.height as u64) {
                return Ok(Err(format!(
                    "the image is {}x{} px but the shared camera {} is {}x{} ({:?} cameras)",
                    ex.width, ex.height, cam.camera_id, cam.width, cam.height, policy.options.camera_mode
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

/// Opens a current-schema database, or creates it (the parent folder must exist).
pub fn open_or_create_database(path: &Path) -> Result<Database, PipelineError> {
    if path.exists() {
        let db = Database::open(path).bad_input()?;
        if !db.schema().is_current() {
            return Err(PipelineError::bad(format!(
                "{}: the database has the {} schema; convert it first with `gluemap db import`",
                path.display(),
                db.version()
            )));
        }
        Ok(db)
    } else {
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            if !parent.is_dir() {
                return Err(PipelineError::bad(format!(
                    "database {}: the folder {} does not exist",
                    path.display(),
                    parent.display()
                )));
            }
        }
        Database::create(path).bad_input()
    }
}

/// Extracts the features of `names` (relative to `images_dir`) into `db` on the current rayon
/// pool (see the module documentation).
pub fn extract_features(
    db: &Database,
    images_dir: &Path,
    names: &[String],
    extractor: &dyn FeatureExtractor,
    options: &FeatureExtractionOptions,
    progress: &Progress,
) -> Result<FeatureSummary, PipelineError> {
    let existing: BTreeMap<String, ImageRow> =
        db.read_all_images().failed_in(STAGE)?.into_iter().map(|r| (r.name.clone(), r)).collect();
    let mut policy = CameraPolicy { options, shared: HashMap::new() };
    if options.camera_mode != CameraMode::PerImage && !existing.is_empty() {
        // Resuming: shared cameras (and their rigs) come from the images already written.
        let cams: HashMap<CameraId, Camera> =
            db.read_all_cameras().failed_in(STAGE)?.into_iter().map(|c| (c.camera_id, c)).collect();
        let rigs = db.read_all_rigs().failed_in(STAGE)?;
        for row in existing.values() {
            let rig = rigs.iter().find(|r| r.ref_sensor_id == SensorId::camera(row.camera_id));
            if let (Some(cam), Some(rig)) = (cams.get(&row.camera_id), rig) {
                if let Some(k) = policy.key(&row.name, cam.width, cam.height) {
                    policy.shared.entry(k).or_insert_with(|| (cam.clone(), rig.rig_id));
                }
            }
        }
    }
    let mut summary = FeatureSummary { num_images: names.len(), ..Default::default() };
    let mut todo: Vec<(String, Option<ImageRow>)> = Vec::new();
    for name in names {
        match existing.get(name) {
            Some(row) if db.num_keypoints_for_image(row.image_id).failed_in(STAGE)?.is_some() => {
                summary.already_in_database += 1
            }
            row => todo.push((name.clone(), row.cloned())),
        }
    }

    let bar = progress.bar("features", todo.len() as u64, "images");
    let threads = rayon::current_num_threads().max(1);
    // Bounded in-flight memory: chunks of 2·threads images; at most one chunk waits for the writer.
    let chunk = (2 * threads).max(2);
    let mut stop_error: Option<PipelineError> = None;
    std::thread::scope(|scope| -> Result<(), PipelineError> {
        let (tx, rx) = sync_channel::<Vec<Result<Extracted, String>>>(1);
        let todo_ref = &todo;
        let current = rayon::current_num_threads();
        let pool = rayon::ThreadPoolBuilder::new().num_threads(current).build().failed_in(STAGE)?;
        scope.spawn(move || {
            for part in todo_ref.chunks(chunk) {
                let results: Vec<Result<Extracted, String>> = pool.install(|| {
                    part.par_iter()
                        .with_max_len(1)
                        .map(|(name, _)| extract_one(images_dir, name, extractor, options))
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
                    Ok(ex) => match write_image(db, &mut policy, name, row.as_ref(), &ex).failed_in(STAGE)? {
                        Ok(_) => {
                            summary.extracted += 1;
                            summary.num_keypoints += ex.features.keypoints.len();
                            summary.masked_keypoints += ex.masked;
                            Ok(())
                        }
                        Err(reason) => Err(reason),
                    },
                    Err(reason) => Err(reason),
                };
                bar.inc(1);
                if let Err(reason) = outcome {
                    if options.on_bad_image == OnBadImage::Stop {
                        stop_error = Some(PipelineError::bad(format!("bad image {name}: {reason}")));
                        return Ok(()); // dropping rx stops the producer
                    }
                    summary.bad_images.push((name.clone(), reason));
                }
            }
        }
        Ok(())
    })?;
    bar.finish();
    if let Some(e) = stop_error {
        return Err(e);
    }
    Ok(summary)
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
    }

    #[test]
    fn camera_defaults_follow_colmaps_image_reader() {
        let options = FeatureExtractionOptions { camera_mode: CameraMode::PerFolder, ..Default::default() };
        let p = CameraPolicy { options: &options, shared: HashMap::new() };
        let c = p.new_camera(1536, 1024, &ExifInfo::default());
        assert_eq!(c.params, vec![1.2 * 1536.0, 768.0, 512.0, 0.0]);
        assert!(!c.has_prior_focal_length);
        let c = p.new_camera(100, 50, &ExifInfo { focal_length_px: Some(90.0), orientation: None });
        assert!(c.has_prior_focal_length && c.params[0] == 90.0);
        assert_eq!(p.key("a/b/c.jpg", 1, 1).as_deref(), Some("a/b"));
        assert_eq!(p.key("c.jpg", 1, 1).as_deref(), Some(""));
        let sized = FeatureExtractionOptions { camera_mode: CameraMode::PerSize, ..Default::default() };
        let p = CameraPolicy { options: &sized, shared: HashMap::new() };
        assert_eq!(p.key("x/c.jpg", 640, 480).as_deref(), Some("640x480"));
    }

    #[test]
    fn known_camera_params_are_parsed_and_checked() {
        let m = CameraModelId::SimpleRadial;
        assert_eq!(parse_camera_params("", m).unwrap(), None);
        assert_eq!(parse_camera_params("500, 320,240, 0.01", m).unwrap(), Some(vec![500.0, 320.0, 240.0, 0.01]));
        assert!(parse_camera_params("500,320", m).is_err());
        assert!(parse_camera_params("a,b,c,d", m).is_err());
    }

    #[test]
    fn mask_drops_keypoints_on_zero_pixels() {
        use gluemap_core::pipeline::stages::{GrayImage, Keypoint};
        use nalgebra::Vector2;
        let kp = |x: f32, y: f32| Keypoint { xy: Vector2::new(x, y), scale: 1.0, orientation: 0.0 };
        let mut f = Features {
            keypoints: vec![kp(0.5, 0.5), kp(1.5, 0.5), kp(5.0, 5.0)],
            descriptor_dim: 2,
            descriptors: vec![1, 1, 2, 2, 3, 3],
        };
        let mask = GrayImage { width: 2, height: 1, data: vec![0.0, 1.0] };
        assert_eq!(apply_mask(&mut f, &mask), 2);
        assert_eq!(f.keypoints.len(), 1);
        assert_eq!(f.descriptors, vec![2, 2]);
    }
}
