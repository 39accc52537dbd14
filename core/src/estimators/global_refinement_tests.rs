//! Tests of [`super::refine_reconstruction`] on synthetic scenes.

use super::*;
use crate::eval::pose_error::rotation_angle_deg;
use crate::eval::umeyama::umeyama;
use crate::geometry::config::TwoViewGeometryConfig;
use crate::optim::bundle_adjustment::VirtualObservation;
use crate::pipeline::stages::ImagePair;
use crate::scene::{CameraModelId, GraphImage, Image, PairGeometry, Sim3};
use nalgebra::{Matrix3, UnitQuaternion};

/// A synthetic scene: the true model (no points), the correspondence graph, and for every
/// image the true point behind each keypoint (`None` for clutter keypoints).
struct Scene {
    truth: Reconstruction,
    graph: CorrespondenceGraph,
    keypoint_point: BTreeMap<ImageId, Vec<Option<usize>>>,
    /// Wrong matches inside verified pairs: `(image a, keypoint, image b, keypoint)`.
    wrong_matches: Vec<(ImageId, u32, ImageId, u32)>,
    /// True points with at least two matched observations.
    num_true_tracks: usize,
}

fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random_range(f64::EPSILON..1.0);
    let u2: f64 = rng.random_range(0.0..1.0);
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// `n_images` cameras on an arc (216°, radius 6) around points in a box, two SIMPLE_RADIAL
/// cameras (f = 500 / 550, k = 0.02), keypoints = projections + 0.5 px Gaussian noise plus
/// clutter; every pair with ≥ 20 shared points is a verified pair (90% of the true matches) with
/// `wrong_per_pair` wrong matches; one extra DEGENERATE pair of wrong matches. Image
/// `n_images + 1` (when `isolated_image`) has a pose and keypoints but no pairs.
fn synthetic_scene(n_images: u32, n_points: usize, wrong_per_pair: usize, isolated_image: bool, seed: u64) -> Scene {
    synthetic_scene_with_noise(n_images, n_points, wrong_per_pair, isolated_image, 0.5, seed)
}

