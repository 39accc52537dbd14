//! Unit tests of model assembly, validation and atomic writing (format details are tested
//! beside the binary and text modules; pycolmap cross-checks live in
//! `tests/tests/colmap_model_roundtrip.rs`).

use super::*;
use gluemap_core::scene::{CameraModelId, TrackElement};
use nalgebra::{UnitQuaternion, Vector2, Vector3};

/// Two cameras in one rig (camera 2 offset), two frames, one unregistered single-camera
/// frame, and points observed in the registered images.
fn sample() -> Reconstruction {
    let mut rec = Reconstruction::new();
    rec.cameras.insert(1, Camera::new(1, CameraModelId::OpenCv, 500.0, 640, 480));
    rec.cameras.insert(2, Camera::new(2, CameraModelId::SimpleRadial, 400.0, 320, 240));
    rec.cameras.insert(3, Camera::new(3, CameraModelId::Pinhole, 300.0, 100, 100));
    let sensor_from_rig =
        Rigid3::new(UnitQuaternion::from_euler_angles(0.01, 0.2, -0.05), Vector3::new(0.1, 0.0, 0.02));
    rec.rigs.insert(
        1,
        Rig {
            rig_id: 1,
            ref_sensor_id: SensorId::camera(1),
            non_ref_sensors: vec![(SensorId::camera(2), Some(sensor_from_rig))],
        },
    );
    rec.rigs.insert(3, Rig::trivial(3, 3));
    let mut next_image = 1;
    for fid in 1..=2u32 {
        let pose = Rigid3::new(
            UnitQuaternion::from_euler_angles(0.1 * fid as f64, -0.3, 0.7),
            Vector3::new(fid as f64, 0.5, 3.0),
        );
        let mut data_ids = Vec::new();
        for cam in [2u32, 1] {
            let image_id = next_image;
            next_image += 1;
            data_ids.push(DataId { sensor_id: SensorId::camera(cam), id: image_id as u64 });
            rec.images.insert(
                image_id,
                Image {
                    image_id,
                    name: format!("cam{cam}/f{fid}.png"),
                    camera_id: cam,
                    frame_id: fid,
                    points2d: vec![
                        Point2D { xy: Vector2::new(10.5, 20.25), point3d_id: None },
                        Point2D { xy: Vector2::new(0.1, 0.2), point3d_id: None },
                    ],
                },
            );
        }
        rec.frames.insert(fid, Frame { frame_id: fid, rig_id: 1, rig_from_world: Some(pose), data_ids });
    }
    rec.frames.insert(
        9,
        Frame {
            frame_id: 9,
            rig_id: 3,
            rig_from_world: None,
            data_ids: vec![DataId { sensor_id: SensorId::camera(3), id: 9 }],
        },
    );
    rec.images.insert(9, Image { image_id: 9, name: "unreg.png".into(), camera_id: 3, frame_id: 9, points2d: vec![] });
    for (pid, obs) in [(5u64, vec![(1u32, 1u32), (2, 1), (4, 0)]), (8, vec![(3, 0), (1, 0)])] {
        let track: Vec<TrackElement> = obs.iter().map(|&(i, k)| TrackElement { image_id: i, point2d_idx: k }).collect();
        for t in &track {
            rec.images.get_mut(&t.image_id).unwrap().points2d[t.point2d_idx as usize].point3d_id = Some(pid);
        }
        rec.points3d.insert(pid, Point3D { xyz: Vector3::new(0.1, -2.0, 7.5), color: [1, 2, 250], error: 0.75, track });
    }
    rec.points3d.insert(11, Point3D { xyz: Vector3::new(1.0, 1.0, 1.0), color: [0, 0, 0], error: -1.0, track: vec![] });
    rec.check_consistency().unwrap();
    rec
}

/// The model as COLMAP stores it: without the unregistered frame and its image.
fn expected_after_roundtrip(rec: &Reconstruction) -> Reconstruction {
    let mut want = rec.clone();
    want.frames.remove(&9);
    want.images.remove(&9);
    // COLMAP keeps data ids and non-reference sensors in sorted containers.
    for f in want.frames.values_mut() {
        f.data_ids.sort();
    }
    for r in want.rigs.values_mut() {
        r.non_ref_sensors.sort_by_key(|(s, _)| *s);
    }
    want
}

