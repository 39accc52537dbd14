//! Deep tracks into the correspondence graph: snapping to SIFT keypoints, mixing, and the merge
//! with the SIFT tracks (paper §3.4, reference-notes.md §15, §16, §18).
//!
//! A deep track (the `tracker` slot: per star, a 2D position in some of its images) enters the
//! global refinement as matches in the [`CorrespondenceGraph`], so the refinement's union-find
//! ([`super::tracks::build_tracks`]) merges it with the SIFT tracks:
//!
//! 1. **Snapping** (§15): each observation moves to the nearest SIFT keypoint of its image within
//!    `snap_radius_px` (β = 1 px); an observation with none becomes a new keypoint of the image,
//!    appended after the SIFT keypoints (the merged database of §16 has the same layout).
//! 2. **Mixing** (§18, [`super::track_mixing`]): tracks in a seeded random order; a track is
//!    kept when one of its image pairs has at most `min_sift_support` (512) supporting tracks so
//!    far (starting from the pair's SIFT inlier matches), and then counts for all its pairs.
//! 3. **Merge**: a kept track adds the match (query keypoint, member keypoint) to the pair
//!    (centre, member) — a new pair if SIFT verified none. A deep track and a SIFT track that
//!    share a keypoint thus become one track. The reference never merges them (deep tracks go
//!    to a separate database whose keypoints are offset; reference-notes.md §27): the same
//!    surface point then becomes two 3D points.

use std::collections::{BTreeMap, HashMap};

use nalgebra::Vector2;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::track_mixing::PairSupport;
use crate::geometry::config::TwoViewGeometryConfig;
use crate::pipeline::stages::{ImagePair, Track2D};
use crate::scene::correspondence_graph::PairGeometry;
use crate::scene::{CorrespondenceGraph, ImageId};

/// Options of [`merge_deep_tracks`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeepTrackOptions {
    /// β (pixels; paper: 1).
    pub snap_radius_px: f64,
    /// Mixing threshold (reference: 512).
    pub min_sift_support: usize,
    pub seed: u64,
}

impl Default for DeepTrackOptions {
    fn default() -> Self {
        Self { snap_radius_px: 1.0, min_sift_support: 512, seed: 0 }
    }
}

/// Counts of [`merge_deep_tracks`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct DeepTrackStats {
    pub tracks: usize,
    pub kept: usize,
    pub supported_elsewhere: usize,
    pub observations: usize,
    pub snapped: usize,
    pub new_keypoints: usize,
    /// Observations in images the graph does not have (skipped).
    pub unknown_images: usize,
    pub matches_added: usize,
    pub new_pairs: usize,
}

/// Keypoints of one image on a grid of `cell`-pixel buckets, for radius queries.
struct KeypointGrid {
    cell: f64,
    buckets: HashMap<(i64, i64), Vec<u32>>,
}

impl KeypointGrid {
    fn new(keypoints: &[Vector2<f64>], cell: f64) -> Self {
        let mut buckets: HashMap<(i64, i64), Vec<u32>> = HashMap::new();
        for (k, p) in keypoints.iter().enumerate() {
            buckets.entry(((p.x / cell).floor() as i64, (p.y / cell).floor() as i64)).or_default().push(k as u32);
        }
        Self { cell, buckets }
    }

    /// The nearest keypoint within `radius` (≤ the cell size).
    fn nearest(&self, keypoints: &[Vector2<f64>], p: &Vector2<f64>, radius: f64) -> Option<u32> {
        let (cx, cy) = ((p.x / self.cell).floor() as i64, (p.y / self.cell).floor() as i64);
        let mut best: Option<(f64, u32)> = None;
        for dx in -1..=1 {
            for dy in -1..=1 {
                for &k in self.buckets.get(&(cx + dx, cy + dy)).into_iter().flatten() {
                    let d = (keypoints[k as usize] - p).norm();
                    if d <= radius && best.is_none_or(|(bd, bk)| d < bd || (d == bd && k < bk)) {
                        best = Some((d, k));
                    }
                }
            }
        }
        best.map(|(_, k)| k)
    }
}

