//! Triangulation of a 3D point from two or more views, and the checks that decide whether a
//! triangulated point is usable (Hartley & Zisserman 2nd ed., §12.2; COLMAP's `TriangulatePoint`,
//! `TriangulateMultiViewPoint`, `CalculateTriangulationAngle` and `HasPointPositiveDepth`).

use nalgebra::{Matrix3x4, Matrix4, Vector2, Vector3, Vector4};

use crate::scene::{Camera, Rigid3};

/// Two-view linear (DLT) triangulation from normalized image coordinates: the null vector of
/// the 4×4 system `x_k P_k³ − P_k¹ = 0`, `y_k P_k³ − P_k² = 0` (`k = 1, 2`; `P_k` = the 3×4
/// `cam_from_world` matrix). `None` if the point is at infinity or the system degenerate.
pub fn triangulate_two_view(
    cam1_from_world: &Matrix3x4<f64>,
    cam2_from_world: &Matrix3x4<f64>,
    x1: &Vector2<f64>,
    x2: &Vector2<f64>,
) -> Option<Vector3<f64>> {
    let mut a = Matrix4::zeros();
    for (row, (p, x)) in [(cam1_from_world, x1), (cam2_from_world, x2)].iter().enumerate() {
        a.set_row(2 * row, &(p.row(2) * x[0] - p.row(0)));
        a.set_row(2 * row + 1, &(p.row(2) * x[1] - p.row(1)));
    }
    smallest_null_vector_to_point(&(a.transpose() * a))
}

/// Midpoint triangulation for a relative pose `cam2_from_cam1 = (R, t)` and normalized
/// coordinates: the depths `(d₁, d₂)` minimizing `‖d₁ R x̃₁ + t − d₂ x̃₂‖²` (a 2×2 normal system),
/// and the midpoint of the two closest ray points, in camera 1. Cheaper than the DLT, used for
/// the cheirality test of the four essential-matrix decompositions.
pub fn triangulate_midpoint(
    r: &nalgebra::Matrix3<f64>,
    t: &Vector3<f64>,
    x1: &Vector2<f64>,
    x2: &Vector2<f64>,
) -> Option<Vector3<f64>> {
    let a = r * Vector3::new(x1[0], x1[1], 1.0);
    let b = Vector3::new(x2[0], x2[1], 1.0);
    // [a  −b] (d₁, d₂)ᵀ = −t
    let (aa, ab, bb) = (a.dot(&a), a.dot(&b), b.dot(&b));
    let (at, bt) = (a.dot(t), b.dot(t));
    let det = aa * bb - ab * ab;
    if det.abs() <= 1e-14 * aa * bb {
        return None;
    }
    let d1 = (-at * bb + ab * bt) / det;
    let d2 = (aa * bt - ab * at) / det;
    // Closest points in camera-2 coordinates, mapped back to camera 1.
    let p2 = (a * d1 + t + b * d2) * 0.5;
    let x = r.transpose() * (p2 - t);
    x.iter().all(|c| c.is_finite()).then_some(x)
}

/// Multi-view triangulation (COLMAP's `TriangulateMultiViewPoint`): minimizes
/// `Σ_k ‖(I − x̂_k x̂_kᵀ) P_k X‖²` over homogeneous `X`, with `x̂_k` the unit bearing of observation
/// `k`, i.e. the smallest eigenvector of `A = Σ_k P_kᵀ (I − x̂_k x̂_kᵀ) P_k`.
pub fn triangulate_multi_view(cams_from_world: &[Matrix3x4<f64>], points: &[Vector2<f64>]) -> Option<Vector3<f64>> {
    if cams_from_world.len() < 2 || cams_from_world.len() != points.len() {
        return None;
    }
    let mut a = Matrix4::zeros();
    for (p, x) in cams_from_world.iter().zip(points) {
        let b = Vector3::new(x[0], x[1], 1.0).normalize();
        let proj = nalgebra::Matrix3::identity() - b * b.transpose();
        let m = proj * p;
        a += m.transpose() * m;
    }
    smallest_null_vector_to_point(&a)
}