#[test]
fn binary_and_text_roundtrip() {
    let rec = sample();
    for format in [ModelFormat::Binary, ModelFormat::Text] {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("nested/model");
        write_model(&rec, &out, format).unwrap();
        let back = read_model(&out).unwrap();
        assert_eq!(back, expected_after_roundtrip(&rec), "{format:?}");
        // No temporaries left behind.
        let names: Vec<String> =
            std::fs::read_dir(&out).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
        assert_eq!(names.len(), 5, "{names:?}");
        assert!(names.iter().all(|n| !n.starts_with('.')), "{names:?}");
    }
}

#[test]
fn images_are_written_with_colmap_pose_and_order() {
    let rec = sample();
    let reg = registered_images(&rec).unwrap();
    // Frame 1 holds images 1 (camera 2) and 2 (camera 1): sorted data ids put camera 1 first.
    let ids: Vec<ImageId> = reg.iter().map(|(im, _)| im.image_id).collect();
    assert_eq!(ids, vec![2, 1, 4, 3]);
    // Reference sensor: the frame pose exactly; other sensor: COLMAP's composition.
    let frame1 = rec.frames[&1].rig_from_world.unwrap();
    assert_eq!(reg[0].1, frame1);
    let sensor = rec.rigs[&1].non_ref_sensors[0].1.unwrap();
    assert_eq!(reg[1].1, compose_colmap(&sensor, &frame1));
    assert_eq!(colmap_cam_from_world(&rec, 1), Some(reg[1].1));
    assert_eq!(colmap_cam_from_world(&rec, 9), None);
}

#[test]
fn legacy_layout_creates_trivial_rigs_and_frames() {
    let rec = sample();
    for format in [ModelFormat::Binary, ModelFormat::Text] {
        let dir = tempfile::tempdir().unwrap();
        write_model(&rec, dir.path(), format).unwrap();
        let ext = format.ext();
        std::fs::remove_file(dir.path().join(format!("rigs.{ext}"))).unwrap();
        std::fs::remove_file(dir.path().join(format!("frames.{ext}"))).unwrap();
        let back = read_model(dir.path()).unwrap();
        // One rig per camera (also the unused camera 3), rig id = camera id.
        assert_eq!(back.rigs.keys().copied().collect::<Vec<_>>(), vec![1, 2, 3]);
        assert!(back
            .rigs
            .values()
            .all(|r| r.non_ref_sensors.is_empty() && r.ref_sensor_id == SensorId::camera(r.rig_id)));
        // One frame per registered image, frame id = image id, pose = stored cam_from_world.
        assert_eq!(back.frames.keys().copied().collect::<Vec<_>>(), vec![1, 2, 3, 4]);
        for (id, im) in &back.images {
            assert_eq!(im.frame_id, *id);
            let f = &back.frames[id];
            assert_eq!(f.rig_id, im.camera_id);
            assert_eq!(f.rig_from_world, colmap_cam_from_world(&rec, *id));
        }
    }
}

#[test]
fn partial_4x_layout_is_rejected() {
    let rec = sample();
    let dir = tempfile::tempdir().unwrap();
    write_model(&rec, dir.path(), ModelFormat::Binary).unwrap();
    std::fs::remove_file(dir.path().join("frames.bin")).unwrap();
    let e = read_model(dir.path()).unwrap_err();
    assert!(matches!(e.kind(), Some(ErrorKind::ImageWithoutFrame { hint, .. }) if !hint.is_empty()), "{e}");
    assert!(e.to_string().contains("images.bin"), "{e}");
}

#[test]
fn directory_errors() {
    let dir = tempfile::tempdir().unwrap();
    assert!(matches!(read_model(&dir.path().join("nope")), Err(ModelError::MissingDir(_))));
    assert!(matches!(read_model(dir.path()), Err(ModelError::NoModel(_))));
    let file = dir.path().join("f");
    std::fs::write(&file, b"x").unwrap();
    assert!(matches!(read_model(&file), Err(ModelError::NotADir(_))));
    std::fs::write(dir.path().join("cameras.bin"), 0u64.to_le_bytes()).unwrap();
    let e = read_model(dir.path()).unwrap_err();
    assert!(
        matches!(&e, ModelError::MissingFile(p) if p.ends_with("images.bin") || p.ends_with("points3D.bin")),
        "{e}"
    );
}

