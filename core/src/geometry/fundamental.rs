//! The fundamental matrix from seven (minimal) or eight and more (linear) correspondences in
//! pixel coordinates (Hartley & Zisserman 2nd ed., §11.1–11.2; COLMAP's
//! `FundamentalMatrixSevenPointEstimator` and `FundamentalMatrixEightPointEstimator`).
//!
//! Both normalize the points first (Hartley, `T₁`, `T₂`), solve for `F̂` in the normalized frame and
//! return `F = T₂ᵀ F̂ T₁`, scaled to unit Frobenius norm. Residual: the squared Sampson error in
//! pixels.

use nalgebra::{Matrix3, Vector2, Vector3};

use super::linear::{apply_similarity, mat3_from_row_major, normalization_transform, Design9};
use super::poly;
use super::ransac::Estimator;
use super::sampson::squared_sampson_errors;

#[inline]
fn epipolar_row(a: &Vector2<f64>, b: &Vector2<f64>) -> [f64; 9] {
    [b[0] * a[0], b[0] * a[1], b[0], b[1] * a[0], b[1] * a[1], b[1], a[0], a[1], 1.0]
}

fn normalized_design(x1: &[Vector2<f64>], x2: &[Vector2<f64>]) -> (Design9, Matrix3<f64>, Matrix3<f64>) {
    let t1 = normalization_transform(x1);
    let t2 = normalization_transform(x2);
    let mut d = Design9::new();
    for (a, b) in x1.iter().zip(x2) {
        d.push(&epipolar_row(&apply_similarity(&t1, a), &apply_similarity(&t2, b)));
    }
    (d, t1, t2)
}

fn finish(f_hat: &Matrix3<f64>, t1: &Matrix3<f64>, t2: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    let f = t2.transpose() * f_hat * t1;
    let n = f.norm();
    (n > 0.0 && n.is_finite()).then(|| f / n)
}

/// The seven-point algorithm: the two-dimensional null space `F = α F₁ + F₂` and the cubic
/// `det(α F₁ + F₂) = 0` (up to three real solutions).
#[derive(Debug, Clone, Copy, Default)]
pub struct FundamentalSevenPoint;

impl FundamentalSevenPoint {
    pub fn solve(x1: &[Vector2<f64>], x2: &[Vector2<f64>], models: &mut Vec<Matrix3<f64>>) {
        if x1.len() != 7 || x2.len() != 7 {
            return;
        }
        let (d, t1, t2) = normalized_design(x1, x2);
        let (f1, f2) = match d.exact_null_space::<2>() {
            Some([a, b]) => (mat3_from_row_major(&a), mat3_from_row_major(&b)),
            None => {
                let Some(v) = d.right_singular_vectors_ascending() else { return };
                (mat3_from_row_major(&v[0]), mat3_from_row_major(&v[1]))
            }
        };
        // det(α F₁ + F₂) = c₃α³ + c₂α² + c₁α + c₀ from its values at α = 0, 1, −1, 2.
        let p = |a: f64| (f1 * a + f2).determinant();
        let (p0, p1, pm1, p2) = (p(0.0), p(1.0), p(-1.0), p(2.0));
        let c0 = p0;
        let c2 = 0.5 * (p1 + pm1) - c0;
        let s = 0.5 * (p1 - pm1); // c₃ + c₁
        let c3 = (p2 - 4.0 * c2 - c0 - 2.0 * s) / 6.0;
        let c1 = s - c3;
        let mut roots = [0.0; 10];
        let n = poly::real_roots(&[c3, c2, c1, c0], &mut roots);
        for &a in &roots[..n] {
            if let Some(f) = finish(&(f1 * a + f2), &t1, &t2) {
                models.push(f);
            }
        }
    }
}

