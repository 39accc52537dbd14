//! The SIFT descriptor (Lowe 2004, §6; VLFeat `vl_sift_calc_keypoint_descriptor`) and COLMAP's
//! post-processing (`L1RootNormalizeFeatureDescriptors` / `L2NormalizeFeatureDescriptors`,
//! `FeatureDescriptorsToUnsignedByte`, `TransformVLFeatToUBCFeatureDescriptors`).
//!
//! For a keypoint `(x, y, σ, θ)` in octave units: bins of side `SBP = mσ` (`m = 3`), a 4×4 spatial
//! grid × 8 orientation bins, visited over the square of half-side `W = ⌊√2·SBP·(4+1)/2 + ½⌋` clipped
//! to `[1, w-2] × [1, h-2]`. A sample at offset `d` has rotated, normalised coordinates
//! `n = R(θ)ᵀ d / SBP`, orientation `8·((∠∇I - θ) mod 2π)/2π`, weight
//! `fast_expn(|n|²/(2·2²))·|∇I|` and is spread trilinearly over the 8 surrounding bins. The 128-vector
//! is L2-normalised, clamped at 0.2 and L2-normalised again (VLFeat), then COLMAP L1-normalises and
//! takes the square root (RootSIFT) or L2-normalises, stores `min(255, round(512 v))`, and reverses the
//! orientation bins of each spatial cell, `ubc[8c + q_k] = vl[8c + k]`, `q = (0,7,6,5,4,3,2,1)`.
//!
//! Samples with `|n_x| ≥ 2.5` or `|n_y| ≥ 2.5` fall outside all bins (their trilinear weights are
//! exactly zero), so each row is restricted analytically to the rotated square before the loop.

use std::f64::consts::PI;

#[cfg(test)]
use crate::fastmath::mod_2pi;
use crate::fastmath::{ExpnTable, EPSILON_F, TWO_PI_F};
use crate::options::Normalization;
use crate::orientation::Gradient;

pub(crate) const DESCRIPTOR_DIM: usize = 128;
const NBO: i32 = 8;
const NBP: i32 = 4;

/// VLFeat's `vl_floor_f` (inline; `f32::floor` is a libm call on baseline x86-64). Arguments are
/// clamped into ±2^24 first so the truncating conversion needs no saturation code.
#[inline(always)]
pub(crate) fn floor_f(x: f32) -> i32 {
    let c = x.clamp(-16_777_216.0, 16_777_216.0);
    // SAFETY: c is finite (NaN cannot occur: inputs are validated finite) and within i32 range.
    let i: i32 = unsafe { c.to_int_unchecked() };
    i - ((i as f32) > c) as i32
}

/// Per-row scratch of [`raw_descriptor`] (reused across keypoints by the caller).
#[derive(Default)]
pub(crate) struct DescriptorScratch {
    /// `win · |∇I|`, 0 for samples outside the bins.
    base: Vec<f32>,
    rx: Vec<f32>,
    ry: Vec<f32>,
    rt: Vec<f32>,
    /// Index of the lower-left-lower bin in the padded 6×6×8 histogram.
    cell: Vec<i32>,
    /// Orientation bins `bint % 8` and `(bint + 1) % 8`.
    t0: Vec<i32>,
    t1: Vec<i32>,
}

/// Side of the padded spatial grid: bins -3..=2 (the 4 real bins are -2..=1).
const PAD_NBP: usize = 6;

