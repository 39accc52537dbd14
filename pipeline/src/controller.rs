//! The controller: validates a configuration, resolves every plugin slot through the
//! [`PluginRegistry`], and runs the stages in order, each cached under `<out>/cache/<stage>/`
//! ([`crate::cache`]) so a rerun skips what is valid and resumes what was interrupted.
//!
//! ```text
//! features ─► matching ─► view_graph ─► local ─► motion_averaging ─► bundle_adjustment
//! (SIFT → DB)  (pairs,     (scores,      (stars)   (intrinsics,        (SIFT tracks,
//!               verified    dynamic                 rotation and        triangulation,
//!               geometry)   threshold,              similarity          BA rounds)
//!                           stars)                  averaging)
//! ```
//!
//! Outputs: `<out>/database.db`, `<out>/sparse/<k>/` (one COLMAP model per component, largest
//! first; `<out>/sparse/coarse/<k>/` the motion-averaging result), `<out>/report.json`,
//! `<out>/report.html` ([`crate::report_html`]), and
//! with `[export] formats` `<out>/export/<k>/` ([`crate::export`], rewritten every run).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use gluemap_core::estimators::motion_averaging::{merge_stars, MergeOptions};
use gluemap_core::estimators::star::{LocalStar, StarImage, StarSet};
use gluemap_core::estimators::StarScaleInit;
use gluemap_core::optim::loss::{BuiltinLoss, LossKind};
use gluemap_core::pipeline::config::{PipelineConfig, EXPORT_FORMATS, LOCAL_EXECUTION_KEYS, TRACK_KINDS};
use gluemap_core::pipeline::stages::{PairEvidence, Star};
use gluemap_core::plugin::{LocalReconstructorArgs, PluginKind, PluginRegistry};
use gluemap_core::scene::{CameraId, CameraModelId, CorrespondenceGraph, ImageId, Reconstruction};
use gluemap_interop::database::{import_database, Database};
use gluemap_interop::model::{read_model, write_model, ModelFormat};
use serde::{Deserialize, Serialize};

use crate::cache::{self, CacheState, Hasher, StageCache, StageKey, CACHE_VERSION};
use crate::calibration::{calibrate_view_graph, recalibrate_cameras, refined_focal_changes};
use crate::correspondences::load_correspondence_graph;
use crate::error::{PipelineError, ResultExt};
use crate::features::{
    extract_features, open_or_create_database, parse_camera_params, CameraMode, FeatureExtractionOptions,
};
use crate::image_list::list_images;
use crate::matching::{candidate_pairs, images_with_features, match_and_verify, DescriptorSearch, MatchingOptions};
use crate::progress::Progress;
use crate::refinement::{
    deep_stats_json, refine_components, virtual_tracks_of_components, with_deep_tracks, RefinedComponent,
};
use crate::report::{LeftOut, RunReport, StageReport};
use crate::report_html::{write_report_html, HtmlInputs};
use crate::star_depth::{process_star_depth, LocalStarResult};
use crate::star_io::CachedStar;
use crate::view_graph::{build_view_graph, ViewGraphOutput};

/// The stages of a run, in order; `--from <name>` restarts at one.
pub const STAGES: &[StageInfo] = &[
    StageInfo { name: "features", what: "keypoints and descriptors into the COLMAP database (or a database import)" },
    StageInfo { name: "matching", what: "candidate pairs (retrieval), descriptor matching, geometric verification" },
    StageInfo { name: "view_graph", what: "pair scores, dynamic thresholding, stars (paper §3.1–3.2)" },
    StageInfo { name: "local", what: "star (local) reconstructions by the local-reconstructor backend" },
    StageInfo { name: "motion_averaging", what: "intrinsics, rotation and similarity averaging (paper §3.3)" },
    StageInfo { name: "bundle_adjustment", what: "SIFT tracks, triangulation, bundle adjustment rounds (paper §3.4)" },
];

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StageInfo {
    pub name: &'static str,
    pub what: &'static str,
}

/// How a run is driven (not part of the configuration file).
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Restart at this stage (it and all later stages are recomputed).
    pub from: Option<String>,
    pub progress: Progress,
}

/// The marker of a gluemap output folder: what it was made from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct RunIdentity {
    format: String,
    images: String,
    database: String,
}

const RUN_MARKER: &str = "run.json";

