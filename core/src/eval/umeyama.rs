//! Least-squares similarity between two point sets (Umeyama 1991).
//!
//! S. Umeyama, "Least-Squares Estimation of Transformation Parameters Between Two Point
//! Patterns", IEEE TPAMI 13(4), 1991, eqs. (34)–(43): for corresponding points `x_i` (source)
//! and `y_i` (destination), `i = 1..n`, the `(s, R, t)` minimising `Σ ‖y_i − (s R x_i + t)‖²` is
//!
//! * `μ_x, μ_y` the means, `σ_x² = (1/n) Σ ‖x_i − μ_x‖²`,
//! * `Σ_xy = (1/n) Σ (y_i − μ_y)(x_i − μ_x)ᵀ = U D Vᵀ` (SVD, `d_1 ≥ d_2 ≥ d_3 ≥ 0`),
//! * `S = diag(1, 1, det(U) det(V))` (this is what prevents a reflection),
//! * `R = U S Vᵀ`, `s = tr(D S) / σ_x²`, `t = μ_y − s R μ_x`.
//!
//! The solution is unique when `rank Σ_xy ≥ 2`; with fewer than 3 points, coincident points
//! or collinear points (`d_2 ≈ 0`) the rotation about the line is free and we return an error.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3, SVD};

use crate::scene::Sim3;

/// Relative size of the second singular value below which the points count as collinear.
pub const COLLINEAR_REL_TOL: f64 = 1e-10;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum UmeyamaError {
    #[error("{src} source point(s) but {dst} destination point(s); the point sets must correspond one to one")]
    LengthMismatch { src: usize, dst: usize },
    #[error("{0} point(s); a similarity needs at least 3 non-collinear points")]
    TooFewPoints(usize),
    #[error("point pair #{0} has a non-finite coordinate")]
    NonFinite(usize),
    #[error("the points are coincident or collinear (singular values of the cross-covariance {d1:e}, {d2:e}), so the rotation is not determined")]
    Degenerate { d1: f64, d2: f64 },
    #[error("the SVD of the cross-covariance did not converge")]
    SvdFailed,
}

