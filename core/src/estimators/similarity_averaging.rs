//! Similarity averaging with one scale per star (paper eq. 9, Cui et al., "Global
//! Structure-from-Motion by Similarity Averaging", ICCV 2015, with per-star instead of per-edge
//! scales):
//!
//! ```text
//!     min_{c,s}  Σ_l Σ_(i,j)∈S_l  o_ij · ρ( ‖ b_lj − s_l (c_j − c_i) ‖² ),   one s_l and one c fixed
//! ```
//!
//! where `b_lj` is the baseline from star `l`'s centre `i` to member `j` measured in star `l`
//! (star-local units) and rotated into the world frame with the global rotations (the caller
//! chooses how, [`super::motion_averaging::BaselineFrame`]). Star-local units are `s_l ×`
//! global units; the depth maps of star `l` become globally consistent when multiplied by
//! `1/s_l` (paper: `D̃ = D / s_l`).
//!
//! [`Formulation::Convex`] solves the supplementary's eq. 11 instead,
//! `Σ o ρ(‖ s̃_l b_lj − (c_j − c_i) ‖²)` with `s̃_l = 1/s_l` — linear in the unknowns, so
//! each re-weighted step is one weighted linear least-squares solve; it is scale-variant
//! (stars of small `s̃` count less), which eq. 9 avoids.
//!
//! # Normalisation, gauge, solver
//!
//! * Each star's baselines are divided by their median length before solving (undone in the
//!   output), so the robust loss scale is relative to the star's own baselines: Huber(0.05)
//!   means "5 % of a typical baseline". The reference applies Huber(0.01) in raw network units.
//! * Gauge per component: the star with the most edges (ties: lowest index) keeps `s = 1` in its
//!   original units (paper: `s_0 = 1`), and its centre image keeps the initial centre `0`.
//!   Global units are therefore that star's units.
//! * Initialisation ([`super::mst::similarity_initialization`]): unit star scales (every star's
//!   median baseline the same world length) and centres from the image tree, by default; the
//!   paper's star tree ([`StarScaleInit::Tree`]) on request. Why not the tree: it chains one
//!   measured scale ratio after another, and each ratio is biased (a member's position carries
//!   the backend's noise, its star's centre does not, and a noisier distance is longer on
//!   average), so its log-scale error grows with the distance from the gauge star. On the
//!   10,000-image street (`pi3-like`, seed 0) it walked to 10⁻⁵ of the gauge star's scale over
//!   3,000 stars; the solve cannot undo such a drift (it costs almost nothing locally), and the
//!   scale bound then split the corridor into 29 models. From unit scales it is one model on
//!   seeds 0, 1 and 2, with camera distances within 0.78–1.20× of the truth's (10th–90th
//!   percentile over random pairs; bench/synthetic/README.md). The unit start's error is local
//!   (how much the stars' extents differ), which the solve corrects. Comparing the two minima by
//!   their robust cost does not pick the right one: on seed 2 the drifted minimum is the lower.
//! * Solver: Levenberg–Marquardt with IRLS weights `o ρ'(‖r‖²)` (Triggs et al.'s first-order
//!   correction), steps accepted only when the robust cost decreases; the normal equations
//!   (3 unknowns per centre, 1 per star) are solved by [`super::sparse_spd`]. Scales are kept
//!   in `[1e-5, 1e5]` × the normalised unit (the reference's bounds).
//! * Outlier filter: edges whose residual exceeds `max_relative_residual` × the edge's own
//!   baseline length (normalised; 0.2 ≈ an 11° direction error) are removed, the remaining
//!   edges are split into components again (images and stars linked by edges), and each
//!   component with ≥ `min_component_size` images is solved again.
//! * Stitching (our addition): parts the filter cut apart differ by a scale and a shift (they
//!   share the rotations); the removed edges between two parts are point correspondences, and
//!   where ≥ 2 of them agree on one `(λ, t)` (within the filter's own threshold) the parts are
//!   aligned, joined and solved once more with those links ([`stitch_parts`]). On the
//!   10,000-image street (`pi3-like`, seed 2) the filter removed all six edges of a corridor
//!   stretch next to a failed star, splitting the model 5,238 / 4,762; stitched, it is one.
//!
//! Connectivity is necessary, not sufficient: a component joined only through edges whose star
//! scale nothing else fixes (a non-"parallel-rigid" graph) keeps a free relative scale; LM
//! damping then leaves that direction at its initial value.

use std::collections::BTreeMap;

use nalgebra::Vector3;

use super::graph::{PartGroups, UnionFind};
use super::mst::similarity_initialization;
pub use super::mst::StarScaleInit;
use super::sparse_spd::{SpdPattern, SpdSolver, SpdSolverOptions};
use super::EstimatorError;
use crate::optim::loss::{BuiltinLoss, LossKind};

/// One baseline of star `star`: centre `i`, member `j`, `baseline ≈ s_star (c_j − c_i)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScaledBaseline {
    pub star: usize,
    pub i: usize,
    pub j: usize,
    /// World-oriented baseline in star units.
    pub baseline: Vector3<f64>,
    /// `o_ij` (already multiplied by any triangulation-angle factor); ≤ 0 ignores the edge.
    pub weight: f64,
}

