//! Tests of [`evaluate`] on small synthetic reconstructions.

use nalgebra::{UnitQuaternion, Vector3};

use super::*;
use crate::scene::{Camera, CameraModelId, Image, Sim3};

/// `n` cameras on a rising spiral looking roughly at the origin, named `img_<k>.jpg`, ids from
/// `first_id`. `None` poses leave the image unregistered.
fn model(poses: &[(String, Option<Rigid3>)], first_id: u32) -> Reconstruction {
    let mut rec = Reconstruction::new();
    rec.cameras.insert(1, Camera::new(1, CameraModelId::Pinhole, 500.0, 640, 480));
    for (k, (name, pose)) in poses.iter().enumerate() {
        let image =
            Image { image_id: first_id + k as u32, name: name.clone(), camera_id: 1, frame_id: 0, points2d: vec![] };
        rec.add_image_with_trivial_frame(image, *pose);
    }
    rec
}

fn spiral(n: usize) -> Vec<(String, Option<Rigid3>)> {
    (0..n)
        .map(|k| {
            let a = k as f64 * 0.5;
            let r = UnitQuaternion::from_euler_angles(0.05 * k as f64, -a, 0.02);
            let c = Vector3::new(4.0 * a.sin(), 0.2 * k as f64, -4.0 * a.cos());
            (format!("img_{k:02}.jpg"), Some(Rigid3::new(r, -(r * c))))
        })
        .collect()
}

fn thresholds() -> Vec<f64> {
    vec![1.0, 3.0, 5.0, 30.0]
}

#[test]
fn gt_against_itself_is_perfect_for_every_protocol() {
    let gt = model(&spiral(7), 1);
    for p in Protocol::ALL {
        let r = evaluate(&gt, &gt, p, &thresholds()).unwrap();
        assert_eq!((r.registered, r.total), (7, 7));
        for &(t, a) in &r.auc {
            assert!((a - 100.0).abs() < 1e-9, "{p} AUC@{t} = {a}");
        }
        let ate = r.ate.as_ref().unwrap();
        assert!(ate.position_rmse < 1e-12 && ate.rotation_rmse_deg < 1e-6, "{ate:?}");
    }
    assert_eq!(evaluate(&gt, &gt, Protocol::Colmap, &[1.0]).unwrap().n_pairs, 21);
    assert_eq!(evaluate(&gt, &gt, Protocol::ColmapStep, &[1.0]).unwrap().n_pairs, 21);
    assert_eq!(evaluate(&gt, &gt, Protocol::Vggt, &[1.0]).unwrap().n_pairs, 21);
    assert_eq!(evaluate(&gt, &gt, Protocol::GluemapRef, &[1.0]).unwrap().n_pairs, 49);
}

#[test]
fn a_similarity_transformed_estimate_with_other_ids_is_perfect() {
    let gt = model(&spiral(6), 1);
    let s = Sim3 {
        scale: 0.03,
        rotation: UnitQuaternion::from_euler_angles(2.0, -0.7, 0.3),
        translation: Vector3::new(100.0, -5.0, 7.0),
    };
    // Reversed order and different ids: matching is by name.
    let mut poses: Vec<_> =
        spiral(6).into_iter().map(|(n, p)| (n, p.map(|p| s.transform_cam_from_world(&p)))).collect();
    poses.reverse();
    let est = model(&poses, 100);
    for p in Protocol::ALL {
        let r = evaluate(&gt, &est, p, &thresholds()).unwrap();
        assert!(r.auc.iter().all(|&(_, a)| (a - 100.0).abs() < 1e-6), "{p}: {:?}", r.auc);
        let ate = r.ate.unwrap();
        assert!((ate.gt_from_est.scale - 1.0 / 0.03).abs() < 1e-8);
        assert!(ate.position_rmse < 1e-9);
    }
}