#[test]
fn truncated_file_names_path_and_offset() {
    let rec = sample();
    let dir = tempfile::tempdir().unwrap();
    write_model(&rec, dir.path(), ModelFormat::Binary).unwrap();
    let p = dir.path().join("points3D.bin");
    let bytes = std::fs::read(&p).unwrap();
    std::fs::write(&p, &bytes[..bytes.len() - 5]).unwrap();
    let e = read_model(dir.path()).unwrap_err();
    match &e {
        ModelError::Binary { file, offset, kind: ErrorKind::Truncated { .. } } => {
            assert_eq!(file, &p);
            assert!(*offset > 0 && *offset < bytes.len() as u64);
        }
        other => panic!("{other:?}"),
    }
    assert!(e.to_string().contains("points3D.bin: byte "), "{e}");
}

#[test]
fn text_errors_name_line() {
    let rec = sample();
    let dir = tempfile::tempdir().unwrap();
    write_model(&rec, dir.path(), ModelFormat::Text).unwrap();
    let p = dir.path().join("cameras.txt");
    let mut s = std::fs::read_to_string(&p).unwrap();
    s.push_str("7 PINHOLE 1 1 1 1\n");
    std::fs::write(&p, s).unwrap();
    let e = read_model(dir.path()).unwrap_err();
    assert!(matches!(&e, ModelError::Text { line: 7, kind: ErrorKind::WrongParamCount { .. }, .. }), "{e:?}");
    assert!(e.to_string().contains("cameras.txt:7:"), "{e}");
}

#[test]
fn dangling_references_are_inconsistent() {
    let rec = sample();
    let dir = tempfile::tempdir().unwrap();
    write_model(&rec, dir.path(), ModelFormat::Text).unwrap();
    // A track element pointing at a missing image and one whose point2D does not link back.
    let p = dir.path().join("points3D.txt");
    let s = std::fs::read_to_string(&p).unwrap().replace("\n11 1 1 1 0 0 0 -1 \n", "\n11 1 1 1 0 0 0 -1 77 0 2 0\n");
    std::fs::write(&p, s).unwrap();
    let e = read_model(dir.path()).unwrap_err();
    match &e {
        ModelError::Inconsistent { errors, .. } => {
            use gluemap_core::scene::ConsistencyError as C;
            assert!(errors.iter().any(|e| matches!(e, C::TrackMissingImage { image_id: 77, .. })), "{errors:?}");
            assert!(errors.iter().any(|e| matches!(e, C::TrackLinkMismatch { point3d_id: 11, .. })), "{errors:?}");
        }
        other => panic!("{other:?}"),
    }
    // A point2D referring to a missing point3D.
    write_model(&rec, dir.path(), ModelFormat::Text).unwrap();
    let p = dir.path().join("images.txt");
    let s = std::fs::read_to_string(&p).unwrap().replacen(" -1 ", " 1234 ", 1);
    std::fs::write(&p, s).unwrap();
    let e = read_model(dir.path()).unwrap_err();
    assert!(
        matches!(&e, ModelError::Inconsistent { errors, .. } if errors.iter().any(|e| matches!(e, gluemap_core::scene::ConsistencyError::DanglingPoint3D { point3d_id: 1234, .. }))),
        "{e:?}"
    );
    // An image in two frames.
    write_model(&rec, dir.path(), ModelFormat::Text).unwrap();
    let p = dir.path().join("frames.txt");
    let s = std::fs::read_to_string(&p)
        .unwrap()
        .replace(" 2 CAMERA 1 4 CAMERA 2 3\n", " 3 CAMERA 1 4 CAMERA 2 3 CAMERA 1 1\n");
    std::fs::write(&p, s).unwrap();
    let e = read_model(dir.path()).unwrap_err();
    assert!(matches!(e.kind(), Some(ErrorKind::ImageInTwoFrames { image_id: 1, .. })), "{e:?}");
}

