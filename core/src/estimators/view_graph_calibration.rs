//! View-graph calibration: the focal length of every camera from the fundamental matrices of
//! its verified pairs, before any pose is averaged (GLOMAP's `ViewGraphCalibrator`, which
//! COLMAP's global mapper runs first; the cost is Fetzer, Steger and Navab, *Stable Intrinsic
//! Auto-Calibration from Fundamental Matrices of Devices with Uncorrelated Camera Parameters*,
//! WACV 2020).
//!
//! Why: without a prior, a camera's focal length is COLMAP's guess `1.2 · max(width, height)`,
//! which is off by 30–100 % on ordinary scenes (a 1600×1200 DTU camera: 1920 vs 2829). Every
//! relative pose recovered from `F` with that guess is distorted, and so is every star built
//! from those poses. Measured on dtu_robot_vase: AUC@3 36.3 with the guess, 69.6 with the true
//! focal length given as a prior.
//!
//! # Cost (Fetzer et al. §3, eq. 8–14)
//!
//! For a pair `i → j` with `x_jᵀ F x_i = 0` and principal points `c_i`, `c_j`, let
//! `G = K_jᵀ F K_i` with `K = [[1, 0, c_x], [0, 1, c_y], [0, 0, 1]]` (principal points factored
//! out first, as COLMAP does: numerically steadier), `G = U diag(s) Vᵀ`. With `u_k`, `v_k` the
//! columns of `U`, `V`:
//!
//! ```text
//! a_i = (s₀²(v₀ₓ² + v₀ᵧ²), s₀s₁(v₀ₓv₁ₓ + v₀ᵧv₁ᵧ), s₁²(v₁ₓ² + v₁ᵧ²))
//! b_i = (s₀² v₀𝓏², s₀s₁ v₀𝓏v₁𝓏, s₁² v₁𝓏²)
//! a_j = (u₁ₓ² + u₁ᵧ², −(u₀ₓu₁ₓ + u₀ᵧu₁ᵧ), u₀ₓ² + u₀ᵧ²)
//! b_j = (u₁𝓏², −u₀𝓏u₁𝓏, u₀𝓏²)
//! d_uv = (a_i[u]a_j[v] − a_i[v]a_j[u], a_i[u]b_j[v] − a_i[v]b_j[u],
//!         b_i[u]a_j[v] − b_i[v]a_j[u], b_i[u]b_j[v] − b_i[v]b_j[u])
//! ```
//!
//! (eq. 11 with the sign of `a_j[1]`, `b_j[1]` as in eq. 8 — the paper's eq. 11 has it wrong;
//! eq. 12 for `d₀₁`, `d₁₂`). The two residuals (eq. 13, 14) are the relative disagreement of
//! each focal length with the one the other implies:
//!
//! ```text
//! r₁ = (f_i² − K₁)/f_i²,  K₁ = −(f_j² d₀₁[2] + d₀₁[3]) / (f_j² d₀₁[0] + d₀₁[1])
//! r₂ = (f_j² − K₂)/f_j²,  K₂ = −(f_i² d₁₂[1] + d₁₂[3]) / (f_i² d₁₂[0] + d₁₂[2])
//! ```
//!
//! Both vanish at the true focal lengths of a noise-free `F`.
//!
//! # Solve
//!
//! One unknown per camera without a prior focal length (cameras with one, or fixed by the
//! caller, stay constant); a pair whose two images share a camera gives residuals in that one
//! unknown. `min Σ_pairs ρ(‖r‖²)` with the Cauchy loss `ρ(s) = a² log(1 + s/a²)`, `a =
//! loss_scale` (GLOMAP: 0.01), by Levenberg–Marquardt on the iteratively re-weighted normal
//! equations (weight `ρ'(s) = 1/(1 + s/a²)` per pair), focal lengths kept ≥ 1e-3, until the
//! relative cost decrease is below `function_tolerance` or `max_iterations`.
//!
//! # Result
//!
//! An estimate whose ratio to the starting focal length lies outside
//! `[min_focal_ratio, max_focal_ratio]` is rejected (the camera keeps its starting value, as
//! GLOMAP's `ConvertBackResults`). So is one that the camera's own observations do not support:
//! the median residual norm of the observations touching it at the solution must be at most
//! `max_median_error` (gluemap, not GLOMAP). Focal lengths are unobservable from `F` when the two
//! optical axes meet (Bougnoux, ICCV 1998), which is how turntable and ring captures are shot:
//! there every pair's best focal length differs wildly and none fits, and GLOMAP's estimate is
//! noise. Measured on ../shared/data (median of the per-pair best focal length, and the relative
//! IQR of those): fountain-P11 1373 px (true 1380), IQR 2 %, fitting residual ≈ 0.01;
//! templeSparseRing 982 px (true 1520), IQR 363 %, residual ≈ 0.7; dtu_robot_vase IQR 96 %,
//! residual ≈ 1.4; the joint estimate on temple moved the guess 768 → 707 px, away from the truth. Every pair's residual norm at the solution is returned; a pair
//! above `max_calibration_error` is counted (GLOMAP marks it invalid, then its relative-pose
//! re-estimation validates every pair again by its configuration, so the mark has no effect
//! there; the caller decides).

