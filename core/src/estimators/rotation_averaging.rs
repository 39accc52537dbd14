//! Robust rotation averaging (paper eq. 8):
//!
//! ```text
//!     min_R  Σ_(i,j)∈E  ρ( o_ij · d(R_ij, R_j R_iᵀ) )
//! ```
//!
//! with `d` the geodesic angle (radians), `ρ` a robust loss (Huber by default, acting on the
//! squared value as in Ceres: the cost of an edge is `ρ(o² ‖r‖²)`), `R_ij` the relative rotation
//! `cam_j_from_cam_i` from one star and `o_ij` its overlap weight. Several edges per pair are
//! allowed (both directions, several stars).
//!
//! # Solver
//!
//! Per connected component of the edges with positive weight:
//!
//! 1. **Initialisation** from the maximum spanning tree of the overlap weights
//!    ([`super::mst::rotation_initialization`]).
//! 2. **L1 stage**: `l1_iterations` iteratively re-weighted least-squares (IRLS) steps on
//!    `Σ o ‖r‖` (weights `o / max(‖r‖, 1e-6)`, Chatterjee & Govindu, "Robust Relative Rotation
//!    Averaging", TPAMI 2018, §4), to pull the MST solution away from outlier edges.
//! 3. **Robust stage**: IRLS on the objective above, weights `o² ρ'(o²‖r‖²)` (Triggs et al.'s
//!    first-order correction without the ρ'' term), until the largest update is below
//!    `step_tolerance_rad`.
//! 4. **Outlier filter**: edges whose final geodesic error exceeds `max_rotation_error_deg`
//!    (5°, reference-notes.md §11.3) are removed; a node left without any inlier edge is first
//!    re-registered by consensus (the rotation implied by one of its edges that most of its
//!    other edges to registered nodes agree with, if at least two do: a node whose star failed
//!    pulls the solution towards its many wrong edges); the remaining edges are split into connected
//!    components again, and each component with at least `min_component_size` images is solved
//!    once more (stage 3, warm-started) in its own frame.
//! 5. **Stitching** (our addition): parts that the filter cut apart are joined again where the
//!    removed edges between them agree (≥ 2 within the outlier threshold) on the rotation that
//!    aligns one part's frame to the other's; the joined parts are solved once more (stage 3)
//!    with their inlier edges and those agreeing links, then filtered again. Found on the
//!    10,000-image street (bench/synthetic, `pi3-like`, seed 0): two adjacent failed stars left
//!    a corridor linked only through their centres, the first solve twisted one side by ≈ 55°
//!    against the other, every link then exceeded 5° and the model split 5,958 / 4,042. The
//!    removed edges themselves stay out: re-solving with them twists the corridor back.
//!
//! Each IRLS step linearises the world-frame error `E = R_iᵀ R_ijᵀ R_j` under the right
//! perturbation `R_k ← R_k Exp(δ_k)` as `log E + δ_j − δ_i` (Govindu, "Lie-algebraic averaging
//! for globally consistent motion estimation", CVPR 2004): the normal equations are the
//! weighted graph Laplacian, the same matrix for the three axes, so one sparse `n × n`
//! factorization ([`super::sparse_spd`]) serves three right-hand sides. The gauge fixes the
//! rotation of the component's node of largest tree degree (δ = 0). At a noise-free solution the
//! linearisation is exact, so clean input is recovered to machine precision.
//!
//! Differences from the reference (reference-notes.md §11.1–§11.2): its default path calls
//! COLMAP/GLOMAP (unweighted L1 + IRLS Geman–McClure, only the largest component); its Ceres
//! path uses `o · Huber(‖r‖²)`. [`RotationAveragingOptions::overlap_inside_loss`]` = false`
//! selects that weighting.

use std::collections::BTreeMap;

use nalgebra::{UnitQuaternion, Vector3};

use super::graph::{connected_components, PartGroups};
use super::mst::rotation_initialization;
use super::sparse_spd::{SpdPattern, SpdSolver, SpdSolverOptions};
use super::EstimatorError;
use crate::optim::loss::{BuiltinLoss, LossKind};