#[test]
fn unregistered_images_are_penalised_only_by_colmap() {
    let gt = model(&spiral(4), 1);
    let mut poses = spiral(4);
    poses[2].1 = None;
    let est = model(&poses, 1);
    // colmap: 3 of 6 pairs involve the unregistered image and score 180° → AUC 50.
    let r = evaluate(&gt, &est, Protocol::Colmap, &thresholds()).unwrap();
    assert_eq!((r.registered, r.total, r.n_pairs), (3, 4, 6));
    assert!(r.auc.iter().all(|&(_, a)| (a - 50.0).abs() < 1e-9), "{:?}", r.auc);
    // An image missing from the estimate altogether counts the same.
    let est_missing = model(&[poses[0].clone(), poses[1].clone(), poses[3].clone()], 1);
    let r2 = evaluate(&gt, &est_missing, Protocol::Colmap, &thresholds()).unwrap();
    assert_eq!(r2.auc, r.auc);
    assert_eq!(r2.registered, 3);
    // vggt: 3 pairs among the registered images, all perfect.
    let r = evaluate(&gt, &est, Protocol::Vggt, &thresholds()).unwrap();
    assert_eq!((r.registered, r.total, r.n_pairs), (3, 4, 3));
    assert!(r.auc.iter().all(|&(_, a)| (a - 100.0).abs() < 1e-9));
    // gluemap-ref: 3² ordered pairs, all perfect.
    let r = evaluate(&gt, &est, Protocol::GluemapRef, &thresholds()).unwrap();
    assert_eq!((r.registered, r.total, r.n_pairs), (3, 4, 9));
    assert!(r.auc.iter().all(|&(_, a)| (a - 100.0).abs() < 1e-9));
}

#[test]
fn estimate_with_no_registered_image_scores_zero() {
    let gt = model(&spiral(5), 1);
    let est = model(&spiral(5).into_iter().map(|(n, _)| (n, None)).collect::<Vec<_>>(), 1);
    for p in Protocol::ALL {
        let r = evaluate(&gt, &est, p, &thresholds()).unwrap();
        assert_eq!(r.registered, 0);
        assert!(r.auc.iter().all(|&(_, a)| a == 0.0), "{p}: {:?}", r.auc);
        assert!(r.ate.is_none());
        assert_eq!(r.ate_error, Some(UmeyamaError::TooFewPoints(0)));
    }
}

#[test]
fn one_rotated_camera_gives_the_expected_aucs() {
    // Rotate camera 0 by 2.5° about its centre: its 4 pairs (of 10) have error 2.5°, the rest 0
    // (in the colmap protocol the baseline of (0, j) is seen from camera j, so it is unchanged;
    // in vggt it is seen from camera 0 and turns by at most 2.5°).
    let gt = model(&spiral(5), 1);
    let mut poses = spiral(5);
    let p0 = poses[0].1.unwrap();
    let d = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 2.5f64.to_radians());
    let r0 = d * p0.rotation;
    poses[0].1 = Some(Rigid3::new(r0, -(r0 * p0.center())));
    let est = model(&poses, 1);
    // colmap-step: the step function, 6/10 on [0, 2.5) and 1 after.
    let r = evaluate(&gt, &est, Protocol::ColmapStep, &[1.0, 3.0, 5.0]).unwrap();
    let step = |t: f64| 100.0 * (6.0 * t + 4.0 * (t - 2.5).max(0.0)) / (10.0 * t);
    for (t, a) in r.auc {
        assert!((a - step(t)).abs() < 1e-6, "step AUC@{t} = {a}, expected {}", step(t));
    }
    // colmap (COLMAP's compute_auc): the polyline (0,0) (0,…) (0,0.6) (2.5,0.7) … (2.5,1.0)
    // (t,1.0): below 2.5 it is 0.6 (t = 1 → 60 %); at t ≥ 2.5 the rise from 0.6 to 1.0 is
    // one vertical jump at 2.5 except for the first step, a trapezoid from (0, 0.6) to
    // (2.5, 0.7): area = 2.5 · 0.65 + (t − 2.5) → t = 3: 2.125 / 3, t = 5: 4.125 / 5 — the step
    // value plus 100 · 2.5 / (2 · 10 · t).
    let r = evaluate(&gt, &est, Protocol::Colmap, &[1.0, 3.0, 5.0]).unwrap();
    let colmap = [(1.0, 60.0), (3.0, 100.0 * 2.125 / 3.0), (5.0, 100.0 * 4.125 / 5.0)];
    for ((t, a), (t_expected, expected)) in r.auc.iter().zip(colmap) {
        assert_eq!(*t, t_expected);
        assert!((a - expected).abs() < 1e-6, "AUC@{t} = {a}, expected {expected}");
        assert!((a - step(*t) - if *t >= 2.5 { 100.0 * 2.5 / (20.0 * t) } else { 0.0 }).abs() < 1e-6);
    }
    assert!((r.median_rotation_error_deg.unwrap() - 0.0).abs() < 1e-9);
    // vggt: the 4 pairs at 2.5° fall in bin [2, 3): cumsum [0.6, 0.6, 1.0].
    let r = evaluate(&gt, &est, Protocol::Vggt, &[1.0, 3.0]).unwrap();
    assert!((r.auc[0].1 - 60.0).abs() < 1e-9, "{:?}", r.auc);
    assert!((r.auc[1].1 - 100.0 * (0.6 + 0.6 + 1.0) / 3.0).abs() < 1e-9, "{:?}", r.auc);
    // gluemap-ref: 25 entries: 5 self pairs + 12 others at 0, 8 at 2.5°.
    // At t = 5: x = [0, 0…, 2.5…, 5], recall 17/25 up to 2.5 then 1 → area = 2.5·(17/25 + 1)/2 + 2.5.
    let r = evaluate(&gt, &est, Protocol::GluemapRef, &[5.0]).unwrap();
    assert_eq!(r.n_pairs, 25);
    let area = 2.5 * (17.0 / 25.0 + 1.0) / 2.0 + 2.5;
    assert!((r.auc[0].1 - 100.0 * area / 5.0).abs() < 1e-6, "{:?}", r.auc);
}

