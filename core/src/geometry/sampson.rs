//! The Sampson error of an epipolar constraint (Hartley & Zisserman 2nd ed., eq. 11.9;
//! COLMAP's `ComputeSquaredSampsonError`).
//!
//! For `x₁ = (u₁, v₁, 1)`, `x₂ = (u₂, v₂, 1)` and a fundamental (or essential) matrix `F`:
//!
//! ```text
//! r² = (x₂ᵀ F x₁)² / ((F x₁)₀² + (F x₁)₁² + (Fᵀ x₂)₀² + (Fᵀ x₂)₁²)
//! ```
//!
//! the first-order approximation of the squared distance of `(x₁, x₂)` to the variety
//! `x₂ᵀ F x₁ = 0`, in the unit of the coordinates (pixels for `F`, normalized image units for `E`).

use nalgebra::{Matrix3, SMatrix, Vector2};

/// Squared Sampson error of one correspondence.
#[inline]
pub fn squared_sampson_error(f: &Matrix3<f64>, x1: &Vector2<f64>, x2: &Vector2<f64>) -> f64 {
    let (num, den) = num_den(f, x1, x2);
    if den > 0.0 {
        num * num / den
    } else {
        f64::MAX
    }
}

#[inline]
fn num_den(f: &Matrix3<f64>, x1: &Vector2<f64>, x2: &Vector2<f64>) -> (f64, f64) {
    // F x₁ and Fᵀ x₂ with homogeneous coordinate 1.
    let fx1_0 = f[(0, 0)] * x1[0] + f[(0, 1)] * x1[1] + f[(0, 2)];
    let fx1_1 = f[(1, 0)] * x1[0] + f[(1, 1)] * x1[1] + f[(1, 2)];
    let fx1_2 = f[(2, 0)] * x1[0] + f[(2, 1)] * x1[1] + f[(2, 2)];
    let ftx2_0 = f[(0, 0)] * x2[0] + f[(1, 0)] * x2[1] + f[(2, 0)];
    let ftx2_1 = f[(0, 1)] * x2[0] + f[(1, 1)] * x2[1] + f[(2, 1)];
    let num = x2[0] * fx1_0 + x2[1] * fx1_1 + fx1_2;
    let den = fx1_0 * fx1_0 + fx1_1 * fx1_1 + ftx2_0 * ftx2_0 + ftx2_1 * ftx2_1;
    (num, den)
}

/// Squared Sampson errors of all correspondences; a degenerate one (zero denominator) gets a
/// NaN or infinite value instead of `f64::MAX` (the hot loop of the E/F RANSAC: the matrix
/// entries are hoisted into scalars so the loop has no bounds checks).
pub fn squared_sampson_errors(f: &Matrix3<f64>, x1: &[Vector2<f64>], x2: &[Vector2<f64>], out: &mut [f64]) {
    let [f00, f10, f20, f01, f11, f21, f02, f12, f22] = *f.as_slice() else { unreachable!() };
    for ((o, a), b) in out.iter_mut().zip(x1).zip(x2) {
        let (u1, v1, u2, v2) = (a.x, a.y, b.x, b.y);
        let l0 = f00 * u1 + f01 * v1 + f02;
        let l1 = f10 * u1 + f11 * v1 + f12;
        let l2 = f20 * u1 + f21 * v1 + f22;
        let m0 = f00 * u2 + f10 * v2 + f20;
        let m1 = f01 * u2 + f11 * v2 + f21;
        let num = u2 * l0 + v2 * l1 + l2;
        let den = l0 * l0 + l1 * l1 + m0 * m0 + m1 * m1;
        // Branch-free (vectorizes): den = 0 gives NaN or ∞, never an inlier.
        *o = num * num / den;
    }
}

