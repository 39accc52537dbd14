//! Absolute pose of a calibrated camera from 2D–3D correspondences: P3P inside LO-RANSAC, then a
//! robust non-linear refinement (COLMAP's `EstimateAbsolutePose` and `RefineAbsolutePose`).
//!
//! * RANSAC works in normalized coordinates (each pixel through the camera's `cam_from_img`),
//!   with threshold `max_error / f̄` (`CamFromImgThreshold`). Minimal solver: [`P3P`]; local
//!   solver: [`PnpDlt`] (linear 6+-point DLT, then Gauss–Newton on the normalized reprojection
//!   error), where COLMAP uses EPnP.
//! * Refinement: iteratively reweighted Gauss–Newton (Levenberg–Marquardt damping) on the pixel
//!   reprojection errors of the inliers through the full camera model, with a Cauchy loss of
//!   scale 1 px (COLMAP's `AbsolutePoseRefinementOptions`). The pose is updated as
//!   `R ← exp([ω]ₓ) R`, `t ← t + δt`; with `p = R X + t`, `∂p/∂ω = −[R X]ₓ`, `∂p/∂t = I`, chained
//!   with the camera's analytic `∂(x, y)/∂p`.

use nalgebra::{Matrix3, SMatrix, SVector, UnitQuaternion, Vector2, Vector3};

use super::p3p::{squared_normalized_reprojection_error, P3P};
use super::ransac::{Estimator, Ransac, RansacOptions};
use crate::optim::loss::{BuiltinLoss, LossKind};
use crate::scene::{Camera, Rigid3};

/// Linear PnP (DLT on the 3×4 projection matrix, H&Z 2nd ed. §7.1) from ≥ 6 normalized
/// correspondences, projected onto a rigid pose and polished by Gauss–Newton.
#[derive(Debug, Clone, Copy, Default)]
pub struct PnpDlt;

impl PnpDlt {
    pub fn solve(x: &[Vector2<f64>], world: &[Vector3<f64>], models: &mut Vec<Rigid3>) {
        if x.len() < 6 || x.len() != world.len() {
            return;
        }
        // Centre and scale the world points for conditioning.
        let n = world.len() as f64;
        let c = world.iter().sum::<Vector3<f64>>() / n;
        let s = world.iter().map(|p| (p - c).norm()).sum::<f64>() / n;
        // NaN-safe: also rejects a NaN scale.
        if s.is_nan() || s <= 0.0 {
            return;
        }
        let mut ata = SMatrix::<f64, 12, 12>::zeros();
        for (o, p) in x.iter().zip(world) {
            let q = (p - c) / s;
            let r1 = [q[0], q[1], q[2], 1.0, 0.0, 0.0, 0.0, 0.0, -o[0] * q[0], -o[0] * q[1], -o[0] * q[2], -o[0]];
            let r2 = [0.0, 0.0, 0.0, 0.0, q[0], q[1], q[2], 1.0, -o[1] * q[0], -o[1] * q[1], -o[1] * q[2], -o[1]];
            for r in [r1, r2] {
                for i in 0..12 {
                    for j in 0..12 {
                        ata[(i, j)] += r[i] * r[j];
                    }
                }
            }
        }
        if !ata.iter().all(|v| v.is_finite()) {
            return;
        }
        let eig = ata.symmetric_eigen();
        let v = eig.eigenvectors.column(eig.eigenvalues.imin()).into_owned();
        let mut m = Matrix3::new(v[0], v[1], v[2], v[4], v[5], v[6], v[8], v[9], v[10]);
        let mut p4 = Vector3::new(v[3], v[7], v[11]);
        if m.determinant() < 0.0 {
            m = -m;
            p4 = -p4;
        }
        if !m.iter().all(|v| v.is_finite()) {
            return;
        }
        let svd = m.svd(true, true);
        let (Some(u), Some(vt)) = (svd.u, svd.v_t) else { return };
        let scale = svd.singular_values.sum() / 3.0;
        if scale.is_nan() || scale <= 0.0 {
            return;
        }
        let r = u * vt;
        if r.determinant() < 0.0 {
            return;
        }
        // Undo the world normalization: p_cam ∝ R (X − c)/s + p4/scale  ⇒  t = s p4/scale − R c.
        let t = p4 * (s / scale) - r * c;
        let pose = Rigid3::new(UnitQuaternion::from_matrix(&r), t);
        models.push(refine_normalized(&pose, x, world, 5));
    }
}

