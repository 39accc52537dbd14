//! The file formats of star sets (docs/merge-stars.md): reading a star set from a folder of
//! COLMAP models plus its `stars.toml` manifest, writing simulated star sets, and writing merged
//! models with their `merge_report.json`. `gluemap merge-stars` is a thin wrapper over this
//! module and `gluemap_core::estimators::motion_averaging` (the in-memory algorithms).
//!
//! Errors in the user's files (an unreadable or malformed manifest, a star model that is
//! missing an image, …) are [`PipelineError::BadInput`] naming the file and the problem;
//! failures to write are [`PipelineError::Failed`]. Every folder written here is written whole
//! to a temporary sibling and swapped in ([`crate::cache::replace_dir_atomic`]), so an
//! interrupted run leaves either the old folder or the complete new one.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use gluemap_core::estimators::intrinsics_averaging::{
    intrinsics_buckets, ImageShape, IntrinsicsMode, IntrinsicsSample,
};
use gluemap_core::estimators::motion_averaging::{MergeOptions, MergeResult};
use gluemap_core::estimators::star::{LocalStar, StarImage, StarSet, StarView};
use gluemap_core::estimators::star_simulation::{SimulatedStars, StarSimulationOptions};
use gluemap_core::scene::{Camera, CameraId, Image, ImageId, Reconstruction};
use gluemap_interop::model::{read_model, write_model, ModelFormat};

use crate::cache::{replace_dir_atomic, write_atomic, write_json};
use crate::error::{PipelineError, ResultExt};

/// The star-set manifest's file name inside the star folder.
pub const MANIFEST: &str = "stars.toml";
/// The manifest's `format` value.
pub const FORMAT_NAME: &str = "gluemap-stars";
/// The manifest's `version` value (the only one supported).
pub const FORMAT_VERSION: u32 = 1;
/// The record of what the simulator did, next to a simulated star set's manifest.
pub const SIMULATION_RECORD: &str = "simulation.toml";
/// The merge report's file name inside a merged output folder.
pub const MERGE_REPORT: &str = "merge_report.json";

/// The stage name of write failures.
const STAGE: &str = "output";

/// `stars.toml` (docs/merge-stars.md).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Manifest {
    pub format: Option<String>,
    pub version: Option<u32>,
    pub stars: Vec<ManifestStar>,
}

/// One `[[star]]` entry.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ManifestStar {
    /// The star's COLMAP model folder, relative to the star folder.
    pub model: String,
    /// Image names, centre first (default: `center`, then the model's other registered images by name).
    pub images: Option<Vec<String>>,
    /// The centre image (required when `images` is absent; must equal `images[0]` otherwise).
    pub center: Option<String>,
    /// Overlap weight `o` of each member with the centre (default 1).
    pub overlap: BTreeMap<String, f64>,
    /// Median triangulation angle (degrees) of each member with the centre (default: from the
    /// model's 3D points, else unknown).
    pub triangulation_angle_deg: BTreeMap<String, f64>,
}

impl Manifest {
    /// Parses `stars.toml`; errors name the entry and key (syntax errors carry TOML's line and column).
    pub fn parse(text: &str) -> Result<Self, String> {
        let table: toml::Table = toml::from_str(text).map_err(|e| e.to_string())?;
        let mut out = Manifest::default();
        for (key, value) in &table {
            match key.as_str() {
                "format" => out.format = Some(value.as_str().ok_or("`format` must be a string")?.to_string()),
                "version" => {
                    let v = value.as_integer().ok_or("`version` must be an integer")?;
                    out.version = Some(u32::try_from(v).map_err(|_| format!("`version` {v} is out of range"))?);
                }
                "star" => {
                    let arr = value.as_array().ok_or("`star` must be an array of tables ([[star]])")?;
                    for (l, item) in arr.iter().enumerate() {
                        let t = item.as_table().ok_or(format!("star {l}: not a table"))?;
                        out.stars.push(ManifestStar::parse(t).map_err(|e| format!("star {l}: {e}"))?);
                    }
                }
                other => return Err(format!("unknown key `{other}` (format, version, star)")),
            }
        }
        Ok(out)
    }

