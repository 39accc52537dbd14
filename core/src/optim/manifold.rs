//! Parameter-block manifolds: how a tangent-space step `δ` updates a block, `x ⊞ δ`.
//!
//! | manifold | ambient (stored) | tangent | `x ⊞ δ` |
//! |---|---|---|---|
//! | `Euclidean(n)` | `n` | `n` | `x + δ` |
//! | `Rotation` | unit quaternion `(w, x, y, z)` | 3 | `q ← Exp(δ) ⊗ q` |
//! | `Pose` | `(w, x, y, z, tx, ty, tz)` of a `b_from_a` transform | 6 | `q ← Exp(δ₀..₃) ⊗ q`, `t ← t + δ₃..₆` |
//!
//! `Exp(ω)` is the unit quaternion of the rotation by the angle `‖ω‖` about `ω / ‖ω‖`
//! (`(cos(‖ω‖/2), sin(‖ω‖/2) ω/‖ω‖)`, so `Exp(ω) v ≈ v + ω × v`). The rotation update is a
//! *left* multiplication, like Ceres' `QuaternionManifold` / `EigenQuaternionManifold`, which
//! COLMAP uses for poses (Ceres' tangent is half our angle: `δ_ceres = ω / 2`; with Jacobi
//! scaling that column scale does not change the LM iterates). The `Pose` translation is
//! updated additively, like COLMAP's `ProductManifold(EigenQuaternionManifold, Euclidean<3>)`.
//!
//! Cost functions give Jacobians with respect to the tangent space, i.e. `∂r(x ⊞ δ)/∂δ` at
//! `δ = 0`: for a `Pose` block and a point `p` mapped as `R p + t`, that is
//! `∂(R p + t)/∂δ = [−[R p]×, I]`.

/// The manifold of a parameter block (see the module docs for the update rules).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Manifold {
    Euclidean(usize),
    Rotation,
    Pose,
}

impl Manifold {
    /// Number of stored values.
    pub fn ambient_size(self) -> usize {
        match self {
            Self::Euclidean(n) => n,
            Self::Rotation => 4,
            Self::Pose => 7,
        }
    }

    /// Dimension of the tangent space (the number of columns of a Jacobian block).
    pub fn tangent_size(self) -> usize {
        match self {
            Self::Euclidean(n) => n,
            Self::Rotation => 3,
            Self::Pose => 6,
        }
    }

    /// `out = x ⊞ delta`. `x` and `out` have `ambient_size()` values, `delta` `tangent_size()`.
    #[inline]
    pub fn plus(self, x: &[f64], delta: &[f64], out: &mut [f64]) {
        match self {
            Self::Euclidean(n) => {
                for i in 0..n {
                    out[i] = x[i] + delta[i];
                }
            }
            Self::Rotation => {
                let q = quat_left_update(&[x[0], x[1], x[2], x[3]], &[delta[0], delta[1], delta[2]]);
                out[..4].copy_from_slice(&q);
            }
            Self::Pose => {
                let q = quat_left_update(&[x[0], x[1], x[2], x[3]], &[delta[0], delta[1], delta[2]]);
                out[..4].copy_from_slice(&q);
                for i in 0..3 {
                    out[4 + i] = x[4 + i] + delta[3 + i];
                }
            }
        }
    }

    /// The infinity norm of `x − (x ⊞_ceres (−g))`, where `g` is the gradient in *our* tangent
    /// coordinates and `⊞_ceres` is Ceres' quaternion update (tangent = half the rotation
    /// angle, so Ceres' gradient is `2 g` for the rotation part). This is the quantity Ceres
    /// compares with `gradient_tolerance` (`TrustRegionMinimizer`'s `gradient_max_norm`).
    pub fn ceres_projected_gradient_max_norm(self, x: &[f64], g: &[f64]) -> f64 {
        match self {
            Self::Euclidean(n) => g[..n].iter().fold(0.0f64, |m, v| m.max(v.abs())),
            Self::Rotation | Self::Pose => {
                let gc = [-2.0 * g[0], -2.0 * g[1], -2.0 * g[2]];
                let norm = (gc[0] * gc[0] + gc[1] * gc[1] + gc[2] * gc[2]).sqrt();
                let q = [x[0], x[1], x[2], x[3]];
                let dq = if norm > 0.0 {
                    let s = norm.sin() / norm;
                    [norm.cos(), s * gc[0], s * gc[1], s * gc[2]]
                } else {
                    [1.0, 0.0, 0.0, 0.0]
                };
                let moved = quat_mul(&dq, &q);
                let mut m = (0..4).fold(0.0f64, |m, i| m.max((q[i] - moved[i]).abs()));
                if self == Self::Pose {
                    m = g[3..6].iter().fold(m, |m, v| m.max(v.abs()));
                }
                m
            }
        }
    }
}

