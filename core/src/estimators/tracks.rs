//! SIFT feature tracks from the verified inlier matches of a [`CorrespondenceGraph`]
//! (GLOMAP's `TrackEngine::EstablishFullTracks`, COLMAP's correspondence-graph transitivity;
//! reference-notes.md §17.1 "track building").
//!
//! # Algorithm
//!
//! 1. **Pairs**: a pair contributes when both images are in the requested image set, its
//!    configuration is a real two-view geometry ([`TwoViewGeometryConfig::is_valid`]: not
//!    UNDEFINED, DEGENERATE, WATERMARK or MULTIPLE — COLMAP's `MaybeDecomposeRelativePoses`
//!    rule) and it has at least [`TrackOptions::min_num_inliers`] inlier matches (COLMAP's
//!    `min_num_matches = 15`, the threshold GLUEMAP's `triangulate_points` uses). Matches whose
//!    keypoint index is out of range are skipped and counted, never panicked on.
//! 2. **Union-find** over the flat observation index `offset[image] + keypoint` (images in
//!    ascending id; one `u32` parent per keypoint of the selected images, path halving, union by
//!    smaller root so the result does not depend on the match order).
//! 3. **Components** with at most one keypoint per image become tracks directly.
//! 4. **Conflicting components** (two *different* keypoints of one image, produced by a wrong
//!    match bridging two physical points, or by one keypoint matched to two in a pair) are
//!    **split conservatively** rather than dropped (GLOMAP drops the whole track when the two
//!    keypoints are > 10 px apart; COLMAP's triangulator never puts two points2D of one image
//!    into one point through transitivity either). Dropping loses *both* physical points a
//!    single wrong match connected; splitting keeps both:
//!    * every match edge `(u, v)` of the component gets a support `|N(u) ∩ N(v)|` (the number
//!      of triangles it closes in the component's match graph): correct matches inside a
//!      track of length `n` close up to `n − 2` triangles, a wrong match bridging two tracks
//!      closes none unless other wrong matches conspire;
//!    * edges are re-united greedily by decreasing support (ties: match order), and a union is
//!      **refused** when the two sets share an image with keypoints more than
//!      [`TrackOptions::duplicate_keypoint_tolerance_px`] apart. Refused edges are kept as
//!      [`TrackSet::split_links`] (the refinement may merge the two tracks' points later if
//!      their 3D points agree — COLMAP's `MergeAllTracks`).
//!
//!    Keypoints of one image closer than the tolerance are duplicates of one feature (SIFT
//!    emits one keypoint per dominant orientation at the same position): they are united, and
//!    only the one with the lowest keypoint index is kept (counted in
//!    [`TrackStats::num_duplicate_observations_dropped`]).
//! 5. Tracks spanning fewer than [`TrackOptions::min_track_length`] images are dropped.
//!
//! # Order
//!
//! Elements of a track are sorted by `(image_id, point2d_idx)`; tracks are sorted by their
//! first element. The output depends only on the graph and the image set (not on hash order or
//! the thread schedule).

use std::collections::BTreeSet;

use crate::scene::{CorrespondenceGraph, ImageId, TrackElement};

/// Options of [`build_tracks`].
#[derive(Debug, Clone, PartialEq)]
pub struct TrackOptions {
    /// Pairs with fewer inlier matches do not contribute (COLMAP's `min_num_matches`, 15).
    pub min_num_inliers: usize,
    /// Tracks spanning fewer images are dropped (2: every two-view track is kept, as GLUEMAP's
    /// `_establish_tracks` call and COLMAP's triangulator with `ignore_two_view_tracks = false`).
    pub min_track_length: usize,
    /// Two keypoints of one image closer than this (pixels) are duplicates of one feature, not a
    /// conflict (default 2 px; multi-orientation SIFT duplicates coincide exactly).
    pub duplicate_keypoint_tolerance_px: f64,
}

impl Default for TrackOptions {
    fn default() -> Self {
        Self { min_num_inliers: 15, min_track_length: 2, duplicate_keypoint_tolerance_px: 2.0 }
    }
}

