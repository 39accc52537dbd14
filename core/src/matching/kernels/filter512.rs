//! Threshold-filtered best-two reduction for the AVX-512 kernels.
//!
//! A dot product `d` changes a best-two tracker only if `d > second` ([`Top2::push`] is a no-op
//! otherwise). Per query row the tracker is global (over all columns seen so far), so after the
//! first few tiles almost no vector of 16 dot products contains a value above the row's current
//! second best; per database column the 16 lanes of a vector are 16 distinct columns, each with
//! its own second best. The common case therefore costs two compares and a branch per vector;
//! the rare hits are folded exactly: columns with the vector update below, rows by pushing the
//! hitting lanes in increasing column order (COLMAP's first-index tie rule is preserved because
//! columns and rows arrive in increasing order).

use std::arch::x86_64::*;

use super::super::top2::Top2;

/// Best-two trackers of 16 consecutive database columns.
pub(super) struct ColumnLanes {
    pub best: __m512i,
    pub second: __m512i,
    pub index: __m512i,
}

impl ColumnLanes {
    #[inline(always)]
    pub unsafe fn load(best: *const i32, second: *const i32, index: *const i32) -> Self {
        ColumnLanes {
            best: _mm512_loadu_si512(best as *const __m512i),
            second: _mm512_loadu_si512(second as *const __m512i),
            index: _mm512_loadu_si512(index as *const __m512i),
        }
    }

    #[inline(always)]
    pub unsafe fn store(&self, best: *mut i32, second: *mut i32, index: *mut i32) {
        _mm512_storeu_si512(best as *mut __m512i, self.best);
        _mm512_storeu_si512(second as *mut __m512i, self.second);
        _mm512_storeu_si512(index as *mut __m512i, self.index);
    }
}

/// Folds the dot products `d` of query row `row` (tracker `row_top`, threshold `row_second` =
/// broadcast of `row_top.second`) with the 16 columns `col0 ..` (trackers `cols`).
#[inline(always)]
pub(super) unsafe fn fold(
    d: __m512i,
    row: u32,
    row_top: &mut Top2,
    row_second: &mut __m512i,
    col0: u32,
    cols: &mut ColumnLanes,
) {
    let hit_row = _mm512_cmpgt_epi32_mask(d, *row_second);
    let hit_col = _mm512_cmpgt_epi32_mask(d, cols.second);
    if (hit_row | hit_col) == 0 {
        return;
    }
    if hit_col != 0 {
        let gt = _mm512_cmpgt_epi32_mask(d, cols.best);
        cols.index = _mm512_mask_mov_epi32(cols.index, gt, _mm512_set1_epi32(row as i32));
        cols.second = _mm512_max_epi32(cols.second, _mm512_min_epi32(d, cols.best));
        cols.best = _mm512_max_epi32(cols.best, d);
    }
    if hit_row != 0 {
        fold_row(d, hit_row, row_top, col0);
        *row_second = _mm512_set1_epi32(row_top.second);
    }
}

#[inline(never)]
#[cold]
unsafe fn fold_row(d: __m512i, mut hits: u16, row_top: &mut Top2, col0: u32) {
    let mut lanes = [0i32; 16];
    _mm512_storeu_si512(lanes.as_mut_ptr() as *mut __m512i, d);
    while hits != 0 {
        let l = hits.trailing_zeros();
        row_top.push(lanes[l as usize], col0 + l);
        hits &= hits - 1;
    }
}
