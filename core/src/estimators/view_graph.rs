//! View graph initialisation by dynamic thresholding (paper §3.1) and the star collection
//! built on it (paper §3.2; design notes, reference-notes.md §5–§6).
//!
//! Pure functions over image ids and scored pairs; nothing here reads images or features.
//!
//! # Dynamic thresholding ([`dynamic_threshold`])
//!
//! With the pair scores `α_ij ∈ [0, 1]` (Doppelgangers++ or another [`PairScorer`]):
//!
//! 1. `E = {(i, j) : α_ij > δ_0}` (strict; `δ_0 = 0.8`), components of `G(V = all images, E)`.
//! 2. While `G` has more than one component: `δ_k = δ_0 − k · step` (`k = 1, 2, …`,
//!    `step = 0.1`, rounded to 1e-9 so the rounds are exactly 0.7, 0.6, …, 0.2, never
//!    0.1000000000000001); stop before a round whose `δ_k` is below the floor (0.2); add
//!    **every** pair with `α_ij > δ_k` whose endpoints lie in different components *as they
//!    were before this round* (`CC(i) ≠ CC(j)`, paper Eq. 2), then recompute the components.
//!
//! The reference code runs one more round at δ ≈ 0.1 because of floating-point accumulation
//! (reference-notes.md §5); the paper, followed here, stops at 0.2. The reference then keeps
//! only the largest component (and mis-indexes the images of the others); here **all**
//! components are returned, largest first, and the caller decides (it reconstructs every
//! component with ≥ 3 images and lists the others) — nothing is dropped silently.
//!
//! # Stars ([`build_stars`])
//!
//! Each image `i` with at least one neighbour is the centre of the star `[i] + N_i`. If `i` has
//! more than `max_neighbors` (25) neighbours, only `i`'s own set is pruned (other sets are
//! untouched, so stars are asymmetric):
//!
//! * **unordered data** (no sequential edges given): the `max_neighbors` neighbours with the
//!   highest score (ties: smaller id), as in the paper ("keep the 25 frames with the highest DG
//!   scores");
//! * **sequential data** (any sequential edge given): the neighbours joined to `i` by a
//!   sequential edge, in ascending id, are thinned to `max_seq = min(max_sequential,
//!   max_neighbors − min_non_sequential)` (= min(20, 25 − 5) = 20) if there are more: the first,
//!   the last, and the middle entries at positions `unique(round(linspace(0, L − 1, max_seq −
//!   2)))` of the `L` entries between them (numpy's round-half-to-even); then the top
//!   `max(max_neighbors − |kept sequential|, min_non_sequential)` other neighbours by score.
//!
//! **Connectivity repair**: if the graph of kept star edges (`(i, j)` for `j` kept by `i`) has
//! more components than the view graph, the pruned edges are visited by descending score (ties:
//! smaller pair) and each one that joins two components of the kept graph is added to both
//! endpoints' sets, until the kept graph has the view graph's components. A repaired star may
//! therefore exceed `max_neighbors`.
//!
//! Neighbours are listed in **ascending id** after selection (the reference lists them in
//! Python set order, reference-notes.md §6), and stars are returned **ordered by centre id**
//! (the reference sorts them by size; the order carries no meaning downstream).
//!
//! [`PairScorer`]: crate::pipeline::stages::PairScorer

use std::collections::{BTreeMap, BTreeSet};

use super::graph::UnionFind;
use crate::pipeline::stages::{ImagePair, Star};
use crate::scene::ImageId;

/// A candidate pair with its score (paper §3.1: `α_ij`, in [0, 1] for Doppelgangers++).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScoredPair {
    pub pair: ImagePair,
    pub score: f64,
}

impl ScoredPair {
    pub fn new(a: ImageId, b: ImageId, score: f64) -> Self {
        Self { pair: ImagePair::new(a, b), score }
    }
}

