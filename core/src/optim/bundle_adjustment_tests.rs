//! Tests of [`super::bundle_adjust`] on synthetic scenes.

use super::*;
use crate::scene::{Camera, CameraModelId, Image, Point2D, Point3D, Rig, TrackElement};
use nalgebra::{Matrix3, Vector2};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Cameras on a ring (radius 6, varying height) looking at points in `[-1, 1]³`; every point
/// observed by every image. `shared`: one camera for all images.
pub(crate) fn synthetic_scene(
    model: CameraModelId,
    n_images: u32,
    n_points: u64,
    shared: bool,
    seed: u64,
) -> Reconstruction {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut rec = Reconstruction::new();
    let mut params = model.default_params(500.0, 640, 480);
    if model.focal_length_idxs().len() == 2 {
        params[1] = 510.0;
    }
    let extra: Vec<usize> = model.extra_params_idxs().collect();
    let vals = [0.03, -0.01, 0.001, -0.0015, 0.002, 0.005, -0.002, 0.001];
    for (k, &i) in extra.iter().enumerate() {
        params[i] = vals[k % vals.len()];
    }
    let n_cams = if shared { 1 } else { n_images };
    for c in 1..=n_cams {
        let mut cam = Camera::new(c, model, 500.0, 640, 480);
        cam.params = params.clone();
        cam.params[0] += c as f64; // distinct focal lengths
        rec.cameras.insert(c, cam);
    }
    let points: Vec<Vector3<f64>> = (0..n_points)
        .map(|_| Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)))
        .collect();
    for i in 1..=n_images {
        let a = i as f64 / n_images as f64 * std::f64::consts::PI * 1.2;
        let c = Vector3::new(6.0 * a.cos(), rng.random_range(-1.0..1.0), 6.0 * a.sin());
        let z = (-c).normalize();
        let x = z.cross(&Vector3::new(0.0, 1.0, 0.0)).normalize();
        let y = z.cross(&x);
        let r = Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
        let pose = Rigid3::from_matrix(&r, -(r * c));
        let camera_id = if shared { 1 } else { i };
        let cam = &rec.cameras[&camera_id];
        let points2d = points
            .iter()
            .enumerate()
            .map(|(k, p)| {
                let xy = cam.img_from_world(&pose, p).expect("synthetic point projects");
                Point2D { xy, point3d_id: Some(k as u64 + 1) }
            })
            .collect();
        let image = Image { image_id: i, name: format!("{i}.png"), camera_id, frame_id: 0, points2d };
        rec.add_image_with_trivial_frame(image, Some(pose));
    }
    for (k, p) in points.iter().enumerate() {
        let track = (1..=n_images).map(|i| TrackElement { image_id: i, point2d_idx: k as u32 }).collect();
        rec.points3d.insert(k as u64 + 1, Point3D { xyz: *p, color: [0; 3], error: -1.0, track });
    }
    rec.check_consistency().unwrap();
    rec
}

/// Perturbs poses of frames ≥ 3 (frames 1 and 2 carry the gauge), all points and the focal
/// lengths / extra parameters.
pub(crate) fn perturb(rec: &mut Reconstruction, seed: u64, pose_rot: f64, pose_t: f64, point: f64, intrinsics: bool) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut g = move |s: f64| rng.random_range(-s..s);
    for (&fid, f) in rec.frames.iter_mut() {
        if fid <= 2 {
            continue;
        }
        let p = f.rig_from_world.unwrap();
        let dq = UnitQuaternion::from_scaled_axis(Vector3::new(g(pose_rot), g(pose_rot), g(pose_rot)));
        f.rig_from_world =
            Some(Rigid3::new(dq * p.rotation, p.translation + Vector3::new(g(pose_t), g(pose_t), g(pose_t))));
    }
    for p in rec.points3d.values_mut() {
        p.xyz += Vector3::new(g(point), g(point), g(point));
    }
    if intrinsics {
        for c in rec.cameras.values_mut() {
            for &i in c.model.focal_length_idxs() {
                c.params[i] *= 1.0 + g(0.01);
            }
            for i in c.model.extra_params_idxs() {
                c.params[i] += g(0.005);
            }
        }
    }
}