/// Which objective is solved.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Formulation {
    /// Paper eq. 9: `b − s (c_j − c_i)`.
    #[default]
    Scaled,
    /// Supplementary eq. 11: `s̃ b − (c_j − c_i)`, `s̃ = 1/s`.
    Convex,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimilarityAveragingOptions {
    /// ρ on the squared normalised residual. Default Huber(0.05).
    pub loss: BuiltinLoss,
    pub formulation: Formulation,
    /// Where the first solve's star scales come from (default [`StarScaleInit::Unit`]).
    pub initialization: StarScaleInit,
    /// Divide each star's baselines by their median length first (default true).
    pub normalize_stars: bool,
    /// Most LM iterations per solve. Default 100.
    pub max_iterations: usize,
    /// Stop when the relative decrease of the robust cost is below this. Default 1e-14.
    pub function_tolerance: f64,
    /// Outlier threshold on `‖r‖ / ‖b‖` (normalised); non-finite or ≤ 0 disables. Default 0.2.
    pub max_relative_residual: f64,
    /// Components with fewer images are dropped (and reported). Default 3.
    pub min_component_size: usize,
    pub solver: SpdSolverOptions,
}

impl Default for SimilarityAveragingOptions {
    fn default() -> Self {
        Self {
            loss: BuiltinLoss { kind: LossKind::Huber, scale: 0.05 },
            formulation: Formulation::Scaled,
            initialization: StarScaleInit::Unit,
            normalize_stars: true,
            max_iterations: 100,
            function_tolerance: 1e-10,
            max_relative_residual: 0.2,
            min_component_size: 3,
            solver: SpdSolverOptions::default(),
        }
    }
}

/// Centres and star scales of one component, in the units of its gauge star.
#[derive(Debug, Clone, PartialEq)]
pub struct SimilarityComponent {
    /// Node indices, ascending, with their centres.
    pub nodes: Vec<usize>,
    pub centers: Vec<Vector3<f64>>,
    /// Stars with at least one inlier edge in the component, ascending, with their `s_l`.
    pub stars: Vec<usize>,
    pub scales: Vec<f64>,
    /// The star whose scale is fixed to 1.
    pub gauge_star: usize,
}

#[derive(Debug, Clone, PartialEq)]
pub struct SimilarityAveragingResult {
    pub components: Vec<SimilarityComponent>,
    /// Per input baseline: inlier of a kept component.
    pub inlier: Vec<bool>,
    /// Per input baseline: final `‖r‖ / ‖b‖` (NaN outside kept components).
    pub relative_residual: Vec<f64>,
    /// Nodes that appear in some baseline with weight > 0 but in no kept component.
    pub dropped_nodes: Vec<usize>,
    pub iterations: usize,
}

#[derive(Debug, Clone, Copy)]
struct Edge {
    l: usize,
    i: usize,
    j: usize,
    b: Vector3<f64>,
    o: f64,
    input: usize,
}

