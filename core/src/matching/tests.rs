use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;

pub(super) const KERNELS: [Kernel; 4] = [Kernel::Scalar, Kernel::Avx2, Kernel::Avx512Vnni, Kernel::Amx];

/// Unit-norm-ish descriptors scaled to 512 and clamped, like COLMAP's uint8 SIFT.
pub(super) fn sift_like(rng: &mut ChaCha8Rng, n: usize, dim: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(n * dim);
    for _ in 0..n {
        let v: Vec<f32> = (0..dim).map(|_| rng.random::<f32>().powi(3)).collect();
        let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-6);
        out.extend(v.iter().map(|x| (512.0 * x / norm).round().min(255.0) as u8));
    }
    out
}

/// `b` = a shuffled, perturbed copy of part of `a` plus distractors, so true matches exist.
pub(super) fn perturbed(rng: &mut ChaCha8Rng, a: &[u8], dim: usize, n_b: usize, noise: i32) -> Vec<u8> {
    let n_a = a.len() / dim;
    let mut b = sift_like(rng, n_b, dim);
    for j in 0..n_b {
        if rng.random_bool(0.6) {
            let i = rng.random_range(0..n_a);
            for k in 0..dim {
                b[j * dim + k] = (a[i * dim + k] as i32 + rng.random_range(-noise..=noise)).clamp(0, 255) as u8;
            }
        }
    }
    b
}

fn check_all_kernels(a: &[u8], b: &[u8], dim: usize, options: &SiftMatchingOptions) -> usize {
    // Say which kernels this CPU let the test check: a kernel it lacks is not tested here.
    static SAY: std::sync::Once = std::sync::Once::new();
    SAY.call_once(|| {
        let (tested, untested): (Vec<Kernel>, Vec<Kernel>) = KERNELS.into_iter().partition(|k| k.is_available());
        eprintln!("matcher kernels tested: {tested:?}; not available on this CPU, so NOT tested: {untested:?}");
    });
    let expected = match_descriptors_reference(a, b, dim, options);
    for kernel in KERNELS.into_iter().filter(|k| k.is_available()) {
        let pa = PreparedDescriptors::with_kernel(a, dim, kernel).unwrap();
        let pb = PreparedDescriptors::with_kernel(b, dim, kernel).unwrap();
        assert_eq!(match_descriptors(&pa, &pb, options), expected, "kernel {kernel:?}, dim {dim}");
    }
    expected.len()
}

#[test]
fn kernels_equal_reference_on_sift_like_descriptors() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let dim = 128;
    // More rows than one rayon task and several column tiles, with true matches among distractors.
    let a = sift_like(&mut rng, 300, dim);
    let b = perturbed(&mut rng, &a, dim, 270, 6);
    for cross_check in [true, false] {
        let options = SiftMatchingOptions { cross_check, ..Default::default() };
        let n = check_all_kernels(&a, &b, dim, &options);
        assert!(n > 60, "too few matches ({n}) to exercise the test");
    }
}

#[test]
fn kernels_equal_reference_with_many_ties_and_full_range_bytes() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    // Bytes from {0, 1, 2}: equal dot products everywhere; and bytes up to 255 (no norm bound).
    // dim 20: the AVX2 packer's 8-pair blocks and its remainder in one row (10 pairs).
    for (max_byte, dim) in [(2u8, 128), (2, 12), (255, 128), (255, 7), (255, 20)] {
        let a: Vec<u8> = (0..97 * dim).map(|_| rng.random_range(0..=max_byte)).collect();
        let b: Vec<u8> = (0..70 * dim).map(|_| rng.random_range(0..=max_byte)).collect();
        // Loose thresholds so that ratio and distance decisions, not the defaults, decide; a
        // ratio above 1 lets ties through, which exposes the first-index-wins rule.
        for (cross_check, max_ratio) in [(true, 0.999), (false, 0.999), (true, 1.2), (false, 1.2)] {
            let options = SiftMatchingOptions { cross_check, max_ratio, max_distance: 1.6, ..Default::default() };
            check_all_kernels(&a, &b, dim, &options);
            check_all_kernels(&b, &a, dim, &options);
        }
    }
}

#[test]
fn ties_are_rejected() {
    let dim = 4;
    // Query 0 has two identical candidates: tie → rejected by the ratio test.
    let a = [200u8, 0, 0, 0, 0, 200, 0, 0];
    let b = [200u8, 0, 0, 0, 200, 0, 0, 0, 0, 200, 0, 0];
    let options = SiftMatchingOptions { max_distance: 1.6, max_ratio: 0.999, ..Default::default() };
    let expected = match_descriptors_reference(&a, &b, dim, &options);
    assert_eq!(expected, vec![[1, 2]]);
    check_all_kernels(&a, &b, dim, &options);
}

#[test]
fn max_num_matches_truncates_in_query_order() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let a = sift_like(&mut rng, 80, 128);
    let full = SiftMatchingOptions::default();
    let pa = PreparedDescriptors::new(&a, 128).unwrap();
    let all = match_descriptors(&pa, &pa, &full);
    assert_eq!(all.len(), 80, "every descriptor matches itself");
    let capped = match_descriptors(&pa, &pa, &SiftMatchingOptions { max_num_matches: 10, ..full });
    assert_eq!(capped, all[..10]);
}

#[test]
fn bad_input_is_an_error_and_empty_sets_match_nothing() {
    assert_eq!(
        PreparedDescriptors::new(&[1, 2, 3], 2).unwrap_err(),
        MatchingError::RaggedDescriptors { len: 3, dim: 2 }
    );
    assert_eq!(PreparedDescriptors::new(&[], 0).unwrap_err(), MatchingError::ZeroDimension);
    let empty = PreparedDescriptors::new(&[], 128).unwrap();
    let one = PreparedDescriptors::new(&[7u8; 128], 128).unwrap();
    assert!(match_descriptors(&empty, &one, &SiftMatchingOptions::default()).is_empty());
    assert!(match_descriptors(&one, &empty, &SiftMatchingOptions::default()).is_empty());
}

#[test]
fn kernel_names_parse() {
    assert_eq!(Kernel::from_name("avx2"), Some(Kernel::Avx2));
    assert_eq!(Kernel::from_name(" AVX512VNNI "), Some(Kernel::Avx512Vnni));
    assert_eq!(Kernel::from_name("vnni"), Some(Kernel::Avx512Vnni));
    assert_eq!(Kernel::from_name("amx"), Some(Kernel::Amx));
    assert_eq!(Kernel::from_name("scalar"), Some(Kernel::Scalar));
    assert_eq!(Kernel::from_name("sse2"), None);
}
