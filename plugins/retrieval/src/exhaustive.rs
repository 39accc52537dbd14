//! All pairs.

use gluemap_core::pipeline::stages::{ImagePair, RetrievalInput, Retriever, StageError};

/// Every unordered pair of images (COLMAP's `ExhaustivePairGenerator`): `n(n−1)/2` pairs.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Exhaustive;

impl Retriever for Exhaustive {
    fn name(&self) -> &str {
        "exhaustive"
    }

    fn candidate_pairs(&self, images: &[RetrievalInput<'_>]) -> Result<Vec<ImagePair>, StageError> {
        let pairs = images
            .iter()
            .enumerate()
            .flat_map(|(i, a)| images[i + 1..].iter().map(|b| ImagePair::new(a.image_id, b.image_id)))
            .collect();
        Ok(crate::canonical(pairs))
    }
}

#[cfg(test)]
mod tests {
    use gluemap_core::pipeline::stages::Features;

    use super::*;

    #[test]
    fn all_pairs_once() {
        let f = Features::default();
        let names = ["a", "b", "c", "d", "e"];
        let images: Vec<_> = names
            .iter()
            .enumerate()
            .map(|(i, n)| RetrievalInput { image_id: 10 - i as u32, name: n, features: &f })
            .collect();
        let pairs = Exhaustive.candidate_pairs(&images).unwrap();
        assert_eq!(pairs.len(), 10);
        assert!(pairs.iter().all(|p| p.first < p.second));
        assert!(Exhaustive.candidate_pairs(&images[..1]).unwrap().is_empty());
    }
}
