//! Gradients of a Gaussian level and keypoint orientations (Lowe 2004, §5; VLFeat
//! `update_gradient` and `vl_sift_calc_keypoint_orientations`).
//!
//! Gradient: central differences `g = ½(I(x+1) - I(x-1))` inside, one-sided differences on the
//! image border; stored interleaved as (magnitude `vl_fast_sqrt_f(gx²+gy²)`, angle
//! `vl_mod_2pi_f(vl_fast_atan2_f(gy, gx) + 2π)` ∈ [0, 2π]).
//!
//! Orientation histogram of a keypoint at `(x, y, σ)` (octave units) on the gradient of its level
//! `is`: window `σ_w = 1.5σ`, radius `W = max(⌊3σ_w⌋, 1)`, pixels with `r² < W² + 0.6` weighted by
//! `fast_expn(r²/2σ_w²)·|∇I|`, 36 bins with linear interpolation between the two nearest bin centres
//! (`VL_SIFT_BILINEAR_ORIENTATIONS`); six passes of the circular box filter `[1 1 1]/3`; every bin
//! `h_i > 0.8·max` that is larger than both neighbours gives the angle
//! `2π (i + δ + ½)/36`, `δ = -½ (h₊ - h₋)/(h₊ + h₋ - 2h_i)`, at most four, in bin order.

use rayon::prelude::*;

use crate::fastmath::{fast_sqrt, gradient_angle, ExpnTable};
use crate::scale_space::Plane;

/// Gradient field of one Gaussian level: `data[2(y w + x)]` magnitude, `data[2(y w + x) + 1]` angle.
pub(crate) struct Gradient {
    pub w: usize,
    pub h: usize,
    pub data: Vec<f32>,
}

impl Gradient {
    #[cfg(test)]
    pub(crate) fn empty() -> Self {
        Self { w: 0, h: 0, data: Vec::new() }
    }
}

/// Computes the gradient field of `level` into `out` (reusing its allocation).
#[cfg(test)]
pub(crate) fn compute_gradient(level: &Plane, out: &mut Gradient) {
    compute_gradient_rows(level, out, &vec![true; level.h]);
}

/// Computes the rows `y` of the gradient field of `level` with `rows[y]` into `out`; the other
/// rows keep whatever the reused buffer held (NaN in debug builds, so that a read of one shows
/// up in every test that extracts features). A row depends only on the level's rows `y-1..=y+1`,
/// so a computed row is the same as in the full field. Extraction asks only for the rows the
/// keypoints' windows reach ([`rows_read_by`]): on images with empty regions (a turntable's plain
/// background) most rows of a level are never read.
pub(crate) fn compute_gradient_rows(level: &Plane, out: &mut Gradient, rows: &[bool]) {
    let (w, h) = (level.w, level.h);
    assert_eq!(rows.len(), h, "one flag per row");
    out.w = w;
    out.h = h;
    out.data.resize(2 * w * h, 0.0);
    if w == 0 || h == 0 {
        return;
    }
    out.data.par_chunks_mut(2 * w).enumerate().for_each_init(
        || (vec![0.0f32; w], vec![0.0f32; w]),
        |(gxs, gys), (y, row_out)| {
            if !rows[y] {
                if cfg!(debug_assertions) {
                    row_out.fill(f32::NAN);
                }
                return;
            }
            let up = level.row(y.saturating_sub(1));
            let down = level.row((y + 1).min(h - 1));
            let row = level.row(y);
            let interior_y = y > 0 && y + 1 < h;
            gradient_row(row, up, down, interior_y, gxs, gys, row_out);
        },
    );
}