/// [`synthetic_scene`] with keypoint noise `noise_px` (standard deviation per coordinate).
fn synthetic_scene_with_noise(
    n_images: u32,
    n_points: usize,
    wrong_per_pair: usize,
    isolated_image: bool,
    noise_px: f64,
    seed: u64,
) -> Scene {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut truth = Reconstruction::new();
    for (c, f) in [(1u32, 500.0), (2, 550.0)] {
        let mut cam = Camera::new(c, CameraModelId::SimpleRadial, f, 640, 480);
        cam.params[3] = 0.02;
        truth.cameras.insert(c, cam);
    }
    let points: Vec<(Vector3<f64>, Vector3<f64>)> = (0..n_points)
        .map(|_| {
            let x = Vector3::new(rng.random_range(-1.5..1.5), rng.random_range(-1.0..1.0), rng.random_range(-1.5..1.5));
            let phi: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            (x, Vector3::new(phi.cos(), 0.0, phi.sin()))
        })
        .collect();
    let total = n_images + isolated_image as u32;
    let mut graph = CorrespondenceGraph { cameras: truth.cameras.clone(), ..Default::default() };
    let mut keypoint_point = BTreeMap::new();
    // keypoint index of each point per image.
    let mut kp_of: BTreeMap<ImageId, BTreeMap<usize, u32>> = BTreeMap::new();
    for i in 1..=total {
        let a = i as f64 / n_images as f64 * std::f64::consts::PI * 1.2;
        let c = Vector3::new(6.0 * a.cos(), rng.random_range(-0.5..0.5), 6.0 * a.sin());
        let z = (-c).normalize();
        let x = z.cross(&Vector3::new(0.0, 1.0, 0.0)).normalize();
        let y = z.cross(&x);
        let r = Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
        let pose = Rigid3::from_matrix(&r, -(r * c));
        let camera_id = 1 + (i % 2);
        let cam = &truth.cameras[&camera_id];
        let mut keypoints = Vec::new();
        let mut owners = Vec::new();
        let mut kps = BTreeMap::new();
        for (k, (p, normal)) in points.iter().enumerate() {
            let to_cam = (c - p).normalize();
            if normal.dot(&to_cam) < 75f64.to_radians().cos() {
                continue;
            }
            let Some(q) = cam.img_from_world(&pose, p) else { continue };
            if !(5.0..635.0).contains(&q.x) || !(5.0..475.0).contains(&q.y) {
                continue;
            }
            kps.insert(k, keypoints.len() as u32);
            keypoints.push(q + Vector2::new(noise_px * gaussian(&mut rng), noise_px * gaussian(&mut rng)));
            owners.push(Some(k));
        }
        for _ in 0..50 {
            keypoints.push(Vector2::new(rng.random_range(1.0..639.0), rng.random_range(1.0..479.0)));
            owners.push(None);
        }
        graph.images.insert(i, GraphImage { image_id: i, name: format!("img_{i:03}.png"), camera_id, keypoints });
        keypoint_point.insert(i, owners);
        kp_of.insert(i, kps);
        let image = Image { image_id: i, name: format!("img_{i:03}.png"), camera_id, frame_id: 0, points2d: vec![] };
        truth.add_image_with_trivial_frame(image, Some(pose));
    }
    let mut wrong_matches = Vec::new();
    let mut matched: BTreeMap<usize, BTreeSet<ImageId>> = BTreeMap::new();
    for a in 1..=n_images {
        for b in a + 1..=n_images {
            let shared: Vec<usize> = kp_of[&a].keys().filter(|k| kp_of[&b].contains_key(k)).copied().collect();
            if shared.len() < 20 {
                continue;
            }
            let mut inliers = Vec::new();
            for &k in &shared {
                if rng.random_range(0.0..1.0) < 0.9 {
                    inliers.push([kp_of[&a][&k], kp_of[&b][&k]]);
                    matched.entry(k).or_default().extend([a, b]);
                }
            }
            let na = kp_of[&a].len() as u32;
            let nb = kp_of[&b].len() as u32;
            let pose_a = truth.cam_from_world(a).unwrap();
            let pose_b = truth.cam_from_world(b).unwrap();
            let cam_a = &truth.cameras[&truth.images[&a].camera_id];
            let cam_b = &truth.cameras[&truth.images[&b].camera_id];
            // Wrong matches between points whose projections are > 20 px from the wrong partner
            // in both images (closer ones are geometrically indistinguishable from right ones).
            let far = |q: Option<Vector2<f64>>, kp: &Vector2<f64>| q.is_none_or(|q| (q - kp).norm() > 20.0);
            for _ in 0..wrong_per_pair {
                let (ka, kb) = (rng.random_range(0..na), rng.random_range(0..nb));
                let (Some(pa), Some(pb)) = (keypoint_point[&a][ka as usize], keypoint_point[&b][kb as usize]) else {
                    continue;
                };
                if pa == pb
                    || !far(cam_b.img_from_world(&pose_b, &points[pa].0), &graph.images[&b].keypoints[kb as usize])
                    || !far(cam_a.img_from_world(&pose_a, &points[pb].0), &graph.images[&a].keypoints[ka as usize])
                {
                    continue;
                }
                let pos = rng.random_range(0..=inliers.len());
                inliers.insert(pos, [ka, kb]);
                wrong_matches.push((a, ka, b, kb));
            }
            graph.pairs.insert(
                ImagePair::new(a, b),
                PairGeometry {
                    config: TwoViewGeometryConfig::Calibrated,
                    num_matches: inliers.len() + 10,
                    inlier_matches: inliers,
                    cam2_from_cam1: None,
                    score: 1.0,
                    fundamental: None,
                },
            );
        }
    }
    // A DEGENERATE pair of wrong matches (ignored by track building).
    let (a, b) = (1, n_images);
    let wrong: Vec<[u32; 2]> = (0..40)
        .map(|_| [rng.random_range(0..kp_of[&a].len() as u32), rng.random_range(0..kp_of[&b].len() as u32)])
        .collect();
    for m in &wrong {
        if keypoint_point[&a][m[0] as usize] != keypoint_point[&b][m[1] as usize] {
            wrong_matches.push((a, m[0], b, m[1]));
        }
    }
    graph.pairs.insert(
        ImagePair::new(a, b),
        PairGeometry {
            config: TwoViewGeometryConfig::Degenerate,
            num_matches: 40,
            inlier_matches: wrong,
            cam2_from_cam1: None,
            score: 0.0,
            fundamental: None,
        },
    );
    let num_true_tracks = matched.values().filter(|s| s.len() >= 2).count();
    Scene { truth, graph, keypoint_point, wrong_matches, num_true_tracks }
}

