//! Inverted-file (IVF) descriptor search: the matcher's fused kernels run only on the candidate
//! pairs of an inverted index, the way COLMAP's default CPU matcher restricts its search (a FAISS
//! `IndexIVFFlat` per image, `feature/index.cc`: `4·√n` lists, 4 probes; approximate).
//!
//! * **Codebook.** One set of `nlist` centroids per matching run, trained by spherical k-means
//!   ([`Codebook::train`], seeded) on descriptors sampled from all images. Centroids live in the
//!   geometry the matcher ranks by: dot products, each centroid the rounded mean direction scaled
//!   to the SIFT norm 512.
//! * **Lists.** Every descriptor is a *member* of the list of its nearest centroid (largest dot
//!   product) and, as a *query*, probes its `num_probes` nearest lists ([`IndexedDescriptors`]),
//!   computed once per image. Because the codebook is shared, the lists of two images
//!   correspond, and nothing of the index is rebuilt per pair.
//! * **Search** ([`match_indexed`]). `(i, j)` is a candidate when `j`'s list is among `i`'s
//!   probes. Per list, the exact kernel computes the block of queries probing it against its
//!   members: each query's best two are merged over its probed lists (disjoint sets, so
//!   [`Top2::merge`] applies), and each member's best two come from the one block of its list.
//!   COLMAP's distance, ratio and cross check then decide exactly as in
//!   [`super::match_descriptors`], over the candidates instead of all pairs.
//!
//! With `num_probes = nlist` every pair is a candidate and the matches equal the exact matcher's
//! (tested); with fewer probes a match is missed when the true nearest neighbour (or the true
//! second nearest, which makes the ratio test more lenient) sits in a list that was not probed.
//! The work per pair is about `num_probes / nlist` of the exact matcher's.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::kernels;
use super::top2::{Top2, NO_INDEX};
use super::{check_rows, ColumnTop2, Kernel, MatchingError, PreparedDescriptors, SiftMatchingOptions};

/// SIFT descriptors are normalised to this L2 norm before the byte conversion; centroids are
/// scaled to it too, so a centroid's dot products are on the descriptors' scale.
const DESCRIPTOR_NORM: f64 = 512.0;

/// The kernels' row side is swept in blocks of this many rows (the largest row block of any
/// kernel: AMX handles 32 rows at once; prepared descriptors are padded further, to 64).
const SEGMENT_PAD: usize = 32;

/// Upper bound of `num_probes` (a query probing more lists than this is better served by the
/// exact matcher).
pub const MAX_PROBES: usize = 64;

/// Options of the inverted-file search (`[matching] search = "ivf"`).
#[derive(Debug, Clone, PartialEq)]
pub struct IvfOptions {
    /// Mean members per list: `nlist = round(mean descriptors per image / list_size)`.
    pub list_size: usize,
    /// Lists probed per query descriptor.
    pub num_probes: usize,
    /// k-means iterations of the codebook.
    pub iterations: usize,
    /// Training descriptors per list (sampled over all images).
    pub samples_per_list: usize,
}

impl Default for IvfOptions {
    fn default() -> Self {
        Self { list_size: 64, num_probes: 10, iterations: 10, samples_per_list: 64 }
    }
}

impl IvfOptions {
    /// The number of lists for images of `mean_descriptors` descriptors on average.
    pub fn num_lists(&self, mean_descriptors: f64) -> usize {
        ((mean_descriptors / self.list_size.max(1) as f64).round() as usize).max(1)
    }
}

/// `nlist` centroids (u8 values held as i16 rows, the layout the scoring loop reads).
#[derive(Debug, Clone, PartialEq)]
pub struct Codebook {
    dim: usize,
    centroids: Vec<i16>,
}