/// VLFeat's raw (L2 / clamp / L2) descriptor of the keypoint at octave coordinates `(x, y)`, octave
/// scale `sigma`, orientation `angle0`. Returns `false` (leaving `descr` untouched, as VLFeat does)
/// when the keypoint is outside `[0, w) × [0, h-1)`.
///
/// Accumulation runs on a histogram padded by one spatial bin on each side so that the trilinear
/// spreading needs no bound checks; the padding is dropped afterwards. Each real bin receives the
/// same additions in the same order as in VLFeat.
#[allow(clippy::too_many_arguments)]
pub(crate) fn raw_descriptor(
    grad: &Gradient,
    expn: &ExpnTable,
    x: f64,
    y: f64,
    sigma: f64,
    angle0: f64,
    magnif: f64,
    scratch: &mut DescriptorScratch,
    descr: &mut [f32; DESCRIPTOR_DIM],
) -> bool {
    let (w, h) = (grad.w as i64, grad.h as i64);
    let xi = (x + 0.5) as i64;
    let yi = (y + 0.5) as i64;
    if xi < 0 || xi >= w || yi < 0 || yi >= h - 1 {
        return false;
    }
    let st0 = angle0.sin();
    let ct0 = angle0.cos();
    let sbp = magnif * sigma + f64::EPSILON;
    let wr = descriptor_window_radius(sigma, magnif);
    let mut padded = [0.0f32; PAD_NBP * PAD_NBP * NBO as usize];
    let half = 2.5 * sbp;
    for dyi in (-wr).max(1 - yi)..=wr.min(h - yi - 2) {
        let dy = ((yi + dyi) as f64 - y) as f32;
        // dx range where |ct·dx + st·dy| < 2.5 SBP and |-st·dx + ct·dy| < 2.5 SBP (plus a pixel of margin).
        let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
        let dyd = dy as f64;
        for (a, c) in [(ct0, st0 * dyd), (-st0, ct0 * dyd)] {
            if a.abs() > 1e-9 {
                let (p, q) = ((-half - c) / a, (half - c) / a);
                lo = lo.max(p.min(q));
                hi = hi.min(p.max(q));
            }
        }
        // Offsets dx = xi + dxi - x.
        let dxi_lo = (lo + x - xi as f64).floor().max(-1e9) as i64 - 1;
        let dxi_hi = (hi + x - xi as f64).ceil().min(1e9) as i64 + 1;
        let start = (-wr).max(1 - xi).max(dxi_lo);
        let end = wr.min(w - xi - 2).min(dxi_hi);
        if start > end {
            continue;
        }
        let row = &grad.data[(2 * (yi + dyi) * w) as usize..(2 * (yi + dyi + 1) * w) as usize];
        let samples = &row[(2 * (xi + start)) as usize..(2 * (xi + end + 1)) as usize];
        prefetch_next_row(grad, samples, w as usize, yi + dyi + 2 < h);
        sample_row(samples, (xi + start) as f64, x, dyd, ct0, st0, sbp, angle0, expn, scratch);
        accumulate_row(scratch, &mut padded);
    }
    for by in 0..NBP as usize {
        for bx in 0..NBP as usize {
            let src = ((by + 1) * PAD_NBP + bx + 1) * NBO as usize;
            let dst = (by * NBP as usize + bx) * NBO as usize;
            descr[dst..dst + NBO as usize].copy_from_slice(&padded[src..src + NBO as usize]);
        }
    }
    normalize_l2_vlfeat(descr);
    for v in descr.iter_mut() {
        if (*v as f64) > 0.2 {
            *v = 0.2;
        }
    }
    normalize_l2_vlfeat(descr);
    true
}

/// Half-side `W = ⌊√2 · SBP · (4+1)/2 + ½⌋`, `SBP = mσ`, of the square a descriptor of a keypoint
/// of octave scale `σ` visits.
#[inline]
pub(crate) fn descriptor_window_radius(sigma: f64, magnif: f64) -> i64 {
    let sbp = magnif * sigma + f64::EPSILON;
    (2f64.sqrt() * sbp * (NBP + 1) as f64 / 2.0 + 0.5).floor() as i64
}

/// Asks for the gradient samples two rows below `samples` (the same columns): the window's rows
/// are a row stride (tens of KB) apart, too short for the hardware prefetcher to follow.
#[inline(always)]
fn prefetch_next_row(grad: &Gradient, samples: &[f32], w: usize, has_row: bool) {
    #[cfg(target_arch = "x86_64")]
    if has_row {
        use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
        let base = samples.as_ptr();
        let end = base.wrapping_add(samples.len());
        let mut p = base.wrapping_add(4 * w);
        let stop = end.wrapping_add(4 * w);
        let limit = grad.data.as_ptr_range().end;
        while p < stop && p < limit {
            // SAFETY: a prefetch never faults; the address lies inside the gradient buffer.
            unsafe { _mm_prefetch::<_MM_HINT_T0>(p as *const i8) };
            p = p.wrapping_add(16);
        }
    }
}

