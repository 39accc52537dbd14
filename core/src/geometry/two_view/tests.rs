use nalgebra::{Rotation3, UnitQuaternion, Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;
use crate::geometry::relative_pose::relative_pose_from_fundamental;
use crate::scene::CameraModelId;

fn camera(prior: bool) -> Camera {
    let mut c = Camera::new(1, CameraModelId::SimpleRadial, 600.0, 640, 480);
    c.params[3] = 0.01;
    c.has_prior_focal_length = prior;
    c
}

struct Scene {
    points1: Vec<Vector2<f64>>,
    points2: Vec<Vector2<f64>>,
    matches: Vec<[u32; 2]>,
    is_inlier: Vec<bool>,
    cam2_from_cam1: Rigid3,
}

/// `n` matches, a fraction `outlier_ratio` of them random; `planar` puts all points on a plane.
/// Keypoint lists are shuffled relative to each other so matches are not the identity.
fn scene(seed: u64, n: usize, outlier_ratio: f64, planar: bool, cam: &Camera) -> Scene {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let axis = Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
    let rot = Rotation3::new(axis.normalize() * 0.15);
    let t = Vector3::new(-1.0, rng.random_range(-0.2..0.2), rng.random_range(-0.2..0.2));
    let pose = Rigid3::new(UnitQuaternion::from_rotation_matrix(&rot), t);
    let (mut p1, mut p2, mut inl) = (Vec::new(), Vec::new(), Vec::new());
    while p1.len() < n {
        let outlier = (p1.len() as f64) < outlier_ratio * n as f64;
        if outlier {
            p1.push(Vector2::new(rng.random_range(0.0..640.0), rng.random_range(0.0..480.0)));
            p2.push(Vector2::new(rng.random_range(0.0..640.0), rng.random_range(0.0..480.0)));
            inl.push(false);
            continue;
        }
        let z = if planar { 8.0 } else { rng.random_range(4.0..12.0) };
        let x = Vector3::new(rng.random_range(-0.5..0.5) * z, rng.random_range(-0.4..0.4) * z, z);
        let (Some(a), Some(b)) = (cam.img_from_cam(&x), cam.img_from_cam(&pose.transform_point(&x))) else { continue };
        if !(0.0..640.0).contains(&b[0]) || !(0.0..480.0).contains(&b[1]) {
            continue;
        }
        let noise = |rng: &mut ChaCha8Rng| Vector2::new(rng.random_range(-0.5..0.5), rng.random_range(-0.5..0.5));
        p1.push(a + noise(&mut rng));
        p2.push(b + noise(&mut rng));
        inl.push(true);
    }
    // Store points2 in reverse order so that match k is [k, n − 1 − k].
    let points2: Vec<Vector2<f64>> = p2.iter().rev().copied().collect();
    let matches = (0..n as u32).map(|k| [k, n as u32 - 1 - k]).collect();
    Scene { points1: p1, points2, matches, is_inlier: inl, cam2_from_cam1: pose }
}

fn recall(s: &Scene, g: &TwoViewGeometry) -> f64 {
    let n = s.matches.len() as u32;
    let found = g.inlier_matches.iter().filter(|m| s.is_inlier[m[0] as usize] && m[1] == n - 1 - m[0]).count();
    found as f64 / s.is_inlier.iter().filter(|b| **b).count() as f64
}

#[test]
fn general_scene_with_calibrated_cameras_is_calibrated() {
    let cam = camera(true);
    for seed in 0..3 {
        let s = scene(seed, 300, 0.3, false, &cam);
        let g = estimate_two_view_geometry(&cam, &s.points1, &cam, &s.points2, &s.matches, &Default::default());
        assert_eq!(g.config, TwoViewGeometryConfig::Calibrated, "seed {seed}");
        assert!(recall(&s, &g) >= 0.95, "recall {}", recall(&s, &g));
        let wrong = g.inlier_matches.iter().filter(|m| !s.is_inlier[m[0] as usize]).count();
        // A random point lies within 4 px of its epipolar line with probability ~1–2 %.
        assert!(wrong <= 8, "{wrong} outliers accepted");
        let pose = g.cam2_from_cam1.expect("calibrated pairs get a pose");
        let dr = (pose.rotation.inverse() * s.cam2_from_cam1.rotation).angle().to_degrees();
        let dt = pose.translation.normalize().dot(&s.cam2_from_cam1.translation.normalize()).clamp(-1.0, 1.0).acos();
        // 0.5 px noise on a ~55° field of view: the rotation/translation (bas-relief) ambiguity
        // allows errors of about a degree.
        assert!(dr < 2.0 && dt.to_degrees() < 6.0, "rotation error {dr}°, translation error {}°", dt.to_degrees());
        assert!(g.tri_angle_deg.unwrap() > 1.0);
        assert!(g.e.is_some() && g.f.is_some() && g.h.is_some());
    }
}

#[test]
fn general_scene_without_priors_is_uncalibrated_and_pose_from_f_works() {
    let cam = camera(false);
    let s = scene(11, 300, 0.3, false, &cam);
    let g = estimate_two_view_geometry(&cam, &s.points1, &cam, &s.points2, &s.matches, &Default::default());
    assert_eq!(g.config, TwoViewGeometryConfig::Uncalibrated);
    assert!(g.e.is_none() && g.cam2_from_cam1.is_none());
    assert!(recall(&s, &g) >= 0.95);
    let pose = relative_pose_from_fundamental(&g.f.unwrap(), &cam, &s.points1, &cam, &s.points2, &g.inlier_matches)
        .expect("pose from F");
    let dr = (pose.cam2_from_cam1.rotation.inverse() * s.cam2_from_cam1.rotation).angle().to_degrees();
    assert!(dr < 1.0, "rotation error {dr}°");
}

#[test]
fn planar_scene_is_planar_or_panoramic() {
    for prior in [true, false] {
        let cam = camera(prior);
        let s = scene(5, 200, 0.2, true, &cam);
        let g = estimate_two_view_geometry(&cam, &s.points1, &cam, &s.points2, &s.matches, &Default::default());
        assert_eq!(g.config, TwoViewGeometryConfig::PlanarOrPanoramic, "prior {prior}");
        assert!(recall(&s, &g) >= 0.95);
    }
}

#[test]
fn translated_border_points_are_a_watermark() {
    let cam = camera(true);
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let mut p1 = Vec::new();
    // Points in the bottom-left corner band (a time stamp), shifted by a constant in image 2.
    for _ in 0..60 {
        p1.push(Vector2::new(rng.random_range(5.0..70.0), rng.random_range(420.0..475.0)));
    }
    let p2: Vec<Vector2<f64>> = p1.iter().map(|p| p + Vector2::new(1.5, -0.5)).collect();
    let matches: Vec<[u32; 2]> = (0..60).map(|k| [k, k]).collect();
    let g = estimate_two_view_geometry(&cam, &p1, &cam, &p2, &matches, &Default::default());
    assert_eq!(g.config, TwoViewGeometryConfig::Watermark);
    let no_detect = TwoViewGeometryOptions { detect_watermark: false, ..Default::default() };
    let g2 = estimate_two_view_geometry(&cam, &p1, &cam, &p2, &matches, &no_detect);
    assert_ne!(g2.config, TwoViewGeometryConfig::Watermark);
    assert!(g2.config.is_valid());
}

#[test]
fn too_few_matches_are_degenerate() {
    let cam = camera(true);
    let s = scene(2, 14, 0.0, false, &cam);
    let g = estimate_two_view_geometry(&cam, &s.points1, &cam, &s.points2, &s.matches, &Default::default());
    assert_eq!(g.config, TwoViewGeometryConfig::Degenerate);
    assert!(g.inlier_matches.is_empty());
    // Pure noise is degenerate too.
    let s = scene(3, 200, 1.0, false, &cam);
    let g = estimate_two_view_geometry(&cam, &s.points1, &cam, &s.points2, &s.matches, &Default::default());
    assert!(matches!(g.config, TwoViewGeometryConfig::Degenerate) || g.inlier_matches.len() < 40, "{:?}", g.config);
}

#[test]
fn out_of_range_and_non_finite_matches_are_ignored() {
    let cam = camera(true);
    let s = scene(4, 100, 0.0, false, &cam);
    let mut m = s.matches.clone();
    m.push([1000, 0]);
    let mut p1 = s.points1.clone();
    p1[0] = Vector2::new(f64::NAN, 3.0);
    p1[1] = Vector2::new(f64::INFINITY, 3.0);
    let g = estimate_two_view_geometry(&cam, &p1, &cam, &s.points2, &m, &Default::default());
    assert_eq!(g.config, TwoViewGeometryConfig::Calibrated);
    assert!(g.inlier_matches.iter().all(|x| x[0] < 100 && x[0] > 1));
}

#[test]
fn lo_ransac_with_70_percent_outliers_recovers_f_and_e() {
    let cam = camera(false);
    let s = scene(21, 500, 0.7, false, &cam);
    let (p1, p2) = matched_points(&s.points1, &s.points2, &s.matches);
    let opts = RansacOptions::default();
    let r = run_ransac(&opts, FundamentalSevenPoint, FundamentalEightPoint, &p1, &p2);
    assert!(r.success);
    let n_true = s.is_inlier.iter().filter(|b| **b).count();
    let hit = r.inlier_mask.iter().zip(&s.is_inlier).filter(|(a, b)| **a && **b).count();
    assert!(hit as f64 >= 0.95 * n_true as f64, "{hit}/{n_true}");

    let (n1, n2): (Vec<_>, Vec<_>) =
        p1.iter().zip(&p2).map(|(a, b)| (cam.cam_from_img(a).unwrap(), cam.cam_from_img(b).unwrap())).unzip();
    let eo = RansacOptions { max_error: 4.0 / 600.0, ..Default::default() };
    let r = run_ransac(&eo, EssentialFivePoint, EssentialFivePoint, &n1, &n2);
    assert!(r.success);
    let hit = r.inlier_mask.iter().zip(&s.is_inlier).filter(|(a, b)| **a && **b).count();
    assert!(hit as f64 >= 0.95 * n_true as f64, "{hit}/{n_true}");
    let e_true = crate::geometry::essential::essential_from_pose(
        &s.cam2_from_cam1.rotation_matrix(),
        &s.cam2_from_cam1.translation,
    );
    assert!(crate::geometry::test_util::same_up_to_scale(&r.model.unwrap(), &e_true, 0.05));
}

#[test]
fn defaults_match_pycolmap() {
    let o = TwoViewGeometryOptions::default();
    assert_eq!(o.min_num_inliers, 15);
    assert_eq!((o.min_e_f_inlier_ratio, o.max_h_inlier_ratio), (0.95, 0.8));
    assert_eq!((o.watermark_min_inlier_ratio, o.watermark_border_size), (0.7, 0.1));
    assert!(o.detect_watermark && o.use_sampson_refinement && !o.compute_relative_pose && !o.force_h_use);
    assert_eq!((o.ransac.max_error, o.ransac.min_inlier_ratio, o.ransac.confidence), (4.0, 0.25, 0.999));
    assert_eq!((o.ransac.min_num_trials, o.ransac.max_num_trials), (100, 10000));
    assert!(o.validate().is_ok());
}

#[test]
fn force_h_use_and_compute_relative_pose_options() {
    let cam = camera(false);
    let s = scene(31, 200, 0.2, false, &cam);
    let forced = TwoViewGeometryOptions { force_h_use: true, ..Default::default() };
    let g = estimate_two_view_geometry(&cam, &s.points1, &cam, &s.points2, &s.matches, &forced);
    assert!(matches!(g.config, TwoViewGeometryConfig::PlanarOrPanoramic | TwoViewGeometryConfig::Degenerate));
    assert!(g.f.is_none() && g.e.is_none() && g.h.is_some());

    let with_pose = TwoViewGeometryOptions { compute_relative_pose: true, ..Default::default() };
    let g = estimate_two_view_geometry(&cam, &s.points1, &cam, &s.points2, &s.matches, &with_pose);
    assert_eq!(g.config, TwoViewGeometryConfig::Uncalibrated);
    let pose = g.cam2_from_cam1.expect("compute_relative_pose gives a pose from E = K2ᵀ F K1");
    let dr = (pose.rotation.inverse() * s.cam2_from_cam1.rotation).angle().to_degrees();
    assert!(dr < 2.0, "rotation error {dr}°");
}

#[test]
fn stationary_matches_are_filtered() {
    let p1 = vec![Vector2::new(10.0, 10.0), Vector2::new(50.0, 50.0)];
    let p2 = vec![Vector2::new(11.0, 10.0), Vector2::new(80.0, 50.0)];
    let kept = filter_stationary_matches(4.0, &p1, &p2, &[[0, 0], [1, 1], [0, 1]]);
    assert_eq!(kept, vec![[1, 1], [0, 1]]);
}

/// The polish (`TwoViewGeometryOptions::polish`) changes the stored F, and on matches with
/// near-miss outliers inside the 4 px threshold it makes the pose from F more accurate than the
/// LO-RANSAC model that `polish: None` stores (COLMAP's behaviour). Summed over seeded scenes.
#[test]
fn polish_of_the_stored_f_is_wired_in_and_improves_the_pose() {
    let cam = camera(false);
    let (mut err_plain, mut err_polished) = (0.0, 0.0);
    for seed in 0..6 {
        let mut s = scene(200 + seed, 300, 0.2, false, &cam);
        // 30 % of the true matches pushed 1.5-3.5 px off: still inside the threshold.
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = s.points2.len();
        for k in 0..n {
            if s.is_inlier[k] && rng.random::<f64>() < 0.3 {
                let a = rng.random_range(0.0..std::f64::consts::TAU);
                s.points2[n - 1 - k] += Vector2::new(a.cos(), a.sin()) * rng.random_range(1.5..3.5);
            }
        }
        let plain = TwoViewGeometryOptions { polish: None, ..Default::default() };
        let mut errs = [0.0; 2];
        for (e, options) in errs.iter_mut().zip([plain, TwoViewGeometryOptions::default()]) {
            let g = estimate_two_view_geometry(&cam, &s.points1, &cam, &s.points2, &s.matches, &options);
            let pose =
                relative_pose_from_fundamental(&g.f.unwrap(), &cam, &s.points1, &cam, &s.points2, &g.inlier_matches)
                    .expect("pose from F");
            *e = (pose.cam2_from_cam1.rotation.inverse() * s.cam2_from_cam1.rotation).angle().to_degrees();
        }
        assert_ne!(errs[0], errs[1], "seed {seed}: the polish left the stored F unchanged");
        err_plain += errs[0];
        err_polished += errs[1];
    }
    assert!(err_polished < err_plain, "polished {err_polished}° vs LO-RANSAC {err_plain}° (sum of rotation errors)");
}
