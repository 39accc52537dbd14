//! Bundle adjustment held to pycolmap 4.2.1 (Ceres): the same seeded synthetic problem
//! (`tests/python/ba_reference.py`) solved by both with the same (default) options must reach
//! the same optimum — final RMS within 0.1% and the same cameras, poses and points (both use
//! COLMAP's TWO_CAMS_FROM_WORLD gauge, so the optimum is unique).

use gluemap_core::optim::bundle_adjustment::{bundle_adjust, BundleAdjustmentOptions};
use gluemap_core::optim::{BuiltinLoss, LossKind, TerminationType};
use gluemap_core::scene::{Camera, CameraModelId, Image, Point2D, Point3D, Reconstruction, Rigid3, TrackElement};
use gluemap_tests::{python_script, require_pycolmap, run_python};
use nalgebra::{Vector2, Vector3};
use serde_json::Value;

fn f(v: &Value) -> f64 {
    v.as_f64().expect("number")
}

fn model_from_json(m: &Value) -> Reconstruction {
    let mut rec = Reconstruction::new();
    for c in m["cameras"].as_array().unwrap() {
        let model: CameraModelId = c["model"].as_str().unwrap().parse().unwrap();
        let id = c["id"].as_u64().unwrap() as u32;
        let mut cam = Camera::new(id, model, 1.0, c["width"].as_u64().unwrap(), c["height"].as_u64().unwrap());
        cam.params = c["params"].as_array().unwrap().iter().map(f).collect();
        rec.cameras.insert(id, cam);
    }
    for im in m["images"].as_array().unwrap() {
        let id = im["id"].as_u64().unwrap() as u32;
        let q: Vec<f64> = im["q"].as_array().unwrap().iter().map(f).collect();
        let t: Vec<f64> = im["t"].as_array().unwrap().iter().map(f).collect();
        let points2d = im["points2d"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| {
                let p = p.as_array().unwrap();
                let pid = p[2].as_i64().unwrap();
                Point2D { xy: Vector2::new(f(&p[0]), f(&p[1])), point3d_id: (pid >= 0).then_some(pid as u64) }
            })
            .collect();
        let image = Image {
            image_id: id,
            name: format!("{id}"),
            camera_id: im["camera_id"].as_u64().unwrap() as u32,
            frame_id: 0,
            points2d,
        };
        rec.add_image_with_trivial_frame(
            image,
            Some(Rigid3::from_colmap([q[0], q[1], q[2], q[3]], [t[0], t[1], t[2]])),
        );
    }
    for p in m["points"].as_array().unwrap() {
        let xyz: Vec<f64> = p["xyz"].as_array().unwrap().iter().map(f).collect();
        let track = p["track"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| TrackElement {
                image_id: e[0].as_u64().unwrap() as u32,
                point2d_idx: e[1].as_u64().unwrap() as u32,
            })
            .collect();
        rec.points3d.insert(
            p["id"].as_u64().unwrap(),
            Point3D { xyz: Vector3::new(xyz[0], xyz[1], xyz[2]), color: [0; 3], error: -1.0, track },
        );
    }
    rec.check_consistency().unwrap();
    rec
}

/// RMS over all observations (failed projection = 0), the same definition for both results.
fn rms(rec: &Reconstruction) -> f64 {
    let mut sum = 0.0;
    let mut n = 0;
    for p in rec.points3d.values() {
        for t in &p.track {
            let im = &rec.images[&t.image_id];
            let cam = &rec.cameras[&im.camera_id];
            if let Some(xy) = cam.img_from_world(&rec.cam_from_world(t.image_id).unwrap(), &p.xyz) {
                sum += (xy - im.points2d[t.point2d_idx as usize].xy).norm_squared();
            }
            n += 1;
        }
    }
    (sum / n as f64).sqrt()
}

fn check(model: &str, seed: u32, loss: &str) {
    let Some(py) = require_pycolmap("ba_pycolmap") else { return };
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ref.json");
    run_python(&py, &python_script("ba_reference.py"), &[model, &seed.to_string(), loss, out.to_str().unwrap()]);
    let v: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let mut ours = model_from_json(&v["problem"]);
    let ceres = model_from_json(&v["ceres"]);
    let initial = rms(&ours);
    let options = BundleAdjustmentOptions {
        loss: BuiltinLoss { kind: loss.parse::<LossKind>().unwrap(), scale: 1.0 },
        num_threads: Some(2),
        ..Default::default()
    };
    let s = bundle_adjust(&mut ours, &options).unwrap();
    assert_eq!(s.termination, TerminationType::Convergence, "{}", s.message);
    let (r_ours, r_ceres) = (rms(&ours), rms(&ceres));
    eprintln!("{model} seed {seed} {loss}: initial {initial:.6} px, ours {r_ours:.9} px ({} iterations), ceres {r_ceres:.9} px", s.iterations);
    assert!(initial > 2.0 * r_ceres, "problem not perturbed enough");
    assert!((r_ours / r_ceres - 1.0).abs() < 1e-3, "{model}: final RMS {r_ours} vs Ceres {r_ceres}");
    for (id, c) in &ours.cameras {
        for (a, b) in c.params.iter().zip(&ceres.cameras[id].params) {
            assert!(
                (a - b).abs() <= 1e-4 * b.abs().max(1e-2),
                "{model} camera {id}: {:?} vs {:?}",
                c.params,
                ceres.cameras[id].params
            );
        }
    }
    let max_dp = ours.points3d.iter().map(|(id, p)| (p.xyz - ceres.points3d[id].xyz).norm()).fold(0.0, f64::max);
    assert!(max_dp < 1e-4, "{model}: points differ by up to {max_dp}");
    for id in ours.registered_image_ids() {
        let (a, b) = (ours.cam_from_world(id).unwrap(), ceres.cam_from_world(id).unwrap());
        assert!(
            (a.translation - b.translation).norm() < 1e-4 && a.rotation.angle_to(&b.rotation) < 1e-6,
            "{model} image {id}"
        );
    }
}

#[test]
fn simple_radial_trivial_loss_matches_ceres() {
    check("SIMPLE_RADIAL", 1, "trivial");
}

#[test]
fn opencv_huber_matches_ceres() {
    check("OPENCV", 3, "huber");
}

#[test]
fn pinhole_cauchy_matches_ceres() {
    check("PINHOLE", 5, "cauchy");
}