/// Counts of what track building used and discarded.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TrackStats {
    pub num_pairs_used: usize,
    /// Pairs with an image outside the image set.
    pub num_pairs_outside_image_set: usize,
    /// Pairs whose configuration is not a real two-view geometry.
    pub num_pairs_invalid_config: usize,
    /// Pairs with fewer than `min_num_inliers` inliers.
    pub num_pairs_too_few_inliers: usize,
    pub num_matches_used: usize,
    /// Matches naming a keypoint index beyond the image's keypoints.
    pub num_matches_out_of_range: usize,
    /// Connected components of the match graph before splitting.
    pub num_components: usize,
    /// Components with two different keypoints in one image (split, see the module docs).
    pub num_conflicting_components: usize,
    /// Match edges refused by the conflict-free re-union.
    pub num_refused_matches: usize,
    /// Near-duplicate observations (same image, within the tolerance) dropped.
    pub num_duplicate_observations_dropped: usize,
    /// Tracks dropped for spanning fewer than `min_track_length` images.
    pub num_tracks_too_short: usize,
    pub num_tracks: usize,
    pub num_observations: usize,
}

/// Tracks in compressed-row form: track `t` is `elements[offsets[t]..offsets[t + 1]]`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TrackSet {
    pub elements: Vec<TrackElement>,
    pub offsets: Vec<usize>,
    /// Pairs of tracks `(a, b)`, `a < b`, that a refused match connected (sorted, unique).
    pub split_links: Vec<(u32, u32)>,
    pub stats: TrackStats,
}

impl TrackSet {
    pub fn len(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The elements of track `t` (sorted by image id, one per image).
    pub fn track(&self, t: usize) -> &[TrackElement] {
        &self.elements[self.offsets[t]..self.offsets[t + 1]]
    }

    pub fn iter(&self) -> impl Iterator<Item = &[TrackElement]> + '_ {
        (0..self.len()).map(move |t| self.track(t))
    }
}

/// Why tracks could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrackError {
    #[error("image {0} of the image set is not in the correspondence graph")]
    UnknownImage(ImageId),
    #[error("the image set has {0} keypoints in total, more than the u32 flat index allows")]
    TooManyKeypoints(usize),
    #[error("invalid track options: {0}")]
    InvalidOptions(String),
}

/// Union-find with path halving; the smaller index becomes the root (order-independent result).
struct UnionFind {
    parent: Vec<u32>,
}

impl UnionFind {
    fn new(n: usize) -> Self {
        Self { parent: (0..n as u32).collect() }
    }

    fn find(&mut self, mut x: u32) -> u32 {
        while self.parent[x as usize] != x {
            let grand = self.parent[self.parent[x as usize] as usize];
            self.parent[x as usize] = grand;
            x = grand;
        }
        x
    }

    fn union(&mut self, a: u32, b: u32) -> u32 {
        let (ra, rb) = (self.find(a), self.find(b));
        let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
        self.parent[hi as usize] = lo;
        lo
    }
}

/// Flat index layout of the selected images.
struct FlatIndex {
    /// Selected image ids, ascending.
    image_ids: Vec<ImageId>,
    /// `offsets[i]` = first flat index of `image_ids[i]`; one extra entry at the end.
    offsets: Vec<u32>,
}

impl FlatIndex {
    /// `(image_id, keypoint)` of a flat index.
    fn element(&self, flat: u32) -> TrackElement {
        let i = self.offsets.partition_point(|&o| o <= flat) - 1;
        TrackElement { image_id: self.image_ids[i], point2d_idx: flat - self.offsets[i] }
    }

    fn slot(&self, image_id: ImageId) -> Option<usize> {
        self.image_ids.binary_search(&image_id).ok()
    }
}