/// The truth with poses perturbed (rotation by exactly `rot_deg` about a random axis, centre by
/// `centre_frac` of its distance to the origin in a random direction), focal lengths scaled by
/// `1 + focal_frac` and the radial distortion zeroed.
fn perturbed(truth: &Reconstruction, rot_deg: f64, centre_frac: f64, focal_frac: f64, seed: u64) -> Reconstruction {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut rec = truth.clone();
    let unit = |rng: &mut ChaCha8Rng| Vector3::new(gaussian(rng), gaussian(rng), gaussian(rng)).normalize();
    for f in rec.frames.values_mut() {
        let Some(p) = f.rig_from_world else { continue };
        let c = p.center();
        let c_new = c + unit(&mut rng) * centre_frac * c.norm();
        let rot = UnitQuaternion::from_scaled_axis(unit(&mut rng) * rot_deg.to_radians()) * p.rotation;
        f.rig_from_world = Some(Rigid3::new(rot, -(rot * c_new)));
    }
    for (k, cam) in rec.cameras.values_mut().enumerate() {
        cam.params[0] *= 1.0 + if k % 2 == 0 { focal_frac } else { -focal_frac };
        cam.params[3] = 0.0;
    }
    rec
}

/// Pose errors after a similarity alignment of the centres: (max rotation error °, max centre
/// error relative to the ring radius 6, max relative-rotation error °).
fn pose_errors(truth: &Reconstruction, est: &Reconstruction) -> (f64, f64, f64) {
    let ids = est.registered_image_ids();
    let src: Vec<Vector3<f64>> = ids.iter().map(|&i| est.cam_from_world(i).unwrap().center()).collect();
    let dst: Vec<Vector3<f64>> = ids.iter().map(|&i| truth.cam_from_world(i).unwrap().center()).collect();
    let sim: Sim3 = umeyama(&src, &dst).unwrap();
    let (mut rot, mut centre, mut rel) = (0.0f64, 0.0f64, 0.0f64);
    for (k, &i) in ids.iter().enumerate() {
        let t = truth.cam_from_world(i).unwrap();
        let e = sim.transform_cam_from_world(&est.cam_from_world(i).unwrap());
        rot = rot.max(rotation_angle_deg(&t.rotation, &e.rotation));
        centre = centre.max((sim.transform_point(&src[k]) - dst[k]).norm() / 6.0);
        for &j in &ids[k + 1..] {
            let tj = truth.cam_from_world(j).unwrap();
            let ej = est.cam_from_world(j).unwrap();
            let ei = est.cam_from_world(i).unwrap();
            rel = rel
                .max(rotation_angle_deg(&(tj.rotation * t.rotation.inverse()), &(ej.rotation * ei.rotation.inverse())));
        }
    }
    (rot, centre, rel)
}

/// Observations of a point that do not belong to its majority true point, over all points;
/// and the number of true points with a 3D point holding ≥ 2 of their observations.
fn purity(scene: &Scene, rec: &Reconstruction) -> (usize, usize) {
    let mut impure = 0;
    let mut found = BTreeSet::new();
    for p in rec.points3d.values() {
        let mut votes: BTreeMap<Option<usize>, usize> = BTreeMap::new();
        for e in &p.track {
            *votes.entry(scene.keypoint_point[&e.image_id][e.point2d_idx as usize]).or_insert(0) += 1;
        }
        let (best, n) = votes.iter().max_by_key(|(_, &n)| n).map(|(k, n)| (*k, *n)).unwrap();
        impure += p.track.len() - n;
        if let (Some(k), true) = (best, n >= 2) {
            found.insert(k);
        }
    }
    (impure, found.len())
}

fn initial_rms_rotation_error(scene: &Scene, rec: &Reconstruction) -> f64 {
    pose_errors(&scene.truth, rec).0
}

