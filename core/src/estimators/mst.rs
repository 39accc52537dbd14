//! Maximum-spanning-tree initialisations of rotation and similarity averaging (paper §3.3:
//! "We initialize this optimization using the maximum spanning tree, where the weight of each
//! edge is the overlap ratio"; reference-notes.md §11.2, §11.4).
//!
//! # Rotations
//!
//! Kruskal's maximum spanning forest over all edges (the heaviest of several edges of a pair
//! wins); in each tree the node of largest tree degree is the root with `R = I` and rotations
//! are chained outward: `R_j = R_ij R_i` along an edge `i → j`, or `R_i = R_ijᵀ R_j` against it
//! (the reference's Ceres-path rule).
//!
//! The weight of an edge is its overlap `o` times its **loop support**
//! `(1 + c) / (1 + t)` ([`triangle_support`]): of the `t` triangles `i–k–j` the graph closes
//! over the edge, `c` compose to within 10° of it. A clean edge keeps `w ≈ o`; an outlier edge
//! (a failed star, a Doppelganger) that has triangles gets `w ≈ o / (1 + t)` and stays out of the
//! tree. The reference weights by `o` alone, so one high-overlap outlier in the tree corrupts a
//! whole subtree, which the local (linearised) refinement cannot undo.
//!
//! # Centres and star scales
//!
//! Two trees instead of the reference's one (which derives a star-scale ratio only from a pair
//! seen in both directions, `|t_b in A| / |t_a in B|`, and drops edges seen once):
//!
//! 1. **Star tree.** Stars `A` and `B` are linked when `B`'s centre `b` is a member of `A`. Every
//!    image `k ≠ b` in both stars gives a ratio of the baseline `b–k` measured in both,
//!    `s_B / s_A = ‖p_B(k) − p_B(b)‖ / ‖p_A(k) − p_A(b)‖` (`p_X` = star-local position in the
//!    world-rotated frame); the link's ratio is the median and its weight is `o_A(b)` times the
//!    fraction of ratios within 25 % of the median (an outlier star yields scattered ratios
//!    and a light link). The reference's reverse-edge ratio is the special case `k = a`.
//!    The maximum spanning forest is walked from the gauge star (`s = 1`); stars it does not
//!    reach keep `s = 1`.
//!
//!    With [`StarScaleInit::Unit`] (the similarity solve's default) step 1 is skipped: every star
//!    starts at `s = 1` in the solve's normalised units (see the reasons in
//!    [`super::similarity_averaging`]).
//! 2. **Image tree.** Every baseline `s_l (c_j − c_i)` of star `l` gives `c_j − c_i` once
//!    `s_l` is known; the maximum spanning forest of the overlap weights (baselines of stars
//!    not reached in step 1 weigh 1 % of theirs) is walked from the gauge star's centre
//!    (`c = 0`). Nodes it does not reach stay at the origin and are flagged.

use nalgebra::{UnitQuaternion, Vector3};

use super::graph::{bfs_tree_order, forest_adjacency, maximum_spanning_forest, WeightedEdge};
use super::rotation_averaging::RelativeRotation;
use super::similarity_averaging::ScaledBaseline;

/// Rotations chained along the maximum spanning forest of the edge weights (see module docs).
/// Nodes without edges get the identity.
pub fn rotation_initialization(num_nodes: usize, edges: &[RelativeRotation]) -> Vec<UnitQuaternion<f64>> {
    let support = triangle_support(num_nodes, edges, LOOP_THRESHOLD_DEG);
    let wedges: Vec<WeightedEdge> = edges
        .iter()
        .enumerate()
        .filter(|(_, e)| e.weight > 0.0)
        .map(|(k, e)| {
            let (c, t) = support[k];
            WeightedEdge { a: e.i, b: e.j, weight: e.weight * (1.0 + c as f64) / (1.0 + t as f64), id: k }
        })
        .collect();
    let tree = maximum_spanning_forest(num_nodes, &wedges);
    let adj = forest_adjacency(num_nodes, &wedges, &tree);
    let mut rot = vec![UnitQuaternion::identity(); num_nodes];
    let mut seen = vec![false; num_nodes];
    // Roots: the largest-degree node of each tree (ties: smallest index).
    let mut by_degree: Vec<usize> = (0..num_nodes).collect();
    by_degree.sort_by(|&a, &b| adj[b].len().cmp(&adj[a].len()).then(a.cmp(&b)));
    for root in by_degree {
        if seen[root] {
            continue;
        }
        for (v, parent) in bfs_tree_order(&adj, root) {
            seen[v] = true;
            if let Some((u, id)) = parent {
                let e = &edges[id];
                rot[v] = if e.i == u { e.rotation * rot[u] } else { e.rotation.inverse() * rot[u] };
            }
        }
    }
    rot
}