#[test]
fn invalid_inputs_are_errors() {
    let gt = model(&spiral(4), 1);
    assert_eq!(
        evaluate(&gt, &gt, Protocol::Colmap, &[1.0, 0.0]).unwrap_err(),
        EvalError::InvalidThreshold { index: 1, value: 0.0 }
    );
    assert!(matches!(
        evaluate(&gt, &gt, Protocol::Colmap, &[f64::NAN]),
        Err(EvalError::InvalidThreshold { index: 0, .. })
    ));
    assert_eq!(
        evaluate(&gt, &gt, Protocol::Colmap, &[3.0, 3.0]).unwrap_err(),
        EvalError::DuplicateThreshold { index: 1, value: 3.0 }
    );
    assert_eq!(
        evaluate(&gt, &gt, Protocol::Vggt, &[2.5]).unwrap_err(),
        EvalError::NonIntegerThreshold { index: 0, value: 2.5 }
    );
    // 2.5° is fine for the other protocols.
    assert!(evaluate(&gt, &gt, Protocol::Colmap, &[2.5]).is_ok());
    assert!(evaluate(&gt, &gt, Protocol::GluemapRef, &[2.5]).is_ok());

    let mut dup = spiral(4);
    dup[3].0 = dup[1].0.clone();
    let est = model(&dup, 1);
    assert_eq!(
        evaluate(&gt, &est, Protocol::Colmap, &[1.0]).unwrap_err(),
        EvalError::DuplicateImageName { model: Model::Estimate, name: "img_01.jpg".into(), first_id: 2, second_id: 4 }
    );
    assert!(matches!(
        evaluate(&est, &gt, Protocol::Colmap, &[1.0]),
        Err(EvalError::DuplicateImageName { model: Model::GroundTruth, .. })
    ));

    let one = model(&spiral(1), 1);
    assert_eq!(
        evaluate(&one, &one, Protocol::Colmap, &[1.0]).unwrap_err(),
        EvalError::TooFewGroundTruthImages { registered: 1 }
    );

    let mut nan = spiral(4);
    nan[2].1.as_mut().unwrap().translation.x = f64::NAN;
    let est = model(&nan, 1);
    assert!(matches!(
        evaluate(&gt, &est, Protocol::Vggt, &[1.0]),
        Err(EvalError::NonFinitePose { model: Model::Estimate, image_id: 3, .. })
    ));
}

#[test]
fn two_common_images_give_no_ate_but_an_auc() {
    let gt = model(&spiral(4), 1);
    let mut poses = spiral(4);
    poses[0].1 = None;
    poses[1].1 = None;
    let est = model(&poses, 1);
    let r = evaluate(&gt, &est, Protocol::Vggt, &[5.0]).unwrap();
    assert_eq!(r.n_pairs, 1);
    assert!((r.auc[0].1 - 100.0).abs() < 1e-9);
    assert_eq!(r.ate_error, Some(UmeyamaError::TooFewPoints(2)));
    let json = r.to_json();
    assert_eq!(json["registered"], 2);
    assert_eq!(json["total"], 4);
    assert_eq!(json["protocol"], "vggt");
    assert!(json["ate"].is_null());
}

/// `spiral(n)` split by image index into components, each moved by its own similarity (own
/// gauge), keeping only the images listed for it.
fn components_of(n: usize, groups: &[&[usize]]) -> Vec<Reconstruction> {
    let poses = spiral(n);
    groups
        .iter()
        .enumerate()
        .map(|(g, members)| {
            let s = Sim3 {
                scale: 0.5 + g as f64,
                rotation: UnitQuaternion::from_euler_angles(0.3 * g as f64, 1.0 + g as f64, -0.2),
                translation: Vector3::new(10.0 * g as f64, 3.0, -1.0),
            };
            let sub: Vec<_> = members
                .iter()
                .map(|&k| (poses[k].0.clone(), poses[k].1.map(|p| s.transform_cam_from_world(&p))))
                .collect();
            model(&sub, 1 + 100 * g as u32)
        })
        .collect()
}