impl Codebook {
    /// Spherical k-means on `samples` (row-major `n × dim` bytes): `nlist` distinct samples,
    /// chosen with `seed`, start; each iteration assigns every sample to its largest dot product
    /// and sets each centroid to `round(512 · s / |s|)` (clamped to a byte) of the sum `s` of its
    /// members; a list left empty keeps its centroid. Stops early when no assignment changes.
    /// `nlist` is clamped to the number of samples.
    pub fn train(
        samples: &[u8],
        dim: usize,
        nlist: usize,
        iterations: usize,
        seed: u64,
    ) -> Result<Self, MatchingError> {
        check_rows(samples, dim)?;
        let n = samples.len() / dim;
        let nlist = nlist.clamp(1, n.max(1));
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut centroids = vec![0i16; nlist * dim];
        if n > 0 {
            let mut chosen = rand::seq::index::sample(&mut rng, n, nlist).into_vec();
            chosen.sort_unstable();
            for (c, &i) in chosen.iter().enumerate() {
                for k in 0..dim {
                    centroids[c * dim + k] = samples[i * dim + k] as i16;
                }
            }
        }
        let mut book = Codebook { dim, centroids };
        let rows: Vec<Vec<i16>> = samples.chunks_exact(dim).map(|r| r.iter().map(|&v| v as i16).collect()).collect();
        let mut assignment: Vec<u32> = vec![u32::MAX; n];
        for _ in 0..iterations {
            let next: Vec<u32> = rows
                .par_iter()
                .map_init(
                    || vec![0i32; nlist],
                    |scores, row| {
                        let mut best = [0u32];
                        book.nearest(row, scores, &mut best);
                        best[0]
                    },
                )
                .collect();
            if next == assignment {
                break;
            }
            assignment = next;
            let mut sums = vec![0f64; nlist * dim];
            for (row, &c) in samples.chunks_exact(dim).zip(&assignment) {
                for (s, &v) in sums[c as usize * dim..][..dim].iter_mut().zip(row) {
                    *s += v as f64;
                }
            }
            for (c, sum) in sums.chunks_exact(dim).enumerate() {
                let norm = sum.iter().map(|s| s * s).sum::<f64>().sqrt();
                if norm > 0.0 {
                    for (dst, s) in book.centroids[c * dim..][..dim].iter_mut().zip(sum) {
                        *dst = (DESCRIPTOR_NORM * s / norm).round().min(255.0) as i16;
                    }
                }
            }
        }
        Ok(book)
    }

    /// The codebook of a matching run: `options.num_lists(mean_descriptors)` lists trained on
    /// `samples_per_list` descriptors per list, drawn evenly from `images` (row-major `dim`-byte
    /// descriptors of each image; every `k`-th row of each, the same share from every image).
    pub fn train_on_images(
        images: &[&[u8]],
        dim: usize,
        mean_descriptors: f64,
        options: &IvfOptions,
        seed: u64,
    ) -> Result<Self, MatchingError> {
        if dim == 0 {
            return Err(MatchingError::ZeroDimension);
        }
        let nlist = options.num_lists(mean_descriptors);
        let per_image = (options.samples_per_list * nlist).div_ceil(images.len().max(1)).max(1);
        let mut samples = Vec::with_capacity(per_image * images.len() * dim);
        for d in images {
            check_rows(d, dim)?;
            let n = d.len() / dim;
            for i in (0..n).step_by((n / per_image).max(1)).take(per_image) {
                samples.extend_from_slice(&d[i * dim..][..dim]);
            }
        }
        Self::train(&samples, dim, nlist, options.iterations, seed)
    }

    pub fn num_lists(&self) -> usize {
        self.centroids.len() / self.dim
    }

    /// The lists a descriptor probes when `num_probes` are asked for: at least 1, at most every
    /// list and at most [`MAX_PROBES`].
    pub fn probes(&self, num_probes: usize) -> usize {
        num_probes.clamp(1, self.num_lists().min(MAX_PROBES))
    }

    pub fn dim(&self) -> usize {
        self.dim
    }