/// Phase 1 of a descriptor row: per sample the rotated normalised position `(nx, ny)`, the
/// orientation bin coordinate `nt`, the Gaussian window and the trilinear bins and weights, with
/// VLFeat's precision. Samples `k_from..` of the row (the scratch is already sized).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn sample_row_scalar(
    samples: &[f32],
    first_x: f64,
    x: f64,
    dy: f64,
    ct0: f64,
    st0: f64,
    sbp: f64,
    angle0: f64,
    expn: &ExpnTable,
    s: &mut DescriptorScratch,
    k_from: usize,
) {
    let n = samples.len() / 2;
    let (st_dy, ct_dy) = (st0 * dy, ct0 * dy);
    let two_pi = 2.0 * PI;
    for k in k_from..n {
        let m = samples[2 * k];
        let angle = samples[2 * k + 1];
        // dx = xi + dxi - x, exactly as VLFeat (integer + integer - double, then single precision).
        let dx = ((first_x + k as f64) - x) as f32 as f64;
        let nx = ((ct0 * dx + st_dy) / sbp) as f32;
        let ny = ((-st0 * dx + ct_dy) / sbp) as f32;
        // vl_mod_2pi_f of angle - angle0 ∈ (-2π, 2π): at most one correction either way.
        let mut theta = (angle as f64 - angle0) as f32;
        theta = if theta > TWO_PI_F { theta - TWO_PI_F } else { theta };
        theta = if theta < 0.0 { theta + TWO_PI_F } else { theta };
        let nt = (((NBO as f32) * theta) as f64 / two_pi) as f32;
        // (nx² + ny²) / (2.0 · wsigma²) with wsigma = 2: the division by 8 is exact as a product.
        let win = expn.expn_in_range((nx * nx + ny * ny) as f64 * 0.125) as f32;
        let inside = nx.abs() < 2.5 && ny.abs() < 2.5;
        let binx = floor_f((nx as f64 - 0.5) as f32);
        let biny = floor_f((ny as f64 - 0.5) as f32);
        let bint = floor_f(nt);
        s.rx[k] = (nx as f64 - (binx as f64 + 0.5)) as f32;
        s.ry[k] = (ny as f64 - (biny as f64 + 0.5)) as f32;
        s.rt[k] = nt - bint as f32;
        s.base[k] = if inside { win * m } else { 0.0 };
        let (bx, by) = if inside { (binx + 3, biny + 3) } else { (0, 0) };
        s.cell[k] = (by * PAD_NBP as i32 + bx) * NBO;
        s.t0[k] = bint & (NBO - 1);
        s.t1[k] = (bint + 1) & (NBO - 1);
    }
}