fn smallest_null_vector_to_point(ata: &Matrix4<f64>) -> Option<Vector3<f64>> {
    // The eigen iteration is uncapped: reject non-finite input (e.g. a NaN observation).
    if !ata.iter().all(|v| v.is_finite()) {
        return None;
    }
    let eig = ata.symmetric_eigen();
    let i = eig.eigenvalues.imin();
    let v: Vector4<f64> = eig.eigenvectors.column(i).into_owned();
    if v[3].abs() <= 1e-12 * v.norm() {
        return None;
    }
    let x = Vector3::new(v[0] / v[3], v[1] / v[3], v[2] / v[3]);
    x.iter().all(|c| c.is_finite()).then_some(x)
}

/// The angle (radians) at `point` between the rays to the two projection centres
/// (COLMAP's `CalculateTriangulationAngle`).
pub fn triangulation_angle(center1: &Vector3<f64>, center2: &Vector3<f64>, point: &Vector3<f64>) -> f64 {
    let a = center1 - point;
    let b = center2 - point;
    let n = a.norm() * b.norm();
    if n == 0.0 {
        return 0.0;
    }
    (a.dot(&b) / n).clamp(-1.0, 1.0).acos()
}

/// Acceptance thresholds for a triangulated point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TriangulationChecks {
    /// Largest reprojection error (pixels) allowed in any view.
    pub max_reproj_error_px: f64,
    /// Smallest triangulation angle (degrees) required between at least one pair of views.
    pub min_tri_angle_deg: f64,
}

impl Default for TriangulationChecks {
    /// COLMAP's `IncrementalTriangulator::Options` defaults: 4 px, 1.5°.
    fn default() -> Self {
        Self { max_reproj_error_px: 4.0, min_tri_angle_deg: 1.5 }
    }
}

/// Which check a triangulated point failed (the first one, in this order).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum TriangulationFailure {
    #[error("fewer than two views or the linear system is degenerate")]
    Degenerate,
    #[error("point is behind (or on the plane of) view {view}")]
    NegativeDepth { view: usize },
    #[error("reprojection error {error_px:.3} px in view {view} exceeds the threshold")]
    ReprojectionError { view: usize, error_px: f64 },
    #[error("largest triangulation angle {max_angle_deg:.3}° is below the threshold")]
    SmallAngle { max_angle_deg: f64 },
}

/// One observation of a point: the pose and camera of the image and the pixel it was seen at.
#[derive(Debug, Clone, Copy)]
pub struct Observation<'a> {
    pub cam_from_world: &'a Rigid3,
    pub camera: &'a Camera,
    pub xy: Vector2<f64>,
}