fn add_pixel_noise(rec: &mut Reconstruction, sigma: f64, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for im in rec.images.values_mut() {
        for p in im.points2d.iter_mut() {
            p.xy += Vector2::new(rng.random_range(-sigma..sigma), rng.random_range(-sigma..sigma));
        }
    }
}

fn max_point_error(a: &Reconstruction, b: &Reconstruction) -> f64 {
    a.points3d.iter().map(|(id, p)| (p.xyz - b.points3d[id].xyz).norm()).fold(0.0, f64::max)
}

fn opts(threads: usize) -> BundleAdjustmentOptions {
    BundleAdjustmentOptions { num_threads: Some(threads), ..Default::default() }
}

#[test]
fn defaults_match_pycolmap() {
    let o = BundleAdjustmentOptions::default();
    assert!(o.refine_focal_length && !o.refine_principal_point && o.refine_extra_params);
    assert!(o.refine_rig_from_world && o.refine_sensor_from_rig && o.refine_points3d);
    assert!(!o.constant_rig_from_world_rotation && o.min_track_length == 0);
    assert_eq!(o.loss.kind, LossKind::Trivial);
    assert_eq!(o.loss.scale, 1.0);
    assert_eq!(o.gauge, Gauge::TwoCamsFromWorld);
    let s = &o.solver;
    assert_eq!((s.function_tolerance, s.gradient_tolerance, s.parameter_tolerance), (0.0, 1e-4, 0.0));
    assert_eq!(
        (s.max_num_iterations, s.max_linear_solver_iterations, s.max_num_consecutive_invalid_steps),
        (100, 200, 10)
    );
    assert_eq!((s.initial_trust_region_radius, s.min_relative_decrease, s.min_lm_diagonal), (1e4, 1e-3, 1e-6));
    // GLUEMAP's virtual-track loss: pyceres ArctanLoss(5) = 5 atan(s / 5).
    for s_ in [0.5, 3.0, 40.0] {
        assert!((o.virtual_loss.rho(s_)[0] - 5.0 * (s_ / 5.0f64).atan()).abs() < 1e-12);
    }
    let c = SolverOptions::default();
    assert_eq!((c.function_tolerance, c.gradient_tolerance, c.parameter_tolerance), (1e-6, 1e-10, 1e-8));
}

/// Noise-free scenes from perturbed starts converge to the ground truth, for several models,
/// with and without distortion refinement, for shared and per-image cameras.
#[test]
fn noise_free_converges_to_ground_truth() {
    let cases = [
        (CameraModelId::SimpleRadial, true, true),
        (CameraModelId::SimpleRadial, false, false),
        (CameraModelId::Pinhole, false, true),
        (CameraModelId::OpenCv, true, true),
        (CameraModelId::OpenCvFisheye, true, false),
        (CameraModelId::RadialFisheye, false, true),
        (CameraModelId::Radial, true, false),
        (CameraModelId::ThinPrismFisheye, false, true),
    ];
    for (k, &(model, refine_extra, shared)) in cases.iter().enumerate() {
        let gt = synthetic_scene(model, 8, 80, shared, 10 + k as u64);
        let mut rec = gt.clone();
        perturb(&mut rec, 100 + k as u64, 0.01, 0.05, 0.05, refine_extra);
        let mut o = opts(2);
        o.refine_extra_params = refine_extra;
        o.solver.gradient_tolerance = 1e-12;
        o.solver.function_tolerance = 1e-14;
        let s = bundle_adjust(&mut rec, &o).unwrap();
        assert!(s.initial_rms_px > 1.0, "{model}: start not perturbed ({})", s.initial_rms_px);
        assert!(s.final_rms_px < 1e-6, "{model} extra={refine_extra}: final rms {} ({s:?})", s.final_rms_px);
        assert!(max_point_error(&rec, &gt) < 1e-6, "{model}: points off by {}", max_point_error(&rec, &gt));
        for (id, c) in &rec.cameras {
            for (a, b) in c.params.iter().zip(&gt.cameras[id].params) {
                assert!(
                    (a - b).abs() < 1e-6 * b.abs().max(1.0),
                    "{model}: params {:?} vs {:?}",
                    c.params,
                    gt.cameras[id].params
                );
            }
        }
        // Gauge: frame 1 untouched.
        assert_eq!(
            rec.frames[&1].rig_from_world.unwrap().translation,
            gt.frames[&1].rig_from_world.unwrap().translation
        );
        assert!(s.gauge.contains("frame 1"), "{}", s.gauge);
        assert!(rec.points3d.values().all(|p| p.error >= 0.0 && p.error < 1e-5));
    }
}

