//! Where the backend's ground truth comes from: poses, cameras, symmetries and z-depth.
//!
//! Two sources: a `gluemap_synth::SynthScene` (analytic depth by ray casting at any
//! resolution, `crate::analytic::AnalyticSource`) and a scene folder written by `gluemap synth`
//! ([`FolderSource`]: `DIR/gt` COLMAP model, `DIR/depth/<image name>.npy` float32 H × W).

use std::path::{Path, PathBuf};

use gluemap_core::scene::{ImageId, Reconstruction, Rigid3};

use crate::SyntheticError;
use gluemap_synth::npy::read_f32;
use gluemap_synth::{build_scene, SceneKind, SceneOptions};

/// Ground truth the simulated backend perturbs.
pub trait GroundTruthSource: Send + Sync {
    /// GT cameras and registered images (`cam_from_world`).
    fn reconstruction(&self) -> &Reconstruction;
    /// World-to-world maps under which the scene looks (nearly) the same (may be empty).
    fn symmetries(&self) -> &[Rigid3];
    /// z-depth of image `image_id` on a `width × height` grid: grid pixel `(c, r)` is the image
    /// point `((c + 0.5)·W/width, (r + 0.5)·H/height)` (COLMAP pixels), 0 = no surface. Row-major.
    fn depth(&self, image_id: ImageId, width: u32, height: u32) -> Result<Vec<f32>, SyntheticError>;
    /// What to name in error messages (a folder, or the scene kind).
    fn describe(&self) -> String;
    /// A file or folder to name in a [`gluemap_core::pipeline::stages::StageError::BadInput`].
    fn path(&self) -> PathBuf;
}

/// Ground truth from a scene folder: `DIR/gt` (COLMAP model, text or binary) and
/// `DIR/depth/<image name>.npy` (or `<image stem>.npy`), full-resolution z-depth.
/// Symmetries are read from `DIR/gt/symmetries.txt` when present (one `qw qx qy qz tx ty tz`
/// line per map, `#` comments); else, when `DIR/scene.json` (written by `gluemap synth`) is
/// there, the scene is rebuilt from its `kind`, `num_images`, `width`, `height` and `seed`
/// (`build_scene`, no rendering) and its symmetries are taken; else there are none.
#[derive(Debug, Clone)]
pub struct FolderSource {
    pub dir: PathBuf,
    reconstruction: Reconstruction,
    symmetries: Vec<Rigid3>,
}

impl FolderSource {
    pub fn open(dir: &Path) -> Result<Self, SyntheticError> {
        let gt = dir.join("gt");
        if !gt.is_dir() {
            return Err(SyntheticError::BadFile {
                path: gt,
                message: "no ground-truth model folder (expected DIR/gt)".into(),
            });
        }
        let reconstruction = gluemap_interop::model::read_model(&gt)
            .map_err(|e| SyntheticError::BadFile { path: gt.clone(), message: e.to_string() })?;
        let sym_path = gt.join("symmetries.txt");
        let json_path = dir.join("scene.json");
        let symmetries = if sym_path.is_file() {
            read_symmetries(&sym_path)?
        } else if json_path.is_file() {
            symmetries_from_scene_json(&json_path, &reconstruction)?
        } else {
            Vec::new()
        };
        if !dir.join("depth").is_dir() {
            return Err(SyntheticError::BadFile { path: dir.join("depth"), message: "no depth folder".into() });
        }
        Ok(Self { dir: dir.to_path_buf(), reconstruction, symmetries })
    }

    fn depth_path(&self, name: &str) -> PathBuf {
        let full = self.dir.join("depth").join(format!("{name}.npy"));
        if full.is_file() {
            return full;
        }
        let stem = Path::new(name).with_extension("npy");
        self.dir.join("depth").join(stem)
    }
}

