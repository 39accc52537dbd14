//! Relative-pose errors of one image pair, as each protocol defines them.
//!
//! All poses are COLMAP `cam_from_world` ([`Rigid3`]): `x_cam = R x_world + t`, camera centre
//! `c = −Rᵀ t`. For two cameras `a`, `b` the relative pose `b_from_a = b_from_world · a_from_world⁻¹`
//! has rotation `R_b R_aᵀ` and translation `t_b − R_b R_aᵀ t_a = R_b (c_a − c_b)`, so its
//! translation is the baseline seen from camera `b`. Every error here is in degrees.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use crate::scene::Rigid3;

/// Rotation and translation error of one pair (degrees).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairError {
    pub rotation_deg: f64,
    pub translation_deg: f64,
}

impl PairError {
    /// The error of a pair with an unregistered image in the colmap protocol: 180° for both.
    pub const FAILED: PairError = PairError { rotation_deg: 180.0, translation_deg: 180.0 };

    /// The pose error that AUCs integrate: `max(rotation, translation)`.
    pub fn max(&self) -> f64 {
        self.rotation_deg.max(self.translation_deg)
    }
}

/// `b_from_a = b_from_world · (a_from_world)⁻¹`.
pub fn relative_pose(a_from_world: &Rigid3, b_from_world: &Rigid3) -> Rigid3 {
    *b_from_world * a_from_world.inverse()
}

/// Geodesic angle between two rotations, `θ = ∠(R_a⁻¹ R_b)`, computed as
/// `2 · atan2(‖v‖, |w|)` of the normalised quaternion `q_a⁻¹ q_b = (w, v)`, which is accurate
/// near 0° and 180° (unlike `acos` of a trace).
pub fn rotation_angle_deg(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    // Identical rotations are exactly 0° (the product below would leave ~1e-16 of rounding,
    // and a model scored against itself must give AUC 100, not 99.9999999999999).
    if a == b {
        return 0.0;
    }
    let q = (a.inverse() * b).into_inner();
    let n = q.norm();
    if n == 0.0 || !n.is_finite() {
        return 180.0;
    }
    let w = (q.w / n).abs();
    let v = q.imag().norm() / n;
    2.0 * v.atan2(w).to_degrees()
}

/// Angle between two directions, `atan2(‖a × b‖, a · b)` (0° … 180°, accurate everywhere).
/// Either vector being zero gives 90° (`atan2(0, 0)` is 0, so that case is the caller's).
pub fn direction_angle_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    a.cross(b).norm().atan2(a.dot(b)).to_degrees()
}

/// Relative threshold below which a baseline counts as zero in the colmap protocol:
/// `‖t_rel‖ ≤ ZERO_BASELINE_REL · max(‖t_a‖, ‖t_b‖)` (`‖t‖ = ‖c‖`, the distance of the camera
/// centre from the world origin, so the test does not depend on the scene's scale).
pub const ZERO_BASELINE_REL: f64 = 1e-10;

fn is_zero_baseline(rel: &Rigid3, a: &Rigid3, b: &Rigid3) -> bool {
    rel.translation.norm() <= ZERO_BASELINE_REL * a.translation.norm().max(b.translation.norm())
}

/// The colmap protocol's error of the pair `(i, j)`, `i < j`, from the relative poses
/// `j_from_i` of the ground truth and the estimate:
///
/// * rotation: geodesic angle between `R_rel^est` and `R_rel^gt` ([`rotation_angle_deg`]);
/// * translation: angle between the directions of `t_rel^est` and `t_rel^gt` ([`direction_angle_deg`]),
///   **not** sign-invariant, so a baseline pointing backwards scores 180°.
///
/// Zero baselines (see [`ZERO_BASELINE_REL`]): when the ground-truth baseline is zero
/// (e.g. cameras of a panoramic rig) the direction is undefined and only the rotation counts
/// (translation error 0°); when only the estimated baseline is zero, the translation error is 180°.
pub fn colmap_pair_error(gt_i: &Rigid3, gt_j: &Rigid3, est_i: &Rigid3, est_j: &Rigid3) -> PairError {
    let rel_gt = relative_pose(gt_i, gt_j);
    let rel_est = relative_pose(est_i, est_j);
    let rotation_deg = rotation_angle_deg(&rel_gt.rotation, &rel_est.rotation);
    let translation_deg = if is_zero_baseline(&rel_gt, gt_i, gt_j) {
        0.0
    } else if is_zero_baseline(&rel_est, est_i, est_j) {
        180.0
    } else {
        direction_angle_deg(&rel_gt.translation, &rel_est.translation)
    };
    PairError { rotation_deg, translation_deg }
}

