//! The two largest dot products of one descriptor against a set, and COLMAP's decision on them.
//!
//! COLMAP's `FindBestMatchesOneWayBruteForce` (feature/sift.cc) scans a row of dot products with
//! `best = second = 0`, `if d > best { second = best; best = d; idx = j } else if d > second
//! { second = d }`. That is exactly: `best` = max of the multiset `{0, 0, d_1, ..., d_n}`,
//! `second` = its second largest element (equal to `best` when the maximum occurs twice), and
//! `idx` = the smallest `j` with `d_j = best` (none when `best = 0`). This characterisation does
//! not depend on the scan order, so partial results over disjoint column sets can be merged in
//! any order ([`Top2::merge`]) and SIMD lanes may scan interleaved columns.

/// Sentinel index: no descriptor with a positive dot product was seen.
pub(crate) const NO_INDEX: u32 = u32::MAX;

/// Best and second-best dot product of one descriptor, with the index of the best.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Top2 {
    pub best: i32,
    pub second: i32,
    pub index: u32,
}

impl Top2 {
    pub const EMPTY: Top2 = Top2 { best: 0, second: 0, index: NO_INDEX };

    /// COLMAP's sequential update with candidate `d` at index `j` (indices must arrive in
    /// increasing order for the tie rule "first index wins").
    #[inline(always)]
    pub fn push(&mut self, d: i32, j: u32) {
        if d > self.best {
            self.second = self.best;
            self.best = d;
            self.index = j;
        } else if d > self.second {
            self.second = d;
        }
    }

    /// Combines the results of two disjoint candidate sets.
    #[inline]
    pub fn merge(self, other: Top2) -> Top2 {
        use std::cmp::Ordering;
        match self.best.cmp(&other.best) {
            Ordering::Greater => Top2 { best: self.best, second: self.second.max(other.best), index: self.index },
            Ordering::Less => Top2 { best: other.best, second: other.second.max(self.best), index: other.index },
            // Equal maxima: the maximum occurs twice (or both sets are empty, best = 0).
            Ordering::Equal => Top2 { best: self.best, second: self.best, index: self.index.min(other.index) },
        }
    }

    /// The one-way decision of COLMAP's `FindBestMatchesOneWayBruteForce`, in `f32` as COLMAP
    /// computes it: `dist = acos(min(d / 512², 1))`; reject if `best_dist > max_distance`;
    /// reject if `best_dist >= max_ratio · second_dist` (the `>=` rejects ties best == second).
    #[inline]
    pub fn decide(self, max_ratio: f32, max_distance: f32) -> Option<u32> {
        const INV_SQ_DESCRIPTOR_NORM: f32 = 1.0 / (512.0 * 512.0);
        if self.index == NO_INDEX {
            return None;
        }
        let best_dist = (INV_SQ_DESCRIPTOR_NORM * self.best as f32).min(1.0).acos();
        if best_dist > max_distance {
            return None;
        }
        let second_dist = (INV_SQ_DESCRIPTOR_NORM * self.second as f32).min(1.0).acos();
        if best_dist >= max_ratio * second_dist {
            return None;
        }
        Some(self.index)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sequential(values: &[i32]) -> Top2 {
        let mut t = Top2::EMPTY;
        for (j, &d) in values.iter().enumerate() {
            t.push(d, j as u32);
        }
        t
    }

    #[test]
    fn merge_equals_sequential_scan_for_every_split() {
        let values = [3, 7, 7, 0, 2, 9, 9, 1, 9, 4];
        let whole = sequential(&values);
        assert_eq!(whole, Top2 { best: 9, second: 9, index: 5 });
        for split in 0..=values.len() {
            let left = sequential(&values[..split]);
            let mut right = Top2::EMPTY;
            for (j, &d) in values.iter().enumerate().skip(split) {
                right.push(d, j as u32);
            }
            assert_eq!(left.merge(right), whole, "split {split}");
            assert_eq!(right.merge(left), whole, "split {split} swapped");
        }
    }

    #[test]
    fn zeros_never_match() {
        assert_eq!(sequential(&[0, 0, 0]), Top2::EMPTY);
        assert_eq!(Top2::EMPTY.decide(0.8, 0.7), None);
    }

    #[test]
    fn decision_follows_ratio_and_distance() {
        let n = 512 * 512;
        // Identical descriptors (distance 0) against a far second (distance pi/2): accepted.
        assert_eq!(Top2 { best: n, second: 0, index: 3 }.decide(0.8, 0.7), Some(3));
        // Ties are rejected.
        assert_eq!(Top2 { best: n / 2, second: n / 2, index: 3 }.decide(0.8, 0.7), None);
        // acos(0.5) = 1.047 > 0.7: rejected by max_distance.
        assert_eq!(Top2 { best: n / 2, second: 0, index: 3 }.decide(0.8, 0.7), None);
        assert_eq!(Top2 { best: n / 2, second: 0, index: 3 }.decide(0.8, 1.1), Some(3));
    }
}
