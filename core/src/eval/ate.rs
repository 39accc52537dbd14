//! Absolute trajectory error after a similarity alignment.
//!
//! The estimated camera centres `c_i^est = −R_iᵀ t_i` are aligned to the ground-truth centres
//! with [`umeyama`] (`gt_from_est`, a [`Sim3`]); the position error of image `i` is
//! `‖c_i^gt − (s R c_i^est + t)‖` in ground-truth units, and its rotation error is the geodesic
//! angle between `R_i^gt` and the aligned estimate `R_i^est Rᵀ` (the rotation of
//! `gt_from_est` applied to the camera, [`Sim3::transform_cam_from_world`]).

use super::pose_error::rotation_angle_deg;
use super::stats::{mean, median, rmse};
use super::umeyama::{umeyama, UmeyamaError};
use crate::scene::{Rigid3, Sim3};

#[derive(Debug, Clone, PartialEq)]
pub struct AteReport {
    /// Images registered in both models (the points of the alignment).
    pub n_images: usize,
    /// The alignment: `c_gt ≈ gt_from_est · c_est`.
    pub gt_from_est: Sim3,
    /// Position error statistics (ground-truth units).
    pub position_rmse: f64,
    pub position_mean: f64,
    pub position_median: f64,
    /// Rotation error statistics after alignment (degrees).
    pub rotation_rmse_deg: f64,
    pub rotation_mean_deg: f64,
    pub rotation_median_deg: f64,
}

/// ATE over `(gt cam_from_world, est cam_from_world)` pairs of the same images.
pub fn compute_ate(poses: &[(Rigid3, Rigid3)]) -> Result<AteReport, UmeyamaError> {
    let gt_centres: Vec<_> = poses.iter().map(|(g, _)| g.center()).collect();
    let est_centres: Vec<_> = poses.iter().map(|(_, e)| e.center()).collect();
    let gt_from_est = umeyama(&est_centres, &gt_centres)?;
    let pos: Vec<f64> =
        gt_centres.iter().zip(&est_centres).map(|(g, e)| (g - gt_from_est.transform_point(e)).norm()).collect();
    let rot: Vec<f64> = poses
        .iter()
        .map(|(g, e)| rotation_angle_deg(&g.rotation, &gt_from_est.transform_cam_from_world(e).rotation))
        .collect();
    // `umeyama` guarantees at least 3 points, so the statistics exist.
    let stat = |f: fn(&[f64]) -> Option<f64>, v: &[f64]| f(v).unwrap_or(f64::NAN);
    Ok(AteReport {
        n_images: poses.len(),
        gt_from_est,
        position_rmse: stat(rmse, &pos),
        position_mean: stat(mean, &pos),
        position_median: stat(median, &pos),
        rotation_rmse_deg: stat(rmse, &rot),
        rotation_mean_deg: stat(mean, &rot),
        rotation_median_deg: stat(median, &rot),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    fn cameras() -> Vec<Rigid3> {
        (0..8)
            .map(|k| {
                let a = k as f64 * 0.7;
                let r = UnitQuaternion::from_euler_angles(0.1 * a, a, -0.05 * a);
                let c = Vector3::new(3.0 * a.cos(), 0.3 * k as f64, 3.0 * a.sin());
                Rigid3::new(r, -(r * c))
            })
            .collect()
    }

    #[test]
    fn similarity_of_the_gt_has_zero_ate() {
        let s = Sim3 {
            scale: 0.2,
            rotation: UnitQuaternion::from_euler_angles(0.4, 1.1, -0.3),
            translation: Vector3::new(5.0, 1.0, -2.0),
        };
        let poses: Vec<_> = cameras().into_iter().map(|g| (g, s.transform_cam_from_world(&g))).collect();
        let ate = compute_ate(&poses).unwrap();
        assert_eq!(ate.n_images, 8);
        assert!(ate.position_rmse < 1e-12 && ate.rotation_rmse_deg < 1e-9, "{ate:?}");
        assert!((ate.gt_from_est.scale - 5.0).abs() < 1e-12);
    }

    #[test]
    fn one_displaced_camera_shows_up() {
        let mut poses: Vec<_> = cameras().into_iter().map(|g| (g, g)).collect();
        // Move camera 3 by 0.8 along its own x axis (centre moves, rotation stays).
        let e = &mut poses[3].1;
        let c = e.center() + Vector3::new(0.8, 0.0, 0.0);
        e.translation = -(e.rotation * c);
        let ate = compute_ate(&poses).unwrap();
        assert!(ate.position_rmse > 0.1 && ate.position_rmse < 0.8, "{ate:?}");
        assert!(ate.position_median < ate.position_mean);
        // Rotation error comes only from the small re-alignment rotation.
        assert!(ate.rotation_median_deg < 5.0);
    }

    #[test]
    fn too_few_images_is_an_error() {
        let poses: Vec<_> = cameras().into_iter().take(2).map(|g| (g, g)).collect();
        assert_eq!(compute_ate(&poses), Err(UmeyamaError::TooFewPoints(2)));
    }
}