/// VGGT's `eps` in `rotation_angle` and `compare_translation_by_angle`.
const VGGT_EPS: f64 = 1e-15;
/// VGGT's `default_err` (radians) for a non-finite translation angle.
const VGGT_DEFAULT_ERR_RAD: f64 = 1e6;

/// The vggt protocol's error of the pair `(i1, i2)`, `i1 < i2`, exactly as VGGT's
/// `evaluation/test_co3d.py` computes it (facebookresearch/vggt, functions `rotation_angle`,
/// `translation_angle`, `compare_translation_by_angle`), on the relative poses
/// `i1_from_i2 = T_i1 · T_i2⁻¹` (`se3_to_relative_pose_error` with world-to-camera poses):
///
/// * rotation: `loss = max(1 − (q_gt · q_est)², 1e-15)`, `θ = acos(1 − 2 loss)`, where `q` are the
///   unit quaternions of the relative rotations (`(q_gt · q_est)² = cos²(θ/2)`, so this is the
///   geodesic angle, floored at ≈ 3.6e-6° by the clamp);
/// * translation: `t̂ = t / (‖t‖ + 1e-15)`, `loss = max(1 − (t̂_gt · t̂_est)², 1e-15)`,
///   `θ = acos(√(1 − loss))` (non-finite → 1e6 rad), then `min(θ, |180° − θ|)`. The squared dot
///   product already makes the angle sign-invariant (≤ 90°), so an antipodal baseline scores 0°.
///
/// A zero baseline (either side) gives `t̂ = 0`, hence `loss = 1` and 90°: VGGT's behaviour,
/// kept as is. A baseline that is zero only up to rounding (two identical camera centres, as
/// templeSparseRing's GT has once) is not exactly zero, and `t / (‖t‖ + 1e-15)` turns its
/// rounding noise into an arbitrary direction — so such a pair can fail even for a perfect
/// estimate, exactly as it would in VGGT's code.
pub fn vggt_pair_error(gt_i1: &Rigid3, gt_i2: &Rigid3, est_i1: &Rigid3, est_i2: &Rigid3) -> PairError {
    // i1_from_i2 = T_i1 · T_i2⁻¹ = relative_pose(a = i2, b = i1).
    let rel_gt = relative_pose(gt_i2, gt_i1);
    let rel_est = relative_pose(est_i2, est_i1);
    let q_gt = rel_gt.rotation.into_inner().normalize();
    let q_est = rel_est.rotation.into_inner().normalize();
    let d = q_gt.coords.dot(&q_est.coords);
    let loss_q = (1.0 - d * d).max(VGGT_EPS);
    let rotation_deg = (1.0 - 2.0 * loss_q).acos().to_degrees();

    let t_gt = rel_gt.translation / (rel_gt.translation.norm() + VGGT_EPS);
    let t_est = rel_est.translation / (rel_est.translation.norm() + VGGT_EPS);
    let dt = t_est.dot(&t_gt);
    let loss_t = (1.0 - dt * dt).max(VGGT_EPS);
    let mut err_t = (1.0 - loss_t).sqrt().acos();
    if !err_t.is_finite() {
        err_t = VGGT_DEFAULT_ERR_RAD;
    }
    let deg = err_t * 180.0 / std::f64::consts::PI;
    let translation_deg = deg.min((180.0 - deg).abs());
    PairError { rotation_deg, translation_deg }
}

/// Norm below which the gluemap-ref protocol sets a relative translation to the zero vector.
pub const GLUEMAP_REF_ZERO_NORM: f64 = 1e-10;

fn gluemap_ref_unit_baseline(r_j: &Matrix3<f64>, c_i: &Vector3<f64>, c_j: &Vector3<f64>) -> Vector3<f64> {
    let t = r_j * (c_i - c_j);
    let n = t.norm();
    if n < GLUEMAP_REF_ZERO_NORM {
        Vector3::zeros()
    } else {
        t / n
    }
}