/// Checks everything that can be checked before any work: paths, every plugin slot's name,
/// loss names, option values. Returns the registry the run resolves its plugins from.
pub fn validate(cfg: &PipelineConfig) -> Result<PluginRegistry, PipelineError> {
    let images = cfg.resolve(&cfg.run.images);
    let database = cfg.resolve(&cfg.run.database);
    if cfg.run.images.as_os_str().is_empty() && cfg.run.database.as_os_str().is_empty() {
        return Err(PipelineError::bad("[run] images is empty: name the folder of input images (or [run] database)"));
    }
    if !cfg.run.images.as_os_str().is_empty() && !images.is_dir() {
        return Err(PipelineError::bad(format!("[run] images: {} is not a directory", images.display())));
    }
    if !cfg.run.database.as_os_str().is_empty() && !database.is_file() {
        return Err(PipelineError::bad(format!("[run] database: {} does not exist", database.display())));
    }
    if !cfg.run.masks.as_os_str().is_empty() && !cfg.resolve(&cfg.run.masks).is_dir() {
        return Err(PipelineError::bad(format!(
            "[run] masks: {} is not a directory",
            cfg.resolve(&cfg.run.masks).display()
        )));
    }
    if !cfg.run.ground_truth.as_os_str().is_empty() && !cfg.resolve(&cfg.run.ground_truth).is_dir() {
        return Err(PipelineError::bad(format!(
            "[run] ground_truth: {} is not a directory",
            cfg.resolve(&cfg.run.ground_truth).display()
        )));
    }
    if cfg.run.output.as_os_str().is_empty() {
        return Err(PipelineError::bad("[run] output is empty: name an output folder"));
    }
    let output: PathBuf = cfg.resolve(&cfg.run.output);
    if output.exists() && !output.is_dir() {
        return Err(PipelineError::bad(format!("[run] output: {} exists and is not a directory", output.display())));
    }
    let model: CameraModelId =
        cfg.features.camera_model.parse().map_err(|e| PipelineError::bad(format!("[features] camera_model: {e}")))?;
    parse_camera_params(&cfg.features.camera_params, model)
        .map_err(|e| PipelineError::bad(format!("[features] {e}")))?;
    CameraMode::parse(&cfg.features.intrinsics_mode)
        .map_err(|e| PipelineError::bad(format!("[features] intrinsics_mode: {e}")))?;
    matching_search(cfg)?;
    if !["prior", "known"].contains(&cfg.run.database_intrinsics.as_str()) {
        return Err(PipelineError::bad(format!(
            "[run] database_intrinsics = \"{}\": known values are prior, known",
            cfg.run.database_intrinsics
        )));
    }
    let registry = PluginRegistry::with_dynamic(&cfg.plugins.load, &cfg.base_dir)?;
    // Every slot resolves by name before any work (an unknown name names the known ones).
    registry.create_feature_extractor(&cfg.features.extractor, cfg)?;
    registry.create_retriever(&cfg.retrieval.retriever, cfg)?;
    registry.create_pair_scorer(&cfg.pair_scoring.scorer, cfg)?;
    // An unknown backend is refused with the known names; a plugin backend (e.g. the Python
    // bridge) is created once here so that a missing package, adapter or weights file stops the
    // run before any work (exit 2). Built-ins are created when the local stage runs.
    if !["local", "ray"].contains(&cfg.local.executor.as_str()) {
        return Err(PipelineError::bad(format!(
            "[local] executor = \"{}\": known values are local, ray",
            cfg.local.executor
        )));
    }
    if cfg.local.executor == "ray" {
        if !registry.is_dynamic(PluginKind::LocalReconstructor, &cfg.local.backend) || cfg.local.backend != "python" {
            return Err(PipelineError::bad(format!(
                "[local] executor = \"ray\" runs Python adapters as Ray tasks: it needs backend = \"python\" (the Python bridge), not \"{}\"",
                cfg.local.backend
            )));
        }
        if !(cfg.local.ray_gpus_per_star >= 0.0 && cfg.local.ray_gpus_per_star.is_finite()) {
            return Err(PipelineError::bad(format!(
                "[local] ray_gpus_per_star = {}: must be ≥ 0",
                cfg.local.ray_gpus_per_star
            )));
        }
    }
    let backend_options = cfg.local.backend_options();
    let args = LocalReconstructorArgs {
        options: &backend_options,
        base_dir: &cfg.base_dir,
        seed: cfg.run.seed,
        correspondences: None,
        images_dir: None,
    };
    if !registry.has(PluginKind::LocalReconstructor, &cfg.local.backend)
        || registry.is_dynamic(PluginKind::LocalReconstructor, &cfg.local.backend)
    {
        registry.create_local_reconstructor(&cfg.local.backend, &args)?;
    }
    if cfg.local.tracker != "none" {
        registry.create_tracker(&cfg.local.tracker, cfg, None)?;
    }
    let ba = &cfg.bundle_adjustment;
    registry.create_loss(&ba.loss, ba.loss_scale, &toml::Table::new())?;
    builtin_loss("bundle_adjustment.virtual_loss", &ba.virtual_loss, ba.virtual_loss_scale)?;
    if !(ba.second_pass_min_focal_change.is_finite() && ba.second_pass_min_focal_change >= 0.0) {
        return Err(PipelineError::bad(format!(
            "[bundle_adjustment] second_pass_min_focal_change = {}: must be a fraction >= 0 (0: never)",
            ba.second_pass_min_focal_change
        )));
    }
    if !(ba.virtual_weight.is_finite() && ba.virtual_weight > 0.0) {
        return Err(PipelineError::bad(format!(
            "[bundle_adjustment] virtual_weight = {}: must be a positive number",
            ba.virtual_weight
        )));
    }
    let local = &cfg.local;
    if !["depth", "backend"].contains(&local.covisibility.as_str()) {
        return Err(PipelineError::bad(format!(
            "[local] covisibility = \"{}\": known values are depth, backend",
            local.covisibility
        )));
    }
    if !(local.covisibility_threshold_px > 0.0 && local.covisibility_threshold_px.is_finite())
        || local.covisibility_stride == 0
    {
        return Err(PipelineError::bad(format!(
            "[local] covisibility_threshold_px must be a positive number of pixels and covisibility_stride at least 1 (got {}, {})",
            local.covisibility_threshold_px, local.covisibility_stride
        )));
    }
    if let Some(bad) = cfg.export.formats.iter().find(|f| !EXPORT_FORMATS.contains(&f.as_str())) {
        return Err(PipelineError::bad(format!(
            "[export] formats: unknown format \"{bad}\"; known formats are {}",
            EXPORT_FORMATS.join(", ")
        )));
    }
    if cfg.export.formats.iter().any(|f| f == "undistorted") && cfg.run.images.as_os_str().is_empty() {
        return Err(PipelineError::bad("[export] formats has undistorted, which reads the images: set [run] images"));
    }
    let tracks = &cfg.tracks;
    if let Some(bad) = tracks.use_tracks.iter().find(|k| !TRACK_KINDS.contains(&k.as_str())) {
        return Err(PipelineError::bad(format!(
            "[tracks] use: unknown track kind \"{bad}\"; known kinds are {}",
            TRACK_KINDS.join(", ")
        )));
    }
    if !tracks.uses("sift") {
        return Err(PipelineError::bad(
            "[tracks] use must include \"sift\": the refinement starts from the triangulated SIFT tracks (a run on deep and virtual tracks alone is not supported)",
        ));
    }
    if !((0.0..=1.0).contains(&tracks.virtual_global_fraction)
        && tracks.virtual_max_angle_error_deg > 0.0
        && tracks.virtual_max_angle_error_deg.is_finite())
    {
        return Err(PipelineError::bad(format!(
            "[tracks] virtual_global_fraction must be in [0, 1] and virtual_max_angle_error_deg positive (got {}, {})",
            tracks.virtual_global_fraction, tracks.virtual_max_angle_error_deg
        )));
    }
    let ma = &cfg.motion_averaging;
    builtin_loss("motion_averaging.rotation_loss", &ma.rotation_loss, ma.rotation_loss_scale)?;
    builtin_loss("motion_averaging.similarity_loss", &ma.similarity_loss, ma.similarity_loss_scale)?;
    ma.star_scale_init
        .parse::<StarScaleInit>()
        .map_err(|e| PipelineError::bad(format!("[motion_averaging] star_scale_init: {e}")))?;
    if !(0.0..=1.0).contains(&ma.min_overlap) {
        return Err(PipelineError::bad(format!(
            "[motion_averaging] min_overlap must be in [0, 1], got {}",
            ma.min_overlap
        )));
    }
    let ps = &cfg.pair_scoring;
    if !(ps.threshold_step > 0.0 && ps.min_threshold <= ps.initial_threshold) {
        return Err(PipelineError::bad(format!(
            "[pair_scoring]: need threshold_step > 0 and min_threshold <= initial_threshold (got step {}, {} .. {})",
            ps.threshold_step, ps.min_threshold, ps.initial_threshold
        )));
    }
    if cfg.view_graph.max_neighbors == 0 {
        return Err(PipelineError::bad("[view_graph] max_neighbors must be at least 1"));
    }
    let vgc = &cfg.view_graph;
    if !(vgc.relative_pose_max_error_px > 0.0 && vgc.relative_pose_max_error_px.is_finite()) {
        return Err(PipelineError::bad(format!(
            "[view_graph] relative_pose_max_error_px must be a positive number of pixels, got {}",
            vgc.relative_pose_max_error_px
        )));
    }
    if !(0.0..=1.0).contains(&vgc.relative_pose_min_inlier_ratio) {
        return Err(PipelineError::bad(format!(
            "[view_graph] relative_pose_min_inlier_ratio must be in [0, 1], got {}",
            vgc.relative_pose_min_inlier_ratio
        )));
    }
    Ok(registry)
}

fn builtin_loss(key: &str, name: &str, scale: f64) -> Result<BuiltinLoss, PipelineError> {
    let kind: LossKind = name
        .parse()
        .map_err(|e| PipelineError::bad(format!("{key} = \"{name}\": {e} (motion averaging takes built-in losses)")))?;
    BuiltinLoss::new(kind, scale).map_err(|e| PipelineError::bad(format!("{key}: {e}")))
}

/// Checks `--from`.
fn stage_index(name: &str) -> Result<usize, PipelineError> {
    STAGES.iter().position(|s| s.name == name).ok_or_else(|| {
        PipelineError::bad(format!(
            "--from {name}: no such stage (stages: {})",
            STAGES.iter().map(|s| s.name).collect::<Vec<_>>().join(", ")
        ))
    })
}

/// Refuses an output folder that holds something other than this run's outputs.
fn prepare_output(out: &Path, identity: &RunIdentity) -> Result<(), PipelineError> {
    let marker = out.join("cache").join(RUN_MARKER);
    if out.is_dir() {
        let non_empty = std::fs::read_dir(out).map(|mut d| d.next().is_some()).unwrap_or(false);
        if non_empty {
            let Ok(text) = std::fs::read_to_string(&marker) else {
                return Err(PipelineError::bad(format!(
                    "[run] output: {} is not empty and is not a gluemap output folder (no cache/{RUN_MARKER}); refusing to write into it — choose another folder",
                    out.display()
                )));
            };
            let found: RunIdentity = serde_json::from_str(&text).map_err(|e| {
                PipelineError::bad(format!(
                    "[run] output: {}: unreadable run marker ({e}); choose another folder",
                    marker.display()
                ))
            })?;
            if &found != identity {
                return Err(PipelineError::bad(format!(
                    "[run] output: {} holds a different run (images '{}', database '{}'; this run: images '{}', database '{}') — choose another folder or delete it",
                    out.display(),
                    found.images,
                    found.database,
                    identity.images,
                    identity.database
                )));
            }
            return Ok(());
        }
    }
    cache::create_dir(&out.join("cache"))?;
    cache::write_json(&marker, identity)
}

/// The TOML text of the named config sections (what a stage reads), for its key.
fn config_hash(cfg: &PipelineConfig, sections: &[&str], extra: &[(&str, String)]) -> String {
    let table = PipelineConfig::defaults_table();
    let mut current = toml::Table::try_from(cfg).unwrap_or(table);
    // Where stars run does not change what they are: a run resumes on either executor.
    if let Some(toml::Value::Table(local)) = current.get_mut("local") {
        for k in LOCAL_EXECUTION_KEYS {
            local.remove(*k);
        }
    }
    let mut h = Hasher::default();
    for s in sections {
        h.update_str(s);
        if let Some(v) = current.get(*s) {
            h.update_str(&v.to_string());
        }
    }
    for (k, v) in extra {
        h.update_str(k).update_str(v);
    }
    h.hex()
}

fn key(stage: &str, config_hash: String, inputs: &[&str]) -> StageKey {
    let mut h = Hasher::default();
    for i in inputs {
        h.update_str(i);
    }
    StageKey { stage: stage.into(), version: CACHE_VERSION, config_hash, inputs_hash: h.hex() }
}

/// Runs the pipeline (see the module documentation) on a rayon pool of `[run] threads`.
pub fn run(cfg: &PipelineConfig, options: &RunOptions) -> Result<RunReport, PipelineError> {
    let registry = validate(cfg)?;
    let from = options.from.as_deref().map(stage_index).transpose()?;
    let threads = if cfg.run.threads == 0 {
        std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
    } else {
        cfg.run.threads as usize
    };
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().failed_in("run")?;
    pool.install(|| Run { cfg, registry: &registry, from, progress: options.progress, threads }.execute())
}

