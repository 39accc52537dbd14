//! The relative pose `cam2_from_cam1` from an essential (or fundamental) matrix: the four-fold
//! decomposition `E = U diag(1, 1, 0) Vᵀ → (U W Vᵀ | U Wᵀ Vᵀ, ±u₃)` (Hartley & Zisserman 2nd ed.,
//! result 9.19) and the cheirality test on the inlier correspondences (COLMAP's
//! `DecomposeEssentialMatrix`, `PoseFromEssentialMatrix`, `EssentialFromFundamentalMatrix`).

use nalgebra::{Matrix3, UnitQuaternion, Vector2, Vector3};

use super::triangulation::{triangulate_midpoint, triangulation_angle};
use crate::scene::{Camera, Rigid3};

/// The two rotations and the unit translation (up to sign) of an essential matrix.
pub fn decompose_essential(e: &Matrix3<f64>) -> Option<(Matrix3<f64>, Matrix3<f64>, Vector3<f64>)> {
    if !e.iter().all(|v| v.is_finite()) {
        return None;
    }
    let svd = e.svd(true, true);
    let (mut u, mut vt) = (svd.u?, svd.v_t?);
    // Order by singular value so the third column of U is the null direction.
    let s = svd.singular_values;
    let imin = s.imin();
    if imin != 2 {
        u.swap_columns(imin, 2);
        vt.swap_rows(imin, 2);
    }
    if u.determinant() < 0.0 {
        u = -u;
    }
    if vt.determinant() < 0.0 {
        vt = -vt;
    }
    let w = Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
    let r1 = u * w * vt;
    let r2 = u * w.transpose() * vt;
    let t = u.column(2).normalize();
    Some((r1, r2, t))
}

/// Result of [`pose_from_essential`].
#[derive(Debug, Clone)]
pub struct RelativePose {
    pub cam2_from_cam1: Rigid3,
    /// The points (in camera 1) that passed the cheirality test, in input order.
    pub points3d: Vec<Vector3<f64>>,
    /// Median triangulation angle of those points, in degrees (0 if none).
    pub tri_angle_deg: f64,
}

/// COLMAP's `CheckCheirality`: triangulates every correspondence for `cam2_from_cam1 = (R, t)`
/// (by [`triangulate_midpoint`]) and keeps points with `ε < depth < 1000 ‖t‖` in both views.
fn cheirality_points(
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    x1: &[Vector2<f64>],
    x2: &[Vector2<f64>],
) -> Vec<Vector3<f64>> {
    let max_depth = 1000.0 * t.norm();
    let mut out = Vec::new();
    for (a, b) in x1.iter().zip(x2) {
        let Some(x) = triangulate_midpoint(r, t, a, b) else { continue };
        let d1 = x[2];
        let d2 = (r * x + t)[2];
        if d1 > f64::EPSILON && d1 < max_depth && d2 > f64::EPSILON && d2 < max_depth {
            out.push(x);
        }
    }
    out
}

/// The decomposition of `e` with the most points in front of both cameras (ties keep the first
/// of the order `(R₁, t) (R₂, t) (R₁, −t) (R₂, −t)`). `x1`, `x2` are normalized coordinates of
/// the inliers. `None` if no candidate has a point in front.
pub fn pose_from_essential(e: &Matrix3<f64>, x1: &[Vector2<f64>], x2: &[Vector2<f64>]) -> Option<RelativePose> {
    let (r1, r2, t) = decompose_essential(e)?;
    type Candidate = (Matrix3<f64>, Vector3<f64>, Vec<Vector3<f64>>);
    let mut best: Option<Candidate> = None;
    for (r, t) in [(r1, t), (r2, t), (r1, -t), (r2, -t)] {
        let pts = cheirality_points(&r, &t, x1, x2);
        if best.as_ref().is_none_or(|b| pts.len() > b.2.len()) {
            best = Some((r, t, pts));
        }
    }
    let (r, t, points3d) = best?;
    if points3d.is_empty() {
        return None;
    }
    let rot = UnitQuaternion::from_matrix(&r);
    let cam2_from_cam1 = Rigid3::new(rot, t);
    let c2 = cam2_from_cam1.center();
    let mut angles: Vec<f64> = points3d.iter().map(|x| triangulation_angle(&Vector3::zeros(), &c2, x)).collect();
    let tri_angle_deg = median(&mut angles).to_degrees();
    Some(RelativePose { cam2_from_cam1, points3d, tri_angle_deg })
}

