//! `<out>/report.json`: what a run did — per-stage wall time (and whether the stage came from
//! the cache), counts (images, pairs, verified pairs, stars, components, registered images,
//! points, mean track length, reprojection error), every image left out with the stage and the
//! reason, failed stars, and the motion-averaging and view-graph statistics.

use std::time::Instant;

use gluemap_core::pipeline::config::PipelineConfig;
use serde_json::{json, Value};

use crate::refinement::RefinedComponent;

#[derive(Debug, Clone)]
pub struct StageReport {
    pub name: &'static str,
    pub seconds: f64,
    pub cached: bool,
}

impl StageReport {
    pub fn new(name: &'static str, start: Instant, cached: bool) -> Self {
        Self { name, seconds: start.elapsed().as_secs_f64(), cached }
    }
}

/// An image that is in no output model, and why.
#[derive(Debug, Clone, PartialEq)]
pub struct LeftOut {
    pub name: String,
    pub stage: &'static str,
    pub reason: String,
}

#[derive(Debug, Clone, Default)]
pub struct Counts {
    /// Images with features.
    pub images: usize,
    pub candidate_pairs: usize,
    /// Pairs with a valid verified geometry (≥ min inliers).
    pub verified_pairs: usize,
    pub stars: usize,
}

/// One output model.
#[derive(Debug, Clone)]
pub struct ComponentReport {
    pub registered: usize,
    pub points: usize,
    pub observations: usize,
    pub mean_track_length: f64,
    pub mean_reprojection_error: f64,
}

#[derive(Debug, Clone)]
pub struct RunReport {
    pub seed: u64,
    pub threads: usize,
    pub backend: String,
    pub stages: Vec<StageReport>,
    pub counts: Counts,
    pub components: Vec<ComponentReport>,
    pub left_out: Vec<LeftOut>,
    pub failed_stars: Vec<Value>,
    /// What the local stage took from the stars' depth (stars with depth covisibility, virtual points).
    pub local: Value,
    /// Deep tracks merged into the graph (snapping, mixing); Null without deep tracks.
    pub deep_tracks: Value,
    /// What the matching stage did this run (kernel, pair counts); Null when it was cached.
    pub matching: Value,
    pub view_graph: Value,
    pub motion_averaging: Value,
    pub refinement: Vec<Value>,
    /// What the second pass did (`[bundle_adjustment] second_pass_min_focal_change`: cameras
    /// and focal lengths, images registered by each pass, which was kept); Null when it did not run.
    pub second_pass: Value,
    /// `gluemap eval`'s report against `[run] ground_truth` (Null without one).
    pub evaluation: Value,
    /// `[export]`: the folders written per model.
    pub exports: Vec<Value>,
    pub total_seconds: f64,
}

impl RunReport {
    pub fn new(cfg: &PipelineConfig, threads: usize) -> Self {
        Self {
            seed: cfg.run.seed,
            threads,
            backend: cfg.local.backend.clone(),
            stages: Vec::new(),
            counts: Counts::default(),
            components: Vec::new(),
            left_out: Vec::new(),
            failed_stars: Vec::new(),
            local: Value::Null,
            deep_tracks: Value::Null,
            matching: Value::Null,
            view_graph: Value::Null,
            motion_averaging: Value::Null,
            refinement: Vec::new(),
            second_pass: Value::Null,
            evaluation: Value::Null,
            exports: Vec::new(),
            total_seconds: 0.0,
        }
    }

    pub fn stage(&mut self, s: StageReport) {
        tracing::info!("stage {} done in {:.1} s{}", s.name, s.seconds, if s.cached { " (cached)" } else { "" });
        self.stages.push(s);
    }

    pub fn set_components(&mut self, refined: &[RefinedComponent]) {
        self.components = refined
            .iter()
            .map(|c| {
                let rec = &c.reconstruction;
                let observations = rec.num_observations();
                ComponentReport {
                    registered: rec.registered_image_ids().len(),
                    points: rec.points3d.len(),
                    observations,
                    mean_track_length: rec.mean_track_length(),
                    mean_reprojection_error: rec.mean_stored_reprojection_error().unwrap_or(f64::NAN),
                }
            })
            .collect();
        self.refinement = refined.iter().map(|c| c.summary.clone()).collect();
    }

    pub fn registered(&self) -> usize {
        self.components.iter().map(|c| c.registered).sum()
    }

    pub fn to_json(&self) -> Value {
        let finite = |x: f64| if x.is_finite() { json!(x) } else { Value::Null };
        json!({
            "format": "gluemap-report-1",
            "seed": self.seed,
            "threads": self.threads,
            "backend": self.backend,
            "total_seconds": self.total_seconds,
            "stages": self.stages.iter().map(|s| json!({"name": s.name, "seconds": s.seconds, "cached": s.cached})).collect::<Vec<_>>(),
            "counts": {
                "images": self.counts.images,
                "candidate_pairs": self.counts.candidate_pairs,
                "verified_pairs": self.counts.verified_pairs,
                "stars": self.counts.stars,
                "components": self.components.len(),
                "registered": self.registered(),
                "points": self.components.iter().map(|c| c.points).sum::<usize>(),
            },
            "components": self.components.iter().enumerate().map(|(k, c)| json!({
                "model": format!("sparse/{k}"),
                "registered": c.registered,
                "points": c.points,
                "observations": c.observations,
                "mean_track_length": finite(c.mean_track_length),
                "mean_reprojection_error": finite(c.mean_reprojection_error),
            })).collect::<Vec<_>>(),
            "left_out": self.left_out.iter().map(|l| json!({"image": l.name, "stage": l.stage, "reason": l.reason})).collect::<Vec<_>>(),
            "failed_stars": self.failed_stars,
            "local": self.local,
            "deep_tracks": self.deep_tracks,
            "matching": self.matching,
            "view_graph": self.view_graph,
            "motion_averaging": self.motion_averaging,
            "refinement": self.refinement,
            "second_pass": self.second_pass,
            "evaluation": self.evaluation,
            "exports": self.exports,
        })
    }
}
