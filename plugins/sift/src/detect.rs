//! Scale-space extrema of the difference of Gaussians and their sub-pixel refinement
//! (Lowe 2004, §3–4; VLFeat `vl_sift_detect`).
//!
//! With Gaussian levels `G_s` of one octave (`s = s_min..=s_max`), the DoG is `D_s = G_{s+1} - G_s`
//! (computed on the fly from the levels, bit-identical to VLFeat's stored DoG). A pixel `(x, y, s)`,
//! `s ∈ [s_min+1, s_max-2]`, `1 ≤ x ≤ w-2`, `1 ≤ y ≤ h-2`, is a candidate when `D ≥ 0.8·t_p` and `D`
//! is strictly larger than its 26 neighbours, or `D ≤ -0.8·t_p` and strictly smaller.
//!
//! Refinement (up to 5 iterations): central differences give the gradient `g` and Hessian `H` of `D`
//! in `(x, y, s)`; the offset `b = -H⁻¹ g` (Gauss elimination with partial pivoting, `b = 0` when a
//! pivot is below 1e-10). If `|b_x| > 0.6` the sample moves one pixel in x (staying inside
//! `[1, w-2]`), likewise in y; s never moves; stop when nothing moves. The keypoint is kept when
//! `|D + ½ gᵀb| > t_p`, the edge score `(D_xx + D_yy)² / (D_xx D_yy - D_xy²)` lies in
//! `[0, (t_e+1)²/t_e)`, `|b_i| < 1.5`, and the refined position lies inside the octave and
//! `s + b_s ∈ [s_min, s_max]`. Its frame is `x = (x+b_x)·2^o`, `y = (y+b_y)·2^o`,
//! `σ = σ₀·2^{(s+b_s)/S}·2^o` (stored in single precision, as VLFeat's `VlSiftKeypoint`).

use rayon::prelude::*;

use crate::scale_space::Plane;

/// A refined keypoint in VLFeat's conventions: coordinates in pixels of the (possibly
/// downscaled) input with the centre of the top-left pixel at (0, 0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Detection {
    /// Octave index `o`.
    pub o: i32,
    /// Integer DoG level `is` where the extremum was found.
    pub is: i32,
    pub x: f32,
    pub y: f32,
    pub sigma: f32,
}

/// Scale-space parameters shared by all octaves.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ScaleParams {
    /// Levels per octave `S`.
    pub s: i32,
    pub s_min: i32,
    pub s_max: i32,
    /// `σ₀ = 1.6·2^{1/S}`.
    pub sigma0: f64,
    pub peak_thresh: f64,
    pub edge_thresh: f64,
}

/// Finds and refines the DoG extrema of one octave (`levels[i]` is `G_{s_min + i}`), in VLFeat's
/// order: by level, then row, then column.
pub(crate) fn detect_octave(levels: &[Plane], o: i32, p: &ScaleParams) -> Vec<Detection> {
    let (w, h) = (levels[0].w, levels[0].h);
    if w < 3 || h < 3 {
        return Vec::new();
    }
    let mut candidates: Vec<(usize, usize, i32)> = Vec::new();
    for s in p.s_min + 1..=p.s_max - 2 {
        let li = (s - p.s_min) as usize;
        let rows: Vec<Vec<(usize, usize, i32)>> = (1..h - 1)
            .into_par_iter()
            .map_init(
                || vec![0.0f32; w],
                |centre, y| {
                    let mut found = Vec::new();
                    scan_row(levels, li, w, y, p.peak_thresh, centre, |x| found.push((x, y, s)));
                    found
                },
            )
            .collect();
        candidates.extend(rows.into_iter().flatten());
    }
    let xper = 2f64.powi(o);
    candidates.into_par_iter().with_min_len(64).filter_map(|(x, y, s)| refine(levels, o, x, y, s, xper, p)).collect()
}