/// One relative-rotation measurement `R_ij = R_j R_iᵀ` between dense node indices.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RelativeRotation {
    pub i: usize,
    pub j: usize,
    /// `cam_j_from_cam_i`.
    pub rotation: UnitQuaternion<f64>,
    /// Overlap weight `o_ij ≥ 0`; edges with `o ≤ 0` are ignored.
    pub weight: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RotationAveragingOptions {
    /// ρ of eq. 8, on squared radians. Default Huber(0.01 rad), the reference's value.
    pub loss: BuiltinLoss,
    /// true (default): cost `ρ(o² ‖r‖²)` (paper eq. 8). false: `o · ρ(‖r‖²)` (reference Ceres path).
    pub overlap_inside_loss: bool,
    /// IRLS iterations of the L1 stage (0 skips it). Default 10.
    pub l1_iterations: usize,
    /// Most IRLS iterations of each robust stage. Default 100.
    pub max_iterations: usize,
    /// A robust stage stops when the largest update `‖δ‖` is below this (radians). Default 1e-8.
    pub step_tolerance_rad: f64,
    /// ... or when the robust cost decreased by less than this fraction of itself in one IRLS
    /// step (Ceres' `function_tolerance` rule). Default 1e-6. Needed because IRLS moves nodes whose
    /// edges sit in the loss's linear (outlier) region only linearly slowly: on one edge per pair
    /// a few such nodes kept the step criterion from firing for the whole 100-iteration budget
    /// while the cost had stopped changing (bench/motion_averaging, 1,000 images).
    pub function_tolerance: f64,
    /// Edges with a larger final error are outliers (non-finite or ≤ 0 disables). Default 5°.
    pub max_rotation_error_deg: f64,
    /// Components with fewer images are dropped (and reported). Default 3.
    pub min_component_size: usize,
    pub solver: SpdSolverOptions,
}

impl Default for RotationAveragingOptions {
    fn default() -> Self {
        Self {
            loss: BuiltinLoss { kind: LossKind::Huber, scale: 0.01 },
            overlap_inside_loss: true,
            l1_iterations: 10,
            max_iterations: 100,
            step_tolerance_rad: 1e-8,
            function_tolerance: 1e-6,
            max_rotation_error_deg: 5.0,
            min_component_size: 3,
            solver: SpdSolverOptions::default(),
        }
    }
}