#[test]
fn refinement_recovers_poses_intrinsics_and_tracks() {
    let scene = synthetic_scene(12, 2500, 3, true, 7);
    let mut rec = perturbed(&scene.truth, 1.0, 0.02, 0.03, 11);
    let before = initial_rms_rotation_error(&scene, &rec);
    assert!(before > 0.5, "the perturbation must be visible: {before}");
    let options = GlobalRefinementOptions::default();
    let summary = refine_reconstruction(&mut rec, &scene.graph, &options).unwrap();
    for line in summary.lines() {
        eprintln!("{line}");
    }
    eprintln!("tracks: {:?}", summary.track_stats);
    rec.check_consistency().unwrap();

    // The isolated image is de-registered and reported; the others stay.
    assert_eq!(summary.deregistered_images.len(), 1, "{:?}", summary.deregistered_images);
    assert_eq!(summary.deregistered_images[0].image_id, 13);
    assert!(matches!(
        summary.deregistered_images[0].reason,
        DeregistrationReason::TooFewObservations { num_observations: 0, min_required: 10 }
    ));
    assert!(!rec.is_registered(13));
    assert_eq!(rec.registered_image_ids(), (1..=12).collect::<Vec<_>>());

    // Poses (gauge-free comparisons).
    let mut truth12 = scene.truth.clone();
    truth12.frames.get_mut(&13).unwrap().rig_from_world = None;
    let (rot, centre, rel) = pose_errors(&truth12, &rec);
    eprintln!("max rotation error {rot:.4}°, centre error {centre:.5} (× radius), relative rotation {rel:.4}°");
    assert!(rot < 0.1, "rotation error {rot}°");
    assert!(rel < 0.1, "relative rotation error {rel}°");
    assert!(centre < 0.005, "centre error {centre}");
    // Intrinsics.
    for (id, cam) in &rec.cameras {
        let t = &scene.truth.cameras[id];
        let df = (cam.params[0] - t.params[0]).abs() / t.params[0];
        eprintln!(
            "camera {id}: f {:.2} (true {:.2}), k {:.5} (true {:.5})",
            cam.params[0], t.params[0], cam.params[3], t.params[3]
        );
        assert!(df < 0.005, "focal error {df}");
        assert!((cam.params[3] - t.params[3]).abs() < 0.01, "k is weakly determined, but not that weakly");
        assert_eq!(cam.params[1..3], t.params[1..3], "principal point stays fixed");
    }

    // Reprojection errors, point errors, colours, points2d = keypoints.
    assert!(summary.mean_reprojection_error_px < 1.0, "{}", summary.mean_reprojection_error_px);
    for p in rec.points3d.values() {
        assert!(p.error >= 0.0 && p.error <= options.max_reprojection_error_px);
        assert_eq!(p.color, [128, 128, 128]);
        assert!(p.track.len() >= 2);
    }
    for (id, im) in &rec.images {
        assert_eq!(im.points2d.len(), scene.graph.images[id].keypoints.len());
    }

    // Tracks: ≥ 90% of the true tracks triangulated; no wrong observation survives.
    let (impure, found) = purity(&scene, &rec);
    eprintln!("true tracks {} found {found}, impure observations {impure}", scene.num_true_tracks);
    assert!(found as f64 >= 0.9 * scene.num_true_tracks as f64, "{found} of {}", scene.num_true_tracks);
    assert_eq!(impure, 0);
    assert!(!scene.wrong_matches.is_empty());
    for &(a, ka, b, kb) in &scene.wrong_matches {
        let pa = rec.images[&a].points2d[ka as usize].point3d_id;
        let pb = rec.images[&b].points2d[kb as usize].point3d_id;
        assert!(pa.is_none() || pa != pb, "wrong match ({a},{ka})-({b},{kb}) survived in point {pa:?}");
    }
    assert!(summary.track_stats.num_pairs_invalid_config == 1);
    // The scene has no duplicate features: the refused (wrong) matches link different points,
    // which must not be merged (a merge that drops one point's observations is a deletion).
    assert!(summary.track_stats.num_refused_matches > 0);
    assert_eq!(summary.rounds.iter().map(|r| r.num_merged_points).sum::<usize>(), 0);
}