/// Why the view graph or the stars could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ViewGraphError {
    #[error("threshold step {0} must be a finite number > 0")]
    InvalidStep(f64),
    #[error("{name} = {value} is not a finite number")]
    NonFiniteOption { name: &'static str, value: f64 },
    #[error("threshold floor {floor} is above the initial threshold {initial}")]
    FloorAboveInitial { floor: f64, initial: f64 },
    #[error("max_neighbors must be at least 1")]
    ZeroMaxNeighbors,
    #[error("pair ({}, {}) has a non-finite score {score}", .pair.first, .pair.second)]
    NonFiniteScore { pair: ImagePair, score: f64 },
    #[error("pair ({}, {}) joins an image to itself", .pair.first, .pair.second)]
    SelfPair { pair: ImagePair },
    #[error("pair ({}, {}) is given twice", .pair.first, .pair.second)]
    DuplicatePair { pair: ImagePair },
    #[error("pair ({}, {}) names image {image}, which is not in the image list", .pair.first, .pair.second)]
    UnknownImage { pair: ImagePair, image: ImageId },
}

/// Parameters of the dynamic thresholding (paper §3.1). `Default` = the paper's values.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DynamicThresholdOptions {
    /// `δ_0`: the first round keeps the pairs scoring strictly above it (0.8).
    pub initial_threshold: f64,
    /// The lowest threshold a round may use (0.2): the rounds stop before going below it.
    pub min_threshold: f64,
    /// How much the threshold drops per round (0.1).
    pub step: f64,
}

impl Default for DynamicThresholdOptions {
    fn default() -> Self {
        Self { initial_threshold: 0.8, min_threshold: 0.2, step: 0.1 }
    }
}

impl DynamicThresholdOptions {
    pub fn validate(&self) -> Result<(), ViewGraphError> {
        for (name, value) in [("initial_threshold", self.initial_threshold), ("min_threshold", self.min_threshold)] {
            if !value.is_finite() {
                return Err(ViewGraphError::NonFiniteOption { name, value });
            }
        }
        if !(self.step.is_finite() && self.step > 0.0) {
            return Err(ViewGraphError::InvalidStep(self.step));
        }
        if self.min_threshold > self.initial_threshold {
            return Err(ViewGraphError::FloorAboveInitial {
                floor: self.min_threshold,
                initial: self.initial_threshold,
            });
        }
        Ok(())
    }

    /// The threshold of round `k`: `δ_k = δ_0 − k · step`, rounded to 1e-9 (so 0.8 − 6 · 0.1 is
    /// exactly 0.2, not 0.20000000000000007).
    pub fn threshold_of_round(&self, k: usize) -> f64 {
        round_to_nano(self.initial_threshold - k as f64 * self.step)
    }
}

fn round_to_nano(x: f64) -> f64 {
    (x * 1e9).round() / 1e9
}

/// One round of the dynamic thresholding.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThresholdRound {
    /// `δ_k` of this round (round 0 is the initial filter at `δ_0`).
    pub threshold: f64,
    /// Edges this round added.
    pub added_edges: usize,
    /// Connected components after this round (isolated images count as components).
    pub components: usize,
}

/// The accepted view graph (paper §3.1).
#[derive(Debug, Clone, PartialEq)]
pub struct ViewGraph {
    /// The accepted edges, sorted by pair.
    pub edges: Vec<ScoredPair>,
    /// The threshold of the last round that ran.
    pub final_threshold: f64,
    /// Every round that ran, round 0 (the initial filter) first.
    pub rounds: Vec<ThresholdRound>,
    /// The connected components (every image is in one; ids ascending within a component),
    /// largest first, ties by smallest image id.
    pub components: Vec<Vec<ImageId>>,
    /// The images in no accepted edge (ascending); each is also a one-image component.
    pub isolated: Vec<ImageId>,
}

impl ViewGraph {
    /// True if the whole graph is one component.
    pub fn is_connected(&self) -> bool {
        self.components.len() <= 1
    }
}

/// Checks every pair (finite score, two different images, no pair twice; endpoints in `known`
/// if given) and returns them keyed by pair.
fn checked_pairs(
    pairs: &[ScoredPair],
    known: Option<&BTreeMap<ImageId, usize>>,
) -> Result<BTreeMap<ImagePair, f64>, ViewGraphError> {
    let mut out = BTreeMap::new();
    for p in pairs {
        // Callers may build ScoredPair by hand: put it in canonical order.
        let pair = ImagePair::new(p.pair.first, p.pair.second);
        if !p.score.is_finite() {
            return Err(ViewGraphError::NonFiniteScore { pair, score: p.score });
        }
        if pair.first == pair.second {
            return Err(ViewGraphError::SelfPair { pair });
        }
        if let Some(index) = known {
            for image in [pair.first, pair.second] {
                if !index.contains_key(&image) {
                    return Err(ViewGraphError::UnknownImage { pair, image });
                }
            }
        }
        if out.insert(pair, p.score).is_some() {
            return Err(ViewGraphError::DuplicatePair { pair });
        }
    }
    Ok(out)
}