/// Scans row `y` of DoG level `li` (index of `G_s` in `levels`) for strict 26-neighbourhood
/// extrema and reports their x.
#[inline]
fn scan_row(
    levels: &[Plane],
    li: usize,
    w: usize,
    y: usize,
    peak_thresh: f64,
    centre: &mut [f32],
    mut report: impl FnMut(usize),
) {
    let row = |l: usize, yy: usize| &levels[l].data[yy * w..(yy + 1) * w];
    // g[k][r]: row y-1+r of Gaussian level li-1+k, k = 0..4 (DoG level li-1+k' = g[k'+1] - g[k']).
    let g: [[&[f32]; 3]; 4] = std::array::from_fn(|k| std::array::from_fn(|r| row(li - 1 + k, y - 1 + r)));
    for ((c, &a), &b) in centre.iter_mut().zip(g[1][1]).zip(g[2][1]) {
        *c = b - a;
    }
    let thr = 0.8 * peak_thresh;
    // The smallest f32 t with t ≥ thr in double precision: |v| ≥ t ⟺ v ≥ thr or v ≤ -thr.
    let mut t32 = thr as f32;
    if (t32 as f64) < thr {
        t32 = f32::from_bits(t32.to_bits() + 1);
    }
    let mut x0 = 1;
    #[cfg(target_arch = "x86_64")]
    if crate::scale_space::use_avx2_kernels() {
        // SAFETY: the CPU supports AVX2 (checked at run time).
        x0 = unsafe { scan_row_avx2(&g, centre, t32, &mut report) };
    }
    while x0 < w - 1 {
        let x1 = (x0 + 32).min(w - 1);
        // Branch-free test of a whole chunk (vectorizes); most chunks hold no candidate.
        let any = centre[x0..x1].iter().fold(false, |a, v| a | (v.abs() >= t32));
        if any {
            for x in x0..x1 {
                check_pixel(&g, centre, x, thr, &mut report);
            }
        }
        x0 = x1;
    }
}

/// [`check_pixel`] for eight pixels at a time with AVX2, over `x = 1, 9, 17, …` while the block
/// `x..x+8` and its right neighbours lie in the row; returns the first x left for the scalar scan.
/// Only comparisons and the same single-precision DoG subtractions: the reported pixels are
/// exactly the scalar ones, in the same (increasing) order. `t32` is the single-precision form of
/// the threshold (`v ≥ t32 ⟺ v ≥ thr` in double precision, likewise `v ≤ -t32 ⟺ v ≤ -thr`).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(clippy::needless_range_loop)]
unsafe fn scan_row_avx2(g: &[[&[f32]; 3]; 4], centre: &[f32], t32: f32, report: &mut impl FnMut(usize)) -> usize {
    use std::arch::x86_64::*;
    let w = centre.len();
    let v_t = _mm256_set1_ps(t32);
    let v_mt = _mm256_set1_ps(-t32);
    let mut x = 1;
    while x + 9 <= w {
        let c = centre.as_ptr().add(x);
        let v = _mm256_loadu_ps(c);
        let l = _mm256_loadu_ps(c.sub(1));
        let r = _mm256_loadu_ps(c.add(1));
        let is_max = _mm256_cmp_ps::<_CMP_GE_OQ>(v, v_t);
        let is_min = _mm256_andnot_ps(is_max, _mm256_cmp_ps::<_CMP_LE_OQ>(v, v_mt));
        let mut gt =
            _mm256_and_ps(is_max, _mm256_and_ps(_mm256_cmp_ps::<_CMP_GT_OQ>(v, l), _mm256_cmp_ps::<_CMP_GT_OQ>(v, r)));
        let mut lt =
            _mm256_and_ps(is_min, _mm256_and_ps(_mm256_cmp_ps::<_CMP_LT_OQ>(v, l), _mm256_cmp_ps::<_CMP_LT_OQ>(v, r)));
        if _mm256_movemask_ps(_mm256_or_ps(gt, lt)) != 0 {
            'outer: for k in 0..3usize {
                for rr in 0..3usize {
                    if k == 1 && rr == 1 {
                        continue; // the centre row: its neighbours l, r were tested above
                    }
                    let (ra, rb) = (g[k][rr].as_ptr().add(x), g[k + 1][rr].as_ptr().add(x));
                    for off in [-1isize, 0, 1] {
                        let n = _mm256_sub_ps(_mm256_loadu_ps(rb.offset(off)), _mm256_loadu_ps(ra.offset(off)));
                        gt = _mm256_and_ps(gt, _mm256_cmp_ps::<_CMP_GT_OQ>(v, n));
                        lt = _mm256_and_ps(lt, _mm256_cmp_ps::<_CMP_LT_OQ>(v, n));
                    }
                    if _mm256_movemask_ps(_mm256_or_ps(gt, lt)) == 0 {
                        break 'outer;
                    }
                }
            }
            let mut mask = _mm256_movemask_ps(_mm256_or_ps(gt, lt)) as u32;
            while mask != 0 {
                report(x + mask.trailing_zeros() as usize);
                mask &= mask - 1;
            }
        }
        x += 8;
    }
    x
}