/// Averages centres and star scales (see the module docs). `num_nodes` images, `num_stars` stars.
pub fn average_similarities(
    num_nodes: usize,
    num_stars: usize,
    baselines: &[ScaledBaseline],
    options: &SimilarityAveragingOptions,
) -> Result<SimilarityAveragingResult, EstimatorError> {
    for (k, b) in baselines.iter().enumerate() {
        if b.i >= num_nodes || b.j >= num_nodes || b.star >= num_stars {
            return Err(EstimatorError::InvalidInput(format!(
                "baseline {k}: star {} / nodes {}→{} outside 0..{num_stars} / 0..{num_nodes}",
                b.star, b.i, b.j
            )));
        }
        if !b.baseline.iter().all(|v| v.is_finite()) || !b.weight.is_finite() || b.weight < 0.0 {
            return Err(EstimatorError::InvalidInput(format!("baseline {k}: non-finite baseline or weight")));
        }
    }
    // Normalisation by the median baseline length per star.
    let mut norm = vec![1.0; num_stars];
    if options.normalize_stars {
        let mut lens: Vec<Vec<f64>> = vec![Vec::new(); num_stars];
        for b in baselines.iter().filter(|b| b.weight > 0.0) {
            lens[b.star].push(b.baseline.norm());
        }
        for (l, v) in lens.iter_mut().enumerate() {
            v.retain(|x| *x > 0.0);
            if !v.is_empty() {
                v.sort_by(|a, b| a.total_cmp(b));
                norm[l] = v[(v.len() - 1) / 2];
            }
        }
    }
    let edges: Vec<Edge> = baselines
        .iter()
        .enumerate()
        .filter(|(_, b)| b.weight > 0.0 && b.i != b.j && b.baseline.norm() > 0.0)
        .map(|(k, b)| Edge { l: b.star, i: b.i, j: b.j, b: b.baseline / norm[b.star], o: b.weight, input: k })
        .collect();

    let mut result = SimilarityAveragingResult {
        components: Vec::new(),
        inlier: vec![false; baselines.len()],
        relative_residual: vec![f64::NAN; baselines.len()],
        dropped_nodes: Vec::new(),
        iterations: 0,
    };
    let min_size = options.min_component_size.max(1);
    let thr = options.max_relative_residual;
    let filter = thr.is_finite() && thr > 0.0;
    let mut dropped = Vec::new();
    let output = |edges: &[Edge], sol: &Solution, result: &mut SimilarityAveragingResult| {
        for e in edges {
            result.inlier[e.input] = true;
            result.relative_residual[e.input] = sol.relative_residual(e, options.formulation);
        }
        result.components.push(sol.to_component(&nodes_of(edges), edges, &norm));
    };
    for comp_edges in split(num_nodes, num_stars, &edges) {
        let nodes = nodes_of(&comp_edges);
        if nodes.len() < min_size {
            dropped.extend(nodes);
            continue;
        }
        let (sol, iters, _) =
            solve_component(num_nodes, num_stars, &comp_edges, Start::Init(options.initialization), options)?;
        result.iterations += iters;
        let (keep, removed): (Vec<Edge>, Vec<Edge>) =
            comp_edges.iter().partition(|e| !filter || sol.relative_residual(e, options.formulation) <= thr);
        if removed.is_empty() {
            output(&comp_edges, &sol, &mut result);
            continue;
        }
        // Nodes that lost all their edges.
        let kept_nodes = nodes_of(&keep);
        dropped.extend(nodes.iter().copied().filter(|v| kept_nodes.binary_search(v).is_err()));
        // Re-solve the survivors per part, warm-started from this solution, in one dense
        // solution (parts share no node and no star).
        let mut parts: Vec<Vec<Edge>> = Vec::new();
        let mut joint = Solution { c: sol.c.clone(), sigma: sol.sigma.clone(), ..sol };
        for part in split(num_nodes, num_stars, &keep) {
            let part_nodes = nodes_of(&part);
            if part_nodes.len() < min_size {
                dropped.extend(part_nodes);
                continue;
            }
            let (psol, iters, _) = solve_component(num_nodes, num_stars, &part, Start::Warm(&sol), options)?;
            result.iterations += iters;
            for &v in &part_nodes {
                joint.c[v] = psol.c[v];
            }
            for e in &part {
                joint.sigma[e.l] = psol.sigma[e.l];
            }
            parts.push(part);
        }
        if parts.len() == 1 {
            output(&parts[0], &joint, &mut result);
            continue;
        }
        // Parts the filter cut apart are stitched back where the removed edges between them
        // agree on an alignment; each stitched group is solved once more, without the filter.
        for (group, links) in stitch_parts(num_nodes, &parts, &removed, &mut joint, thr, options.formulation) {
            let mut group_edges: Vec<Edge> = group.iter().flat_map(|&p| parts[p].iter().copied()).collect();
            if group.len() == 1 {
                output(&group_edges, &joint, &mut result);
                continue;
            }
            group_edges.extend(links);
            let (gsol, iters, _) = solve_component(num_nodes, num_stars, &group_edges, Start::Warm(&joint), options)?;
            result.iterations += iters;
            output(&group_edges, &gsol, &mut result);
        }
    }
    dropped.sort_unstable();
    dropped.dedup();
    result.dropped_nodes = dropped;
    result.components.sort_by(|a, b| b.nodes.len().cmp(&a.nodes.len()).then(a.nodes[0].cmp(&b.nodes[0])));
    Ok(result)
}