/// Rotations of one connected component, each in its own world frame.
#[derive(Debug, Clone, PartialEq)]
pub struct RotationComponent {
    /// Node indices, ascending.
    pub nodes: Vec<usize>,
    /// `cam_from_world` rotation of `nodes[k]`.
    pub rotations: Vec<UnitQuaternion<f64>>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct RotationAveragingResult {
    /// Kept components, largest first.
    pub components: Vec<RotationComponent>,
    /// Per input edge: whether it is an inlier of a kept component.
    pub inlier: Vec<bool>,
    /// Per input edge: final geodesic error in degrees (NaN for edges outside kept components).
    pub error_deg: Vec<f64>,
    /// Nodes that are in no kept component (isolated or in a too small component), ascending.
    pub dropped_nodes: Vec<usize>,
    /// IRLS iterations run, over all components and stages.
    pub iterations: usize,
}

impl RotationAveragingResult {
    /// `(component index, position in it)` of every node, `None` for dropped nodes.
    pub fn node_lookup(&self, num_nodes: usize) -> Vec<Option<(usize, usize)>> {
        let mut out = vec![None; num_nodes];
        for (c, comp) in self.components.iter().enumerate() {
            for (k, &v) in comp.nodes.iter().enumerate() {
                out[v] = Some((c, k));
            }
        }
        out
    }
}

/// `log` of a unit quaternion as a rotation vector (angle in [0, π]).
#[inline]
pub(crate) fn log_q(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let q = q.quaternion();
    let (w, v) = if q.w < 0.0 { (-q.w, -q.vector()) } else { (q.w, q.vector().into_owned()) };
    let n = v.norm();
    if n < 1e-300 {
        return v * 2.0;
    }
    v * (2.0 * n.atan2(w) / n)
}

/// World-frame error `log(R_iᵀ R_ijᵀ R_j)` of an edge.
#[inline]
fn edge_residual(ri: &UnitQuaternion<f64>, rj: &UnitQuaternion<f64>, rel: &UnitQuaternion<f64>) -> Vector3<f64> {
    log_q(&(ri.inverse() * rel.inverse() * rj))
}

/// Geodesic angle (degrees) between `R_ij` and `R_j R_iᵀ`.
pub fn relative_rotation_error_deg(
    ri: &UnitQuaternion<f64>,
    rj: &UnitQuaternion<f64>,
    rel: &UnitQuaternion<f64>,
) -> f64 {
    (rel.inverse() * rj * ri.inverse()).angle().to_degrees()
}

#[derive(Debug, Clone, Copy)]
struct LocalEdge {
    i: usize,
    j: usize,
    rel: UnitQuaternion<f64>,
    o: f64,
    input: usize,
}

/// Averages rotations of `num_nodes` nodes from relative measurements (see the module docs).
pub fn average_rotations(
    num_nodes: usize,
    edges: &[RelativeRotation],
    options: &RotationAveragingOptions,
) -> Result<RotationAveragingResult, EstimatorError> {
    for (k, e) in edges.iter().enumerate() {
        if e.i >= num_nodes || e.j >= num_nodes {
            return Err(EstimatorError::InvalidInput(format!(
                "rotation edge {k}: node {}→{} outside 0..{num_nodes}",
                e.i, e.j
            )));
        }
        if !e.weight.is_finite() || e.weight < 0.0 {
            return Err(EstimatorError::InvalidInput(format!(
                "rotation edge {k}: weight {} is not a finite number ≥ 0",
                e.weight
            )));
        }
        if !e.rotation.coords.iter().all(|v| v.is_finite()) {
            return Err(EstimatorError::InvalidInput(format!("rotation edge {k}: non-finite rotation")));
        }
    }
    let active: Vec<usize> = (0..edges.len()).filter(|&k| edges[k].weight > 0.0 && edges[k].i != edges[k].j).collect();
    let comps = connected_components(num_nodes, active.iter().map(|&k| (edges[k].i, edges[k].j)));

    let mut result = RotationAveragingResult {
        components: Vec::new(),
        inlier: vec![false; edges.len()],
        error_deg: vec![f64::NAN; edges.len()],
        dropped_nodes: Vec::new(),
        iterations: 0,
    };
    let min_size = options.min_component_size.max(1);
    let mut comp_of = vec![usize::MAX; num_nodes];
    for (c, comp) in comps.iter().enumerate() {
        for &v in comp {
            comp_of[v] = c;
        }
    }
    let mut edges_of: Vec<Vec<usize>> = vec![Vec::new(); comps.len()];
    for &k in &active {
        edges_of[comp_of[edges[k].i]].push(k);
    }

    for (c, comp) in comps.iter().enumerate() {
        if comp.len() < min_size {
            result.dropped_nodes.extend_from_slice(comp);
            continue;
        }
        let mut local = vec![usize::MAX; num_nodes];
        for (k, &v) in comp.iter().enumerate() {
            local[v] = k;
        }
        let ledges: Vec<LocalEdge> = edges_of[c]
            .iter()
            .map(|&k| LocalEdge {
                i: local[edges[k].i],
                j: local[edges[k].j],
                rel: edges[k].rotation,
                o: edges[k].weight,
                input: k,
            })
            .collect();
        let init_edges: Vec<RelativeRotation> =
            ledges.iter().map(|e| RelativeRotation { i: e.i, j: e.j, rotation: e.rel, weight: e.o }).collect();
        let mut rot = rotation_initialization(comp.len(), &init_edges);
        let all_local: Vec<usize> = (0..comp.len()).collect();
        result.iterations += irls(&all_local, &ledges, &mut rot, Stage::L1, options)?;
        result.iterations += irls(&all_local, &ledges, &mut rot, Stage::Robust, options)?;

        // Outlier filter, then re-solve every surviving part in its own frame; parts that the
        // filter cut apart are stitched back where their cross edges agree on the alignment.
        let thr = options.max_rotation_error_deg;
        let filter = thr.is_finite() && thr > 0.0;
        let mut parts =
            filter_and_resolve(&all_local, &ledges, &mut rot, filter, min_size, options, &mut result.iterations)?;
        if filter && parts.len() > 1 {
            let groups = stitch_parts(&parts, &ledges, &mut rot, thr);
            let mut next = Vec::new();
            for (group, links) in groups {
                if group.len() == 1 {
                    next.push(parts[group[0]].clone());
                    continue;
                }
                // The parts' inlier edges and the links that agreed on the alignment; the
                // edges the filter removed stay out (re-solving with them twists it back).
                let mut nodes: Vec<usize> = group.iter().flat_map(|&p| parts[p].nodes.iter().copied()).collect();
                nodes.sort_unstable();
                let mut gedges: Vec<LocalEdge> = group.iter().flat_map(|&p| parts[p].edges.iter().copied()).collect();
                gedges.extend(links.iter().map(|&k| ledges[k]));
                result.iterations += irls(&nodes, &gedges, &mut rot, Stage::Robust, options)?;
                next.extend(filter_and_resolve(
                    &nodes,
                    &gedges,
                    &mut rot,
                    true,
                    min_size,
                    options,
                    &mut result.iterations,
                )?);
            }
            parts = next;
        }
        let mut part_of = vec![usize::MAX; comp.len()];
        for (p, part) in parts.iter().enumerate() {
            for &v in &part.nodes {
                part_of[v] = p;
            }
        }
        result.dropped_nodes.extend((0..comp.len()).filter(|&v| part_of[v] == usize::MAX).map(|v| comp[v]));
        for (p, part) in parts.iter().enumerate() {
            for e in &part.edges {
                result.inlier[e.input] = true;
            }
            for e in ledges.iter().filter(|e| part_of[e.i] == p && part_of[e.j] == p) {
                result.error_deg[e.input] = relative_rotation_error_deg(&rot[e.i], &rot[e.j], &e.rel);
            }
            result.components.push(RotationComponent {
                nodes: part.nodes.iter().map(|&v| comp[v]).collect(),
                rotations: part.nodes.iter().map(|&v| rot[v]).collect(),
            });
        }
    }
    result.components.sort_by(|a, b| b.nodes.len().cmp(&a.nodes.len()).then(a.nodes[0].cmp(&b.nodes[0])));
    result.dropped_nodes.sort_unstable();
    Ok(result)
}

/// A connected set of nodes (local indices, ascending) with its inlier edges.
#[derive(Debug, Clone)]
struct Part {
    nodes: Vec<usize>,
    edges: Vec<LocalEdge>,
}

/// The outlier filter of step 4 on the node set `nodes` (with `edges` among them): lost nodes
/// re-registered, edges over the threshold removed, the survivors split into connected parts,
/// and each part with ≥ `min_size` nodes re-solved when it lost edges. Smaller parts are left out.
fn filter_and_resolve(
    nodes: &[usize],
    edges: &[LocalEdge],
    rot: &mut [UnitQuaternion<f64>],
    filter: bool,
    min_size: usize,
    options: &RotationAveragingOptions,
    iterations: &mut usize,
) -> Result<Vec<Part>, EstimatorError> {
    let thr = options.max_rotation_error_deg;
    if filter {
        reregister_lost_nodes(rot.len(), edges, rot, thr);
    }
    let inl: Vec<LocalEdge> = edges
        .iter()
        .copied()
        .filter(|e| !filter || relative_rotation_error_deg(&rot[e.i], &rot[e.j], &e.rel) <= thr)
        .collect();
    let mut member = vec![false; rot.len()];
    for &v in nodes {
        member[v] = true;
    }
    let mut parts = Vec::new();
    for sub in connected_components(rot.len(), inl.iter().map(|e| (e.i, e.j))) {
        if !member[sub[0]] || sub.len() < min_size {
            continue;
        }
        let mut in_sub = vec![false; rot.len()];
        for &v in &sub {
            in_sub[v] = true;
        }
        let sedges: Vec<LocalEdge> = inl.iter().copied().filter(|e| in_sub[e.i]).collect();
        if filter && sedges.len() < edges.len() {
            *iterations += irls(&sub, &sedges, rot, Stage::Robust, options)?;
        }
        parts.push(Part { nodes: sub, edges: sedges });
    }
    Ok(parts)
}

/// Stitches parts that the outlier filter cut apart (e.g. a corridor whose only links run
/// through two failed stars: the first solve twists one side against the other, every link
/// then looks like an outlier). Each edge between parts `x < y` implies the rotation `G` that
/// takes `y` into `x`'s frame (`R_v ← R_v G` for `v ∈ y`): `G = R_jᵀ R_ij R_i` for `i ∈ x, j ∈ y`,
/// `G = R_iᵀ R_ijᵀ R_j` for `i ∈ y, j ∈ x`. The pair of groups whose candidates agree most
/// (within the outlier threshold, at least 2 edges — the consensus rule of
/// [`reregister_lost_nodes`]) is merged first, its rotations aligned; repeated until no pair
/// has a consensus. Returns the groups of part indices (each ascending) with the edges that
/// linked them (the agreeing ones).
fn stitch_parts(
    parts: &[Part],
    edges: &[LocalEdge],
    rot: &mut [UnitQuaternion<f64>],
    thr_deg: f64,
) -> Vec<(Vec<usize>, Vec<usize>)> {
    let thr = thr_deg.to_radians();
    let mut group_of = vec![usize::MAX; rot.len()];
    for (p, part) in parts.iter().enumerate() {
        for &v in &part.nodes {
            group_of[v] = p;
        }
    }
    // Per group: its parts and the edges (indices into `edges`) that linked it.
    let mut groups = PartGroups::new(parts.len());
    loop {
        // (group x, group y) → (edge index, candidate G) for every edge between them.
        let mut candidates: BTreeMap<(usize, usize), Vec<(usize, UnitQuaternion<f64>)>> = BTreeMap::new();
        for (k, e) in edges.iter().enumerate() {
            let (gi, gj) = (group_of[e.i], group_of[e.j]);
            if gi == usize::MAX || gj == usize::MAX || gi == gj {
                continue;
            }
            let (ri, rj) = (rot[e.i], rot[e.j]);
            let (key, g) = if gi < gj {
                ((gi, gj), rj.inverse() * e.rel * ri)
            } else {
                ((gj, gi), ri.inverse() * e.rel.inverse() * rj)
            };
            candidates.entry(key).or_default().push((k, g));
        }
        let mut best: Option<(Vec<usize>, (usize, usize), UnitQuaternion<f64>)> = None;
        for (&key, cands) in &candidates {
            for (_, cand) in cands {
                let support: Vec<usize> =
                    cands.iter().filter(|(_, c)| c.angle_to(cand) <= thr).map(|(k, _)| *k).collect();
                if support.len() >= 2 && best.as_ref().is_none_or(|(s, _, _)| support.len() > s.len()) {
                    best = Some((support, key, *cand));
                }
            }
        }
        let Some((links, (x, y), g)) = best else { break };
        for v in 0..rot.len() {
            if group_of[v] == y {
                rot[v] *= g;
                group_of[v] = x;
            }
        }
        groups.merge(x, y, links);
    }
    groups.into_groups()
}

/// Nodes with no edge within `thr_deg` after the robust stage ("lost": the solution was pulled
/// away by their outlier edges) get the rotation, among those implied by each of their edges to
/// non-lost nodes, that the most such edges agree with (a consensus of at least 2). Returns the
/// number of nodes moved.
fn reregister_lost_nodes(n: usize, edges: &[LocalEdge], rot: &mut [UnitQuaternion<f64>], thr_deg: f64) -> usize {
    let mut inliers = vec![0usize; n];
    for e in edges {
        if relative_rotation_error_deg(&rot[e.i], &rot[e.j], &e.rel) <= thr_deg {
            inliers[e.i] += 1;
            inliers[e.j] += 1;
        }
    }
    let lost: Vec<usize> = (0..n).filter(|&v| inliers[v] == 0).collect();
    if lost.is_empty() {
        return 0;
    }
    let mut incident: Vec<Vec<usize>> = vec![Vec::new(); n];
    for (k, e) in edges.iter().enumerate() {
        if inliers[e.i] == 0 || inliers[e.j] == 0 {
            incident[e.i].push(k);
            incident[e.j].push(k);
        }
    }
    let thr = thr_deg.to_radians();
    let mut moved = 0;
    for &v in &lost {
        // Candidate R_v from each edge to a non-lost node u.
        let candidates: Vec<UnitQuaternion<f64>> = incident[v]
            .iter()
            .filter_map(|&k| {
                let e = &edges[k];
                if e.i == v && inliers[e.j] > 0 {
                    Some(e.rel.inverse() * rot[e.j]) // R_ij = R_j R_iᵀ ⇒ R_i = R_ijᵀ R_j
                } else if e.j == v && inliers[e.i] > 0 {
                    Some(e.rel * rot[e.i])
                } else {
                    None
                }
            })
            .collect();
        let mut best: Option<(usize, UnitQuaternion<f64>)> = None;
        for cand in &candidates {
            let support = candidates.iter().filter(|c| c.angle_to(cand) <= thr).count();
            if best.is_none_or(|(s, _)| support > s) {
                best = Some((support, *cand));
            }
        }
        if let Some((support, r)) = best {
            if support >= 2 {
                rot[v] = r;
                moved += 1;
            }
        }
    }
    moved
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Stage {
    L1,
    Robust,
}

/// IRLS on the connected node set `nodes` (indices into `rot`) with `edges` among them.
/// Returns the number of iterations run.
fn irls(
    nodes: &[usize],
    edges: &[LocalEdge],
    rot: &mut [UnitQuaternion<f64>],
    stage: Stage,
    options: &RotationAveragingOptions,
) -> Result<usize, EstimatorError> {
    let iterations = match stage {
        Stage::L1 => options.l1_iterations,
        Stage::Robust => options.max_iterations,
    };
    if iterations == 0 || nodes.len() < 2 || edges.is_empty() {
        return Ok(0);
    }
    // Gauge: the node with most edges stays fixed.
    let mut degree = vec![0usize; rot.len()];
    for e in edges {
        degree[e.i] += 1;
        degree[e.j] += 1;
    }
    let root = *nodes.iter().max_by(|&&a, &&b| degree[a].cmp(&degree[b]).then(b.cmp(&a))).unwrap_or(&nodes[0]);
    let mut var = vec![usize::MAX; rot.len()];
    let mut k = 0;
    for &v in nodes {
        if v != root {
            var[v] = k;
            k += 1;
        }
    }
    let n = k;
    let pattern = SpdPattern::new(
        n,
        edges.iter().filter(|e| var[e.i] != usize::MAX && var[e.j] != usize::MAX).map(|e| (var[e.i], var[e.j])),
    );
    // Slots of each edge: (diag i, diag j, off-diagonal).
    let slots: Vec<[usize; 3]> = edges
        .iter()
        .map(|e| {
            let (vi, vj) = (var[e.i], var[e.j]);
            [
                if vi == usize::MAX { usize::MAX } else { pattern.diag_slot(vi) },
                if vj == usize::MAX { usize::MAX } else { pattern.diag_slot(vj) },
                if vi == usize::MAX || vj == usize::MAX || vi == vj {
                    usize::MAX
                } else {
                    pattern.slot(vi, vj).unwrap_or(usize::MAX)
                },
            ]
        })
        .collect();
    let mut solver = SpdSolver::new(pattern, options.solver)?;
    let mut values = vec![0.0; solver.pattern().nnz()];
    let mut rhs = vec![0.0; 3 * n];
    let mut done = 0;
    let mut previous_cost = f64::INFINITY;
    for _ in 0..iterations {
        values.iter_mut().for_each(|v| *v = 0.0);
        rhs.iter_mut().for_each(|v| *v = 0.0);
        let mut cost = 0.0;
        for (e, s) in edges.iter().zip(&slots) {
            let r = edge_residual(&rot[e.i], &rot[e.j], &e.rel);
            if stage == Stage::Robust {
                cost += robust_cost(options, e.o, r.norm_squared());
            }
            let w = weight(stage, options, e.o, r.norm_squared());
            if w <= 0.0 {
                continue;
            }
            // Normal equations of w ‖r + δ_j − δ_i‖²: L δ = −b, b_j += w r, b_i −= w r.
            if s[0] != usize::MAX {
                values[s[0]] += w;
                let vi = var[e.i];
                for a in 0..3 {
                    rhs[a * n + vi] += w * r[a];
                }
            }
            if s[1] != usize::MAX {
                values[s[1]] += w;
                let vj = var[e.j];
                for a in 0..3 {
                    rhs[a * n + vj] -= w * r[a];
                }
            }
            if s[2] != usize::MAX {
                values[s[2]] -= w;
            }
        }
        // Converged when the last update lowered the cost by (almost) nothing; an increase (the
        // rotation manifold is not linear) continues.
        let decrease = previous_cost - cost;
        if stage == Stage::Robust && (0.0..=options.function_tolerance * cost).contains(&decrease) {
            break;
        }
        previous_cost = cost;
        done += 1;
        // A node whose edges all have zero weight would make the Laplacian singular.
        for v in 0..n {
            let d = solver.pattern().diag_slot(v);
            if values[d] <= 0.0 {
                values[d] = 1e-12;
            }
        }
        solver.factorize(&values)?;
        solver.solve_in_place(&mut rhs, 3)?;
        let mut max_step: f64 = 0.0;
        for &v in nodes {
            let vv = var[v];
            if vv == usize::MAX {
                continue;
            }
            let d = Vector3::new(rhs[vv], rhs[n + vv], rhs[2 * n + vv]);
            max_step = max_step.max(d.norm());
            rot[v] *= UnitQuaternion::from_scaled_axis(d);
        }
        if !max_step.is_finite() {
            return Err(EstimatorError::Solver("rotation averaging diverged (non-finite update)".into()));
        }
        if stage == Stage::Robust && max_step < options.step_tolerance_rad {
            break;
        }
    }
    Ok(done)
}

/// Robust cost of an edge with overlap `o` and squared residual `s` (rad²): `ρ(o² s)` (eq. 8)
/// or `o · ρ(s)` (reference Ceres path).
#[inline]
fn robust_cost(options: &RotationAveragingOptions, o: f64, s: f64) -> f64 {
    if options.overlap_inside_loss {
        options.loss.rho(o * o * s)[0]
    } else {
        o * options.loss.rho(s)[0]
    }
}

/// IRLS weight of an edge with overlap `o` and squared residual `s` (rad²).
#[inline]
fn weight(stage: Stage, options: &RotationAveragingOptions, o: f64, s: f64) -> f64 {
    match stage {
        Stage::L1 => o / s.sqrt().max(1e-6),
        Stage::Robust => {
            if options.overlap_inside_loss {
                o * o * options.loss.rho(o * o * s)[1]
            } else {
                o * options.loss.rho(s)[1]
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_rotation(rng: &mut ChaCha8Rng, max_angle: f64) -> UnitQuaternion<f64> {
        let axis = Vector3::new(rng.random::<f64>() - 0.5, rng.random::<f64>() - 0.5, rng.random::<f64>() - 0.5);
        UnitQuaternion::from_scaled_axis(axis.normalize() * rng.random::<f64>() * max_angle)
    }

    /// Aligns `est` to `gt` by the first node and returns the largest angle (degrees).
    fn max_error(gt: &[UnitQuaternion<f64>], comp: &RotationComponent) -> f64 {
        let g = gt[comp.nodes[0]].inverse() * comp.rotations[0]; // est = gt * g  ⇒ g = gtᵀ est
        comp.nodes
            .iter()
            .zip(&comp.rotations)
            .map(|(&v, r)| (gt[v] * g).rotation_to(r).angle().to_degrees())
            .fold(0.0, f64::max)
    }

    fn graph(n: usize, rng: &mut ChaCha8Rng) -> (Vec<UnitQuaternion<f64>>, Vec<(usize, usize)>) {
        let gt: Vec<_> = (0..n).map(|_| random_rotation(rng, 3.0)).collect();
        let mut pairs = Vec::new();
        for i in 0..n {
            for d in 1..=4 {
                pairs.push((i, (i + d) % n));
            }
        }
        (gt, pairs)
    }

    #[test]
    fn noise_free_is_exact() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (gt, pairs) = graph(40, &mut rng);
        let edges: Vec<_> = pairs
            .iter()
            .map(|&(i, j)| RelativeRotation {
                i,
                j,
                rotation: gt[j] * gt[i].inverse(),
                weight: 0.2 + rng.random::<f64>(),
            })
            .collect();
        // Direct (sparse Cholesky) and iterative (CG) back ends.
        for max_factor_entries in [usize::MAX, 0] {
            let mut opts = RotationAveragingOptions::default();
            opts.solver.max_factor_entries = max_factor_entries;
            let res = average_rotations(40, &edges, &opts).unwrap();
            assert_eq!(res.components.len(), 1);
            let err = max_error(&gt, &res.components[0]);
            assert!(err < 1e-9, "max error {err}° (max_factor_entries {max_factor_entries})");
            assert!(res.inlier.iter().all(|&b| b));
        }
    }

    #[test]
    fn function_tolerance_stops_slow_outlier_nodes_without_changing_the_result() {
        // A sparse graph (4 edges per node) with 20 % outliers: IRLS moves a few nodes with
        // outlier-dominated edges only slowly; the cost criterion stops when nothing changes.
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let n = 150;
        let (gt, pairs) = graph(n, &mut rng);
        let edges: Vec<_> = pairs
            .iter()
            .enumerate()
            .map(|(k, &(i, j))| {
                let rel = if k % 5 == 2 {
                    random_rotation(&mut rng, 3.0)
                } else {
                    random_rotation(&mut rng, 1f64.to_radians()) * gt[j] * gt[i].inverse()
                };
                RelativeRotation { i, j, rotation: rel, weight: 1.0 }
            })
            .collect();
        let step_only = RotationAveragingOptions { function_tolerance: 0.0, ..Default::default() };
        let slow = average_rotations(n, &edges, &step_only).unwrap();
        let fast = average_rotations(n, &edges, &RotationAveragingOptions::default()).unwrap();
        assert!(fast.iterations < slow.iterations, "{} vs {} iterations", fast.iterations, slow.iterations);
        assert_eq!(fast.components.len(), slow.components.len());
        assert_eq!(fast.components[0].nodes, slow.components[0].nodes);
        let (ef, es) = (max_error(&gt, &fast.components[0]), max_error(&gt, &slow.components[0]));
        assert!((ef - es).abs() < 1e-3, "max error {ef}° vs {es}°");
    }

    #[test]
    fn outliers_are_rejected_and_noise_is_averaged() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let n = 60;
        let (gt, pairs) = graph(n, &mut rng);
        let mut outliers = Vec::new();
        let edges: Vec<_> = pairs
            .iter()
            .enumerate()
            .map(|(k, &(i, j))| {
                let mut rel = random_rotation(&mut rng, 1f64.to_radians()) * gt[j] * gt[i].inverse();
                if k % 10 == 3 {
                    rel = random_rotation(&mut rng, 3.0);
                    outliers.push(k);
                }
                RelativeRotation { i, j, rotation: rel, weight: 1.0 }
            })
            .collect();
        let res = average_rotations(n, &edges, &RotationAveragingOptions::default()).unwrap();
        assert_eq!(res.components.len(), 1);
        let err = max_error(&gt, &res.components[0]);
        assert!(err < 1.5, "max error {err}°");
        for &k in &outliers {
            if res.error_deg[k] > 5.0 {
                assert!(!res.inlier[k]);
            }
        }
        let rejected = outliers.iter().filter(|&&k| !res.inlier[k]).count();
        assert!(rejected + 2 >= outliers.len(), "rejected {rejected} of {}", outliers.len());
    }

    /// A node whose edges are mostly wrong (its star failed) but two agree is kept, correctly.
    #[test]
    fn node_with_mostly_outlier_edges_is_reregistered() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let n = 30;
        let (gt, pairs) = graph(n - 1, &mut rng);
        let mut gt = gt;
        gt.push(random_rotation(&mut rng, 3.0));
        let v = n - 1;
        let mut edges: Vec<_> = pairs
            .iter()
            .map(|&(i, j)| RelativeRotation { i, j, rotation: gt[j] * gt[i].inverse(), weight: 1.0 })
            .collect();
        for u in 0..10 {
            let rotation = if u < 2 { gt[u] * gt[v].inverse() } else { random_rotation(&mut rng, 3.0) };
            edges.push(RelativeRotation { i: v, j: u, rotation, weight: 1.0 });
        }
        let res = average_rotations(n, &edges, &RotationAveragingOptions::default()).unwrap();
        assert_eq!(res.components.len(), 1);
        assert_eq!(res.components[0].nodes.len(), n);
        let err = max_error(&gt, &res.components[0]);
        assert!(err < 1e-6, "max error {err}°");
        let k = edges.len() - 10;
        assert!(res.inlier[k] && res.inlier[k + 1] && !res.inlier[k + 2]);
    }

    /// The seed-0 street in miniature: two clean corridors joined through two failed nodes (every
    /// edge of theirs random and heavy) and two light exact links. Whatever the first solve does
    /// at the joint, the result is one component with every node right.
    #[test]
    fn a_corridor_joined_through_failed_nodes_stays_one_component() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let n = 22;
        let gt: Vec<_> = (0..n).map(|_| random_rotation(&mut rng, 3.0)).collect();
        let exact =
            |i: usize, j: usize, w: f64| RelativeRotation { i, j, rotation: gt[j] * gt[i].inverse(), weight: w };
        let mut edges = Vec::new();
        for (lo, hi) in [(0, 10), (12, 22)] {
            for i in lo..hi {
                for j in i + 1..(i + 4).min(hi) {
                    edges.push(exact(i, j, 1.0));
                    edges.push(exact(j, i, 1.0));
                }
            }
        }
        for bad in [10, 11] {
            for other in [6, 7, 8, 9, 12, 13, 14, 15] {
                edges.push(RelativeRotation {
                    i: bad,
                    j: other,
                    rotation: random_rotation(&mut rng, 3.0),
                    weight: 1.0,
                });
                edges.push(RelativeRotation {
                    i: other,
                    j: bad,
                    rotation: random_rotation(&mut rng, 3.0),
                    weight: 1.0,
                });
            }
        }
        edges.push(exact(9, 12, 0.1));
        edges.push(exact(12, 9, 0.1));
        let res = average_rotations(n, &edges, &RotationAveragingOptions::default()).unwrap();
        let big: Vec<&RotationComponent> =
            res.components.iter().filter(|c| c.nodes.contains(&0) || c.nodes.contains(&21)).collect();
        assert_eq!(big.len(), 1, "components: {:?}", res.components.iter().map(|c| c.nodes.len()).collect::<Vec<_>>());
        let good: Vec<usize> = (0..10).chain(12..22).collect();
        let comp = big[0];
        let pos = |v: usize| comp.nodes.iter().position(|&x| x == v).unwrap();
        let g0 = gt[0].inverse() * comp.rotations[pos(0)];
        for &v in &good {
            let err = (gt[v] * g0).angle_to(&comp.rotations[pos(v)]).to_degrees();
            assert!(err < 1e-6, "node {v}: {err}°");
        }
    }

    #[test]
    fn parts_cut_apart_are_stitched_where_their_links_agree() {
        // Two parts solved in different frames (B rotated by H), linked by three exact edges and
        // one wrong one: the stitch aligns B, merges the parts and keeps only the exact links.
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let gt: Vec<_> = (0..8).map(|_| random_rotation(&mut rng, 3.0)).collect();
        let h = random_rotation(&mut rng, 3.0);
        let mut rot: Vec<_> = (0..8).map(|v| if v < 4 { gt[v] } else { gt[v] * h }).collect();
        let edge = |i: usize, j: usize, rel: UnitQuaternion<f64>, input: usize| LocalEdge { i, j, rel, o: 1.0, input };
        let exact = |i: usize, j: usize, input: usize| edge(i, j, gt[j] * gt[i].inverse(), input);
        let parts = vec![
            Part { nodes: vec![0, 1, 2, 3], edges: vec![exact(0, 1, 0), exact(1, 2, 1), exact(2, 3, 2)] },
            Part { nodes: vec![4, 5, 6, 7], edges: vec![exact(4, 5, 3), exact(5, 6, 4), exact(6, 7, 5)] },
        ];
        let wrong = edge(0, 7, random_rotation(&mut rng, 3.0), 9);
        let links = [exact(2, 4, 6), exact(5, 3, 7), exact(1, 6, 8), wrong];
        let groups = stitch_parts(&parts, &links, &mut rot, 5.0);
        assert_eq!(groups.len(), 1);
        assert_eq!(groups[0].0, vec![0, 1]);
        let mut linked = groups[0].1.clone();
        linked.sort_unstable();
        assert_eq!(linked, vec![0, 1, 2], "the wrong link is not used");
        for i in 0..8 {
            for j in 0..8 {
                let err = (rot[j] * rot[i].inverse()).angle_to(&(gt[j] * gt[i].inverse()));
                assert!(err < 1e-9, "{i}→{j}: {err}");
            }
        }
        // One link is no consensus: the parts stay apart, untouched.
        let mut rot2: Vec<_> = (0..8).map(|v| if v < 4 { gt[v] } else { gt[v] * h }).collect();
        let before = rot2.clone();
        let groups = stitch_parts(&parts, &[exact(2, 4, 6)], &mut rot2, 5.0);
        assert_eq!(groups.len(), 2);
        assert_eq!(rot2, before);
    }

    #[test]
    fn components_are_separate_and_small_ones_dropped() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let gt: Vec<_> = (0..9).map(|_| random_rotation(&mut rng, 3.0)).collect();
        let pairs = [(0, 1), (1, 2), (2, 0), (3, 4), (4, 5), (5, 6), (6, 3), (7, 8)];
        let edges: Vec<_> = pairs
            .iter()
            .map(|&(i, j)| RelativeRotation { i, j, rotation: gt[j] * gt[i].inverse(), weight: 1.0 })
            .collect();
        let res = average_rotations(10, &edges, &RotationAveragingOptions::default()).unwrap();
        assert_eq!(res.components.len(), 2);
        assert_eq!(res.components[0].nodes, vec![3, 4, 5, 6]);
        assert_eq!(res.components[1].nodes, vec![0, 1, 2]);
        assert_eq!(res.dropped_nodes, vec![7, 8, 9]);
        for c in &res.components {
            assert!(max_error(&gt, c) < 1e-9);
        }
        let bad = [RelativeRotation { i: 0, j: 11, rotation: UnitQuaternion::identity(), weight: 1.0 }];
        assert!(average_rotations(10, &bad, &RotationAveragingOptions::default()).is_err());
    }
}
