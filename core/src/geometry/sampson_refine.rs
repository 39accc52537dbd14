//! Non-linear refinement of a fundamental or essential matrix on its inliers by minimizing the
//! sum of squared Sampson errors (Hartley & Zisserman 2nd ed., §11.4.3; pycolmap 4.2.1's
//! `TwoViewGeometryOptions.use_sampson_refinement`).
//!
//! The matrix stays on its manifold: `F = U diag(1, σ, 0) Vᵀ` with `U, V ∈ SO(3)` updated
//! multiplicatively, `U ← U exp([ω_U]ₓ)`, `V ← V exp([ω_V]ₓ)`, and `σ ← σ + δ` (7 parameters, so
//! rank 2 holds at every step); an essential matrix keeps `σ = 1` (6 parameters, one of them a
//! gauge freedom that the Levenberg–Marquardt damping absorbs). Jacobian: the analytic
//! `∂r/∂F` of [`sampson_residual_and_gradient`] times
//! `∂F/∂ω_U,k = U [e_k]ₓ D Vᵀ`, `∂F/∂ω_V,k = −U D [e_k]ₓ Vᵀ`, `∂F/∂σ = U diag(0, 1, 0) Vᵀ`.

use nalgebra::{Matrix3, Rotation3, SMatrix, SVector, Vector2, Vector3};

use super::fundamental::FundamentalEightPoint;
use super::ransac::Estimator;
use super::sampson::{sampson_residual_and_gradient, squared_sampson_errors};

/// Which manifold the matrix lives on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EpipolarKind {
    /// Rank 2 (7 degrees of freedom).
    Fundamental,
    /// Rank 2 with two equal singular values (5 degrees of freedom).
    Essential,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampsonRefineOptions {
    pub max_iterations: usize,
    /// Stop when the relative decrease of the cost falls below this.
    pub function_tolerance: f64,
}

impl Default for SampsonRefineOptions {
    fn default() -> Self {
        Self { max_iterations: 20, function_tolerance: 1e-10 }
    }
}

#[inline]
fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v[2], v[1], v[2], 0.0, -v[0], -v[1], v[0], 0.0)
}

struct State {
    u: Matrix3<f64>,
    v: Matrix3<f64>,
    sigma: f64,
}

impl State {
    fn from_matrix(f: &Matrix3<f64>, kind: EpipolarKind) -> Option<Self> {
        if !f.iter().all(|v| v.is_finite()) {
            return None;
        }
        let svd = f.svd(true, true);
        let (mut u, vt) = (svd.u?, svd.v_t?);
        let mut v = vt.transpose();
        let mut s = svd.singular_values;
        // Sort descending (nalgebra's `svd` sorts, but do not rely on it).
        let mut idx = [0usize, 1, 2];
        idx.sort_by(|&a, &b| s[b].total_cmp(&s[a]));
        let (u0, v0, s0) = (u, v, s);
        for (k, &i) in idx.iter().enumerate() {
            u.set_column(k, &u0.column(i));
            v.set_column(k, &v0.column(i));
            s[k] = s0[i];
        }
        if s[0] <= 0.0 {
            return None;
        }
        // The third singular value is dropped, so the sign of the third columns is free.
        if u.determinant() < 0.0 {
            let c = -u.column(2);
            u.set_column(2, &c);
        }
        if v.determinant() < 0.0 {
            let c = -v.column(2);
            v.set_column(2, &c);
        }
        let sigma = match kind {
            EpipolarKind::Fundamental => s[1] / s[0],
            EpipolarKind::Essential => 1.0,
        };
        Some(Self { u, v, sigma })
    }

    fn d(&self) -> Matrix3<f64> {
        Matrix3::from_diagonal(&Vector3::new(1.0, self.sigma, 0.0))
    }

    fn matrix(&self) -> Matrix3<f64> {
        self.u * self.d() * self.v.transpose()
    }

