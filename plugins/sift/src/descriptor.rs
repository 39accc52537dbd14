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

use crate::fastmath::{mod_2pi, ExpnTable, EPSILON_F};
use crate::options::Normalization;
use crate::orientation::Gradient;

pub(crate) const DESCRIPTOR_DIM: usize = 128;
const NBO: i32 = 8;
const NBP: i32 = 4;

/// VLFeat's `vl_floor_f`.
#[inline(always)]
fn floor_f(x: f32) -> i32 {
    x.floor() as i32
}

/// VLFeat's raw (L2 / clamp / L2) descriptor of the keypoint at octave coordinates `(x, y)`, octave
/// scale `sigma`, orientation `angle0`. Returns `false` (leaving `descr` untouched, as VLFeat does)
/// when the keypoint is outside `[0, w) × [0, h-1)`.
pub(crate) fn raw_descriptor(
    grad: &Gradient,
    expn: &ExpnTable,
    x: f64,
    y: f64,
    sigma: f64,
    angle0: f64,
    magnif: f64,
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
    let wr = (2f64.sqrt() * sbp * (NBP + 1) as f64 / 2.0 + 0.5).floor() as i64;
    let wsigma = (NBP / 2) as f32;
    let win_den = 2.0 * wsigma as f64 * wsigma as f64;
    descr.fill(0.0);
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
        let dxi_lo = (lo + x - xi as f64).floor() as i64 - 1;
        let dxi_hi = (hi + x - xi as f64).ceil() as i64 + 1;
        let start = (-wr).max(1 - xi).max(dxi_lo.max(-(1 << 30)));
        let end = wr.min(w - xi - 2).min(dxi_hi.min(1 << 30));
        if start > end {
            continue;
        }
        let row = &grad.data[(2 * (yi + dyi) * w) as usize..(2 * (yi + dyi + 1) * w) as usize];
        for dxi in start..=end {
            let px = (2 * (xi + dxi)) as usize;
            let m = row[px];
            let angle = row[px + 1];
            let dx = ((xi + dxi) as f64 - x) as f32;
            let nx = ((ct0 * dx as f64 + st0 * dy as f64) / sbp) as f32;
            let ny = ((-st0 * dx as f64 + ct0 * dy as f64) / sbp) as f32;
            if nx.abs() >= 2.5 || ny.abs() >= 2.5 {
                continue;
            }
            let theta = mod_2pi((angle as f64 - angle0) as f32);
            let nt = (((NBO as f32) * theta) as f64 / (2.0 * PI)) as f32;
            let win = expn.expn((nx * nx + ny * ny) as f64 / win_den) as f32;
            let binx = floor_f((nx as f64 - 0.5) as f32);
            let biny = floor_f((ny as f64 - 0.5) as f32);
            let bint = floor_f(nt);
            let rbinx = (nx as f64 - (binx as f64 + 0.5)) as f32;
            let rbiny = (ny as f64 - (biny as f64 + 0.5)) as f32;
            let rbint = nt - bint as f32;
            for dbinx in 0..2 {
                let bx = binx + dbinx;
                if !(-(NBP / 2)..NBP / 2).contains(&bx) {
                    continue;
                }
                for dbiny in 0..2 {
                    let by = biny + dbiny;
                    if !(-(NBP / 2)..NBP / 2).contains(&by) {
                        continue;
                    }
                    for dbint in 0..2 {
                        let weight = win
                            * m
                            * ((1 - dbinx) as f32 - rbinx).abs()
                            * ((1 - dbiny) as f32 - rbiny).abs()
                            * ((1 - dbint) as f32 - rbint).abs();
                        let t = (bint + dbint) % NBO;
                        let idx = ((by + NBP / 2) * NBO * NBP + (bx + NBP / 2) * NBO + t) as usize;
                        descr[idx] += weight;
                    }
                }
            }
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
            assert!(raw_descriptor(&g, &expn, x, y, s, a, 3.0, &mut fast));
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