/// Builds the tracks of the images in `image_ids` (see the module docs).
pub fn build_tracks(
    graph: &CorrespondenceGraph,
    image_ids: &BTreeSet<ImageId>,
    options: &TrackOptions,
) -> Result<TrackSet, TrackError> {
    if options.min_track_length < 2 {
        return Err(TrackError::InvalidOptions(format!(
            "min_track_length must be at least 2, got {}",
            options.min_track_length
        )));
    }
    if options.duplicate_keypoint_tolerance_px.is_nan() || options.duplicate_keypoint_tolerance_px < 0.0 {
        return Err(TrackError::InvalidOptions(format!(
            "duplicate_keypoint_tolerance_px must be ≥ 0, got {}",
            options.duplicate_keypoint_tolerance_px
        )));
    }
    let mut stats = TrackStats::default();
    let mut offsets = Vec::with_capacity(image_ids.len() + 1);
    let mut total = 0usize;
    for &id in image_ids {
        let image = graph.images.get(&id).ok_or(TrackError::UnknownImage(id))?;
        offsets.push(total as u32);
        total += image.keypoints.len();
        if total >= u32::MAX as usize {
            return Err(TrackError::TooManyKeypoints(total));
        }
    }
    offsets.push(total as u32);
    let flat = FlatIndex { image_ids: image_ids.iter().copied().collect(), offsets };

    // Pass 1: the contributing pairs (as flat-index base offsets) and the union-find.
    struct UsedPair<'a> {
        base1: u32,
        n1: u32,
        base2: u32,
        n2: u32,
        matches: &'a [[u32; 2]],
    }
    let mut used_pairs = Vec::new();
    for (pair, geometry) in &graph.pairs {
        let (Some(s1), Some(s2)) = (flat.slot(pair.first), flat.slot(pair.second)) else {
            stats.num_pairs_outside_image_set += 1;
            continue;
        };
        if !geometry.config.is_valid() {
            stats.num_pairs_invalid_config += 1;
            continue;
        }
        if geometry.inlier_matches.len() < options.min_num_inliers {
            stats.num_pairs_too_few_inliers += 1;
            continue;
        }
        stats.num_pairs_used += 1;
        used_pairs.push(UsedPair {
            base1: flat.offsets[s1],
            n1: flat.offsets[s1 + 1] - flat.offsets[s1],
            base2: flat.offsets[s2],
            n2: flat.offsets[s2 + 1] - flat.offsets[s2],
            matches: &geometry.inlier_matches,
        });
    }
    let mut uf = UnionFind::new(total);
    let mut in_match = vec![false; total];
    for p in &used_pairs {
        for m in p.matches {
            if m[0] >= p.n1 || m[1] >= p.n2 {
                stats.num_matches_out_of_range += 1;
                continue;
            }
            let (a, b) = (p.base1 + m[0], p.base2 + m[1]);
            stats.num_matches_used += 1;
            in_match[a as usize] = true;
            in_match[b as usize] = true;
            uf.union(a, b);
        }
    }

    // Components: (root, flat) sorted; a component's elements are then in flat order, which is
    // (image id, keypoint) order, and components are ordered by their root = smallest member.
    let mut members: Vec<(u32, u32)> = Vec::new();
    for x in 0..total as u32 {
        if in_match[x as usize] {
            members.push((uf.find(x), x));
        }
    }
    drop(in_match);
    members.sort_unstable();
    let mut components: Vec<std::ops::Range<usize>> = Vec::new();
    let mut start = 0;
    for k in 1..=members.len() {
        if k == members.len() || members[k].0 != members[start].0 {
            components.push(start..k);
            start = k;
        }
    }
    stats.num_components = components.len();

    // A component conflicts when one image holds two different keypoints.
    let image_slot = |x: u32| flat.offsets.partition_point(|&o| o <= x) - 1;
    let conflicting: Vec<bool> = components
        .iter()
        .map(|r| members[r.clone()].windows(2).any(|w| image_slot(w[0].1) == image_slot(w[1].1)))
        .collect();
    stats.num_conflicting_components = conflicting.iter().filter(|&&c| c).count();

    // Output tracks as (first flat index, flat members); split links as pairs of flat members.
    let mut tracks: Vec<Vec<u32>> = Vec::new();
    let mut refused_links: Vec<(u32, u32)> = Vec::new();
    for (r, &c) in components.iter().zip(&conflicting) {
        if !c {
            tracks.push(members[r.clone()].iter().map(|m| m.1).collect());
        }
    }
    if stats.num_conflicting_components > 0 {
        // Local index of each member of a conflicting component: root → component number.
        let mut comp_of_root: std::collections::BTreeMap<u32, usize> = std::collections::BTreeMap::new();
        for (ci, (r, &c)) in components.iter().zip(&conflicting).enumerate() {
            if c {
                comp_of_root.insert(members[r.start].0, ci);
            }
        }
        // Pass 2: the match edges of conflicting components, in match order.
        let mut edges: Vec<Vec<(u32, u32)>> = vec![Vec::new(); components.len()];
        for p in &used_pairs {
            for m in p.matches {
                if m[0] >= p.n1 || m[1] >= p.n2 {
                    continue;
                }
                let (a, b) = (p.base1 + m[0], p.base2 + m[1]);
                if let Some(&ci) = comp_of_root.get(&uf.find(a)) {
                    edges[ci].push((a, b));
                }
            }
        }
        for (&_root, &ci) in &comp_of_root {
            let comp: Vec<u32> = members[components[ci].clone()].iter().map(|m| m.1).collect();
            let (parts, refused) = split_component(graph, &flat, &comp, &edges[ci], options, &mut stats);
            tracks.extend(parts);
            refused_links.extend(refused);
        }
    }

    // Near-duplicates: keep the lowest keypoint index per image; minimum length.
    let mut kept: Vec<Vec<u32>> = Vec::with_capacity(tracks.len());
    for mut t in tracks {
        t.sort_unstable();
        let before = t.len();
        t.dedup_by(|b, a| image_slot(*a) == image_slot(*b)); // keeps the first (lowest keypoint)
        stats.num_duplicate_observations_dropped += before - t.len();
        if t.len() < options.min_track_length {
            stats.num_tracks_too_short += 1;
            continue;
        }
        kept.push(t);
    }
    kept.sort_unstable_by_key(|t| t[0]);

    // Map flat members to final track numbers for the split links.
    let mut split_links = Vec::new();
    if !refused_links.is_empty() {
        let mut track_of: std::collections::BTreeMap<u32, u32> = std::collections::BTreeMap::new();
        for (ti, t) in kept.iter().enumerate() {
            for &x in t {
                track_of.insert(x, ti as u32);
            }
        }
        for (a, b) in refused_links {
            if let (Some(&ta), Some(&tb)) = (track_of.get(&a), track_of.get(&b)) {
                if ta != tb {
                    split_links.push((ta.min(tb), ta.max(tb)));
                }
            }
        }
        split_links.sort_unstable();
        split_links.dedup();
    }

    let mut out = TrackSet {
        elements: Vec::with_capacity(kept.iter().map(|t| t.len()).sum()),
        offsets: Vec::with_capacity(kept.len() + 1),
        split_links,
        stats,
    };
    out.offsets.push(0);
    for t in &kept {
        out.elements.extend(t.iter().map(|&x| flat.element(x)));
        out.offsets.push(out.elements.len());
    }
    out.stats.num_tracks = kept.len();
    out.stats.num_observations = out.elements.len();
    Ok(out)
}