#[test]
fn refinement_is_deterministic_and_respects_constant_cameras() {
    let scene = synthetic_scene(8, 400, 2, false, 3);
    let initial = perturbed(&scene.truth, 1.0, 0.02, 0.0, 5);
    let mut options = GlobalRefinementOptions::default();
    options.constant_cameras.insert(1);
    let mut a = initial.clone();
    let mut b = initial.clone();
    let sa = refine_reconstruction(&mut a, &scene.graph, &options).unwrap();
    let sb = refine_reconstruction(&mut b, &scene.graph, &options).unwrap();
    assert!(a == b, "two runs differ");
    // The same thread count gives the same result (the bundle adjuster's reductions depend on
    // the number of threads, so runs with different counts differ in the last bits).
    let mut c = initial.clone();
    let one = GlobalRefinementOptions { num_threads: Some(1), ..options.clone() };
    let mut d = initial.clone();
    refine_reconstruction(&mut c, &scene.graph, &one).unwrap();
    refine_reconstruction(&mut d, &scene.graph, &one).unwrap();
    assert!(c == d, "two single-thread runs differ");
    assert_eq!(sa.num_points, sb.num_points);
    assert_eq!(sa.rounds.len(), sb.rounds.len());
    assert_eq!(a.cameras[&1], initial.cameras[&1], "constant camera changed");
    assert_ne!(a.cameras[&2], initial.cameras[&2]);
}

#[test]
fn robust_triangulation_rejects_an_outlier_view() {
    let scene = synthetic_scene(6, 10, 0, false, 1);
    let cam = &scene.truth.cameras[&1];
    let x = Vector3::new(0.2, -0.1, 0.3);
    let poses: Vec<Rigid3> = (1..=6).map(|i| scene.truth.cam_from_world(i).unwrap()).collect();
    let mut inputs: Vec<TriangulationInput<'_>> = poses
        .iter()
        .map(|p| {
            let xy = cam.img_from_world(p, &x).unwrap();
            TriangulationInput {
                cam_from_world: p,
                center: p.center(),
                camera: cam,
                xy,
                normalized: cam.cam_from_img(&xy).unwrap(),
            }
        })
        .collect();
    inputs[2].xy += Vector2::new(40.0, -25.0);
    inputs[2].normalized = cam.cam_from_img(&inputs[2].xy).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let (p, mask) = triangulate_robust(
        &inputs,
        TriangulationResidual::Pixel { max_px: 2.0 },
        1.5f64.to_radians(),
        200,
        0.999,
        &mut rng,
    )
    .unwrap();
    assert_eq!(mask, vec![true, true, false, true, true, true]);
    assert!((p - x).norm() < 1e-9);
    // Angular residual, sampled (max_trials below the 15 pairs).
    let (p, mask) = triangulate_robust(
        &inputs,
        TriangulationResidual::Angular { max_rad: 0.5f64.to_radians() },
        0.026,
        10,
        0.999,
        &mut rng,
    )
    .unwrap();
    assert!(!mask[2] && mask.iter().filter(|&&m| m).count() == 5);
    assert!((p - x).norm() < 1e-9);
    // Two views with a tiny baseline angle: rejected.
    let far = -(poses[0].center() + poses[1].center()).normalize() * 500.0;
    let far_inputs: Vec<TriangulationInput<'_>> = poses[..2]
        .iter()
        .map(|p| {
            let xy = cam.img_from_world(p, &far).unwrap();
            TriangulationInput {
                cam_from_world: p,
                center: p.center(),
                camera: cam,
                xy,
                normalized: cam.cam_from_img(&xy).unwrap(),
            }
        })
        .collect();
    assert!(triangulate_robust(&far_inputs, TriangulationResidual::Pixel { max_px: 4.0 }, 0.026, 200, 0.999, &mut rng)
        .is_none());
}

#[test]
fn invalid_inputs_are_errors() {
    let scene = synthetic_scene(4, 200, 0, false, 2);
    let mut rec = scene.truth.clone();
    let mut graph = scene.graph.clone();
    graph.images.remove(&3);
    assert_eq!(
        refine_reconstruction(&mut rec, &graph, &GlobalRefinementOptions::default()),
        Err(RefinementError::ImageNotInGraph(3))
    );
    let bad = GlobalRefinementOptions { max_reprojection_error_px: -1.0, ..Default::default() };
    assert!(matches!(refine_reconstruction(&mut rec, &scene.graph, &bad), Err(RefinementError::InvalidOptions(_))));
}

/// Timing on ~50 images / ~20k points (dev profile; run with `--ignored --nocapture`).
#[test]
#[ignore]
fn bench_50_images_20k_points() {
    let t0 = Instant::now();
    let scene = synthetic_scene(50, 28_000, 3, false, 42);
    let mut rec = perturbed(&scene.truth, 1.0, 0.02, 0.03, 43);
    eprintln!("scene built in {:.2}s, {} true tracks", t0.elapsed().as_secs_f64(), scene.num_true_tracks);
    let summary = refine_reconstruction(&mut rec, &scene.graph, &GlobalRefinementOptions::default()).unwrap();
    for line in summary.lines() {
        eprintln!("{line}");
    }
    let (rot, centre, rel) = pose_errors(&scene.truth, &rec);
    let (impure, found) = purity(&scene, &rec);
    eprintln!(
        "rotation {rot:.4}° centre {centre:.5} relative {rel:.4}° found {found}/{} impure {impure} total {:.2}s",
        scene.num_true_tracks, summary.total_time_s
    );
}