    pub fn to_toml(&self) -> String {
        let mut t = toml::Table::new();
        if let Some(f) = &self.format {
            t.insert("format".into(), toml::Value::String(f.clone()));
        }
        if let Some(v) = self.version {
            t.insert("version".into(), toml::Value::Integer(v as i64));
        }
        t.insert(
            "star".into(),
            toml::Value::Array(self.stars.iter().map(|s| toml::Value::Table(s.to_table())).collect()),
        );
        toml::to_string(&t).unwrap_or_default()
    }
}

fn number_table(value: &toml::Value, key: &str) -> Result<BTreeMap<String, f64>, String> {
    let t = value.as_table().ok_or(format!("`{key}` must be a table of image name = number"))?;
    t.iter()
        .map(|(k, v)| {
            let x = v
                .as_float()
                .or_else(|| v.as_integer().map(|i| i as f64))
                .ok_or(format!("`{key}` of '{k}' is not a number"))?;
            Ok((k.clone(), x))
        })
        .collect()
}

impl ManifestStar {
    fn parse(t: &toml::Table) -> Result<Self, String> {
        let mut s = ManifestStar::default();
        let mut model = None;
        for (key, value) in t {
            match key.as_str() {
                "model" => model = Some(value.as_str().ok_or("`model` must be a string")?.to_string()),
                "center" => s.center = Some(value.as_str().ok_or("`center` must be a string")?.to_string()),
                "images" => {
                    let arr = value.as_array().ok_or("`images` must be an array of image names")?;
                    s.images = Some(
                        arr.iter()
                            .map(|v| {
                                v.as_str().map(str::to_string).ok_or_else(|| "`images` must hold strings".to_string())
                            })
                            .collect::<Result<_, _>>()?,
                    );
                }
                "overlap" => s.overlap = number_table(value, "overlap")?,
                "triangulation_angle_deg" => {
                    s.triangulation_angle_deg = number_table(value, "triangulation_angle_deg")?
                }
                other => {
                    return Err(format!(
                        "unknown key `{other}` (model, images, center, overlap, triangulation_angle_deg)"
                    ))
                }
            }
        }
        s.model = model.ok_or("missing `model`")?;
        Ok(s)
    }

    fn to_table(&self) -> toml::Table {
        let mut t = toml::Table::new();
        t.insert("model".into(), toml::Value::String(self.model.clone()));
        if let Some(c) = &self.center {
            t.insert("center".into(), toml::Value::String(c.clone()));
        }
        if let Some(images) = &self.images {
            t.insert(
                "images".into(),
                toml::Value::Array(images.iter().map(|n| toml::Value::String(n.clone())).collect()),
            );
        }
        for (key, map) in [("overlap", &self.overlap), ("triangulation_angle_deg", &self.triangulation_angle_deg)] {
            if !map.is_empty() {
                t.insert(
                    key.into(),
                    toml::Value::Table(map.iter().map(|(k, v)| (k.clone(), toml::Value::Float(*v))).collect()),
                );
            }
        }
        t
    }
}

/// `simulation.toml`, written next to a simulated star set (what the simulator did).
#[derive(Debug, Clone, PartialEq)]
pub struct SimulationRecord {
    pub source: String,
    pub seed: u64,
    pub rotation_noise_deg: f64,
    pub direction_noise_deg: f64,
    /// True `s_l` per star model name.
    pub scales: BTreeMap<String, f64>,
    pub outlier_stars: Vec<String>,
    /// `[star model, image a, image b]` whose poses were exchanged.
    pub swapped: Vec<[String; 3]>,
}

impl SimulationRecord {
    pub fn to_toml(&self) -> String {
        let s = |x: &str| toml::Value::String(x.to_string());
        let mut t = toml::Table::new();
        t.insert("source".into(), s(&self.source));
        t.insert("seed".into(), toml::Value::Integer(self.seed as i64));
        t.insert("rotation_noise_deg".into(), toml::Value::Float(self.rotation_noise_deg));
        t.insert("direction_noise_deg".into(), toml::Value::Float(self.direction_noise_deg));
        t.insert("outlier_stars".into(), toml::Value::Array(self.outlier_stars.iter().map(|x| s(x)).collect()));
        t.insert(
            "swapped".into(),
            toml::Value::Array(
                self.swapped.iter().map(|r| toml::Value::Array(r.iter().map(|x| s(x)).collect())).collect(),
            ),
        );
        t.insert(
            "scales".into(),
            toml::Value::Table(self.scales.iter().map(|(k, v)| (k.clone(), toml::Value::Float(*v))).collect()),
        );
        toml::to_string(&t).unwrap_or_default()
    }
}