    fn retract(&self, delta: &[f64]) -> Self {
        let u = self.u * Rotation3::new(Vector3::new(delta[0], delta[1], delta[2])).into_inner();
        let v = self.v * Rotation3::new(Vector3::new(delta[3], delta[4], delta[5])).into_inner();
        let sigma = if delta.len() > 6 { self.sigma + delta[6] } else { self.sigma };
        Self { u, v, sigma }
    }

    /// `∂vec(F)/∂params` (row-major vec, 9 × 7; the 7th column is unused for `Essential`).
    fn jacobian(&self) -> SMatrix<f64, 9, 7> {
        let d = self.d();
        let vt = self.v.transpose();
        let mut j = SMatrix::<f64, 9, 7>::zeros();
        for k in 0..3 {
            let e = Vector3::ith(k, 1.0);
            let du = self.u * skew(&e) * d * vt;
            let dv = -(self.u * d * skew(&e) * vt);
            for r in 0..3 {
                for c in 0..3 {
                    j[(3 * r + c, k)] = du[(r, c)];
                    j[(3 * r + c, 3 + k)] = dv[(r, c)];
                }
            }
        }
        let ds = self.u * Matrix3::from_diagonal(&Vector3::new(0.0, 1.0, 0.0)) * vt;
        for r in 0..3 {
            for c in 0..3 {
                j[(3 * r + c, 6)] = ds[(r, c)];
            }
        }
        j
    }
}

fn cost(f: &Matrix3<f64>, x1: &[Vector2<f64>], x2: &[Vector2<f64>]) -> f64 {
    x1.iter().zip(x2).map(|(a, b)| super::sampson::squared_sampson_error(f, a, b)).sum()
}

/// `Σ wᵢ rᵢ²` (all weights 1 when `weights` is `None`).
fn weighted_cost(f: &Matrix3<f64>, x1: &[Vector2<f64>], x2: &[Vector2<f64>], weights: Option<&[f64]>) -> f64 {
    match weights {
        None => cost(f, x1, x2),
        Some(w) => x1.iter().zip(x2).zip(w).map(|((a, b), w)| w * super::sampson::squared_sampson_error(f, a, b)).sum(),
    }
}

/// Refines `f` on the correspondences `x1[i] ↔ x2[i]` (pixels for `F`, normalized coordinates for
/// `E`); returns the refined matrix scaled to unit Frobenius norm, or `None` if `f` is zero or the
/// data too small (fewer than 8 correspondences). Never returns a matrix with a larger cost.
pub fn refine_sampson(
    f: &Matrix3<f64>,
    x1: &[Vector2<f64>],
    x2: &[Vector2<f64>],
    kind: EpipolarKind,
    options: &SampsonRefineOptions,
) -> Option<Matrix3<f64>> {
    refine_sampson_weighted(f, x1, x2, None, kind, options)
}

