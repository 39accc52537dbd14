//! Stage `view_graph`: from the scored verified pairs to the view graph (dynamic thresholding,
//! paper §3.1) and the stars (§3.2). The algorithms are `gluemap_core::estimators::view_graph`;
//! this module runs them on the correspondence graph and records what they left out.

use std::collections::BTreeMap;

use gluemap_core::pipeline::config::PipelineConfig;
use gluemap_core::pipeline::stages::{ImagePair, Star};
use gluemap_core::scene::{CorrespondenceGraph, ImageId};
use serde_json::{json, Value};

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

/// Runs dynamic thresholding and star selection on the scored pairs of `graph`.
// Interim: replaced by gluemap_core::estimators::view_graph.
pub fn build_view_graph(graph: &CorrespondenceGraph, cfg: &PipelineConfig) -> Result<ViewGraphOutput, PipelineError> {
    let ids: Vec<ImageId> = graph.images.keys().copied().collect();
    let index: BTreeMap<ImageId, usize> = ids.iter().enumerate().map(|(k, &id)| (id, k)).collect();
    let scored: Vec<(ImagePair, f64)> = graph.pairs.iter().map(|(p, g)| (*p, g.score)).collect();
    let comps = |edges: &[(ImagePair, f64)]| -> Vec<usize> {
        let mut parent: Vec<usize> = (0..ids.len()).collect();
        fn find(p: &mut [usize], mut x: usize) -> usize {
            while p[x] != x {
                p[x] = p[p[x]];
                x = p[x];
            }
            x
        }
        for (e, _) in edges {
            let (a, b) = (find(&mut parent, index[&e.first]), find(&mut parent, index[&e.second]));
            if a != b {
                parent[a.max(b)] = a.min(b);
            }
        }
        (0..ids.len()).map(|i| find(&mut parent, i)).collect()
    };
    let ps = &cfg.pair_scoring;
    let mut edges: Vec<(ImagePair, f64)> = scored.iter().filter(|(_, s)| *s > ps.initial_threshold).copied().collect();
    let mut threshold = ps.initial_threshold;
    let mut k = 1;
    loop {
        let comp = comps(&edges);
        let n = comp.iter().collect::<std::collections::BTreeSet<_>>().len();
        let delta = ((ps.initial_threshold - k as f64 * ps.threshold_step) * 1e9).round() / 1e9;
        if n <= 1 || delta < ps.min_threshold - 1e-12 {
            break;
        }
        threshold = delta;
        let have: std::collections::BTreeSet<ImagePair> = edges.iter().map(|e| e.0).collect();
        for &(p, s) in &scored {
            if s > delta && !have.contains(&p) && comp[index[&p.first]] != comp[index[&p.second]] {
                edges.push((p, s));
            }
        }
        k += 1;
    }
    edges.sort_by(|a, b| a.0.cmp(&b.0));
    let comp = comps(&edges);
    let mut groups: BTreeMap<usize, Vec<ImageId>> = BTreeMap::new();
    for (i, &c) in comp.iter().enumerate() {
        groups.entry(c).or_default().push(ids[i]);
    }
    let mut components: Vec<Vec<ImageId>> = groups.into_values().collect();
    components.sort_by(|a, b| b.len().cmp(&a.len()).then(a[0].cmp(&b[0])));
    let mut neighbours: BTreeMap<ImageId, Vec<(f64, ImageId)>> = BTreeMap::new();
    for (p, s) in &edges {
        neighbours.entry(p.first).or_default().push((*s, p.second));
        neighbours.entry(p.second).or_default().push((*s, p.first));
    }
    let max = cfg.view_graph.max_neighbors as usize;
    let mut stars = Vec::new();
    let mut left_out = BTreeMap::new();
    for &id in &ids {
        let Some(n) = neighbours.get_mut(&id) else {
            left_out.insert(id, "no verified pair above the view-graph threshold".to_string());
            continue;
        };
        n.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        let mut members: Vec<ImageId> = n.iter().take(max).map(|x| x.1).collect();
        members.sort_unstable();
        members.insert(0, id);
        stars.push(Star { members });
    }
    for c in &components {
        if c.len() < 3 && c.len() > 1 {
            for id in c {
                left_out.insert(*id, format!("in a view-graph component of {} images (< 3)", c.len()));
            }
        }
    }
    Ok(ViewGraphOutput { edges, final_threshold: threshold, components, stars, left_out })
}