#[test]
fn unwritable_models_leave_existing_files_alone() {
    let rec = sample();
    let dir = tempfile::tempdir().unwrap();
    write_model(&rec, dir.path(), ModelFormat::Binary).unwrap();
    let before: Vec<Vec<u8>> = ["cameras.bin", "images.bin", "points3D.bin", "rigs.bin", "frames.bin"]
        .iter()
        .map(|n| std::fs::read(dir.path().join(n)).unwrap())
        .collect();
    // Unregistered image that still observes a point.
    let mut bad = rec.clone();
    bad.frames.get_mut(&2).unwrap().rig_from_world = None;
    let e = write_model(&bad, dir.path(), ModelFormat::Binary).unwrap_err();
    assert!(matches!(&e, ModelError::Unwritable { problem, .. } if problem.contains("not registered")), "{e}");
    // Inconsistent model.
    let mut bad = rec.clone();
    bad.points3d.get_mut(&5).unwrap().track.push(TrackElement { image_id: 42, point2d_idx: 0 });
    assert!(matches!(write_model(&bad, dir.path(), ModelFormat::Binary), Err(ModelError::Inconsistent { .. })));
    // Registered image whose sensor pose is unknown.
    let mut bad = rec.clone();
    bad.rigs.get_mut(&1).unwrap().non_ref_sensors[0].1 = None;
    assert!(matches!(write_model(&bad, dir.path(), ModelFormat::Binary), Err(ModelError::Unwritable { .. })));
    // Names that the formats cannot hold.
    let mut bad = rec.clone();
    bad.images.get_mut(&1).unwrap().name = "a\nb".into();
    assert!(matches!(write_model(&bad, dir.path(), ModelFormat::Text), Err(ModelError::Unwritable { .. })));
    bad.images.get_mut(&1).unwrap().name = "a\0b".into();
    assert!(matches!(write_model(&bad, dir.path(), ModelFormat::Binary), Err(ModelError::Unwritable { .. })));
    let after: Vec<Vec<u8>> = ["cameras.bin", "images.bin", "points3D.bin", "rigs.bin", "frames.bin"]
        .iter()
        .map(|n| std::fs::read(dir.path().join(n)).unwrap())
        .collect();
    assert_eq!(before, after);
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 5, "no temporaries left");
}