/// Dense, sparse and iterative Schur reach the same optimum on a noisy problem.
#[test]
fn dense_sparse_and_pcg_agree() {
    let gt = synthetic_scene(CameraModelId::SimpleRadial, 12, 150, false, 3);
    let mut start = gt.clone();
    add_pixel_noise(&mut start, 0.5, 4);
    perturb(&mut start, 5, 0.005, 0.02, 0.02, true);
    let mut results = Vec::new();
    for (sel, gemm, mixed) in [
        (LinearSolverSelection::Dense, 0.05, usize::MAX),
        (LinearSolverSelection::Sparse, 0.05, usize::MAX),
        (LinearSolverSelection::Iterative, 0.05, usize::MAX),
        (LinearSolverSelection::Dense, 2.0, usize::MAX),
        // Mixed precision (f32 factor + f64 refinement) forced on this small system.
        (LinearSolverSelection::Dense, 2.0, 0),
    ] {
        let mut rec = start.clone();
        let mut o = opts(2);
        o.linear_solver = sel;
        o.solver.dense_gemm_min_density = gemm;
        o.solver.dense_mixed_precision_min_unknowns = mixed;
        o.solver.gradient_tolerance = 1e-10;
        o.solver.function_tolerance = 1e-12;
        let s = bundle_adjust(&mut rec, &o).unwrap();
        assert_eq!(s.termination, TerminationType::Convergence, "{sel:?}: {}", s.message);
        results.push((s, rec));
    }
    let (s0, r0) = &results[0];
    assert_eq!(s0.linear_solver, Some(LinearSolverKind::DenseSchur));
    assert_eq!(results[1].0.linear_solver, Some(LinearSolverKind::SparseSchur));
    assert_eq!(results[2].0.linear_solver, Some(LinearSolverKind::IterativeSchur));
    assert_eq!(results[3].0.linear_solver, Some(LinearSolverKind::DenseSchur));
    for (s, r) in &results[1..] {
        assert!((s.final_cost - s0.final_cost).abs() <= 1e-7 * s0.final_cost, "{} vs {}", s.final_cost, s0.final_cost);
        assert!(max_point_error(r, r0) < 1e-5, "{}", max_point_error(r, r0));
    }
    // Dense (GEMM or block elimination) and sparse solve the same linear systems: same paths.
    assert_eq!(results[1].0.iterations, s0.iterations);
    assert_eq!(results[3].0.iterations, s0.iterations);
    assert_eq!(results[4].0.linear_solver, Some(LinearSolverKind::DenseSchur));
    assert_eq!(results[4].0.iterations, s0.iterations);
    // The mixed path ran (refinement steps are counted only there) and never fell back.
    assert_eq!(s0.linear_solver_iterations, 0);
    assert!(results[4].0.linear_solver_iterations >= results[4].0.iterations, "{:?}", results[4].0);
    assert_eq!(results[4].0.mixed_precision_fallbacks, 0);
}

/// Keeps each point's observations only in a window of `w` consecutive images (a chain-like
/// camera graph whose reduced camera matrix stays sparse).
fn keep_window_observations(rec: &mut Reconstruction, w: u32) {
    let n = rec.images.len() as u32;
    for (&pid, p) in rec.points3d.iter_mut() {
        let first = (pid as u32) % n;
        p.track.retain(|t| (t.image_id - 1 + n - first) % n < w);
    }
    for (&iid, im) in rec.images.iter_mut() {
        for p2 in im.points2d.iter_mut() {
            if let Some(pid) = p2.point3d_id {
                if (iid - 1 + n - (pid as u32) % n) % n >= w {
                    p2.point3d_id = None;
                }
            }
        }
    }
}

