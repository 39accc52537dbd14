//! Structure-only refinement: 3D points re-estimated with every pose and camera held fixed.
//!
//! A bundle adjustment that leaves short tracks out (GLOMAP's `min_num_view_per_track = 3`,
//! [`crate::optim::BundleAdjustmentOptions::min_track_length`]) moves the cameras under
//! points it did not adjust; this puts those points back at their optimum for the new
//! cameras, so the model stays consistent (every point at the robust least-squares position
//! of its observations) without letting them pull on the poses.
//!
//! Per point, with `p_j = R_j X + t_j` the point in camera `j` and `r_j = π_j(p_j) − x_j`:
//! minimise `Σ_j ρ(‖r_j‖²)` over `X` by Levenberg–Marquardt on the IRLS normal equations
//! `(Σ_j w_j J_jᵀ J_j + λ D) δ = −Σ_j w_j J_jᵀ r_j`, `J_j = ∂π/∂p · R_j`, `w_j = ρ'(‖r_j‖²)`,
//! `D = diag` of the left-hand side (Ceres' Jacobi scaling). A step is taken only if it lowers
//! the robust cost; an observation behind its camera contributes nothing (COLMAP's convention,
//! as in [`crate::optim::reprojection`]). Points are independent, so they run in parallel.

use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

use super::bundle_adjustment::{bundle_adjust_with_virtual, BaError, BaSummary, BundleAdjustmentOptions, VirtualTrack};
use super::loss::BuiltinLoss;
use crate::scene::{Point3DId, Reconstruction};

/// Levenberg–Marquardt iterations per point.
const MAX_ITERATIONS: usize = 20;

/// One observation of a point, resolved to its camera.
struct View<'a> {
    rotation: Matrix3<f64>,
    translation: Vector3<f64>,
    camera: &'a crate::scene::Camera,
    observed: nalgebra::Vector2<f64>,
}

/// Robust cost `Σ ρ(‖r‖²)` of `x` over `views` (observations behind their camera skipped).
fn cost(views: &[View], loss: &BuiltinLoss, x: &Vector3<f64>) -> f64 {
    views
        .iter()
        .filter_map(|v| {
            v.camera.img_from_cam(&(v.rotation * x + v.translation)).map(|xy| (xy - v.observed).norm_squared())
        })
        .map(|s| loss.rho(s)[0])
        .sum()
}