/// How [`read_star_set`] forms the set's physical cameras.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ReadStarSetOptions {
    /// How images are grouped into physical cameras (docs/merge-stars.md, "Cameras and
    /// intrinsics").
    pub intrinsics_mode: IntrinsicsMode,
}

impl Manifest {
    /// Reads and parses the manifest at `path`; errors are bad input naming the file.
    pub fn read(path: &Path) -> Result<Self, PipelineError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| PipelineError::bad(format!("{}: cannot read: {e}", path.display())))?;
        Manifest::parse(&text).map_err(|e| PipelineError::bad(format!("{}: {e}", path.display())))
    }
}

/// Reads a star folder (docs/merge-stars.md) into the in-memory star set; also returns the
/// star model names (index = star index).
///
/// Global image ids are 1…N over the images sorted by name; physical cameras follow
/// `options.intrinsics_mode`, numbered from 1 in order of first appearance over the sorted
/// names, each a copy of the first star model's camera of one of its images. Every problem
/// with the folder is [`PipelineError::BadInput`] naming the manifest, the star and the image.
pub fn read_star_set(dir: &Path, options: &ReadStarSetOptions) -> Result<(StarSet, Vec<String>), PipelineError> {
    let mode = options.intrinsics_mode;
    let manifest_path = dir.join(MANIFEST);
    let manifest = Manifest::read(&manifest_path)?;
    if let Some(f) = &manifest.format {
        if f != FORMAT_NAME {
            return Err(PipelineError::bad(format!(
                "{}: format is '{f}', expected '{FORMAT_NAME}'",
                manifest_path.display()
            )));
        }
    }
    if let Some(v) = manifest.version {
        if v != FORMAT_VERSION {
            return Err(PipelineError::bad(format!(
                "{}: version {v} is not supported (only {FORMAT_VERSION})",
                manifest_path.display()
            )));
        }
    }
    if manifest.stars.is_empty() {
        return Err(PipelineError::bad(format!("{}: no [[star]] entries", manifest_path.display())));
    }

    struct ViewIn {
        name: String,
        pose: gluemap_core::scene::Rigid3,
        camera: Camera,
        overlap: f64,
        tri: Option<f64>,
    }
    let mut stars_in: Vec<(Vec<ViewIn>, Vec<nalgebra::Vector3<f64>>)> = Vec::with_capacity(manifest.stars.len());
    let mut names = Vec::with_capacity(manifest.stars.len());
    for (l, entry) in manifest.stars.iter().enumerate() {
        let where_ = |msg: String| {
            PipelineError::bad(format!("{} star {l} (model '{}'): {msg}", manifest_path.display(), entry.model))
        };
        let model_dir = dir.join(&entry.model);
        let rec = read_model(&model_dir).map_err(|e| where_(format!("{}: {e}", model_dir.display())))?;
        let by_name = rec.image_ids_by_name();
        let list: Vec<String> = match (&entry.images, &entry.center) {
            (Some(images), center) => {
                if images.is_empty() {
                    return Err(where_("`images` is empty".into()));
                }
                if let Some(c) = center {
                    if c != &images[0] {
                        return Err(where_(format!("`center` '{c}' is not the first of `images` ('{}')", images[0])));
                    }
                }
                images.clone()
            }
            (None, Some(c)) => {
                let mut others: Vec<String> = rec
                    .registered_image_ids()
                    .into_iter()
                    .map(|id| rec.images[&id].name.clone())
                    .filter(|n| n != c)
                    .collect();
                others.sort();
                std::iter::once(c.clone()).chain(others).collect()
            }
            (None, None) => return Err(where_("give `images` (centre first) or `center`".into())),
        };
        for key in entry.overlap.keys().chain(entry.triangulation_angle_deg.keys()) {
            if !list.contains(key) {
                return Err(where_(format!("image '{key}' in a per-edge table is not an image of the star")));
            }
        }
        let mut views = Vec::with_capacity(list.len());
        for name in &list {
            let id =
                *by_name.get(name.as_str()).ok_or_else(|| where_(format!("image '{name}' is not in the model")))?;
            let pose =
                rec.cam_from_world(id).ok_or_else(|| where_(format!("image '{name}' has no pose in the model")))?;
            let camera = rec
                .cameras
                .get(&rec.images[&id].camera_id)
                .cloned()
                .ok_or_else(|| where_(format!("image '{name}' has no camera")))?;
            let overlap = entry.overlap.get(name).copied().unwrap_or(1.0);
            if !(overlap.is_finite() && overlap >= 0.0) {
                return Err(where_(format!("overlap of '{name}' is {overlap}, must be a finite number ≥ 0")));
            }
            let tri = entry.triangulation_angle_deg.get(name).copied();
            if let Some(t) = tri {
                if !(t.is_finite() && t >= 0.0) {
                    return Err(where_(format!("triangulation angle of '{name}' is {t}, must be a finite number ≥ 0")));
                }
            }
            views.push(ViewIn { name: name.clone(), pose, camera, overlap, tri });
        }
        let points = rec.points3d.values().map(|p| p.xyz).collect();
        stars_in.push((views, points));
        names.push(entry.model.clone());
    }

    // Global images by sorted name; physical cameras by the intrinsics mode.
    let mut first: BTreeMap<String, Camera> = BTreeMap::new();
    for (views, _) in &stars_in {
        for v in views {
            first.entry(v.name.clone()).or_insert_with(|| v.camera.clone());
        }
    }
    let image_names: Vec<&String> = first.keys().collect();
    let shapes: Vec<ImageShape<'_>> = image_names
        .iter()
        .enumerate()
        .map(|(k, n)| ImageShape {
            image_id: k as ImageId + 1,
            name: n.as_str(),
            width: first[*n].width,
            height: first[*n].height,
        })
        .collect();
    let (bucket, _) = intrinsics_buckets(&shapes, mode);
    let mut set = StarSet::default();
    let mut id_of: BTreeMap<String, ImageId> = BTreeMap::new();
    for (k, name) in image_names.iter().enumerate() {
        let id = k as ImageId + 1;
        let camera_id = bucket[k] as u32 + 1;
        set.cameras.entry(camera_id).or_insert_with(|| {
            let mut c = first[*name].clone();
            c.camera_id = camera_id;
            c
        });
        set.images.insert(id, StarImage { image_id: id, name: (*name).clone(), camera_id });
        id_of.insert((*name).clone(), id);
    }
    for (views, points) in stars_in {
        let views = views
            .into_iter()
            .map(|v| {
                let f = v.camera.model.focal_length_idxs();
                let (fx, fy) = match f.len() {
                    0 => (f64::NAN, f64::NAN),
                    1 => (v.camera.params[f[0]], v.camera.params[f[0]]),
                    _ => (v.camera.params[f[0]], v.camera.params[f[1]]),
                };
                StarView {
                    image_id: id_of[&v.name],
                    cam_from_star: v.pose,
                    overlap: v.overlap,
                    intrinsics: Some(IntrinsicsSample { fx, fy, principal_point: Some(v.camera.principal_point()) }),
                    triangulation_angle_deg: v.tri,
                }
            })
            .collect();
        set.stars.push(LocalStar { views, points });
    }
    Ok((set, names))
}