/// Components of the graph on `ids` (dense indices) with `edges`, as image ids, ids ascending
/// within a component, largest first, ties by smallest id.
fn sorted_components(ids: &[ImageId], uf: &mut UnionFind) -> Vec<Vec<ImageId>> {
    let mut by_root: BTreeMap<usize, Vec<ImageId>> = BTreeMap::new();
    for (index, &id) in ids.iter().enumerate() {
        by_root.entry(uf.find(index)).or_default().push(id);
    }
    // `ids` is ascending, so every component is too and its first id is its smallest.
    let mut components: Vec<Vec<ImageId>> = by_root.into_values().collect();
    components.sort_by(|a, b| b.len().cmp(&a.len()).then(a[0].cmp(&b[0])));
    components
}

fn count_components(n: usize, uf: &mut UnionFind) -> usize {
    (0..n).filter(|&i| uf.find(i) == i).count()
}

/// Builds the view graph over `images` from the scored candidate `pairs` by dynamic
/// thresholding (see the [module documentation](self)). Duplicate ids in `images` are merged;
/// every pair must join two listed images, have a finite score and be given once.
pub fn dynamic_threshold(
    images: &[ImageId],
    pairs: &[ScoredPair],
    options: &DynamicThresholdOptions,
) -> Result<ViewGraph, ViewGraphError> {
    options.validate()?;
    let ids: Vec<ImageId> = images.iter().copied().collect::<BTreeSet<_>>().into_iter().collect();
    let index: BTreeMap<ImageId, usize> = ids.iter().enumerate().map(|(i, &id)| (id, i)).collect();
    let scores = checked_pairs(pairs, Some(&index))?;
    let dense = |pair: &ImagePair| (index[&pair.first], index[&pair.second]);

    let n = ids.len();
    let mut uf = UnionFind::new(n);
    let mut accepted: BTreeMap<ImagePair, f64> = BTreeMap::new();

    // Round 0: every pair above δ_0 (all images start as their own component).
    let mut threshold = options.threshold_of_round(0);
    let mut added = 0;
    for (pair, &score) in &scores {
        if score > threshold {
            accepted.insert(*pair, score);
            let (a, b) = dense(pair);
            uf.union(a, b);
            added += 1;
        }
    }
    let mut components = count_components(n, &mut uf);
    let mut rounds = vec![ThresholdRound { threshold, added_edges: added, components }];
    let floor = round_to_nano(options.min_threshold);

    let mut k = 0;
    while components > 1 {
        k += 1;
        let next = options.threshold_of_round(k);
        if next < floor {
            break;
        }
        threshold = next;
        // The components as they were before this round: roots are looked up before any
        // union of the round.
        let before: Vec<usize> = (0..n).map(|i| uf.find(i)).collect();
        let new_edges: Vec<(ImagePair, f64)> = scores
            .iter()
            .filter(|&(pair, &score)| {
                let (a, b) = dense(pair);
                score > threshold && before[a] != before[b]
            })
            .map(|(pair, &score)| (*pair, score))
            .collect();
        for (pair, score) in &new_edges {
            let (a, b) = dense(pair);
            uf.union(a, b);
            accepted.insert(*pair, *score);
        }
        components = count_components(n, &mut uf);
        rounds.push(ThresholdRound { threshold, added_edges: new_edges.len(), components });
    }

    let in_edge: BTreeSet<ImageId> = accepted.keys().flat_map(|p| [p.first, p.second]).collect();
    let isolated = ids.iter().copied().filter(|id| !in_edge.contains(id)).collect();
    Ok(ViewGraph {
        edges: accepted.into_iter().map(|(pair, score)| ScoredPair { pair, score }).collect(),
        final_threshold: threshold,
        rounds,
        components: sorted_components(&ids, &mut uf),
        isolated,
    })
}

