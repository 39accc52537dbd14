//! Model outputs are replaced whole and never overwrite an input by accident (issue #15 item 3):
//! a model write killed at any moment leaves the complete old model or the complete new one;
//! `--output` equal to the input is refused (exit 2) unless `--overwrite`.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Instant;

use gluemap_core::scene::{
    Camera, CameraModelId, Frame, Image, Point2D, Point3D, Reconstruction, Rig, Rigid3, SensorId, TrackElement,
};
use gluemap_interop::model::{read_model, write_model, ModelFormat};
use gluemap_tests::gluemap_binary;
use nalgebra::{UnitQuaternion, Vector2, Vector3};

const FILES: [&str; 5] = ["cameras.bin", "images.bin", "points3D.bin", "rigs.bin", "frames.bin"];

/// A model of `images` images and `points` points seen by 4 images each; `tag` changes the
/// values so two models differ in every file.
fn model(images: u32, points: u32, tag: f64) -> Reconstruction {
    let mut rec = Reconstruction::new();
    rec.cameras.insert(1, Camera::new(1, CameraModelId::SimpleRadial, 500.0 + tag, 640, 480));
    rec.rigs.insert(1, Rig::trivial(1, 1));
    let mut points2d: BTreeMap<u32, Vec<Point2D>> = BTreeMap::new();
    let mut points3d = BTreeMap::new();
    for p in 1..=points {
        let mut track = Vec::new();
        for k in 0..4 {
            let image_id = 1 + (p + k * 7) % images;
            let list = points2d.entry(image_id).or_default();
            track.push(TrackElement { image_id, point2d_idx: list.len() as u32 });
            list.push(Point2D { xy: Vector2::new(p as f64 * 0.01 + tag, k as f64), point3d_id: Some(p as u64) });
        }
        let xyz = Vector3::new(p as f64 * 1e-3, tag, 5.0);
        points3d.insert(p as u64, Point3D { xyz, color: [1, 2, 3], error: 0.5, track });
    }
    for id in 1..=images {
        let pose = Rigid3::new(
            UnitQuaternion::from_euler_angles(0.01 * id as f64, tag, 0.0),
            Vector3::new(id as f64, 0.0, 0.0),
        );
        rec.frames.insert(
            id,
            Frame {
                frame_id: id,
                rig_id: 1,
                rig_from_world: Some(pose),
                data_ids: vec![gluemap_core::scene::DataId { sensor_id: SensorId::camera(1), id: id as u64 }],
            },
        );
        let pts = points2d.remove(&id).unwrap_or_default();
        rec.images.insert(
            id,
            Image { image_id: id, name: format!("{id:05}.png"), camera_id: 1, frame_id: id, points2d: pts },
        );
    }
    rec.points3d = points3d;
    rec
}

fn file_bytes(dir: &Path) -> Option<Vec<Vec<u8>>> {
    FILES.iter().map(|n| std::fs::read(dir.join(n)).ok()).collect()
}

fn hidden_siblings(parent: &Path) -> Vec<String> {
    std::fs::read_dir(parent)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect()
}

#[test]
fn a_killed_model_write_leaves_the_old_or_the_new_model() {
    let tmp = tempfile::tempdir().unwrap();
    let (a_dir, b_dir, out) = (tmp.path().join("a"), tmp.path().join("b"), tmp.path().join("out"));
    // B is read from text, so a convert spends most of its time reading and some writing.
    write_model(&model(400, 60_000, 0.0), &a_dir, ModelFormat::Binary).unwrap();
    write_model(&model(400, 60_000, 1.0), &b_dir, ModelFormat::Text).unwrap();
    let a = file_bytes(&a_dir).unwrap();
    write_model(&read_model(&b_dir).unwrap(), &tmp.path().join("b_bin"), ModelFormat::Binary).unwrap();
    let b = file_bytes(&tmp.path().join("b_bin")).unwrap();
    assert_ne!(a, b);
    let convert = || {
        Command::new(gluemap_binary())
            .args(["model", "convert", "--format", "bin", "--input"])
            .arg(&b_dir)
            .arg("--output")
            .arg(&out)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap()
    };
    // How long one uninterrupted convert takes.
    let t = Instant::now();
    assert!(convert().wait().unwrap().success());
    let full = t.elapsed();
    assert_eq!(file_bytes(&out).unwrap(), b);
    let (mut saw_old, mut saw_new) = (0, 0);
    for k in 0..12u32 {
        // Start from A, kill the convert to B at a point spread over its run time.
        std::fs::remove_dir_all(&out).unwrap();
        std::fs::create_dir(&out).unwrap();
        for (n, bytes) in FILES.iter().zip(&a) {
            std::fs::write(out.join(n), bytes).unwrap();
        }
        let mut child = convert();
        std::thread::sleep(full.mul_f64(0.5 + 0.05 * k as f64));
        let _ = child.kill();
        let _ = child.wait();
        let now = file_bytes(&out).expect("the output folder must hold a complete model after a kill");
        if now == a {
            saw_old += 1;
        } else if now == b {
            saw_new += 1;
        } else {
            panic!("kill {k}: the output is a mix of the old and the new model");
        }
        // Only the temporary sibling of the killed process may remain; it is not the output.
        for name in hidden_siblings(tmp.path()) {
            assert!(name.starts_with(".out.tmp-") || name.starts_with(".out.old-"), "unexpected {name}");
        }
        assert_eq!(std::fs::read_dir(&out).unwrap().count(), 5);
    }
    eprintln!("one convert {full:?}: {saw_old} kills left the old model, {saw_new} the new one");
    assert!(saw_old + saw_new == 12);
}

#[test]
fn output_equal_to_input_is_refused_unless_overwrite() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("m");
    write_model(&model(6, 50, 0.0), &dir, ModelFormat::Binary).unwrap();
    let before = file_bytes(&dir).unwrap();
    let run = |args: &[&str]| Command::new(gluemap_binary()).args(args).output().unwrap();
    let d = dir.to_str().unwrap();
    let same = tmp.path().join("x/../m");
    std::fs::create_dir(tmp.path().join("x")).unwrap();
    for args in [
        vec!["model", "convert", "--input", d, "--output", d, "--format", "bin"],
        vec!["model", "convert", "--input", d, "--output", same.to_str().unwrap(), "--format", "bin"],
        vec!["bundle-adjust", "--input", d, "--output", d, "--max-iterations", "2"],
    ] {
        let out = run(&args);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("is the input model") && err.contains("--overwrite"), "{err}");
        assert_eq!(file_bytes(&dir).unwrap(), before, "{args:?} changed the input");
    }
    // The other format beside the input is no overwrite: the binary files stay.
    let out = run(&["model", "convert", "--input", d, "--output", d, "--format", "txt"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(file_bytes(&dir).unwrap(), before);
    assert!(dir.join("points3D.txt").is_file());
    // With --overwrite the input is replaced, by a complete model.
    let out = run(&["bundle-adjust", "--input", d, "--output", d, "--max-iterations", "2", "--overwrite"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let after = read_model(&dir).unwrap();
    assert_eq!(after.images.len(), 6);
    assert!(dir.join("points3D.txt").is_file(), "files of the other format are carried along");
    assert!(hidden_siblings(tmp.path()).is_empty(), "{:?}", hidden_siblings(tmp.path()));
}