/// The refined position of one point, or `None` when it cannot be improved (fewer than two
/// observations in front of their cameras, a singular system).
fn refine_point(views: &[View], loss: &BuiltinLoss, start: Vector3<f64>) -> Option<Vector3<f64>> {
    let mut x = start;
    let mut current = cost(views, loss, &x);
    let mut lambda = 1e-4;
    for _ in 0..MAX_ITERATIONS {
        let mut h = Matrix3::<f64>::zeros();
        let mut g = Vector3::<f64>::zeros();
        let mut used = 0;
        for v in views {
            let p = v.rotation * x + v.translation;
            let Some((xy, d_point, _)) = v.camera.img_from_cam_with_jacobians(&p) else { continue };
            let r = xy - v.observed;
            let w = loss.rho(r.norm_squared())[1];
            let j = d_point * v.rotation;
            h += w * j.transpose() * j;
            g += w * j.transpose() * r;
            used += 1;
        }
        if used < 2 {
            return None;
        }
        let mut improved = false;
        while lambda < 1e8 {
            let mut a = h;
            for k in 0..3 {
                a[(k, k)] += lambda * h[(k, k)].max(1e-12);
            }
            let Some(step) = a.cholesky().map(|c| c.solve(&(-g))) else {
                lambda *= 10.0;
                continue;
            };
            let candidate = x + step;
            let c = cost(views, loss, &candidate);
            if c < current {
                let converged = step.norm() <= 1e-10 * (x.norm() + 1e-10) || current - c <= 1e-12 * current;
                x = candidate;
                current = c;
                lambda = (lambda / 10.0).max(1e-12);
                improved = !converged;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    Some(x)
}

/// Re-estimates the points `ids` of `rec` with every pose and camera fixed (see the module
/// documentation). Returns how many points moved. Points that cannot be improved keep their
/// position (the reprojection filter judges them as before).
pub fn refine_points_at_fixed_cameras(rec: &mut Reconstruction, ids: &[Point3DId], loss: &BuiltinLoss) -> usize {
    let rec_ref = &*rec;
    let updates: Vec<(Point3DId, Vector3<f64>)> = ids
        .par_iter()
        .filter_map(|&pid| {
            let p3 = rec_ref.points3d.get(&pid)?;
            let views: Vec<View> = p3
                .track
                .iter()
                .filter_map(|t| {
                    let image = rec_ref.images.get(&t.image_id)?;
                    let pose = rec_ref.cam_from_world(t.image_id)?;
                    Some(View {
                        rotation: pose.rotation_matrix(),
                        translation: pose.translation,
                        camera: rec_ref.cameras.get(&image.camera_id)?,
                        observed: image.points2d.get(t.point2d_idx as usize)?.xy,
                    })
                })
                .collect();
            let x = refine_point(&views, loss, p3.xyz)?;
            (x != p3.xyz && x.iter().all(|v| v.is_finite())).then_some((pid, x))
        })
        .collect();
    let moved = updates.len();
    for (pid, x) in updates {
        if let Some(p) = rec.points3d.get_mut(&pid) {
            p.xyz = x;
        }
    }
    moved
}

/// [`refine_points_at_fixed_cameras`] on every point whose track is shorter than
/// `min_track_length` (the points a bundle adjustment with that option left out); 0 does
/// nothing. Returns how many points moved.
pub fn refine_short_track_points(rec: &mut Reconstruction, min_track_length: usize, loss: &BuiltinLoss) -> usize {
    if min_track_length == 0 {
        return 0;
    }
    let ids: Vec<Point3DId> =
        rec.points3d.iter().filter(|(_, p)| p.track.len() < min_track_length).map(|(&id, _)| id).collect();
    refine_points_at_fixed_cameras(rec, &ids, loss)
}

/// [`super::bundle_adjustment::bundle_adjust_with_virtual`], then the points it left out (tracks shorter than
/// `options.min_track_length`) re-estimated at the adjusted cameras with the same loss: the one
/// way every caller runs a bundle adjustment that skips short tracks.
///
/// When no point has a track of `min_track_length` views (a sparse view graph, or global poses
/// that only pairs agree with, e.g. at a focal length far from the truth, so that no track of 3
/// views triangulates yet), the adjustment runs on every point instead: two-view tracks are the
/// only evidence such a model has, and adjusting on them (the focal length included) is what lets
/// the next rounds triangulate the longer tracks. GLOMAP leaves such a model unadjusted.
pub fn bundle_adjust_and_place_short_tracks(
    rec: &mut Reconstruction,
    virtual_tracks: &mut [VirtualTrack],
    options: &BundleAdjustmentOptions,
) -> Result<BaSummary, BaError> {
    match bundle_adjust_with_virtual(rec, virtual_tracks, options) {
        Err(BaError::NoObservations) if options.min_track_length > 2 => {
            let every_point = BundleAdjustmentOptions { min_track_length: 0, ..options.clone() };
            bundle_adjust_with_virtual(rec, virtual_tracks, &every_point)
        }
        result => {
            let summary = result?;
            refine_short_track_points(rec, options.min_track_length, &options.loss);
            Ok(summary)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optim::loss::LossKind;
    use crate::scene::{Camera, CameraModelId, Image, Point2D, Point3D, Rigid3, TrackElement};
    use nalgebra::{UnitQuaternion, Vector2};

    /// Two cameras 1 m apart looking down +z at a point 5 m away, observed exactly; the point is
    /// then displaced and must come back.
    fn two_view_scene(observed_noise: f64) -> (Reconstruction, Vector3<f64>) {
        let mut rec = Reconstruction::new();
        rec.cameras.insert(1, Camera::new(1, CameraModelId::SimplePinhole, 800.0, 640, 480));
        let truth = Vector3::new(0.3, -0.2, 5.0);
        let poses = [
            Rigid3::new(UnitQuaternion::identity(), Vector3::zeros()),
            Rigid3::new(UnitQuaternion::from_euler_angles(0.0, -0.1, 0.0), Vector3::new(-1.0, 0.0, 0.0)),
        ];
        let mut track = Vec::new();
        for (k, pose) in poses.iter().enumerate() {
            let id = k as u32 + 1;
            let xy = rec.cameras[&1].img_from_world(pose, &truth).unwrap()
                + Vector2::new(observed_noise * (k as f64 * 2.0 - 1.0), 0.0);
            let points2d = vec![Point2D { xy, point3d_id: Some(1) }];
            let image = Image { image_id: id, name: format!("{id}.png"), camera_id: 1, frame_id: 0, points2d };
            rec.add_image_with_trivial_frame(image, Some(*pose));
            track.push(TrackElement { image_id: id, point2d_idx: 0 });
        }
        rec.points3d
            .insert(1, Point3D { xyz: truth + Vector3::new(0.2, 0.1, -0.4), color: [0; 3], error: -1.0, track });
        rec.check_consistency().unwrap();
        (rec, truth)
    }

    #[test]
    fn a_displaced_point_returns_to_its_exact_position() {
        let (mut rec, truth) = two_view_scene(0.0);
        let loss = BuiltinLoss { kind: LossKind::Huber, scale: 1.0 };
        assert_eq!(refine_points_at_fixed_cameras(&mut rec, &[1], &loss), 1);
        assert!((rec.points3d[&1].xyz - truth).norm() < 1e-6, "{:?}", rec.points3d[&1].xyz);
    }

    #[test]
    fn poses_and_cameras_stay_fixed_and_the_cost_does_not_rise() {
        let (mut rec, _) = two_view_scene(0.7);
        let before = rec.clone();
        let loss = BuiltinLoss { kind: LossKind::Cauchy, scale: 1.0 };
        let views = |r: &Reconstruction| -> f64 {
            let p = &r.points3d[&1];
            p.track
                .iter()
                .map(|t| {
                    let xy = r.cameras[&1].img_from_world(&r.cam_from_world(t.image_id).unwrap(), &p.xyz).unwrap();
                    loss.rho((xy - r.images[&t.image_id].points2d[0].xy).norm_squared())[0]
                })
                .sum()
        };
        let c0 = views(&rec);
        refine_points_at_fixed_cameras(&mut rec, &[1], &loss);
        assert!(views(&rec) < c0);
        assert_eq!(rec.frames, before.frames);
        assert_eq!(rec.cameras, before.cameras);
    }

    #[test]
    fn a_point_with_one_view_in_front_is_left_alone() {
        let (mut rec, _) = two_view_scene(0.0);
        // Put the point behind the second camera's image plane by moving that camera past it.
        let frame = rec.images[&2].frame_id;
        rec.frames.get_mut(&frame).unwrap().rig_from_world =
            Some(Rigid3::new(UnitQuaternion::identity(), Vector3::new(0.0, 0.0, -20.0)));
        let before = rec.points3d[&1].xyz;
        let loss = BuiltinLoss { kind: LossKind::Huber, scale: 1.0 };
        assert_eq!(refine_points_at_fixed_cameras(&mut rec, &[1], &loss), 0);
        assert_eq!(rec.points3d[&1].xyz, before);
        // Unknown ids are ignored.
        assert_eq!(refine_points_at_fixed_cameras(&mut rec, &[99], &loss), 0);
    }

    /// Three cameras on a line looking at a wall of points, every point seen by exactly two
    /// of them (pairs 1–2, 2–3, 1–3), observed exactly; camera 3 displaced.
    fn two_view_tracks_only() -> (Reconstruction, Rigid3) {
        let mut rec = Reconstruction::new();
        rec.cameras.insert(1, Camera::new(1, CameraModelId::SimplePinhole, 800.0, 640, 480));
        let poses = [
            Rigid3::new(UnitQuaternion::identity(), Vector3::zeros()),
            Rigid3::new(UnitQuaternion::from_euler_angles(0.0, -0.05, 0.0), Vector3::new(-0.5, 0.0, 0.0)),
            Rigid3::new(UnitQuaternion::from_euler_angles(0.02, -0.1, 0.0), Vector3::new(-1.0, 0.1, 0.0)),
        ];
        let pairs = [(0usize, 1usize), (1, 2), (0, 2)];
        let mut points2d: Vec<Vec<Point2D>> = vec![Vec::new(); 3];
        let mut next_id = 1;
        for (p, &(a, b)) in pairs.iter().enumerate() {
            for k in 0..30 {
                let xyz =
                    Vector3::new(-1.0 + 0.1 * k as f64, -0.6 + 0.4 * p as f64 + 0.01 * k as f64, 5.0 + 0.05 * k as f64);
                let mut track = Vec::new();
                for v in [a, b] {
                    let xy = rec.cameras[&1].img_from_world(&poses[v], &xyz).unwrap();
                    track.push(TrackElement { image_id: v as u32 + 1, point2d_idx: points2d[v].len() as u32 });
                    points2d[v].push(Point2D { xy, point3d_id: Some(next_id) });
                }
                rec.points3d.insert(next_id, Point3D { xyz, color: [0; 3], error: -1.0, track });
                next_id += 1;
            }
        }
        let truth = poses[2];
        let displaced = Rigid3::new(
            UnitQuaternion::from_euler_angles(0.0, 0.01, 0.0) * truth.rotation,
            truth.translation + Vector3::new(0.02, -0.01, 0.0),
        );
        for (v, pts) in points2d.into_iter().enumerate() {
            let id = v as u32 + 1;
            let image = Image { image_id: id, name: format!("{id}.png"), camera_id: 1, frame_id: 0, points2d: pts };
            rec.add_image_with_trivial_frame(image, Some(if v == 2 { displaced } else { poses[v] }));
        }
        rec.check_consistency().unwrap();
        (rec, truth)
    }

    #[test]
    fn a_model_with_only_two_view_tracks_is_adjusted_on_them() {
        let (mut rec, truth) = two_view_tracks_only();
        let options = BundleAdjustmentOptions {
            min_track_length: 3,
            refine_focal_length: false,
            refine_extra_params: false,
            ..BundleAdjustmentOptions::default()
        };
        // The plain adjustment has nothing to adjust: every track is shorter than 3.
        assert_eq!(
            bundle_adjust_with_virtual(&mut rec.clone(), &mut [], &options).unwrap_err(),
            BaError::NoObservations
        );
        let summary = bundle_adjust_and_place_short_tracks(&mut rec, &mut [], &options).unwrap();
        assert_eq!(summary.num_observations, 180);
        assert!(summary.final_rms_px < 1e-3 * summary.initial_rms_px, "{summary:?}");
        let adjusted = rec.cam_from_world(3).unwrap();
        // Displaced by 0.01 rad; the two-view tracks bring it back.
        let angle = (adjusted.rotation.inverse() * truth.rotation).angle();
        assert!(angle < 1e-3, "rotation still {angle} rad off");
    }
}
