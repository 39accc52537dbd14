//! AVX2 kernel (CPUs without AVX-512 VNNI).
//!
//! Descriptors are widened to i16 and multiplied with `vpmaddwd` (`a0·b0 + a1·b1` per 32-bit
//! lane, exact: 2·255² < 2³¹). Database layout: tiles of 8 descriptors; per tile and pair `p` of
//! dimensions one 32-byte vector `[descriptor 0: b[2p], b[2p+1], descriptor 1: ..., ...]` of i16.
//! The query side is stored as `a[2p] | a[2p+1] << 16` per pair, ready to broadcast.

use std::arch::x86_64::*;

use super::super::top2::Top2;
use super::super::{Align64, ColumnTop2, PreparedDescriptors};

const R: usize = 4;
const C: usize = 2;
const LANES: usize = 8;

/// The i16 pair `(row[2q], row[2q + 1])` as one 32-bit word.
#[inline(always)]
fn pair_word(row: &[u8], q: usize) -> u32 {
    (row[2 * q] as u32) | ((row[2 * q + 1] as u32) << 16)
}

pub(super) fn pack(p: &mut PreparedDescriptors, query_side: bool) {
    let k2 = p.dim_padded / 2;
    let tiles = p.rows_padded / LANES;
    // Two 32-byte vectors (8 words each) per 64-byte block; k2 is even because dim_padded is a
    // multiple of 4. Vector `t·k2 + q` holds descriptor `c` of tile `t` in word `c`.
    let mut packed = vec![Align64([0; 64]); tiles * k2 / 2];
    let words = super::packed_words(&mut packed);
    // SAFETY: a PreparedDescriptors of this kernel exists only on CPUs with AVX2; `raw` holds
    // `tiles · LANES` rows of `dim_padded` bytes and `words` `tiles · k2 · LANES` words.
    unsafe { pack_tiles(&p.raw, p.dim_padded, tiles, words) };
    p.packed = packed;
    // Query side: the i16 pairs as i32 words (reuses the `bias` buffer, unused by this kernel).
    if query_side {
        p.bias =
            p.raw.chunks_exact(p.dim_padded).flat_map(|row| (0..k2).map(move |q| pair_word(row, q) as i32)).collect();
    }
}

/// The database layout, 8 pairs of dimensions at a time: the 8 rows' next 16 bytes widened to
/// i16 (8 words each) and transposed 8 × 8, so that vector `q` holds word `q` of all 8 rows.
#[target_feature(enable = "avx2")]
unsafe fn pack_tiles(raw: &[u8], dim_padded: usize, tiles: usize, words: &mut [u32]) {
    let k2 = dim_padded / 2;
    assert!(raw.len() >= tiles * LANES * dim_padded && words.len() >= tiles * k2 * LANES);
    let blocks = k2 / 8;
    for t in 0..tiles {
        let tile = &raw[t * LANES * dim_padded..][..LANES * dim_padded];
        for qb in 0..blocks {
            let v: [__m256i; 8] = std::array::from_fn(|c| {
                _mm256_cvtepu8_epi16(_mm_loadu_si128(tile.as_ptr().add(c * dim_padded + 16 * qb) as *const __m128i))
            });
            let t0 = _mm256_unpacklo_epi32(v[0], v[1]);
            let t1 = _mm256_unpackhi_epi32(v[0], v[1]);
            let t2 = _mm256_unpacklo_epi32(v[2], v[3]);
            let t3 = _mm256_unpackhi_epi32(v[2], v[3]);
            let t4 = _mm256_unpacklo_epi32(v[4], v[5]);
            let t5 = _mm256_unpackhi_epi32(v[4], v[5]);
            let t6 = _mm256_unpacklo_epi32(v[6], v[7]);
            let t7 = _mm256_unpackhi_epi32(v[6], v[7]);
            let u0 = _mm256_unpacklo_epi64(t0, t2);
            let u1 = _mm256_unpackhi_epi64(t0, t2);
            let u2 = _mm256_unpacklo_epi64(t1, t3);
            let u3 = _mm256_unpackhi_epi64(t1, t3);
            let u4 = _mm256_unpacklo_epi64(t4, t6);
            let u5 = _mm256_unpackhi_epi64(t4, t6);
            let u6 = _mm256_unpacklo_epi64(t5, t7);
            let u7 = _mm256_unpackhi_epi64(t5, t7);
            let out = [
                _mm256_permute2x128_si256(u0, u4, 0x20),
                _mm256_permute2x128_si256(u1, u5, 0x20),
                _mm256_permute2x128_si256(u2, u6, 0x20),
                _mm256_permute2x128_si256(u3, u7, 0x20),
                _mm256_permute2x128_si256(u0, u4, 0x31),
                _mm256_permute2x128_si256(u1, u5, 0x31),
                _mm256_permute2x128_si256(u2, u6, 0x31),
                _mm256_permute2x128_si256(u3, u7, 0x31),
            ];
            for (j, o) in out.into_iter().enumerate() {
                _mm256_storeu_si256(words.as_mut_ptr().add((t * k2 + 8 * qb + j) * LANES) as *mut __m256i, o);
            }
        }
        for q in 8 * blocks..k2 {
            for c in 0..LANES {
                words[(t * k2 + q) * LANES + c] = pair_word(&tile[c * dim_padded..][..dim_padded], q);
            }
        }
    }
}