#![allow(clippy::neg_cmp_op_on_partial_ord)] // `!(x > 0)` also rejects NaN

use std::collections::{BTreeMap, BTreeSet};

use nalgebra::{Matrix3, Vector3, Vector4};

use super::sparse_spd::{SpdPattern, SpdSolver, SpdSolverOptions};
use super::EstimatorError;
use crate::scene::{Camera, CameraId};

/// Options of [`calibrate_focal_lengths`]; defaults are GLOMAP's `ViewGraphCalibratorOptions`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewGraphCalibrationOptions {
    /// Smallest accepted ratio of the estimate to the starting focal length.
    pub min_focal_ratio: f64,
    /// Largest accepted ratio of the estimate to the starting focal length.
    pub max_focal_ratio: f64,
    /// A pair whose residual norm at the solution exceeds this is counted as inconsistent.
    pub max_calibration_error: f64,
    /// A camera's estimate is kept only when the median residual norm of its observations at
    /// the solution is at most this (relative error of `f²`, see the module documentation).
    pub max_median_error: f64,
    /// Scale `a` of the Cauchy loss on the squared residual norm.
    pub loss_scale: f64,
    pub max_iterations: usize,
    /// Stop when the relative cost decrease of an accepted step is below this.
    pub function_tolerance: f64,
}

impl Default for ViewGraphCalibrationOptions {
    fn default() -> Self {
        Self {
            min_focal_ratio: 0.1,
            max_focal_ratio: 10.0,
            max_calibration_error: 2.0,
            max_median_error: 0.1,
            loss_scale: 0.01,
            max_iterations: 100,
            function_tolerance: 1e-5,
        }
    }
}

/// One verified pair: `x₂ᵀ F x₁ = 0` between an image of `camera1` and one of `camera2`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FundamentalObservation {
    pub camera1: CameraId,
    pub camera2: CameraId,
    pub f: Matrix3<f64>,
}

/// What [`calibrate_focal_lengths`] found.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ViewGraphCalibration {
    /// The focal length of every camera that took part and was free, after the solve; a
    /// rejected estimate is not here (the camera keeps its starting value).
    pub focal_lengths: BTreeMap<CameraId, f64>,
    /// Cameras whose estimate was rejected; they keep their starting value.
    pub rejected: Vec<RejectedFocalLength>,
    /// Residual norm `‖(r₁, r₂)‖` of every observation at the solution, in input order.
    pub pair_errors: Vec<f64>,
    /// How many observations have `pair_errors > max_calibration_error`.
    pub num_inconsistent_pairs: usize,
    pub iterations: usize,
    pub initial_cost: f64,
    pub final_cost: f64,
}