#[test]
fn io_failure_midway_keeps_old_files() {
    // The target of one file is a folder of the user's: the write fails after all files were
    // written to the temporary folder; the folder and its content stay, and no temporaries
    // remain.
    // The four other files of an older model must all stay as they were (a model written file by
    // file would have replaced those before reaching points3D.bin).
    let rec = sample();
    let dir = tempfile::tempdir().unwrap();
    let mut older = sample();
    older.cameras.get_mut(&1).unwrap().params[0] = 123.0;
    older.images.get_mut(&1).unwrap().name = "older.png".into();
    write_model(&older, dir.path(), ModelFormat::Binary).unwrap();
    std::fs::remove_file(dir.path().join("points3D.bin")).unwrap();
    let others = ["cameras.bin", "images.bin", "rigs.bin", "frames.bin"];
    let before: Vec<Vec<u8>> = others.iter().map(|n| std::fs::read(dir.path().join(n)).unwrap()).collect();
    std::fs::create_dir(dir.path().join("points3D.bin")).unwrap();
    std::fs::write(dir.path().join("points3D.bin/keep"), b"x").unwrap();
    let e = write_model(&rec, dir.path(), ModelFormat::Binary).unwrap_err();
    assert!(matches!(e, ModelError::Io { .. }), "{e}");
    assert_eq!(std::fs::read(dir.path().join("points3D.bin/keep")).unwrap(), b"x");
    let after: Vec<Vec<u8>> = others.iter().map(|n| std::fs::read(dir.path().join(n)).unwrap()).collect();
    assert_eq!(before, after, "a failed write changed files of the older model");
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

#[test]
fn consistency_check_fast_path_and_diagnosis() {
    let base = sample();
    let mut cases: Vec<(&str, Reconstruction)> = vec![("consistent", base.clone())];
    let mut r = base.clone();
    r.images.get_mut(&2).unwrap().points2d[0].point3d_id = Some(8); // linked, but not in 8's track
    cases.push(("point2D without track element", r));
    let mut r = base.clone();
    r.images.get_mut(&2).unwrap().points2d[0].point3d_id = Some(999); // dangling
    cases.push(("dangling point3D", r));
    let mut r = base.clone();
    r.points3d.get_mut(&8).unwrap().track.push(TrackElement { image_id: 2, point2d_idx: 0 });
    cases.push(("track element without link", r));
    let mut r = base.clone();
    r.points3d.get_mut(&8).unwrap().track.push(TrackElement { image_id: 3, point2d_idx: 9 });
    cases.push(("track index out of range", r));
    let mut r = base.clone();
    let t = r.points3d[&5].track[0];
    r.points3d.get_mut(&5).unwrap().track.push(t);
    cases.push(("duplicate track element", r));
    let mut r = base.clone();
    r.images.get_mut(&4).unwrap().points2d[1].xy.x = f64::NAN;
    cases.push(("NaN point2D", r));
    let mut r = base.clone();
    r.points3d.get_mut(&11).unwrap().xyz.z = f64::INFINITY;
    cases.push(("inf point3D", r));
    let mut r = base.clone();
    r.images.get_mut(&1).unwrap().camera_id = 77;
    cases.push(("missing camera", r));
    let mut r = base.clone();
    r.frames.get_mut(&1).unwrap().rig_id = 42;
    cases.push(("missing rig", r));
    // Sparse image ids exercise the map-lookup path instead of the dense table.
    let mut r = Reconstruction::new();
    r.cameras = base.cameras.clone();
    r.rigs.insert(3, Rig::trivial(3, 3));
    let id = 4_000_000_000u32;
    r.images.insert(
        id,
        Image {
            image_id: id,
            name: "x".into(),
            camera_id: 3,
            frame_id: 1,
            points2d: vec![Point2D { xy: Vector2::new(1.0, 1.0), point3d_id: Some(1) }],
        },
    );
    r.frames.insert(
        1,
        Frame {
            frame_id: 1,
            rig_id: 3,
            rig_from_world: Some(Rigid3::identity()),
            data_ids: vec![DataId { sensor_id: SensorId::camera(3), id: id as u64 }],
        },
    );
    r.points3d.insert(
        1,
        Point3D {
            xyz: Vector3::zeros(),
            color: [0; 3],
            error: 0.0,
            track: vec![TrackElement { image_id: id, point2d_idx: 0 }],
        },
    );
    cases.push(("sparse ids", r));
    // The one-pass proof succeeds on consistent models (so no per-observation diagnosis runs) ...
    assert!(cases[0].1.observation_links_consistent() && cases[0].1.check_consistency().is_ok());
    let sparse = &cases.last().unwrap().1;
    assert!(sparse.observation_links_consistent() && sparse.check_consistency().is_ok());
    // ... fails on every broken observation link, and the diagnosis then names a problem ...
    for (what, rec) in &cases[1..cases.len() - 3] {
        assert!(!rec.observation_links_consistent(), "{what}");
        assert!(rec.check_consistency().is_err(), "{what}");
    }
    // ... and structural problems are found even when the links are fine.
    for (what, rec) in &cases[cases.len() - 3..cases.len() - 1] {
        assert!(rec.observation_links_consistent(), "{what}");
        assert!(rec.check_consistency().is_err(), "{what}");
    }
}

#[test]
fn components_are_read_in_numeric_order() {
    let dir = tempfile::tempdir().unwrap();
    // An empty folder: a run with no component.
    assert!(read_components(dir.path()).unwrap().is_empty());
    let rec = sample();
    let mut small = sample();
    small.points3d.clear();
    for image in small.images.values_mut() {
        for p in &mut image.points2d {
            p.point3d_id = None;
        }
    }
    for (k, r) in [(0, &rec), (1, &small), (10, &rec)] {
        write_model(r, &dir.path().join(k.to_string()), ModelFormat::Binary).unwrap();
    }
    std::fs::write(dir.path().join("notes.txt"), "ignored").unwrap();
    std::fs::write(dir.path().join("3"), "a file, not a component").unwrap();
    std::fs::create_dir(dir.path().join("notes")).unwrap();
    let models = read_components(dir.path()).unwrap();
    let points: Vec<usize> = models.iter().map(|m| m.points3d.len()).collect();
    assert_eq!(points, [rec.points3d.len(), 0, rec.points3d.len()]);
    // One model folder is one component.
    assert_eq!(read_components(&dir.path().join("1")).unwrap().len(), 1);
    // Files but no numbered folder: an error naming the folder.
    let other = tempfile::tempdir().unwrap();
    std::fs::write(other.path().join("notes.txt"), "x").unwrap();
    let err = read_components(other.path()).unwrap_err().to_string();
    assert!(err.contains("neither a COLMAP model") && err.contains(&other.path().display().to_string()), "{err}");
}