/// The features stage's camera sets: those whose intrinsics the run holds fixed, and those that came
/// with an imported `[run] database` (the only ones `[view_graph] merge_identical_cameras` merges).
struct FeatureCameras {
    known: BTreeSet<CameraId>,
    imported: BTreeSet<CameraId>,
}

struct Run<'a> {
    cfg: &'a PipelineConfig,
    registry: &'a PluginRegistry,
    from: Option<usize>,
    progress: Progress,
    threads: usize,
}

impl Run<'_> {
    fn forced(&self, stage: &str) -> bool {
        let i = STAGES.iter().position(|s| s.name == stage).unwrap_or(0);
        self.from.is_some_and(|f| i >= f)
    }

    fn execute(&self) -> Result<RunReport, PipelineError> {
        let start = Instant::now();
        let cfg = self.cfg;
        let out = cfg.resolve(&cfg.run.output);
        let images_dir = (!cfg.run.images.as_os_str().is_empty()).then(|| cfg.resolve(&cfg.run.images));
        let source_db = (!cfg.run.database.as_os_str().is_empty()).then(|| cfg.resolve(&cfg.run.database));
        let canonical = |p: &Option<PathBuf>| {
            p.as_ref().map(|p| std::fs::canonicalize(p).unwrap_or(p.clone()).display().to_string()).unwrap_or_default()
        };
        let identity = RunIdentity {
            format: "gluemap-run-1".into(),
            images: canonical(&images_dir),
            database: canonical(&source_db),
        };
        if let (Some(src), true) = (&source_db, out.join("database.db").exists()) {
            if std::fs::canonicalize(src).ok() == std::fs::canonicalize(out.join("database.db")).ok() {
                return Err(PipelineError::bad(format!(
                    "[run] database {} is the output's own database; name the source database, not <out>/database.db",
                    src.display()
                )));
            }
        }
        let names = match &images_dir {
            Some(dir) => {
                let names = list_images(dir)?;
                if names.is_empty() {
                    return Err(PipelineError::bad(format!(
                        "[run] images: {}: no JPEG/PNG/TIFF images found",
                        dir.display()
                    )));
                }
                names
            }
            None => Vec::new(),
        };
        prepare_output(&out, &identity)?;
        let mut report = RunReport::new(cfg, self.threads);

        // ---- features
        let t = Instant::now();
        let mut names_hash = Hasher::default();
        for n in &names {
            names_hash.update_str(n);
        }
        let features_key = key(
            "features",
            config_hash(
                cfg,
                &["features"],
                &[
                    ("masks", cfg.run.masks.display().to_string()),
                    ("database_intrinsics", cfg.run.database_intrinsics.clone()),
                ],
            ),
            &[&names_hash.hex(), &identity.images, &identity.database],
        );
        let features_cache = StageCache::new(&out, "features");
        let db_path = out.join("database.db");
        let state = features_cache.state(&features_key, self.forced("features"));
        let cached = matches!(state, CacheState::Complete(_));
        let (db, features_hash, FeatureCameras { known: known_cameras, imported: imported_cameras }) = self
            .features_stage(
                &features_cache,
                &features_key,
                state,
                &db_path,
                &images_dir,
                &source_db,
                &names,
                &mut report,
            )?;
        report.stage(StageReport::new("features", t, cached));
        // A plugin's state (a model on a GPU, a Ray cluster's actors) lives from validation to
        // the end of the stage that uses it, not through the later ones.
        self.registry.release_instances(PluginKind::FeatureExtractor);

        // ---- matching
        let t = Instant::now();
        let (matching_hash, cached) = self.matching_stage(&out, &db, &features_hash, &mut report)?;
        report.stage(StageReport::new("matching", t, cached));
        self.registry.release_instances(PluginKind::Retriever);

        // ---- view graph
        let t = Instant::now();
        let mut graph = load_correspondence_graph(&db, cfg.matching.min_num_inliers as usize)?;
        drop(db);
        let merged_cameras = cfg.view_graph.merge_identical_cameras.then(|| {
            let m = crate::shared_cameras::merge_identical_cameras(&mut graph, &known_cameras, &imported_cameras);
            if !m.merged.is_empty() {
                tracing::info!(
                    "identical cameras merged: {} cameras become {} ([view_graph] merge_identical_cameras)",
                    m.cameras_before,
                    m.cameras_after()
                );
            }
            m
        });
        report.counts.images = graph.images.len();
        report.counts.verified_pairs = graph.pairs.len();
        if graph.pairs.is_empty() {
            return Err(PipelineError::bad(format!(
                "no two of the {} images overlap: none of the {} candidate pairs has a verified two-view geometry with at least {} inliers (identical or unrelated images?)",
                graph.images.len(),
                report.counts.candidate_pairs,
                cfg.matching.min_num_inliers
            )));
        }
        // View-graph calibration (deterministic given the matches, the [view_graph] options,
        // the known cameras and the seed): its result changes stars and tracks, so the later
        // stage keys take `graph_hash` in place of the matching output's hash.
        let calibration = if cfg.view_graph.calibrate_focal_lengths {
            let s = calibrate_view_graph(&mut graph, &known_cameras, &cfg.view_graph, cfg.run.seed)?;
            for (id, before, after) in &s.cameras {
                tracing::info!("view-graph calibration: camera {id} focal length {before:.1} -> {after:.1} px");
            }
            for (id, reason) in &s.rejected {
                tracing::info!("view-graph calibration: camera {id} keeps its focal length: {reason}");
            }
            tracing::info!(
                "view-graph calibration: {} pair(s) re-estimated, {} dropped, {} of {} inconsistent with the focal lengths ({:.1} s)",
                s.reestimated_pairs,
                s.dropped_pairs,
                s.inconsistent_pairs,
                s.observations,
                s.seconds
            );
            Some(s)
        } else {
            None
        };
        let graph_hash = {
            let mut h = Hasher::default();
            h.update_str(&matching_hash).update_str(&config_hash(cfg, &["view_graph"], &[]));
            let known: Vec<String> = known_cameras.iter().map(|c| c.to_string()).collect();
            h.update_str(&known.join(",")).update_str(&cfg.run.seed.to_string());
            h.hex()
        };
        report.counts.verified_pairs = graph.pairs.len();
        if graph.pairs.is_empty() {
            return Err(PipelineError::failed(
                "view_graph",
                "view-graph calibration dropped every pair (none kept enough inliers as a calibrated pair); rerun with --set view_graph.calibrate_focal_lengths=false or a larger view_graph.relative_pose_max_error_px",
            ));
        }
        self.score_pairs(&mut graph)?;
        let vg = build_view_graph(&graph, cfg)?;
        let view_graph_cache = StageCache::new(&out, "view_graph");
        let vg_hash = vg.hash();
        let vg_key =
            key("view_graph", config_hash(cfg, &["pair_scoring", "view_graph", "retrieval"], &[]), &[&graph_hash]);
        view_graph_cache.begin(&vg_key, true)?;
        cache::write_json(&view_graph_cache.path("view_graph.json"), &vg.to_json(&graph))?;
        view_graph_cache.complete(&vg_key, &vg_hash)?;
        report.counts.stars = vg.stars.len();
        report.view_graph = vg.summary_json();
        if let (Some(c), Some(obj)) = (&calibration, report.view_graph.as_object_mut()) {
            obj.insert("calibration".into(), c.to_json());
        }
        if let (Some(m), Some(obj)) = (&merged_cameras, report.view_graph.as_object_mut()) {
            obj.insert("merged_cameras".into(), m.to_json());
        }
        for (&id, reason) in &vg.left_out {
            report.left_out.push(LeftOut {
                name: graph.images[&id].name.clone(),
                stage: "view_graph",
                reason: reason.clone(),
            });
        }
        report.stage(StageReport::new("view_graph", t, false));
        self.registry.release_instances(PluginKind::PairScorer);
        let graph = Arc::new(graph);

        // ---- local
        let t = Instant::now();
        let (stars, local_hash, cached, stars_use_graph_intrinsics) =
            self.local_stage(&out, "local", &graph, &vg, &vg_hash, &graph_hash, &mut report)?;
        report.stage(StageReport::new("local", t, cached));
        self.registry.release_instances(PluginKind::LocalReconstructor);
        self.registry.release_instances(PluginKind::Tracker);

        // ---- motion averaging
        let t = Instant::now();
        let (coarse, star_scales, ma_hash, cached) = self.motion_averaging_stage(
            &out,
            "motion_averaging",
            &graph,
            &stars,
            &local_hash,
            &known_cameras,
            &mut report,
        )?;
        report.stage(StageReport::new("motion_averaging", t, cached));

        if coarse.is_empty() {
            cache::write_json(&out.join("report.json"), &report.to_json())?;
            let inputs = HtmlInputs { report: &report, models: &[], graph: &graph, ground_truth: None };
            write_report_html(&out.join("report.html"), &inputs)?;
            return Err(PipelineError::bad(format!(
                "no component of at least 3 images could be reconstructed from {} images and {} verified pairs (see {})",
                graph.images.len(),
                graph.pairs.len(),
                out.join("report.json").display()
            )));
        }

        // ---- global refinement (bundle adjustment)
        let t = Instant::now();
        let ba_cache = StageCache::new(&out, "bundle_adjustment");
        let ba_key = key(
            "bundle_adjustment",
            config_hash(cfg, &["bundle_adjustment", "tracks", "run"], &[]),
            &[&ma_hash, &graph_hash, &local_hash],
        );
        let state = ba_cache.state(&ba_key, self.forced("bundle_adjustment"));
        let sparse = out.join("sparse");
        let cached = matches!(state, CacheState::Complete(_)) && sparse.is_dir();
        let left_out_path = ba_cache.path("left_out.json");
        let second_pass_path = ba_cache.path("second_pass.json");
        let (refined, deregistered): (Vec<RefinedComponent>, Vec<(String, String)>) = if cached {
            let models = read_components(&sparse)?.into_iter().map(RefinedComponent::from_model).collect();
            report.second_pass = cache::read_json(&second_pass_path).unwrap_or(serde_json::Value::Null);
            (models, cache::read_json(&left_out_path)?)
        } else {
            ba_cache.begin(&ba_key, true)?;
            let mut refined = self.refine(&graph, &stars, &coarse, &star_scales, &known_cameras, &mut report)?;
            let mut coarse = coarse;
            if stars_use_graph_intrinsics {
                if let Some(pass) =
                    self.second_pass(&out, &graph, &graph_hash, &refined, &known_cameras, &mut report)?
                {
                    (refined, coarse) = (pass.refined, pass.coarse);
                }
            }
            cache::write_json(&second_pass_path, &report.second_pass)?;
            let deregistered: Vec<(String, String)> = refined.iter().flat_map(|c| c.deregistered.clone()).collect();
            refined.retain(|c| c.reconstruction.registered_image_ids().len() >= 3);
            let format = if cfg.run.write_text { Some(ModelFormat::Text) } else { None };
            cache::replace_dir_atomic(&sparse, |dir| {
                for (k, c) in refined.iter().enumerate() {
                    write_model(&c.reconstruction, &dir.join(k.to_string()), ModelFormat::Binary)
                        .failed_in("output")?;
                    if let Some(f) = format {
                        write_model(&c.reconstruction, &dir.join(k.to_string()), f).failed_in("output")?;
                    }
                }
                for (k, c) in coarse.iter().enumerate() {
                    write_model(c, &dir.join("coarse").join(k.to_string()), ModelFormat::Binary).failed_in("output")?;
                }
                Ok(())
            })?;
            cache::write_json(&left_out_path, &deregistered)?;
            ba_cache.complete(&ba_key, &hash_models(refined.iter().map(|c| &c.reconstruction)))?;
            (refined, deregistered)
        };
        for (name, reason) in &deregistered {
            report.left_out.push(LeftOut { name: name.clone(), stage: "bundle_adjustment", reason: reason.clone() });
        }
        report.set_components(&refined);
        // An image an earlier stage left out may have been registered after the averaging.
        let in_models: BTreeSet<&str> = refined
            .iter()
            .flat_map(|c| {
                let r = &c.reconstruction;
                r.registered_image_ids().into_iter().filter_map(move |id| r.images.get(&id).map(|im| im.name.as_str()))
            })
            .collect();
        report.left_out.retain(|l| !in_models.contains(l.name.as_str()));
        let mut ground_truth = None;
        if !cfg.run.ground_truth.as_os_str().is_empty() {
            let gt_dir = cfg.resolve(&cfg.run.ground_truth);
            let gt = read_model(&gt_dir).map_err(|e| PipelineError::bad(format!("[run] ground_truth: {e}")))?;
            let models: Vec<Reconstruction> = refined.iter().map(|c| c.reconstruction.clone()).collect();
            let eval = gluemap_core::eval::evaluate_components(
                &gt,
                &models,
                gluemap_core::eval::Protocol::Colmap,
                &[1.0, 3.0, 5.0],
            )
            .map_err(|e| PipelineError::bad(format!("[run] ground_truth {}: {e}", gt_dir.display())))?;
            report.evaluation = eval.to_json();
            ground_truth = Some(gt);
        }
        report.stage(StageReport::new("bundle_adjustment", t, cached));

        if !cfg.export.formats.is_empty() {
            let t = Instant::now();
            let images = (!cfg.run.images.as_os_str().is_empty()).then(|| cfg.resolve(&cfg.run.images));
            let models: Vec<&Reconstruction> = refined.iter().map(|c| &c.reconstruction).collect();
            for e in crate::export::export_models(cfg, &models, &out, images.as_deref())? {
                report.exports.push(serde_json::json!({
                    "model": format!("sparse/{}", e.index),
                    "formats": e.formats,
                    "folder": e.dir.strip_prefix(&out).unwrap_or(&e.dir).to_string_lossy(),
                }));
            }
            report.stage(StageReport::new("export", t, false));
        }
        report.total_seconds = start.elapsed().as_secs_f64();
        report.left_out.sort_by(|a, b| a.name.cmp(&b.name));
        cache::write_json(&out.join("report.json"), &report.to_json())?;
        let models: Vec<&Reconstruction> = refined.iter().map(|c| &c.reconstruction).collect();
        let inputs =
            HtmlInputs { report: &report, models: &models, graph: &graph, ground_truth: ground_truth.as_ref() };
        write_report_html(&out.join("report.html"), &inputs)?;
        Ok(report)
    }

    #[allow(clippy::too_many_arguments)]
    fn features_stage(
        &self,
        stage_cache: &StageCache,
        stage_key: &StageKey,
        state: CacheState,
        db_path: &Path,
        images_dir: &Option<PathBuf>,
        source_db: &Option<PathBuf>,
        names: &[String],
        report: &mut RunReport,
    ) -> Result<(Database, String, FeatureCameras), PipelineError> {
        let cfg = self.cfg;
        let known_path = stage_cache.path("known_cameras.json");
        let imported_path = stage_cache.path("imported_cameras.json");
        if let CacheState::Complete(hash) = &state {
            if db_path.is_file() && imported_path.is_file() {
                let db = Database::open(db_path).bad_input()?;
                let known: BTreeSet<CameraId> = cache::read_json(&known_path)?;
                let imported: BTreeSet<CameraId> = cache::read_json(&imported_path)?;
                return Ok((db, hash.clone(), FeatureCameras { known, imported }));
            }
        }
        let fresh = state != CacheState::Partial || !db_path.exists();
        if fresh && db_path.exists() {
            std::fs::remove_file(db_path).map_err(|e| {
                PipelineError::failed("features", format!("{}: cannot remove stale database: {e}", db_path.display()))
            })?;
        }
        stage_cache.begin(stage_key, fresh)?;
        // Known intrinsics: all cameras when [features] camera_params is given, and with
        // [run] database_intrinsics = "known" the imported database's cameras with a prior focal
        // length. By default an imported prior is what an EXIF focal length is in our own
        // extraction: a starting value that calibration and bundle adjustment refine (COLMAP's
        // and GLOMAP's mappers refine it too; COLMAP sets the flag for EXIF guesses as well).
        let mut known = BTreeSet::new();
        if let Some(src) = source_db {
            if !db_path.exists() {
                let summary =
                    import_database(src, db_path).map_err(|e| PipelineError::bad(format!("[run] database: {e}")))?;
                tracing::info!(
                    "imported {} ({} images, {} keypoint rows, {} two-view geometries)",
                    src.display(),
                    summary.images,
                    summary.keypoints,
                    summary.two_view_geometries
                );
            }
        }
        let db = open_or_create_database(db_path)?;
        // The cameras that came with the imported database (on a resumed run, those of the
        // partial stage's database that the source database holds).
        let imported: BTreeSet<CameraId> = match source_db {
            Some(src) => {
                let source = Database::open_read_only(src)
                    .map_err(|e| PipelineError::bad(format!("[run] database {}: {e}", src.display())))?;
                source.read_all_cameras().bad_input()?.into_iter().map(|c| c.camera_id).collect()
            }
            None => BTreeSet::new(),
        };
        if source_db.is_some() && cfg.run.database_intrinsics == "known" {
            known.extend(
                db.read_all_cameras()
                    .bad_input()?
                    .into_iter()
                    .filter(|c| c.has_prior_focal_length)
                    .map(|c| c.camera_id),
            );
        }
        if let Some(dir) = images_dir {
            let model: CameraModelId = cfg.features.camera_model.parse().bad_input()?;
            let options = FeatureExtractionOptions {
                camera_model: model,
                camera_mode: CameraMode::parse(&cfg.features.intrinsics_mode).map_err(PipelineError::bad)?,
                camera_params: parse_camera_params(&cfg.features.camera_params, model).map_err(PipelineError::bad)?,
                masks: (!cfg.run.masks.as_os_str().is_empty()).then(|| cfg.resolve(&cfg.run.masks)),
                ..FeatureExtractionOptions::default()
            };
            let extractor = self.registry.create_feature_extractor(&cfg.features.extractor, cfg)?;
            let summary = extract_features(&db, dir, names, extractor.as_ref(), &options, &self.progress)?;
            tracing::info!(
                "features: {} images: {} extracted ({} keypoints), {} already in the database, {} bad",
                summary.num_images,
                summary.extracted,
                summary.num_keypoints,
                summary.already_in_database,
                summary.bad_images.len()
            );
            for (name, reason) in &summary.bad_images {
                tracing::warn!("skipped bad image {name}: {reason}");
                report.left_out.push(LeftOut { name: name.clone(), stage: "features", reason: reason.clone() });
            }
            if options.camera_params.is_some() {
                known.extend(db.read_all_cameras().bad_input()?.into_iter().map(|c| c.camera_id));
            }
        }
        let rows = images_with_features(&db)?;
        if rows.len() < 2 {
            return Err(PipelineError::bad(format!(
                "{} image(s) with features{}; a reconstruction needs at least 2 (see the skipped images above)",
                rows.len(),
                images_dir.as_ref().map(|d| format!(" in {}", d.display())).unwrap_or_default()
            )));
        }
        let mut h = Hasher::default();
        for r in &rows {
            h.update_str(&r.name);
            h.update_str(&db.num_keypoints_for_image(r.image_id).failed_in("features")?.unwrap_or(0).to_string());
        }
        for c in db.read_all_cameras().failed_in("features")? {
            h.update_str(&format!(
                "{} {} {}x{} {:?} {}",
                c.camera_id, c.model, c.width, c.height, c.params, c.has_prior_focal_length
            ));
        }
        cache::write_json(&known_path, &known)?;
        cache::write_json(&imported_path, &imported)?;
        stage_cache.complete(stage_key, &h.hex())?;
        Ok((db, h.hex(), FeatureCameras { known, imported }))
    }

    fn matching_stage(
        &self,
        out: &Path,
        db: &Database,
        features_hash: &str,
        report: &mut RunReport,
    ) -> Result<(String, bool), PipelineError> {
        let cfg = self.cfg;
        let stage_cache = StageCache::new(out, "matching");
        let stage_key = key(
            "matching",
            config_hash(cfg, &["matching", "retrieval"], &[("seed", cfg.run.seed.to_string())]),
            &[features_hash],
        );
        let state = stage_cache.state(&stage_key, self.forced("matching"));
        if let CacheState::Complete(hash) = &state {
            report.counts.candidate_pairs = db.num_matched_image_pairs().failed_in("matching")? as usize;
            return Ok((hash.clone(), true));
        }
        // Matches of an earlier matching run under other settings (or a forced restart) are
        // stale; matches already in the database before any matching run here came with the
        // imported `[run] database` and are reused.
        if state == CacheState::Fresh && (self.forced("matching") || stage_cache.has_manifest()) {
            db.clear_matches_and_geometries().failed_in("matching")?;
        }
        stage_cache.begin(&stage_key, state == CacheState::Fresh)?;
        let retriever = self.registry.create_retriever(&cfg.retrieval.retriever, cfg)?;
        let sequential = if cfg.retrieval.sequential && cfg.retrieval.retriever != "sequential" {
            Some(self.registry.create_retriever("sequential", cfg)?)
        } else {
            None
        };
        let candidates = candidate_pairs(db, retriever.as_ref(), sequential.as_deref())?;
        let mut options = MatchingOptions { seed: cfg.run.seed, ..MatchingOptions::default() };
        options.matching.max_ratio = cfg.matching.max_ratio;
        options.matching.max_distance = cfg.matching.max_distance;
        options.matching.cross_check = cfg.matching.cross_check;
        options.geometry.min_num_inliers = cfg.matching.min_num_inliers as usize;
        options.search = matching_search(cfg)?;
        if !cfg.matching.polish {
            options.geometry.polish = None;
        }
        let summary = match_and_verify(db, &candidates, &options, &self.progress)?;
        tracing::info!(
            "matching: {} candidate pairs, {} processed ({} verified, {} inlier matches), {} already in the database",
            summary.num_candidates,
            summary.processed,
            summary.verified,
            summary.inlier_matches,
            summary.already_in_database
        );
        report.counts.candidate_pairs = summary.num_candidates;
        report.matching = serde_json::json!({
            "kernel": summary.kernel, "search": summary.search,
            "candidate_pairs": summary.num_candidates, "processed": summary.processed,
            "verified": summary.verified, "inlier_matches": summary.inlier_matches,
            "already_in_database": summary.already_in_database,
        });
        let mut h = Hasher::default();
        for (pair_id, (n, config)) in db.read_two_view_geometry_stats().failed_in("matching")? {
            h.update_str(&format!("{pair_id} {n} {}", config.id()));
        }
        stage_cache.complete(&stage_key, &h.hex())?;
        Ok((h.hex(), false))
    }

    /// Pair scores from the pair-scorer slot, stored in the graph.
    fn score_pairs(&self, graph: &mut CorrespondenceGraph) -> Result<(), PipelineError> {
        let scorer = self.registry.create_pair_scorer(&self.cfg.pair_scoring.scorer, self.cfg)?;
        let evidence: Vec<PairEvidence> = graph
            .pairs
            .iter()
            .map(|(pair, g)| PairEvidence {
                pair: *pair,
                num_matches: g.num_matches.max(g.inlier_matches.len()),
                num_inliers: g.inlier_matches.len(),
                cam2_from_cam1: g.cam2_from_cam1,
                fundamental: None,
                names: [pair.first, pair.second]
                    .map(|id| graph.images.get(&id).map(|im| im.name.clone()).unwrap_or_default()),
            })
            .collect();
        let scores = scorer.score(&evidence).failed_in("view_graph")?;
        if scores.len() != evidence.len() {
            return Err(PipelineError::failed(
                "view_graph",
                format!(
                    "pair scorer '{}' returned {} scores for {} pairs",
                    scorer.name(),
                    scores.len(),
                    evidence.len()
                ),
            ));
        }
        for (e, s) in evidence.iter().zip(scores) {
            if let Some(g) = graph.pairs.get_mut(&e.pair) {
                g.score = if s.is_finite() { s.clamp(0.0, 1.0) } else { 0.0 };
            }
        }
        Ok(())
    }

    /// The local stage, cached in `<out>/cache/<cache_dir>` (`local`; the second pass's
    /// `second_pass/local`). Returns the stars, their hash, whether they came from the cache,
    /// and whether the backend builds them at the graph's intrinsics
    /// (`LocalReconstructor::uses_graph_intrinsics`).
    #[allow(clippy::too_many_arguments)]
    fn local_stage(
        &self,
        out: &Path,
        cache_dir: &str,
        graph: &Arc<CorrespondenceGraph>,
        vg: &ViewGraphOutput,
        vg_hash: &str,
        graph_hash: &str,
        report: &mut RunReport,
    ) -> Result<(Vec<LocalStarResult>, String, bool, bool), PipelineError> {
        let cfg = self.cfg;
        let stage_cache = StageCache::new(out, cache_dir);
        let stage_key =
            key("local", config_hash(cfg, &["local"], &[("seed", cfg.run.seed.to_string())]), &[vg_hash, graph_hash]);
        let state = stage_cache.state(&stage_key, self.forced("local"));
        let cached = matches!(state, CacheState::Complete(_));
        if !cached {
            stage_cache.begin(&stage_key, state == CacheState::Fresh)?;
        }
        let stars_dir = stage_cache.path("stars");
        cache::create_dir(&stars_dir)?;
        let images_dir = (!cfg.run.images.as_os_str().is_empty()).then(|| cfg.resolve(&cfg.run.images));
        let backend_options = cfg.local.backend_options();
        let args = LocalReconstructorArgs {
            options: &backend_options,
            base_dir: &cfg.base_dir,
            seed: cfg.run.seed,
            correspondences: Some(graph),
            images_dir: images_dir.as_deref(),
        };
        let backend = self.registry.create_local_reconstructor(&cfg.local.backend, &args)?;
        let tracker = if cfg.local.tracker != "none" {
            Some(self.registry.create_tracker(&cfg.local.tracker, cfg, Some(graph))?)
        } else {
            None
        };
        let bar = self.progress.bar("local", vg.stars.len() as u64, "stars");
        let file_of = |star: &Star| stars_dir.join(format!("{}.json", star.center().unwrap_or(0)));
        // Each star is written as it completes; stars run on their own worker threads
        // (`workers`: a star's one-thread BA pool must not nest other stars on its stack).
        // On Ray, as many stars in flight as there are actors (they wait on the cluster, not on
        // this machine's cores).
        let workers =
            if cfg.local.executor == "ray" { self.threads.max(cfg.local.ray_workers as usize) } else { self.threads };
        let results: Vec<Result<LocalStarResult, (ImageId, String)>> =
            crate::workers::map_on_workers(&vg.stars, workers, |star| {
                let center = star.center().unwrap_or(0);
                let path = file_of(star);
                if let Ok(c) = cache::read_json::<CachedStar>(&path) {
                    if c.star == star.members {
                        bar.inc(1);
                        return Ok(c.to_result());
                    }
                }
                let rec = backend.reconstruct(star).map_err(|e| (center, e.to_string()))?;
                // Depth → covisibility weights and virtual points; the depth is dropped here.
                let mut result = process_star_depth(rec, graph, &cfg.local, cfg.run.seed);
                if let Some(t) = &tracker {
                    result.deep_tracks = t.track(star).map_err(|e| (center, format!("tracker: {e}")))?;
                }
                cache::write_json(&path, &CachedStar::from_result(&result)).map_err(|e| (center, e.to_string()))?;
                bar.inc(1);
                Ok(result)
            })
            .map_err(|e| PipelineError::failed("local", e))?;
        bar.finish();
        let mut stars = Vec::with_capacity(results.len());
        let mut failed = Vec::new();
        for r in results {
            match r {
                Ok(s) => stars.push(s),
                Err((center, message)) => {
                    tracing::warn!("star of image {center} failed: {message}");
                    failed.push(serde_json::json!({"center": graph.images.get(&center).map(|i| i.name.clone()), "error": message}));
                }
            }
        }
        if stars.is_empty() {
            return Err(PipelineError::failed(
                "local",
                format!("every star failed ({} stars); see the warnings", vg.stars.len()),
            ));
        }
        report.failed_stars = failed;
        report.local = serde_json::json!({
            "stars": stars.len(),
            "depth_covisibility": stars.iter().filter(|s| s.depth_covisibility).count(),
            "virtual_points": stars.iter().map(|s| s.virtual_points.len()).sum::<usize>(),
            "deep_tracks": stars.iter().map(|s| s.deep_tracks.len()).sum::<usize>(),
        });
        let mut h = Hasher::default();
        for s in &stars {
            h.update(&serde_json::to_vec(&CachedStar::from_result(s)).unwrap_or_default());
        }
        stage_cache.complete(&stage_key, &h.hex())?;
        Ok((stars, h.hex(), cached, backend.uses_graph_intrinsics()))
    }

    /// The motion-averaging stage, cached in `<out>/cache/<cache_dir>` (`motion_averaging`; the
    /// second pass's `second_pass/motion_averaging`).
    #[allow(clippy::too_many_arguments)]
    fn motion_averaging_stage(
        &self,
        out: &Path,
        cache_dir: &str,
        graph: &CorrespondenceGraph,
        stars: &[LocalStarResult],
        local_hash: &str,
        known_cameras: &BTreeSet<CameraId>,
        report: &mut RunReport,
    ) -> Result<(Vec<Reconstruction>, Vec<StarScales>, String, bool), PipelineError> {
        let cfg = self.cfg;
        let stage_cache = StageCache::new(out, cache_dir);
        let stage_key = key("motion_averaging", config_hash(cfg, &["motion_averaging"], &[]), &[local_hash]);
        let state = stage_cache.state(&stage_key, self.forced("motion_averaging"));
        let models_dir = stage_cache.path("models");
        let scales_path = stage_cache.path("star_scales.json");
        if let CacheState::Complete(hash) = &state {
            if let (Ok(models), Ok(scales)) = (read_components(&models_dir), cache::read_json(&scales_path)) {
                return Ok((models, scales, hash.clone(), true));
            }
        }
        stage_cache.begin(&stage_key, true)?;
        let mut set = StarSet::default();
        set.cameras = graph.cameras.clone();
        for im in graph.images.values() {
            set.images.insert(
                im.image_id,
                StarImage { image_id: im.image_id, name: im.name.clone(), camera_id: im.camera_id },
            );
        }
        set.stars = stars
            .iter()
            .map(|s| &s.reconstruction)
            .filter(|s| s.members.len() >= 2)
            .map(LocalStar::from_reconstruction)
            .collect();
        let num_local_stars = set.stars.len();
        let added = add_two_view_stars(&mut set, graph, TWO_VIEW_STARS_PER_IMAGE);
        if added > 0 {
            tracing::info!(
                "{added} two-view star(s) from verified relative poses for images that no local reconstruction holds"
            );
        }
        let min_part = MergeOptions::default().min_component_size;
        let bridges = add_bridging_two_view_stars(&mut set, graph, TWO_VIEW_STARS_PER_BRIDGE, min_part);
        if bridges > 0 {
            tracing::info!(
                "{bridges} two-view star(s) from verified relative poses between parts of the view graph that no local reconstruction joins"
            );
        }
        let ma = &cfg.motion_averaging;
        let overlap_filter = (ma.min_overlap > 0.0).then(|| set.filter_low_overlap_edges(ma.min_overlap));
        if let Some(f) = &overlap_filter {
            tracing::info!(
                "overlap filter (< {}): {} of {} star edges dropped, {} kept for connectivity, {} revived",
                ma.min_overlap,
                f.removed,
                f.edges,
                f.kept_for_connectivity,
                f.revived
            );
        }
        let mut options = MergeOptions::default();
        options.rotation.loss =
            builtin_loss("motion_averaging.rotation_loss", &ma.rotation_loss, ma.rotation_loss_scale)?;
        options.rotation.max_rotation_error_deg = ma.max_rotation_error_deg;
        options.similarity.loss =
            builtin_loss("motion_averaging.similarity_loss", &ma.similarity_loss, ma.similarity_loss_scale)?;
        options.similarity.initialization = ma.star_scale_init.parse().map_err(PipelineError::bad)?;
        options.min_triangulation_angle_deg = ma.min_triangulation_angle_deg;
        options.known_cameras = known_cameras.clone();
        let result = merge_stars(&set, &options).failed_in("motion_averaging")?;
        for (id, reason) in &result.dropped_images {
            report.left_out.push(LeftOut {
                name: set.images[id].name.clone(),
                stage: "motion_averaging",
                reason: reason.describe().to_string(),
            });
        }
        let s = &result.stats;
        report.motion_averaging = serde_json::json!({
            "stars": s.num_stars, "edges": s.num_edges, "rotation_outliers": s.rotation_outliers,
            "triangulation_gated": s.triangulation_gated, "similarity_outliers": s.similarity_outliers,
            "rotation_seconds": s.rotation_seconds, "similarity_seconds": s.similarity_seconds,
            "components": result.components.iter().map(|c| c.reconstruction.images.len()).collect::<Vec<_>>(),
            "overlap_filter": overlap_filter.map(|f| serde_json::json!({
                "edges": f.edges, "removed": f.removed, "kept_for_connectivity": f.kept_for_connectivity, "revived": f.revived,
            })),
        });
        // s_l of every local star (by centre), per component: the virtual tracks' scale.
        let scales: Vec<StarScales> = crate::refinement::star_scales_by_center(&result, &set, num_local_stars);
        let models: Vec<Reconstruction> = result.components.into_iter().map(|c| c.reconstruction).collect();
        cache::replace_dir_atomic(&models_dir, |dir| {
            for (k, m) in models.iter().enumerate() {
                write_model(m, &dir.join(k.to_string()), ModelFormat::Binary).failed_in("output")?;
            }
            Ok(())
        })?;
        cache::write_json(&scales_path, &scales)?;
        // Read back what was written, so a cached rerun continues from exactly the same values.
        let models = read_components(&models_dir)?;
        let hash = hash_models(models.iter());
        stage_cache.complete(&stage_key, &hash)?;
        Ok((models, scales, hash, false))
    }
}

