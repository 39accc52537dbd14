//! AVX-512 VNNI kernel.
//!
//! `vpdpbusd` multiplies unsigned bytes by signed bytes. SIFT bytes go up to 255, so the database
//! side is stored shifted, `b − 128 ∈ [−128, 127]`, and the exact dot product is recovered as
//! `a·b = a·(b − 128) + 128·Σa` (the per-row correction initialises the accumulators).
//!
//! Layout of the database side: tiles of 16 descriptors; per tile and group `g` of 4 dimensions
//! one 64-byte vector `[descriptor 0: b[4g..4g+4] − 128, descriptor 1: ..., ..., descriptor 15]`,
//! so one `vpdpbusd` with 4 broadcast query bytes advances 16 dot products by 4 dimensions.
//! Register block: `R` query rows × `C` tiles of accumulators; the best-two reductions for rows
//! (lane-wise, columns interleaved by 16) and columns (one lane per column) follow each block.

use std::arch::x86_64::*;

use super::super::top2::Top2;
use super::super::{Align64, ColumnTop2, PreparedDescriptors};

/// Query rows per register block.
const R: usize = 4;
/// Tiles of 16 database descriptors per register block.
const C: usize = 4;
const LANES: usize = 16;

pub(super) fn pack(p: &mut PreparedDescriptors) {
    let k4 = p.dim_padded / 4;
    let tiles = p.rows_padded / LANES;
    let mut packed = vec![Align64([0; 64]); tiles * k4];
    for t in 0..tiles {
        for g in 0..k4 {
            let v = &mut packed[t * k4 + g].0;
            for c in 0..LANES {
                let row = &p.raw[(t * LANES + c) * p.dim_padded..][..p.dim_padded];
                for q in 0..4 {
                    v[c * 4 + q] = (row[4 * g + q] as i32 - 128) as i8 as u8;
                }
            }
        }
    }
    p.packed = packed;
    p.bias = p.raw.chunks_exact(p.dim_padded).map(|r| 128 * r.iter().map(|&x| x as i32).sum::<i32>()).collect();
}

/// COLMAP's best-two update on 16 lanes: `second = max(second, min(d, best))`, `best = max`,
/// the index replaced only where `d > best` (first occurrence wins).
#[inline(always)]
unsafe fn update(best: &mut __m512i, second: &mut __m512i, index: &mut __m512i, d: __m512i, d_index: __m512i) {
    let gt = _mm512_cmpgt_epi32_mask(d, *best);
    *index = _mm512_mask_mov_epi32(*index, gt, d_index);
    *second = _mm512_max_epi32(*second, _mm512_min_epi32(d, *best));
    *best = _mm512_max_epi32(*best, d);
}

#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
pub(super) unsafe fn sweep(
    a: &PreparedDescriptors,
    b: &PreparedDescriptors,
    row_begin: usize,
    out: &mut [Top2],
    cols: &mut ColumnTop2,
) {
    debug_assert!(out.len() % R == 0 && b.rows_padded % (LANES * C) == 0);
    let k4 = a.dim_padded / 4;
    let tiles = b.rows_padded / LANES;
    let bp = b.packed.as_ptr() as *const __m512i;
    let lane = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
    let cb = cols.best.as_mut_ptr();
    let cs = cols.second.as_mut_ptr();
    let ci = cols.index.as_mut_ptr();
    for rg in (0..out.len()).step_by(R) {
        let r0 = row_begin + rg;
        let mut rbest = [_mm512_setzero_si512(); R];
        let mut rsecond = [_mm512_setzero_si512(); R];
        let mut rindex = [_mm512_set1_epi32(-1); R];
        let arow: [*const u8; R] = std::array::from_fn(|r| a.raw.as_ptr().add((r0 + r) * a.dim_padded));
        let bias: [__m512i; R] = std::array::from_fn(|r| _mm512_set1_epi32(a.bias[r0 + r]));
        let rid: [__m512i; R] = std::array::from_fn(|r| _mm512_set1_epi32((r0 + r) as i32));
        for tg in (0..tiles).step_by(C) {
            let mut acc = [[_mm512_setzero_si512(); C]; R];
            for r in 0..R {
                for c in 0..C {
                    acc[r][c] = bias[r];
                }
            }
            let tp = bp.add(tg * k4);
            for g in 0..k4 {
                let bv: [__m512i; C] = std::array::from_fn(|c| _mm512_load_si512(tp.add(c * k4 + g)));
                for r in 0..R {
                    let av = _mm512_set1_epi32(std::ptr::read_unaligned(arow[r].add(4 * g) as *const i32));
                    for c in 0..C {
                        acc[r][c] = _mm512_dpbusd_epi32(acc[r][c], av, bv[c]);
                    }
                }
            }
            for c in 0..C {
                let col0 = (tg + c) * LANES;
                let cidx = _mm512_add_epi32(lane, _mm512_set1_epi32(col0 as i32));
                for r in 0..R {
                    update(&mut rbest[r], &mut rsecond[r], &mut rindex[r], acc[r][c], cidx);
                }
                let mut b_ = _mm512_loadu_si512(cb.add(col0) as *const __m512i);
                let mut s_ = _mm512_loadu_si512(cs.add(col0) as *const __m512i);
                let mut i_ = _mm512_loadu_si512(ci.add(col0) as *const __m512i);
                for r in 0..R {
                    update(&mut b_, &mut s_, &mut i_, acc[r][c], rid[r]);
                }
                _mm512_storeu_si512(cb.add(col0) as *mut __m512i, b_);
                _mm512_storeu_si512(cs.add(col0) as *mut __m512i, s_);
                _mm512_storeu_si512(ci.add(col0) as *mut __m512i, i_);
            }
        }
        for r in 0..R {
            let (mut vb, mut vs, mut vi) = ([0i32; LANES], [0i32; LANES], [0i32; LANES]);
            _mm512_storeu_si512(vb.as_mut_ptr() as *mut __m512i, rbest[r]);
            _mm512_storeu_si512(vs.as_mut_ptr() as *mut __m512i, rsecond[r]);
            _mm512_storeu_si512(vi.as_mut_ptr() as *mut __m512i, rindex[r]);
            out[rg + r] = (0..LANES)
                .map(|l| Top2 { best: vb[l], second: vs[l], index: vi[l] as u32 })
                .fold(Top2::EMPTY, Top2::merge);
        }
    }
}