/// Parameters of the star collection (paper §3.2, reference-notes.md §6). `Default` = the
/// reference values.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StarOptions {
    /// At most this many neighbours per star before the connectivity repair (25).
    pub max_neighbors: usize,
    /// Upper bound on the sequential neighbours kept per star (20); the bound used is
    /// `min(max_sequential, max_neighbors − min_non_sequential)`.
    pub max_sequential: usize,
    /// Non-sequential neighbours always kept (if there are that many) in sequential mode (5).
    pub min_non_sequential: usize,
}

impl Default for StarOptions {
    fn default() -> Self {
        Self { max_neighbors: 25, max_sequential: 20, min_non_sequential: 5 }
    }
}

impl StarOptions {
    pub fn validate(&self) -> Result<(), ViewGraphError> {
        if self.max_neighbors == 0 {
            return Err(ViewGraphError::ZeroMaxNeighbors);
        }
        Ok(())
    }

    /// `min(max_sequential, max_neighbors − min_non_sequential)` (20 by default).
    pub fn sequential_cap(&self) -> usize {
        self.max_sequential.min(self.max_neighbors.saturating_sub(self.min_non_sequential))
    }
}

/// numpy's `np.unique(np.round(np.linspace(0, last, num)).astype(int))`: `num` evenly spaced
/// values from 0 to `last` inclusive (`y_k = k · last / (num − 1)`, the final one exactly
/// `last`), rounded half to even, deduplicated, ascending.
fn linspace_positions(last: usize, num: usize) -> Vec<usize> {
    let mut out: Vec<usize> = match num {
        0 => Vec::new(),
        1 => vec![0],
        _ => {
            let step = last as f64 / (num - 1) as f64;
            (0..num).map(|k| if k == num - 1 { last } else { (k as f64 * step).round_ties_even() as usize }).collect()
        }
    };
    out.dedup();
    out
}

/// The sequential neighbours kept (input ascending): all if at most `cap`, else the first, the
/// last and the middle ones at [`linspace_positions`]`(L − 1, cap − 2)` of the `L` between them.
fn thin_sequential(sequential: &[ImageId], cap: usize) -> Vec<ImageId> {
    if sequential.len() <= cap {
        return sequential.to_vec();
    }
    if cap < 2 {
        return sequential[..cap].to_vec();
    }
    let middle = &sequential[1..sequential.len() - 1];
    let mut kept = vec![sequential[0]];
    kept.extend(linspace_positions(middle.len() - 1, cap - 2).into_iter().map(|p| middle[p]));
    kept.push(sequential[sequential.len() - 1]);
    kept
}

/// The `count` best of `candidates` by score (descending, ties: smaller id).
fn top_by_score(mut candidates: Vec<(ImageId, f64)>, count: usize) -> Vec<ImageId> {
    candidates.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    candidates.into_iter().take(count).map(|(id, _)| id).collect()
}

/// The neighbour set image `center` keeps (see the [module documentation](self)).
fn select_neighbors(
    center: ImageId,
    neighbors: &BTreeMap<ImageId, f64>,
    sequential: &BTreeSet<ImagePair>,
    options: &StarOptions,
) -> BTreeSet<ImageId> {
    if neighbors.len() <= options.max_neighbors {
        return neighbors.keys().copied().collect();
    }
    let all: Vec<(ImageId, f64)> = neighbors.iter().map(|(&id, &s)| (id, s)).collect();
    if sequential.is_empty() {
        return top_by_score(all, options.max_neighbors).into_iter().collect();
    }
    let (seq, non_seq): (Vec<_>, Vec<_>) =
        all.into_iter().partition(|(id, _)| sequential.contains(&ImagePair::new(center, *id)));
    // `neighbors` is a BTreeMap, so `seq` is in ascending id.
    let seq_ids: Vec<ImageId> = seq.iter().map(|(id, _)| *id).collect();
    let mut kept: BTreeSet<ImageId> = thin_sequential(&seq_ids, options.sequential_cap()).into_iter().collect();
    let non_seq_count = options.max_neighbors.saturating_sub(kept.len()).max(options.min_non_sequential);
    kept.extend(top_by_score(non_seq, non_seq_count));
    kept
}