#[test]
fn split_tracks_of_one_point_are_merged() {
    let mut scene = synthetic_scene(6, 300, 0, false, 9);
    let kp_of = |scene: &Scene, image: ImageId, point: usize| {
        scene.keypoint_point.get(&image)?.iter().position(|&o| o == Some(point)).map(|k| k as u32)
    };
    let p = (0..300).find(|&k| (1..=5).all(|i| kp_of(&scene, i, k).is_some())).expect("a point seen by images 1..=5");
    let kp: Vec<u32> = (0..=6).map(|i| kp_of(&scene, i, p).unwrap_or(u32::MAX)).collect();
    // A second keypoint of the point in image 3, 3 px away (beyond the 2 px duplicate tolerance).
    let dup = scene.graph.images[&3].keypoints.len() as u32;
    let shifted = scene.graph.images[&3].keypoints[kp[3] as usize] + Vector2::new(3.0, 0.0);
    scene.graph.images.get_mut(&3).unwrap().keypoints.push(shifted);
    scene.keypoint_point.get_mut(&3).unwrap().push(Some(p));
    // Remove the point's matches, then match it as two tracks {1, 2, 3} and {3', 4, 5} joined by
    // one bridge 2 ↔ 3' (which the conflict split refuses).
    for (pair, g) in scene.graph.pairs.iter_mut() {
        let (a, b) = (pair.first as usize, pair.second as usize);
        g.inlier_matches.retain(|m| !(m[0] == kp[a] && m[1] == kp[b]));
    }
    let wanted: [((u32, u32), [u32; 2]); 7] = [
        ((1, 2), [kp[1], kp[2]]),
        ((1, 3), [kp[1], kp[3]]),
        ((2, 3), [kp[2], kp[3]]),
        ((3, 4), [dup, kp[4]]),
        ((3, 5), [dup, kp[5]]),
        ((4, 5), [kp[4], kp[5]]),
        ((2, 3), [kp[2], dup]),
    ];
    for ((a, b), m) in wanted {
        scene.graph.pairs.get_mut(&ImagePair::new(a, b)).expect("verified pair").inlier_matches.push(m);
    }
    let mut rec = perturbed(&scene.truth, 0.5, 0.01, 0.0, 4);
    let summary = refine_reconstruction(&mut rec, &scene.graph, &GlobalRefinementOptions::default()).unwrap();
    assert!(summary.track_stats.num_refused_matches >= 1);
    let merged: usize = summary.rounds.iter().map(|r| r.num_merged_points).sum();
    assert!(merged >= 1, "nothing merged");
    let pid = rec.images[&1].points2d[kp[1] as usize].point3d_id.expect("point triangulated");
    for i in [2, 4, 5] {
        assert_eq!(rec.images[&i].points2d[kp[i as usize] as usize].point3d_id, Some(pid), "image {i}");
    }
    // One observation in image 3: the true keypoint, not the shifted one.
    assert_eq!(rec.images[&3].points2d[kp[3] as usize].point3d_id, Some(pid));
    assert_eq!(rec.images[&3].points2d[dup as usize].point3d_id, None);
    rec.check_consistency().unwrap();
}

#[test]
fn noise_free_scene_is_recovered_exactly() {
    // Without keypoint noise the optimum is the truth: whatever error remains is the method's.
    let scene = synthetic_scene_with_noise(10, 1000, 3, false, 0.0, 21);
    let mut rec = perturbed(&scene.truth, 1.0, 0.02, 0.03, 22);
    let summary = refine_reconstruction(&mut rec, &scene.graph, &GlobalRefinementOptions::default()).unwrap();
    let (rot, centre, rel) = pose_errors(&scene.truth, &rec);
    eprintln!(
        "noise-free: rotation {rot:.2e}° centre {centre:.2e} relative {rel:.2e}° mean error {:.2e} px",
        summary.mean_reprojection_error_px
    );
    assert!(rel < 1e-6 && rot < 1e-6 && centre < 1e-8, "{rot} {centre} {rel}");
    assert!(summary.mean_reprojection_error_px < 1e-6);
    for (id, cam) in &rec.cameras {
        let t = &scene.truth.cameras[id];
        assert!((cam.params[0] - t.params[0]).abs() < 1e-6 * t.params[0] && (cam.params[3] - t.params[3]).abs() < 1e-6);
    }
    assert_eq!(purity(&scene, &rec).0, 0);
}

