//! `gluemap merge-stars`: global motion averaging of local star reconstructions, and the
//! star-set simulator (docs/merge-stars.md).
//!
//! ```text
//! gluemap merge-stars --stars STARS_DIR --output MODEL [--output-type bin|txt] ...
//! gluemap merge-stars --simulate-from GT_MODEL --out STARS_DIR [--rotation-noise-deg 1]
//!     [--direction-noise-deg 2] [--outlier-stars 0.1] [--seed 1] ...
//! ```
//!
//! The algorithms are `gluemap_core::estimators` (in-memory); this file is the file-format glue:
//! reading and writing star sets (a folder of COLMAP models plus `stars.toml`) and writing the
//! merged models (`MODEL/0`, `MODEL/1`, … largest first) with `MODEL/merge_report.json`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use clap::{Args, ValueEnum};

use gluemap_core::estimators::intrinsics_averaging::{
    intrinsics_buckets, ImageShape, IntrinsicsMode, IntrinsicsSample,
};
use gluemap_core::estimators::motion_averaging::{merge_stars, BaselineFrame, MergeOptions, MergeResult};
use gluemap_core::estimators::similarity_averaging::Formulation;
use gluemap_core::estimators::star::{LocalStar, StarImage, StarSet, StarView};
use gluemap_core::estimators::star_simulation::{simulate_stars, SimulatedStars, StarSimulationOptions};
use gluemap_core::scene::{Camera, Image, ImageId, Reconstruction};
use gluemap_interop::model::{read_model, write_model, ModelFormat};

use crate::exit::{CliError, InputContext};

/// The star-set manifest's file name inside the star folder.
pub const MANIFEST: &str = "stars.toml";
/// The manifest's `format` value.
pub const FORMAT_NAME: &str = "gluemap-stars";
pub const FORMAT_VERSION: u32 = 1;

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum OutputType {
    Bin,
    Txt,
}

#[derive(Args, Debug)]
pub struct MergeStarsArgs {
    /// Folder of star reconstructions with a stars.toml (docs/merge-stars.md).
    #[arg(long, value_name = "DIR", required_unless_present = "simulate_from", conflicts_with = "simulate_from")]
    pub stars: Option<PathBuf>,
    /// Output folder: one COLMAP model per component in OUTPUT/0, OUTPUT/1, … (largest first),
    /// plus OUTPUT/merge_report.json.
    #[arg(long, value_name = "DIR", required_unless_present = "simulate_from")]
    pub output: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "bin")]
    pub output_type: OutputType,
    /// How images are grouped into physical cameras: shared (one per image size), per-folder, per-image.
    #[arg(long, default_value = "shared")]
    pub intrinsics_mode: String,
    /// Similarity averaging objective: scaled (paper eq. 9) or convex (supplementary eq. 11).
    #[arg(long, default_value = "scaled")]
    pub formulation: String,
    /// Rotation of a star's baselines into the world: star-mean (default) or member (reference).
    #[arg(long, default_value = "star-mean")]
    pub baseline_frame: String,
    /// Drop pairs whose two stars disagree by > 10° rotation or > 30° translation direction (reference §9).
    #[arg(long)]
    pub two_way_check: bool,
    /// Rotation-averaging outlier threshold (degrees).
    #[arg(long, default_value_t = 5.0)]
    pub max_rotation_error_deg: f64,
    /// Components with fewer images are not written (they are listed in the report).
    #[arg(long, default_value_t = 3)]
    pub min_component_size: usize,
    /// A COLMAP model with known intrinsics: a physical camera any of whose images is in it (by
    /// name) takes that image's camera there and is not averaged.
    #[arg(long, value_name = "MODEL")]
    pub known_intrinsics: Option<PathBuf>,
    /// Mark known intrinsics as refinable by later stages (they are still not averaged).
    #[arg(long, requires = "known_intrinsics")]
    pub refine_intrinsics: bool,

    /// Simulate a star set from this ground-truth COLMAP model instead of merging.
    #[arg(long, value_name = "GT_MODEL")]
    pub simulate_from: Option<PathBuf>,
    /// Where the simulated star set is written (with --simulate-from).
    #[arg(long, value_name = "DIR", requires = "simulate_from")]
    pub out: Option<PathBuf>,
    /// Neighbours per star (the paper's cap).
    #[arg(long, default_value_t = 25)]
    pub neighbors: usize,
    #[arg(long, default_value_t = 1.0)]
    pub rotation_noise_deg: f64,
    #[arg(long, default_value_t = 2.0)]
    pub direction_noise_deg: f64,
    /// Relative noise on each member's baseline length.
    #[arg(long, default_value_t = 0.0)]
    pub baseline_noise: f64,
    /// Relative noise on each focal length sample.
    #[arg(long, default_value_t = 0.0)]
    pub focal_noise: f64,
    /// Fraction of stars whose members get random poses.
    #[arg(long, default_value_t = 0.1)]
    pub outlier_stars: f64,
    /// Fraction of stars in which two members exchange their poses (Doppelganger-like).
    #[arg(long, default_value_t = 0.0)]
    pub swapped_members: f64,
    /// Per-star scales are log-uniform in [scale-min, scale-max].
    #[arg(long, default_value_t = 0.1)]
    pub scale_min: f64,
    #[arg(long, default_value_t = 10.0)]
    pub scale_max: f64,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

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