/// A camera whose estimate [`calibrate_focal_lengths`] did not keep.
#[derive(Debug, Clone, PartialEq)]
pub struct RejectedFocalLength {
    pub camera_id: CameraId,
    pub estimate: f64,
    pub initial: f64,
    /// Median residual norm of the camera's observations at the estimate.
    pub median_error: f64,
    /// Why, in words.
    pub reason: String,
}

/// The coefficient vectors `d₀₁`, `d₁₂` of Fetzer et al. eq. 12 for `F` (see the module
/// documentation); `principal_point1` belongs to the image `F` maps from.
pub fn fetzer_coefficients(
    f: &Matrix3<f64>,
    principal_point1: [f64; 2],
    principal_point2: [f64; 2],
) -> Option<[Vector4<f64>; 2]> {
    let k = |c: [f64; 2]| Matrix3::new(1.0, 0.0, c[0], 0.0, 1.0, c[1], 0.0, 0.0, 1.0);
    let g = k(principal_point2).transpose() * f * k(principal_point1);
    if !g.iter().all(|v| v.is_finite()) {
        return None;
    }
    let svd = g.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    // Columns by decreasing singular value (nalgebra does not promise an order).
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| svd.singular_values[b].total_cmp(&svd.singular_values[a]));
    let s = [svd.singular_values[order[0]], svd.singular_values[order[1]]];
    let col_u = |k: usize| -> Vector3<f64> { u.column(order[k]).into_owned() };
    let col_v = |k: usize| -> Vector3<f64> { v_t.row(order[k]).transpose() };
    let (u0, u1, v0, v1) = (col_u(0), col_u(1), col_v(0), col_v(1));

    let ai = Vector3::new(
        s[0] * s[0] * (v0[0] * v0[0] + v0[1] * v0[1]),
        s[0] * s[1] * (v0[0] * v1[0] + v0[1] * v1[1]),
        s[1] * s[1] * (v1[0] * v1[0] + v1[1] * v1[1]),
    );
    let aj =
        Vector3::new(u1[0] * u1[0] + u1[1] * u1[1], -(u0[0] * u1[0] + u0[1] * u1[1]), u0[0] * u0[0] + u0[1] * u0[1]);
    let bi = Vector3::new(s[0] * s[0] * v0[2] * v0[2], s[0] * s[1] * v0[2] * v1[2], s[1] * s[1] * v1[2] * v1[2]);
    let bj = Vector3::new(u1[2] * u1[2], -(u0[2] * u1[2]), u0[2] * u0[2]);
    let d = |p: usize, q: usize| {
        Vector4::new(
            ai[p] * aj[q] - ai[q] * aj[p],
            ai[p] * bj[q] - ai[q] * bj[p],
            bi[p] * aj[q] - bi[q] * aj[p],
            bi[p] * bj[q] - bi[q] * bj[p],
        )
    };
    Some([d(1, 0), d(2, 1)])
}

/// `den`, or a tiny positive number where it is exactly zero (as COLMAP).
fn nonzero(den: f64) -> f64 {
    if den == 0.0 {
        1e-6
    } else {
        den
    }
}

/// The residuals `(r₁, r₂)` of Fetzer et al. eq. 13–14 and their derivatives
/// `[[∂r₁/∂f₁, ∂r₁/∂f₂], [∂r₂/∂f₁, ∂r₂/∂f₂]]`.
pub fn fetzer_residuals(d: &[Vector4<f64>; 2], f1: f64, f2: f64) -> ([f64; 2], [[f64; 2]; 2]) {
    let (u1, u2) = (f1 * f1, f2 * f2);
    let [d01, d12] = d;
    // r₁ = 1 − K₁(f₂²)/f₁²
    let den1 = nonzero(u2 * d01[0] + d01[1]);
    let k1 = -(u2 * d01[2] + d01[3]) / den1;
    let dk1_du2 = -(d01[2] * d01[1] - d01[3] * d01[0]) / (den1 * den1);
    let r1 = (u1 - k1) / u1;
    let dr1 = [2.0 * k1 / (u1 * f1), -dk1_du2 * 2.0 * f2 / u1];
    // r₂ = 1 − K₂(f₁²)/f₂²
    let den2 = nonzero(u1 * d12[0] + d12[2]);
    let k2 = -(u1 * d12[1] + d12[3]) / den2;
    let dk2_du1 = -(d12[1] * d12[2] - d12[3] * d12[0]) / (den2 * den2);
    let r2 = (u2 - k2) / u2;
    let dr2 = [-dk2_du1 * 2.0 * f1 / u2, 2.0 * k2 / (u2 * f2)];
    ([r1, r2], [dr1, dr2])
}