/// Stitches the parts that the outlier filter cut apart (the second half of the filter step in
/// the module docs). Parts share the rotations, so two parts differ by a scale and a shift:
/// `c^x = λ c^y + t`. A removed edge of star `l` (centre `i`, member `j`) between them is a
/// point correspondence: `j` measured from `i` in the part of `i` (and of `l`),
/// `c_i + b / s_l` (Scaled; `c_i + s̃_l b` Convex), against `c_j` in the part of `j`. Each pair
/// of correspondences gives `(λ > 0, t)`; an edge agrees when its position error is at most
/// `thr` × its baseline length (the filter's own test). The pair of groups whose best
/// hypothesis has the most agreeing edges (≥ 2) is merged first (`c ← λ c + t`, `s ← s / λ`
/// on the moved group), repeated until no pair has a consensus. Returns the groups of part
/// indices with the agreeing edges that linked them.
fn stitch_parts(
    num_nodes: usize,
    parts: &[Vec<Edge>],
    removed: &[Edge],
    joint: &mut Solution,
    thr: f64,
    f: Formulation,
) -> Vec<(Vec<usize>, Vec<Edge>)> {
    let mut group_of = vec![usize::MAX; num_nodes];
    for (p, part) in parts.iter().enumerate() {
        for e in part {
            group_of[e.i] = p;
            group_of[e.j] = p;
        }
    }
    let mut star_group: Vec<(usize, usize)> = Vec::new(); // (star, group) of every part star
    for (p, part) in parts.iter().enumerate() {
        star_group.extend(part.iter().map(|e| (e.l, p)));
    }
    star_group.sort_unstable();
    star_group.dedup();
    let mut groups = PartGroups::new(parts.len());
    loop {
        // (x, y) with x < y → correspondences (edge, P in x's frame, Q in y's frame, baseline length
        // in its centre's frame, centre in x).
        let mut corr: BTreeMap<(usize, usize), Vec<(Edge, Vector3<f64>, Vector3<f64>, f64, bool)>> = BTreeMap::new();
        for e in removed {
            let (gi, gj) = (group_of[e.i], group_of[e.j]);
            if gi == usize::MAX || gj == usize::MAX || gi == gj {
                continue;
            }
            // A removed star with no part edge left has no scale of its own.
            if star_group.binary_search(&(e.l, gi)).is_err() {
                continue;
            }
            let step = match f {
                Formulation::Scaled => e.b / joint.sigma[e.l],
                Formulation::Convex => e.b * joint.sigma[e.l],
            };
            let predicted = joint.c[e.i] + step;
            if gi < gj {
                corr.entry((gi, gj)).or_default().push((*e, predicted, joint.c[e.j], step.norm(), true));
            } else {
                corr.entry((gj, gi)).or_default().push((*e, joint.c[e.j], predicted, step.norm(), false));
            }
        }
        let mut best: Option<(Vec<Edge>, (usize, usize), f64, Vector3<f64>)> = None;
        for (&key, cs) in &corr {
            for a in 0..cs.len() {
                for b in a + 1..cs.len() {
                    let dq = cs[a].2 - cs[b].2;
                    if dq.norm_squared() <= 0.0 {
                        continue;
                    }
                    let lambda = (cs[a].1 - cs[b].1).dot(&dq) / dq.norm_squared();
                    if !(lambda > 0.0 && lambda.is_finite()) {
                        continue;
                    }
                    let t = (cs[a].1 + cs[b].1 - (cs[a].2 + cs[b].2) * lambda) * 0.5;
                    let support: Vec<Edge> = cs
                        .iter()
                        .filter(|(_, p, q, len, in_x)| {
                            let len_x = if *in_x { *len } else { lambda * len };
                            (p - (q * lambda + t)).norm() <= thr * len_x
                        })
                        .map(|c| c.0)
                        .collect();
                    if support.len() >= 2 && best.as_ref().is_none_or(|(s, ..)| support.len() > s.len()) {
                        best = Some((support, key, lambda, t));
                    }
                }
            }
        }
        let Some((links, (x, y), lambda, t)) = best else { break };
        for v in 0..num_nodes {
            if group_of[v] == y {
                joint.c[v] = joint.c[v] * lambda + t;
                group_of[v] = x;
            }
        }
        for sg in star_group.iter_mut() {
            if sg.1 == y {
                joint.sigma[sg.0] = match f {
                    Formulation::Scaled => joint.sigma[sg.0] / lambda,
                    Formulation::Convex => joint.sigma[sg.0] * lambda,
                };
                sg.1 = x;
            }
        }
        star_group.sort_unstable();
        groups.merge(x, y, links);
    }
    groups.into_groups()
}

fn nodes_of(edges: &[Edge]) -> Vec<usize> {
    let mut v: Vec<usize> = edges.iter().flat_map(|e| [e.i, e.j]).collect();
    v.sort_unstable();
    v.dedup();
    v
}

/// Splits edges into components of the graph on images ∪ stars (an edge joins `i`, `j` and star `l`).
fn split(num_nodes: usize, num_stars: usize, edges: &[Edge]) -> Vec<Vec<Edge>> {
    let mut uf = UnionFind::new(num_nodes + num_stars);
    for e in edges {
        uf.union(e.i, e.j);
        uf.union(e.i, num_nodes + e.l);
    }
    let mut groups: std::collections::BTreeMap<usize, Vec<Edge>> = std::collections::BTreeMap::new();
    for e in edges {
        groups.entry(uf.find(e.i)).or_default().push(*e);
    }
    groups.into_values().collect()
}

/// The current estimate of one component (normalised units, dense over all nodes/stars).
struct Solution {
    c: Vec<Vector3<f64>>,
    /// `s` (Scaled) or `s̃ = 1/s` (Convex), normalised.
    sigma: Vec<f64>,
    gauge_star: usize,
    formulation: Formulation,
}

impl Solution {
    fn residual(&self, e: &Edge, f: Formulation) -> Vector3<f64> {
        let dc = self.c[e.j] - self.c[e.i];
        match f {
            Formulation::Scaled => e.b - dc * self.sigma[e.l],
            Formulation::Convex => e.b * self.sigma[e.l] - dc,
        }
    }

    /// `‖r‖ / ‖b‖` in eq. 9's units (the convex residual is multiplied by `s = 1/s̃`).
    fn relative_residual(&self, e: &Edge, f: Formulation) -> f64 {
        let r = self.residual(e, f).norm();
        let r = match f {
            Formulation::Scaled => r,
            Formulation::Convex => r / self.sigma[e.l].abs().max(1e-300),
        };
        r / e.b.norm()
    }