pub fn run(args: MergeStarsArgs) -> Result<(), CliError> {
    if let Some(gt_dir) = &args.simulate_from {
        let out = args.out.as_ref().ok_or_else(|| CliError::usage("--simulate-from needs --out STARS_DIR"))?;
        return simulate(&args, gt_dir, out);
    }
    let stars_dir = args.stars.as_ref().ok_or_else(|| CliError::usage("give --stars DIR (or --simulate-from)"))?;
    let output = args.output.as_ref().ok_or_else(|| CliError::usage("--stars needs --output MODEL"))?;
    let mode: IntrinsicsMode = args.intrinsics_mode.parse().map_err(|e: String| CliError::usage(&e))?;
    let mut options = MergeOptions::default();
    options.similarity.formulation = match args.formulation.as_str() {
        "scaled" => Formulation::Scaled,
        "convex" => Formulation::Convex,
        other => return Err(CliError::usage(&format!("unknown --formulation '{other}' (scaled, convex)"))),
    };
    options.baseline_frame = match args.baseline_frame.as_str() {
        "star-mean" => BaselineFrame::StarMean,
        "member" => BaselineFrame::Member,
        other => return Err(CliError::usage(&format!("unknown --baseline-frame '{other}' (star-mean, member)"))),
    };
    if args.two_way_check {
        options.two_way_check_deg = Some((10.0, 30.0));
    }
    if !(args.max_rotation_error_deg > 0.0) {
        return Err(CliError::usage("--max-rotation-error-deg must be > 0"));
    }
    options.rotation.max_rotation_error_deg = args.max_rotation_error_deg;
    options.min_component_size = args.min_component_size.max(1);

    let (mut set, names) = read_star_set(stars_dir, mode)?;
    if let Some(dir) = &args.known_intrinsics {
        let known = read_model(dir)
            .map_err(|e| CliError::input(anyhow::anyhow!("--known-intrinsics {}: {e}", dir.display())))?;
        options.known_cameras = apply_known_intrinsics(&mut set, &known);
        options.refine_known = args.refine_intrinsics;
        tracing::info!("{} camera(s) with known intrinsics from {}", options.known_cameras.len(), dir.display());
    }
    tracing::info!("read {} stars over {} images from {}", set.stars.len(), set.images.len(), stars_dir.display());
    let result = merge_stars(&set, &options).bad_input()?;
    let format = match args.output_type {
        OutputType::Bin => ModelFormat::Binary,
        OutputType::Txt => ModelFormat::Text,
    };
    write_result(output, format, &set, &names, &result)?;
    let s = &result.stats;
    println!(
        "merged {} stars ({} edges) into {} model(s) in {}: {}; {} image(s) dropped; rotation averaging {:.2} s ({} outlier edges), similarity averaging {:.2} s ({} outlier edges, {} gated by triangulation angle)",
        s.num_stars,
        s.num_edges,
        result.components.len(),
        output.display(),
        result.components.iter().map(|c| c.reconstruction.images.len().to_string()).collect::<Vec<_>>().join(" + "),
        result.dropped_images.len(),
        s.rotation_seconds,
        s.rotation_outliers,
        s.similarity_seconds,
        s.similarity_outliers,
        s.triangulation_gated,
    );
    for (id, reason) in &result.dropped_images {
        println!("  dropped {}: {}", set.images[id].name, reason.describe());
    }
    Ok(())
}