/// Replaces every physical camera of `set` that has an image (by name) in `known` by that
/// image's camera in `known` (keeping the set's camera id); returns the ids replaced.
pub fn apply_known_intrinsics(set: &mut StarSet, known: &Reconstruction) -> BTreeSet<CameraId> {
    let by_name = known.image_ids_by_name();
    let mut out = BTreeSet::new();
    for im in set.images.values() {
        if out.contains(&im.camera_id) {
            continue;
        }
        let Some(&kid) = by_name.get(im.name.as_str()) else { continue };
        let Some(cam) = known.images.get(&kid).and_then(|k| known.cameras.get(&k.camera_id)) else { continue };
        let mut cam = cam.clone();
        cam.camera_id = im.camera_id;
        set.cameras.insert(im.camera_id, cam);
        out.insert(im.camera_id);
    }
    out
}

/// Reads the COLMAP model `model_dir` of known intrinsics and applies it to `set`
/// ([`apply_known_intrinsics`]); returns the camera ids replaced. An unreadable model is bad
/// input naming the folder.
pub fn read_known_intrinsics(set: &mut StarSet, model_dir: &Path) -> Result<BTreeSet<CameraId>, PipelineError> {
    let known = read_model(model_dir).map_err(|e| PipelineError::bad(format!("{}: {e}", model_dir.display())))?;
    Ok(apply_known_intrinsics(set, &known))
}