#[test]
fn one_component_is_the_single_model_evaluation() {
    let gt = model(&spiral(6), 1);
    let comps = components_of(6, &[&[0, 1, 2, 4]]);
    for p in Protocol::ALL {
        let single = evaluate(&gt, &comps[0], p, &thresholds()).unwrap();
        let multi = evaluate_components(&gt, &comps, p, &thresholds()).unwrap();
        assert_eq!(single, multi, "{p}");
        assert_eq!((multi.components, multi.largest_component), (1, 4));
    }
}

#[test]
fn pairs_across_components_score_180() {
    // 6 images in two perfect components {0, 1, 2} and {3, 4}; image 5 unregistered.
    // 15 pairs: 3 + 1 within components at 0°, the other 11 at 180°.
    let gt = model(&spiral(6), 1);
    let comps = components_of(6, &[&[0, 1, 2], &[3, 4]]);
    let r = evaluate_components(&gt, &comps, Protocol::Colmap, &thresholds()).unwrap();
    assert_eq!((r.registered, r.total, r.n_pairs), (5, 6, 15));
    assert_eq!((r.components, r.largest_component), (2, 3));
    for &(t, a) in &r.auc {
        assert!((a - 100.0 * 4.0 / 15.0).abs() < 1e-9, "AUC@{t} = {a}");
    }
    // Merged naively into one model (one gauge) the cross pairs would not all be 180°; a
    // single model of only the first component gives 3 good pairs.
    let first = evaluate(&gt, &comps[0], Protocol::Colmap, &thresholds()).unwrap();
    assert!((first.auc[0].1 - 100.0 * 3.0 / 15.0).abs() < 1e-9);
    // vggt / gluemap-ref and the ATE use the component with the most GT images: {0, 1, 2}.
    let v = evaluate_components(&gt, &comps, Protocol::Vggt, &[1.0]).unwrap();
    assert_eq!((v.registered, v.n_pairs), (5, 3));
    assert_eq!(v.ate.as_ref().map(|a| a.n_images), Some(3));
    let g = evaluate_components(&gt, &comps, Protocol::GluemapRef, &[1.0]).unwrap();
    assert_eq!(g.n_pairs, 9);
    let json = r.to_json();
    assert_eq!(json["components"], 2);
    assert_eq!(json["largest_component"], 3);
    assert!(r.to_string().contains("2 components (largest 3 images)"), "{r}");
}

#[test]
fn an_image_in_two_components_counts_once_per_shared_component() {
    // Image 2 is in both {0, 1, 2} and {2, 3}; a pair gets one entry per component holding
    // both its images. Pairs: (0,1) (0,2) (1,2) in A, (2,3) in B: 4 good
    // entries; (0,3) (1,3) across: 2 × 180°. n = 6, registered 4 (union of names).
    let gt = model(&spiral(4), 1);
    let comps = components_of(4, &[&[0, 1, 2], &[2, 3]]);
    let r = evaluate_components(&gt, &comps, Protocol::Colmap, &[1.0]).unwrap();
    assert_eq!((r.registered, r.n_pairs), (4, 6));
    assert!((r.auc[0].1 - 100.0 * 4.0 / 6.0).abs() < 1e-9);
    // The same pair in two components gives two entries.
    let twice = components_of(4, &[&[0, 1, 2, 3], &[0, 1]]);
    let r = evaluate_components(&gt, &twice, Protocol::Colmap, &[1.0]).unwrap();
    assert_eq!((r.registered, r.n_pairs, r.components, r.largest_component), (4, 7, 2, 4));
    assert!((r.auc[0].1 - 100.0).abs() < 1e-9);
}

#[test]
fn no_components_register_nothing() {
    let gt = model(&spiral(4), 1);
    let r = evaluate_components(&gt, &[], Protocol::Colmap, &[1.0, 5.0]).unwrap();
    assert_eq!((r.registered, r.total, r.n_pairs, r.components, r.largest_component), (0, 4, 6, 0, 0));
    assert!(r.auc.iter().all(|&(_, a)| a == 0.0));
    assert!(r.ate.is_none());
    let v = evaluate_components(&gt, &[], Protocol::Vggt, &[1.0]).unwrap();
    assert_eq!((v.registered, v.n_pairs), (0, 0));
}