    /// The `out.len()` lists of largest dot product with `row` (widened to i16), best first;
    /// equal scores rank the lower list first. `scores` is scratch of `num_lists()` entries.
    fn nearest(&self, row: &[i16], scores: &mut [i32], out: &mut [u32]) {
        score_all(&self.centroids, row, scores);
        // Insertion into `out` kept sorted by score (descending; a later list never displaces an
        // equal score, so ties rank the lower list first).
        let k = out.len().min(scores.len());
        let mut top_scores = [i32::MIN; MAX_PROBES];
        let mut len = 0;
        for (c, &s) in scores.iter().enumerate() {
            if len == k && s <= top_scores[k - 1] {
                continue;
            }
            let mut at = len.min(k - 1);
            if len < k {
                len += 1;
            }
            while at > 0 && top_scores[at - 1] < s {
                top_scores[at] = top_scores[at - 1];
                out[at] = out[at - 1];
                at -= 1;
            }
            top_scores[at] = s;
            out[at] = c as u32;
        }
    }
}

/// Dot products of `row` with every centroid row of `centroids`.
fn score_all(centroids: &[i16], row: &[i16], out: &mut [i32]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2 (checked just above).
        unsafe { score_all_avx2(centroids, row, out) };
        return;
    }
    score_all_portable(centroids, row, out);
}

/// `vpmaddwd` over 16 dimensions at a time (exact, as [`score_all_portable`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn score_all_avx2(centroids: &[i16], row: &[i16], out: &mut [i32]) {
    use std::arch::x86_64::*;
    let dim = row.len();
    if !dim.is_multiple_of(16) {
        score_all_portable(centroids, row, out);
        return;
    }
    for (dst, c) in out.iter_mut().zip(centroids.chunks_exact(dim)) {
        let mut acc = _mm256_setzero_si256();
        for v in 0..dim / 16 {
            let x = _mm256_loadu_si256(row.as_ptr().add(16 * v) as *const __m256i);
            let y = _mm256_loadu_si256(c.as_ptr().add(16 * v) as *const __m256i);
            acc = _mm256_add_epi32(acc, _mm256_madd_epi16(x, y));
        }
        let s = _mm_add_epi32(_mm256_castsi256_si128(acc), _mm256_extracti128_si256::<1>(acc));
        let s = _mm_add_epi32(s, _mm_shuffle_epi32::<0b01_00_11_10>(s));
        let s = _mm_add_epi32(s, _mm_shuffle_epi32::<0b10_11_00_01>(s));
        *dst = _mm_cvtsi128_si32(s);
    }
}

/// Products of two bytes fit i16 inputs exactly and sum in i32 (128 · 255² < 2³¹); the loop is
/// written for the compiler to vectorise (`pmaddwd`).
#[inline(always)]
fn score_all_portable(centroids: &[i16], row: &[i16], out: &mut [i32]) {
    for (dst, c) in out.iter_mut().zip(centroids.chunks_exact(row.len())) {
        *dst = c.iter().zip(row).map(|(&x, &y)| x as i32 * y as i32).sum();
    }
}

/// The members of one list in one image: prepared for the kernel, with their descriptor indices
/// (increasing).
#[derive(Debug, Clone)]
struct MemberList {
    prepared: PreparedDescriptors,
    index: Vec<u32>,
}

/// One image's descriptors in the inverted index of a [`Codebook`]: per list its members
/// (prepared as the database side), and per list the descriptors that probe it (the query side,
/// gathered per pair from `raw` so that the `num_probes`-fold copy is never held per image).
#[derive(Debug, Clone)]
pub struct IndexedDescriptors {
    kernel: Kernel,
    num: usize,
    dim: usize,
    raw: Vec<u8>,
    members: Vec<Option<MemberList>>,
    /// Rows probing list `l`: `probing[probing_offsets[l]..probing_offsets[l + 1]]`, increasing.
    probing_offsets: Vec<u32>,
    probing: Vec<u32>,
}

impl IndexedDescriptors {
    /// Indexes row-major `descriptors` (`n × dim` bytes) for the fastest kernel of this CPU.
    pub fn new(descriptors: &[u8], dim: usize, codebook: &Codebook, num_probes: usize) -> Result<Self, MatchingError> {
        Self::with_kernel(descriptors, dim, codebook, num_probes, Kernel::detect())
    }