#[test]
fn auto_solves_a_nearly_full_reduced_system_dense() {
    // 60 images: COLMAP's rule says sparse (> 50). Every point in every image → the factor is
    // full and the automatic choice moves to the dense solver; an explicit choice is kept.
    let gt = synthetic_scene(CameraModelId::SimplePinhole, 60, 120, false, 8);
    let mut start = gt.clone();
    perturb(&mut start, 9, 0.002, 0.01, 0.01, false);
    let mut o = opts(2);
    o.solver.max_num_iterations = 3;
    let s = bundle_adjust(&mut start.clone(), &o).unwrap();
    assert_eq!(s.linear_solver, Some(LinearSolverKind::DenseSchur));
    o.linear_solver = LinearSolverSelection::Sparse;
    let s = bundle_adjust(&mut start.clone(), &o).unwrap();
    assert_eq!(s.linear_solver, Some(LinearSolverKind::SparseSchur));
    // Chain-like visibility (each point in 3 consecutive images): sparse factor, kept sparse.
    let mut chain = start.clone();
    keep_window_observations(&mut chain, 3);
    chain.check_consistency().unwrap();
    let mut o = opts(2);
    o.solver.max_num_iterations = 3;
    let s = bundle_adjust(&mut chain, &o).unwrap();
    assert_eq!(s.linear_solver, Some(LinearSolverKind::SparseSchur));
}

#[test]
fn auto_solves_a_thin_graph_sparse_beyond_colmaps_image_limit() {
    // Chain-like visibility (each point in 3 consecutive images) with COLMAP's image limit for
    // the sparse solver set below the 60 images: COLMAP's rule says PCG, the factor is small, so
    // the automatic choice is the sparse direct solver; with the switch off it stays PCG.
    let gt = synthetic_scene(CameraModelId::SimplePinhole, 60, 120, false, 8);
    let mut chain = gt.clone();
    perturb(&mut chain, 9, 0.002, 0.01, 0.01, false);
    keep_window_observations(&mut chain, 3);
    chain.check_consistency().unwrap();
    let mut o = opts(2);
    o.solver.max_num_iterations = 3;
    o.max_num_images_direct_sparse_solver = 40;
    let s = bundle_adjust(&mut chain.clone(), &o).unwrap();
    assert_eq!(s.linear_solver, Some(LinearSolverKind::SparseSchur));
    o.solver.sparse_switch_max_factor_entries = 0;
    let s = bundle_adjust(&mut chain.clone(), &o).unwrap();
    assert_eq!(s.linear_solver, Some(LinearSolverKind::IterativeSchur));
}

#[test]
fn robust_loss_downweights_outliers() {
    let gt = synthetic_scene(CameraModelId::SimplePinhole, 8, 60, true, 21);
    let mut start = gt.clone();
    // Gross outliers in 3% of the observations.
    let mut rng = ChaCha8Rng::seed_from_u64(22);
    for im in start.images.values_mut() {
        for p in im.points2d.iter_mut() {
            if rng.random_range(0.0..1.0) < 0.03 {
                p.xy += Vector2::new(40.0, -30.0);
            }
        }
    }
    let run_with = |loss: BuiltinLoss| {
        let mut rec = start.clone();
        let mut o = opts(1);
        o.loss = loss;
        bundle_adjust(&mut rec, &o).unwrap();
        max_point_error(&rec, &gt)
    };
    let trivial = run_with(BuiltinLoss { kind: LossKind::Trivial, scale: 1.0 });
    let cauchy = run_with(BuiltinLoss { kind: LossKind::Cauchy, scale: 1.0 });
    assert!(cauchy < 0.2 * trivial, "cauchy {cauchy} vs trivial {trivial}");
}

