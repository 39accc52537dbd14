//! Perspective-three-point: the camera poses that map three world points onto three bearing
//! rays (Grunert 1841, in the formulation of Haralick et al. 1994, "Review and analysis of
//! solutions of the three point perspective pose estimation problem", IJCV, §2).
//!
//! With unit bearings `b_i`, unknown depths `s_i` and world distances `d_ij = ‖X_i − X_j‖`, the
//! law of cosines gives `s_i² + s_j² − 2 s_i s_j cos γ_ij = d_ij²`. Substituting `s₂ = u s₁`,
//! `s₃ = v s₁` and eliminating `s₁`:
//!
//! ```text
//! u² − 2 c₁₂ u + 1 − K₁ (1 + v² − 2 c₁₃ v) = 0          K₁ = d₁₂² / d₁₃²
//! u² − 2 c₂₃ v u + v² − K₂ (1 + v² − 2 c₁₃ v) = 0        K₂ = d₂₃² / d₁₃²
//! ```
//!
//! Their difference is linear in `u`: `u = −(q₁ − q₂) / (p₁ − p₂)`; substituting back gives a
//! quartic in `v` (`(q₁−q₂)² − p₁ (q₁−q₂)(p₁−p₂) + q₁ (p₁−p₂)² = 0`). Each positive root gives the
//! depths `s₁ = d₁₃ / √(1 + v² − 2 c₁₃ v)`, `s₂ = u s₁`, `s₃ = v s₁`, and the pose is the rigid
//! alignment of `X_i` onto `s_i b_i` (Kabsch/Umeyama without scale). Up to four solutions.
//! Residual: the squared reprojection error in normalized image coordinates (COLMAP's
//! `P3PEstimator::Residuals`).

use nalgebra::{Matrix3, UnitQuaternion, Vector2, Vector3};

use super::poly;
use super::ransac::Estimator;
use crate::scene::Rigid3;

/// The rigid transform `T` minimizing `Σ ‖T a_i − b_i‖²` (Kabsch; Umeyama 1991 without scale).
pub fn rigid_alignment(a: &[Vector3<f64>], b: &[Vector3<f64>]) -> Option<Rigid3> {
    let n = a.len() as f64;
    if a.len() < 3 || a.len() != b.len() {
        return None;
    }
    let ca = a.iter().sum::<Vector3<f64>>() / n;
    let cb = b.iter().sum::<Vector3<f64>>() / n;
    let mut h = Matrix3::zeros();
    for (p, q) in a.iter().zip(b) {
        h += (q - cb) * (p - ca).transpose();
    }
    if !h.iter().all(|v| v.is_finite()) {
        return None;
    }
    let svd = h.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let mut d = Matrix3::identity();
    if (u * vt).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = u * d * vt;
    let t = cb - r * ca;
    let rot = UnitQuaternion::from_matrix(&r);
    Some(Rigid3::new(rot, t))
}

/// Squared reprojection error of `x_world` against the normalized observation `x` (`f64::MAX` for
/// points at or behind the camera).
#[inline]
pub fn squared_normalized_reprojection_error(pose: &Rigid3, x: &Vector2<f64>, x_world: &Vector3<f64>) -> f64 {
    let p = pose.transform_point(x_world);
    if p[2] <= f64::EPSILON {
        return f64::MAX;
    }
    (Vector2::new(p[0] / p[2], p[1] / p[2]) - x).norm_squared()
}

/// The P3P minimal solver: `x` are normalized image points, `y` world points.
#[derive(Debug, Clone, Copy, Default)]
pub struct P3P;