    pub fn with_kernel(
        descriptors: &[u8],
        dim: usize,
        codebook: &Codebook,
        num_probes: usize,
        kernel: Kernel,
    ) -> Result<Self, MatchingError> {
        check_rows(descriptors, dim)?;
        if dim != codebook.dim {
            return Err(MatchingError::DimensionMismatch(dim, codebook.dim));
        }
        if !kernel.is_available() {
            return Err(MatchingError::KernelUnavailable(kernel));
        }
        let nlist = codebook.num_lists();
        let probes = codebook.probes(num_probes);
        let num = descriptors.len() / dim;
        // Nearest lists of every descriptor, best first (the first one is its own list).
        let mut nearest = vec![0u32; num * probes];
        nearest.par_chunks_exact_mut(probes).zip(descriptors.par_chunks_exact(dim)).for_each_init(
            || (vec![0i32; nlist], vec![0i16; dim]),
            |(scores, row16), (out, row)| {
                for (d, &v) in row16.iter_mut().zip(row) {
                    *d = v as i16;
                }
                codebook.nearest(row16, scores, out);
            },
        );
        let mut member_rows: Vec<Vec<u32>> = vec![Vec::new(); nlist];
        let mut probing_rows: Vec<Vec<u32>> = vec![Vec::new(); nlist];
        for (i, lists) in nearest.chunks_exact(probes).enumerate() {
            member_rows[lists[0] as usize].push(i as u32);
            for &l in lists {
                probing_rows[l as usize].push(i as u32);
            }
        }
        let members = member_rows
            .into_par_iter()
            .map(|index| -> Result<Option<MemberList>, MatchingError> {
                if index.is_empty() {
                    return Ok(None);
                }
                let mut rows = Vec::with_capacity(index.len() * dim);
                for &i in &index {
                    rows.extend_from_slice(&descriptors[i as usize * dim..][..dim]);
                }
                Ok(Some(MemberList { prepared: PreparedDescriptors::with_kernel(&rows, dim, kernel)?, index }))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let mut probing_offsets = Vec::with_capacity(nlist + 1);
        let mut probing = Vec::with_capacity(num * probes);
        probing_offsets.push(0);
        for rows in probing_rows {
            probing.extend(rows);
            probing_offsets.push(probing.len() as u32);
        }
        Ok(IndexedDescriptors { kernel, num, dim, raw: descriptors.to_vec(), members, probing_offsets, probing })
    }

    /// Number of descriptors.
    pub fn len(&self) -> usize {
        self.num
    }

    pub fn is_empty(&self) -> bool {
        self.num == 0
    }

    pub fn kernel(&self) -> Kernel {
        self.kernel
    }

    fn probing(&self, list: usize) -> &[u32] {
        &self.probing[self.probing_offsets[list] as usize..self.probing_offsets[list + 1] as usize]
    }
}

/// Matches `a` (queries) against `b` over the candidates of the inverted index (module
/// documentation); returns `(index in a, index in b)` in increasing `index in a`, decided as
/// [`super::match_descriptors`] decides. Both must be indexed with the same codebook (equal list
/// counts); the kernel is `b`'s.
///
/// Per list, the kernel's row side is `b`'s members (prepared once per image) and its column
/// side the rows of `a` probing the list, gathered and packed here: the long side of each block
/// is then the packed one, which the kernels sweep fastest.
pub fn match_indexed(a: &IndexedDescriptors, b: &IndexedDescriptors, options: &SiftMatchingOptions) -> Vec<[u32; 2]> {
    if a.dim != b.dim || a.is_empty() || b.is_empty() || a.members.len() != b.members.len() {
        return Vec::new();
    }
    let dim = a.dim;
    let lists: Vec<usize> =
        (0..b.members.len()).filter(|&l| b.members[l].is_some() && !a.probing(l).is_empty()).collect();
    // Per list: the best two of each member of `b` over the probing rows of `a` (rows of the
    // block) and the best two of each probing row over the members (columns of the block).
    let blocks: Vec<(Vec<Top2>, ColumnTop2)> = lists
        .par_iter()
        .map(|&l| {
            let members = b.members[l].as_ref().expect("lists with members only");
            let probing = a.probing(l);
            let rows = probing.iter().map(|&i| &a.raw[i as usize * dim..][..dim]);
            let queries = PreparedDescriptors::from_rows(rows, probing.len(), dim, b.kernel, false);
            let mut rows = vec![Top2::EMPTY; members.index.len().div_ceil(SEGMENT_PAD) * SEGMENT_PAD];
            let mut cols = ColumnTop2::new(queries.rows_padded);
            kernels::sweep(b.kernel, &members.prepared, &queries, 0, &mut rows, &mut cols);
            (rows, cols)
        })
        .collect();
    let mut row_best = vec![Top2::EMPTY; a.num];
    let mut col_best = vec![Top2::EMPTY; b.num];
    for (&l, (rows, cols)) in lists.iter().zip(blocks) {
        let members = b.members[l].as_ref().expect("lists with members only");
        let probing = a.probing(l);
        for (&j, t) in members.index.iter().zip(rows) {
            if t.index != NO_INDEX {
                col_best[j as usize] = Top2 { index: probing[t.index as usize], ..t };
            }
        }
        for (c, &i) in probing.iter().enumerate() {
            let t = cols.get(c);
            if t.index != NO_INDEX {
                let t = Top2 { index: members.index[t.index as usize], ..t };
                row_best[i as usize] = row_best[i as usize].merge(t);
            }
        }
    }
    let (ratio, dist) = (options.max_ratio as f32, options.max_distance as f32);
    let mut out = Vec::new();
    for (i, row) in row_best.iter().enumerate() {
        let Some(j) = row.decide(ratio, dist) else { continue };
        if options.cross_check && col_best[j as usize].decide(ratio, dist) != Some(i as u32) {
            continue;
        }
        out.push([i as u32, j]);
        if out.len() == options.max_num_matches {
            break;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use rand::Rng;

    use super::super::tests::{perturbed, sift_like, KERNELS};
    use super::super::{match_descriptors, match_descriptors_reference};
    use super::*;

    fn kernels() -> Vec<Kernel> {
        KERNELS.into_iter().filter(|k| k.is_available()).collect()
    }

    #[test]
    fn probing_every_list_equals_the_exact_matcher() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let dim = 128;
        let a = sift_like(&mut rng, 700, dim);
        let b = perturbed(&mut rng, &a, dim, 650, 6);
        let mut samples = a.clone();
        samples.extend_from_slice(&b);
        let book = Codebook::train(&samples, dim, 9, 10, 3).unwrap();
        assert_eq!(book.num_lists(), 9);
        for cross_check in [true, false] {
            let options = SiftMatchingOptions { cross_check, ..Default::default() };
            let expected = match_descriptors_reference(&a, &b, dim, &options);
            assert!(expected.len() > 150, "too few matches ({}) to exercise the test", expected.len());
            for kernel in kernels() {
                let ia = IndexedDescriptors::with_kernel(&a, dim, &book, 9, kernel).unwrap();
                let ib = IndexedDescriptors::with_kernel(&b, dim, &book, 9, kernel).unwrap();
                assert_eq!(match_indexed(&ia, &ib, &options), expected, "kernel {kernel:?}, cross check {cross_check}");
            }
        }
    }

    /// Descriptors drawn around a few hundred "scene points", as images of one scene are.
    fn clustered(rng: &mut ChaCha8Rng, points: &[u8], dim: usize, n: usize, noise: i32) -> Vec<u8> {
        let num_points = points.len() / dim;
        let mut out = Vec::with_capacity(n * dim);
        for _ in 0..n {
            let p = rng.random_range(0..num_points);
            out.extend(
                points[p * dim..][..dim]
                    .iter()
                    .map(|&v| (v as i32 + rng.random_range(-noise..=noise)).clamp(0, 255) as u8),
            );
        }
        out
    }

    #[test]
    fn a_few_probes_find_nearly_all_exact_matches_with_far_less_work() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let dim = 128;
        let points = sift_like(&mut rng, 3000, dim);
        let a = clustered(&mut rng, &points, dim, 2500, 8);
        let b = clustered(&mut rng, &points, dim, 2500, 8);
        let mut samples = a.clone();
        samples.extend_from_slice(&b);
        let options = IvfOptions::default();
        let nlist = options.num_lists(2500.0);
        assert_eq!(nlist, 39);
        let book = Codebook::train(&samples, dim, nlist, options.iterations, 5).unwrap();
        let ia = IndexedDescriptors::new(&a, dim, &book, 4).unwrap();
        let ib = IndexedDescriptors::new(&b, dim, &book, 4).unwrap();
        let exact = match_descriptors(
            &PreparedDescriptors::new(&a, dim).unwrap(),
            &PreparedDescriptors::new(&b, dim).unwrap(),
            &SiftMatchingOptions::default(),
        );
        let found = match_indexed(&ia, &ib, &SiftMatchingOptions::default());
        let exact_set: std::collections::HashSet<[u32; 2]> = exact.iter().copied().collect();
        let common = found.iter().filter(|m| exact_set.contains(*m)).count();
        assert!(exact.len() > 500, "too few exact matches ({})", exact.len());
        assert!(common as f64 >= 0.95 * exact.len() as f64, "{common} of {} exact matches found", exact.len());
        assert!(
            found.len() as f64 <= 1.03 * exact.len() as f64,
            "{} matches against {} exact",
            found.len(),
            exact.len()
        );
        // The candidate pairs are a fraction of all pairs.
        let candidates: usize =
            (0..nlist).map(|l| ia.probing(l).len() * ib.members[l].as_ref().map_or(0, |m| m.index.len())).sum();
        assert!(candidates * 3 < 2500 * 2500, "{candidates} candidates of {}", 2500 * 2500);
    }

    #[test]
    fn vector_and_portable_scores_agree() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        for dim in [128usize, 20] {
            let centroids: Vec<i16> = (0..7 * dim).map(|_| rng.random_range(0..=255)).collect();
            let row: Vec<i16> = (0..dim).map(|_| rng.random_range(0..=255)).collect();
            let (mut fast, mut portable) = (vec![0; 7], vec![0; 7]);
            score_all(&centroids, &row, &mut fast);
            score_all_portable(&centroids, &row, &mut portable);
            assert_eq!(fast, portable, "dim {dim}");
        }
    }

    #[test]
    fn the_codebook_is_a_function_of_its_seed() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let samples = sift_like(&mut rng, 400, 128);
        let one = Codebook::train(&samples, 128, 12, 5, 9).unwrap();
        assert_eq!(one, Codebook::train(&samples, 128, 12, 5, 9).unwrap());
        assert_ne!(one, Codebook::train(&samples, 128, 12, 5, 10).unwrap());
        // More lists than samples: one list per sample.
        assert_eq!(Codebook::train(&samples[..5 * 128], 128, 12, 5, 9).unwrap().num_lists(), 5);
    }

    #[test]
    fn bad_shapes_are_errors() {
        let book = Codebook::train(&[1u8; 4 * 8], 8, 2, 3, 0).unwrap();
        assert_eq!(
            Codebook::train(&[1u8; 10], 8, 2, 3, 0).unwrap_err(),
            MatchingError::RaggedDescriptors { len: 10, dim: 8 }
        );
        assert_eq!(
            IndexedDescriptors::new(&[1u8; 16], 4, &book, 1).unwrap_err(),
            MatchingError::DimensionMismatch(4, 8)
        );
        // No descriptors: an empty index that matches nothing.
        let empty = IndexedDescriptors::new(&[], 8, &book, 1).unwrap();
        let other = IndexedDescriptors::new(&[1u8; 16], 8, &book, 1).unwrap();
        assert!(match_indexed(&empty, &other, &SiftMatchingOptions::default()).is_empty());
    }
}