/// [`sample_row_scalar`] four samples at a time with AVX2 (same operations, same precision; the
/// conversions and IEEE divisions are exact counterparts, no fused multiply-adds).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
unsafe fn sample_row_avx2(
    samples: &[f32],
    first_x: f64,
    x: f64,
    dy: f64,
    ct0: f64,
    st0: f64,
    sbp: f64,
    angle0: f64,
    expn: &ExpnTable,
    s: &mut DescriptorScratch,
) {
    use std::arch::x86_64::*;
    let n = samples.len() / 2;
    let n4 = n / 4 * 4;
    let tab = expn.table();
    let (st_dy, ct_dy) = (st0 * dy, ct0 * dy);
    let v_ct0 = _mm256_set1_pd(ct0);
    let v_mst0 = _mm256_set1_pd(-st0);
    let v_st_dy = _mm256_set1_pd(st_dy);
    let v_ct_dy = _mm256_set1_pd(ct_dy);
    let v_sbp = _mm256_set1_pd(sbp);
    let v_x = _mm256_set1_pd(x);
    let v_angle0 = _mm256_set1_pd(angle0);
    let v_two_pi = _mm256_set1_pd(2.0 * PI);
    let v_2pi_f = _mm_set1_ps(TWO_PI_F);
    let v_zero_f = _mm_setzero_ps();
    let v_eight_f = _mm_set1_ps(NBO as f32);
    let v_eighth = _mm256_set1_pd(0.125);
    let v_scale = _mm256_set1_pd(256.0 / 25.0);
    let v_tab_max = _mm256_set1_pd(256.0);
    let v_zero_d = _mm256_setzero_pd();
    let v_half_f = _mm_set1_ps(0.5);
    let v_lim = _mm_set1_ps(2.5);
    let v_abs = _mm_castsi128_ps(_mm_set1_epi32(0x7fff_ffff));
    let v_three = _mm_set1_epi32(3);
    let v_six = _mm_set1_epi32(PAD_NBP as i32);
    let v_seven = _mm_set1_epi32(NBO - 1);
    let v_one_i = _mm_set1_epi32(1);
    let deinterleave = _mm256_setr_epi32(0, 2, 4, 6, 1, 3, 5, 7);
    let mut k = 0;
    while k < n4 {
        let raw = _mm256_loadu_ps(samples.as_ptr().add(2 * k));
        let sep = _mm256_permutevar8x32_ps(raw, deinterleave);
        let m = _mm256_castps256_ps128(sep);
        let angle = _mm256_extractf128_ps(sep, 1);
        let kx = _mm256_setr_pd(
            first_x + k as f64,
            first_x + (k + 1) as f64,
            first_x + (k + 2) as f64,
            first_x + (k + 3) as f64,
        );
        let dx = _mm256_cvtps_pd(_mm256_cvtpd_ps(_mm256_sub_pd(kx, v_x)));
        let nx = _mm256_cvtpd_ps(_mm256_div_pd(_mm256_add_pd(_mm256_mul_pd(v_ct0, dx), v_st_dy), v_sbp));
        let ny = _mm256_cvtpd_ps(_mm256_div_pd(_mm256_add_pd(_mm256_mul_pd(v_mst0, dx), v_ct_dy), v_sbp));
        let mut theta = _mm256_cvtpd_ps(_mm256_sub_pd(_mm256_cvtps_pd(angle), v_angle0));
        let gt = _mm_cmpgt_ps(theta, v_2pi_f);
        theta = _mm_blendv_ps(theta, _mm_sub_ps(theta, v_2pi_f), gt);
        let lt = _mm_cmplt_ps(theta, v_zero_f);
        theta = _mm_blendv_ps(theta, _mm_add_ps(theta, v_2pi_f), lt);
        let nt = _mm256_cvtpd_ps(_mm256_div_pd(_mm256_cvtps_pd(_mm_mul_ps(v_eight_f, theta)), v_two_pi));
        // fast_expn((nx² + ny²) / 8).
        let r2 = _mm_add_ps(_mm_mul_ps(nx, nx), _mm_mul_ps(ny, ny));
        let xq = _mm256_mul_pd(_mm256_mul_pd(_mm256_cvtps_pd(r2), v_eighth), v_scale);
        let xc = _mm256_min_pd(_mm256_max_pd(xq, v_zero_d), v_tab_max);
        let idx = _mm256_cvttpd_epi32(xc);
        let r = _mm256_sub_pd(xq, _mm256_cvtepi32_pd(idx));
        let a = _mm256_i32gather_pd::<8>(tab.as_ptr(), idx);
        let b = _mm256_i32gather_pd::<8>(tab.as_ptr(), _mm_add_epi32(idx, v_one_i));
        let win = _mm256_cvtpd_ps(_mm256_add_pd(a, _mm256_mul_pd(r, _mm256_sub_pd(b, a))));
        let inside = _mm_and_ps(_mm_cmplt_ps(_mm_and_ps(nx, v_abs), v_lim), _mm_cmplt_ps(_mm_and_ps(ny, v_abs), v_lim));
        // VLFeat forms nx - 0.5 and nx - (binx + 0.5) in double and rounds them to single: both
        // differences of small single-precision values are exact in double, so the single-precision
        // subtraction (correctly rounded) gives the same values.
        let fbx = _mm_floor_ps(_mm_sub_ps(nx, v_half_f));
        let fby = _mm_floor_ps(_mm_sub_ps(ny, v_half_f));
        let fbt = _mm_floor_ps(nt);
        let binx = _mm_cvttps_epi32(fbx);
        let biny = _mm_cvttps_epi32(fby);
        let bint = _mm_cvttps_epi32(fbt);
        let rx = _mm_sub_ps(nx, _mm_add_ps(fbx, v_half_f));
        let ry = _mm_sub_ps(ny, _mm_add_ps(fby, v_half_f));
        let rt = _mm_sub_ps(nt, _mm_cvtepi32_ps(bint));
        let base = _mm_and_ps(_mm_mul_ps(win, m), inside);
        let inside_i = _mm_castps_si128(inside);
        let bx = _mm_and_si128(_mm_add_epi32(binx, v_three), inside_i);
        let by = _mm_and_si128(_mm_add_epi32(biny, v_three), inside_i);
        let cell = _mm_slli_epi32::<3>(_mm_add_epi32(_mm_mullo_epi32(by, v_six), bx));
        let t0 = _mm_and_si128(bint, v_seven);
        let t1 = _mm_and_si128(_mm_add_epi32(bint, v_one_i), v_seven);
        _mm_storeu_ps(s.rx.as_mut_ptr().add(k), rx);
        _mm_storeu_ps(s.ry.as_mut_ptr().add(k), ry);
        _mm_storeu_ps(s.rt.as_mut_ptr().add(k), rt);
        _mm_storeu_ps(s.base.as_mut_ptr().add(k), base);
        _mm_storeu_si128(s.cell.as_mut_ptr().add(k) as *mut __m128i, cell);
        _mm_storeu_si128(s.t0.as_mut_ptr().add(k) as *mut __m128i, t0);
        _mm_storeu_si128(s.t1.as_mut_ptr().add(k) as *mut __m128i, t1);
        k += 4;
    }
    sample_row_scalar(samples, first_x, x, dy, ct0, st0, sbp, angle0, expn, s, n4);
}