#[test]
fn non_trivial_rig_converges() {
    // Two-camera rig: images 2k+1 (reference) and 2k+2 share frame k+1.
    let base = synthetic_scene(CameraModelId::Pinhole, 8, 60, false, 31);
    let mut rec = Reconstruction::new();
    rec.cameras = base.cameras.clone();
    rec.points3d = base.points3d.clone();
    let sensor_from_rig = base.cam_from_world(2).unwrap() * base.cam_from_world(1).unwrap().inverse();
    let mut rig = Rig::trivial(1, 1);
    // Each pair (2k+1, 2k+2) must have the same relative pose: rebuild even images from odd ones.
    rig.non_ref_sensors.push((SensorId::camera(2), Some(sensor_from_rig)));
    rec.rigs.insert(1, rig);
    let mut gt_points2d = BTreeMap::new();
    for k in 0..4u32 {
        let ref_id = 2 * k + 1;
        let rfw = base.cam_from_world(ref_id).unwrap();
        let fid = k + 1;
        let mut data_ids = Vec::new();
        for (img_id, cam_id, pose) in [(ref_id, 1, rfw), (ref_id + 1, 2, sensor_from_rig * rfw)] {
            let cam = &base.cameras[&cam_id];
            let points2d: Vec<Point2D> = base
                .points3d
                .iter()
                .map(|(&pid, p)| Point2D { xy: cam.img_from_world(&pose, &p.xyz).unwrap(), point3d_id: Some(pid) })
                .collect();
            gt_points2d.insert(img_id, points2d.clone());
            rec.images.insert(
                img_id,
                Image { image_id: img_id, name: format!("{img_id}"), camera_id: cam_id, frame_id: fid, points2d },
            );
            data_ids.push(crate::scene::DataId { sensor_id: SensorId::camera(cam_id), id: img_id as u64 });
        }
        rec.frames.insert(fid, crate::scene::Frame { frame_id: fid, rig_id: 1, rig_from_world: Some(rfw), data_ids });
    }
    for (&pid, p) in rec.points3d.iter_mut() {
        p.track = (1..=8).map(|i| TrackElement { image_id: i, point2d_idx: (pid - 1) as u32 }).collect();
    }
    rec.check_consistency().unwrap();
    let gt = rec.clone();
    perturb(&mut rec, 32, 0.01, 0.03, 0.03, false);
    let rig = rec.rigs.get_mut(&1).unwrap();
    let s = rig.non_ref_sensors[0].1.unwrap();
    rig.non_ref_sensors[0].1 = Some(Rigid3::new(s.rotation, s.translation + Vector3::new(0.01, -0.02, 0.01)));
    let mut o = opts(2);
    o.solver.gradient_tolerance = 1e-12;
    let summary = bundle_adjust(&mut rec, &o).unwrap();
    assert!(summary.initial_rms_px > 1.0);
    assert!(summary.final_rms_px < 1e-6, "{summary:?}");
    let got = rec.rigs[&1].non_ref_sensors[0].1.unwrap();
    assert!((got.translation - sensor_from_rig.translation).norm() < 1e-6);
    assert!(max_point_error(&rec, &gt) < 1e-6);
}

