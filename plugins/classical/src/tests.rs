//! End-to-end tests of the classical reconstructor on synthetic scenes with known poses.

use std::sync::Arc;

use gluemap_core::pipeline::stages::ImagePair;
use gluemap_core::pipeline::stages::{LocalReconstructor, StageError, Star, StarReconstruction};
use gluemap_core::scene::{CameraModelId, ImageId};

use crate::synthetic::{build_synthetic_scene, SyntheticScene, SyntheticSceneOptions};
use crate::{ClassicalOptions, ClassicalReconstructor, StarStats};

fn run(scene: &SyntheticScene, members: &[ImageId], options: ClassicalOptions) -> (StarReconstruction, StarStats) {
    let r = ClassicalReconstructor::new(Arc::new(scene.graph.clone()), options);
    r.reconstruct_with_stats(&Star { members: members.to_vec() }).expect("star reconstructs")
}

/// Worst rotation error (deg), worst baseline-direction error (deg) and the spread
/// `max s_k / min s_k` of the per-member scales `s_k = ‖c_k‖ / ‖c_k^true‖`.
fn errors(scene: &SyntheticScene, rec: &StarReconstruction) -> (f64, f64, f64) {
    let centre = rec.members[0].image_id;
    let (mut rot, mut dir) = (0.0f64, 0.0f64);
    let mut scales = Vec::new();
    for m in &rec.members[1..] {
        let truth = scene.true_relative_pose(centre, m.image_id).unwrap();
        rot = rot.max((m.cam_from_star.rotation * truth.rotation.inverse()).angle().to_degrees());
        let (c, ct) = (m.cam_from_star.center(), truth.center());
        dir = dir.max(c.angle(&ct).to_degrees());
        scales.push(c.norm() / ct.norm());
    }
    let max = scales.iter().copied().fold(f64::MIN, f64::max);
    let min = scales.iter().copied().fold(f64::MAX, f64::min);
    (rot, dir, max / min)
}

fn ids(rec: &StarReconstruction) -> Vec<ImageId> {
    rec.members.iter().map(|m| m.image_id).collect()
}

fn assert_accurate(scene: &SyntheticScene, rec: &StarReconstruction) {
    let (rot, dir, spread) = errors(scene, rec);
    assert!(rot < 0.1, "rotation error {rot}°");
    assert!(dir < 0.5, "baseline direction error {dir}°");
    assert!(spread < 1.01, "baseline scales inconsistent by {spread}");
}

#[test]
fn star_poses_match_the_truth() {
    let scene = build_synthetic_scene(&SyntheticSceneOptions::default());
    let members = [5, 1, 2, 3, 4, 6, 7, 8, 9, 10];
    let (rec, stats) = run(&scene, &members, ClassicalOptions::default());
    assert_eq!(ids(&rec), members, "{stats:?}");
    assert_eq!(rec.members[0].cam_from_star, gluemap_core::scene::Rigid3::identity());
    assert!(stats.ba.final_rms_px < 1.0, "{stats:?}");
    assert_accurate(&scene, &rec);
    for m in &rec.members {
        assert_eq!(m.focal_length, 500.0);
        assert!(m.depth.is_none());
    }
}

#[test]
fn pinhole_camera_with_outlier_matches_at_the_end_of_the_row() {
    let scene = build_synthetic_scene(&SyntheticSceneOptions {
        model: CameraModelId::SimplePinhole,
        outlier_fraction: 0.05,
        seed: 7,
        ..SyntheticSceneOptions::default()
    });
    let members: Vec<ImageId> = (1..=10).collect();
    let (rec, stats) = run(&scene, &members, ClassicalOptions::default());
    assert!(rec.members.len() >= 9, "{stats:?}");
    assert_accurate(&scene, &rec);
}

#[test]
fn overlap_and_angle_follow_the_distance_to_the_centre() {
    let scene = build_synthetic_scene(&SyntheticSceneOptions::default());
    let members: Vec<ImageId> = (1..=10).collect();
    let (rec, _) = run(&scene, &members, ClassicalOptions::default());
    assert_eq!(ids(&rec), members);
    assert_eq!(rec.members[0].overlap, 1.0);
    assert!(rec.members[0].triangulation_angle_deg.is_none());
    for w in rec.members[1..].windows(2) {
        // Members are ordered by distance from image 1: overlap falls, the angle grows.
        assert!((0.0..=1.0).contains(&w[0].overlap) && (0.0..=1.0).contains(&w[1].overlap));
        assert!(w[0].overlap > w[1].overlap, "{} then {}", w[0].overlap, w[1].overlap);
        let (a0, a1) = (w[0].triangulation_angle_deg.unwrap(), w[1].triangulation_angle_deg.unwrap());
        assert!(a0 > 0.0 && a0 < a1, "{a0} then {a1}");
    }
    // The nearest neighbour sees most of the centre's points.
    assert!(rec.members[1].overlap > 0.5, "{}", rec.members[1].overlap);
}

