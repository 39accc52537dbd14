//! The homography `x₂ ~ H x₁` from four or more correspondences by the normalized DLT
//! (Hartley & Zisserman 2nd ed., alg. 4.2; COLMAP's `HomographyMatrixEstimator`, whose minimal and
//! local estimators are the same). Residual: the squared transfer error `‖x₂ − π(H x₁)‖²` in
//! pixels (COLMAP's `HomographyMatrixEstimator::Residuals`).

use nalgebra::{Matrix3, Vector2};

use super::linear::{apply_similarity, mat3_from_row_major, normalization_transform, Design9};
use super::ransac::Estimator;

#[derive(Debug, Clone, Copy, Default)]
pub struct HomographyDlt;

impl HomographyDlt {
    /// Each correspondence `(x, y) ↦ (u, v)` (normalized) gives the rows
    /// `[−x, −y, −1, 0, 0, 0, ux, uy, u]` and `[0, 0, 0, −x, −y, −1, vx, vy, v]` of `A h = 0`.
    pub fn solve(x1: &[Vector2<f64>], x2: &[Vector2<f64>], models: &mut Vec<Matrix3<f64>>) {
        if x1.len() < 4 || x1.len() != x2.len() {
            return;
        }
        let t1 = normalization_transform(x1);
        let t2 = normalization_transform(x2);
        let mut d = Design9::new();
        for (a, b) in x1.iter().zip(x2) {
            let p = apply_similarity(&t1, a);
            let q = apply_similarity(&t2, b);
            let (x, y, u, v) = (p[0], p[1], q[0], q[1]);
            d.push(&[-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u]);
            d.push(&[0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v]);
        }
        let null = match d.exact_null_space::<1>() {
            Some([v]) => v,
            None => {
                let Some(vs) = d.right_singular_vectors_ascending() else { return };
                vs[0]
            }
        };
        let h_hat = mat3_from_row_major(&null);
        let Some(t2_inv) = t2.try_inverse() else { return };
        let h = t2_inv * h_hat * t1;
        let s = h[(2, 2)];
        let h = if s.abs() > 1e-12 * h.norm() { h / s } else { h / h.norm() };
        if h.iter().all(|v| v.is_finite()) {
            models.push(h);
        }
    }
}

/// Squared transfer error of one correspondence (∞-like for points mapped to infinity).
#[inline]
pub fn squared_transfer_error(h: &Matrix3<f64>, x1: &Vector2<f64>, x2: &Vector2<f64>) -> f64 {
    let w = h[(2, 0)] * x1[0] + h[(2, 1)] * x1[1] + h[(2, 2)];
    if w == 0.0 {
        return f64::MAX;
    }
    let u = (h[(0, 0)] * x1[0] + h[(0, 1)] * x1[1] + h[(0, 2)]) / w - x2[0];
    let v = (h[(1, 0)] * x1[0] + h[(1, 1)] * x1[1] + h[(1, 2)]) / w - x2[1];
    u * u + v * v
}

impl Estimator for HomographyDlt {
    type X = Vector2<f64>;
    type Y = Vector2<f64>;
    type Model = Matrix3<f64>;
    const MIN_NUM_SAMPLES: usize = 4;
    fn estimate(&self, x: &[Vector2<f64>], y: &[Vector2<f64>], models: &mut Vec<Matrix3<f64>>) {
        Self::solve(x, y, models);
    }
    fn residuals(&self, x: &[Vector2<f64>], y: &[Vector2<f64>], model: &Matrix3<f64>, residuals: &mut [f64]) {
        // Entries hoisted into scalars (column-major slice) for a bounds-check-free hot loop.
        let [h00, h10, h20, h01, h11, h21, h02, h12, h22] = *model.as_slice() else { unreachable!() };
        for ((r, a), b) in residuals.iter_mut().zip(x).zip(y) {
            // Branch-free so the loop vectorizes: a point mapped to infinity (w = 0) gives an
            // infinite or NaN residual, which never passes `r ≤ max_residual`.
            let iw = 1.0 / (h20 * a.x + h21 * a.y + h22);
            let u = (h00 * a.x + h01 * a.y + h02) * iw - b.x;
            let v = (h10 * a.x + h11 * a.y + h12) * iw - b.y;
            *r = u * u + v * v;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_util::same_up_to_scale;
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn dlt_recovers_exact_homography_over_many_seeds() {
        for seed in 0..50u64 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut h = Matrix3::identity();
            for v in h.iter_mut() {
                *v += rng.random_range(-0.2..0.2);
            }
            h[(0, 2)] = rng.random_range(-50.0..50.0);
            h[(1, 2)] = rng.random_range(-50.0..50.0);
            h[(2, 0)] *= 1e-3;
            h[(2, 1)] *= 1e-3;
            let n = 4 + (seed as usize % 20);
            let x1: Vec<Vector2<f64>> =
                (0..n).map(|_| Vector2::new(rng.random_range(0.0..640.0), rng.random_range(0.0..480.0))).collect();
            let x2: Vec<Vector2<f64>> = x1
                .iter()
                .map(|p| {
                    let q = h * nalgebra::Vector3::new(p[0], p[1], 1.0);
                    Vector2::new(q[0] / q[2], q[1] / q[2])
                })
                .collect();
            let mut models = Vec::new();
            HomographyDlt::solve(&x1, &x2, &mut models);
            assert_eq!(models.len(), 1);
            assert!(same_up_to_scale(&models[0], &h, 1e-7), "seed {seed}");
            let mut r = vec![0.0; x1.len()];
            HomographyDlt.residuals(&x1, &x2, &models[0], &mut r);
            for ((a, b), ri) in x1.iter().zip(&x2).zip(&r) {
                assert!(squared_transfer_error(&models[0], a, b) < 1e-12);
                assert!((ri - squared_transfer_error(&models[0], a, b)).abs() < 1e-12);
            }
        }
    }
}