/// The full 26-neighbour test of pixel x (row buffers as in [`scan_row`]).
#[allow(clippy::needless_range_loop)]
#[inline(always)]
fn check_pixel(g: &[[&[f32]; 3]; 4], centre: &[f32], x: usize, thr: f64, report: &mut impl FnMut(usize)) {
    {
        let v = centre[x];
        let vd = v as f64;
        let is_max = vd >= thr;
        if !is_max && vd > -thr {
            return;
        }
        // Cheap early rejection by the two neighbours in the same row (the order of the 26
        // comparisons does not change the outcome).
        let (l, r) = (centre[x - 1], centre[x + 1]);
        let beats_row = if is_max { v > l && v > r } else { v < l && v < r };
        if !beats_row {
            return;
        }
        let mut ok = true;
        'outer: for k in 0..3usize {
            for r in 0..3usize {
                let (ra, rb) = (g[k][r], g[k + 1][r]);
                for xx in x - 1..=x + 1 {
                    if k == 1 && r == 1 && xx == x {
                        continue;
                    }
                    let n = rb[xx] - ra[xx];
                    let beats = if is_max { v > n } else { v < n };
                    if !beats {
                        ok = false;
                        break 'outer;
                    }
                }
            }
        }
        if ok {
            report(x);
        }
    }
}

/// VLFeat's refinement of one candidate (see the module docs). Returns `None` when rejected.
fn refine(levels: &[Plane], o: i32, x0: usize, y0: usize, s: i32, xper: f64, p: &ScaleParams) -> Option<Detection> {
    let (w, h) = (levels[0].w as i64, levels[0].h as i64);
    let li = (s - p.s_min) as i64;
    // DoG D_{s+ds} at (x+dx, y+dy).
    let at = |x: i64, y: i64, ds: i64| -> f64 {
        let l = (li + ds) as usize;
        let idx = (y * w + x) as usize;
        (levels[l + 1].data[idx] - levels[l].data[idx]) as f64
    };
    let (mut x, mut y) = (x0 as i64, y0 as i64);
    let (mut dx, mut dy) = (0i64, 0i64);
    let mut b = [0.0f64; 3];
    let (mut gx, mut gy, mut gs) = (0.0, 0.0, 0.0);
    let (mut dxx, mut dyy, mut dxy) = (0.0, 0.0, 0.0);
    for _ in 0..5 {
        x += dx;
        y += dy;
        let c = at(x, y, 0);
        gx = 0.5 * (at(x + 1, y, 0) - at(x - 1, y, 0));
        gy = 0.5 * (at(x, y + 1, 0) - at(x, y - 1, 0));
        gs = 0.5 * (at(x, y, 1) - at(x, y, -1));
        dxx = at(x + 1, y, 0) + at(x - 1, y, 0) - 2.0 * c;
        dyy = at(x, y + 1, 0) + at(x, y - 1, 0) - 2.0 * c;
        let dss = at(x, y, 1) + at(x, y, -1) - 2.0 * c;
        dxy = 0.25 * (at(x + 1, y + 1, 0) + at(x - 1, y - 1, 0) - at(x - 1, y + 1, 0) - at(x + 1, y - 1, 0));
        let dxs = 0.25 * (at(x + 1, y, 1) + at(x - 1, y, -1) - at(x - 1, y, 1) - at(x + 1, y, -1));
        let dys = 0.25 * (at(x, y + 1, 1) + at(x, y - 1, -1) - at(x, y - 1, 1) - at(x, y + 1, -1));
        // Column-major A as in VLFeat (symmetric, so the layout only matters for the pivoting order).
        let mut a = [[dxx, dxy, dxs], [dxy, dyy, dys], [dxs, dys, dss]];
        b = [-gx, -gy, -gs];
        solve3(&mut a, &mut b);
        dx = if b[0] > 0.6 && x < w - 2 { 1 } else { 0 } + if b[0] < -0.6 && x > 1 { -1 } else { 0 };
        dy = if b[1] > 0.6 && y < h - 2 { 1 } else { 0 } + if b[1] < -0.6 && y > 1 { -1 } else { 0 };
        if dx == 0 && dy == 0 {
            break;
        }
    }
    let val = at(x, y, 0) + 0.5 * (gx * b[0] + gy * b[1] + gs * b[2]);
    let score = (dxx + dyy) * (dxx + dyy) / (dxx * dyy - dxy * dxy);
    let (xn, yn, sn) = (x as f64 + b[0], y as f64 + b[1], s as f64 + b[2]);
    let te = p.edge_thresh;
    let good = val.abs() > p.peak_thresh
        && score < (te + 1.0) * (te + 1.0) / te
        && score >= 0.0
        && b[0].abs() < 1.5
        && b[1].abs() < 1.5
        && b[2].abs() < 1.5
        && xn >= 0.0
        && xn <= (w - 1) as f64
        && yn >= 0.0
        && yn <= (h - 1) as f64
        && sn >= p.s_min as f64
        && sn <= p.s_max as f64;
    good.then(|| Detection {
        o,
        is: s,
        x: (xn * xper) as f32,
        y: (yn * xper) as f32,
        sigma: (p.sigma0 * 2f64.powf(sn / p.s as f64) * xper) as f32,
    })
}

