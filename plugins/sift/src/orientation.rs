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
pub(crate) fn compute_gradient(level: &Plane, out: &mut Gradient) {
    let (w, h) = (level.w, level.h);
    out.w = w;
    out.h = h;
    out.data.resize(2 * w * h, 0.0);
    if w == 0 || h == 0 {
        return;
    }
    out.data.par_chunks_mut(2 * w).enumerate().for_each_init(
        || (vec![0.0f32; w], vec![0.0f32; w]),
        |(gxs, gys), (y, row_out)| {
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
    const NBINS: usize = 36;
    let (w, h) = (grad.w as i64, grad.h as i64);
    let xi = (x + 0.5) as i64;
    let yi = (y + 0.5) as i64;
    let sigmaw = 1.5 * sigma;
    let wr = ((3.0 * sigmaw).floor() as i64).max(1);
    if xi < 0 || xi > w - 1 || yi < 0 || yi > h - 1 {
        return 0;
    }
    let mut hist = [0.0f64; NBINS];
    let r2max = (wr * wr) as f64 + 0.6;
    for ys in (-wr).max(-yi)..=wr.min(h - 1 - yi) {
        let dy = (yi + ys) as f64 - y;
        let row = &grad.data[(2 * (yi + ys) * w) as usize..(2 * (yi + ys + 1) * w) as usize];
        for xs in (-wr).max(-xi)..=wr.min(w - 1 - xi) {
            let dx = (xi + xs) as f64 - x;
            let r2 = dx * dx + dy * dy;
            if r2 >= r2max {
                continue;
            }
            let wgt = expn.expn(r2 / (2.0 * sigmaw * sigmaw));
            let px = (2 * (xi + xs)) as usize;
            let m = row[px] as f64;
            let ang = row[px + 1] as f64;
            let fbin = NBINS as f64 * ang / (2.0 * std::f64::consts::PI);
            let bin = floor_d(fbin - 0.5);
            let rbin = fbin - bin as f64 - 0.5;
            hist[((bin + NBINS as i64) % NBINS as i64) as usize] += (1.0 - rbin) * m * wgt;
            hist[((bin + 1) % NBINS as i64) as usize] += rbin * m * wgt;
        }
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