/// [`refine_sampson`] of the weighted cost `Σ wᵢ rᵢ²` (`wᵢ ≥ 0`, one per correspondence; `None`
/// = all 1): the inner solve of an iteratively reweighted robust refinement.
pub fn refine_sampson_weighted(
    f: &Matrix3<f64>,
    x1: &[Vector2<f64>],
    x2: &[Vector2<f64>],
    weights: Option<&[f64]>,
    kind: EpipolarKind,
    options: &SampsonRefineOptions,
) -> Option<Matrix3<f64>> {
    if x1.len() < 8 || x1.len() != x2.len() || weights.is_some_and(|w| w.len() != x1.len()) {
        return None;
    }
    let scale = f.norm();
    if !(scale > 0.0 && scale.is_finite()) {
        return None;
    }
    let mut state = State::from_matrix(&(f / scale), kind)?;
    let np = match kind {
        EpipolarKind::Fundamental => 7,
        EpipolarKind::Essential => 6,
    };
    let mut current = state.matrix();
    let mut current_cost = weighted_cost(&current, x1, x2, weights);
    let mut lambda = 1e-4;
    for _ in 0..options.max_iterations {
        let dfdp = state.jacobian();
        let mut jtj = SMatrix::<f64, 7, 7>::zeros();
        let mut jtr = SVector::<f64, 7>::zeros();
        for (i, (a, b)) in x1.iter().zip(x2).enumerate() {
            let w = weights.map_or(1.0, |w| w[i]);
            let (r, g) = sampson_residual_and_gradient(&current, a, b);
            let jrow = g * dfdp; // 1 × 7
            jtj += w * jrow.transpose() * jrow;
            jtr += w * jrow.transpose() * r;
        }
        let mut improved = false;
        for _ in 0..10 {
            let mut a = SMatrix::<f64, 7, 7>::identity();
            for i in 0..np {
                for k in 0..np {
                    a[(i, k)] = jtj[(i, k)];
                }
                a[(i, i)] += lambda * (1.0 + jtj[(i, i)]);
            }
            let mut rhs = -jtr;
            for i in np..7 {
                rhs[i] = 0.0;
            }
            let Some(delta) = a.cholesky().map(|c| c.solve(&rhs)) else {
                lambda *= 10.0;
                continue;
            };
            let cand = state.retract(&delta.as_slice()[..np]);
            let cand_m = cand.matrix();
            let cand_cost = weighted_cost(&cand_m, x1, x2, weights);
            if cand_cost < current_cost {
                let rel = (current_cost - cand_cost) / current_cost.max(f64::MIN_POSITIVE);
                state = cand;
                current = cand_m;
                current_cost = cand_cost;
                lambda = (lambda * 0.1).max(1e-12);
                improved = rel > options.function_tolerance;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    let n = current.norm();
    (n > 0.0 && n.is_finite()).then(|| current / n)
}

/// [`refine_sampson`] of a fundamental matrix on centred and commonly scaled points, as COLMAP's
/// `RefineFundamentalMatrixSampson`: each image is translated to its centroid and both are scaled
/// by one factor `s = √2 / √(d̄₁ d̄₂)` (`d̄ᵢ` = mean distance to the centroid). The Sampson error is
/// invariant to translations of either image and only multiplied by `s²` under a common scale,
/// so the minimizer is the same; the normal equations are far better conditioned than on raw
/// pixels. Returns `F` in pixels, unit Frobenius norm.
pub fn refine_fundamental_normalized(
    f: &Matrix3<f64>,
    x1: &[Vector2<f64>],
    x2: &[Vector2<f64>],
    options: &SampsonRefineOptions,
) -> Option<Matrix3<f64>> {
    refine_fundamental_normalized_weighted(f, x1, x2, None, options)
}

/// [`refine_fundamental_normalized`] of the weighted cost `Σ wᵢ rᵢ²` (see
/// [`refine_sampson_weighted`]); the common scale multiplies every term by `s²`, so the weights
/// keep their meaning.
pub fn refine_fundamental_normalized_weighted(
    f: &Matrix3<f64>,
    x1: &[Vector2<f64>],
    x2: &[Vector2<f64>],
    weights: Option<&[f64]>,
    options: &SampsonRefineOptions,
) -> Option<Matrix3<f64>> {
    if x1.is_empty() || x1.len() != x2.len() {
        return None;
    }
    let centroid = |x: &[Vector2<f64>]| x.iter().sum::<Vector2<f64>>() / x.len() as f64;
    let (c1, c2) = (centroid(x1), centroid(x2));
    let mean_dist =
        |x: &[Vector2<f64>], c: &Vector2<f64>| x.iter().map(|p| (p - c).norm()).sum::<f64>() / x.len() as f64;
    let (d1, d2) = (mean_dist(x1, &c1), mean_dist(x2, &c2));
    let s = std::f64::consts::SQRT_2 / (d1 * d2).sqrt();
    if !(s.is_finite() && s > 0.0) {
        return refine_sampson_weighted(f, x1, x2, weights, EpipolarKind::Fundamental, options);
    }
    // T maps pixels to normalized points: x̂ = s (x − c).
    let t = |c: &Vector2<f64>| Matrix3::new(s, 0.0, -s * c[0], 0.0, s, -s * c[1], 0.0, 0.0, 1.0);
    let (t1, t2) = (t(&c1), t(&c2));
    let n1: Vec<Vector2<f64>> = x1.iter().map(|p| (p - c1) * s).collect();
    let n2: Vec<Vector2<f64>> = x2.iter().map(|p| (p - c2) * s).collect();
    // x₂ᵀ F x₁ = x̂₂ᵀ (T₂⁻ᵀ F T₁⁻¹) x̂₁.
    let (t1_inv, t2_inv) = (t1.try_inverse()?, t2.try_inverse()?);
    let f_n = t2_inv.transpose() * f * t1_inv;
    let refined_n = refine_sampson_weighted(&f_n, &n1, &n2, weights, EpipolarKind::Fundamental, options)?;
    let refined = t2.transpose() * refined_n * t1;
    let norm = refined.norm();
    (norm > 0.0 && norm.is_finite()).then(|| refined / norm)
}

/// COLMAP 4.2's `FundamentalMatrixSampsonEstimator`: the local estimator of the fundamental
/// matrix LO-RANSAC when `use_sampson_refinement` is set. Instead of refitting the 8-point
/// algorithm on the inliers, each local-optimization step refines the **current best model** on
/// the current inliers by Sampson error ([`refine_fundamental_normalized`], ≤ 25 iterations as COLMAP's
/// `RefineFundamentalMatrixSampson`), so the hypothesis that RANSAC ranks (MSAC) is the one that
/// minimizes the residual it is ranked by. `estimate` (a fresh fit without a starting model) is
/// the normalized 8-point algorithm.
#[derive(Debug, Clone, Copy, Default)]
pub struct FundamentalSampsonLocal;

impl Estimator for FundamentalSampsonLocal {
    type X = Vector2<f64>;
    type Y = Vector2<f64>;
    type Model = Matrix3<f64>;
    const MIN_NUM_SAMPLES: usize = 8;
    fn estimate(&self, x: &[Vector2<f64>], y: &[Vector2<f64>], models: &mut Vec<Matrix3<f64>>) {
        FundamentalEightPoint.estimate(x, y, models);
    }
    fn estimate_local(
        &self,
        x: &[Vector2<f64>],
        y: &[Vector2<f64>],
        initial: &Matrix3<f64>,
        models: &mut Vec<Matrix3<f64>>,
    ) {
        let options = SampsonRefineOptions { max_iterations: 25, ..Default::default() };
        if let Some(f) = refine_fundamental_normalized(initial, x, y, &options) {
            models.push(f);
        }
    }
    fn residuals(&self, x: &[Vector2<f64>], y: &[Vector2<f64>], model: &Matrix3<f64>, residuals: &mut [f64]) {
        squared_sampson_errors(model, x, y, residuals);
    }
}

#[cfg(test)]
mod tests {
    use super::super::sampson::squared_sampson_error;
    use super::super::test_util::{random_calibrated_pair, random_pixel_pair};
    use super::*;

    #[test]
    fn manifold_jacobian_matches_finite_differences() {
        let f = Matrix3::new(0.1, -0.3, 0.2, 0.5, 0.05, -0.7, -0.2, 0.6, 0.01);
        let s = State::from_matrix(&super::super::fundamental::enforce_rank2(&f), EpipolarKind::Fundamental).unwrap();
        let j = s.jacobian();
        let h = 1e-7;
        for k in 0..7 {
            let mut dp = [0.0; 7];
            dp[k] = h;
            let fp = s.retract(&dp).matrix();
            dp[k] = -h;
            let fm = s.retract(&dp).matrix();
            for r in 0..3 {
                for c in 0..3 {
                    let fd = (fp[(r, c)] - fm[(r, c)]) / (2.0 * h);
                    assert!((fd - j[(3 * r + c, k)]).abs() < 1e-6, "param {k} entry ({r},{c})");
                }
            }
        }
    }

    #[test]
    fn refinement_reduces_cost_and_keeps_manifold() {
        let (_, x1, x2) = random_pixel_pair(3, 100, 1.0);
        let mut models = Vec::new();
        super::super::fundamental::FundamentalEightPoint::solve(&x1, &x2, &mut models);
        let f0 = models[0];
        let f1 = refine_sampson(&f0, &x1, &x2, EpipolarKind::Fundamental, &SampsonRefineOptions::default()).unwrap();
        let c0: f64 = x1.iter().zip(&x2).map(|(a, b)| squared_sampson_error(&f0, a, b)).sum();
        let c1: f64 = x1.iter().zip(&x2).map(|(a, b)| squared_sampson_error(&f1, a, b)).sum();
        assert!(c1 < c0, "{c1} !< {c0}");
        assert!(f1.determinant().abs() < 1e-12);

        let (_, y1, y2) = random_calibrated_pair(4, 100, 1e-3);
        let mut em = Vec::new();
        super::super::essential::EssentialFivePoint::solve(&y1, &y2, &mut em);
        let e0 = em.iter().copied().min_by(|a, b| cost(a, &y1, &y2).total_cmp(&cost(b, &y1, &y2))).unwrap();
        let e1 = refine_sampson(&e0, &y1, &y2, EpipolarKind::Essential, &SampsonRefineOptions::default()).unwrap();
        assert!(cost(&e1, &y1, &y2) <= cost(&e0, &y1, &y2));
        let sv = e1.svd(false, false).singular_values;
        let mut s: Vec<f64> = sv.iter().copied().collect();
        s.sort_by(|a, b| b.total_cmp(a));
        assert!((s[0] - s[1]).abs() < 1e-9 && s[2] < 1e-9, "{s:?}");
    }

    #[test]
    fn normalized_refinement_reaches_a_lower_cost_than_the_pixel_one_and_recovers_exact_data() {
        // Noisy data: the normalized refinement must not end above the raw-pixel one (same
        // minimizer, better conditioning), and both must beat the 8-point start.
        for seed in 0..10 {
            let (_, x1, x2) = random_pixel_pair(seed, 80, 1.0);
            let mut models = Vec::new();
            super::super::fundamental::FundamentalEightPoint::solve(&x1, &x2, &mut models);
            let f0 = models[0];
            let opts = SampsonRefineOptions { max_iterations: 25, ..Default::default() };
            let raw = refine_sampson(&f0, &x1, &x2, EpipolarKind::Fundamental, &opts).unwrap();
            let nrm = refine_fundamental_normalized(&f0, &x1, &x2, &opts).unwrap();
            let (c0, cr, cn) = (cost(&f0, &x1, &x2), cost(&raw, &x1, &x2), cost(&nrm, &x1, &x2));
            assert!(cn < c0 && cn <= cr * (1.0 + 1e-6), "seed {seed}: {cn} vs raw {cr}, start {c0}");
            assert!(nrm.determinant().abs() < 1e-12 && (nrm.norm() - 1.0).abs() < 1e-12);
        }
        // Noise-free data from a perturbed start: the true F is recovered (local estimator path).
        let (f_true, x1, x2) = random_pixel_pair(7, 60, 0.0);
        let f_start = f_true / f_true.norm() + Matrix3::from_fn(|r, c| 1e-6 * ((r * 3 + c) as f64 - 4.0));
        let mut out = Vec::new();
        FundamentalSampsonLocal.estimate_local(&x1, &x2, &f_start, &mut out);
        assert_eq!(out.len(), 1);
        assert!(super::super::test_util::same_up_to_scale(&out[0], &f_true, 1e-6));
    }
}