/// VLFeat's 3×3 Gauss elimination with partial pivoting followed by back substitution; `b` becomes
/// the solution, or 0 when a pivot magnitude is below 1e-10. `a[i][j]` is row i, column j.
#[allow(clippy::needless_range_loop)]
fn solve3(a: &mut [[f64; 3]; 3], b: &mut [f64; 3]) {
    for j in 0..3 {
        let (mut maxa, mut maxabsa, mut maxi) = (0.0f64, 0.0f64, usize::MAX);
        for (i, row) in a.iter().enumerate().skip(j) {
            let v = row[j];
            if v.abs() > maxabsa {
                maxa = v;
                maxabsa = v.abs();
                maxi = i;
            }
        }
        if maxabsa < 1e-10f32 as f64 {
            *b = [0.0; 3];
            break;
        }
        let i = maxi;
        for jj in j..3 {
            let t = a[i][jj];
            a[i][jj] = a[j][jj];
            a[j][jj] = t;
            a[j][jj] /= maxa;
        }
        b.swap(i, j);
        b[j] /= maxa;
        for ii in j + 1..3 {
            let f = a[ii][j];
            for jj in j..3 {
                a[ii][jj] -= f * a[j][jj];
            }
            b[ii] -= f * b[j];
        }
    }
    for i in (1..3).rev() {
        let f = b[i];
        for ii in (0..i).rev() {
            b[ii] -= f * a[ii][i];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The AVX2 scan reports exactly the scalar scan's extrema, in the same order, on noise levels
    /// full of extrema of both signs, near-threshold values and ties, for row widths that leave
    /// every tail length (w - 1 - 8k = 0..7) to the scalar part.
    #[test]
    fn vector_and_scalar_scans_report_the_same_extrema() {
        let mut state = 12345u64;
        let mut next = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((state >> 40) as f32 / (1u64 << 24) as f32) - 0.5
        };
        let mut total = 0;
        for w in [3usize, 9, 10, 17, 40, 41, 42, 43, 44, 45, 46, 47] {
            let h = 6;
            // Quantised values make exact ties (a strict extremum must beat an equal neighbour).
            let levels: Vec<Plane> = (0..5)
                .map(|_| Plane { w, h, data: (0..w * h).map(|_| (next() * 64.0).round() / 256.0).collect() })
                .collect();
            for thr in [0.01, 0.05, 0.2] {
                for li in 1..=2 {
                    for y in 1..h - 1 {
                        let mut centre = vec![0.0f32; w];
                        let mut fast = Vec::new();
                        scan_row(&levels, li, w, y, thr, &mut centre, |x| fast.push(x));
                        let mut slow = Vec::new();
                        crate::scale_space::with_scalar_kernels(|| {
                            scan_row(&levels, li, w, y, thr, &mut centre, |x| slow.push(x))
                        });
                        assert_eq!(fast, slow, "w {w} thr {thr} level {li} row {y}");
                        total += slow.len();
                    }
                }
            }
        }
        assert!(total > 100, "too few extrema to compare: {total}");
    }

    #[test]
    fn solve3_solves_a_pivoting_system_and_gives_up_on_singular_ones() {
        let m = [[0.0, 2.0, 1.0], [1.0, 1.0, 0.0], [3.0, 0.0, 1.0]];
        let x = [1.0, -2.0, 0.5];
        let mut b = [0.0; 3];
        for i in 0..3 {
            b[i] = (0..3).map(|j| m[i][j] * x[j]).sum();
        }
        let mut a = m;
        solve3(&mut a, &mut b);
        for i in 0..3 {
            assert!((b[i] - x[i]).abs() < 1e-12, "{b:?}");
        }
        let mut a = [[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 0.0]];
        let mut b = [1.0, 2.0, 3.0];
        solve3(&mut a, &mut b);
        assert_eq!(b, [0.0; 3]);
    }
}