/// The gluemap-ref protocol's error of the ordered pair `(i, j)` (`i = j` included), as the
/// official GLUEMAP `benchmark/evaluate.py` computes it (design notes, reference-notes.md §24.1):
///
/// * `R_rel = R_j R_iᵀ`, `t_rel = R_j (c_i − c_j)` normalised, or the zero vector if its norm
///   is below 1e-10 (so a self pair and any zero baseline give `0`);
/// * rotation: `acos(1 − ‖R_rel^est − R_rel^gt‖_F² / 4)` (the geodesic angle);
/// * translation: `acos(1 − ‖t̂^est − t̂^gt‖² / 2)` (the angle between the unit vectors; 60° when
///   exactly one of them is the zero vector, 0° when both are).
///
/// The `acos` arguments are clipped to `[−1, 1]`: they can leave it only by rounding, near 180°,
/// where an unclipped `acos` gives NaN, which no threshold accepts either, so the AUC is the same.
pub fn gluemap_ref_pair_error(gt_i: &Rigid3, gt_j: &Rigid3, est_i: &Rigid3, est_j: &Rigid3) -> PairError {
    let rel = |i: &Rigid3, j: &Rigid3| {
        let r_i = i.rotation_matrix();
        let r_j = j.rotation_matrix();
        (r_j * r_i.transpose(), gluemap_ref_unit_baseline(&r_j, &i.center(), &j.center()))
    };
    let (r_gt, t_gt) = rel(gt_i, gt_j);
    let (r_est, t_est) = rel(est_i, est_j);
    let rot_arg = 1.0 - (r_est - r_gt).norm_squared() / 4.0;
    let tr_arg = 1.0 - (t_est - t_gt).norm_squared() / 2.0;
    PairError {
        rotation_deg: rot_arg.clamp(-1.0, 1.0).acos().to_degrees(),
        translation_deg: tr_arg.clamp(-1.0, 1.0).acos().to_degrees(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(rx: f64, ry: f64, rz: f64, t: [f64; 3]) -> Rigid3 {
        Rigid3::new(UnitQuaternion::from_euler_angles(rx, ry, rz), Vector3::new(t[0], t[1], t[2]))
    }

    /// A camera with rotation `r` placed at centre `c`.
    fn at(r: UnitQuaternion<f64>, c: Vector3<f64>) -> Rigid3 {
        Rigid3::new(r, -(r * c))
    }

    #[test]
    fn relative_pose_maps_camera_a_into_camera_b() {
        let a = pose(0.1, -0.3, 0.7, [1.0, 2.0, 3.0]);
        let b = pose(-0.4, 0.2, 0.1, [-2.0, 0.5, 1.0]);
        let rel = relative_pose(&a, &b);
        let x = Vector3::new(0.3, -0.2, 4.0);
        let via = rel.transform_point(&a.transform_point(&x));
        assert!((via - b.transform_point(&x)).norm() < 1e-12);
        // Its translation is R_b (c_a − c_b).
        let expect = b.rotation * (a.center() - b.center());
        assert!((rel.translation - expect).norm() < 1e-12);
    }

    #[test]
    fn identical_poses_give_zero_error() {
        let a = pose(0.1, -0.3, 0.7, [1.0, 2.0, 3.0]);
        let b = pose(-0.4, 0.2, 0.1, [-2.0, 0.5, 1.0]);
        let e = colmap_pair_error(&a, &b, &a, &b);
        assert!(e.rotation_deg < 1e-9 && e.translation_deg < 1e-9, "{e:?}");
        let e = gluemap_ref_pair_error(&a, &b, &a, &b);
        assert!(e.rotation_deg < 1e-6 && e.translation_deg < 1e-6, "{e:?}");
        // VGGT's eps clamps floor both errors at a few 1e-6 degrees.
        let e = vggt_pair_error(&a, &b, &a, &b);
        assert!(e.rotation_deg < 1e-5 && e.translation_deg < 1e-5, "{e:?}");
        assert!(e.rotation_deg > 0.0, "the 1e-15 clamp must be reproduced: {e:?}");
    }

    #[test]
    fn errors_are_invariant_to_a_similarity_of_the_estimate() {
        let a = pose(0.1, -0.3, 0.7, [1.0, 2.0, 3.0]);
        let b = pose(-0.4, 0.2, 0.1, [-2.0, 0.5, 1.0]);
        let s = crate::scene::Sim3 {
            scale: 3.7,
            rotation: UnitQuaternion::from_euler_angles(1.0, -0.5, 2.0),
            translation: Vector3::new(10.0, -4.0, 2.0),
        };
        let (ea, eb) = (s.transform_cam_from_world(&a), s.transform_cam_from_world(&b));
        assert!(colmap_pair_error(&a, &b, &ea, &eb).max() < 1e-9);
        assert!(gluemap_ref_pair_error(&a, &b, &ea, &eb).max() < 1e-5);
        assert!(vggt_pair_error(&a, &b, &ea, &eb).max() < 1e-5);
    }

    #[test]
    fn rotation_error_matches_the_applied_perturbation() {
        let a = pose(0.1, -0.3, 0.7, [1.0, 2.0, 3.0]);
        let b = pose(-0.4, 0.2, 0.1, [-2.0, 0.5, 1.0]);
        // Rotate camera b about its own optical centre by 5°: the relative rotation changes by 5°.
        let d = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 5f64.to_radians());
        let b2 = at(d * b.rotation, b.center());
        for e in [
            colmap_pair_error(&a, &b, &a, &b2),
            vggt_pair_error(&a, &b, &a, &b2),
            gluemap_ref_pair_error(&a, &b, &a, &b2),
        ] {
            assert!((e.rotation_deg - 5.0).abs() < 1e-6, "{e:?}");
        }
    }

    #[test]
    fn antipodal_translation_is_180_for_colmap_and_0_for_vggt() {
        let r = UnitQuaternion::from_euler_angles(0.2, 0.3, -0.1);
        let c1 = Vector3::new(0.0, 0.0, 0.0);
        let c2 = Vector3::new(1.0, 0.5, -0.2);
        let gt_i = at(r, c1);
        let gt_j = at(r, c2);
        // The estimate swaps the baseline direction: camera j on the other side of camera i.
        let est_j = at(r, c1 - (c2 - c1));
        let e = colmap_pair_error(&gt_i, &gt_j, &gt_i, &est_j);
        assert!(e.rotation_deg < 1e-9);
        assert!((e.translation_deg - 180.0).abs() < 1e-9, "{e:?}");
        let e = vggt_pair_error(&gt_i, &gt_j, &gt_i, &est_j);
        assert!(e.translation_deg < 1e-5, "{e:?}");
        // gluemap-ref: `acos(1 − ‖Δt‖²/2)` is ill-conditioned at −1, hence the looser tolerance.
        let e = gluemap_ref_pair_error(&gt_i, &gt_j, &gt_i, &est_j);
        assert!((e.translation_deg - 180.0).abs() < 1e-5, "{e:?}");
        // A 90° turn of the baseline is 90° in every protocol.
        let est_j = at(r, c1 + Vector3::new(0.5, -1.0, 0.0));
        for e in [
            colmap_pair_error(&gt_i, &gt_j, &gt_i, &est_j),
            vggt_pair_error(&gt_i, &gt_j, &gt_i, &est_j),
            gluemap_ref_pair_error(&gt_i, &gt_j, &gt_i, &est_j),
        ] {
            assert!((e.translation_deg - 90.0).abs() < 1e-6, "{e:?}");
        }
    }

    #[test]
    fn zero_baselines_are_handled_per_protocol() {
        // Centres at the origin make the zero baselines exactly zero (VGGT's `‖t‖ + 1e-15`
        // normalisation would turn rounding noise of a "zero" baseline into a direction).
        let c = Vector3::zeros();
        let ri = UnitQuaternion::from_euler_angles(0.2, 0.3, -0.1);
        let rj = UnitQuaternion::from_euler_angles(0.2, 0.3, 0.4);
        let gt_i = at(ri, c);
        let gt_j = at(rj, c); // same centre: a pure rotation
        let far_j = at(rj, c + Vector3::new(1.0, 0.0, 0.0));
        // colmap: GT zero baseline → rotation only.
        let e = colmap_pair_error(&gt_i, &gt_j, &gt_i, &far_j);
        assert_eq!(e.translation_deg, 0.0);
        assert!(e.rotation_deg < 1e-9);
        // colmap: only the estimate has a zero baseline → 180°.
        let e = colmap_pair_error(&gt_i, &far_j, &gt_i, &gt_j);
        assert_eq!(e.translation_deg, 180.0);
        // vggt: any zero baseline gives 90°.
        assert!((vggt_pair_error(&gt_i, &gt_j, &gt_i, &gt_j).translation_deg - 90.0).abs() < 1e-9);
        assert!((vggt_pair_error(&gt_i, &far_j, &gt_i, &gt_j).translation_deg - 90.0).abs() < 1e-9);
        // gluemap-ref: both zero → 0°, exactly one zero → 60°.
        assert_eq!(gluemap_ref_pair_error(&gt_i, &gt_j, &gt_i, &gt_j).translation_deg, 0.0);
        assert!((gluemap_ref_pair_error(&gt_i, &far_j, &gt_i, &gt_j).translation_deg - 60.0).abs() < 1e-9);
        // gluemap-ref self pair: exactly 0.
        let e = gluemap_ref_pair_error(&gt_i, &gt_i, &far_j, &far_j);
        assert_eq!((e.rotation_deg, e.translation_deg), (0.0, 0.0));
    }

    #[test]
    fn colmap_translation_error_depends_on_the_baseline_direction_only() {
        let gt_i = at(UnitQuaternion::identity(), Vector3::zeros());
        let gt_j = at(UnitQuaternion::identity(), Vector3::new(1.0, 0.0, 0.0));
        // Estimated baseline tilted by 30° in the x–y plane and 5x longer.
        let a = 30f64.to_radians();
        let est_j = at(UnitQuaternion::identity(), Vector3::new(a.cos(), a.sin(), 0.0) * 5.0);
        let e = colmap_pair_error(&gt_i, &gt_j, &gt_i, &est_j);
        assert!((e.translation_deg - 30.0).abs() < 1e-9, "{e:?}");
        assert!((e.max() - 30.0).abs() < 1e-9);
    }
}