/// Builds the stars of the view graph `edges` (its accepted edges, e.g. [`ViewGraph::edges`]),
/// with `sequential_edges` (empty for unordered collections) selecting the sequential policy
/// (see the [module documentation](self)). Returns one star per image with at least one
/// neighbour, centre first, neighbours in ascending id, ordered by centre id.
pub fn build_stars(
    edges: &[ScoredPair],
    sequential_edges: &[ImagePair],
    options: &StarOptions,
) -> Result<Vec<Star>, ViewGraphError> {
    options.validate()?;
    let scores = checked_pairs(edges, None)?;
    let mut sequential = BTreeSet::new();
    for pair in sequential_edges {
        let pair = ImagePair::new(pair.first, pair.second);
        if pair.first == pair.second {
            return Err(ViewGraphError::SelfPair { pair });
        }
        sequential.insert(pair);
    }

    let mut neighbors: BTreeMap<ImageId, BTreeMap<ImageId, f64>> = BTreeMap::new();
    for (pair, &score) in &scores {
        neighbors.entry(pair.first).or_default().insert(pair.second, score);
        neighbors.entry(pair.second).or_default().insert(pair.first, score);
    }
    let mut kept: BTreeMap<ImageId, BTreeSet<ImageId>> =
        neighbors.iter().map(|(&c, n)| (c, select_neighbors(c, n, &sequential, options))).collect();

    repair_connectivity(&scores, &mut kept);

    Ok(kept
        .into_iter()
        .filter(|(_, n)| !n.is_empty())
        .map(|(center, n)| Star { members: std::iter::once(center).chain(n).collect() })
        .collect())
}