/// COLMAP's `Median` (mean of the two middle values for an even count; 0 for none).
pub fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// The pinhole calibration matrix `K` of a camera (focal lengths and principal point; distortion
/// is ignored, as in COLMAP's `Camera::CalibrationMatrix`).
pub fn calibration_matrix(camera: &Camera) -> Matrix3<f64> {
    let f = camera.model.focal_length_idxs();
    let (fx, fy) = if f.len() == 1 {
        (camera.params[f[0]], camera.params[f[0]])
    } else {
        (camera.params[f[0]], camera.params[f[1]])
    };
    let [cx, cy] = camera.principal_point();
    Matrix3::new(fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0)
}

/// `E = K₂ᵀ F K₁` (COLMAP's `EssentialFromFundamentalMatrix`).
pub fn essential_from_fundamental(f: &Matrix3<f64>, k1: &Matrix3<f64>, k2: &Matrix3<f64>) -> Matrix3<f64> {
    k2.transpose() * f * k1
}

/// The relative pose of a pair verified with a fundamental matrix when both cameras' intrinsics
/// are known: `E = K₂ᵀ F K₁`, then [`pose_from_essential`] on the matches' normalized
/// coordinates (each camera's `cam_from_img`, distortion included). Matches whose pixels cannot be
/// unprojected or index outside `points1`/`points2` are skipped.
pub fn relative_pose_from_fundamental(
    f: &Matrix3<f64>,
    camera1: &Camera,
    points1: &[Vector2<f64>],
    camera2: &Camera,
    points2: &[Vector2<f64>],
    matches: &[[u32; 2]],
) -> Option<RelativePose> {
    let e = essential_from_fundamental(f, &calibration_matrix(camera1), &calibration_matrix(camera2));
    let (x1, x2) = normalized_matches(camera1, points1, camera2, points2, matches);
    pose_from_essential(&e, &x1, &x2)
}

/// The normalized coordinates of the matched points (pairs that fail to unproject are dropped).
pub fn normalized_matches(
    camera1: &Camera,
    points1: &[Vector2<f64>],
    camera2: &Camera,
    points2: &[Vector2<f64>],
    matches: &[[u32; 2]],
) -> (Vec<Vector2<f64>>, Vec<Vector2<f64>>) {
    let mut x1 = Vec::with_capacity(matches.len());
    let mut x2 = Vec::with_capacity(matches.len());
    for &[i, j] in matches {
        let (Some(p), Some(q)) = (points1.get(i as usize), points2.get(j as usize)) else { continue };
        if let (Ok(a), Ok(b)) = (camera1.cam_from_img(p), camera2.cam_from_img(q)) {
            x1.push(a);
            x2.push(b);
        }
    }
    (x1, x2)
}

#[cfg(test)]
mod tests {
    use super::super::test_util::random_calibrated_pair;
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn cheirality_picks_the_true_pose_over_many_seeds() {
        for seed in 0..30u64 {
            let (e, x1, x2) = random_calibrated_pair(seed, 30, 0.0);
            // Recreate the true pose from the same seeded generator.
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let (r_true, t_true) = super::super::test_util::random_pose(&mut rng);
            let pose = pose_from_essential(&(e * -3.0), &x1, &x2).expect("pose");
            let r = pose.cam2_from_cam1.rotation_matrix();
            let t = pose.cam2_from_cam1.translation;
            assert!((r - r_true).norm() < 1e-8, "seed {seed}");
            assert!((t.normalize() - t_true.normalize()).norm() < 1e-8, "seed {seed}");
            assert_eq!(pose.points3d.len(), 30);
            assert!(pose.tri_angle_deg > 0.5);
        }
    }

    #[test]
    fn median_of_even_and_odd() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 2.0, 3.0]), 2.5);
        assert_eq!(median(&mut []), 0.0);
    }
}