/// Checks that `dir` may be replaced whole by a folder of this module: it is absent, empty,
/// or already holds `marker` (a previous output of the same kind), so a mistyped path never
/// wipes an unrelated folder.
fn check_replaceable(dir: &Path, marker: &str, what: &str) -> Result<(), PipelineError> {
    if dir.file_name().is_none() {
        return Err(PipelineError::bad(format!("{}: give the {what} folder by name", dir.display())));
    }
    if !dir.exists() {
        return Ok(());
    }
    if !dir.is_dir() {
        return Err(PipelineError::bad(format!("{}: exists and is not a folder", dir.display())));
    }
    let empty = std::fs::read_dir(dir)
        .map_err(|e| PipelineError::bad(format!("{}: cannot read: {e}", dir.display())))?
        .next()
        .is_none();
    if !empty && !dir.join(marker).is_file() {
        return Err(PipelineError::bad(format!(
            "{}: not empty and not a {what} (no {marker}); refusing to replace it",
            dir.display()
        )));
    }
    Ok(())
}

/// Writes one model into `dir`; a failure is a failure of the output.
fn write_model_to(rec: &Reconstruction, dir: &Path, format: ModelFormat) -> Result<(), PipelineError> {
    write_model(rec, dir, format).map_err(|e| PipelineError::failed(STAGE, format!("{}: {e}", dir.display())))
}

/// Writes the merged components (`output/0`, `output/1`, … largest first, in `format`) and
/// `output/merge_report.json`. The folder is written whole to a temporary sibling and swapped
/// in; an existing `output` must be empty or a previous merge output (it holds
/// `merge_report.json`), else the write is refused as bad input.
///
/// `names` are the star model names (index = star index, as [`read_star_set`] returns them);
/// `options` are the options the merge ran with: the report records its known cameras and
/// whether they may be refined by later stages (`known_intrinsics`, docs/merge-stars.md).
pub fn write_merge_result(
    output: &Path,
    format: ModelFormat,
    set: &StarSet,
    names: &[String],
    options: &MergeOptions,
    result: &MergeResult,
) -> Result<(), PipelineError> {
    check_replaceable(output, MERGE_REPORT, "merge output")?;
    let mut comps = Vec::new();
    for (k, c) in result.components.iter().enumerate() {
        let scales: serde_json::Map<String, serde_json::Value> = c
            .star_scales
            .iter()
            .map(|(&l, &s)| (names[l].clone(), serde_json::json!({ "scale": s, "depth_scale": 1.0 / s })))
            .collect();
        comps.push(serde_json::json!({
            "model": k.to_string(),
            "num_images": c.reconstruction.images.len(),
            "gauge_star": names[c.gauge_star],
            "star_scales": scales,
        }));
    }
    let dropped: Vec<serde_json::Value> = result
        .dropped_images
        .iter()
        .map(|(id, r)| serde_json::json!({ "image": set.images[id].name, "reason": r.describe() }))
        .collect();
    let s = &result.stats;
    let report = serde_json::json!({
        "components": comps,
        "dropped_images": dropped,
        "known_intrinsics": {
            "camera_ids": options.known_cameras.iter().collect::<Vec<_>>(),
            "refinable": options.refine_known,
        },
        "stats": {
            "num_stars": s.num_stars, "num_edges": s.num_edges, "two_way_rejected": s.two_way_rejected,
            "rotation_outliers": s.rotation_outliers, "triangulation_gated": s.triangulation_gated,
            "similarity_outliers": s.similarity_outliers, "rotation_seconds": s.rotation_seconds,
            "similarity_seconds": s.similarity_seconds,
        },
    });
    replace_dir_atomic(output, |tmp| {
        for (k, c) in result.components.iter().enumerate() {
            write_model_to(&c.reconstruction, &tmp.join(k.to_string()), format)?;
        }
        write_json(&tmp.join(MERGE_REPORT), &report)
    })
}