impl Run<'_> {
    /// The global refinement of the coarse models: deep tracks merged into the graph (snapped to
    /// SIFT keypoints, merged with SIFT tracks), the virtual tracks of each model, then
    /// [`refine_components`].
    fn refine(
        &self,
        graph: &CorrespondenceGraph,
        stars: &[LocalStarResult],
        coarse: &[Reconstruction],
        star_scales: &[StarScales],
        known_cameras: &BTreeSet<CameraId>,
        report: &mut RunReport,
    ) -> Result<Vec<RefinedComponent>, PipelineError> {
        let cfg = self.cfg;
        let deep = with_deep_tracks(graph, stars, cfg);
        let graph_ba: &CorrespondenceGraph = deep.as_ref().map(|(g, _)| g).unwrap_or(graph);
        if let Some((_, s)) = &deep {
            report.deep_tracks = deep_stats_json(s);
        }
        let virtual_tracks = virtual_tracks_of_components(coarse, stars, star_scales, graph_ba, cfg);
        refine_components(coarse.to_vec(), virtual_tracks, graph_ba, cfg, known_cameras, self.progress)
    }

    /// The second pass (`[bundle_adjustment] second_pass_min_focal_change`; called only for a
    /// backend whose stars use the graph's intrinsics, `LocalReconstructor::uses_graph_intrinsics`):
    /// when the refinement of the first pass moved a camera's focal length by at least that
    /// fraction of the graph's value ([`refined_focal_changes`]), the refined value becomes the
    /// camera's, its pairs are re-estimated as calibrated pairs ([`recalibrate_cameras`]) and
    /// the view graph, stars, averaging and refinement run again on that graph (the stars and
    /// the averaging cached under `<out>/cache/second_pass/`). The classical backend's stars are
    /// the verified pairs' relative poses, which depend on the focal length; a capture whose
    /// pairs do not determine it (view-graph calibration leaves the guess `1.2 · max(w, h)`) is
    /// otherwise averaged at the wrong focal length (templeSparseRing: 768 px, true ≈ 1,520).
    ///
    /// Returns the second pass's models when it ran and registered at least as many images as
    /// the first (`report.second_pass` says what it did either way); None when it did not run
    /// or was not kept.
    fn second_pass(
        &self,
        out: &Path,
        graph: &CorrespondenceGraph,
        graph_hash: &str,
        first: &[RefinedComponent],
        known_cameras: &BTreeSet<CameraId>,
        report: &mut RunReport,
    ) -> Result<Option<SecondPass>, PipelineError> {
        let cfg = self.cfg;
        let min_change = cfg.bundle_adjustment.second_pass_min_focal_change;
        if min_change <= 0.0 {
            return Ok(None);
        }
        let models: Vec<&Reconstruction> = first.iter().map(|c| &c.reconstruction).collect();
        let changes = refined_focal_changes(graph, &models, known_cameras, min_change);
        if changes.is_empty() {
            return Ok(None);
        }
        for (id, before, after) in &changes {
            tracing::info!(
                "second pass: the refinement moved camera {id}'s focal length {before:.1} -> {after:.1} px (≥ {:.0}%); view graph, stars, averaging and refinement again at {after:.1} px",
                100.0 * min_change
            );
        }
        let mut graph2 = graph.clone();
        let calibration = recalibrate_cameras(&mut graph2, &changes, &cfg.view_graph, cfg.run.seed);
        let mut summary = serde_json::json!({
            "cameras": changes.iter().map(|(id, before, after)| serde_json::json!({
                "camera_id": id, "focal_length_before": before, "focal_length_after": after,
            })).collect::<Vec<_>>(),
            "reestimated_pairs": calibration.reestimated_pairs,
            "dropped_pairs": calibration.dropped_pairs,
        });
        let registered = |refined: &[RefinedComponent]| -> usize {
            refined.iter().map(|c| c.reconstruction.registered_image_ids().len()).sum()
        };
        let first_registered = registered(first);
        let mut scratch = RunReport::new(cfg, self.threads);
        let attempt = (|| -> Result<Option<SecondPass>, PipelineError> {
            if graph2.pairs.is_empty() {
                return Ok(None);
            }
            let vg = build_view_graph(&graph2, cfg)?;
            let mut h = Hasher::default();
            h.update_str(graph_hash);
            for (id, _, after) in &changes {
                h.update_str(&format!("{id}:{after:.17e}"));
            }
            let graph2_hash = h.hex();
            let graph2 = Arc::new(graph2);
            let (stars, local_hash, _, _) =
                self.local_stage(out, "second_pass/local", &graph2, &vg, &vg.hash(), &graph2_hash, &mut scratch)?;
            let (coarse, star_scales, _, _) = self.motion_averaging_stage(
                out,
                "second_pass/motion_averaging",
                &graph2,
                &stars,
                &local_hash,
                known_cameras,
                &mut scratch,
            )?;
            if coarse.is_empty() {
                return Ok(None);
            }
            let refined = self.refine(&graph2, &stars, &coarse, &star_scales, known_cameras, &mut scratch)?;
            summary["view_graph"] = vg.summary_json();
            Ok(Some(SecondPass { refined, coarse }))
        })();
        let pass = match attempt {
            Ok(p) => p,
            Err(e) => {
                tracing::warn!("second pass failed ({e}); the first pass's models are kept");
                summary["error"] = serde_json::json!(e.to_string());
                None
            }
        };
        let second_registered = pass.as_ref().map(|p| registered(&p.refined));
        let kept = second_registered.is_some_and(|n| n >= first_registered);
        tracing::info!(
            "second pass: {} images registered (first pass {first_registered}); {} pass kept",
            second_registered.map_or("no model, 0".into(), |n| n.to_string()),
            if kept { "second" } else { "first" }
        );
        summary["registered_first"] = serde_json::json!(first_registered);
        summary["registered_second"] = serde_json::json!(second_registered);
        summary["kept"] = serde_json::json!(if kept { "second" } else { "first" });
        summary["motion_averaging"] = scratch.motion_averaging.clone();
        report.second_pass = summary;
        if !kept {
            return Ok(None);
        }
        if !scratch.deep_tracks.is_null() {
            report.deep_tracks = scratch.deep_tracks;
        }
        for l in scratch.left_out {
            if !report.left_out.iter().any(|r| r.name == l.name) {
                report.left_out.push(l);
            }
        }
        Ok(pass)
    }
}