/// Splits one conflicting component (flat members `comp`, ascending; match edges `edges`) by a
/// support-ordered, conflict-refusing re-union. Returns the parts (flat members) and the
/// refused edges.
fn split_component(
    graph: &CorrespondenceGraph,
    flat: &FlatIndex,
    comp: &[u32],
    edges: &[(u32, u32)],
    options: &TrackOptions,
    stats: &mut TrackStats,
) -> (Vec<Vec<u32>>, Vec<(u32, u32)>) {
    let local = |x: u32| comp.binary_search(&x).unwrap_or(0);
    let n = comp.len();
    // Unique undirected local edges in first-seen order.
    let mut seen = BTreeSet::new();
    let mut local_edges: Vec<(usize, usize)> = Vec::new();
    for &(a, b) in edges {
        let (u, v) = (local(a), local(b));
        if u != v && seen.insert((u.min(v), u.max(v))) {
            local_edges.push((u, v));
        }
    }
    let mut adjacency: Vec<Vec<usize>> = vec![Vec::new(); n];
    for &(u, v) in &local_edges {
        adjacency[u].push(v);
        adjacency[v].push(u);
    }
    for a in &mut adjacency {
        a.sort_unstable();
    }
    let support = |u: usize, v: usize| {
        let (a, b) = (&adjacency[u], &adjacency[v]);
        let (mut i, mut j, mut c) = (0, 0, 0);
        while i < a.len() && j < b.len() {
            match a[i].cmp(&b[j]) {
                std::cmp::Ordering::Less => i += 1,
                std::cmp::Ordering::Greater => j += 1,
                std::cmp::Ordering::Equal => {
                    c += 1;
                    i += 1;
                    j += 1;
                }
            }
        }
        c
    };
    let mut order: Vec<(usize, usize)> =
        local_edges.iter().enumerate().map(|(k, &(u, v))| (support(u, v), k)).collect();
    order.sort_by(|x, y| y.0.cmp(&x.0).then(x.1.cmp(&y.1)));

    // Each set: its members (local), ascending by flat index.
    let elements: Vec<TrackElement> = comp.iter().map(|&x| flat.element(x)).collect();
    let tol_sq = options.duplicate_keypoint_tolerance_px * options.duplicate_keypoint_tolerance_px;
    let keypoint = |e: &TrackElement| -> Option<nalgebra::Vector2<f64>> {
        graph.images.get(&e.image_id).and_then(|im| im.keypoints.get(e.point2d_idx as usize)).copied()
    };
    let conflict = |a: &[usize], b: &[usize]| {
        // Both sorted by (image, keypoint): walk them image by image.
        let (mut i, mut j) = (0, 0);
        while i < a.len() && j < b.len() {
            let (ea, eb) = (&elements[a[i]], &elements[b[j]]);
            match ea.image_id.cmp(&eb.image_id) {
                std::cmp::Ordering::Less => i += 1,
                std::cmp::Ordering::Greater => j += 1,
                std::cmp::Ordering::Equal => {
                    let near = match (keypoint(ea), keypoint(eb)) {
                        (Some(p), Some(q)) => (p - q).norm_squared() <= tol_sq,
                        _ => false,
                    };
                    if !near {
                        return true;
                    }
                    // Compare every keypoint of this image in `b` against `ea` by advancing `j`.
                    j += 1;
                }
            }
        }
        false
    };
    let mut set_of: Vec<usize> = (0..n).collect();
    let mut sets: Vec<Vec<usize>> = (0..n).map(|u| vec![u]).collect();
    let mut refused = Vec::new();
    for &(_, k) in &order {
        let (u, v) = local_edges[k];
        let (su, sv) = (set_of[u], set_of[v]);
        if su == sv {
            continue;
        }
        if conflict(&sets[su], &sets[sv]) || conflict(&sets[sv], &sets[su]) {
            stats.num_refused_matches += 1;
            refused.push((comp[u], comp[v]));
            continue;
        }
        let (keep, gone) = if su < sv { (su, sv) } else { (sv, su) };
        let moved = std::mem::take(&mut sets[gone]);
        for &m in &moved {
            set_of[m] = keep;
        }
        sets[keep].extend(moved);
        sets[keep].sort_unstable();
    }
    let parts = sets.into_iter().filter(|s| !s.is_empty()).map(|s| s.into_iter().map(|u| comp[u]).collect()).collect();
    (parts, refused)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::config::TwoViewGeometryConfig;
    use crate::pipeline::stages::ImagePair;
    use crate::scene::{Camera, CameraModelId, GraphImage, PairGeometry};
    use nalgebra::Vector2;

    /// `n_images` images with `n_kp` keypoints each at distinct positions (keypoint `k` of any
    /// image at `(10 k + 5, 7)`).
    fn graph(n_images: u32, n_kp: usize) -> CorrespondenceGraph {
        let mut g = CorrespondenceGraph::default();
        g.cameras.insert(1, Camera::new(1, CameraModelId::SimplePinhole, 100.0, 640, 480));
        for id in 1..=n_images {
            g.images.insert(
                id,
                GraphImage {
                    image_id: id,
                    name: format!("{id}.png"),
                    camera_id: 1,
                    keypoints: (0..n_kp).map(|k| Vector2::new(10.0 * k as f64 + 5.0, 7.0)).collect(),
                },
            );
        }
        g
    }

    fn add_pair(g: &mut CorrespondenceGraph, a: u32, b: u32, config: TwoViewGeometryConfig, matches: Vec<[u32; 2]>) {
        assert!(a < b);
        g.pairs.insert(
            ImagePair::new(a, b),
            PairGeometry {
                config,
                num_matches: matches.len(),
                inlier_matches: matches,
                cam2_from_cam1: None,
                score: 0.0,
                fundamental: None,
            },
        );
    }

    fn el(image_id: u32, point2d_idx: u32) -> TrackElement {
        TrackElement { image_id, point2d_idx }
    }

    /// 15 filler matches `[k, k]` for keypoints 10..25 (so pairs pass the 15-inlier rule) plus `extra`.
    fn with_filler(extra: &[[u32; 2]]) -> Vec<[u32; 2]> {
        let mut m: Vec<[u32; 2]> = extra.to_vec();
        m.extend((10..25).map(|k| [k, k]));
        m
    }

    fn all_ids(g: &CorrespondenceGraph) -> BTreeSet<ImageId> {
        g.images.keys().copied().collect()
    }

    #[test]
    fn chains_merge_into_one_track() {
        let mut g = graph(3, 30);
        add_pair(&mut g, 1, 2, TwoViewGeometryConfig::Calibrated, with_filler(&[[0, 3]]));
        add_pair(&mut g, 2, 3, TwoViewGeometryConfig::Uncalibrated, with_filler(&[[3, 7]]));
        let t = build_tracks(&g, &all_ids(&g), &TrackOptions::default()).unwrap();
        // Track of (1,0)-(2,3)-(3,7) and the 15 filler tracks over images 1,2,3.
        assert_eq!(t.len(), 16);
        assert_eq!(t.track(0), &[el(1, 0), el(2, 3), el(3, 7)]);
        assert!(t.iter().skip(1).all(|tr| tr.len() == 3));
        assert_eq!(t.stats.num_conflicting_components, 0);
        assert_eq!(t.stats.num_observations, 48);
        // Restricting the image set cuts the chain.
        let t12 = build_tracks(&g, &[1, 2].into_iter().collect(), &TrackOptions::default()).unwrap();
        assert_eq!(t12.track(0), &[el(1, 0), el(2, 3)]);
        assert_eq!(t12.stats.num_pairs_outside_image_set, 1);
    }

    #[test]
    fn invalid_configs_and_small_pairs_do_not_contribute() {
        let mut g = graph(4, 30);
        add_pair(&mut g, 1, 2, TwoViewGeometryConfig::Degenerate, with_filler(&[[0, 0]]));
        add_pair(&mut g, 2, 3, TwoViewGeometryConfig::Watermark, with_filler(&[[0, 0]]));
        add_pair(&mut g, 3, 4, TwoViewGeometryConfig::Planar, vec![[0, 0], [1, 1]]); // 2 < 15 inliers
        add_pair(&mut g, 1, 4, TwoViewGeometryConfig::PlanarOrPanoramic, with_filler(&[[0, 1], [40, 2]]));
        let t = build_tracks(&g, &all_ids(&g), &TrackOptions::default()).unwrap();
        assert_eq!(t.stats.num_pairs_used, 1);
        assert_eq!(t.stats.num_pairs_invalid_config, 2);
        assert_eq!(t.stats.num_pairs_too_few_inliers, 1);
        assert_eq!(t.stats.num_matches_out_of_range, 1); // keypoint 40 ≥ 30
        assert_eq!(t.len(), 16);
        assert_eq!(t.track(0), &[el(1, 0), el(4, 1)]);
    }

    #[test]
    fn conflicting_track_is_split_at_the_wrong_match() {
        // Two physical points A (keypoint 0 everywhere) and B (keypoint 1 everywhere) seen in
        // images 1..=4, fully matched; one wrong match A@1 ↔ B@2 bridges them.
        let mut g = graph(4, 30);
        for a in 1..=4u32 {
            for b in a + 1..=4 {
                let wrong: &[[u32; 2]] = if (a, b) == (1, 2) { &[[0, 1]] } else { &[] };
                let mut m = vec![[0, 0], [1, 1]];
                m.extend_from_slice(wrong);
                add_pair(&mut g, a, b, TwoViewGeometryConfig::Calibrated, with_filler(&m));
            }
        }
        let t = build_tracks(&g, &all_ids(&g), &TrackOptions::default()).unwrap();
        assert_eq!(t.stats.num_conflicting_components, 1);
        assert_eq!(t.stats.num_refused_matches, 1);
        let a: Vec<TrackElement> = (1..=4).map(|i| el(i, 0)).collect();
        let b: Vec<TrackElement> = (1..=4).map(|i| el(i, 1)).collect();
        assert_eq!(t.track(0), a.as_slice());
        assert_eq!(t.track(1), b.as_slice());
        assert_eq!(t.split_links, vec![(0, 1)]);
        // Every track has one observation per image.
        for tr in t.iter() {
            assert!(tr.windows(2).all(|w| w[0].image_id < w[1].image_id));
        }
    }

    #[test]
    fn near_duplicate_keypoints_are_one_observation() {
        let mut g = graph(2, 30);
        // Keypoint 29 of image 2 duplicates keypoint 0's position (5, 7).
        g.images.get_mut(&2).unwrap().keypoints[29] = Vector2::new(5.5, 7.0);
        add_pair(&mut g, 1, 2, TwoViewGeometryConfig::Calibrated, with_filler(&[[0, 0], [0, 29]]));
        let t = build_tracks(&g, &all_ids(&g), &TrackOptions::default()).unwrap();
        assert_eq!(t.stats.num_conflicting_components, 1);
        assert_eq!(t.stats.num_refused_matches, 0);
        assert_eq!(t.stats.num_duplicate_observations_dropped, 1);
        assert_eq!(t.track(0), &[el(1, 0), el(2, 0)]);
    }

    #[test]
    fn unknown_image_is_an_error() {
        let g = graph(2, 3);
        assert_eq!(
            build_tracks(&g, &[1, 9].into_iter().collect(), &TrackOptions::default()),
            Err(TrackError::UnknownImage(9))
        );
    }
}