#[test]
fn two_view_tracks_do_not_pull_the_poses() {
    // Noise-free scene plus, in every verified pair, 15 two-view matches that are 2 px off the
    // epipolar geometry (a wrong match that still triangulates within the filters' 4 px: a
    // specular highlight, a repeated texture). No third view can expose them.
    let mut scene = synthetic_scene_with_noise(10, 1000, 0, false, 0.0, 31);
    let mut rng = ChaCha8Rng::seed_from_u64(32);
    let pairs: Vec<ImagePair> = scene
        .graph
        .pairs
        .iter()
        .filter(|(_, g)| g.config == TwoViewGeometryConfig::Calibrated)
        .map(|(p, _)| *p)
        .collect();
    for pair in pairs {
        let (a, b) = (pair.first, pair.second);
        let (pose_a, pose_b) = (scene.truth.cam_from_world(a).unwrap(), scene.truth.cam_from_world(b).unwrap());
        let cam_a = scene.truth.cameras[&scene.truth.images[&a].camera_id].clone();
        let cam_b = scene.truth.cameras[&scene.truth.images[&b].camera_id].clone();
        let mut added = 0;
        while added < 15 {
            let y = Vector3::new(rng.random_range(-1.5..1.5), rng.random_range(-1.0..1.0), rng.random_range(-1.5..1.5));
            let (Some(qa), Some(qb)) = (cam_a.img_from_world(&pose_a, &y), cam_b.img_from_world(&pose_b, &y)) else {
                continue;
            };
            let angle: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let qb = qb + 2.0 * Vector2::new(angle.cos(), angle.sin());
            let ka = scene.graph.images[&a].keypoints.len() as u32;
            let kb = scene.graph.images[&b].keypoints.len() as u32;
            scene.graph.images.get_mut(&a).unwrap().keypoints.push(qa);
            scene.graph.images.get_mut(&b).unwrap().keypoints.push(qb);
            scene.graph.pairs.get_mut(&pair).unwrap().inlier_matches.push([ka, kb]);
            added += 1;
        }
    }
    let start = perturbed(&scene.truth, 1.0, 0.02, 0.03, 33);
    let refine = |min_track: usize| {
        let mut rec = start.clone();
        let options = GlobalRefinementOptions { ba_min_track_length: min_track, ..GlobalRefinementOptions::default() };
        let summary = refine_reconstruction(&mut rec, &scene.graph, &options).unwrap();
        (rec, summary)
    };
    let (excluded, summary) = refine(3);
    let (included, _) = refine(2);
    let rel_excluded = pose_errors(&scene.truth, &excluded).2;
    let rel_included = pose_errors(&scene.truth, &included).2;
    eprintln!("relative rotation error: two-view tracks excluded {rel_excluded:.2e}°, included {rel_included:.2e}°");
    assert!(rel_excluded < 1e-6, "{rel_excluded}");
    assert!(rel_included > 100.0 * rel_excluded.max(1e-9), "{rel_included} vs {rel_excluded}");
    // The two-view points stay in the model, re-estimated at the final cameras: 2 px of
    // disagreement split between two views of focal lengths 500 and 550 leaves about 1 px each.
    let short: Vec<&Point3D> = excluded.points3d.values().filter(|p| p.track.len() == 2).collect();
    assert!(short.len() > 100, "{}", short.len());
    assert!(
        short.iter().all(|p| p.error >= 0.0 && p.error <= 1.2),
        "worst {:?}",
        short.iter().map(|p| p.error).fold(0.0, f64::max)
    );
    assert!(summary.mean_reprojection_error_px < 1.0);
}