    fn scale(&self, l: usize, f: Formulation) -> f64 {
        match f {
            Formulation::Scaled => self.sigma[l],
            Formulation::Convex => 1.0 / self.sigma[l],
        }
    }

    /// Component output in the gauge star's original units.
    fn to_component(&self, nodes: &[usize], edges: &[Edge], norm: &[f64]) -> SimilarityComponent {
        let f = self.formulation;
        let mut stars: Vec<usize> = edges.iter().map(|e| e.l).collect();
        stars.sort_unstable();
        stars.dedup();
        // Original-unit scale of star l: ν_l s_l; world rescaled so the gauge star's is 1.
        let g = self.gauge_star;
        let lambda = norm[g] * self.scale(g, f);
        SimilarityComponent {
            nodes: nodes.to_vec(),
            centers: nodes.iter().map(|&v| self.c[v] * lambda).collect(),
            scales: stars.iter().map(|&l| norm[l] * self.scale(l, f) / lambda).collect(),
            stars,
            gauge_star: g,
        }
    }
}

const SCALE_MIN: f64 = 1e-5;
const SCALE_MAX: f64 = 1e5;

fn robust_cost(sol: &Solution, edges: &[Edge], options: &SimilarityAveragingOptions) -> f64 {
    edges.iter().map(|e| e.o * options.loss.rho(sol.residual(e, options.formulation).norm_squared())[0]).sum()
}

/// Where an LM solve starts.
enum Start<'a> {
    Warm(&'a Solution),
    Init(StarScaleInit),
}