/// Snaps, mixes and merges `tracks` (each with its query, the star centre, first) into `graph`
/// (module docs). Returns the counts.
pub fn merge_deep_tracks(
    graph: &mut CorrespondenceGraph,
    tracks: &[Track2D],
    options: &DeepTrackOptions,
) -> DeepTrackStats {
    let mut stats = DeepTrackStats { tracks: tracks.len(), ..Default::default() };
    let radius = options.snap_radius_px.max(0.0);
    let cell = radius.max(1e-6);
    let grids: BTreeMap<ImageId, KeypointGrid> =
        graph.images.iter().map(|(&id, im)| (id, KeypointGrid::new(&im.keypoints, cell))).collect();
    let mut support = PairSupport::from_graph(graph);
    let mut order: Vec<usize> = (0..tracks.len()).collect();
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(options.seed));
    for &t in &order {
        let obs: Vec<(ImageId, Vector2<f64>)> = tracks[t]
            .observations
            .iter()
            .filter(|(id, xy)| {
                let known = graph.images.contains_key(id) && xy.iter().all(|v| v.is_finite());
                if !known {
                    stats.unknown_images += 1;
                }
                known
            })
            .copied()
            .collect();
        if obs.len() < 2 {
            continue;
        }
        let images: Vec<ImageId> = obs.iter().map(|(id, _)| *id).collect();
        if !support.admit(&images, options.min_sift_support) {
            stats.supported_elsewhere += 1;
            continue;
        }
        stats.kept += 1;
        // Snap (or add) every observation.
        let mut keypoint_of = Vec::with_capacity(obs.len());
        for (id, xy) in &obs {
            stats.observations += 1;
            let image = graph.images.get_mut(id).expect("checked above");
            let k = match grids[id].nearest(&image.keypoints, xy, radius) {
                Some(k) => {
                    stats.snapped += 1;
                    k
                }
                None => {
                    stats.new_keypoints += 1;
                    image.keypoints.push(*xy);
                    (image.keypoints.len() - 1) as u32
                }
            };
            keypoint_of.push(k);
        }
        // Matches query ↔ member.
        let (query_image, query_kp) = (obs[0].0, keypoint_of[0]);
        for (k, (id, _)) in obs.iter().enumerate().skip(1) {
            if *id == query_image {
                continue;
            }
            let pair = ImagePair::new(query_image, *id);
            let m = if pair.first == query_image { [query_kp, keypoint_of[k]] } else { [keypoint_of[k], query_kp] };
            let g = graph.pairs.entry(pair).or_insert_with(|| {
                stats.new_pairs += 1;
                PairGeometry {
                    config: TwoViewGeometryConfig::Undefined,
                    num_matches: 0,
                    inlier_matches: Vec::new(),
                    cam2_from_cam1: None,
                    score: 0.0,
                    fundamental: None,
                }
            });
            g.inlier_matches.push(m);
            g.num_matches += 1;
            stats.matches_added += 1;
        }
    }
    stats
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::correspondence_graph::GraphImage;

    fn graph() -> CorrespondenceGraph {
        let mut g = CorrespondenceGraph::default();
        for id in 1..=3u32 {
            g.images.insert(
                id,
                GraphImage {
                    image_id: id,
                    name: format!("{id}.png"),
                    camera_id: 1,
                    keypoints: vec![Vector2::new(10.0, 10.0), Vector2::new(50.0, 50.0)],
                },
            );
        }
        g.pairs.insert(
            ImagePair::new(1, 2),
            PairGeometry {
                config: TwoViewGeometryConfig::Calibrated,
                num_matches: 1,
                inlier_matches: vec![[0, 0]],
                cam2_from_cam1: None,
                score: 1.0,
                fundamental: None,
            },
        );
        g
    }

    fn track(obs: &[(ImageId, f64, f64)]) -> Track2D {
        Track2D { observations: obs.iter().map(|&(i, x, y)| (i, Vector2::new(x, y))).collect() }
    }

    #[test]
    fn snapped_observations_join_the_sift_keypoints_and_others_become_new_keypoints() {
        let mut g = graph();
        // Image 1 and 2 within 1 px of keypoint 0 (the SIFT match [0, 0]); image 3 far from any.
        let stats = merge_deep_tracks(
            &mut g,
            &[track(&[(1, 10.5, 10.2), (2, 9.4, 10.0), (3, 30.0, 30.0)])],
            &DeepTrackOptions::default(),
        );
        assert_eq!((stats.kept, stats.snapped, stats.new_keypoints, stats.new_pairs), (1, 2, 1, 1));
        assert_eq!(g.images[&3].keypoints.len(), 3);
        // The deep match (1:0, 2:0) duplicates SIFT's: union-find makes one track of them.
        assert_eq!(g.pairs[&ImagePair::new(1, 2)].inlier_matches, vec![[0, 0], [0, 0]]);
        assert_eq!(g.pairs[&ImagePair::new(1, 3)].inlier_matches, vec![[0, 2]]);
        // The merged graph gives one track over the three images.
        let images = [1, 2, 3].into_iter().collect();
        let options = crate::estimators::tracks::TrackOptions { min_num_inliers: 1, ..Default::default() };
        let tracks = crate::estimators::tracks::build_tracks(&g, &images, &options).unwrap();
        assert_eq!(tracks.len(), 1);
    }

    #[test]
    fn a_query_in_the_second_image_of_a_pair_stores_the_match_in_pair_order() {
        let mut g = graph();
        merge_deep_tracks(&mut g, &[track(&[(3, 50.0, 50.0), (1, 10.0, 10.0)])], &DeepTrackOptions::default());
        // Pair (1, 3): [keypoint in 1, keypoint in 3].
        assert_eq!(g.pairs[&ImagePair::new(1, 3)].inlier_matches, vec![[0, 1]]);
    }

    #[test]
    fn well_supported_pairs_take_no_deep_tracks() {
        let mut g = graph();
        g.pairs.get_mut(&ImagePair::new(1, 2)).unwrap().inlier_matches = vec![[0, 0]; 600];
        let t = track(&[(1, 10.0, 10.0), (2, 10.0, 10.0)]);
        let stats = merge_deep_tracks(&mut g, &[t.clone(), t], &DeepTrackOptions::default());
        assert_eq!((stats.kept, stats.supported_elsewhere), (0, 2));
        let mut g = graph();
        g.pairs.get_mut(&ImagePair::new(1, 2)).unwrap().inlier_matches = vec![[0, 0]; 512];
        let t = track(&[(1, 10.0, 10.0), (2, 10.0, 10.0)]);
        let stats = merge_deep_tracks(&mut g, &[t.clone(), t], &DeepTrackOptions::default());
        assert_eq!((stats.kept, stats.supported_elsewhere), (1, 1), "≤ 512 keeps one, then 513 refuses");
    }
}