/// Writes a simulated star set into `out`: one COLMAP model per star (`star_NNNNN/`, binary,
/// the centre at the identity, one camera per view holding that star's focal estimate),
/// `stars.toml` with the overlaps and triangulation angles, and `simulation.toml` (the returned
/// [`SimulationRecord`]: `source`, the seed and noise of `options`, the true scales, the
/// outlier stars and the swapped pairs).
///
/// `gt` is the ground truth `sim` was simulated from (its cameras are the templates of the
/// star cameras) and `source` its folder, recorded in `simulation.toml`. The folder is written
/// whole and swapped in; an existing `out` must be empty or a star set (it holds `stars.toml`).
pub fn write_star_set(
    out: &Path,
    gt: &Reconstruction,
    sim: &SimulatedStars,
    options: &StarSimulationOptions,
    source: &Path,
) -> Result<SimulationRecord, PipelineError> {
    check_replaceable(out, MANIFEST, "star set")?;
    let mut manifest = Manifest { format: Some(FORMAT_NAME.into()), version: Some(FORMAT_VERSION), stars: Vec::new() };
    let mut record = SimulationRecord {
        source: source.display().to_string(),
        seed: options.seed,
        rotation_noise_deg: options.rotation_noise_deg,
        direction_noise_deg: options.direction_noise_deg,
        scales: BTreeMap::new(),
        outlier_stars: Vec::new(),
        swapped: Vec::new(),
    };
    let set = &sim.stars;
    let star_name = |l: usize| format!("star_{l:05}");
    let mut models = Vec::with_capacity(set.stars.len());
    for (l, star) in set.stars.iter().enumerate() {
        let mut rec = Reconstruction::new();
        let mut entry = ManifestStar {
            model: star_name(l),
            images: Some(Vec::with_capacity(star.views.len())),
            center: None,
            overlap: BTreeMap::new(),
            triangulation_angle_deg: BTreeMap::new(),
        };
        for (k, v) in star.views.iter().enumerate() {
            let im = &set.images[&v.image_id];
            let gt_cam = gt
                .cameras
                .get(&im.camera_id)
                .ok_or_else(|| PipelineError::bad(format!("{}: image {} has no camera", source.display(), im.name)))?;
            let mut cam = gt_cam.clone();
            cam.camera_id = k as u32 + 1;
            if let Some(s) = v.intrinsics {
                let f = cam.model.focal_length_idxs();
                if f.len() == 1 {
                    cam.params[f[0]] = 0.5 * (s.fx + s.fy);
                } else if f.len() >= 2 {
                    cam.params[f[0]] = s.fx;
                    cam.params[f[1]] = s.fy;
                }
            }
            rec.cameras.insert(cam.camera_id, cam);
            let image = Image {
                image_id: v.image_id,
                name: im.name.clone(),
                camera_id: k as u32 + 1,
                frame_id: 0,
                points2d: Vec::new(),
            };
            rec.add_image_with_trivial_frame(image, Some(v.cam_from_star));
            if let Some(images) = entry.images.as_mut() {
                images.push(im.name.clone());
            }
            if k > 0 {
                entry.overlap.insert(im.name.clone(), v.overlap);
                if let Some(t) = v.triangulation_angle_deg {
                    entry.triangulation_angle_deg.insert(im.name.clone(), t);
                }
            }
        }
        models.push(rec);
        manifest.stars.push(entry);
        record.scales.insert(star_name(l), sim.scales[l]);
    }
    record.outlier_stars = sim.outlier_stars.iter().map(|&l| star_name(l)).collect();
    record.swapped = sim
        .swapped
        .iter()
        .map(|&(l, a, b)| [star_name(l), set.images[&a].name.clone(), set.images[&b].name.clone()])
        .collect();
    replace_dir_atomic(out, |tmp| {
        for (l, rec) in models.iter().enumerate() {
            write_model_to(rec, &tmp.join(star_name(l)), ModelFormat::Binary)?;
        }
        write_atomic(&tmp.join(MANIFEST), manifest.to_toml().as_bytes())?;
        write_atomic(&tmp.join(SIMULATION_RECORD), record.to_toml().as_bytes())
    })?;
    Ok(record)
}