#[test]
fn relative_pose_fallback_registers_what_pnp_cannot() {
    let scene = build_synthetic_scene(&SyntheticSceneOptions::default());
    let members = [5, 1, 2, 3, 4, 6, 7, 8, 9, 10];
    // A PnP threshold nothing meets: every member but the initial one comes from the fallback.
    let options = ClassicalOptions { pnp_max_error_px: 1e-4, ..ClassicalOptions::default() };
    let (rec, stats) = run(&scene, &members, options.clone());
    assert_eq!(stats.num_registered_pnp, 0, "{stats:?}");
    assert_eq!(stats.num_registered_relative_pose, 8, "{stats:?}");
    assert_eq!(ids(&rec), members);
    assert_accurate(&scene, &rec);
    // Without the fallback, only the initial pair remains.
    let (rec, _) = run(&scene, &members, ClassicalOptions { relative_pose_fallback: false, ..options });
    assert_eq!(rec.members.len(), 2);
}

#[test]
fn same_input_same_output_for_any_thread_count() {
    let scene = build_synthetic_scene(&SyntheticSceneOptions { outlier_fraction: 0.03, ..Default::default() });
    let members = [4, 1, 2, 3, 5, 6, 7, 8, 9, 10];
    let (a, _) = run(&scene, &members, ClassicalOptions::default());
    let (b, _) = run(&scene, &members, ClassicalOptions::default());
    assert_eq!(a, b);
    for threads in [1, 3] {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        let c = pool.install(|| run(&scene, &members, ClassicalOptions::default()).0);
        assert_eq!(a, c, "{threads} threads");
    }
    // A different seed may change the RANSAC samples but not the answer beyond noise.
    let (d, _) = run(&scene, &members, ClassicalOptions { seed: 99, ..ClassicalOptions::default() });
    assert_eq!(ids(&a), ids(&d));
}

#[test]
fn member_without_matches_is_omitted() {
    let mut scene = build_synthetic_scene(&SyntheticSceneOptions::default());
    assert!(scene.graph.pairs.remove(&ImagePair::new(5, 7)).is_some());
    let members = [5, 1, 2, 3, 4, 6, 7, 8, 9, 10];
    let (rec, _) = run(&scene, &members, ClassicalOptions::default());
    let got = ids(&rec);
    assert!(!got.contains(&7), "{got:?}");
    assert_eq!(got.len(), 9);
    assert_accurate(&scene, &rec);
    // A repeated member (and the centre listed again) count once.
    let (rec, _) = run(&scene, &[5, 4, 4, 5, 6], ClassicalOptions::default());
    assert_eq!(ids(&rec), vec![5, 4, 6]);
}

#[test]
fn member_without_relative_pose_registers_by_pnp() {
    let mut scene = build_synthetic_scene(&SyntheticSceneOptions::default());
    scene.graph.pairs.get_mut(&ImagePair::new(5, 8)).unwrap().cam2_from_cam1 = None;
    let members = [5, 4, 6, 8];
    let (rec, _) = run(&scene, &members, ClassicalOptions::default());
    assert_eq!(ids(&rec), members);
    assert_accurate(&scene, &rec);
}

#[test]
fn star_where_nothing_registers_is_just_the_centre() {
    let mut scene = build_synthetic_scene(&SyntheticSceneOptions::default());
    scene.graph.pairs.retain(|p, _| p.first != 3 && p.second != 3);
    let (rec, stats) = run(&scene, &[3, 1, 2, 4, 5], ClassicalOptions::default());
    assert_eq!(ids(&rec), vec![3], "{stats:?}");
    let (rec, _) = run(&scene, &[3], ClassicalOptions::default());
    assert_eq!(ids(&rec), vec![3]);
}

#[test]
fn bad_stars_are_errors_naming_the_centre() {
    let scene = build_synthetic_scene(&SyntheticSceneOptions { num_images: 3, num_points: 300, ..Default::default() });
    let r = ClassicalReconstructor::new(Arc::new(scene.graph.clone()), ClassicalOptions::default());
    let empty = r.reconstruct(&Star { members: vec![] });
    assert!(matches!(empty, Err(StageError::Failed { .. })), "{empty:?}");
    let Err(e) = r.reconstruct(&Star { members: vec![42, 1] }) else { panic!("unknown centre accepted") };
    assert!(e.to_string().contains("42"), "{e}");
    let Err(e) = r.reconstruct(&Star { members: vec![2, 1, 77] }) else { panic!("unknown member accepted") };
    assert!(e.to_string().contains("centred on image 2") && e.to_string().contains("77"), "{e}");
}

#[test]
fn without_local_ba_the_poses_are_still_close() {
    let scene = build_synthetic_scene(&SyntheticSceneOptions::default());
    let members = [5, 1, 2, 3, 4, 6, 7, 8, 9, 10];
    let (rec, _) = run(&scene, &members, ClassicalOptions { local_ba: false, ..ClassicalOptions::default() });
    assert_eq!(ids(&rec), members);
    let (rot, dir, spread) = errors(&scene, &rec);
    assert!(rot < 0.5 && dir < 2.0 && spread < 1.05, "{rot} {dir} {spread}");
}