#[allow(clippy::too_many_arguments)]
fn sample_row(
    samples: &[f32],
    first_x: f64,
    x: f64,
    dy: f64,
    ct0: f64,
    st0: f64,
    sbp: f64,
    angle0: f64,
    expn: &ExpnTable,
    s: &mut DescriptorScratch,
) {
    let n = samples.len() / 2;
    s.base.resize(n, 0.0);
    s.rx.resize(n, 0.0);
    s.ry.resize(n, 0.0);
    s.rt.resize(n, 0.0);
    s.cell.resize(n, 0);
    s.t0.resize(n, 0);
    s.t1.resize(n, 0);
    #[cfg(target_arch = "x86_64")]
    if crate::scale_space::use_avx2_kernels() {
        // SAFETY: the CPU supports AVX2 (checked at run time); the scratch holds n entries.
        return unsafe { sample_row_avx2(samples, first_x, x, dy, ct0, st0, sbp, angle0, expn, s) };
    }
    sample_row_scalar(samples, first_x, x, dy, ct0, st0, sbp, angle0, expn, s, 0)
}

/// Phase 2 of a descriptor row: trilinear accumulation into the padded 6×6×8 histogram,
/// `weight = win·mod·|1-dbinx-rbinx|·|1-dbiny-rbiny|·|1-dbint-rbint|` multiplied left to right,
/// bins in VLFeat's order (dbinx, dbiny, dbint).
#[inline]
fn accumulate_row(s: &DescriptorScratch, hist: &mut [f32; PAD_NBP * PAD_NBP * NBO as usize]) {
    #[cfg(target_arch = "x86_64")]
    if crate::scale_space::use_avx2_kernels() {
        // SAFETY: the CPU supports AVX2 (checked at run time).
        return unsafe { accumulate_row_avx2(s, hist) };
    }
    accumulate_row_scalar(s, hist)
}