/// Reads the ground-truth model `gt_dir`, simulates a star set from it
/// (`gluemap_core::estimators::star_simulation::simulate_stars`) and writes it into `out`
/// ([`write_star_set`]). An unreadable model or options the simulator rejects are bad input.
pub fn simulate_star_set(
    gt_dir: &Path,
    out: &Path,
    options: &StarSimulationOptions,
) -> Result<SimulatedStars, PipelineError> {
    let gt = read_model(gt_dir).map_err(|e| PipelineError::bad(format!("{}: {e}", gt_dir.display())))?;
    let sim = gluemap_core::estimators::star_simulation::simulate_stars(&gt, options).bad_input()?;
    write_star_set(out, &gt, &sim, options, gt_dir)?;
    Ok(sim)
}

#[cfg(test)]
mod tests {
    use super::*;
    use gluemap_core::estimators::motion_averaging::merge_stars;
    use gluemap_core::estimators::star_simulation::ring_scene;
    use gluemap_core::eval::{evaluate, Protocol};

    fn sim_options() -> StarSimulationOptions {
        StarSimulationOptions { max_neighbors: 8, focal_noise_rel: 0.05, seed: 1, ..Default::default() }
    }

    #[test]
    fn manifest_round_trips_and_rejects_bad_input() {
        let m = Manifest {
            format: Some(FORMAT_NAME.into()),
            version: Some(1),
            stars: vec![ManifestStar {
                model: "s0".into(),
                images: Some(vec!["a/1.jpg".into(), "b.jpg".into()]),
                center: None,
                overlap: [("b.jpg".to_string(), 0.5)].into_iter().collect(),
                triangulation_angle_deg: [("b.jpg".to_string(), 7.0)].into_iter().collect(),
            }],
        };
        assert_eq!(Manifest::parse(&m.to_toml()).unwrap(), m);
        let e = Manifest::parse("[[star]]\nimages = [\"a\"]\n").unwrap_err();
        assert!(e.contains("star 0") && e.contains("missing `model`"), "{e}");
        let e = Manifest::parse("[[star]]\nmodel = \"m\"\n[star.overlap]\nx = \"high\"\n").unwrap_err();
        assert!(e.contains("not a number"), "{e}");
        assert!(Manifest::parse("stars = 1").unwrap_err().contains("unknown key"));
    }