#[inline(always)]
fn gradient_row_impl(
    row: &[f32],
    up: &[f32],
    down: &[f32],
    interior_y: bool,
    gxs: &mut [f32],
    gys: &mut [f32],
    out: &mut [f32],
) {
    let w = row.len();
    // gy: ½(down - up) inside, one-sided (down - up with up/down clamped) on the first/last row.
    let fy = if interior_y { 0.5f32 } else { 1.0f32 };
    for ((g, &d), &u) in gys.iter_mut().zip(down).zip(up) {
        *g = fy * (d - u);
    }
    if w >= 2 {
        gxs[0] = row[1] - row[0];
        gxs[w - 1] = row[w - 1] - row[w - 2];
        for x in 1..w - 1 {
            gxs[x] = 0.5 * (row[x + 1] - row[x - 1]);
        }
    } else {
        gxs[0] = 0.0;
    }
    for ((o, &gx), &gy) in out.chunks_exact_mut(2).zip(gxs.iter()).zip(gys.iter()) {
        o[0] = fast_sqrt(gx * gx + gy * gy);
        o[1] = gradient_angle(gy, gx);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn gradient_row_avx2(
    row: &[f32],
    up: &[f32],
    down: &[f32],
    interior_y: bool,
    gxs: &mut [f32],
    gys: &mut [f32],
    out: &mut [f32],
) {
    gradient_row_impl(row, up, down, interior_y, gxs, gys, out)
}

fn gradient_row(
    row: &[f32],
    up: &[f32],
    down: &[f32],
    interior_y: bool,
    gxs: &mut [f32],
    gys: &mut [f32],
    out: &mut [f32],
) {
    #[cfg(target_arch = "x86_64")]
    if crate::scale_space::has_avx2() {
        // SAFETY: the CPU supports AVX2 (checked at run time).
        return unsafe { gradient_row_avx2(row, up, down, interior_y, gxs, gys, out) };
    }
    gradient_row_impl(row, up, down, interior_y, gxs, gys, out)
}

/// `vl_floor_d` for arguments in `[-1, 2^31)` (inline; `f64::floor` is a libm call on baseline x86-64).
#[inline(always)]
fn floor_d(x: f64) -> i64 {
    let i = x as i64;
    i - ((i as f64) > x) as i64
}

const NBINS: usize = 36;

/// One row of a keypoint's orientation window: the gradient samples `samples` (interleaved
/// magnitude, angle) at columns `first_x, first_x + 1, …`, offset `dy` from the keypoint row; the
/// window's `r2max` and weight denominator `denom = 2σ_w²`; the keypoint's column `x`.
#[derive(Clone, Copy)]
struct WindowRow<'a> {
    samples: &'a [f32],
    first_x: f64,
    x: f64,
    dy: f64,
    r2max: f64,
    denom: f64,
}

/// Adds one window row to `hist`: a sample at `r² = dx² + dy² < r2max` adds `(1 - r)·m·w` and
/// `r·m·w` to the two bins around `36·θ/2π - ½`, `w = fast_expn(r² / denom)`, in column order.
#[inline]
fn histogram_row(row: WindowRow, expn: &ExpnTable, hist: &mut [f64; NBINS]) {
    #[cfg(target_arch = "x86_64")]
    if crate::scale_space::use_avx2_kernels() {
        // SAFETY: the CPU supports AVX2 (checked at run time).
        return unsafe { histogram_row_avx2(row, expn, hist) };
    }
    histogram_row_scalar(row, expn, hist, 0)
}

/// [`histogram_row`] from sample `k0` on, one sample at a time (VLFeat's loop).
#[inline(always)]
fn histogram_row_scalar(row: WindowRow, expn: &ExpnTable, hist: &mut [f64; NBINS], k0: usize) {
    let WindowRow { samples, first_x, x, dy, r2max, denom } = row;
    for (k, s) in samples.chunks_exact(2).enumerate().skip(k0) {
        let dx = (first_x + k as f64) - x;
        let r2 = dx * dx + dy * dy;
        if r2 >= r2max {
            continue;
        }
        let wgt = expn.expn(r2 / denom);
        let m = s[0] as f64;
        let ang = s[1] as f64;
        let fbin = NBINS as f64 * ang / (2.0 * std::f64::consts::PI);
        let bin = floor_d(fbin - 0.5);
        let rbin = fbin - bin as f64 - 0.5;
        hist[((bin + NBINS as i64) % NBINS as i64) as usize] += (1.0 - rbin) * m * wgt;
        hist[((bin + 1) % NBINS as i64) as usize] += rbin * m * wgt;
    }
}

/// [`histogram_row_scalar`] with the per-sample arithmetic four samples at a time: the same
/// double-precision operations in the same order (`floor` for `vl_floor_d`, the table lookup of
/// `fast_expn` by gathers, `fast_expn(x) = 0` above its range), then the additions one sample at
/// a time in column order, so every bin receives the same sums bit for bit.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn histogram_row_avx2(row: WindowRow, expn: &ExpnTable, hist: &mut [f64; NBINS]) {
    use std::arch::x86_64::*;
    let WindowRow { samples, first_x, x, dy, r2max, denom } = row;
    let n = samples.len() / 2;
    let n4 = n / 4 * 4;
    let tab = expn.table();
    let v_x = _mm256_set1_pd(x);
    let v_dy2 = _mm256_set1_pd(dy * dy);
    let v_r2max = _mm256_set1_pd(r2max);
    let v_denom = _mm256_set1_pd(denom);
    let v_scale = _mm256_set1_pd(256.0 / 25.0);
    let v_expn_max = _mm256_set1_pd(25.0);
    let v_tab_max = _mm256_set1_pd(256.0);
    let v_zero = _mm256_setzero_pd();
    let v_one = _mm256_set1_pd(1.0);
    let v_half = _mm256_set1_pd(0.5);
    let v_nbins = _mm256_set1_pd(NBINS as f64);
    let v_two_pi = _mm256_set1_pd(2.0 * std::f64::consts::PI);
    let v_one_i = _mm_set1_epi32(1);
    let deinterleave = _mm256_setr_epi32(0, 2, 4, 6, 1, 3, 5, 7);
    let (mut c0, mut c1, mut bins) = ([0.0f64; 4], [0.0f64; 4], [0i32; 4]);
    let mut k = 0;
    while k < n4 {
        let raw = _mm256_loadu_ps(samples.as_ptr().add(2 * k));
        let sep = _mm256_permutevar8x32_ps(raw, deinterleave);
        let m = _mm256_cvtps_pd(_mm256_castps256_ps128(sep));
        let ang = _mm256_cvtps_pd(_mm256_extractf128_ps(sep, 1));
        let kx = _mm256_setr_pd(
            first_x + k as f64,
            first_x + (k + 1) as f64,
            first_x + (k + 2) as f64,
            first_x + (k + 3) as f64,
        );
        let dx = _mm256_sub_pd(kx, v_x);
        let r2 = _mm256_add_pd(_mm256_mul_pd(dx, dx), v_dy2);
        let inside = _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_LT_OQ>(r2, v_r2max));
        if inside == 0 {
            k += 4;
            continue;
        }
        // fast_expn(r² / denom).
        let e = _mm256_div_pd(r2, v_denom);
        let in_range = _mm256_cmp_pd::<_CMP_LE_OQ>(e, v_expn_max);
        let xq = _mm256_mul_pd(e, v_scale);
        let idx = _mm256_cvttpd_epi32(_mm256_min_pd(_mm256_max_pd(xq, v_zero), v_tab_max));
        let r = _mm256_sub_pd(xq, _mm256_cvtepi32_pd(idx));
        let a = _mm256_i32gather_pd::<8>(tab.as_ptr(), idx);
        let b = _mm256_i32gather_pd::<8>(tab.as_ptr(), _mm_add_epi32(idx, v_one_i));
        let wgt = _mm256_and_pd(_mm256_add_pd(a, _mm256_mul_pd(r, _mm256_sub_pd(b, a))), in_range);
        let fbin = _mm256_div_pd(_mm256_mul_pd(v_nbins, ang), v_two_pi);
        let bin = _mm256_floor_pd(_mm256_sub_pd(fbin, v_half));
        let rbin = _mm256_sub_pd(_mm256_sub_pd(fbin, bin), v_half);
        _mm256_storeu_pd(c0.as_mut_ptr(), _mm256_mul_pd(_mm256_mul_pd(_mm256_sub_pd(v_one, rbin), m), wgt));
        _mm256_storeu_pd(c1.as_mut_ptr(), _mm256_mul_pd(_mm256_mul_pd(rbin, m), wgt));
        _mm_storeu_si128(bins.as_mut_ptr() as *mut __m128i, _mm256_cvttpd_epi32(bin));
        for lane in 0..4 {
            if inside & (1 << lane) != 0 {
                let b = bins[lane] as i64;
                hist[((b + NBINS as i64) % NBINS as i64) as usize] += c0[lane];
                hist[((b + 1) % NBINS as i64) as usize] += c1[lane];
            }
        }
        k += 4;
    }
    histogram_row_scalar(row, expn, hist, n4)
}