/// Checks positive depth in every view, the reprojection error in every view and the largest
/// pairwise triangulation angle, reporting the first failure.
pub fn check_point(
    point: &Vector3<f64>,
    observations: &[Observation<'_>],
    checks: &TriangulationChecks,
) -> Result<(), TriangulationFailure> {
    if observations.len() < 2 || !point.iter().all(|c| c.is_finite()) {
        return Err(TriangulationFailure::Degenerate);
    }
    for (view, o) in observations.iter().enumerate() {
        let p_cam = o.cam_from_world.transform_point(point);
        if p_cam[2] <= f64::EPSILON {
            return Err(TriangulationFailure::NegativeDepth { view });
        }
    }
    let max_sq = checks.max_reproj_error_px * checks.max_reproj_error_px;
    for (view, o) in observations.iter().enumerate() {
        let err = match o.camera.img_from_world(o.cam_from_world, point) {
            Some(px) => (px - o.xy).norm_squared(),
            None => f64::INFINITY,
        };
        if err > max_sq {
            return Err(TriangulationFailure::ReprojectionError { view, error_px: err.sqrt() });
        }
    }
    let mut max_angle = 0.0f64;
    for i in 0..observations.len() {
        for j in i + 1..observations.len() {
            let a = triangulation_angle(
                &observations[i].cam_from_world.center(),
                &observations[j].cam_from_world.center(),
                point,
            );
            max_angle = max_angle.max(a);
        }
    }
    let max_angle_deg = max_angle.to_degrees();
    if max_angle_deg < checks.min_tri_angle_deg {
        return Err(TriangulationFailure::SmallAngle { max_angle_deg });
    }
    Ok(())
}

/// Triangulates from all observations (through each camera's `cam_from_img`) and checks the result.
pub fn triangulate_and_check(
    observations: &[Observation<'_>],
    checks: &TriangulationChecks,
) -> Result<Vector3<f64>, TriangulationFailure> {
    let mut poses = Vec::with_capacity(observations.len());
    let mut pts = Vec::with_capacity(observations.len());
    for o in observations {
        poses.push(o.cam_from_world.matrix3x4());
        pts.push(o.camera.cam_from_img(&o.xy).map_err(|_| TriangulationFailure::Degenerate)?);
    }
    let x = triangulate_multi_view(&poses, &pts).ok_or(TriangulationFailure::Degenerate)?;
    check_point(&x, observations, checks)?;
    Ok(x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::CameraModelId;
    use nalgebra::{UnitQuaternion, Vector3};

    fn setup() -> (Camera, Vec<Rigid3>, Vector3<f64>) {
        let cam = Camera::new(1, CameraModelId::Pinhole, 500.0, 640, 480);
        let poses = vec![
            Rigid3::identity(),
            Rigid3::new(UnitQuaternion::from_euler_angles(0.0, -0.1, 0.0), Vector3::new(-1.0, 0.0, 0.0)),
            Rigid3::new(UnitQuaternion::from_euler_angles(0.05, 0.1, 0.0), Vector3::new(1.0, 0.2, 0.1)),
        ];
        (cam, poses, Vector3::new(0.3, -0.2, 6.0))
    }

    #[test]
    fn two_and_multi_view_recover_exact_point() {
        let (cam, poses, x) = setup();
        let obs: Vec<Vector2<f64>> = poses.iter().map(|p| cam.img_from_world(p, &x).unwrap()).collect();
        let norm: Vec<Vector2<f64>> = obs.iter().map(|o| cam.cam_from_img(o).unwrap()).collect();
        let mats: Vec<_> = poses.iter().map(|p| p.matrix3x4()).collect();
        let x2 = triangulate_two_view(&mats[0], &mats[1], &norm[0], &norm[1]).unwrap();
        assert!((x2 - x).norm() < 1e-9);
        let xm = triangulate_multi_view(&mats, &norm).unwrap();
        assert!((xm - x).norm() < 1e-9);
        let views: Vec<Observation> =
            poses.iter().zip(&obs).map(|(p, o)| Observation { cam_from_world: p, camera: &cam, xy: *o }).collect();
        assert_eq!(
            triangulate_and_check(&views, &TriangulationChecks::default()).map(|p| (p - x).norm() < 1e-9),
            Ok(true)
        );
    }

    #[test]
    fn non_finite_observations_do_not_triangulate() {
        let (_, poses, _) = setup();
        let mats: Vec<_> = poses.iter().map(|p| p.matrix3x4()).collect();
        let pts = vec![Vector2::new(f64::NAN, 0.0), Vector2::new(0.1, 0.0), Vector2::new(0.2, 0.0)];
        assert_eq!(triangulate_multi_view(&mats, &pts), None);
        assert_eq!(triangulate_two_view(&mats[0], &mats[1], &pts[0], &pts[1]), None);
    }

    #[test]
    fn checks_report_the_failed_test() {
        let (cam, poses, x) = setup();
        let mut views: Vec<Observation> = poses
            .iter()
            .map(|p| Observation { cam_from_world: p, camera: &cam, xy: cam.img_from_world(p, &x).unwrap() })
            .collect();
        let checks = TriangulationChecks::default();
        assert_eq!(check_point(&x, &views, &checks), Ok(()));
        // Behind camera 0.
        assert_eq!(
            check_point(&Vector3::new(0.0, 0.0, -5.0), &views, &checks),
            Err(TriangulationFailure::NegativeDepth { view: 0 })
        );
        // A 10 px error in view 2.
        views[2].xy += Vector2::new(10.0, 0.0);
        assert!(matches!(
            check_point(&x, &views, &checks),
            Err(TriangulationFailure::ReprojectionError { view: 2, error_px }) if (error_px - 10.0).abs() < 1e-6
        ));
        // A far point: tiny angle.
        let far = Vector3::new(0.0, 0.0, 1e4);
        let far_views: Vec<Observation> = poses
            .iter()
            .map(|p| Observation { cam_from_world: p, camera: &cam, xy: cam.img_from_world(p, &far).unwrap() })
            .collect();
        assert!(matches!(check_point(&far, &far_views, &checks), Err(TriangulationFailure::SmallAngle { .. })));
        assert_eq!(check_point(&x, &views[..1], &checks), Err(TriangulationFailure::Degenerate));
    }
}
