//! A window over the images in name order, for video and sequences.

use gluemap_core::pipeline::stages::{ImagePair, RetrievalInput, Retriever, StageError};

/// COLMAP's `SequentialPairGenerator` (without loop detection): images are ordered by name; image
/// `i` is paired with `i + 1, ..., i + overlap` and, with `quadratic_overlap`, also with
/// `i + 2^k` for `k = 0 .. overlap − 1`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sequential {
    pub overlap: usize,
    pub quadratic_overlap: bool,
}

impl Default for Sequential {
    /// COLMAP's `SequentialPairingOptions` defaults.
    fn default() -> Self {
        Self { overlap: 10, quadratic_overlap: true }
    }
}

impl Retriever for Sequential {
    fn name(&self) -> &str {
        "sequential"
    }

    fn candidate_pairs(&self, images: &[RetrievalInput<'_>]) -> Result<Vec<ImagePair>, StageError> {
        let mut order: Vec<&RetrievalInput<'_>> = images.iter().collect();
        order.sort_by(|a, b| a.name.cmp(b.name).then(a.image_id.cmp(&b.image_id)));
        let n = order.len();
        let mut pairs = Vec::new();
        for i in 0..n {
            for k in 0..self.overlap {
                if i + k + 1 < n {
                    pairs.push(ImagePair::new(order[i].image_id, order[i + k + 1].image_id));
                }
                // 2^k overflows for absurd overlaps; such offsets are past the end anyway.
                if self.quadratic_overlap {
                    if let Some(j) = 1usize.checked_shl(k as u32).and_then(|o| i.checked_add(o)).filter(|&j| j < n) {
                        pairs.push(ImagePair::new(order[i].image_id, order[j].image_id));
                    }
                }
            }
        }
        Ok(crate::canonical(pairs))
    }
}

#[cfg(test)]
mod tests {
    use gluemap_core::pipeline::stages::Features;

    use super::*;

    fn pairs(s: Sequential, n: usize) -> Vec<(u32, u32)> {
        let f = Features::default();
        let names: Vec<String> = (0..n).map(|i| format!("frame_{i:03}.png")).collect();
        // Ids in reverse name order: the window must follow names, not ids.
        let images: Vec<_> = names
            .iter()
            .enumerate()
            .map(|(i, name)| RetrievalInput { image_id: (100 - i) as u32, name, features: &f })
            .collect();
        s.candidate_pairs(&images).unwrap().into_iter().map(|p| (100 - p.second, 100 - p.first)).collect()
    }

    #[test]
    fn window_follows_name_order() {
        let mut got = pairs(Sequential { overlap: 2, quadratic_overlap: false }, 5);
        got.sort();
        assert_eq!(got, vec![(0, 1), (0, 2), (1, 2), (1, 3), (2, 3), (2, 4), (3, 4)]);
    }

    #[test]
    fn quadratic_overlap_adds_power_of_two_offsets() {
        let mut got = pairs(Sequential { overlap: 4, quadratic_overlap: true }, 10);
        got.sort();
        // From frame 0: linear 1..4, quadratic 1, 2, 4, 8.
        let from0: Vec<_> = got.iter().filter(|p| p.0 == 0).map(|p| p.1).collect();
        assert_eq!(from0, vec![1, 2, 3, 4, 8]);
        assert!(got.iter().all(|&(a, b)| a < b));
    }
}