/// `count` virtual tracks of random true points, each observed exactly by the images `views`
/// picks (kept only when all of them see it), started 5 % off as a star's depth would be.
fn exact_virtual_tracks(
    truth: &Reconstruction,
    count: usize,
    seed: u64,
    mut views: impl FnMut(&mut ChaCha8Rng) -> Vec<ImageId>,
) -> Vec<VirtualTrack> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut tracks = Vec::new();
    while tracks.len() < count {
        let x = Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-0.5..0.5), rng.random_range(-1.0..1.0));
        let ids = views(&mut rng);
        let observations: Vec<VirtualObservation> = ids
            .iter()
            .filter_map(|&id| {
                let cam = &truth.cameras[&truth.images[&id].camera_id];
                let xy = cam.img_from_world(&truth.cam_from_world(id)?, &x)?;
                Some(VirtualObservation { image_id: id, xy })
            })
            .collect();
        if observations.len() == ids.len() {
            tracks.push(VirtualTrack::new(x * 1.05, observations));
        }
    }
    tracks
}

#[test]
fn virtual_tracks_hold_an_image_that_sift_cannot() {
    // Noise-free scene; image 5 keeps only 3 of its inlier matches per pair, so its SIFT points
    // fall below `min_num_observations_per_image` and the refinement de-registers it. Exact
    // virtual tracks (true points seen by image 5 and two neighbours) keep it registered at its
    // true pose, and the refinement leaves them in place.
    let mut scene = synthetic_scene_with_noise(10, 1000, 0, false, 0.0, 41);
    for (pair, g) in scene.graph.pairs.iter_mut() {
        if pair.first == 5 || pair.second == 5 {
            g.inlier_matches.truncate(3);
        }
    }
    let start = perturbed(&scene.truth, 0.5, 0.01, 0.0, 42);
    let mut plain = start.clone();
    let summary = refine_reconstruction(&mut plain, &scene.graph, &GlobalRefinementOptions::default()).unwrap();
    assert!(summary.deregistered_images.iter().any(|d| d.image_id == 5), "{:?}", summary.deregistered_images);

    let mut virtual_tracks = exact_virtual_tracks(&scene.truth, 60, 43, |_| vec![4, 5, 6]);
    let mut rec = start.clone();
    let summary = refine_reconstruction_with_virtual(
        &mut rec,
        &scene.graph,
        &mut virtual_tracks,
        &GlobalRefinementOptions::default(),
    )
    .unwrap();
    assert!(summary.deregistered_images.is_empty(), "{:?}", summary.deregistered_images);
    assert!(rec.cam_from_world(5).is_some());
    let (_, _, rel) = pose_errors(&scene.truth, &rec);
    assert!(rel < 1e-5, "relative rotation error {rel}°");
    assert_eq!(summary.num_virtual_tracks, 60);
    assert_eq!(summary.num_virtual_observations, 180);
}

#[test]
fn virtual_tracks_alone_refine_a_model_without_sift() {
    // `[tracks] use = ["virtual"]`: no SIFT match at all, only virtual tracks (true points seen
    // by three consecutive images, started 5 % off). The refinement must adjust the poses from
    // them instead of stopping for want of triangulated SIFT tracks.
    let mut scene = synthetic_scene_with_noise(10, 1000, 0, false, 0.0, 51);
    for g in scene.graph.pairs.values_mut() {
        g.inlier_matches.clear();
    }
    let start = perturbed(&scene.truth, 0.5, 0.01, 0.0, 52);
    let mut without = start.clone();
    let err = refine_reconstruction(&mut without, &scene.graph, &GlobalRefinementOptions::default()).unwrap_err();
    assert!(matches!(err, RefinementError::NothingTriangulated { .. }), "{err}");

    let ids = start.registered_image_ids();
    let mut virtual_tracks = exact_virtual_tracks(&scene.truth, 400, 53, |rng| {
        let first = rng.random_range(0..ids.len() - 2);
        ids[first..first + 3].to_vec()
    });
    let mut rec = start.clone();
    let summary = refine_reconstruction_with_virtual(
        &mut rec,
        &scene.graph,
        &mut virtual_tracks,
        &GlobalRefinementOptions::default(),
    )
    .unwrap();
    assert!(rec.points3d.is_empty());
    assert_eq!(rec.registered_image_ids(), ids);
    let (_, _, before) = pose_errors(&scene.truth, &start);
    let (_, _, after) = pose_errors(&scene.truth, &rec);
    assert!(after < 1e-4 && after < before / 100.0, "relative rotation error {before}° → {after}°");
    assert_eq!(summary.num_virtual_tracks, 400);
}