impl P3P {
    pub fn solve(x: &[Vector2<f64>], world: &[Vector3<f64>], models: &mut Vec<Rigid3>) {
        if x.len() != 3 || world.len() != 3 {
            return;
        }
        let b: [Vector3<f64>; 3] = std::array::from_fn(|i| Vector3::new(x[i][0], x[i][1], 1.0).normalize());
        let (c12, c13, c23) = (b[0].dot(&b[1]), b[0].dot(&b[2]), b[1].dot(&b[2]));
        let d12 = (world[0] - world[1]).norm_squared();
        let d13 = (world[0] - world[2]).norm_squared();
        let d23 = (world[1] - world[2]).norm_squared();
        if d12 <= 0.0 || d13 <= 0.0 || d23 <= 0.0 {
            return;
        }
        let (k1, k2) = (d12 / d13, d23 / d13);
        // Polynomials in v, lowest degree first.
        let q1 = [1.0 - k1, 2.0 * k1 * c13, -k1];
        let q2 = [-k2, 2.0 * k2 * c13, 1.0 - k2];
        let p1 = -2.0 * c12;
        let dd = [-2.0 * c12, 2.0 * c23]; // p₁ − p₂
        let q = [q1[0] - q2[0], q1[1] - q2[1], q1[2] - q2[2]];
        let mut quartic = [0.0f64; 5];
        for i in 0..3 {
            for j in 0..3 {
                quartic[i + j] += q[i] * q[j];
            }
            for j in 0..2 {
                quartic[i + j] -= p1 * q[i] * dd[j];
            }
        }
        let dd2 = [dd[0] * dd[0], 2.0 * dd[0] * dd[1], dd[1] * dd[1]];
        for i in 0..3 {
            for j in 0..3 {
                quartic[i + j] += q1[i] * dd2[j];
            }
        }
        let high_first = [quartic[4], quartic[3], quartic[2], quartic[1], quartic[0]];
        let mut roots = [0.0; 10];
        let n = poly::real_roots(&high_first, &mut roots);
        for &v in &roots[..n] {
            if v <= 0.0 {
                continue;
            }
            let den = dd[0] + dd[1] * v;
            if den.abs() < 1e-12 {
                continue;
            }
            let u = -(q[0] + q[1] * v + q[2] * v * v) / den;
            let w = 1.0 + v * v - 2.0 * c13 * v;
            if u <= 0.0 || w <= 0.0 {
                continue;
            }
            let s1 = (d13 / w).sqrt();
            let cam = [b[0] * s1, b[1] * (u * s1), b[2] * (v * s1)];
            // Reject spurious roots of the eliminated system (the denominator vanished or the root
            // is inaccurate): all three distances must be reproduced.
            let e12 = (cam[0] - cam[1]).norm_squared();
            let e23 = (cam[1] - cam[2]).norm_squared();
            if (e12 - d12).abs() > 1e-4 * d12 || (e23 - d23).abs() > 1e-4 * d23 {
                continue;
            }
            if let Some(pose) = rigid_alignment(world, &cam) {
                if pose.is_finite() {
                    models.push(pose);
                }
            }
        }
    }
}

impl Estimator for P3P {
    type X = Vector2<f64>;
    type Y = Vector3<f64>;
    type Model = Rigid3;
    const MIN_NUM_SAMPLES: usize = 3;

    fn estimate(&self, x: &[Vector2<f64>], y: &[Vector3<f64>], models: &mut Vec<Rigid3>) {
        Self::solve(x, y, models);
    }

    fn residuals(&self, x: &[Vector2<f64>], y: &[Vector3<f64>], pose: &Rigid3, residuals: &mut [f64]) {
        for ((r, a), b) in residuals.iter_mut().zip(x).zip(y) {
            *r = squared_normalized_reprojection_error(pose, a, b);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    pub(crate) fn random_pose_and_points(seed: u64, n: usize) -> (Rigid3, Vec<Vector2<f64>>, Vec<Vector3<f64>>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let axis = Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
        let rot = UnitQuaternion::from_scaled_axis(axis * 1.5);
        let t = Vector3::new(rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0), rng.random_range(-2.0..2.0));
        let pose = Rigid3::new(rot, t);
        let inv = pose.inverse();
        let mut x = Vec::new();
        let mut w = Vec::new();
        for _ in 0..n {
            let z = rng.random_range(2.0..10.0);
            let pc = Vector3::new(rng.random_range(-0.6..0.6) * z, rng.random_range(-0.5..0.5) * z, z);
            x.push(Vector2::new(pc[0] / pc[2], pc[1] / pc[2]));
            w.push(inv.transform_point(&pc));
        }
        (pose, x, w)
    }

    #[test]
    fn p3p_recovers_exact_pose_over_many_seeds() {
        let mut ok = 0;
        for seed in 0..100 {
            let (pose, x, w) = random_pose_and_points(seed, 3);
            let mut models = Vec::new();
            P3P::solve(&x, &w, &mut models);
            assert!(models.len() <= 4);
            let hit = models.iter().any(|m| {
                (m.rotation.inverse() * pose.rotation).angle() < 1e-6
                    && (m.translation - pose.translation).norm() < 1e-6
            });
            ok += hit as usize;
        }
        // Near-degenerate draws (a root where the elimination's denominator vanishes) may be lost.
        assert!(ok >= 98, "{ok}/100");
    }

    #[test]
    fn kabsch_recovers_rigid_transform() {
        let (pose, _, w) = random_pose_and_points(5, 10);
        let cam: Vec<Vector3<f64>> = w.iter().map(|p| pose.transform_point(p)).collect();
        let est = rigid_alignment(&w, &cam).unwrap();
        assert!((est.rotation.inverse() * pose.rotation).angle() < 1e-10);
        assert!((est.translation - pose.translation).norm() < 1e-10);
    }
}
