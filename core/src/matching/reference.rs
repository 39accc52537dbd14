//! A literal transcription of COLMAP's CPU brute-force matcher, for tests and as the oracle of
//! the fast kernels: the full dot-product matrix is materialised (`ComputeSiftDistanceMatrix`
//! with `DOT_PRODUCT`), rows and the transpose are scanned by `FindBestMatchesOneWayBruteForce`
//! and combined by `FindBestMatchesBruteForce`. Memory O(n1·n2): only for small inputs.

use super::top2::Top2;
use super::SiftMatchingOptions;

/// Matches `a` (rows of `dim` bytes) against `b` exactly as COLMAP's `SiftCPUFeatureMatcher`
/// with `cpu_brute_force_matcher = true`, then keeps the first `max_num_matches`.
pub fn match_descriptors_reference(a: &[u8], b: &[u8], dim: usize, options: &SiftMatchingOptions) -> Vec<[u32; 2]> {
    assert!(
        dim > 0 && a.len().is_multiple_of(dim) && b.len().is_multiple_of(dim),
        "descriptor arrays must hold whole rows"
    );
    let n1 = a.len() / dim;
    let n2 = b.len() / dim;
    let mut dots = vec![0i32; n1 * n2];
    for i in 0..n1 {
        let ra = &a[i * dim..(i + 1) * dim];
        for j in 0..n2 {
            let rb = &b[j * dim..(j + 1) * dim];
            dots[i * n2 + j] = ra.iter().zip(rb).map(|(&x, &y)| x as i32 * y as i32).sum();
        }
    }
    let (ratio, dist) = (options.max_ratio as f32, options.max_distance as f32);
    let one_way = |rows: usize, cols: usize, at: &dyn Fn(usize, usize) -> i32| -> Vec<Option<u32>> {
        (0..rows)
            .map(|r| {
                let mut t = Top2::EMPTY;
                for c in 0..cols {
                    t.push(at(r, c), c as u32);
                }
                t.decide(ratio, dist)
            })
            .collect()
    };
    let m12 = one_way(n1, n2, &|i, j| dots[i * n2 + j]);
    let mut out: Vec<[u32; 2]> = if options.cross_check {
        let m21 = one_way(n2, n1, &|j, i| dots[i * n2 + j]);
        m12.iter()
            .enumerate()
            .filter_map(|(i, m)| m.filter(|&j| m21[j as usize] == Some(i as u32)).map(|j| [i as u32, j]))
            .collect()
    } else {
        m12.iter().enumerate().filter_map(|(i, m)| m.map(|j| [i as u32, j])).collect()
    };
    out.truncate(options.max_num_matches);
    out
}