/// The similarity `dst_from_src` with `dst_i ≈ s R src_i + t` in the least-squares sense.
pub fn umeyama(src: &[Vector3<f64>], dst: &[Vector3<f64>]) -> Result<Sim3, UmeyamaError> {
    if src.len() != dst.len() {
        return Err(UmeyamaError::LengthMismatch { src: src.len(), dst: dst.len() });
    }
    let n = src.len();
    if n < 3 {
        return Err(UmeyamaError::TooFewPoints(n));
    }
    if let Some(i) = (0..n).find(|&i| !src[i].iter().chain(dst[i].iter()).all(|v| v.is_finite())) {
        return Err(UmeyamaError::NonFinite(i));
    }
    let nf = n as f64;
    let mu_x = src.iter().sum::<Vector3<f64>>() / nf;
    let mu_y = dst.iter().sum::<Vector3<f64>>() / nf;
    let mut sigma = Matrix3::zeros();
    let mut var_x = 0.0;
    for (x, y) in src.iter().zip(dst) {
        let xc = x - mu_x;
        let yc = y - mu_y;
        sigma += yc * xc.transpose();
        var_x += xc.norm_squared();
    }
    sigma /= nf;
    var_x /= nf;

    let svd = SVD::try_new(sigma, true, true, f64::EPSILON, 10_000).ok_or(UmeyamaError::SvdFailed)?;
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else { return Err(UmeyamaError::SvdFailed) };
    // `try_new` sorts the singular values in descending order.
    let d = svd.singular_values;
    // `d[0]` is finite (finite input), so `d[0] <= 0` covers coincident points.
    if var_x <= 0.0 || d[0] <= 0.0 || d[1] <= COLLINEAR_REL_TOL * d[0] {
        return Err(UmeyamaError::Degenerate { d1: d[0], d2: d[1] });
    }
    let mut s_diag = Vector3::new(1.0, 1.0, 1.0);
    if u.determinant() * v_t.determinant() < 0.0 {
        s_diag[2] = -1.0;
    }
    let r = u * Matrix3::from_diagonal(&s_diag) * v_t;
    let scale = d.dot(&s_diag) / var_x;
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let translation = mu_y - (rotation * mu_x) * scale;
    Ok(Sim3 { scale, rotation, translation })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_points(rng: &mut ChaCha8Rng, n: usize) -> Vec<Vector3<f64>> {
        (0..n)
            .map(|_| {
                Vector3::new(rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0))
            })
            .collect()
    }

    fn known() -> Sim3 {
        Sim3 {
            scale: 2.75,
            rotation: UnitQuaternion::from_euler_angles(0.9, -1.2, 2.4),
            translation: Vector3::new(-3.0, 10.0, 0.25),
        }
    }

    fn assert_recovers(src: &[Vector3<f64>], truth: &Sim3) {
        let dst: Vec<_> = src.iter().map(|x| truth.transform_point(x)).collect();
        let est = umeyama(src, &dst).unwrap();
        assert!((est.scale - truth.scale).abs() < 1e-12, "scale {} vs {}", est.scale, truth.scale);
        assert!(
            est.rotation.angle_to(&truth.rotation) < 1e-12,
            "rotation off by {}",
            est.rotation.angle_to(&truth.rotation)
        );
        assert!(
            (est.translation - truth.translation).norm() < 1e-11,
            "translation {} vs {}",
            est.translation,
            truth.translation
        );
    }

    #[test]
    fn recovers_a_known_similarity_from_noise_free_points() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        assert_recovers(&random_points(&mut rng, 20), &known());
        // The minimum: 3 points.
        assert_recovers(&random_points(&mut rng, 3), &known());
        // Identity and a pure scale.
        assert_recovers(&random_points(&mut rng, 5), &Sim3::identity());
        assert_recovers(&random_points(&mut rng, 5), &Sim3 { scale: 1e-3, ..Sim3::identity() });
    }

    #[test]
    fn recovers_from_coplanar_points() {
        // Cameras on a ring (templeSparseRing): coplanar, rank-2 cross-covariance.
        let src: Vec<_> = (0..16)
            .map(|k| {
                let a = k as f64 * std::f64::consts::TAU / 16.0;
                Vector3::new(a.cos(), a.sin(), 0.0)
            })
            .collect();
        assert_recovers(&src, &known());
    }

    /// `U Vᵀ` without the det(U)det(V) correction (plain Kabsch), on centred points.
    fn naive_rotation_det(src: &[Vector3<f64>], dst: &[Vector3<f64>]) -> f64 {
        let n = src.len() as f64;
        let (mx, my) = (src.iter().sum::<Vector3<f64>>() / n, dst.iter().sum::<Vector3<f64>>() / n);
        let sigma: Matrix3<f64> = src.iter().zip(dst).map(|(x, y)| (y - my) * (x - mx).transpose()).sum();
        let svd = SVD::new(sigma, true, true);
        (svd.u.unwrap() * svd.v_t.unwrap()).determinant()
    }

    #[test]
    fn never_returns_a_reflection() {
        // Non-coplanar points mirrored in x = 0: the unconstrained optimum is the reflection
        // diag(−1, 1, 1) (plain Kabsch returns it); Umeyama must return a proper rotation with a
        // positive scale, and the fit is then necessarily imperfect.
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let src = random_points(&mut rng, 10);
        let dst: Vec<_> = src.iter().map(|p| Vector3::new(-p.x, p.y, p.z)).collect();
        assert!(naive_rotation_det(&src, &dst) < 0.0, "test setup: plain Kabsch should reflect");
        let est = umeyama(&src, &dst).unwrap();
        assert!(est.scale > 0.0);
        assert!((est.rotation.to_rotation_matrix().matrix().determinant() - 1.0).abs() < 1e-12);
        let residual: f64 = src.iter().zip(&dst).map(|(x, y)| (est.transform_point(x) - y).norm_squared()).sum();
        assert!(residual > 1.0);
        // Coplanar points mirrored in x = 0: a proper rotation (180° about y) maps them exactly,
        // and the correction must find it rather than the reflection.
        let src = vec![
            Vector3::new(1.0, 0.0, 0.0),
            Vector3::new(0.0, 2.0, 0.0),
            Vector3::new(-1.5, -1.0, 0.0),
            Vector3::new(3.0, 1.0, 0.0),
        ];
        let dst: Vec<_> = src.iter().map(|p| Vector3::new(-p.x, p.y, p.z)).collect();
        let est = umeyama(&src, &dst).unwrap();
        assert!((est.rotation.to_rotation_matrix().matrix().determinant() - 1.0).abs() < 1e-12);
        assert!((est.scale - 1.0).abs() < 1e-12);
        for (x, y) in src.iter().zip(&dst) {
            assert!((est.transform_point(x) - y).norm() < 1e-12);
        }
    }

    #[test]
    fn least_squares_with_noise_is_close() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let src = random_points(&mut rng, 200);
        let truth = known();
        let dst: Vec<_> = src
            .iter()
            .map(|x| {
                truth.transform_point(x)
                    + Vector3::new(
                        rng.random_range(-0.01..0.01),
                        rng.random_range(-0.01..0.01),
                        rng.random_range(-0.01..0.01),
                    )
            })
            .collect();
        let est = umeyama(&src, &dst).unwrap();
        assert!((est.scale - truth.scale).abs() < 1e-3);
        assert!(est.rotation.angle_to(&truth.rotation) < 1e-3);
    }

    #[test]
    fn degenerate_inputs_are_errors() {
        let p = Vector3::new(1.0, 2.0, 3.0);
        assert_eq!(umeyama(&[], &[]), Err(UmeyamaError::TooFewPoints(0)));
        assert_eq!(umeyama(&[p, p], &[p, p]), Err(UmeyamaError::TooFewPoints(2)));
        assert_eq!(umeyama(&[p, p, p], &[p, p]), Err(UmeyamaError::LengthMismatch { src: 3, dst: 2 }));
        // Coincident.
        assert!(matches!(umeyama(&[p, p, p], &[p, p, p]), Err(UmeyamaError::Degenerate { .. })));
        // Collinear source.
        let line: Vec<_> = (0..6).map(|k| p + Vector3::new(1.0, -2.0, 0.5) * k as f64).collect();
        let dst: Vec<_> = line.iter().map(|x| known().transform_point(x)).collect();
        assert!(matches!(umeyama(&line, &dst), Err(UmeyamaError::Degenerate { .. })));
        // Collinear destination (e.g. a collapsed estimate).
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let src = random_points(&mut rng, 6);
        assert!(matches!(umeyama(&src, &line), Err(UmeyamaError::Degenerate { .. })));
        // Non-finite.
        let mut bad = src.clone();
        bad[4].y = f64::NAN;
        assert_eq!(umeyama(&bad, &src), Err(UmeyamaError::NonFinite(4)));
    }
}