/// The models of the second pass (see [`Run::second_pass`]).
struct SecondPass {
    refined: Vec<RefinedComponent>,
    coarse: Vec<Reconstruction>,
}

/// `s_l` by star centre (star units = `s_l ×` the component's units).
type StarScales = std::collections::BTreeMap<ImageId, f64>;

/// Two-view stars per image that no local reconstruction holds.
const TWO_VIEW_STARS_PER_IMAGE: usize = 5;

/// Adds, for every image that is in no star of `set` with another image (the local
/// reconstructor could not register it anywhere — e.g. a weakly textured view), up to `per_image`
/// two-view stars: the image as centre and one verified neighbour at the pair's relative pose
/// (unit baseline; each star has its own scale in similarity averaging, so such a star constrains
/// the baseline direction only). The neighbours are the pairs with the highest scores. Without
/// them the image would have no edge in motion averaging and be left out. Returns the number added.
fn add_two_view_stars(set: &mut StarSet, graph: &CorrespondenceGraph, per_image: usize) -> usize {
    let mut covered: BTreeSet<u32> = BTreeSet::new();
    for star in &set.stars {
        if star.views.len() >= 2 {
            covered.extend(star.views.iter().map(|v| v.image_id));
        }
    }
    let mut added = 0;
    for &id in graph.images.keys() {
        if covered.contains(&id) {
            continue;
        }
        let mut pairs: Vec<(f64, u32)> = graph
            .pairs
            .iter()
            .filter(|(p, g)| (p.first == id || p.second == id) && g.cam2_from_cam1.is_some())
            .map(|(p, g)| (g.score, if p.first == id { p.second } else { p.first }))
            .collect();
        pairs.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        for &(score, other) in pairs.iter().take(per_image) {
            if let Some(star) = two_view_star(graph, id, other, score) {
                set.stars.push(star);
                added += 1;
            }
        }
    }
    added
}

