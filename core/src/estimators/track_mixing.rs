//! Track mixing (paper §3.4, reference-notes.md §18): deep and virtual tracks go only where SIFT
//! does not already tie two views together.
//!
//! [`PairSupport`] counts the tracks that support each image pair, starting from the SIFT
//! support (a pair's verified inlier matches: one per SIFT track the two images share). A track
//! is **admitted** when at least one pair of its images has at most `threshold` supporting tracks
//! so far (the reference's `≤ 512`; the paper writes "fewer than 512"), and then counts for all
//! its pairs. The callers visit their tracks in a seeded random order.

use std::collections::HashMap;

use crate::pipeline::stages::ImagePair;
use crate::scene::{CorrespondenceGraph, ImageId};

/// Supporting tracks per image pair.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PairSupport {
    counts: HashMap<ImagePair, usize>,
}

impl PairSupport {
    /// From explicit counts (pairs in either order).
    pub fn new(counts: impl IntoIterator<Item = ((ImageId, ImageId), usize)>) -> Self {
        Self { counts: counts.into_iter().map(|((a, b), n)| (ImagePair::new(a, b), n)).collect() }
    }

    /// The SIFT support of every verified pair of `graph`: its inlier matches.
    pub fn from_graph(graph: &CorrespondenceGraph) -> Self {
        Self { counts: graph.pairs.iter().map(|(&p, g)| (p, g.inlier_matches.len())).collect() }
    }

    /// Supporting tracks of the pair `(a, b)` (0 for a pair never seen).
    pub fn get(&self, a: ImageId, b: ImageId) -> usize {
        self.counts.get(&ImagePair::new(a, b)).copied().unwrap_or(0)
    }

    /// Admits a track over `images` (module docs): true when some pair of distinct images has at
    /// most `threshold` supporting tracks, and then every such pair counts the track.
    pub fn admit(&mut self, images: &[ImageId], threshold: usize) -> bool {
        let pairs: Vec<ImagePair> = images
            .iter()
            .enumerate()
            .flat_map(|(k, &a)| images[k + 1..].iter().map(move |&b| (a, b)))
            .filter(|(a, b)| a != b)
            .map(|(a, b)| ImagePair::new(a, b))
            .collect();
        if !pairs.iter().any(|p| self.counts.get(p).copied().unwrap_or(0) <= threshold) {
            return false;
        }
        for p in pairs {
            *self.counts.entry(p).or_insert(0) += 1;
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_track_is_admitted_while_one_of_its_pairs_is_under_supported() {
        let mut s = PairSupport::new([((2, 1), 511), ((1, 3), 600), ((2, 3), 600)]);
        assert_eq!(s.get(1, 2), 511);
        assert!(s.admit(&[1, 2, 3], 512), "511 ≤ 512");
        assert_eq!((s.get(1, 2), s.get(1, 3), s.get(3, 2)), (512, 601, 601), "every pair counts it");
        assert!(s.admit(&[1, 2, 3], 512), "512 ≤ 512");
        assert!(!s.admit(&[1, 2, 3], 512), "513: every pair supported");
        assert!(s.admit(&[4, 5], 512), "an unseen pair has 0");
        assert!(!s.admit(&[1, 1], 512), "one image is no pair");
    }
}