/// Loop-closure threshold of [`triangle_support`] in the rotation initialisation.
pub const LOOP_THRESHOLD_DEG: f64 = 10.0;

/// Loop support of every edge `i → j` (weight > 0): `(c, t)` where `t` counts the nodes `k`
/// adjacent to both `i` and `j` and `c` those for which some observation of `i–k` and of
/// `k–j` composes to within `threshold_deg` of the edge (`R_kj R_ik ≈ R_ij`). Up to 4
/// observations per pair are considered.
pub fn triangle_support(num_nodes: usize, edges: &[RelativeRotation], threshold_deg: f64) -> Vec<(usize, usize)> {
    use std::collections::HashMap;
    // Observations per unordered pair, as R_{u→v} for u < v.
    let mut obs: HashMap<(usize, usize), Vec<UnitQuaternion<f64>>> = HashMap::new();
    let mut adj: Vec<Vec<usize>> = vec![Vec::new(); num_nodes];
    for e in edges.iter().filter(|e| e.weight > 0.0 && e.i != e.j) {
        let (key, r) = if e.i < e.j { ((e.i, e.j), e.rotation) } else { ((e.j, e.i), e.rotation.inverse()) };
        let list = obs.entry(key).or_default();
        if list.is_empty() {
            adj[e.i].push(e.j);
            adj[e.j].push(e.i);
        }
        if list.len() < 4 {
            list.push(r);
        }
    }
    for a in adj.iter_mut() {
        a.sort_unstable();
    }
    let directed = |u: usize, v: usize| -> Vec<UnitQuaternion<f64>> {
        if u < v {
            obs.get(&(u, v)).cloned().unwrap_or_default()
        } else {
            obs.get(&(v, u)).map(|l| l.iter().map(|r| r.inverse()).collect()).unwrap_or_default()
        }
    };
    let thr = threshold_deg.to_radians();
    edges
        .iter()
        .map(|e| {
            if e.weight <= 0.0 || e.i == e.j {
                return (0, 0);
            }
            let (ai, aj) = (&adj[e.i], &adj[e.j]);
            let (mut x, mut y) = (0, 0);
            let (mut c, mut t) = (0, 0);
            while x < ai.len() && y < aj.len() {
                if ai[x] < aj[y] {
                    x += 1;
                } else if aj[y] < ai[x] {
                    y += 1;
                } else {
                    let k = ai[x];
                    x += 1;
                    y += 1;
                    t += 1;
                    let (ik, kj) = (directed(e.i, k), directed(k, e.j));
                    if ik.iter().any(|a| kj.iter().any(|b| (b * a).angle_to(&e.rotation) < thr)) {
                        c += 1;
                    }
                }
            }
            (c, t)
        })
        .collect()
}

/// Initial centres and star scales from the two spanning trees (see module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct SimilarityInit {
    pub centers: Vec<Vector3<f64>>,
    pub scales: Vec<f64>,
    /// Whether the image tree reached the node.
    pub placed: Vec<bool>,
    /// Whether the star tree reached the star (else its scale is the default 1).
    pub scale_known: Vec<bool>,
}

/// Where the star scales of [`similarity_initialization`] come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StarScaleInit {
    /// The star tree (step 1 of the module docs).
    Tree,
    /// `s = 1` for every star: with baselines divided by each star's median length (the
    /// similarity solve's normalisation) this says that every star's median baseline has the same
    /// world length. Its error is local (how much the stars' extents differ) where the tree's is a
    /// walk that grows with the distance from the gauge star.
    Unit,
}