/// The two-view star of the verified pair (`centre`, `other`): `centre` at the identity, `other`
/// at the pair's relative pose `cam_other_from_cam_centre` (unit baseline) with the pair's score
/// as its overlap. None when the pair has no relative pose.
fn two_view_star(graph: &CorrespondenceGraph, centre: u32, other: u32, score: f64) -> Option<LocalStar> {
    use gluemap_core::estimators::star::StarView;
    use gluemap_core::scene::Rigid3;
    let pose = graph.relative_pose(centre, other)?;
    let view = |image_id, cam_from_star, overlap| StarView {
        image_id,
        cam_from_star,
        overlap,
        intrinsics: None,
        triangulation_angle_deg: None,
    };
    Some(LocalStar {
        views: vec![view(centre, Rigid3::identity(), 1.0), view(other, pose, score.max(1e-3))],
        points: Vec::new(),
    })
}

/// Two-view stars per pair of star-graph components ([`add_bridging_two_view_stars`]).
const TWO_VIEW_STARS_PER_BRIDGE: usize = 10;

/// Adds, between every two parts of the view graph that no star of `set` joins (components of
/// the graph whose edges are the stars' centre–member links) but verified pairs do, each part
/// with at least `min_part` images, the `per_bridge` highest-scoring of those pairs as two-view
/// stars (unit baseline, own scale: a baseline direction each). A walk whose stars register few
/// members (opensfm_lund: 0–5 of 4–16, the star graph in two parts at images 21/22 while the view
/// graph is one) otherwise leaves motion averaging two models with no relative pose; two
/// directions between different cameras already fix the relative translation and scale. Smaller
/// parts (below motion averaging's minimum component) are left to the registration against the
/// refined model, which places a view from its 2D–3D matches rather than from a direction (on
/// dtu_robot_vase bridging them cost 11.5 AUC@3). Run after [`add_two_view_stars`]. Returns the
/// number added.
fn add_bridging_two_view_stars(
    set: &mut StarSet,
    graph: &CorrespondenceGraph,
    per_bridge: usize,
    min_part: usize,
) -> usize {
    use std::collections::BTreeMap;
    fn root(parent: &mut BTreeMap<u32, u32>, x: u32) -> u32 {
        let mut r = x;
        while let Some(&p) = parent.get(&r).filter(|&&p| p != r) {
            r = p;
        }
        parent.insert(x, r);
        r
    }
    let mut parent: BTreeMap<u32, u32> = graph.images.keys().map(|&id| (id, id)).collect();
    for star in &set.stars {
        let Some(centre) = star.views.first() else { continue };
        for v in &star.views[1..] {
            let (a, b) = (root(&mut parent, centre.image_id), root(&mut parent, v.image_id));
            if a != b {
                parent.insert(a.max(b), a.min(b));
            }
        }
    }
    // Pairs whose images lie in different parts, by (part, part); only parts some star holds
    // (an image in no star at all has no two-view star either: it has no verified relative pose).
    let in_star: BTreeSet<u32> =
        set.stars.iter().filter(|s| s.views.len() >= 2).flat_map(|s| s.views.iter().map(|v| v.image_id)).collect();
    let mut part_size: BTreeMap<u32, usize> = BTreeMap::new();
    for &id in &in_star {
        *part_size.entry(root(&mut parent, id)).or_default() += 1;
    }
    let mut bridges: BTreeMap<(u32, u32), Vec<(f64, u32, u32)>> = BTreeMap::new();
    for (p, g) in &graph.pairs {
        if g.cam2_from_cam1.is_none() || !in_star.contains(&p.first) || !in_star.contains(&p.second) {
            continue;
        }
        let (a, b) = (root(&mut parent, p.first), root(&mut parent, p.second));
        if a != b && part_size[&a] >= min_part && part_size[&b] >= min_part {
            bridges.entry((a.min(b), a.max(b))).or_default().push((g.score, p.first, p.second));
        }
    }
    let mut added = 0;
    for mut pairs in bridges.into_values() {
        pairs.sort_by(|x, y| y.0.total_cmp(&x.0).then((x.1, x.2).cmp(&(y.1, y.2))));
        for &(score, centre, other) in pairs.iter().take(per_bridge) {
            if let Some(star) = two_view_star(graph, centre, other, score) {
                set.stars.push(star);
                added += 1;
            }
        }
    }
    added
}