/// LM–IRLS on one connected component. Returns the solution, the iterations run and its robust
/// cost.
fn solve_component(
    num_nodes: usize,
    num_stars: usize,
    edges: &[Edge],
    start: Start<'_>,
    options: &SimilarityAveragingOptions,
) -> Result<(Solution, usize, f64), EstimatorError> {
    let f = options.formulation;
    // Gauge star: most edges, ties lowest index.
    let mut count = vec![0usize; num_stars];
    for e in edges {
        count[e.l] += 1;
    }
    let gauge = (0..num_stars).max_by(|&a, &b| count[a].cmp(&count[b]).then(b.cmp(&a))).unwrap_or(0);
    let root = edges.iter().find(|e| e.l == gauge).map(|e| e.i).unwrap_or(edges[0].i);

    let mut sol = match start {
        Start::Warm(w) => Solution { c: w.c.clone(), sigma: w.sigma.clone(), gauge_star: gauge, formulation: f },
        Start::Init(scales_from) => {
            let init_baselines: Vec<ScaledBaseline> = edges
                .iter()
                .map(|e| ScaledBaseline { star: e.l, i: e.i, j: e.j, baseline: e.b, weight: e.o })
                .collect();
            let init = similarity_initialization(num_nodes, num_stars, &init_baselines, gauge, scales_from);
            let sigma: Vec<f64> = match f {
                Formulation::Scaled => init.scales.clone(),
                Formulation::Convex => init.scales.iter().map(|s| 1.0 / s).collect(),
            };
            let mut sol = Solution { c: init.centers, sigma, gauge_star: gauge, formulation: f };
            let shift = sol.c[root];
            for c in sol.c.iter_mut() {
                *c -= shift;
            }
            sol
        }
    };

    // Variables: 3 per node except the root, 1 per star except the gauge star.
    let mut cvar = vec![usize::MAX; num_nodes];
    let mut svar = vec![usize::MAX; num_stars];
    let mut n = 0;
    for v in nodes_of(edges) {
        if v != root {
            cvar[v] = n;
            n += 3;
        }
    }
    let mut stars: Vec<usize> = edges.iter().map(|e| e.l).collect();
    stars.sort_unstable();
    stars.dedup();
    for &l in &stars {
        if l != gauge {
            svar[l] = n;
            n += 1;
        }
    }
    let mut entries = Vec::with_capacity(edges.len() * 9);
    for e in edges {
        let (ci, cj, s) = (cvar[e.i], cvar[e.j], svar[e.l]);
        for a in 0..3 {
            if ci != usize::MAX && cj != usize::MAX {
                entries.push((ci + a, cj + a));
            }
            if s != usize::MAX {
                if ci != usize::MAX {
                    entries.push((ci + a, s));
                }
                if cj != usize::MAX {
                    entries.push((cj + a, s));
                }
            }
        }
    }
    let pattern = SpdPattern::new(n, entries);
    let mut solver = SpdSolver::new(pattern, options.solver)?;
    let pat = solver.pattern().clone();
    let mut hess = vec![0.0; pat.nnz()];
    let mut grad = vec![0.0; n];
    let mut damped = vec![0.0; pat.nnz()];
    let mut step = vec![0.0; n];

    let mut cost = robust_cost(&sol, edges, options);
    let mut lambda = 1e-6;
    let mut iters = 0;
    for _ in 0..options.max_iterations {
        iters += 1;
        hess.iter_mut().for_each(|v| *v = 0.0);
        grad.iter_mut().for_each(|v| *v = 0.0);
        for e in edges {
            let r = sol.residual(e, f);
            let w = e.o * options.loss.rho(r.norm_squared())[1];
            if w <= 0.0 {
                continue;
            }
            // r = κ (c_i − c_j) + g σ + const, with (κ, g) per formulation.
            let dc = sol.c[e.j] - sol.c[e.i];
            let (kappa, g) = match f {
                Formulation::Scaled => (sol.sigma[e.l], -dc),
                Formulation::Convex => (1.0, e.b),
            };
            let (ci, cj, s) = (cvar[e.i], cvar[e.j], svar[e.l]);
            let k2 = w * kappa * kappa;
            for a in 0..3 {
                if ci != usize::MAX {
                    hess[pat.diag_slot(ci + a)] += k2;
                    grad[ci + a] += w * kappa * r[a];
                }
                if cj != usize::MAX {
                    hess[pat.diag_slot(cj + a)] += k2;
                    grad[cj + a] -= w * kappa * r[a];
                }
                if ci != usize::MAX && cj != usize::MAX {
                    if let Some(k) = pat.slot(ci + a, cj + a) {
                        hess[k] -= k2;
                    }
                }
                if s != usize::MAX {
                    if ci != usize::MAX {
                        if let Some(k) = pat.slot(ci + a, s) {
                            hess[k] += w * kappa * g[a];
                        }
                    }
                    if cj != usize::MAX {
                        if let Some(k) = pat.slot(cj + a, s) {
                            hess[k] -= w * kappa * g[a];
                        }
                    }
                }
            }
            if s != usize::MAX {
                hess[pat.diag_slot(s)] += w * g.norm_squared();
                grad[s] += w * g.dot(&r);
            }
        }
        // LM: (H + λ diag(H)) δ = −g, retried with larger λ until the robust cost decreases.
        let mut accepted = false;
        let mut new_cost = cost;
        while lambda < 1e12 {
            damped.copy_from_slice(&hess);
            for v in 0..n {
                let d = pat.diag_slot(v);
                damped[d] = hess[d] * (1.0 + lambda) + 1e-12;
            }
            solver.factorize(&damped)?;
            tracing::trace!("similarity LM: factorize n={n} factor={} lambda={lambda:e}", solver.factor_entries());
            step.iter_mut().zip(&grad).for_each(|(s, g)| *s = -g);
            solver.solve_in_place(&mut step, 1)?;
            let mut cand = Solution { c: sol.c.clone(), sigma: sol.sigma.clone(), gauge_star: gauge, formulation: f };
            for (v, &k) in cvar.iter().enumerate() {
                if k != usize::MAX {
                    cand.c[v] += Vector3::new(step[k], step[k + 1], step[k + 2]);
                }
            }
            for &l in &stars {
                if svar[l] != usize::MAX {
                    let s = cand.sigma[l] + step[svar[l]];
                    let (lo, hi) = match f {
                        Formulation::Scaled => (SCALE_MIN, SCALE_MAX),
                        Formulation::Convex => (1.0 / SCALE_MAX, 1.0 / SCALE_MIN),
                    };
                    cand.sigma[l] = s.clamp(lo, hi);
                }
            }
            new_cost = robust_cost(&cand, edges, options);
            if new_cost.is_finite() && new_cost <= cost {
                sol = cand;
                accepted = true;
                lambda = (lambda / 10.0).max(1e-12);
                break;
            }
            lambda *= 10.0;
        }
        if !accepted {
            break;
        }
        let decrease = cost - new_cost;
        cost = new_cost;
        if decrease <= options.function_tolerance * cost.max(1e-300) || cost < 1e-28 {
            break;
        }
    }
    Ok((sol, iters, cost))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    type Stars = Vec<(usize, Vec<usize>)>;

    /// Images on a noisy grid; star l centred at image l with its 6 nearest neighbours.
    fn scene(n: usize, rng: &mut ChaCha8Rng) -> (Vec<Vector3<f64>>, Stars) {
        let side = (n as f64).sqrt().ceil() as usize;
        let c: Vec<Vector3<f64>> = (0..n)
            .map(|k| {
                Vector3::new(
                    (k % side) as f64 + 0.2 * rng.random::<f64>(),
                    (k / side) as f64 + 0.2 * rng.random::<f64>(),
                    0.3 * rng.random::<f64>(),
                )
            })
            .collect();
        let stars = (0..n)
            .map(|i| {
                let mut d: Vec<(f64, usize)> = (0..n).filter(|&j| j != i).map(|j| ((c[j] - c[i]).norm(), j)).collect();
                d.sort_by(|a, b| a.0.total_cmp(&b.0));
                (i, d.iter().take(6).map(|x| x.1).collect())
            })
            .collect();
        (c, stars)
    }

    fn baselines(c: &[Vector3<f64>], stars: &[(usize, Vec<usize>)], s: &[f64]) -> Vec<ScaledBaseline> {
        let mut out = Vec::new();
        for (l, (i, members)) in stars.iter().enumerate() {
            for &j in members {
                out.push(ScaledBaseline { star: l, i: *i, j, baseline: (c[j] - c[*i]) * s[l], weight: 1.0 });
            }
        }
        out
    }

    /// Max centre error after aligning by the gauge (translation of the first node, scale from the gauge star).
    fn check(c: &[Vector3<f64>], s: &[f64], comp: &SimilarityComponent) -> (f64, f64) {
        let g = comp.gauge_star;
        let k0 = comp.nodes[0];
        let mut cerr: f64 = 0.0;
        for (k, &v) in comp.nodes.iter().enumerate() {
            let want = (c[v] - c[k0]) * s[g];
            cerr = cerr.max((comp.centers[k] - comp.centers[0] - want).norm());
        }
        let mut serr: f64 = 0.0;
        for (k, &l) in comp.stars.iter().enumerate() {
            serr = serr.max((comp.scales[k] - s[l] / s[g]).abs() / (s[l] / s[g]));
        }
        (cerr, serr)
    }

    #[test]
    fn parts_cut_apart_are_stitched_by_scale_and_shift() {
        // Nodes 0..8, stars centred at 0..8 with true scale 2. Part A (nodes 0–3) is solved in
        // the true frame, part B (4–7) in c_B = (c − t0) / λ0 with its star scales 2 λ0. Three
        // removed edges between them are exact, one is wrong.
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let c: Vec<Vector3<f64>> =
            (0..8).map(|k| Vector3::new(k as f64, rng.random::<f64>(), 0.3 * rng.random::<f64>())).collect();
        let (lambda0, t0) = (3.0, Vector3::new(5.0, -2.0, 1.0));
        let edge = |l: usize, j: usize, input: usize| Edge { l, i: l, j, b: (c[j] - c[l]) * 2.0, o: 1.0, input };
        let mut joint = Solution {
            c: (0..8).map(|v| if v < 4 { c[v] } else { (c[v] - t0) / lambda0 }).collect(),
            sigma: (0..8).map(|l| if l < 4 { 2.0 } else { 2.0 * lambda0 }).collect(),
            gauge_star: 0,
            formulation: Formulation::Scaled,
        };
        let parts = vec![
            vec![edge(0, 1, 0), edge(1, 2, 1), edge(2, 3, 2), edge(3, 0, 3)],
            vec![edge(4, 5, 4), edge(5, 6, 5), edge(6, 7, 6), edge(7, 4, 7)],
        ];
        let mut wrong = edge(0, 7, 11);
        wrong.b = Vector3::new(-3.0, 4.0, 2.0);
        let removed = [edge(2, 5, 8), edge(3, 6, 9), edge(4, 1, 10), wrong];
        let groups = stitch_parts(8, &parts, &removed, &mut joint, 0.2, Formulation::Scaled);
        assert_eq!(groups.len(), 1);
        assert_eq!(groups[0].0, vec![0, 1]);
        let mut linked: Vec<usize> = groups[0].1.iter().map(|e| e.input).collect();
        linked.sort_unstable();
        assert_eq!(linked, vec![8, 9, 10], "the wrong edge is not a link");
        for v in 0..8 {
            assert!((joint.c[v] - c[v]).norm() < 1e-9, "centre {v}");
            assert!((joint.sigma[v] - 2.0).abs() < 1e-9, "scale {v}");
        }
        // A single removed edge fixes no scale: no stitch.
        let mut joint2 = Solution {
            c: (0..8).map(|v| if v < 4 { c[v] } else { (c[v] - t0) / lambda0 }).collect(),
            sigma: (0..8).map(|l| if l < 4 { 2.0 } else { 2.0 * lambda0 }).collect(),
            gauge_star: 0,
            formulation: Formulation::Scaled,
        };
        assert_eq!(stitch_parts(8, &parts, &[edge(2, 5, 8)], &mut joint2, 0.2, Formulation::Scaled).len(), 2);
    }

    #[test]
    fn noise_free_is_exact_for_both_formulations() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let (c, stars) = scene(49, &mut rng);
        let s: Vec<f64> = (0..49).map(|_| 10f64.powf(rng.random::<f64>() * 2.0 - 1.0)).collect();
        let b = baselines(&c, &stars, &s);
        for (formulation, max_factor_entries) in
            [(Formulation::Scaled, usize::MAX), (Formulation::Convex, usize::MAX), (Formulation::Scaled, 0)]
        {
            let mut opts = SimilarityAveragingOptions { formulation, ..Default::default() };
            opts.solver.max_factor_entries = max_factor_entries;
            let res = average_similarities(49, 49, &b, &opts).unwrap();
            assert_eq!(res.components.len(), 1);
            let (ce, se) = check(&c, &s, &res.components[0]);
            assert!(ce < 1e-8 && se < 1e-8, "{formulation:?}: centre {ce}, scale {se}");
            assert!(res.inlier.iter().all(|&x| x));
        }
    }

    #[test]
    fn outlier_edges_are_removed() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let (c, stars) = scene(64, &mut rng);
        let s: Vec<f64> = (0..64).map(|_| 10f64.powf(rng.random::<f64>() * 2.0 - 1.0)).collect();
        let mut b = baselines(&c, &stars, &s);
        let mut bad = Vec::new();
        for k in (5..b.len()).step_by(17) {
            let len = b[k].baseline.norm();
            b[k].baseline =
                Vector3::new(rng.random::<f64>() - 0.5, rng.random::<f64>() - 0.5, rng.random::<f64>() - 0.5)
                    .normalize()
                    * len;
            bad.push(k);
        }
        let res = average_similarities(64, 64, &b, &SimilarityAveragingOptions::default()).unwrap();
        assert_eq!(res.components.len(), 1);
        let (ce, se) = check(&c, &s, &res.components[0]);
        let scale = s[res.components[0].gauge_star];
        assert!(ce / scale < 1e-6 && se < 1e-6, "centre {ce}, scale {se}");
        for k in bad {
            assert!(!res.inlier[k] || res.relative_residual[k] < 0.2, "outlier {k} kept");
        }
    }

    #[test]
    fn disconnected_parts_are_separate_components() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let (c, stars) = scene(16, &mut rng);
        let s = vec![1.0; 16];
        let mut b = baselines(&c, &stars, &s);
        // A second copy, shifted node and star indices.
        let second: Vec<ScaledBaseline> =
            b.iter().map(|x| ScaledBaseline { star: x.star + 16, i: x.i + 16, j: x.j + 16, ..*x }).collect();
        b.extend(second);
        b.push(ScaledBaseline { star: 32, i: 40, j: 41, baseline: Vector3::x(), weight: 1.0 });
        let res = average_similarities(42, 33, &b, &SimilarityAveragingOptions::default()).unwrap();
        assert_eq!(res.components.len(), 2);
        assert_eq!(res.dropped_nodes, vec![40, 41]);
        assert!(res.components.iter().all(|c| c.nodes.len() == 16));
    }

    /// Spread of estimated / true camera distance (10th and 90th percentile over its median) on
    /// random pairs of `comp`.
    fn distance_spread(c: &[Vector3<f64>], comp: &SimilarityComponent, rng: &mut ChaCha8Rng) -> (f64, f64) {
        let n = comp.nodes.len();
        let mut r: Vec<f64> = (0..20_000)
            .filter_map(|_| {
                let (a, b) = (rng.random_range(0..n), rng.random_range(0..n));
                let d = (c[comp.nodes[a]] - c[comp.nodes[b]]).norm();
                (a != b && d > 0.0).then(|| (comp.centers[a] - comp.centers[b]).norm() / d)
            })
            .collect();
        r.sort_by(|a, b| a.total_cmp(b));
        let q = |f: f64| r[((r.len() - 1) as f64 * f) as usize];
        (q(0.1) / q(0.5), q(0.9) / q(0.5))
    }

    #[test]
    fn a_long_corridor_keeps_its_scale_from_unit_star_scales() {
        // 2,000 cameras 1 m apart along a wiggling corridor; star k holds k − 2 … k + 6 (a camera
        // sees more of the ones ahead), with the pi3-like backend's member noise (direction 1.5°,
        // length × (1 + 5 % N)) and a random scale per star. The star tree's ratios are biased by
        // the member noise and walk off along the corridor; unit scales do not.
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let n: usize = 2000;
        let c: Vec<Vector3<f64>> =
            (0..n).map(|k| Vector3::new(k as f64, 3.0 * (k as f64 / 150.0).sin(), 0.1 * rng.random::<f64>())).collect();
        let noise = crate::estimators::star_simulation::PoseNoise {
            direction_noise_deg: 1.5,
            baseline_noise_rel: 0.05,
            ..Default::default()
        };
        let mut baselines = Vec::new();
        for i in 0..n {
            let s = (0.5 + rng.random::<f64>()) * 3.0;
            for j in i.saturating_sub(2)..(i + 7).min(n) {
                if j == i {
                    continue;
                }
                let (_, p) = crate::estimators::star_simulation::perturb_member_pose(
                    &mut rng,
                    nalgebra::UnitQuaternion::identity(),
                    c[j] - c[i],
                    &noise,
                );
                let weight = if j > i { 1.0 } else { 0.5 };
                baselines.push(ScaledBaseline { star: i, i, j, baseline: p * s, weight });
            }
        }
        let solve = |init: StarScaleInit, rng: &mut ChaCha8Rng| {
            let options = SimilarityAveragingOptions { initialization: init, ..Default::default() };
            let res = average_similarities(n, n, &baselines, &options).unwrap();
            (res.components.len(), res.components[0].nodes.len(), distance_spread(&c, &res.components[0], rng))
        };
        let (parts, size, (lo, hi)) = solve(StarScaleInit::Unit, &mut rng);
        assert_eq!((parts, size), (1, n));
        // Measured: 0.88–1.24 (the random walk that the per-star noise leaves).
        assert!(lo > 0.75 && hi < 1.33, "unit scales: distances {lo:.3}–{hi:.3} × the truth's");
        // Measured: 0.003–52.
        let (_, _, (lo, hi)) = solve(StarScaleInit::Tree, &mut rng);
        assert!(lo < 0.1 || hi > 10.0, "the star tree was expected to drift here: {lo:.3}–{hi:.3}");
    }
}