/// The symmetries of the scene described by a `gluemap synth` `scene.json`, rebuilt with
/// `build_scene`; the rebuilt images must match the folder's GT (same count), else an error.
fn symmetries_from_scene_json(path: &Path, gt: &Reconstruction) -> Result<Vec<Rigid3>, SyntheticError> {
    let bad = |message: String| SyntheticError::BadFile { path: path.to_path_buf(), message };
    let text = std::fs::read_to_string(path)
        .map_err(|e| SyntheticError::Io { path: path.to_path_buf(), message: e.to_string() })?;
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| bad(format!("not JSON: {e}")))?;
    let uint = |k: &str| v.get(k).and_then(serde_json::Value::as_u64).ok_or_else(|| bad(format!("no integer '{k}'")));
    let kind: SceneKind = v
        .get("kind")
        .and_then(serde_json::Value::as_str)
        .ok_or_else(|| bad("no string 'kind'".into()))?
        .parse()
        .map_err(|e: gluemap_synth::SynthError| bad(e.to_string()))?;
    let small = |k: &str| uint(k).and_then(|x| u32::try_from(x).map_err(|_| bad(format!("'{k}' is too large"))));
    let opts = SceneOptions {
        num_images: uint("num_images")? as usize,
        width: small("width")?,
        height: small("height")?,
        seed: uint("seed")?,
        ..SceneOptions::new(kind)
    };
    let scene = build_scene(&opts).map_err(|e| bad(format!("cannot rebuild the scene: {e}")))?;
    if scene.reconstruction.images.len() != gt.images.len() {
        return Err(bad(format!(
            "describes {} images, the folder's gt model has {}",
            scene.reconstruction.images.len(),
            gt.images.len()
        )));
    }
    Ok(scene.symmetries)
}

fn read_symmetries(path: &Path) -> Result<Vec<Rigid3>, SyntheticError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| SyntheticError::Io { path: path.to_path_buf(), message: e.to_string() })?;
    let mut out = Vec::new();
    for (k, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let v: Vec<f64> =
            line.split_whitespace().map(str::parse).collect::<Result<_, _>>().map_err(|_| SyntheticError::BadFile {
                path: path.to_path_buf(),
                message: format!("line {}: expected 7 numbers qw qx qy qz tx ty tz", k + 1),
            })?;
        if v.len() != 7 || v.iter().any(|x| !x.is_finite()) {
            return Err(SyntheticError::BadFile {
                path: path.to_path_buf(),
                message: format!("line {}: expected 7 finite numbers qw qx qy qz tx ty tz", k + 1),
            });
        }
        out.push(Rigid3::from_colmap([v[0], v[1], v[2], v[3]], [v[4], v[5], v[6]]));
    }
    Ok(out)
}

impl GroundTruthSource for FolderSource {
    fn reconstruction(&self) -> &Reconstruction {
        &self.reconstruction
    }
    fn symmetries(&self) -> &[Rigid3] {
        &self.symmetries
    }
    /// Reads the full-resolution map and samples it at the grid's image points (nearest pixel:
    /// the one whose `[col, col + 1) × [row, row + 1)` contains the point). At the native size
    /// this is the map itself.
    fn depth(&self, image_id: ImageId, width: u32, height: u32) -> Result<Vec<f32>, SyntheticError> {
        let image = self.reconstruction.images.get(&image_id).ok_or_else(|| SyntheticError::BadFile {
            path: self.dir.join("gt"),
            message: format!("no image {image_id}"),
        })?;
        let path = self.depth_path(&image.name);
        let map =
            read_f32(&path).map_err(|e| SyntheticError::BadFile { path: path.clone(), message: e.to_string() })?;
        let cam = self.reconstruction.cameras.get(&image.camera_id).ok_or_else(|| SyntheticError::BadFile {
            path: self.dir.join("gt"),
            message: format!("image {} refers to missing camera {}", image.name, image.camera_id),
        })?;
        if (map.width as u64, map.height as u64) != (cam.width, cam.height) {
            return Err(SyntheticError::BadFile {
                path,
                message: format!(
                    "depth map is {} × {}, the camera of {} is {} × {}",
                    map.width, map.height, image.name, cam.width, cam.height
                ),
            });
        }
        if (width as usize, height as usize) == (map.width, map.height) {
            return Ok(map.data);
        }
        let (sx, sy) = (map.width as f64 / width as f64, map.height as f64 / height as f64);
        let mut out = Vec::with_capacity(width as usize * height as usize);
        for r in 0..height as usize {
            let y = (((r as f64 + 0.5) * sy).floor() as usize).min(map.height - 1);
            for c in 0..width as usize {
                let x = (((c as f64 + 0.5) * sx).floor() as usize).min(map.width - 1);
                out.push(map.data[y * map.width + x]);
            }
        }
        Ok(out)
    }
    fn describe(&self) -> String {
        format!("scene folder {}", self.dir.display())
    }
    fn path(&self) -> PathBuf {
        self.dir.clone()
    }
}