/// A few Gauss–Newton steps on the normalized reprojection error (no robust loss: the local
/// estimator only sees inliers).
fn refine_normalized(pose: &Rigid3, x: &[Vector2<f64>], world: &[Vector3<f64>], iterations: usize) -> Rigid3 {
    let mut pose = *pose;
    let cost =
        |p: &Rigid3| x.iter().zip(world).map(|(a, b)| squared_normalized_reprojection_error(p, a, b)).sum::<f64>();
    let mut current = cost(&pose);
    for _ in 0..iterations {
        let mut jtj = SMatrix::<f64, 6, 6>::zeros();
        let mut jtr = SVector::<f64, 6>::zeros();
        for (o, w) in x.iter().zip(world) {
            let rx = pose.rotation * w;
            let p = rx + pose.translation;
            if p[2] <= f64::EPSILON {
                continue;
            }
            let iz = 1.0 / p[2];
            let r = Vector2::new(p[0] * iz - o[0], p[1] * iz - o[1]);
            let dproj = SMatrix::<f64, 2, 3>::new(iz, 0.0, -p[0] * iz * iz, 0.0, iz, -p[1] * iz * iz);
            let j = dproj * pose_jacobian_cam(&rx);
            jtj += j.transpose() * j;
            jtr += j.transpose() * r;
        }
        let Some(delta) = (jtj + SMatrix::<f64, 6, 6>::identity() * 1e-12).cholesky().map(|c| c.solve(&-jtr)) else {
            break;
        };
        let cand = retract(&pose, &delta);
        let c = cost(&cand);
        if c.is_nan() || c >= current {
            break;
        }
        pose = cand;
        current = c;
    }
    pose
}

impl Estimator for PnpDlt {
    type X = Vector2<f64>;
    type Y = Vector3<f64>;
    type Model = Rigid3;
    const MIN_NUM_SAMPLES: usize = 6;
    fn estimate(&self, x: &[Vector2<f64>], y: &[Vector3<f64>], models: &mut Vec<Rigid3>) {
        Self::solve(x, y, models);
    }
    fn residuals(&self, x: &[Vector2<f64>], y: &[Vector3<f64>], pose: &Rigid3, residuals: &mut [f64]) {
        P3P.residuals(x, y, pose, residuals);
    }
}

/// `∂p/∂(ω, t)` for `p = exp([ω]ₓ) R X + t + δt` at zero: `[−[R X]ₓ | I]`.
#[inline]
fn pose_jacobian_cam(rx: &Vector3<f64>) -> SMatrix<f64, 3, 6> {
    let mut j = SMatrix::<f64, 3, 6>::zeros();
    let s = Matrix3::new(0.0, -rx[2], rx[1], rx[2], 0.0, -rx[0], -rx[1], rx[0], 0.0);
    j.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-s));
    j.fixed_view_mut::<3, 3>(0, 3).copy_from(&Matrix3::identity());
    j
}

#[inline]
fn retract(pose: &Rigid3, delta: &SVector<f64, 6>) -> Rigid3 {
    let dq = UnitQuaternion::from_scaled_axis(Vector3::new(delta[0], delta[1], delta[2]));
    Rigid3::new(dq * pose.rotation, pose.translation + Vector3::new(delta[3], delta[4], delta[5]))
}

/// The pixel residual `π(R X + t) − x` and its Jacobian with respect to `(ω, δt)` (see the module
/// documentation). `None` if the point does not project.
pub fn reprojection_residual_and_jacobian(
    camera: &Camera,
    pose: &Rigid3,
    xy: &Vector2<f64>,
    world: &Vector3<f64>,
) -> Option<(Vector2<f64>, SMatrix<f64, 2, 6>)> {
    let rx = pose.rotation * world;
    let p = rx + pose.translation;
    let (px, dpx_dp, _) = camera.img_from_cam_with_jacobians(&p)?;
    Some((px - xy, dpx_dp * pose_jacobian_cam(&rx)))
}