/// Adds pruned edges (descending score, ties: smaller pair) that join two components of the
/// kept-edge graph, to both endpoints' sets, until it has as many components as the graph of
/// all `scores` edges.
fn repair_connectivity(scores: &BTreeMap<ImagePair, f64>, kept: &mut BTreeMap<ImageId, BTreeSet<ImageId>>) {
    let ids: Vec<ImageId> = kept.keys().copied().collect();
    let index: BTreeMap<ImageId, usize> = ids.iter().enumerate().map(|(i, &id)| (id, i)).collect();
    let n = ids.len();
    let mut full = UnionFind::new(n);
    let mut star_graph = UnionFind::new(n);
    let mut pruned: Vec<(ImagePair, f64)> = Vec::new();
    for (pair, &score) in scores {
        let (a, b) = (index[&pair.first], index[&pair.second]);
        full.union(a, b);
        let is_kept = kept[&pair.first].contains(&pair.second) || kept[&pair.second].contains(&pair.first);
        if is_kept {
            star_graph.union(a, b);
        } else {
            pruned.push((*pair, score));
        }
    }
    let target = count_components(n, &mut full);
    let mut current = count_components(n, &mut star_graph);
    if current == target {
        return;
    }
    pruned.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    for (pair, _) in pruned {
        if current == target {
            break;
        }
        if star_graph.union(index[&pair.first], index[&pair.second]) {
            current -= 1;
            kept.entry(pair.first).or_default().insert(pair.second);
            kept.entry(pair.second).or_default().insert(pair.first);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sp(a: ImageId, b: ImageId, score: f64) -> ScoredPair {
        ScoredPair::new(a, b, score)
    }

    fn edge_list(g: &ViewGraph) -> Vec<(ImageId, ImageId)> {
        g.edges.iter().map(|e| (e.pair.first, e.pair.second)).collect()
    }

    fn thresholds(g: &ViewGraph) -> Vec<f64> {
        g.rounds.iter().map(|r| r.threshold).collect()
    }

    #[test]
    fn a_chain_connecting_only_at_0_3_gets_exactly_the_cross_edges() {
        // {1, 2, 3} at 0.9 and {4, 5} at 0.85; (1, 3) = 0.5 lies inside the first component and
        // is never added; the components meet through (3, 4) = 0.35 and (1, 5) = 0.32 (both
        // cross edges before round 0.3, so both are added); (2, 4) = 0.25 is not above 0.3.
        let pairs = [
            sp(1, 2, 0.9),
            sp(2, 3, 0.9),
            sp(1, 3, 0.5),
            sp(4, 5, 0.85),
            sp(3, 4, 0.35),
            sp(1, 5, 0.32),
            sp(2, 4, 0.25),
        ];
        let g = dynamic_threshold(&[1, 2, 3, 4, 5], &pairs, &DynamicThresholdOptions::default()).unwrap();
        assert!(g.is_connected());
        assert_eq!(edge_list(&g), vec![(1, 2), (1, 5), (2, 3), (3, 4), (4, 5)]);
        assert_eq!(g.final_threshold, 0.3);
        assert_eq!(thresholds(&g), vec![0.8, 0.7, 0.6, 0.5, 0.4, 0.3]);
        let added: Vec<usize> = g.rounds.iter().map(|r| r.added_edges).collect();
        assert_eq!(added, vec![3, 0, 0, 0, 0, 2]);
        let components: Vec<usize> = g.rounds.iter().map(|r| r.components).collect();
        assert_eq!(components, vec![2, 2, 2, 2, 2, 1]);
        assert_eq!(g.components, vec![vec![1, 2, 3, 4, 5]]);
        assert!(g.isolated.is_empty());
    }

    #[test]
    fn only_edges_between_different_components_are_added() {
        // Round 0 gives {1,2}, {3,4}, {5,6,7}; round 0.7 adds the cross pairs (2,3) = 0.75 and
        // (4,5) = 0.71 but not (6,7) = 0.75, which lies inside {5,6,7}.
        let pairs = [
            sp(1, 2, 0.9),
            sp(3, 4, 0.9),
            sp(5, 6, 0.95),
            sp(5, 7, 0.95),
            sp(6, 7, 0.75), // inside {5, 6, 7}: never added
            sp(2, 3, 0.75), // cross
            sp(4, 5, 0.71), // cross
        ];
        let g = dynamic_threshold(&[1, 2, 3, 4, 5, 6, 7], &pairs, &DynamicThresholdOptions::default()).unwrap();
        assert!(g.is_connected());
        assert_eq!(edge_list(&g), vec![(1, 2), (2, 3), (3, 4), (4, 5), (5, 6), (5, 7)]);
        assert_eq!(thresholds(&g), vec![0.8, 0.7]);
        assert_eq!(g.rounds[1].added_edges, 2);
    }

    #[test]
    fn the_rounds_are_exact_and_stop_at_the_floor() {
        // Never connected: image 3 only has pairs at 0.2 (not above 0.2) and 0.15.
        let pairs = [sp(1, 2, 0.9), sp(2, 3, 0.2), sp(1, 3, 0.15), sp(3, 4, 0.2000001)];
        let g = dynamic_threshold(&[1, 2, 3, 4], &pairs, &DynamicThresholdOptions::default()).unwrap();
        assert_eq!(thresholds(&g), vec![0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2]);
        assert_eq!(g.final_threshold, 0.2);
        // 0.2000001 > 0.2 is added in the last round; 0.2 and 0.15 never are.
        assert_eq!(edge_list(&g), vec![(1, 2), (3, 4)]);
        assert_eq!(g.components, vec![vec![1, 2], vec![3, 4]]);
        assert!(!g.is_connected());
        // The round thresholds are the exact decimal values, for other steps too.
        let o = DynamicThresholdOptions { initial_threshold: 0.9, min_threshold: 0.3, step: 0.2 };
        let g = dynamic_threshold(&[1, 2], &[sp(1, 2, 0.1)], &o).unwrap();
        assert_eq!(thresholds(&g), vec![0.9, 0.7, 0.5, 0.3]);
        assert!(g.edges.is_empty());
        assert_eq!(g.isolated, vec![1, 2]);
    }

    #[test]
    fn separate_clusters_stay_separate_and_are_all_returned() {
        // {1,2,3} and {7,8} with no pair between them, {4,9} tied in size with {7,8}, image 5
        // in no pair at all, image 6 only in a pair below every threshold.
        let pairs = [sp(1, 2, 0.9), sp(2, 3, 0.3), sp(7, 8, 0.85), sp(4, 9, 0.5), sp(6, 1, 0.1)];
        let g =
            dynamic_threshold(&[9, 8, 7, 6, 5, 4, 3, 2, 1, 1], &pairs, &DynamicThresholdOptions::default()).unwrap();
        assert_eq!(g.components, vec![vec![1, 2, 3], vec![4, 9], vec![7, 8], vec![5], vec![6]]);
        assert_eq!(g.isolated, vec![5, 6]);
        assert_eq!(g.final_threshold, 0.2);
        assert_eq!(g.rounds.last().map(|r| r.components), Some(5));
    }

    #[test]
    fn connected_at_the_start_runs_no_round() {
        let g = dynamic_threshold(&[1, 2], &[sp(1, 2, 0.81)], &DynamicThresholdOptions::default()).unwrap();
        assert_eq!(thresholds(&g), vec![0.8]);
        assert!(g.is_connected());
    }

    #[test]
    fn invalid_input_is_an_error() {
        let d = DynamicThresholdOptions::default();
        let bad_step = DynamicThresholdOptions { step: 0.0, ..d };
        assert_eq!(dynamic_threshold(&[1, 2], &[], &bad_step), Err(ViewGraphError::InvalidStep(0.0)));
        let bad_step = DynamicThresholdOptions { step: -0.1, ..d };
        assert!(matches!(dynamic_threshold(&[1, 2], &[], &bad_step), Err(ViewGraphError::InvalidStep(_))));
        let high_floor = DynamicThresholdOptions { min_threshold: 0.9, ..d };
        assert_eq!(
            dynamic_threshold(&[1, 2], &[], &high_floor),
            Err(ViewGraphError::FloorAboveInitial { floor: 0.9, initial: 0.8 })
        );
        let nan = DynamicThresholdOptions { initial_threshold: f64::NAN, ..d };
        assert!(matches!(dynamic_threshold(&[1, 2], &[], &nan), Err(ViewGraphError::NonFiniteOption { .. })));
        assert!(matches!(
            dynamic_threshold(&[1, 2], &[sp(1, 2, f64::NAN)], &d),
            Err(ViewGraphError::NonFiniteScore { .. })
        ));
        assert!(matches!(dynamic_threshold(&[1, 2], &[sp(2, 2, 0.9)], &d), Err(ViewGraphError::SelfPair { .. })));
        assert!(matches!(
            dynamic_threshold(&[1, 2], &[sp(1, 2, 0.9), sp(2, 1, 0.5)], &d),
            Err(ViewGraphError::DuplicatePair { .. })
        ));
        assert_eq!(
            dynamic_threshold(&[1, 2], &[sp(1, 3, 0.9)], &d),
            Err(ViewGraphError::UnknownImage { pair: ImagePair::new(1, 3), image: 3 })
        );
        assert!(matches!(
            build_stars(&[sp(1, 2, f64::INFINITY)], &[], &StarOptions::default()),
            Err(ViewGraphError::NonFiniteScore { .. })
        ));
        let zero = StarOptions { max_neighbors: 0, ..StarOptions::default() };
        assert_eq!(build_stars(&[], &[], &zero), Err(ViewGraphError::ZeroMaxNeighbors));
    }

    fn star_of(stars: &[Star], center: ImageId) -> Vec<ImageId> {
        stars.iter().find(|s| s.center() == Some(center)).map(|s| s.members.clone()).unwrap_or_default()
    }

    #[test]
    fn stars_are_capped_by_score_with_ties_to_the_smaller_id() {
        // Centre 0 has 30 neighbours: 1..=20 at 0.9, 21..=30 at 0.5 (tied) → 1..=25 kept.
        let mut edges: Vec<ScoredPair> = (1..=30).map(|j| sp(0, j, if j <= 20 { 0.9 } else { 0.5 })).collect();
        // An unrelated edge with a lower id centre, to check the star order.
        edges.push(sp(31, 32, 0.6));
        let stars = build_stars(&edges, &[], &StarOptions::default()).unwrap();
        assert_eq!(star_of(&stars, 0), std::iter::once(0).chain(1..=25).collect::<Vec<_>>());
        // Pruning changes only the centre's own set: 26 still has 0.
        assert_eq!(star_of(&stars, 26), vec![26, 0]);
        let centers: Vec<ImageId> = stars.iter().filter_map(Star::center).collect();
        assert_eq!(centers, (0..=32).collect::<Vec<_>>());
        // A higher score wins over a smaller id.
        let mut edges: Vec<ScoredPair> = (1..=26).map(|j| sp(0, j, 0.5)).collect();
        edges[25].score = 0.6; // (0, 26)
        let stars = build_stars(&edges, &[], &StarOptions::default()).unwrap();
        let s0 = star_of(&stars, 0);
        assert_eq!(s0.len(), 26);
        assert!(s0.contains(&26) && !s0.contains(&25), "{s0:?}");
        assert!(s0[1..].windows(2).all(|w| w[0] < w[1]), "neighbours ascending: {s0:?}");
    }

    #[test]
    fn repair_reconnects_a_graph_broken_by_the_cap() {
        // max 2 neighbours. 0: {1: .9, 2: .9, 3: .5, 5: .6} keeps 1, 2; 3: {4: .9, 5: .9, 0: .5}
        // keeps 4, 5; 5: {3: .9, 4: .9, 0: .6} keeps 3, 4. Kept graph: {0,1,2} and {3,4,5};
        // the pruned edges by score: (0,5) = .6 joins them, (0,3) = .5 is then not needed.
        let edges =
            [sp(0, 1, 0.9), sp(0, 2, 0.9), sp(0, 3, 0.5), sp(0, 5, 0.6), sp(3, 4, 0.9), sp(3, 5, 0.9), sp(4, 5, 0.9)];
        let o = StarOptions { max_neighbors: 2, ..StarOptions::default() };
        let stars = build_stars(&edges, &[], &o).unwrap();
        assert_eq!(star_of(&stars, 0), vec![0, 1, 2, 5]);
        assert_eq!(star_of(&stars, 5), vec![5, 0, 3, 4]);
        assert_eq!(star_of(&stars, 3), vec![3, 4, 5]);
        assert_eq!(star_of(&stars, 1), vec![1, 0]);
        // Two view-graph components stay two: nothing is added between them.
        let mut two = edges.to_vec();
        two.extend([sp(10, 11, 0.9)]);
        let stars = build_stars(&two, &[], &o).unwrap();
        assert_eq!(star_of(&stars, 0), vec![0, 1, 2, 5]);
        assert_eq!(star_of(&stars, 10), vec![10, 11]);
    }

    #[test]
    fn sequential_selection_keeps_first_last_and_evenly_spaced_middle() {
        // Centre 0: sequential neighbours 1..=30, non-sequential 31..=40 (score 0.5 + j/100).
        let mut edges: Vec<ScoredPair> = (1..=30).map(|j| sp(0, j, 0.3)).collect();
        edges.extend((31..=40).map(|j| sp(0, j, 0.5 + j as f64 / 100.0)));
        let sequential: Vec<ImagePair> = (1..=30).map(|j| ImagePair::new(0, j)).collect();
        let stars = build_stars(&edges, &sequential, &StarOptions::default()).unwrap();
        let s0 = star_of(&stars, 0);
        // middle = 2..=29 (28 entries); np.round(np.linspace(0, 27, 18)) =
        // [0, 2, 3, 5, 6, 8, 10, 11, 13, 14, 16, 17, 19, 21, 22, 24, 25, 27] → ids + 2.
        let middle: Vec<ImageId> =
            [0, 2, 3, 5, 6, 8, 10, 11, 13, 14, 16, 17, 19, 21, 22, 24, 25, 27].iter().map(|p| p + 2).collect();
        let mut expected: Vec<ImageId> = vec![1];
        expected.extend(&middle);
        expected.push(30);
        // Then max(25 − 20, 5) = 5 non-sequential by score: 36..=40.
        expected.extend(36..=40);
        assert_eq!(s0[0], 0);
        assert_eq!(s0[1..].to_vec(), expected);
        // Few sequential neighbours: all kept, the rest filled up to 25 by score.
        let mut edges: Vec<ScoredPair> = (1..=3).map(|j| sp(0, j, 0.1)).collect();
        edges.extend((4..=30).map(|j| sp(0, j, j as f64 / 100.0)));
        let sequential: Vec<ImagePair> = (1..=3).map(|j| ImagePair::new(0, j)).collect();
        let s0 = star_of(&build_stars(&edges, &sequential, &StarOptions::default()).unwrap(), 0);
        let mut expected: Vec<ImageId> = vec![0, 1, 2, 3];
        expected.extend(9..=30);
        assert_eq!(s0, expected);
    }

    #[test]
    fn linspace_positions_follow_numpy() {
        assert_eq!(linspace_positions(27, 18), vec![0, 2, 3, 5, 6, 8, 10, 11, 13, 14, 16, 17, 19, 21, 22, 24, 25, 27]);
        // Half-way values round to even: linspace(0, 5, 3) = [0, 2.5, 5] → [0, 2, 5].
        assert_eq!(linspace_positions(5, 3), vec![0, 2, 5]);
        assert_eq!(linspace_positions(4, 1), vec![0]);
        assert!(linspace_positions(4, 0).is_empty());
    }
}