/// Reads a star folder (docs/merge-stars.md) into the in-memory star set; also returns the
/// star model names (index = star index).
pub fn read_star_set(dir: &Path, mode: IntrinsicsMode) -> Result<(StarSet, Vec<String>), CliError> {
    let manifest_path = dir.join(MANIFEST);
    let text = std::fs::read_to_string(&manifest_path)
        .map_err(|e| CliError::input(anyhow::anyhow!("{}: cannot read: {e}", manifest_path.display())))?;
    let manifest =
        Manifest::parse(&text).map_err(|e| CliError::input(anyhow::anyhow!("{}: {e}", manifest_path.display())))?;
    if let Some(f) = &manifest.format {
        if f != FORMAT_NAME {
            return Err(CliError::input(anyhow::anyhow!(
                "{}: format is '{f}', expected '{FORMAT_NAME}'",
                manifest_path.display()
            )));
        }
    }
    if let Some(v) = manifest.version {
        if v != FORMAT_VERSION {
            return Err(CliError::input(anyhow::anyhow!(
                "{}: version {v} is not supported (only {FORMAT_VERSION})",
                manifest_path.display()
            )));
        }
    }
    if manifest.stars.is_empty() {
        return Err(CliError::input(anyhow::anyhow!("{}: no [[star]] entries", manifest_path.display())));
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
            CliError::input(anyhow::anyhow!("{} star {l} (model '{}'): {msg}", manifest_path.display(), entry.model))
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
pub fn apply_known_intrinsics(set: &mut StarSet, known: &Reconstruction) -> std::collections::BTreeSet<u32> {
    let by_name = known.image_ids_by_name();
    let mut out = std::collections::BTreeSet::new();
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

/// Writes the merged components and `merge_report.json`.
fn write_result(
    output: &Path,
    format: ModelFormat,
    set: &StarSet,
    names: &[String],
    result: &MergeResult,
) -> Result<(), CliError> {
    std::fs::create_dir_all(output)
        .map_err(|e| CliError::failure(anyhow::anyhow!("{}: cannot create: {e}", output.display())))?;
    let mut comps = Vec::new();
    for (k, c) in result.components.iter().enumerate() {
        let dir = output.join(k.to_string());
        write_model(&c.reconstruction, &dir, format).failed()?;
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
        "stats": {
            "num_stars": s.num_stars, "num_edges": s.num_edges, "two_way_rejected": s.two_way_rejected,
            "rotation_outliers": s.rotation_outliers, "triangulation_gated": s.triangulation_gated,
            "similarity_outliers": s.similarity_outliers, "rotation_seconds": s.rotation_seconds,
            "similarity_seconds": s.similarity_seconds,
        },
    });
    let path = output.join("merge_report.json");
    let text = serde_json::to_string_pretty(&report).failed()?;
    std::fs::write(&path, text).map_err(|e| CliError::failure(anyhow::anyhow!("{}: cannot write: {e}", path.display())))
}

fn simulate(args: &MergeStarsArgs, gt_dir: &Path, out: &Path) -> Result<(), CliError> {
    let gt = read_model(gt_dir)
        .map_err(|e| CliError::input(anyhow::anyhow!("--simulate-from {}: {e}", gt_dir.display())))?;
    let opts = StarSimulationOptions {
        max_neighbors: args.neighbors,
        rotation_noise_deg: args.rotation_noise_deg,
        direction_noise_deg: args.direction_noise_deg,
        baseline_noise_rel: args.baseline_noise,
        focal_noise_rel: args.focal_noise,
        scale_range: (args.scale_min, args.scale_max),
        outlier_star_fraction: args.outlier_stars,
        swapped_member_fraction: args.swapped_members,
        seed: args.seed,
        ..Default::default()
    };
    for (name, v) in [
        ("--rotation-noise-deg", args.rotation_noise_deg),
        ("--direction-noise-deg", args.direction_noise_deg),
        ("--baseline-noise", args.baseline_noise),
        ("--focal-noise", args.focal_noise),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            return Err(CliError::usage(&format!("{name} must be a finite number ≥ 0")));
        }
    }
    for (name, v) in [("--outlier-stars", args.outlier_stars), ("--swapped-members", args.swapped_members)] {
        if !(0.0..=1.0).contains(&v) {
            return Err(CliError::usage(&format!("{name} must be in [0, 1]")));
        }
    }
    let sim = simulate_stars(&gt, &opts).bad_input()?;
    write_star_set(out, &gt, &sim, args, gt_dir)?;
    println!(
        "wrote {} stars over {} images to {} ({} outlier stars, {} swapped pairs)",
        sim.stars.stars.len(),
        sim.stars.images.len(),
        out.display(),
        sim.outlier_stars.len(),
        sim.swapped.len()
    );
    Ok(())
}

/// Writes a simulated star set: one COLMAP model per star (`star_NNNNN/`, binary, one camera per
/// view holding that star's focal estimate), `stars.toml` and `simulation.toml`.
pub fn write_star_set(
    out: &Path,
    gt: &Reconstruction,
    sim: &SimulatedStars,
    args: &MergeStarsArgs,
    gt_dir: &Path,
) -> Result<(), CliError> {
    std::fs::create_dir_all(out)
        .map_err(|e| CliError::failure(anyhow::anyhow!("{}: cannot create: {e}", out.display())))?;
    let mut manifest = Manifest { format: Some(FORMAT_NAME.into()), version: Some(FORMAT_VERSION), stars: Vec::new() };
    let mut record = SimulationRecord {
        source: gt_dir.display().to_string(),
        seed: args.seed,
        rotation_noise_deg: args.rotation_noise_deg,
        direction_noise_deg: args.direction_noise_deg,
        scales: BTreeMap::new(),
        outlier_stars: Vec::new(),
        swapped: Vec::new(),
    };
    let set = &sim.stars;
    let star_name = |l: usize| format!("star_{l:05}");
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
                .ok_or_else(|| CliError::input(anyhow::anyhow!("image {} has no camera", im.name)))?;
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
        let dir = out.join(star_name(l));
        write_model(&rec, &dir, ModelFormat::Binary).failed()?;
        manifest.stars.push(entry);
        record.scales.insert(star_name(l), sim.scales[l]);
    }
    record.outlier_stars = sim.outlier_stars.iter().map(|&l| star_name(l)).collect();
    record.swapped = sim
        .swapped
        .iter()
        .map(|&(l, a, b)| [star_name(l), set.images[&a].name.clone(), set.images[&b].name.clone()])
        .collect();
    let write = |name: &str, text: String| -> Result<(), CliError> {
        let path = out.join(name);
        std::fs::write(&path, text)
            .map_err(|e| CliError::failure(anyhow::anyhow!("{}: cannot write: {e}", path.display())))
    };
    write(MANIFEST, manifest.to_toml())?;
    write("simulation.toml", record.to_toml())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use gluemap_core::estimators::star_simulation::ring_scene;
    use gluemap_core::eval::{evaluate, Protocol};

    fn args() -> MergeStarsArgs {
        MergeStarsArgs {
            stars: None,
            output: None,
            output_type: OutputType::Bin,
            intrinsics_mode: "shared".into(),
            formulation: "scaled".into(),
            baseline_frame: "star-mean".into(),
            two_way_check: false,
            max_rotation_error_deg: 5.0,
            min_component_size: 3,
            known_intrinsics: None,
            refine_intrinsics: false,
            simulate_from: None,
            out: None,
            neighbors: 8,
            rotation_noise_deg: 0.0,
            direction_noise_deg: 0.0,
            baseline_noise: 0.0,
            focal_noise: 0.05,
            outlier_stars: 0.0,
            swapped_members: 0.0,
            scale_min: 0.1,
            scale_max: 10.0,
            seed: 1,
        }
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

    /// Simulate → write → read → merge → evaluate, through the files.
    #[test]
    fn simulated_star_set_round_trips_through_files() {
        let tmp = tempfile::tempdir().unwrap();
        let gt = ring_scene(30, 5);
        let gt_dir = tmp.path().join("gt");
        write_model(&gt, &gt_dir, ModelFormat::Binary).unwrap();
        let stars_dir = tmp.path().join("stars");
        let mut a = args();
        a.simulate_from = Some(gt_dir.clone());
        a.out = Some(stars_dir.clone());
        run(a).unwrap_or_else(|e| panic!("{e}"));
        assert!(stars_dir.join(MANIFEST).is_file() && stars_dir.join("star_00000").is_dir());

        let (set, names) = read_star_set(&stars_dir, IntrinsicsMode::Shared).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(set.stars.len(), 30);
        assert_eq!(names[3], "star_00003");
        assert_eq!(set.cameras.len(), 1);
        assert!(set.stars[0].views[1].triangulation_angle_deg.is_some());

        let out = tmp.path().join("model");
        let mut a = args();
        a.stars = Some(stars_dir.clone());
        a.output = Some(out.clone());
        run(a).unwrap_or_else(|e| panic!("{e}"));
        let est = read_model(&out.join("0")).unwrap();
        let report = evaluate(&gt, &est, Protocol::Colmap, &[1.0]).unwrap();
        assert!(report.auc_at(1.0).unwrap() > 99.999, "{report}");
        // Focal: the median of noisy samples stays near the truth (800).
        let f = est.cameras.values().next().unwrap().mean_focal_length();
        assert!((f - 800.0).abs() < 30.0, "focal {f}");
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("merge_report.json")).unwrap()).unwrap();
        assert_eq!(json["components"][0]["num_images"], 30);
        assert_eq!(json["components"][0]["star_scales"].as_object().unwrap().len(), 30);

        // Known intrinsics replace the average.
        let mut known = gt.clone();
        known.cameras.get_mut(&1).unwrap().params[0] = 1234.0;
        let known_dir = tmp.path().join("known");
        write_model(&known, &known_dir, ModelFormat::Text).unwrap();
        let mut a = args();
        a.stars = Some(stars_dir);
        a.output = Some(out.clone());
        a.known_intrinsics = Some(known_dir);
        run(a).unwrap_or_else(|e| panic!("{e}"));
        let est = read_model(&out.join("0")).unwrap();
        assert_eq!(est.cameras.values().next().unwrap().params[0], 1234.0);
    }
}