/// Hamilton product `a ⊗ b` of `(w, x, y, z)` quaternions.
#[inline]
pub fn quat_mul(a: &[f64; 4], b: &[f64; 4]) -> [f64; 4] {
    [
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    ]
}

/// `Exp(ω)` as a `(w, x, y, z)` unit quaternion (rotation by `‖ω‖` about `ω`), with the
/// Taylor expansion `sin(θ/2)/θ ≈ 1/2 − θ²/48` below `θ = 1e-8`-ish to avoid `0/0`.
#[inline]
pub fn quat_exp(omega: &[f64; 3]) -> [f64; 4] {
    let theta2 = omega[0] * omega[0] + omega[1] * omega[1] + omega[2] * omega[2];
    let theta = theta2.sqrt();
    let (c, s) = if theta > 1e-8 {
        let half = 0.5 * theta;
        (half.cos(), half.sin() / theta)
    } else {
        (1.0 - theta2 / 8.0, 0.5 - theta2 / 48.0)
    };
    [c, s * omega[0], s * omega[1], s * omega[2]]
}

/// `Exp(ω) ⊗ q`.
#[inline]
pub fn quat_left_update(q: &[f64; 4], omega: &[f64; 3]) -> [f64; 4] {
    quat_mul(&quat_exp(omega), q)
}

/// Row-major rotation matrix of a unit `(w, x, y, z)` quaternion (the standard formula; it
/// assumes `‖q‖ = 1`, as COLMAP's cost functions do).
#[inline]
pub fn quat_to_rotation(q: &[f64]) -> [[f64; 3]; 3] {
    let (w, x, y, z) = (q[0], q[1], q[2], q[3]);
    let (xx, yy, zz) = (x * x, y * y, z * z);
    let (xy, xz, yz) = (x * y, x * z, y * z);
    let (wx, wy, wz) = (w * x, w * y, w * z);
    [
        [1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy)],
        [2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx)],
        [2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy)],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Quaternion, UnitQuaternion, Vector3};

    #[test]
    fn exp_matches_nalgebra_and_updates_on_the_left() {
        let omega = [0.3, -0.2, 0.1];
        let q0 = UnitQuaternion::from_euler_angles(0.4, -0.7, 1.2);
        let q0a = [q0.w, q0.i, q0.j, q0.k];
        let mut out = [0.0; 4];
        Manifold::Rotation.plus(&q0a, &omega, &mut out);
        let expected = UnitQuaternion::from_scaled_axis(Vector3::new(omega[0], omega[1], omega[2])) * q0;
        for (a, b) in out.iter().zip([expected.w, expected.i, expected.j, expected.k]) {
            assert!((a - b).abs() < 1e-14, "{out:?} vs {expected:?}");
        }
        // Tiny angles use the series and stay unit.
        let e = quat_exp(&[1e-10, 0.0, 0.0]);
        assert!(((e[0] * e[0] + e[1] * e[1]) - 1.0).abs() < 1e-15 && (e[1] - 5e-11).abs() < 1e-20);
    }

    #[test]
    fn rotation_matrix_matches_nalgebra() {
        let q = UnitQuaternion::from_quaternion(Quaternion::new(0.3, -0.5, 0.2, 0.7));
        let r = quat_to_rotation(&[q.w, q.i, q.j, q.k]);
        let m = q.to_rotation_matrix().into_inner();
        for i in 0..3 {
            for j in 0..3 {
                assert!((r[i][j] - m[(i, j)]).abs() < 1e-15);
            }
        }
    }

    #[test]
    fn pose_plus_and_gradient_norm() {
        let x = [1.0, 0.0, 0.0, 0.0, 1.0, 2.0, 3.0];
        let mut out = [0.0; 7];
        Manifold::Pose.plus(&x, &[0.0, 0.0, 0.0, 0.5, -1.0, 0.25], &mut out);
        assert_eq!(out, [1.0, 0.0, 0.0, 0.0, 1.5, 1.0, 3.25]);
        // Small rotation gradient: Ceres' projected step is ≈ |2 g| / 2 = |g| in the quaternion's
        // vector part (the half-angle), translation gradients count as they are.
        let n = Manifold::Pose.ceres_projected_gradient_max_norm(&x, &[1e-6, 0.0, 0.0, 0.0, 3e-7, 0.0]);
        assert!((n - 2e-6).abs() < 1e-12, "{n}");
        assert_eq!(Manifold::Euclidean(2).ceres_projected_gradient_max_norm(&[0.0, 0.0], &[-3.0, 2.0]), 3.0);
    }
}