/// COLMAP's `AbsolutePoseEstimationOptions` + `AbsolutePoseRefinementOptions`.
#[derive(Debug, Clone, PartialEq)]
pub struct AbsolutePoseOptions {
    /// RANSAC options; `max_error` is in pixels (converted per camera).
    pub ransac: RansacOptions,
    /// Minimum number of inliers for success.
    pub min_num_inliers: usize,
    /// Run the final robust refinement.
    pub refine: bool,
    /// Cauchy loss scale of the refinement, pixels.
    pub loss_scale: f64,
    pub max_refine_iterations: usize,
}

impl Default for AbsolutePoseOptions {
    fn default() -> Self {
        Self {
            ransac: RansacOptions {
                max_error: 12.0,
                min_inlier_ratio: 0.1,
                confidence: 0.99999,
                dyn_num_trials_multiplier: 3.0,
                min_num_trials: 100,
                max_num_trials: 10000,
                random_seed: 0,
            },
            min_num_inliers: 6,
            refine: true,
            loss_scale: 1.0,
            max_refine_iterations: 100,
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AbsolutePoseError {
    #[error("{0} 2D points but {1} 3D points")]
    LengthMismatch(usize, usize),
    #[error("{got} correspondences can be used, at least {need} are needed")]
    TooFewCorrespondences { got: usize, need: usize },
    #[error("RANSAC found no pose with at least {need} inliers (best: {got})")]
    NoPose { got: usize, need: usize },
    #[error("invalid options: {0}")]
    InvalidOptions(String),
}

/// The estimated pose and its inliers.
#[derive(Debug, Clone, PartialEq)]
pub struct AbsolutePose {
    pub cam_from_world: Rigid3,
    /// `inlier_mask[i]` ⇔ correspondence `i` is within `max_error` pixels of the final pose.
    pub inlier_mask: Vec<bool>,
    pub num_inliers: usize,
}

/// Estimates `cam_from_world` from pixels `points2d[i]` (COLMAP convention) of world points
/// `points3d[i]` seen by `camera` (known intrinsics).
pub fn estimate_absolute_pose(
    camera: &Camera,
    points2d: &[Vector2<f64>],
    points3d: &[Vector3<f64>],
    options: &AbsolutePoseOptions,
) -> Result<AbsolutePose, AbsolutePoseError> {
    if points2d.len() != points3d.len() {
        return Err(AbsolutePoseError::LengthMismatch(points2d.len(), points3d.len()));
    }
    options.ransac.validate().map_err(AbsolutePoseError::InvalidOptions)?;
    let need = options.min_num_inliers.max(P3P::MIN_NUM_SAMPLES);
    let mut idx = Vec::with_capacity(points2d.len());
    let mut xn = Vec::with_capacity(points2d.len());
    let mut xw = Vec::with_capacity(points2d.len());
    for (i, (p, w)) in points2d.iter().zip(points3d).enumerate() {
        if let Ok(n) = camera.cam_from_img(p) {
            if w.iter().all(|c| c.is_finite()) {
                idx.push(i);
                xn.push(n);
                xw.push(*w);
            }
        }
    }
    if xn.len() < need {
        return Err(AbsolutePoseError::TooFewCorrespondences { got: xn.len(), need });
    }
    let mut ro = options.ransac.clone();
    ro.max_error = options.ransac.max_error / camera.mean_focal_length();
    let report = Ransac::new(ro, P3P, PnpDlt).estimate(&xn, &xw);
    let (true, Some(mut pose)) = (report.success, report.model) else {
        return Err(AbsolutePoseError::NoPose { got: 0, need });
    };
    if report.support.num_inliers < need {
        return Err(AbsolutePoseError::NoPose { got: report.support.num_inliers, need });
    }
    let mut inlier_mask = vec![false; points2d.len()];
    for (m, &i) in report.inlier_mask.iter().zip(&idx) {
        inlier_mask[i] = *m;
    }
    if options.refine {
        pose = refine_absolute_pose(camera, points2d, points3d, &inlier_mask, &pose, options);
    }
    // Final inliers by pixel reprojection error.
    let max_sq = options.ransac.max_error * options.ransac.max_error;
    let inlier_mask: Vec<bool> = points2d
        .iter()
        .zip(points3d)
        .map(|(p, w)| camera.img_from_world(&pose, w).is_some_and(|q| (q - p).norm_squared() <= max_sq))
        .collect();
    let num_inliers = inlier_mask.iter().filter(|b| **b).count();
    Ok(AbsolutePose { cam_from_world: pose, inlier_mask, num_inliers })
}

/// Robust (Cauchy) Levenberg–Marquardt refinement of `cam_from_world` on the masked
/// correspondences' pixel reprojection errors (COLMAP's `RefineAbsolutePose` without intrinsics).
pub fn refine_absolute_pose(
    camera: &Camera,
    points2d: &[Vector2<f64>],
    points3d: &[Vector3<f64>],
    mask: &[bool],
    initial: &Rigid3,
    options: &AbsolutePoseOptions,
) -> Rigid3 {
    let loss = BuiltinLoss { kind: LossKind::Cauchy, scale: options.loss_scale };
    let cost = |pose: &Rigid3| -> f64 {
        let mut c = 0.0;
        for ((p, w), &m) in points2d.iter().zip(points3d).zip(mask) {
            if m {
                c += match camera.img_from_world(pose, w) {
                    Some(q) => loss.rho((q - p).norm_squared())[0],
                    None => loss.rho(1e12)[0],
                };
            }
        }
        c
    };
    let mut pose = *initial;
    let mut current = cost(&pose);
    let mut lambda = 1e-6;
    for _ in 0..options.max_refine_iterations {
        let mut jtj = SMatrix::<f64, 6, 6>::zeros();
        let mut jtr = SVector::<f64, 6>::zeros();
        for ((p, w), &m) in points2d.iter().zip(points3d).zip(mask) {
            if !m {
                continue;
            }
            let Some((r, j)) = reprojection_residual_and_jacobian(camera, &pose, p, w) else { continue };
            // IRLS weight ρ'(‖r‖²).
            let wgt = loss.rho(r.norm_squared())[1];
            jtj += j.transpose() * j * wgt;
            jtr += j.transpose() * r * wgt;
        }
        let mut stepped = false;
        for _ in 0..10 {
            let mut a = jtj;
            for i in 0..6 {
                a[(i, i)] += lambda * (1.0 + jtj[(i, i)]);
            }
            let Some(delta) = a.cholesky().map(|c| c.solve(&-jtr)) else {
                lambda *= 10.0;
                continue;
            };
            let cand = retract(&pose, &delta);
            let c = cost(&cand);
            if c < current {
                let rel = (current - c) / current.max(f64::MIN_POSITIVE);
                pose = cand;
                current = c;
                lambda = (lambda * 0.1).max(1e-12);
                stepped = rel > 1e-12 && delta.norm() > 1e-12;
                break;
            }
            lambda *= 10.0;
        }
        if !stepped {
            break;
        }
    }
    pose
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::CameraModelId;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    type Setup = (Camera, Rigid3, Vec<Vector2<f64>>, Vec<Vector3<f64>>, Vec<bool>);

    fn setup(seed: u64, n: usize, outliers: f64, noise: f64) -> Setup {
        let mut cam = Camera::new(1, CameraModelId::SimpleRadial, 700.0, 800, 600);
        cam.params[3] = -0.02;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let axis = Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
        let pose = Rigid3::new(UnitQuaternion::from_scaled_axis(axis), Vector3::new(0.3, -0.5, 2.0));
        let inv = pose.inverse();
        let (mut x, mut w, mut inl) = (Vec::new(), Vec::new(), Vec::new());
        while x.len() < n {
            let z = rng.random_range(3.0..12.0);
            let pc = Vector3::new(rng.random_range(-0.5..0.5) * z, rng.random_range(-0.4..0.4) * z, z);
            let Some(px) = cam.img_from_cam(&pc) else { continue };
            let is_out = (x.len() as f64) < outliers * n as f64;
            let obs = if is_out {
                Vector2::new(rng.random_range(0.0..800.0), rng.random_range(0.0..600.0))
            } else {
                let mut jitter = || if noise > 0.0 { rng.random_range(-noise..noise) } else { 0.0 };
                px + Vector2::new(jitter(), jitter())
            };
            x.push(obs);
            w.push(inv.transform_point(&pc));
            inl.push(!is_out);
        }
        (cam, pose, x, w, inl)
    }

    #[test]
    fn ransac_p3p_and_refinement_recover_known_pose() {
        for seed in 0..5 {
            let (cam, pose, x, w, inl) = setup(seed, 200, 0.5, 0.5);
            let est = estimate_absolute_pose(&cam, &x, &w, &AbsolutePoseOptions::default()).unwrap();
            let dr = (est.cam_from_world.rotation.inverse() * pose.rotation).angle().to_degrees();
            let dc = (est.cam_from_world.center() - pose.center()).norm();
            assert!(dr < 0.1 && dc < 0.02, "seed {seed}: {dr}° {dc}");
            let hit = est.inlier_mask.iter().zip(&inl).filter(|(a, b)| **a && **b).count();
            assert!(hit >= 95, "seed {seed}: {hit}/100 inliers found");
        }
    }

    #[test]
    fn noise_free_refinement_is_exact() {
        let (cam, pose, x, w, _) = setup(9, 50, 0.0, 0.0);
        let start = retract(&pose, &SVector::<f64, 6>::new(0.01, -0.02, 0.01, 0.05, 0.02, -0.03));
        let mask = vec![true; x.len()];
        let refined = refine_absolute_pose(&cam, &x, &w, &mask, &start, &AbsolutePoseOptions::default());
        assert!((refined.rotation.inverse() * pose.rotation).angle() < 1e-9);
        assert!((refined.translation - pose.translation).norm() < 1e-8);
    }

    #[test]
    fn pnp_dlt_recovers_exact_pose() {
        let (cam, pose, x, w, _) = setup(3, 20, 0.0, 0.0);
        let xn: Vec<Vector2<f64>> = x.iter().map(|p| cam.cam_from_img(p).unwrap()).collect();
        let mut m = Vec::new();
        PnpDlt::solve(&xn, &w, &mut m);
        assert!((m[0].rotation.inverse() * pose.rotation).angle() < 1e-8);
        assert!((m[0].translation - pose.translation).norm() < 1e-7);
    }

    #[test]
    fn reprojection_jacobian_matches_finite_differences() {
        let (cam, pose, x, w, _) = setup(4, 5, 0.0, 0.0);
        for (p, x3) in x.iter().zip(&w) {
            let (r0, j) = reprojection_residual_and_jacobian(&cam, &pose, p, x3).unwrap();
            let h = 1e-6;
            for k in 0..6 {
                let mut d = SVector::<f64, 6>::zeros();
                d[k] = h;
                let rp = reprojection_residual_and_jacobian(&cam, &retract(&pose, &d), p, x3).unwrap().0;
                d[k] = -h;
                let rm = reprojection_residual_and_jacobian(&cam, &retract(&pose, &d), p, x3).unwrap().0;
                let fd = (rp - rm) / (2.0 * h);
                assert!((fd - j.column(k)).norm() < 1e-4 * (1.0 + fd.norm()), "param {k}: {fd} vs {}", j.column(k));
            }
            let _ = r0;
        }
    }

    #[test]
    fn bad_input_is_an_error() {
        let (cam, _, x, w, _) = setup(1, 10, 0.0, 0.0);
        assert!(matches!(
            estimate_absolute_pose(&cam, &x[..5], &w, &AbsolutePoseOptions::default()),
            Err(AbsolutePoseError::LengthMismatch(5, 10))
        ));
        assert!(matches!(
            estimate_absolute_pose(&cam, &x[..4], &w[..4], &AbsolutePoseOptions::default()),
            Err(AbsolutePoseError::TooFewCorrespondences { got: 4, need: 6 })
        ));
    }
}