/// Models `dir/0`, `dir/1`, … in index order.
fn read_components(dir: &Path) -> Result<Vec<Reconstruction>, PipelineError> {
    let mut out = Vec::new();
    for k in 0.. {
        let d = dir.join(k.to_string());
        if !d.is_dir() {
            break;
        }
        out.push(read_model(&d).failed_in("cache")?);
    }
    Ok(out)
}

/// A hash of models' poses, cameras and points (the next stage's input hash).
fn hash_models<'a>(models: impl Iterator<Item = &'a Reconstruction>) -> String {
    let mut h = Hasher::default();
    for m in models {
        for c in m.cameras.values() {
            h.update_str(&format!("{} {:?}", c.camera_id, c.params));
        }
        for id in m.registered_image_ids() {
            if let Some(p) = m.cam_from_world(id) {
                h.update_str(&format!("{id} {:?} {:?}", p.quat_wxyz(), p.translation_array()));
            }
        }
        h.update_str(&m.points3d.len().to_string());
        for p in m.points3d.values() {
            h.update_str(&format!("{:?}", p.xyz.as_slice()));
        }
    }
    h.hex()
}

#[cfg(test)]
mod tests {
    use super::*;
    use gluemap_core::estimators::star::StarView;
    use gluemap_core::geometry::config::TwoViewGeometryConfig;
    use gluemap_core::pipeline::stages::ImagePair;
    use gluemap_core::scene::{Camera, GraphImage, PairGeometry, Rigid3};

