//! Stage `view_graph`: from the scored verified pairs to the view graph (dynamic thresholding,
//! paper §3.1) and the stars (§3.2). The algorithms are `gluemap_core::estimators::view_graph`;
//! this module runs them on the correspondence graph and records what they left out.

use std::collections::BTreeMap;

use gluemap_core::pipeline::config::PipelineConfig;
use gluemap_core::pipeline::stages::{ImagePair, Star};
use gluemap_core::scene::{CorrespondenceGraph, ImageId};
use serde_json::{json, Value};

use gluemap_core::estimators::view_graph::{
    build_stars, dynamic_threshold, DynamicThresholdOptions, ScoredPair, StarOptions,
};

use crate::cache::Hasher;
use crate::error::PipelineError;

/// The view graph and its stars.
#[derive(Debug, Clone, Default)]
pub struct ViewGraphOutput {
    /// Accepted edges with their scores.
    pub edges: Vec<(ImagePair, f64)>,
    /// The threshold of the last round.
    pub final_threshold: f64,
    /// Connected components of the accepted edges, largest first.
    pub components: Vec<Vec<ImageId>>,
    /// Stars, by centre id.
    pub stars: Vec<Star>,
    /// Images in no star, with the reason.
    pub left_out: BTreeMap<ImageId, String>,
}

impl ViewGraphOutput {
    pub fn hash(&self) -> String {
        let mut h = Hasher::default();
        for (p, s) in &self.edges {
            h.update_str(&format!("{} {} {s:?}", p.first, p.second));
        }
        for s in &self.stars {
            h.update_str(&format!("{:?}", s.members));
        }
        h.hex()
    }

    pub fn summary_json(&self) -> Value {
        json!({
            "edges": self.edges.len(),
            "final_threshold": self.final_threshold,
            "components": self.components.iter().map(Vec::len).collect::<Vec<_>>(),
            "stars": self.stars.len(),
            "mean_star_size": if self.stars.is_empty() { 0.0 } else {
                self.stars.iter().map(|s| s.members.len()).sum::<usize>() as f64 / self.stars.len() as f64
            },
        })
    }

    pub fn to_json(&self, graph: &CorrespondenceGraph) -> Value {
        let name = |id: &ImageId| graph.images.get(id).map(|i| i.name.clone()).unwrap_or_default();
        json!({
            "summary": self.summary_json(),
            "edges": self.edges.iter().map(|(p, s)| json!([name(&p.first), name(&p.second), s])).collect::<Vec<_>>(),
            "stars": self.stars.iter().map(|s| s.members.iter().map(name).collect::<Vec<_>>()).collect::<Vec<_>>(),
            "left_out": self.left_out.iter().map(|(id, r)| json!([name(id), r])).collect::<Vec<_>>(),
        })
    }
}

/// Runs dynamic thresholding and star selection on the scored pairs of `graph`. With
/// `[retrieval] sequential`, edges between images at most `sequential_window` apart in name
/// order are the sequential edges of the star policy.
pub fn build_view_graph(graph: &CorrespondenceGraph, cfg: &PipelineConfig) -> Result<ViewGraphOutput, PipelineError> {
    let ids: Vec<ImageId> = graph.images.keys().copied().collect();
    let scored: Vec<ScoredPair> = graph.pairs.iter().map(|(p, g)| ScoredPair { pair: *p, score: g.score }).collect();
    let ps = &cfg.pair_scoring;
    let options = DynamicThresholdOptions {
        initial_threshold: ps.initial_threshold,
        min_threshold: ps.min_threshold,
        step: ps.threshold_step,
    };
    let vg =
        dynamic_threshold(&ids, &scored, &options).map_err(|e| PipelineError::bad(format!("[pair_scoring]: {e}")))?;
    let sequential_edges: Vec<ImagePair> = if cfg.retrieval.sequential {
        let mut by_name: Vec<(&str, ImageId)> = graph.images.values().map(|i| (i.name.as_str(), i.image_id)).collect();
        by_name.sort();
        let rank: BTreeMap<ImageId, usize> = by_name.iter().enumerate().map(|(k, (_, id))| (*id, k)).collect();
        let window = cfg.retrieval.sequential_window as usize;
        vg.edges.iter().map(|e| e.pair).filter(|p| rank[&p.first].abs_diff(rank[&p.second]) <= window).collect()
    } else {
        Vec::new()
    };
    let star_options = StarOptions { max_neighbors: cfg.view_graph.max_neighbors as usize, ..StarOptions::default() };
    let stars = build_stars(&vg.edges, &sequential_edges, &star_options)
        .map_err(|e| PipelineError::bad(format!("[view_graph]: {e}")))?;
    let mut left_out = BTreeMap::new();
    for id in &vg.isolated {
        left_out.insert(
            *id,
            format!("no verified pair scoring above the lowest view-graph threshold ({})", ps.min_threshold),
        );
    }
    for c in &vg.components {
        if c.len() == 2 {
            for id in c {
                left_out.insert(*id, "in a view-graph component of 2 images (a model needs 3)".to_string());
            }
        }
    }
    Ok(ViewGraphOutput {
        edges: vg.edges.iter().map(|e| (e.pair, e.score)).collect(),
        final_threshold: vg.final_threshold,
        components: vg.components.into_iter().filter(|c| c.len() > 1).collect(),
        stars,
        left_out,
    })
}