/// [`accumulate_row_scalar`] with the four spatial cells a sample touches held in AVX2 registers,
/// one 8-lane vector of orientation bins each, while consecutive samples share their lower-left
/// cell (they are written back before a different cell is loaded, so an overlap between the old and
/// the new four is read after it was stored). A sample adds `w_xy·(w_t0 at t0, w_t1 at t1, +0
/// elsewhere)`: every bin receives the scalar path's products in the same order, and adding +0 to
/// a non-negative bin leaves it unchanged, so the histogram is bit-identical to the scalar one.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn accumulate_row_avx2(s: &DescriptorScratch, hist: &mut [f32; PAD_NBP * PAD_NBP * NBO as usize]) {
    use std::arch::x86_64::*;
    const ROW: usize = PAD_NBP * NBO as usize;
    const COL: usize = NBO as usize;
    let h = hist.as_mut_ptr();
    let iota = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    let mut current = usize::MAX;
    let (mut a00, mut a10, mut a01, mut a11) =
        (_mm256_setzero_ps(), _mm256_setzero_ps(), _mm256_setzero_ps(), _mm256_setzero_ps());
    for k in 0..s.base.len() {
        let base = *s.base.get_unchecked(k);
        if base == 0.0 {
            continue;
        }
        // The cell index is at most (4·6 + 4)·8 for samples inside the bins, so the four vectors
        // at c, c+COL, c+ROW, c+ROW+COL lie inside the 6×6×8 histogram.
        let c = *s.cell.get_unchecked(k) as usize;
        if c != current {
            if current != usize::MAX {
                _mm256_storeu_ps(h.add(current), a00);
                _mm256_storeu_ps(h.add(current + COL), a10);
                _mm256_storeu_ps(h.add(current + ROW), a01);
                _mm256_storeu_ps(h.add(current + ROW + COL), a11);
            }
            current = c;
            a00 = _mm256_loadu_ps(h.add(c));
            a10 = _mm256_loadu_ps(h.add(c + COL));
            a01 = _mm256_loadu_ps(h.add(c + ROW));
            a11 = _mm256_loadu_ps(h.add(c + ROW + COL));
        }
        let (rx, ry, rt) = (*s.rx.get_unchecked(k), *s.ry.get_unchecked(k), *s.rt.get_unchecked(k));
        let wt0 = (1.0 - rt).abs();
        let wt1 = (0.0 - rt).abs();
        let m0 = _mm256_castsi256_ps(_mm256_cmpeq_epi32(iota, _mm256_set1_epi32(*s.t0.get_unchecked(k))));
        let m1 = _mm256_castsi256_ps(_mm256_cmpeq_epi32(iota, _mm256_set1_epi32(*s.t1.get_unchecked(k))));
        let wt = _mm256_or_ps(_mm256_and_ps(m0, _mm256_set1_ps(wt0)), _mm256_and_ps(m1, _mm256_set1_ps(wt1)));
        let (wx0, wx1) = (base * (1.0 - rx).abs(), base * (0.0 - rx).abs());
        let (wy0, wy1) = ((1.0 - ry).abs(), (0.0 - ry).abs());
        a00 = _mm256_add_ps(a00, _mm256_mul_ps(_mm256_set1_ps(wx0 * wy0), wt));
        a01 = _mm256_add_ps(a01, _mm256_mul_ps(_mm256_set1_ps(wx0 * wy1), wt));
        a10 = _mm256_add_ps(a10, _mm256_mul_ps(_mm256_set1_ps(wx1 * wy0), wt));
        a11 = _mm256_add_ps(a11, _mm256_mul_ps(_mm256_set1_ps(wx1 * wy1), wt));
    }
    if current != usize::MAX {
        _mm256_storeu_ps(h.add(current), a00);
        _mm256_storeu_ps(h.add(current + COL), a10);
        _mm256_storeu_ps(h.add(current + ROW), a01);
        _mm256_storeu_ps(h.add(current + ROW + COL), a11);
    }
}

/// The portable accumulation (see [`accumulate_row`]).
fn accumulate_row_scalar(s: &DescriptorScratch, hist: &mut [f32; PAD_NBP * PAD_NBP * NBO as usize]) {
    const ROW: usize = PAD_NBP * NBO as usize;
    const COL: usize = NBO as usize;
    for k in 0..s.base.len() {
        let base = s.base[k];
        if base == 0.0 {
            continue;
        }
        let (rx, ry) = (s.rx[k], s.ry[k]);
        let rt = s.rt[k];
        let wt0 = (1.0 - rt).abs();
        let wt1 = (0.0 - rt).abs();
        let (t0, t1) = (s.t0[k] as usize, s.t1[k] as usize);
        let c = s.cell[k] as usize;
        let wx = [base * (1.0 - rx).abs(), base * (0.0 - rx).abs()];
        let wy = [(1.0 - ry).abs(), (0.0 - ry).abs()];
        for (dbx, &wbx) in wx.iter().enumerate() {
            for (dby, &wyv) in wy.iter().enumerate() {
                let wxy = wbx * wyv;
                let cell = c + dby * ROW + dbx * COL;
                hist[cell + t0] += wxy * wt0;
                hist[cell + t1] += wxy * wt1;
            }
        }
    }
}