/// One usable observation: its coefficients and the unknown (or constant) of each side.
struct Term {
    index: usize,
    d: [Vector4<f64>; 2],
    camera1: CameraId,
    camera2: CameraId,
}

impl Term {
    /// `‖(r₁, r₂)‖²` at the focal lengths `focal`.
    fn squared_error(&self, focal: &BTreeMap<CameraId, f64>) -> f64 {
        let (r, _) = fetzer_residuals(&self.d, focal[&self.camera1], focal[&self.camera2]);
        r[0] * r[0] + r[1] * r[1]
    }
}

/// Estimates the focal length of every camera of `cameras` that appears in `observations`, is
/// not in `fixed` and has no prior focal length (see the module documentation). Starting
/// values are the cameras' mean focal lengths. An observation naming an unknown camera is an
/// error; one whose `F` is not finite is skipped (its error is reported as NaN).
pub fn calibrate_focal_lengths(
    cameras: &BTreeMap<CameraId, Camera>,
    fixed: &BTreeSet<CameraId>,
    observations: &[FundamentalObservation],
    options: &ViewGraphCalibrationOptions,
) -> Result<ViewGraphCalibration, EstimatorError> {
    if !(options.loss_scale > 0.0)
        || !(options.min_focal_ratio > 0.0)
        || options.max_focal_ratio < options.min_focal_ratio
    {
        return Err(EstimatorError::InvalidInput(format!("view-graph calibration options out of range: {options:?}")));
    }
    let mut terms = Vec::with_capacity(observations.len());
    for (index, o) in observations.iter().enumerate() {
        let (Some(c1), Some(c2)) = (cameras.get(&o.camera1), cameras.get(&o.camera2)) else {
            return Err(EstimatorError::InvalidInput(format!(
                "fundamental observation {index} names camera {} or {} that does not exist",
                o.camera1, o.camera2
            )));
        };
        if let Some(d) = fetzer_coefficients(&o.f, c1.principal_point(), c2.principal_point()) {
            terms.push(Term { index, d, camera1: o.camera1, camera2: o.camera2 });
        }
    }
    // Unknowns: the free cameras that some observation touches.
    let mut unknown_of: BTreeMap<CameraId, usize> = BTreeMap::new();
    for t in &terms {
        for c in [t.camera1, t.camera2] {
            let free = !fixed.contains(&c) && !cameras[&c].has_prior_focal_length;
            if free && !unknown_of.contains_key(&c) {
                let k = unknown_of.len();
                unknown_of.insert(c, k);
            }
        }
    }
    let start: BTreeMap<CameraId, f64> = cameras.iter().map(|(&id, c)| (id, c.mean_focal_length())).collect();
    let mut focal = start.clone();
    let n = unknown_of.len();
    let mut result = ViewGraphCalibration::default();
    let a2 = options.loss_scale * options.loss_scale;
    let cost_of = |focal: &BTreeMap<CameraId, f64>| -> f64 {
        terms
            .iter()
            .map(|t| {
                let s = t.squared_error(focal);
                if s.is_finite() {
                    a2 * (1.0 + s / a2).ln()
                } else {
                    f64::INFINITY
                }
            })
            .sum()
    };
    result.initial_cost = cost_of(&focal);
    let mut cost = result.initial_cost;
    if n > 0 && cost.is_finite() {
        let pattern = SpdPattern::new(
            n,
            terms.iter().filter_map(|t| Some((*unknown_of.get(&t.camera1)?, *unknown_of.get(&t.camera2)?))),
        );
        let mut solver = SpdSolver::new(pattern, SpdSolverOptions::default())?;
        let mut lambda = 1e-4;
        let mut values = vec![0.0; solver.pattern().nnz()];
        let mut gradient = vec![0.0; n];
        while result.iterations < options.max_iterations {
            result.iterations += 1;
            // Re-weighted normal equations H = Σ w JᵀJ, g = Σ w Jᵀr.
            values.iter_mut().for_each(|v| *v = 0.0);
            gradient.iter_mut().for_each(|v| *v = 0.0);
            for t in &terms {
                let (r, j) = fetzer_residuals(&t.d, focal[&t.camera1], focal[&t.camera2]);
                let s = r[0] * r[0] + r[1] * r[1];
                if !s.is_finite() {
                    continue;
                }
                let w = 1.0 / (1.0 + s / a2);
                // Columns of the unknowns (a shared camera sums its two columns).
                let mut cols: [(Option<usize>, [f64; 2]); 2] = [
                    (unknown_of.get(&t.camera1).copied(), [j[0][0], j[1][0]]),
                    (unknown_of.get(&t.camera2).copied(), [j[0][1], j[1][1]]),
                ];
                if cols[0].0.is_some() && cols[0].0 == cols[1].0 {
                    cols[0].1 = [cols[0].1[0] + cols[1].1[0], cols[0].1[1] + cols[1].1[1]];
                    cols[1].0 = None;
                }
                for (ka, (ia, ja)) in cols.iter().enumerate() {
                    let Some(ia) = *ia else { continue };
                    gradient[ia] += w * (ja[0] * r[0] + ja[1] * r[1]);
                    for (ib, jb) in cols.iter().skip(ka) {
                        let Some(ib) = *ib else { continue };
                        if let Some(slot) = solver.pattern().slot(ia, ib) {
                            values[slot] += w * (ja[0] * jb[0] + ja[1] * jb[1]);
                        }
                    }
                }
            }
            let diag: Vec<f64> = (0..n).map(|i| values[solver.pattern().diag_slot(i)]).collect();
            let mut improved = false;
            for _ in 0..20 {
                let mut damped = values.clone();
                for (i, &d) in diag.iter().enumerate() {
                    damped[solver.pattern().diag_slot(i)] = d * (1.0 + lambda) + 1e-12;
                }
                let mut step: Vec<f64> = gradient.iter().map(|g| -g).collect();
                if solver.factorize(&damped).is_err() || solver.solve_in_place(&mut step, 1).is_err() {
                    lambda *= 10.0;
                    continue;
                }
                let mut candidate = focal.clone();
                for (&c, &k) in &unknown_of {
                    let f = candidate.get_mut(&c).expect("every unknown has a focal length");
                    *f = (*f + step[k]).max(1e-3);
                }
                let new_cost = cost_of(&candidate);
                if new_cost.is_finite() && new_cost <= cost {
                    let decrease = (cost - new_cost) / cost.max(f64::MIN_POSITIVE);
                    focal = candidate;
                    cost = new_cost;
                    lambda = (lambda / 3.0).max(1e-12);
                    improved = decrease >= options.function_tolerance;
                    break;
                }
                lambda *= 4.0;
            }
            if !improved {
                break;
            }
        }
    }
    result.final_cost = cost;
    let error_of = |t: &Term, focal: &BTreeMap<CameraId, f64>| t.squared_error(focal).sqrt();
    let mut errors_of: BTreeMap<CameraId, Vec<f64>> = BTreeMap::new();
    for t in &terms {
        let e = error_of(t, &focal);
        for c in BTreeSet::from([t.camera1, t.camera2]) {
            errors_of.entry(c).or_default().push(if e.is_finite() { e } else { f64::INFINITY });
        }
    }
    for &c in unknown_of.keys() {
        let (estimate, initial) = (focal[&c], start[&c]);
        let ratio = estimate / initial;
        let median_error = errors_of.get_mut(&c).map_or(f64::INFINITY, |v| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        });
        let reason = if !(ratio.is_finite() && (options.min_focal_ratio..=options.max_focal_ratio).contains(&ratio)) {
            Some(format!(
                "estimate {estimate:.1} px is {ratio:.3}x the start {initial:.1} px, outside [{}, {}]",
                options.min_focal_ratio, options.max_focal_ratio
            ))
        } else if !(median_error <= options.max_median_error) {
            Some(format!(
                "its pairs do not determine it (median residual {median_error:.3} > {}: optical axes that meet, as in turntable and ring captures, or mostly planar pairs)",
                options.max_median_error
            ))
        } else {
            None
        };
        match reason {
            None => {
                result.focal_lengths.insert(c, estimate);
            }
            Some(reason) => {
                result.rejected.push(RejectedFocalLength { camera_id: c, estimate, initial, median_error, reason });
                focal.insert(c, initial);
            }
        }
    }
    result.pair_errors = vec![f64::NAN; observations.len()];
    for t in &terms {
        result.pair_errors[t.index] = error_of(t, &focal);
    }
    result.num_inconsistent_pairs =
        result.pair_errors.iter().filter(|e| e.is_finite() && **e > options.max_calibration_error).count();
    Ok(result)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::essential::essential_from_pose;
    use crate::scene::CameraModelId;
    use nalgebra::{Rotation3, Vector3};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn k(f: f64, c: [f64; 2]) -> Matrix3<f64> {
        Matrix3::new(f, 0.0, c[0], 0.0, f, c[1], 0.0, 0.0, 1.0)
    }

    /// `F = K₂⁻ᵀ E K₁⁻¹` of a random rigid motion.
    fn fundamental(rng: &mut ChaCha8Rng, f1: f64, c1: [f64; 2], f2: f64, c2: [f64; 2]) -> Matrix3<f64> {
        let r = Rotation3::from_scaled_axis(Vector3::new(
            rng.random_range(-0.3..0.3),
            rng.random_range(-0.3..0.3),
            rng.random_range(-0.3..0.3),
        ));
        let t = Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-0.3..0.3), rng.random_range(-0.3..0.3));
        let e = essential_from_pose(r.matrix(), &t);
        let f = k(f2, c2).try_inverse().unwrap().transpose() * e * k(f1, c1).try_inverse().unwrap();
        f / f.norm()
    }

    fn camera(id: CameraId, guess: f64, w: u64, h: u64) -> Camera {
        Camera::new(id, CameraModelId::SimpleRadial, guess, w, h)
    }

    #[test]
    fn residuals_vanish_at_the_true_focal_lengths_and_derivatives_match_finite_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..20 {
            let (f1, f2) = (rng.random_range(500.0..3000.0), rng.random_range(500.0..3000.0));
            let (c1, c2) = ([640.0, 480.0], [800.0, 600.0]);
            let d = fetzer_coefficients(&fundamental(&mut rng, f1, c1, f2, c2), c1, c2).unwrap();
            let (r, _) = fetzer_residuals(&d, f1, f2);
            assert!(r[0].abs() < 1e-4 && r[1].abs() < 1e-4, "{r:?}");
            // Derivatives at a point away from the solution.
            let (g1, g2) = (f1 * 1.3, f2 * 0.8);
            let (_, j) = fetzer_residuals(&d, g1, g2);
            for (col, (df1, df2)) in [(1e-3 * g1, 0.0), (0.0, 1e-3 * g2)].into_iter().enumerate() {
                let (rp, _) = fetzer_residuals(&d, g1 + df1, g2 + df2);
                let (rm, _) = fetzer_residuals(&d, g1 - df1, g2 - df2);
                let h = 2.0 * (df1 + df2);
                for row in 0..2 {
                    let fd = (rp[row] - rm[row]) / h;
                    let tol = 1e-5 * fd.abs().max(j[row][col].abs()).max(1e-9);
                    assert!((fd - j[row][col]).abs() < tol.max(1e-12), "row {row} col {col}: {fd} vs {}", j[row][col]);
                }
            }
        }
    }

    #[test]
    fn a_shared_camera_is_calibrated_from_a_wrong_guess_despite_outlier_pairs() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let truth = 2829.0;
        let cams: BTreeMap<CameraId, Camera> = [(1, camera(1, 1920.0, 1600, 1200))].into();
        let c = cams[&1].principal_point();
        let mut obs: Vec<FundamentalObservation> = (0..40)
            .map(|_| FundamentalObservation { camera1: 1, camera2: 1, f: fundamental(&mut rng, truth, c, truth, c) })
            .collect();
        // A quarter of the pairs with a matrix of some other geometry.
        for o in obs.iter_mut().step_by(4) {
            o.f = fundamental(&mut rng, 900.0, c, 5000.0, c);
        }
        let r = calibrate_focal_lengths(&cams, &BTreeSet::new(), &obs, &Default::default()).unwrap();
        let f = r.focal_lengths[&1];
        assert!((f - truth).abs() / truth < 1e-3, "estimated {f}, true {truth}");
        assert!(r.final_cost < r.initial_cost);
        // The consistent pairs fit, the others do not.
        for (k, e) in r.pair_errors.iter().enumerate() {
            if k % 4 != 0 {
                assert!(*e < 1e-3, "pair {k}: {e}");
            }
        }
    }

    #[test]
    fn separate_cameras_fixed_cameras_and_rejected_estimates() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (t1, t2) = (1200.0, 2400.0);
        let mut cams: BTreeMap<CameraId, Camera> =
            [(1, camera(1, 1536.0, 1280, 960)), (2, camera(2, 1536.0, 1280, 960)), (3, camera(3, 2400.0, 1280, 960))]
                .into();
        cams.get_mut(&3).unwrap().has_prior_focal_length = true;
        let (c1, c2, c3) = (cams[&1].principal_point(), cams[&2].principal_point(), cams[&3].principal_point());
        let mut obs = Vec::new();
        for _ in 0..10 {
            obs.push(FundamentalObservation { camera1: 1, camera2: 2, f: fundamental(&mut rng, t1, c1, t2, c2) });
            obs.push(FundamentalObservation { camera1: 1, camera2: 3, f: fundamental(&mut rng, t1, c1, t2, c3) });
            obs.push(FundamentalObservation { camera1: 3, camera2: 2, f: fundamental(&mut rng, t2, c3, t2, c2) });
        }
        let r = calibrate_focal_lengths(&cams, &BTreeSet::new(), &obs, &Default::default()).unwrap();
        assert!((r.focal_lengths[&1] - t1).abs() < 1.0, "{:?}", r.focal_lengths);
        assert!((r.focal_lengths[&2] - t2).abs() < 1.0, "{:?}", r.focal_lengths);
        assert!(!r.focal_lengths.contains_key(&3), "a prior focal length stays constant");
        // Camera 2 fixed by the caller at its wrong guess: camera 1 still comes out of the pairs
        // with camera 3, and bounds that exclude the truth reject it.
        let fixed: BTreeSet<CameraId> = [2].into();
        let tight = ViewGraphCalibrationOptions { max_focal_ratio: 0.5, ..Default::default() };
        let r = calibrate_focal_lengths(&cams, &fixed, &obs, &tight).unwrap();
        assert!(r.focal_lengths.is_empty(), "{:?}", r.focal_lengths);
        assert_eq!(r.rejected.len(), 1);
        assert_eq!(r.rejected[0].camera_id, 1);
        assert!(r.rejected[0].reason.contains("outside"), "{}", r.rejected[0].reason);
        // Unknown cameras are refused.
        let bad = [FundamentalObservation { camera1: 1, camera2: 9, f: Matrix3::identity() }];
        assert!(calibrate_focal_lengths(&cams, &BTreeSet::new(), &bad, &Default::default()).is_err());
    }
}