/// Half-side `W = max(⌊3 · 1.5σ⌋, 1)` of the orientation window of a keypoint of octave scale `σ`.
#[inline]
pub(crate) fn orientation_window_radius(sigma: f64) -> i64 {
    let sigmaw = 1.5 * sigma;
    ((3.0 * sigmaw).floor() as i64).max(1)
}

/// Marks in `rows` (one flag per row of a level of height `rows.len()`) every row that the
/// orientation window or a descriptor window ([`crate::descriptor::descriptor_window_radius`])
/// of a keypoint at octave coordinates `(·, y)` with octave scale `sigma` reads: `⌊y + ½⌋ ± W`.
pub(crate) fn rows_read_by(y: f64, sigma: f64, magnif: f64, rows: &mut [bool]) {
    let yi = (y + 0.5) as i64;
    let r = orientation_window_radius(sigma).max(crate::descriptor::descriptor_window_radius(sigma, magnif));
    let lo = (yi - r).max(0);
    let hi = (yi + r).min(rows.len() as i64 - 1);
    if lo <= hi {
        rows[lo as usize..=hi as usize].fill(true);
    }
}

/// Up to four dominant orientations of the keypoint at octave coordinates `(x, y)` with octave
/// scale `sigma`, in VLFeat's order. Returns the number written to `angles`.
pub(crate) fn keypoint_orientations(
    grad: &Gradient,
    expn: &ExpnTable,
    x: f64,
    y: f64,
    sigma: f64,
    angles: &mut [f64; 4],
) -> usize {
    let (w, h) = (grad.w as i64, grad.h as i64);
    let xi = (x + 0.5) as i64;
    let yi = (y + 0.5) as i64;
    let sigmaw = 1.5 * sigma;
    let wr = orientation_window_radius(sigma);
    if xi < 0 || xi > w - 1 || yi < 0 || yi > h - 1 {
        return 0;
    }
    let mut hist = [0.0f64; NBINS];
    let r2max = (wr * wr) as f64 + 0.6;
    let denom = 2.0 * sigmaw * sigmaw;
    let (xs_lo, xs_hi) = ((-wr).max(-xi), wr.min(w - 1 - xi));
    for ys in (-wr).max(-yi)..=wr.min(h - 1 - yi) {
        let dy = (yi + ys) as f64 - y;
        let row = &grad.data[(2 * (yi + ys) * w) as usize..(2 * (yi + ys + 1) * w) as usize];
        let samples = &row[(2 * (xi + xs_lo)) as usize..(2 * (xi + xs_hi + 1)) as usize];
        histogram_row(WindowRow { samples, first_x: (xi + xs_lo) as f64, x, dy, r2max, denom }, expn, &mut hist);
    }
    for _ in 0..6 {
        let mut prev = hist[NBINS - 1];
        let first = hist[0];
        let mut i = 0;
        while i < NBINS - 1 {
            let newh = (prev + hist[i] + hist[(i + 1) % NBINS]) / 3.0;
            prev = hist[i];
            hist[i] = newh;
            i += 1;
        }
        hist[i] = (prev + hist[i] + first) / 3.0;
    }
    let maxh = hist.iter().fold(0.0f64, |m, &v| m.max(v));
    let mut n = 0;
    for i in 0..NBINS {
        let h0 = hist[i];
        let hm = hist[(i + NBINS - 1) % NBINS];
        let hp = hist[(i + 1) % NBINS];
        if h0 > 0.8 * maxh && h0 > hm && h0 > hp {
            let di = -0.5 * (hp - hm) / (hp + hm - 2.0 * h0);
            angles[n] = 2.0 * std::f64::consts::PI * (i as f64 + di + 0.5) / NBINS as f64;
            n += 1;
            if n == 4 {
                break;
            }
        }
    }
    n
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The AVX2 histogram and VLFeat's scalar loop give the same orientations bit for bit: 400
    /// keypoints at sub-pixel positions (some near the borders, where the window is clipped and
    /// rows are short) and scales from below one pixel to 5 (windows of 3 to 45 columns).
    #[test]
    fn vector_and_scalar_histograms_give_the_same_orientations() {
        let (w, h) = (97, 83);
        let level = Plane { w, h, data: crate::extract::tests::blobs(w, h, 70, 11) };
        let mut g = Gradient::empty();
        compute_gradient(&level, &mut g);
        let expn = ExpnTable::new();
        let mut state = 5u64;
        let mut next = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut found = 0;
        for _ in 0..400 {
            let (x, y, sigma) = (next() * (w as f64 + 1.0) - 1.0, next() * (h as f64 + 1.0) - 1.0, 0.3 + 4.7 * next());
            let (mut fast, mut slow) = ([0.0f64; 4], [0.0f64; 4]);
            let n = keypoint_orientations(&g, &expn, x, y, sigma, &mut fast);
            let m =
                crate::scale_space::with_scalar_kernels(|| keypoint_orientations(&g, &expn, x, y, sigma, &mut slow));
            assert_eq!((n, fast), (m, slow), "keypoint ({x}, {y}, {sigma})");
            found += n;
        }
        assert!(found > 300, "too few orientations to compare: {found}");
    }

    #[test]
    fn gradient_of_a_ramp_points_along_it() {
        let (w, h) = (8, 6);
        // I = 0.1 x + 0.05 y: gradient (0.1, 0.05) everywhere (also on the one-sided borders).
        let level = Plane { w, h, data: (0..w * h).map(|i| 0.1 * (i % w) as f32 + 0.05 * (i / w) as f32).collect() };
        let mut g = Gradient::empty();
        compute_gradient(&level, &mut g);
        let expected_ang = (0.05f64).atan2(0.1);
        for i in 0..w * h {
            assert!((g.data[2 * i] as f64 - (0.0125f64).sqrt()).abs() < 1e-5);
            assert!((g.data[2 * i + 1] as f64 - expected_ang).abs() < 0.007);
        }
    }

    #[test]
    fn orientation_of_a_ramp_is_its_gradient_direction() {
        let (w, h) = (41, 41);
        let t = 2.0f64; // radians
        let level = Plane {
            w,
            h,
            data: (0..w * h).map(|i| (0.01 * ((i % w) as f64 * t.cos() + (i / w) as f64 * t.sin())) as f32).collect(),
        };
        let mut g = Gradient::empty();
        compute_gradient(&level, &mut g);
        let mut angles = [0.0; 4];
        let n = keypoint_orientations(&g, &ExpnTable::new(), 20.0, 20.0, 3.0, &mut angles);
        assert_eq!(n, 1);
        assert!((angles[0] - t).abs() < 0.02, "{}", angles[0]);
    }
}