#[test]
fn virtual_tracks_behind_camera_and_near_plane() {
    let gt = synthetic_scene(CameraModelId::SimpleRadial, 6, 50, true, 41);
    // Virtual points: some behind camera 3 (and in front of others), all perturbed.
    let cam = gt.cameras[&1].clone();
    let mut tracks = Vec::new();
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    for _ in 0..40 {
        let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
        let xyz = Vector3::new(9.0 * a.cos(), rng.random_range(-1.0..1.0), 9.0 * a.sin());
        let mut observations = Vec::new();
        for i in 1..=6 {
            let pose = gt.cam_from_world(i).unwrap();
            let p = pose.transform_point(&xyz);
            if let Some(xy) = cam.img_from_cam_unchecked(&p) {
                if p.z.abs() >= 0.7 * p.norm() {
                    observations.push(VirtualObservation { image_id: i, xy });
                }
            }
        }
        if observations.len() >= 2 {
            tracks.push(VirtualTrack::new(xyz, observations));
        }
    }
    let n_free_tracks = tracks.len();
    assert!(n_free_tracks >= 8);
    // One observation nearly on the image plane (1° away): must be skipped and counted.
    let pose = gt.cam_from_world(2).unwrap();
    let near = pose.inverse().transform_point(&Vector3::new(4.0, 0.0, 4.0 * (1.0f64).to_radians().tan()));
    tracks.push(VirtualTrack {
        constant: true,
        ..VirtualTrack::new(near, vec![VirtualObservation { image_id: 2, xy: Vector2::new(1e4, 240.0) }])
    });
    let behind = tracks
        .iter()
        .flat_map(|t| &t.observations)
        .filter(|o| {
            let t = tracks.iter().find(|t| t.observations.contains(o)).unwrap();
            gt.cam_from_world(o.image_id).unwrap().transform_point(&t.xyz).z < 0.0
        })
        .count();
    assert!(behind > 5, "test needs observations behind cameras ({behind})");
    let truth: Vec<Vector3<f64>> = tracks.iter().map(|t| t.xyz).collect();
    for t in tracks.iter_mut().take(n_free_tracks) {
        t.xyz += Vector3::new(0.05, -0.03, 0.04);
    }
    let mut rec = gt.clone();
    perturb(&mut rec, 43, 0.005, 0.02, 0.02, false);
    let mut o = opts(2);
    o.virtual_loss = BuiltinLoss { kind: LossKind::Trivial, scale: 1.0 };
    o.solver.gradient_tolerance = 1e-12;
    let s = bundle_adjust_with_virtual(&mut rec, &mut tracks, &o).unwrap();
    assert_eq!(s.num_virtual_skipped_near_image_plane, 1);
    assert!(s.final_virtual_rms_px.unwrap() < 1e-6, "{s:?}");
    assert!(s.final_rms_px < 1e-6);
    for (t, x) in tracks.iter().zip(&truth).take(n_free_tracks) {
        assert!((t.xyz - x).norm() < 1e-5, "{} vs {}", t.xyz, x);
    }
}