impl std::str::FromStr for StarScaleInit {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "unit" => Ok(Self::Unit),
            "tree" => Ok(Self::Tree),
            other => Err(format!("unknown star scale initialisation '{other}' (unit, tree)")),
        }
    }
}

/// Star scales (by `scales_from`) then centres by the image tree; `gauge_star` gets `s = 1` and
/// its centre `c = 0`. `baselines[k].baseline` must be in world orientation (star units).
pub fn similarity_initialization(
    num_nodes: usize,
    num_stars: usize,
    baselines: &[ScaledBaseline],
    gauge_star: usize,
    scales_from: StarScaleInit,
) -> SimilarityInit {
    // Star-local positions (centre at 0), sorted by node; and each star's centre.
    let mut pos: Vec<Vec<(usize, Vector3<f64>)>> = vec![Vec::new(); num_stars];
    let mut center: Vec<Option<usize>> = vec![None; num_stars];
    let mut edge_weight: Vec<Vec<(usize, f64)>> = vec![Vec::new(); num_stars];
    for b in baselines.iter().filter(|b| b.weight > 0.0) {
        center[b.star] = Some(b.i);
        pos[b.star].push((b.j, b.baseline));
        edge_weight[b.star].push((b.j, b.weight));
    }
    let mut stars_of_center: Vec<Vec<usize>> = vec![Vec::new(); num_nodes];
    for l in 0..num_stars {
        if let Some(c) = center[l] {
            pos[l].push((c, Vector3::zeros()));
            stars_of_center[c].push(l);
        }
        pos[l].sort_by_key(|p| p.0);
        pos[l].dedup_by_key(|p| p.0);
    }
    let (scales, scale_known) = match scales_from {
        StarScaleInit::Tree => star_tree_scales(num_stars, &pos, &stars_of_center, &edge_weight, gauge_star),
        StarScaleInit::Unit => (vec![1.0; num_stars], vec![true; num_stars]),
    };

    // 2. Image tree.
    let wedges: Vec<WeightedEdge> = baselines
        .iter()
        .enumerate()
        .filter(|(_, b)| b.weight > 0.0 && b.i != b.j)
        .map(|(k, b)| WeightedEdge {
            a: b.i,
            b: b.j,
            weight: b.weight * if scale_known[b.star] { 1.0 } else { 0.01 },
            id: k,
        })
        .collect();
    let tree = maximum_spanning_forest(num_nodes, &wedges);
    let adj = forest_adjacency(num_nodes, &wedges, &tree);
    let mut centers = vec![Vector3::zeros(); num_nodes];
    let mut placed = vec![false; num_nodes];
    if let Some(root) = center.get(gauge_star).copied().flatten() {
        for (v, parent) in bfs_tree_order(&adj, root) {
            placed[v] = true;
            if let Some((u, id)) = parent {
                let b = &baselines[id];
                let d = b.baseline / scales[b.star];
                centers[v] = if b.i == u { centers[u] + d } else { centers[u] - d };
            }
        }
    }
    SimilarityInit { centers, scales, placed, scale_known }
}