#[inline(always)]
unsafe fn update(best: &mut __m256i, second: &mut __m256i, index: &mut __m256i, d: __m256i, d_index: __m256i) {
    let gt = _mm256_cmpgt_epi32(d, *best);
    *index = _mm256_blendv_epi8(*index, d_index, gt);
    *second = _mm256_max_epi32(*second, _mm256_min_epi32(d, *best));
    *best = _mm256_max_epi32(*best, d);
}

#[target_feature(enable = "avx2")]
pub(super) unsafe fn sweep(
    a: &PreparedDescriptors,
    b: &PreparedDescriptors,
    row_begin: usize,
    out: &mut [Top2],
    cols: &mut ColumnTop2,
) {
    debug_assert!(out.len().is_multiple_of(R) && b.rows_padded.is_multiple_of(LANES * C));
    let k2 = a.dim_padded / 2;
    let tiles = b.rows_padded / LANES;
    let bp = b.packed.as_ptr() as *const __m256i;
    let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    let cb = cols.best.as_mut_ptr();
    let cs = cols.second.as_mut_ptr();
    let ci = cols.index.as_mut_ptr();
    for rg in (0..out.len()).step_by(R) {
        let r0 = row_begin + rg;
        let mut rbest = [_mm256_setzero_si256(); R];
        let mut rsecond = [_mm256_setzero_si256(); R];
        let mut rindex = [_mm256_set1_epi32(-1); R];
        let arow: [*const i32; R] = std::array::from_fn(|r| a.bias.as_ptr().add((r0 + r) * k2));
        let rid: [__m256i; R] = std::array::from_fn(|r| _mm256_set1_epi32((r0 + r) as i32));
        for tg in (0..tiles).step_by(C) {
            let mut acc = [[_mm256_setzero_si256(); C]; R];
            let tp = bp.add(tg * k2);
            for q in 0..k2 {
                let bv: [__m256i; C] = std::array::from_fn(|c| _mm256_load_si256(tp.add(c * k2 + q)));
                for r in 0..R {
                    let av = _mm256_set1_epi32(*arow[r].add(q));
                    for c in 0..C {
                        acc[r][c] = _mm256_add_epi32(acc[r][c], _mm256_madd_epi16(av, bv[c]));
                    }
                }
            }
            for c in 0..C {
                let col0 = (tg + c) * LANES;
                let cidx = _mm256_add_epi32(lane, _mm256_set1_epi32(col0 as i32));
                for r in 0..R {
                    update(&mut rbest[r], &mut rsecond[r], &mut rindex[r], acc[r][c], cidx);
                }
                let mut b_ = _mm256_loadu_si256(cb.add(col0) as *const __m256i);
                let mut s_ = _mm256_loadu_si256(cs.add(col0) as *const __m256i);
                let mut i_ = _mm256_loadu_si256(ci.add(col0) as *const __m256i);
                for r in 0..R {
                    update(&mut b_, &mut s_, &mut i_, acc[r][c], rid[r]);
                }
                _mm256_storeu_si256(cb.add(col0) as *mut __m256i, b_);
                _mm256_storeu_si256(cs.add(col0) as *mut __m256i, s_);
                _mm256_storeu_si256(ci.add(col0) as *mut __m256i, i_);
            }
        }
        for r in 0..R {
            let (mut vb, mut vs, mut vi) = ([0i32; LANES], [0i32; LANES], [0i32; LANES]);
            _mm256_storeu_si256(vb.as_mut_ptr() as *mut __m256i, rbest[r]);
            _mm256_storeu_si256(vs.as_mut_ptr() as *mut __m256i, rsecond[r]);
            _mm256_storeu_si256(vi.as_mut_ptr() as *mut __m256i, rindex[r]);
            out[rg + r] = (0..LANES)
                .map(|l| Top2 { best: vb[l], second: vs[l], index: vi[l] as u32 })
                .fold(Top2::EMPTY, Top2::merge);
        }
    }
}
