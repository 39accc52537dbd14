//! AVX-512 VNNI kernel.
//!
//! `vpdpbusd` multiplies unsigned bytes by signed bytes. SIFT bytes go up to 255, so the database
//! side is stored shifted, `b − 128 ∈ [−128, 127]`, and the exact dot product is recovered as
//! `a·b = a·(b − 128) + 128·Σa` (the per-row correction initialises the accumulators).
//!
//! Layout of the database side: tiles of 16 descriptors; per tile and group `g` of 4 dimensions
//! one 64-byte vector `[descriptor 0: b[4g..4g+4] − 128, descriptor 1: ..., ..., descriptor 15]`,
//! so one `vpdpbusd` with 4 broadcast query bytes advances 16 dot products by 4 dimensions.
//! Register block: `R` query rows × `C` tiles of accumulators, folded into the best-two trackers
//! by the threshold filter of `filter512`.

use std::arch::x86_64::*;

use super::super::top2::Top2;
use super::super::{Align64, ColumnTop2, PreparedDescriptors};
use super::filter512::{fold, ColumnLanes};

/// Query rows per register block.
const R: usize = 4;
/// Tiles of 16 database descriptors per register block.
const C: usize = 4;
const LANES: usize = 16;

/// Database side: per tile of 16 descriptors and group `g` of 4 dimensions, one 64-byte vector
/// of the 16 descriptors' bytes `4g .. 4g + 4` minus 128 (as i8: `x − 128 = x ^ 0x80`). Query
/// side: `128 · Σ a` per row.
pub(super) fn pack(p: &mut PreparedDescriptors, query_side: bool) {
    let k4 = p.dim_padded / 4;
    let tiles = p.rows_padded / LANES;
    let mut packed = vec![Align64([0; 64]); tiles * k4];
    let words = super::packed_words(&mut packed);
    for (r, row) in p.raw.chunks_exact(p.dim_padded).enumerate() {
        let (t, c) = (r / LANES, r % LANES);
        for g in 0..k4 {
            words[(t * k4 + g) * LANES + c] = super::word(row, g) ^ 0x8080_8080;
        }
    }
    p.packed = packed;
    if query_side {
        p.bias = p.raw.chunks_exact(p.dim_padded).map(|r| 128 * r.iter().map(|&x| x as i32).sum::<i32>()).collect();
    }
}

#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
pub(super) unsafe fn sweep(
    a: &PreparedDescriptors,
    b: &PreparedDescriptors,
    row_begin: usize,
    out: &mut [Top2],
    cols: &mut ColumnTop2,
) {
    debug_assert!(out.len().is_multiple_of(R) && b.rows_padded.is_multiple_of(LANES * C));
    let k4 = a.dim_padded / 4;
    let tiles = b.rows_padded / LANES;
    let bp = b.packed.as_ptr() as *const __m512i;
    let cb = cols.best.as_mut_ptr();
    let cs = cols.second.as_mut_ptr();
    let ci = cols.index.as_mut_ptr();
    // Column blocks outside, query row groups inside: the block's database tiles stay in L1
    // while all rows of the task pass over them. `out` holds the row trackers.
    for tg in (0..tiles).step_by(C) {
        let col0 = tg * LANES;
        let mut lanes: [ColumnLanes; C] = std::array::from_fn(|c| {
            let j = col0 + c * LANES;
            ColumnLanes::load(cb.add(j), cs.add(j), ci.add(j))
        });
        let tp = bp.add(tg * k4);
        for rg in (0..out.len()).step_by(R) {
            let r0 = row_begin + rg;
            let arow: [*const u8; R] = std::array::from_fn(|r| a.raw.as_ptr().add((r0 + r) * a.dim_padded));
            let mut acc: [[__m512i; C]; R] = std::array::from_fn(|r| [_mm512_set1_epi32(a.bias[r0 + r]); C]);
            for g in 0..k4 {
                let bv: [__m512i; C] = std::array::from_fn(|c| _mm512_load_si512(tp.add(c * k4 + g)));
                for r in 0..R {
                    let av = _mm512_set1_epi32(std::ptr::read_unaligned(arow[r].add(4 * g) as *const i32));
                    for c in 0..C {
                        acc[r][c] = _mm512_dpbusd_epi32(acc[r][c], av, bv[c]);
                    }
                }
            }
            for r in 0..R {
                let top = &mut out[rg + r];
                let mut row_second = _mm512_set1_epi32(top.second);
                for c in 0..C {
                    fold(acc[r][c], (r0 + r) as u32, top, &mut row_second, (col0 + c * LANES) as u32, &mut lanes[c]);
                }
            }
        }
        for (c, l) in lanes.iter().enumerate() {
            let j = col0 + c * LANES;
            l.store(cb.add(j), cs.add(j), ci.add(j));
        }
    }
}