#[test]
fn bad_inputs_give_clear_errors_or_counts() {
    let gt = synthetic_scene(CameraModelId::SimpleRadial, 5, 30, true, 51);
    // NaN in a point.
    let mut rec = gt.clone();
    rec.points3d.get_mut(&3).unwrap().xyz.x = f64::NAN;
    assert!(matches!(bundle_adjust(&mut rec, &opts(1)), Err(BaError::InvalidReconstruction(_))));
    // Inf in a camera.
    let mut rec = gt.clone();
    rec.cameras.get_mut(&1).unwrap().params[0] = f64::INFINITY;
    let e = bundle_adjust(&mut rec, &opts(1)).unwrap_err();
    assert!(e.to_string().contains("not finite"), "{e}");
    // No observations.
    let mut rec = gt.clone();
    rec.points3d.clear();
    for im in rec.images.values_mut() {
        im.points2d.iter_mut().for_each(|p| p.point3d_id = None);
    }
    assert_eq!(bundle_adjust(&mut rec, &opts(1)), Err(BaError::NoObservations));
    // Everything constant.
    let mut rec = gt.clone();
    let o = BundleAdjustmentOptions {
        refine_focal_length: false,
        refine_extra_params: false,
        refine_rig_from_world: false,
        refine_points3d: false,
        ..opts(1)
    };
    assert_eq!(bundle_adjust(&mut rec, &o), Err(BaError::NothingToOptimize));
    // Every camera constant, points free: solves the points only.
    let mut rec = gt.clone();
    for p in rec.points3d.values_mut() {
        p.xyz.y += 0.01;
    }
    let o = BundleAdjustmentOptions {
        refine_focal_length: false,
        refine_extra_params: false,
        refine_rig_from_world: false,
        ..opts(1)
    };
    let s = bundle_adjust(&mut rec, &o).unwrap();
    assert!(s.final_rms_px < 1e-6 && max_point_error(&rec, &gt) < 1e-6, "{s:?}");
    assert_eq!(rec.cameras, gt.cameras);
    // A camera with all points behind it: skipped and counted; no NaN anywhere.
    let mut rec = gt.clone();
    let p = rec.frames[&4].rig_from_world.unwrap();
    let flip =
        Rigid3::new(UnitQuaternion::from_scaled_axis(Vector3::new(0.0, std::f64::consts::PI, 0.0)), Vector3::zeros())
            * p;
    rec.frames.get_mut(&4).unwrap().rig_from_world = Some(flip);
    let s = bundle_adjust(&mut rec, &opts(1)).unwrap();
    assert_eq!(s.skipped_images, vec![4]);
    assert_eq!(s.num_skipped_observations, 30);
    assert!(s.final_rms_px.is_finite() && s.final_rms_px < 1e-6);
    assert!(rec.points3d.values().all(|p| p.xyz.iter().all(|v| v.is_finite()) && p.error.is_finite()));
    assert_eq!(rec.frames[&4].rig_from_world, Some(flip));
    // Tracks shorter than min_track_length are left out: here all of them.
    let mut rec = gt.clone();
    let o = BundleAdjustmentOptions { min_track_length: 6, ..opts(1) };
    assert_eq!(bundle_adjust(&mut rec, &o), Err(BaError::NoObservations));
    // A failing (plugin) loss stops the solve with its error, leaving the model untouched.
    struct Failing;
    impl RobustLoss for Failing {
        fn evaluate(&self, _: f64) -> Result<[f64; 3], crate::optim::LossError> {
            Err(crate::optim::LossError { loss: "failing".into(), message: "plugin crashed".into() })
        }
        fn describe(&self) -> String {
            "failing".into()
        }
    }
    let mut rec = gt.clone();
    let o = BundleAdjustmentOptions { custom_loss: Some(Arc::new(Failing)), ..opts(1) };
    let e = bundle_adjust(&mut rec, &o).unwrap_err();
    assert!(e.to_string().contains("plugin crashed"), "{e}");
    assert_eq!(rec, gt);
    // Bad option.
    let mut rec = gt.clone();
    let o = BundleAdjustmentOptions { loss: BuiltinLoss { kind: LossKind::Huber, scale: -1.0 }, ..opts(1) };
    assert!(matches!(bundle_adjust(&mut rec, &o), Err(BaError::InvalidOptions(_))));
}

#[test]
fn per_camera_refinement_and_constant_cameras() {
    let gt = synthetic_scene(CameraModelId::SimpleRadial, 6, 40, false, 71);
    let mut rec = gt.clone();
    add_pixel_noise(&mut rec, 0.5, 72);
    let mut o = opts(1);
    o.constant_cameras.insert(2);
    o.camera_refinement
        .insert(3, IntrinsicsRefinement { focal_length: false, principal_point: true, extra_params: false });
    bundle_adjust(&mut rec, &o).unwrap();
    assert_eq!(rec.cameras[&2].params, gt.cameras[&2].params);
    let (c3, g3) = (&rec.cameras[&3].params, &gt.cameras[&3].params);
    assert_eq!((c3[0], c3[3]), (g3[0], g3[3]), "focal and k of camera 3 must stay");
    assert!(c3[1] != g3[1] && c3[2] != g3[2], "principal point of camera 3 must move");
    let (c4, g4) = (&rec.cameras[&4].params, &gt.cameras[&4].params);
    assert!(c4[0] != g4[0] && c4[3] != g4[3] && c4[1] == g4[1], "camera 4 follows the global flags");
}