/// VLFeat's `normalize_histogram`: divide by `vl_fast_sqrt_f(Σv²) + ε_f`.
fn normalize_l2_vlfeat(d: &mut [f32; DESCRIPTOR_DIM]) {
    let mut norm = 0.0f32;
    for &v in d.iter() {
        norm += v * v;
    }
    let norm = crate::fastmath::fast_sqrt(norm) + EPSILON_F;
    for v in d.iter_mut() {
        *v /= norm;
    }
}

/// COLMAP's normalisation of a float descriptor, in place.
pub(crate) fn colmap_normalize(d: &mut [f32; DESCRIPTOR_DIM], normalization: Normalization) {
    match normalization {
        Normalization::L1Root => {
            let l1: f32 = d.iter().map(|v| v.abs()).sum();
            let s = 1.0f32 / l1;
            for v in d.iter_mut() {
                *v = (*v * s).sqrt();
            }
        }
        Normalization::L2 => {
            let n: f32 = d.iter().map(|v| v * v).sum::<f32>().sqrt();
            if n > 0.0 {
                for v in d.iter_mut() {
                    *v /= n;
                }
            }
        }
    }
}

/// COLMAP's `FeatureDescriptorsToUnsignedByte` followed by `TransformVLFeatToUBCFeatureDescriptors`.
pub(crate) fn to_colmap_bytes(d: &[f32; DESCRIPTOR_DIM], out: &mut [u8]) {
    const Q: [usize; 8] = [0, 7, 6, 5, 4, 3, 2, 1];
    for cell in 0..16 {
        for k in 0..8 {
            let v = (512.0f32 * d[8 * cell + k]).round();
            // TruncateCast: clamp into [0, 255]; NaN (an all-zero descriptor) becomes 0.
            let b = if v.is_nan() { 0 } else { v.clamp(0.0, 255.0) as u8 };
            out[8 * cell + Q[k]] = b;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::orientation::compute_gradient;
    use crate::scale_space::with_scalar_kernels;
    use crate::scale_space::Plane;

    /// The row restriction must not change the result: compare with the full VLFeat square.
    #[test]
    fn restricted_window_equals_the_full_square() {
        let (w, h) = (64, 64);
        let level = Plane {
            w,
            h,
            data: (0..w * h)
                .map(|i| (((i % w) as f32 * 0.37).sin() * ((i / w) as f32 * 0.23).cos() + 1.0) * 0.4)
                .collect(),
        };
        let mut g = Gradient::empty();
        compute_gradient(&level, &mut g);
        let expn = ExpnTable::new();
        for &(x, y, s, a) in &[(31.3, 30.7, 2.1, 0.3), (20.0, 40.2, 3.0, 2.9), (33.0, 33.0, 1.7, 5.5)] {
            let mut fast = [0.0f32; DESCRIPTOR_DIM];
            let mut scratch = DescriptorScratch::default();
            assert!(raw_descriptor(&g, &expn, x, y, s, a, 3.0, &mut scratch, &mut fast));
            let full = reference_descriptor(&g, &expn, x, y, s, a);
            for i in 0..DESCRIPTOR_DIM {
                assert!((fast[i] - full[i]).abs() < 1e-6, "{i}: {} vs {}", fast[i], full[i]);
            }
            let norm: f32 = fast.iter().map(|v| v * v).sum::<f32>().sqrt();
            assert!((norm - 1.0).abs() < 1e-4);
        }
    }

    /// VLFeat's loop without the restriction (test oracle).
    fn reference_descriptor(g: &Gradient, expn: &ExpnTable, x: f64, y: f64, sigma: f64, a0: f64) -> [f32; 128] {
        let (w, h) = (g.w as i64, g.h as i64);
        let (xi, yi) = ((x + 0.5) as i64, (y + 0.5) as i64);
        let sbp = 3.0 * sigma + f64::EPSILON;
        let wr = (2f64.sqrt() * sbp * 5.0 / 2.0 + 0.5).floor() as i64;
        let mut d = [0.0f32; 128];
        for dyi in (-wr).max(1 - yi)..=wr.min(h - yi - 2) {
            for dxi in (-wr).max(1 - xi)..=wr.min(w - xi - 2) {
                let p = (2 * ((yi + dyi) * w + xi + dxi)) as usize;
                let (m, ang) = (g.data[p], g.data[p + 1]);
                let theta = mod_2pi((ang as f64 - a0) as f32);
                let dx = ((xi + dxi) as f64 - x) as f32;
                let dy = ((yi + dyi) as f64 - y) as f32;
                let nx = ((a0.cos() * dx as f64 + a0.sin() * dy as f64) / sbp) as f32;
                let ny = ((-a0.sin() * dx as f64 + a0.cos() * dy as f64) / sbp) as f32;
                let nt = ((8.0 * theta) as f64 / (2.0 * PI)) as f32;
                let win = expn.expn((nx * nx + ny * ny) as f64 / 8.0) as f32;
                let (bx, by, bt) = (floor_f((nx as f64 - 0.5) as f32), floor_f((ny as f64 - 0.5) as f32), floor_f(nt));
                let (rx, ry, rt) =
                    ((nx as f64 - (bx as f64 + 0.5)) as f32, (ny as f64 - (by as f64 + 0.5)) as f32, nt - bt as f32);
                for i in 0..2 {
                    for j in 0..2 {
                        for k in 0..2 {
                            if (-2..2).contains(&(bx + i)) && (-2..2).contains(&(by + j)) {
                                let wt = win
                                    * m
                                    * ((1 - i) as f32 - rx).abs()
                                    * ((1 - j) as f32 - ry).abs()
                                    * ((1 - k) as f32 - rt).abs();
                                d[((by + j + 2) * 32 + (bx + i + 2) * 8 + (bt + k) % 8) as usize] += wt;
                            }
                        }
                    }
                }
            }
        }
        normalize_l2_vlfeat(&mut d);
        for v in d.iter_mut() {
            if (*v as f64) > 0.2 {
                *v = 0.2;
            }
        }
        normalize_l2_vlfeat(&mut d);
        d
    }

    #[test]
    fn vector_and_scalar_sampling_agree_bit_for_bit() {
        let (w, h) = (80, 70);
        let level = Plane {
            w,
            h,
            data: (0..w * h)
                .map(|i| (((i % w) as f32 * 0.41).sin() * ((i / w) as f32 * 0.29).cos() + 1.0) * 0.4)
                .collect(),
        };
        let mut g = Gradient::empty();
        compute_gradient(&level, &mut g);
        let expn = ExpnTable::new();
        for &(x, y, s, a) in
            &[(40.3, 35.7, 2.1, 0.3), (30.0, 40.2, 4.0, 2.9), (43.0, 33.0, 1.7, 6.1), (39.5, 34.5, 3.3, 0.0)]
        {
            let mut scratch = DescriptorScratch::default();
            let mut v = [0.0f32; DESCRIPTOR_DIM];
            assert!(raw_descriptor(&g, &expn, x, y, s, a, 3.0, &mut scratch, &mut v));
            let mut sc = [0.0f32; DESCRIPTOR_DIM];
            let scalar = with_scalar_kernels(|| raw_descriptor(&g, &expn, x, y, s, a, 3.0, &mut scratch, &mut sc));
            assert!(scalar);
            assert_eq!(v, sc);
        }
    }

    #[test]
    fn colmap_bytes_reverse_orientation_bins_and_root_normalise() {
        let mut d = [0.0f32; 128];
        d[0] = 1.0;
        d[1] = 3.0;
        colmap_normalize(&mut d, Normalization::L1Root);
        let mut out = [0u8; 128];
        to_colmap_bytes(&d, &mut out);
        assert_eq!(out[0], (512.0f32 * 0.25f32.sqrt()).round() as u8);
        assert_eq!(out[7], 255); // 512·√0.75 = 443 → clamped, moved from bin 1 to bin 7
        assert!(out.iter().enumerate().all(|(i, &v)| i == 0 || i == 7 || v == 0));
    }
}