    fn pair(score: f64) -> PairGeometry {
        PairGeometry {
            config: TwoViewGeometryConfig::Calibrated,
            num_matches: 50,
            inlier_matches: vec![[0, 0]; 40],
            cam2_from_cam1: Some(Rigid3::new(Default::default(), nalgebra::Vector3::new(1.0, 0.0, 0.0))),
            score,
            fundamental: None,
        }
    }

    #[test]
    fn images_no_star_holds_get_two_view_stars_from_their_best_pairs() {
        let mut graph = CorrespondenceGraph::default();
        graph.cameras.insert(1, Camera::new(1, CameraModelId::SimplePinhole, 100.0, 64, 48));
        for id in 1..=4 {
            graph
                .images
                .insert(id, GraphImage { image_id: id, name: format!("{id}"), camera_id: 1, keypoints: vec![] });
        }
        graph.pairs.insert(ImagePair::new(1, 2), pair(0.9));
        graph.pairs.insert(ImagePair::new(1, 3), pair(0.5));
        graph.pairs.insert(ImagePair::new(2, 3), pair(0.7));
        graph.pairs.insert(ImagePair::new(3, 4), pair(0.6));
        let view = |image_id| StarView {
            image_id,
            cam_from_star: Rigid3::identity(),
            overlap: 1.0,
            intrinsics: None,
            triangulation_angle_deg: None,
        };
        let mut set = StarSet::default();
        set.stars.push(LocalStar { views: vec![view(1), view(2)], points: Vec::new() });
        // Image 3 and 4 are in no star: 3 gets its 2 best pairs, 4 its only one.
        assert_eq!(add_two_view_stars(&mut set, &graph, 2), 3);
        let added: Vec<(u32, u32)> =
            set.stars[1..].iter().map(|s| (s.views[0].image_id, s.views[1].image_id)).collect();
        assert_eq!(added, vec![(3, 2), (3, 4), (4, 3)]);
        // The member's pose is the verified relative pose (cam_other_from_cam_centre).
        let rel = graph.relative_pose(4, 3).unwrap();
        assert_eq!(set.stars[3].views[1].cam_from_star, rel);
        // Nothing more to add once every image is held.
        assert_eq!(add_two_view_stars(&mut set, &graph, 2), 0);
    }

    #[test]
    fn parts_of_the_view_graph_no_star_joins_get_two_view_stars_from_their_best_bridging_pairs() {
        let mut graph = CorrespondenceGraph::default();
        graph.cameras.insert(1, Camera::new(1, CameraModelId::SimplePinhole, 100.0, 64, 48));
        for id in 1..=5 {
            graph
                .images
                .insert(id, GraphImage { image_id: id, name: format!("{id}"), camera_id: 1, keypoints: vec![] });
        }
        for (a, b, score) in [(1, 2, 0.9), (3, 4, 0.9), (2, 3, 0.4), (1, 4, 0.3), (2, 4, 0.6), (4, 5, 0.8)] {
            graph.pairs.insert(ImagePair::new(a, b), pair(score));
        }
        let view = |image_id| StarView {
            image_id,
            cam_from_star: Rigid3::identity(),
            overlap: 1.0,
            intrinsics: None,
            triangulation_angle_deg: None,
        };
        let mut set = StarSet::default();
        set.stars.push(LocalStar { views: vec![view(1), view(2)], points: Vec::new() });
        set.stars.push(LocalStar { views: vec![view(3), view(4)], points: Vec::new() });
        // Parts {1, 2} and {3, 4}: their 2 best bridges (2-4 at 0.6, 2-3 at 0.4), not 1-4; image 5
        // is in no star (add_two_view_stars' job), so 4-5 is no bridge.
        // Parts of 2 images are below a minimum of 3.
        assert_eq!(add_bridging_two_view_stars(&mut set, &graph, 2, 3), 0);
        assert_eq!(add_bridging_two_view_stars(&mut set, &graph, 2, 2), 2);
        let added: Vec<(u32, u32)> =
            set.stars[2..].iter().map(|s| (s.views[0].image_id, s.views[1].image_id)).collect();
        assert_eq!(added, vec![(2, 4), (2, 3)]);
        assert_eq!(set.stars[2].views[1].cam_from_star, graph.relative_pose(2, 4).unwrap());
        // One part now: nothing more to bridge.
        assert_eq!(add_bridging_two_view_stars(&mut set, &graph, 2, 2), 0);
    }
}

/// `[matching] search` and its `ivf_*` keys, checked.
fn matching_search(cfg: &PipelineConfig) -> Result<DescriptorSearch, PipelineError> {
    let m = &cfg.matching;
    DescriptorSearch::from_config(&m.search, m.ivf_list_size, m.ivf_num_probes)
        .map_err(|e| PipelineError::bad(format!("[matching] {e}")))
}