#[test]
fn gauge_two_cams_fixes_first_frame_and_one_coordinate() {
    let gt = synthetic_scene(CameraModelId::SimplePinhole, 6, 40, true, 61);
    let mut rec = gt.clone();
    add_pixel_noise(&mut rec, 1.0, 62);
    let s = bundle_adjust(&mut rec, &opts(1)).unwrap();
    let f1 = rec.frames[&1].rig_from_world.unwrap();
    let g1 = gt.frames[&1].rig_from_world.unwrap();
    assert_eq!(f1.translation, g1.translation);
    let f2 = rec.frames[&2].rig_from_world.unwrap().translation;
    let g2 = gt.frames[&2].rig_from_world.unwrap().translation;
    let baseline = (g1 * gt.frames[&2].rig_from_world.unwrap().inverse()).translation;
    let dim = baseline.iamax();
    assert_eq!(f2[dim], g2[dim], "{}", s.gauge);
    assert!((f2 - g2).norm() > 0.0);
    // Three points gauge holds three points.
    let mut rec = gt.clone();
    add_pixel_noise(&mut rec, 1.0, 63);
    let o = BundleAdjustmentOptions { gauge: Gauge::ThreePoints, ..opts(1) };
    let s = bundle_adjust(&mut rec, &o).unwrap();
    let unchanged = rec.points3d.iter().filter(|(id, p)| p.xyz == gt.points3d[id].xyz).count();
    assert_eq!(unchanged, 3, "{}", s.gauge);
}

/// `virtual_weight` scales the virtual residuals' cost (Ceres' `ScaledLoss`), so virtual
/// observations that disagree with exact real ones pull a camera less the smaller it is.
#[test]
fn a_lower_virtual_weight_lets_the_real_observations_decide() {
    let gt = synthetic_scene(CameraModelId::SimpleRadial, 6, 50, true, 61);
    let cam = gt.cameras[&1].clone();
    // Virtual tracks seen by camera 3 as if it were rotated 1° about its y axis: they disagree
    // with the (exact) real observations of every camera.
    let tilted = Rigid3 {
        rotation: UnitQuaternion::from_euler_angles(0.0, 1f64.to_radians(), 0.0)
            * gt.cam_from_world(3).unwrap().rotation,
        ..gt.cam_from_world(3).unwrap()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut tracks = Vec::new();
    while tracks.len() < 60 {
        let xyz = Vector3::new(rng.random_range(-2.0..2.0), rng.random_range(-1.0..1.0), rng.random_range(-2.0..2.0));
        let observations: Vec<VirtualObservation> = [2, 3, 4]
            .iter()
            .filter_map(|&i| {
                let pose = if i == 3 { tilted } else { gt.cam_from_world(i).unwrap() };
                let p = pose.transform_point(&xyz);
                (p.z > 0.5)
                    .then(|| cam.img_from_cam_unchecked(&p))
                    .flatten()
                    .map(|xy| VirtualObservation { image_id: i, xy })
            })
            .collect();
        if observations.len() == 3 {
            tracks.push(VirtualTrack::new(xyz, observations));
        }
    }
    let rotation_error_deg = |rec: &Reconstruction| {
        let (a, b) = (rec.cam_from_world(3).unwrap().rotation, gt.cam_from_world(3).unwrap().rotation);
        (a * b.inverse()).angle().to_degrees()
    };
    let solve = |weight: f64| {
        let mut rec = gt.clone();
        let mut t = tracks.clone();
        let o = BundleAdjustmentOptions {
            virtual_loss: BuiltinLoss { kind: LossKind::Trivial, scale: 1.0 },
            virtual_weight: weight,
            ..opts(2)
        };
        let s = bundle_adjust_with_virtual(&mut rec, &mut t, &o).unwrap();
        (s, rotation_error_deg(&rec))
    };
    let (full, error_full) = solve(1.0);
    let (quarter, _) = solve(0.25);
    let (_, error_small) = solve(0.001);
    // At the start the real residuals are 0: the cost is the virtual part alone, times w.
    assert!((quarter.initial_cost - 0.25 * full.initial_cost).abs() < 1e-9 * full.initial_cost, "{quarter:?}");
    assert!(error_full > 0.05, "weight 1 must pull camera 3 towards the tilted stars ({error_full}°)");
    assert!(error_small < 0.02 * error_full, "weight 0.001: {error_small}° vs {error_full}° at weight 1");
    // A weight must be positive and finite.
    let mut rec = gt.clone();
    let bad = BundleAdjustmentOptions { virtual_weight: 0.0, ..opts(1) };
    let e = bundle_adjust_with_virtual(&mut rec, &mut tracks.clone(), &bad).unwrap_err();
    assert!(e.to_string().contains("virtual_weight"), "{e}");
}