impl Estimator for FundamentalSevenPoint {
    type X = Vector2<f64>;
    type Y = Vector2<f64>;
    type Model = Matrix3<f64>;
    const MIN_NUM_SAMPLES: usize = 7;
    fn estimate(&self, x: &[Vector2<f64>], y: &[Vector2<f64>], models: &mut Vec<Matrix3<f64>>) {
        Self::solve(x, y, models);
    }
    fn residuals(&self, x: &[Vector2<f64>], y: &[Vector2<f64>], model: &Matrix3<f64>, residuals: &mut [f64]) {
        sampson_residuals(x, y, model, residuals);
    }
}

/// The normalized eight-point algorithm: least-squares null vector of the `N × 9` system, rank 2
/// enforced by zeroing the smallest singular value (Hartley & Zisserman alg. 11.1).
#[derive(Debug, Clone, Copy, Default)]
pub struct FundamentalEightPoint;

impl FundamentalEightPoint {
    pub fn solve(x1: &[Vector2<f64>], x2: &[Vector2<f64>], models: &mut Vec<Matrix3<f64>>) {
        if x1.len() < 8 || x1.len() != x2.len() {
            return;
        }
        let (d, t1, t2) = normalized_design(x1, x2);
        let null = match d.exact_null_space::<1>() {
            Some([v]) => v,
            None => {
                let Some(v) = d.right_singular_vectors_ascending() else { return };
                v[0]
            }
        };
        let f_hat = enforce_rank2(&mat3_from_row_major(&null));
        if let Some(f) = finish(&f_hat, &t1, &t2) {
            models.push(f);
        }
    }
}

/// The closest rank-2 matrix in Frobenius norm (smallest singular value set to zero).
pub fn enforce_rank2(f: &Matrix3<f64>) -> Matrix3<f64> {
    if !f.iter().all(|v| v.is_finite()) {
        return *f;
    }
    let svd = f.svd(true, true);
    let (Some(u), Some(vt)) = (svd.u, svd.v_t) else { return *f };
    let mut s = svd.singular_values;
    let imin = s.imin();
    s[imin] = 0.0;
    u * Matrix3::from_diagonal(&Vector3::new(s[0], s[1], s[2])) * vt
}

impl Estimator for FundamentalEightPoint {
    type X = Vector2<f64>;
    type Y = Vector2<f64>;
    type Model = Matrix3<f64>;
    const MIN_NUM_SAMPLES: usize = 8;
    fn estimate(&self, x: &[Vector2<f64>], y: &[Vector2<f64>], models: &mut Vec<Matrix3<f64>>) {
        Self::solve(x, y, models);
    }
    fn residuals(&self, x: &[Vector2<f64>], y: &[Vector2<f64>], model: &Matrix3<f64>, residuals: &mut [f64]) {
        sampson_residuals(x, y, model, residuals);
    }
}

fn sampson_residuals(x: &[Vector2<f64>], y: &[Vector2<f64>], model: &Matrix3<f64>, residuals: &mut [f64]) {
    squared_sampson_errors(model, x, y, residuals);
}

#[cfg(test)]
mod tests {
    use super::super::test_util::{random_pixel_pair, same_up_to_scale};
    use super::*;

    #[test]
    fn seven_point_recovers_exact_fundamental_over_many_seeds() {
        for seed in 0..50 {
            let (f_true, x1, x2) = random_pixel_pair(seed, 7, 0.0);
            let mut models = Vec::new();
            FundamentalSevenPoint::solve(&x1, &x2, &mut models);
            assert!(!models.is_empty() && models.len() <= 3);
            assert!(models.iter().any(|m| same_up_to_scale(m, &f_true, 1e-5)), "seed {seed}");
        }
    }

    #[test]
    fn eight_point_recovers_exact_fundamental_over_many_seeds() {
        for seed in 0..50 {
            let (f_true, x1, x2) = random_pixel_pair(seed, 8 + (seed as usize % 30), 0.0);
            let mut models = Vec::new();
            FundamentalEightPoint::solve(&x1, &x2, &mut models);
            assert_eq!(models.len(), 1);
            assert!(same_up_to_scale(&models[0], &f_true, 1e-6), "seed {seed}");
            assert!(models[0].determinant().abs() < 1e-12);
        }
    }
}
