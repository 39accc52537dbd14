//! Exhaustive for small collections, VLAD kNN for large ones.

use gluemap_core::pipeline::stages::{ImagePair, RetrievalInput, Retriever, StageError};

use crate::{Exhaustive, Vlad};

/// [`Exhaustive`] when the collection has at most `max_exhaustive_images` images (all pairs are
/// affordable and retrieval could only lose pairs), else [`Vlad`].
#[derive(Debug, Clone, PartialEq)]
pub struct Auto {
    pub max_exhaustive_images: usize,
    pub vlad: Vlad,
}

impl Default for Auto {
    fn default() -> Self {
        Self { max_exhaustive_images: 100, vlad: Vlad::default() }
    }
}

impl Retriever for Auto {
    fn name(&self) -> &str {
        "auto"
    }

    fn candidate_pairs(&self, images: &[RetrievalInput<'_>]) -> Result<Vec<ImagePair>, StageError> {
        if images.len() <= self.max_exhaustive_images {
            Exhaustive.candidate_pairs(images)
        } else {
            self.vlad.candidate_pairs(images)
        }
    }
}

#[cfg(test)]
mod tests {
    use gluemap_core::pipeline::stages::Features;

    use super::*;

    #[test]
    fn switches_to_vlad_above_the_limit() {
        let f = Features { keypoints: Vec::new(), descriptor_dim: 4, descriptors: vec![10, 0, 0, 0, 0, 10, 0, 0] };
        let names = ["a", "b", "c", "d"];
        let images: Vec<_> = names
            .iter()
            .enumerate()
            .map(|(i, n)| RetrievalInput { image_id: i as u32, name: n, features: &f })
            .collect();
        let small = Auto { max_exhaustive_images: 4, vlad: Vlad { num_neighbors: 1, ..Vlad::default() } };
        assert_eq!(small.candidate_pairs(&images).unwrap().len(), 6);
        let large = Auto { max_exhaustive_images: 3, ..small };
        let pairs = large.candidate_pairs(&images).unwrap();
        assert!(pairs.len() < 6, "VLAD with one neighbour each proposes fewer than all pairs");
    }
}