/// Step 1 of the module docs: star scales by the maximum spanning forest of the star links,
/// walked from `gauge_star`; stars it does not reach keep `s = 1` and are flagged.
fn star_tree_scales(
    num_stars: usize,
    pos: &[Vec<(usize, Vector3<f64>)>],
    stars_of_center: &[Vec<usize>],
    edge_weight: &[Vec<(usize, f64)>],
    gauge_star: usize,
) -> (Vec<f64>, Vec<bool>) {
    let lookup = |l: usize, node: usize| -> Option<Vector3<f64>> {
        pos[l].binary_search_by_key(&node, |p| p.0).ok().map(|k| pos[l][k].1)
    };

    let mut links: Vec<WeightedEdge> = Vec::new();
    let mut link_ratio: Vec<f64> = Vec::new(); // s_b / s_a for link (a, b)
    for a in 0..num_stars {
        for &(bnode, o) in &edge_weight[a] {
            for &b in &stars_of_center[bnode] {
                if b == a {
                    continue;
                }
                let (pa_b, pb_b) = match (lookup(a, bnode), lookup(b, bnode)) {
                    (Some(x), Some(y)) => (x, y),
                    _ => continue,
                };
                let mut ratios = Vec::new();
                // Merge-walk the two sorted member lists.
                let (mut x, mut y) = (0, 0);
                while x < pos[a].len() && y < pos[b].len() {
                    let (ka, kb) = (pos[a][x].0, pos[b][y].0);
                    if ka < kb {
                        x += 1;
                    } else if kb < ka {
                        y += 1;
                    } else {
                        if ka != bnode {
                            let da = (pos[a][x].1 - pa_b).norm();
                            let db = (pos[b][y].1 - pb_b).norm();
                            if da > 1e-300 && db.is_finite() && da.is_finite() && db > 0.0 {
                                ratios.push(db / da);
                            }
                        }
                        x += 1;
                        y += 1;
                    }
                }
                if ratios.is_empty() {
                    continue;
                }
                ratios.sort_by(|p, q| p.total_cmp(q));
                let med = ratios[(ratios.len() - 1) / 2];
                let agree =
                    ratios.iter().filter(|&&r| (r / med).ln().abs() < 0.223).count() as f64 / ratios.len() as f64;
                links.push(WeightedEdge { a, b, weight: o * agree, id: links.len() });
                link_ratio.push(med);
            }
        }
    }
    let tree = maximum_spanning_forest(num_stars, &links);
    let adj = forest_adjacency(num_stars, &links, &tree);
    let mut scales = vec![1.0; num_stars];
    let mut scale_known = vec![false; num_stars];
    if gauge_star < num_stars {
        for (v, parent) in bfs_tree_order(&adj, gauge_star) {
            scale_known[v] = true;
            if let Some((u, id)) = parent {
                let link = &links[id];
                let r = link_ratio[id];
                scales[v] = if link.a == u { scales[u] * r } else { scales[u] / r };
                if !(scales[v].is_finite() && scales[v] > 0.0) {
                    scales[v] = 1.0;
                }
            }
        }
    }

    (scales, scale_known)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotation_chain_is_exact_on_clean_data() {
        let gt: Vec<UnitQuaternion<f64>> =
            (0..5).map(|k| UnitQuaternion::from_euler_angles(0.3 * k as f64, -0.2, 0.1 * k as f64)).collect();
        // Mixed directions: 0→1, 2→1, 2→3, 4→3.
        let edges: Vec<RelativeRotation> = [(0, 1), (2, 1), (2, 3), (4, 3)]
            .iter()
            .map(|&(i, j)| RelativeRotation { i, j, rotation: gt[j] * gt[i].inverse(), weight: 1.0 })
            .collect();
        let rot = rotation_initialization(5, &edges);
        let g = gt[0].inverse() * rot[0];
        for k in 0..5 {
            assert!((gt[k] * g).rotation_to(&rot[k]).angle() < 1e-12);
        }
    }

    #[test]
    fn similarity_init_recovers_scales_and_centres() {
        // Four images on a square, three stars with scales 2, 0.5, 3 (stars centred at 0, 1, 2).
        let c = [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(1.0, 0.0, 0.0),
            Vector3::new(1.0, 1.0, 0.0),
            Vector3::new(0.0, 1.0, 0.5),
        ];
        let s = [2.0, 0.5, 3.0];
        let stars: [(usize, &[usize]); 3] = [(0, &[1, 2, 3]), (1, &[0, 2]), (2, &[1, 3])];
        let mut baselines = Vec::new();
        for (l, (i, members)) in stars.iter().enumerate() {
            for &j in members.iter() {
                baselines.push(ScaledBaseline { star: l, i: *i, j, baseline: (c[j] - c[*i]) * s[l], weight: 1.0 });
            }
        }
        let init = similarity_initialization(4, 3, &baselines, 0, StarScaleInit::Tree);
        assert!(init.placed.iter().all(|&p| p) && init.scale_known.iter().all(|&p| p));
        for l in 0..3 {
            assert!((init.scales[l] / init.scales[0] - s[l] / s[0]).abs() < 1e-12, "scale {l}");
        }
        for (k, ck) in c.iter().enumerate() {
            // Global units are star 0's: c_est = s_0 c.
            assert!((init.centers[k] - ck * s[0]).norm() < 1e-12, "centre {k}");
        }
    }
}