    /// Simulate → write → read → merge → write → evaluate, through the files.
    #[test]
    fn simulated_star_set_round_trips_through_files() {
        let tmp = tempfile::tempdir().unwrap();
        let gt = ring_scene(30, 5);
        let gt_dir = tmp.path().join("gt");
        write_model(&gt, &gt_dir, ModelFormat::Binary).unwrap();
        let stars_dir = tmp.path().join("stars");
        let sim = simulate_star_set(&gt_dir, &stars_dir, &sim_options()).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(sim.stars.stars.len(), 30);
        assert!(stars_dir.join(MANIFEST).is_file() && stars_dir.join("star_00000").is_dir());
        let record = std::fs::read_to_string(stars_dir.join(SIMULATION_RECORD)).unwrap();
        assert!(record.contains("seed = 1") && record.contains("star_00029"), "{record}");

        let (set, names) = read_star_set(&stars_dir, &ReadStarSetOptions::default()).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(set.stars.len(), 30);
        assert_eq!(names[3], "star_00003");
        assert_eq!(set.cameras.len(), 1);
        assert!(set.stars[0].views[1].triangulation_angle_deg.is_some());

        let out = tmp.path().join("model");
        let options = MergeOptions::default();
        let result = merge_stars(&set, &options).unwrap();
        write_merge_result(&out, ModelFormat::Binary, &set, &names, &options, &result).unwrap();
        let est = read_model(&out.join("0")).unwrap();
        let report = evaluate(&gt, &est, Protocol::Colmap, &[1.0]).unwrap();
        assert!(report.auc_at(1.0).unwrap() > 99.999, "{report}");
        // Focal: the median of noisy samples stays near the truth (800).
        let f = est.cameras.values().next().unwrap().mean_focal_length();
        assert!((f - 800.0).abs() < 30.0, "focal {f}");
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join(MERGE_REPORT)).unwrap()).unwrap();
        assert_eq!(json["components"][0]["num_images"], 30);
        assert_eq!(json["components"][0]["star_scales"].as_object().unwrap().len(), 30);
        assert_eq!(json["known_intrinsics"]["camera_ids"].as_array().unwrap().len(), 0);

        // Known intrinsics replace the average, and the report says which and whether refinable.
        let mut known = gt.clone();
        known.cameras.get_mut(&1).unwrap().params[0] = 1234.0;
        let known_dir = tmp.path().join("known");
        write_model(&known, &known_dir, ModelFormat::Text).unwrap();
        let mut set = set;
        let mut options = MergeOptions::default();
        options.known_cameras = read_known_intrinsics(&mut set, &known_dir).unwrap();
        options.refine_known = true;
        assert_eq!(options.known_cameras, BTreeSet::from([1]));
        std::fs::write(out.join("1").with_extension("stale"), b"x").unwrap();
        let result = merge_stars(&set, &options).unwrap();
        write_merge_result(&out, ModelFormat::Text, &set, &names, &options, &result).unwrap();
        let est = read_model(&out.join("0")).unwrap();
        assert_eq!(est.cameras.values().next().unwrap().params[0], 1234.0);
        assert!(!out.join("1.stale").exists(), "the output folder is replaced whole");
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join(MERGE_REPORT)).unwrap()).unwrap();
        assert_eq!(json["known_intrinsics"], serde_json::json!({ "camera_ids": [1], "refinable": true }));
    }

    #[test]
    fn bad_star_folders_are_bad_input_naming_the_file() {
        let tmp = tempfile::tempdir().unwrap();
        let opts = ReadStarSetOptions::default();
        let e = read_star_set(tmp.path(), &opts).unwrap_err();
        assert!(e.is_bad_input() && e.to_string().contains("stars.toml: cannot read"), "{e}");
        std::fs::write(tmp.path().join(MANIFEST), "version = 2\n[[star]]\nmodel = \"m\"\ncenter = \"a\"\n").unwrap();
        let e = read_star_set(tmp.path(), &opts).unwrap_err();
        assert!(e.is_bad_input() && e.to_string().contains("version 2 is not supported"), "{e}");
        std::fs::write(tmp.path().join(MANIFEST), "[[star]]\nmodel = \"m\"\ncenter = \"a\"\n").unwrap();
        let e = read_star_set(tmp.path(), &opts).unwrap_err();
        assert!(e.is_bad_input() && e.to_string().contains("star 0 (model 'm')"), "{e}");
        let e = read_known_intrinsics(&mut StarSet::default(), &tmp.path().join("nope")).unwrap_err();
        assert!(e.is_bad_input() && e.to_string().contains("nope"), "{e}");
    }

    #[test]
    fn unrelated_folders_are_not_replaced() {
        let tmp = tempfile::tempdir().unwrap();
        let gt = ring_scene(6, 2);
        let gt_dir = tmp.path().join("gt");
        write_model(&gt, &gt_dir, ModelFormat::Binary).unwrap();
        // Not empty and not a star set: refused, untouched.
        let e = simulate_star_set(&gt_dir, &gt_dir, &sim_options()).unwrap_err();
        assert!(e.is_bad_input() && e.to_string().contains("refusing to replace"), "{e}");
        assert!(read_model(&gt_dir).is_ok());
        // A previous star set is replaced.
        let stars = tmp.path().join("stars");
        simulate_star_set(&gt_dir, &stars, &sim_options()).unwrap();
        simulate_star_set(&gt_dir, &stars, &sim_options()).unwrap();
        assert!(stars.join(MANIFEST).is_file());
    }
}