/// The signed Sampson residual `r = x₂ᵀ F x₁ / √den` and its gradient with respect to the nine
/// entries of `F` in **row-major** order (`∂r/∂F_ij` at index `3i + j`):
///
/// ```text
/// ∂num/∂F_ij = x₂_i x₁_j,   ∂den/∂F_ij = 2 (F x₁)_i x₁_j [i < 2] + 2 (Fᵀ x₂)_j x₂_i [j < 2]
/// ∂r = ∂num / √den − num ∂den / (2 den^{3/2})
/// ```
pub fn sampson_residual_and_gradient(
    f: &Matrix3<f64>,
    x1: &Vector2<f64>,
    x2: &Vector2<f64>,
) -> (f64, SMatrix<f64, 1, 9>) {
    let h1 = [x1[0], x1[1], 1.0];
    let h2 = [x2[0], x2[1], 1.0];
    let mut fx1 = [0.0; 3];
    let mut ftx2 = [0.0; 3];
    for i in 0..3 {
        for j in 0..3 {
            fx1[i] += f[(i, j)] * h1[j];
            ftx2[j] += f[(i, j)] * h2[i];
        }
    }
    let num = h2[0] * fx1[0] + h2[1] * fx1[1] + h2[2] * fx1[2];
    let den = fx1[0] * fx1[0] + fx1[1] * fx1[1] + ftx2[0] * ftx2[0] + ftx2[1] * ftx2[1];
    let mut g = SMatrix::<f64, 1, 9>::zeros();
    if den <= 0.0 {
        return (0.0, g);
    }
    let sd = den.sqrt();
    let r = num / sd;
    for i in 0..3 {
        for j in 0..3 {
            let dnum = h2[i] * h1[j];
            let mut dden = 0.0;
            if i < 2 {
                dden += 2.0 * fx1[i] * h1[j];
            }
            if j < 2 {
                dden += 2.0 * ftx2[j] * h2[i];
            }
            g[3 * i + j] = dnum / sd - 0.5 * num * dden / (den * sd);
        }
    }
    (r, g)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gradient_matches_finite_differences() {
        let f = Matrix3::new(0.1, -0.3, 0.2, 0.5, 0.05, -0.7, -0.2, 0.6, 0.01);
        let x1 = Vector2::new(0.3, -0.4);
        let x2 = Vector2::new(-0.2, 0.25);
        let (r, g) = sampson_residual_and_gradient(&f, &x1, &x2);
        assert!((r * r - squared_sampson_error(&f, &x1, &x2)).abs() < 1e-14);
        let h = 1e-7;
        for k in 0..9 {
            let mut fp = f;
            let mut fm = f;
            fp[(k / 3, k % 3)] += h;
            fm[(k / 3, k % 3)] -= h;
            let rp = sampson_residual_and_gradient(&fp, &x1, &x2).0;
            let rm = sampson_residual_and_gradient(&fm, &x1, &x2).0;
            let fd = (rp - rm) / (2.0 * h);
            assert!((fd - g[k]).abs() < 1e-6 * (1.0 + fd.abs()), "entry {k}: {fd} vs {}", g[k]);
        }
    }

    #[test]
    fn batch_equals_single() {
        let f = Matrix3::new(0.1, -0.3, 0.2, 0.5, 0.05, -0.7, -0.2, 0.6, 0.01);
        let x1 = [Vector2::new(0.3, -0.4), Vector2::new(1.0, 2.0)];
        let x2 = [Vector2::new(-0.2, 0.25), Vector2::new(0.5, -1.0)];
        let mut out = [0.0; 2];
        squared_sampson_errors(&f, &x1, &x2, &mut out);
        for i in 0..2 {
            assert_eq!(out[i], squared_sampson_error(&f, &x1[i], &x2[i]));
        }
    }

    #[test]
    fn zero_on_exact_correspondence() {
        // E = [t]x R with R = I, t = (1, 0, 0): x₂ᵀ E x₁ = 0 whenever v₁ = v₂.
        let e = Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0);
        assert!(squared_sampson_error(&e, &Vector2::new(0.1, 0.2), &Vector2::new(0.7, 0.2)) < 1e-30);
        assert!(squared_sampson_error(&e, &Vector2::new(0.1, 0.2), &Vector2::new(0.7, 0.3)) > 1e-4);
    }
}
