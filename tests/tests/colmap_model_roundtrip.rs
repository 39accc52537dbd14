//! Sparse-model IO against pycolmap 4.2.1, both ways.
//!
//! pycolmap reads a model and writes it as binary and text; we read those files and compare
//! every value (floats bit for bit) with a dump pycolmap makes of the same model. We then
//! write the model ourselves and check (a) our files are byte-identical to pycolmap's and
//! (b) pycolmap reads ours to the same dump. Models: every `../shared/data/*/gt`, a
//! synthetic model with one camera of every supported model, multi-camera rigs and an
//! unregistered frame, and the 3.x layout (no rigs/frames files) of both.
//! The helper is `tests/python/model_pycolmap.py` (its docstring describes the dump).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use gluemap_core::scene::{
    Camera, CameraModelId, DataId, Frame, Image, Point2D, Point3D, Reconstruction, Rig, Rigid3, SensorId, SensorType,
    TrackElement, ALL_CAMERA_MODELS,
};
use gluemap_interop::model::{
    self, colmap_cam_from_world, read_model, read_model_binary, read_model_text, write_model, ModelFormat,
};
use gluemap_interop::ply;
use gluemap_tests::{gt_scenes, python_script, require_gt_scenes, require_pycolmap, run_python};
use nalgebra::{Vector2, Vector3};
use serde_json::{json, Value};

const BIN: [&str; 5] = ["cameras.bin", "images.bin", "points3D.bin", "rigs.bin", "frames.bin"];
const TXT: [&str; 5] = ["cameras.txt", "images.txt", "points3D.txt", "rigs.txt", "frames.txt"];

// ------------------------------------------------------------------ dump (same as the Python one)

fn pose_json(p: Option<Rigid3>) -> Value {
    match p {
        None => Value::Null,
        Some(p) => Value::from(
            p.quat_wxyz().iter().chain(p.translation_array().iter()).map(|v| v.to_bits()).collect::<Vec<_>>(),
        ),
    }
}

fn sensor_key(s: &SensorId) -> (i32, u32) {
    (s.sensor_type as i32, s.id)
}

fn dump_ours(rec: &Reconstruction) -> Value {
    let cameras: Vec<Value> = rec
        .cameras
        .values()
        .map(|c| {
            json!({"id": c.camera_id, "model": c.model.name(), "width": c.width, "height": c.height,
                   "params": c.params.iter().map(|v| v.to_bits()).collect::<Vec<_>>()})
        })
        .collect();
    let rigs: Vec<Value> = rec
        .rigs
        .values()
        .map(|r| {
            let mut s = r.non_ref_sensors.clone();
            s.sort_by_key(|(s, _)| sensor_key(s));
            let sensors: Vec<Value> =
                s.iter().map(|(s, p)| json!([s.sensor_type.name(), s.id, pose_json(*p)])).collect();
            json!({"id": r.rig_id, "ref": [r.ref_sensor_id.sensor_type.name(), r.ref_sensor_id.id], "sensors": sensors})
        })
        .collect();
    let frames: Vec<Value> = rec
        .frames
        .values()
        .map(|f| {
            let mut d = f.data_ids.clone();
            d.sort_by_key(|d| (sensor_key(&d.sensor_id), d.id));
            let data: Vec<Value> =
                d.iter().map(|d| json!([d.sensor_id.sensor_type.name(), d.sensor_id.id, d.id])).collect();
            json!({"id": f.frame_id, "rig": f.rig_id, "pose": pose_json(f.rig_from_world), "data": data})
        })
        .collect();
    let images: Vec<Value> = rec
        .images
        .values()
        .map(|im| {
            let pts: Vec<Value> = im
                .points2d
                .iter()
                .map(|p| {
                    let id = match p.point3d_id {
                        Some(id) => json!(id),
                        None => json!(-1),
                    };
                    json!([p.xy.x.to_bits(), p.xy.y.to_bits(), id])
                })
                .collect();
            json!({"id": im.image_id, "name": im.name, "camera": im.camera_id, "frame": im.frame_id,
                   "pose": pose_json(colmap_cam_from_world(rec, im.image_id)), "points2d": pts})
        })
        .collect();
    let points3d: Vec<Value> = rec
        .points3d
        .iter()
        .map(|(id, p)| {
            json!({"id": id, "xyz": [p.xyz.x.to_bits(), p.xyz.y.to_bits(), p.xyz.z.to_bits()], "color": p.color,
                   "error": p.error.to_bits(),
                   "track": p.track.iter().map(|t| json!([t.image_id, t.point2d_idx])).collect::<Vec<_>>()})
        })
        .collect();
    json!({"cameras": cameras, "rigs": rigs, "frames": frames, "images": images, "points3d": points3d})
}

fn u64_of(v: &Value) -> u64 {
    v.as_u64().unwrap_or_else(|| panic!("expected an unsigned integer, got {v}"))
}
fn f64_of(v: &Value) -> f64 {
    f64::from_bits(u64_of(v))
}
fn pose_of(v: &Value) -> Option<Rigid3> {
    let a = v.as_array()?;
    let f: Vec<f64> = a.iter().map(f64_of).collect();
    Some(Rigid3::from_colmap([f[0], f[1], f[2], f[3]], [f[4], f[5], f[6]]))
}
fn sensor_of(ty: &Value, id: &Value) -> SensorId {
    SensorId {
        sensor_type: SensorType::from_name(ty.as_str().unwrap_or("")).expect("sensor type"),
        id: u64_of(id) as u32,
    }
}

/// The in-memory model a dump describes (used for pycolmap's in-memory synthetic model,
/// which has an unregistered frame that never reaches a file).
fn rec_from_dump(d: &Value) -> Reconstruction {
    let mut rec = Reconstruction::new();
    for c in d["cameras"].as_array().unwrap() {
        let model: CameraModelId = c["model"].as_str().unwrap().parse().unwrap();
        let id = u64_of(&c["id"]) as u32;
        rec.cameras.insert(
            id,
            Camera {
                camera_id: id,
                model,
                width: u64_of(&c["width"]),
                height: u64_of(&c["height"]),
                params: c["params"].as_array().unwrap().iter().map(f64_of).collect(),
                has_prior_focal_length: false,
            },
        );
    }
    for r in d["rigs"].as_array().unwrap() {
        let id = u64_of(&r["id"]) as u32;
        let non_ref_sensors =
            r["sensors"].as_array().unwrap().iter().map(|s| (sensor_of(&s[0], &s[1]), pose_of(&s[2]))).collect();
        rec.rigs.insert(id, Rig { rig_id: id, ref_sensor_id: sensor_of(&r["ref"][0], &r["ref"][1]), non_ref_sensors });
    }
    for f in d["frames"].as_array().unwrap() {
        let id = u64_of(&f["id"]) as u32;
        let data_ids = f["data"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| DataId { sensor_id: sensor_of(&x[0], &x[1]), id: u64_of(&x[2]) })
            .collect();
        rec.frames.insert(
            id,
            Frame { frame_id: id, rig_id: u64_of(&f["rig"]) as u32, rig_from_world: pose_of(&f["pose"]), data_ids },
        );
    }
    for im in d["images"].as_array().unwrap() {
        let id = u64_of(&im["id"]) as u32;
        let points2d = im["points2d"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| Point2D { xy: Vector2::new(f64_of(&p[0]), f64_of(&p[1])), point3d_id: p[2].as_u64() })
            .collect();
        rec.images.insert(
            id,
            Image {
                image_id: id,
                name: im["name"].as_str().unwrap().to_string(),
                camera_id: u64_of(&im["camera"]) as u32,
                frame_id: u64_of(&im["frame"]) as u32,
                points2d,
            },
        );
    }
    for p in d["points3d"].as_array().unwrap() {
        let xyz: Vec<f64> = p["xyz"].as_array().unwrap().iter().map(f64_of).collect();
        let c: Vec<u8> = p["color"].as_array().unwrap().iter().map(|v| u64_of(v) as u8).collect();
        let track = p["track"]
            .as_array()
            .unwrap()
            .iter()
            .map(|t| TrackElement { image_id: u64_of(&t[0]) as u32, point2d_idx: u64_of(&t[1]) as u32 })
            .collect();
        rec.points3d.insert(
            u64_of(&p["id"]),
            Point3D {
                xyz: Vector3::new(xyz[0], xyz[1], xyz[2]),
                color: [c[0], c[1], c[2]],
                error: f64_of(&p["error"]),
                track,
            },
        );
    }
    rec
}

// ------------------------------------------------------------------ helpers

/// The first place where two dumps differ, as a path like `images[3].points2d[7][0]`.
fn first_difference(a: &Value, b: &Value, path: &str) -> Option<String> {
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            for k in x.keys().chain(y.keys()) {
                let (va, vb) = (x.get(k).unwrap_or(&Value::Null), y.get(k).unwrap_or(&Value::Null));
                if let Some(d) = first_difference(va, vb, &format!("{path}.{k}")) {
                    return Some(d);
                }
            }
            None
        }
        (Value::Array(x), Value::Array(y)) => {
            for (i, (va, vb)) in x.iter().zip(y).enumerate() {
                if let Some(d) = first_difference(va, vb, &format!("{path}[{i}]")) {
                    return Some(d);
                }
            }
            (x.len() != y.len()).then(|| format!("{path}: length {} vs {}", x.len(), y.len()))
        }
        _ => (a != b).then(|| format!("{path}: {a} vs {b}")),
    }
}

#[track_caller]
fn assert_same_dump(ours: &Value, theirs: &Value, what: &str) {
    if let Some(d) = first_difference(ours, theirs, "") {
        panic!("{what}: dumps differ (ours vs pycolmap) at {d}");
    }
}

fn load_json(p: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))).unwrap()
}

fn run_jobs(py: &Path, tmp: &Path, name: &str, jobs: &[Value]) {
    let file = tmp.join(format!("{name}.jobs.json"));
    std::fs::write(&file, serde_json::to_string(&jobs).unwrap()).unwrap();
    run_python(py, &python_script("model_pycolmap.py"), &[file.to_str().unwrap()]);
}

fn s(p: &Path) -> String {
    p.to_str().unwrap().to_string()
}

/// Files among `names` whose bytes differ between two directories, with the first
/// differing offset.
fn byte_differences(a: &Path, b: &Path, names: &[&str]) -> Vec<String> {
    let mut out = Vec::new();
    for n in names {
        let (x, y) = (std::fs::read(a.join(n)).unwrap(), std::fs::read(b.join(n)).unwrap());
        if x != y {
            let at = x.iter().zip(&y).position(|(p, q)| p != q).unwrap_or(x.len().min(y.len()));
            out.push(format!("{n}: first difference at byte {at} (sizes {} vs {})", x.len(), y.len()));
        }
    }
    out
}

#[track_caller]
fn assert_bytes_identical(ours: &Path, theirs: &Path, names: &[&str], what: &str) {
    let d = byte_differences(ours, theirs, names);
    assert!(d.is_empty(), "{what}: our files differ from pycolmap's: {d:?}");
}

/// Copies the 3.x subset (cameras, images, points3D) of a model directory.
fn legacy_copy(src: &Path, dst: &Path, ext: &str) {
    std::fs::create_dir_all(dst).unwrap();
    for n in ["cameras", "images", "points3D"] {
        std::fs::copy(src.join(format!("{n}.{ext}")), dst.join(format!("{n}.{ext}"))).unwrap();
    }
}

fn tempdir() -> tempfile::TempDir {
    tempfile::tempdir().expect("temp dir")
}

// ------------------------------------------------------------------ tests

#[test]
fn gt_scenes_roundtrip_with_pycolmap() {
    let Some(py) = require_pycolmap("gt_scenes_roundtrip_with_pycolmap") else { return };
    let scenes = gt_scenes();
    assert!(!scenes.is_empty(), "no ../shared/data/*/gt scenes found");
    let tmp = tempdir();
    let t = tmp.path();
    let jobs: Vec<Value> = scenes
        .iter()
        .map(|(name, gt)| {
            json!([
                "convert",
                s(gt),
                s(&t.join(name).join("py_bin")),
                s(&t.join(name).join("py_txt")),
                s(&t.join(name).join("py.json"))
            ])
        })
        .collect();
    run_jobs(&py, t, "a", &jobs);

    let mut jobs_b = Vec::new();
    for (name, gt) in &scenes {
        let d = t.join(name);
        let want = load_json(&d.join("py.json"));
        // The committed GT (text, 4.x) and pycolmap's binary and text copies all read to pycolmap's values.
        let from_gt = read_model(gt).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_same_dump(&dump_ours(&from_gt), &want, &format!("{name} gt"));
        let from_bin = read_model_binary(&d.join("py_bin")).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_same_dump(&dump_ours(&from_bin), &want, &format!("{name} pycolmap bin"));
        let from_txt = read_model_text(&d.join("py_txt")).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_same_dump(&dump_ours(&from_txt), &want, &format!("{name} pycolmap txt"));
        assert_eq!(from_bin, from_txt, "{name}: binary and text read differently");
        // Our files are byte-identical to pycolmap's.
        write_model(&from_bin, &d.join("our_bin"), ModelFormat::Binary).unwrap();
        write_model(&from_txt, &d.join("our_txt"), ModelFormat::Text).unwrap();
        assert_bytes_identical(&d.join("our_bin"), &d.join("py_bin"), &BIN, name);
        assert_bytes_identical(&d.join("our_txt"), &d.join("py_txt"), &TXT, name);
        for f in ["bin", "txt"] {
            jobs_b.push(json!(["dump", s(&d.join(format!("our_{f}"))), s(&d.join(format!("our_{f}.json")))]));
        }
    }
    // pycolmap reads our files to the same values.
    run_jobs(&py, t, "b", &jobs_b);
    for (name, _) in &scenes {
        let d = t.join(name);
        let want = load_json(&d.join("py.json"));
        for f in ["bin", "txt"] {
            assert_same_dump(
                &load_json(&d.join(format!("our_{f}.json"))),
                &want,
                &format!("{name}: pycolmap reading our {f}"),
            );
        }
    }
}

#[test]
fn synthetic_every_camera_model_roundtrip_with_pycolmap() {
    let Some(py) = require_pycolmap("synthetic_every_camera_model_roundtrip_with_pycolmap") else { return };
    let tmp = tempdir();
    let t = tmp.path();
    run_jobs(
        &py,
        t,
        "a",
        &[
            json!(["synth", s(&t.join("mem.json")), s(&t.join("py_bin")), s(&t.join("py_txt"))]),
            json!(["dump", s(&t.join("py_bin")), s(&t.join("py_bin.json"))]),
            json!(["dump", s(&t.join("py_txt")), s(&t.join("py_txt.json"))]),
        ],
    );
    let want_bin = load_json(&t.join("py_bin.json"));
    let want_txt = load_json(&t.join("py_txt.json"));
    assert_same_dump(&want_txt, &want_bin, "pycolmap's own bin vs txt");

    let rec = read_model(&t.join("py_bin")).unwrap();
    assert_same_dump(&dump_ours(&rec), &want_bin, "synthetic pycolmap bin");
    let rec_txt = read_model(&t.join("py_txt")).unwrap();
    assert_same_dump(&dump_ours(&rec_txt), &want_txt, "synthetic pycolmap txt");

    // The model really exercises what it is meant to.
    let models: Vec<CameraModelId> = rec.cameras.values().map(|c| c.model).collect();
    assert_eq!(models, ALL_CAMERA_MODELS.to_vec(), "one camera of every model, in id order");
    assert!(
        rec.rigs
            .values()
            .any(|r| r.non_ref_sensors.iter().any(|(_, p)| p.is_some_and(|p| p.translation.norm() > 1e-3))),
        "a multi-camera rig with a non-trivial sensor_from_rig"
    );
    assert!(rec.points3d.values().any(|p| p.track.is_empty()) && rec.points3d.values().any(|p| p.error == -1.0));
    assert!(rec.images.values().any(|im| im.name.contains('/')));

    // pycolmap's in-memory model has an unregistered frame: written by us, it gives the same
    // bytes as pycolmap's writer (which leaves out the frame and its images).
    let mem = rec_from_dump(&load_json(&t.join("mem.json")));
    mem.check_consistency().unwrap();
    let unregistered: Vec<u32> = mem.images.keys().copied().filter(|&id| !mem.is_registered(id)).collect();
    assert!(!unregistered.is_empty(), "the synthetic model has unregistered images");
    assert!(unregistered.iter().all(|id| !rec.images.contains_key(id)), "COLMAP does not write unregistered images");
    assert_eq!(mem.frames.len(), rec.frames.len() + 1);
    write_model(&mem, &t.join("mem_bin"), ModelFormat::Binary).unwrap();
    write_model(&mem, &t.join("mem_txt"), ModelFormat::Text).unwrap();
    assert_bytes_identical(&t.join("mem_bin"), &t.join("py_bin"), &BIN, "in-memory synthetic, binary");
    assert_bytes_identical(&t.join("mem_txt"), &t.join("py_txt"), &TXT, "in-memory synthetic, text");

    // Read-back model written by us: byte-identical, and pycolmap reads it to the same values.
    write_model(&rec, &t.join("our_bin"), ModelFormat::Binary).unwrap();
    write_model(&rec_txt, &t.join("our_txt"), ModelFormat::Text).unwrap();
    assert_bytes_identical(&t.join("our_bin"), &t.join("py_bin"), &BIN, "synthetic, binary");
    assert_bytes_identical(&t.join("our_txt"), &t.join("py_txt"), &TXT, "synthetic, text");
    run_jobs(
        &py,
        t,
        "b",
        &[
            json!(["dump", s(&t.join("our_bin")), s(&t.join("our_bin.json"))]),
            json!(["dump", s(&t.join("our_txt")), s(&t.join("our_txt.json"))]),
        ],
    );
    assert_same_dump(&load_json(&t.join("our_bin.json")), &want_bin, "pycolmap reading our bin");
    assert_same_dump(&load_json(&t.join("our_txt.json")), &want_txt, "pycolmap reading our txt");
}

#[test]
fn legacy_3x_layout_matches_pycolmap() {
    let Some(py) = require_pycolmap("legacy_3x_layout_matches_pycolmap") else { return };
    let tmp = tempdir();
    let t = tmp.path();
    // Sources: the synthetic model (multi-camera rigs, so images.bin poses are composed) and every GT scene.
    let mut sources: Vec<String> = vec!["synthetic".into()];
    let mut jobs = vec![json!([
        "synth",
        s(&t.join("synthetic/mem.json")),
        s(&t.join("synthetic/py_bin")),
        s(&t.join("synthetic/py_txt"))
    ])];
    let scenes = require_gt_scenes("legacy_3x_layout_matches_pycolmap");
    if scenes.is_empty() {
        return;
    }
    for (name, gt) in scenes {
        let d = t.join(&name);
        jobs.push(json!(["convert", s(&gt), s(&d.join("py_bin")), s(&d.join("py_txt")), s(&d.join("py.json"))]));
        sources.push(name);
    }
    run_jobs(&py, t, "a", &jobs);

    let mut ours: BTreeMap<String, Reconstruction> = BTreeMap::new();
    let mut jobs_b = Vec::new();
    for name in &sources {
        let d = t.join(name);
        for ext in ["bin", "txt"] {
            let leg = d.join(format!("legacy_{ext}"));
            legacy_copy(&d.join(format!("py_{ext}")), &leg, ext);
            let rec = read_model(&leg).unwrap_or_else(|e| panic!("{name} {ext}: {e}"));
            // Trivial rigs per camera, frames per image with ids as COLMAP assigns them.
            assert_eq!(rec.rigs.len(), rec.cameras.len());
            assert_eq!(rec.frames.len(), rec.images.len());
            assert!(rec
                .images
                .values()
                .all(|im| im.frame_id == im.image_id && rec.frames[&im.frame_id].rig_id == im.camera_id));
            let format = if ext == "bin" { ModelFormat::Binary } else { ModelFormat::Text };
            write_model(&rec, &d.join(format!("legacy_our_{ext}")), format).unwrap();
            jobs_b.push(json!([
                "convert",
                s(&leg),
                s(&d.join(format!("legacy_py_{ext}_bin"))),
                s(&d.join(format!("legacy_py_{ext}_txt"))),
                s(&d.join(format!("legacy_{ext}.json")))
            ]));
            ours.insert(format!("{name}/{ext}"), rec);
        }
    }
    run_jobs(&py, t, "b", &jobs_b);
    for name in &sources {
        let d = t.join(name);
        for ext in ["bin", "txt"] {
            let rec = &ours[&format!("{name}/{ext}")];
            assert_same_dump(
                &dump_ours(rec),
                &load_json(&d.join(format!("legacy_{ext}.json"))),
                &format!("{name} 3.x {ext}"),
            );
            let (names, py_out): (&[&str], PathBuf) =
                if ext == "bin" { (&BIN, d.join("legacy_py_bin_bin")) } else { (&TXT, d.join("legacy_py_txt_txt")) };
            assert_bytes_identical(
                &d.join(format!("legacy_our_{ext}")),
                &py_out,
                names,
                &format!("{name} 3.x {ext} rewritten"),
            );
        }
    }
}

#[test]
fn ply_export_matches_pycolmap() {
    let Some(py) = require_pycolmap("ply_export_matches_pycolmap") else { return };
    let tmp = tempdir();
    let t = tmp.path();
    run_jobs(
        &py,
        t,
        "a",
        &[
            json!(["synth", s(&t.join("mem.json")), s(&t.join("py_bin")), s(&t.join("py_txt"))]),
            json!(["ply", s(&t.join("py_bin")), s(&t.join("py.ply"))]),
        ],
    );
    let rec = read_model(&t.join("py_bin")).unwrap();
    let ours_path = t.join("ours.ply");
    ply::write_points_ply(&rec, &ours_path).unwrap();
    let (ours, theirs) = (std::fs::read(&ours_path).unwrap(), std::fs::read(t.join("py.ply")).unwrap());
    let header_len = |b: &[u8]| b.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
    let (ho, ht) = (header_len(&ours), header_len(&theirs));
    assert_eq!(&ours[..ho], &theirs[..ht], "PLY headers differ");
    // Same vertices; pycolmap writes them in hash-map order, we by point id.
    let mut vo: Vec<&[u8]> = ours[ho..].chunks(15).collect();
    let mut vt: Vec<&[u8]> = theirs[ht..].chunks(15).collect();
    vo.sort();
    vt.sort();
    assert_eq!(vo, vt, "PLY vertices differ");
    // Our reader reads both files; values are the f32-rounded coordinates and the colors.
    let pts = ply::read_points_ply(&ours_path).unwrap();
    assert_eq!(pts.len(), rec.points3d.len());
    for (p, q) in pts.iter().zip(rec.points3d.values()) {
        assert_eq!(p.xyz, [q.xyz.x as f32, q.xyz.y as f32, q.xyz.z as f32]);
        assert_eq!(p.color, q.color);
    }
    assert_eq!(ply::read_points_ply(&t.join("py.ply")).unwrap().len(), pts.len());
}

/// Byte-level mutations of a real model never panic the readers (no pycolmap needed).
#[test]
fn mutated_model_files_never_panic() {
    let Some((_, gt)) = require_gt_scenes("mutated_model_files_never_panic").into_iter().next() else { return };
    let mut rec = read_model(&gt).unwrap();
    // Give it observations and points so every file has content.
    let ids: Vec<u32> = rec.images.keys().copied().collect();
    for (n, pid) in (1..=20u64).enumerate() {
        let track: Vec<TrackElement> =
            ids.iter().take(3).map(|&i| TrackElement { image_id: i, point2d_idx: n as u32 }).collect();
        for t in &track {
            let im = rec.images.get_mut(&t.image_id).unwrap();
            im.points2d.push(Point2D { xy: Vector2::new(n as f64 + 0.5, 2.0), point3d_id: Some(pid) });
        }
        rec.points3d
            .insert(pid, Point3D { xyz: Vector3::new(n as f64, 1.0, 2.0), color: [1, 2, 3], error: 0.5, track });
    }
    rec.check_consistency().unwrap();
    let tmp = tempdir();
    let mut x = 0x853c_49e6_748f_ea9bu64;
    let mut rnd = move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    for (format, names) in [(ModelFormat::Binary, BIN), (ModelFormat::Text, TXT)] {
        let src = tmp.path().join(format!("src_{format:?}"));
        write_model(&rec, &src, format).unwrap();
        assert_eq!(read_model(&src).unwrap(), rec);
        let mut errors = 0;
        for round in 0..300 {
            let dir = tmp.path().join("m");
            let _ = std::fs::remove_dir_all(&dir);
            std::fs::create_dir_all(&dir).unwrap();
            for n in names {
                std::fs::copy(src.join(n), dir.join(n)).unwrap();
            }
            let target = dir.join(names[round % 5]);
            let mut b = std::fs::read(&target).unwrap();
            match rnd() % 3 {
                0 if !b.is_empty() => {
                    let len = b.len() as u64;
                    b.truncate((rnd() % len) as usize)
                }
                _ if !b.is_empty() => {
                    for _ in 0..1 + rnd() % 4 {
                        let i = (rnd() % b.len() as u64) as usize;
                        b[i] = rnd() as u8;
                    }
                }
                _ => {}
            }
            std::fs::write(&target, &b).unwrap();
            if let Err(e) = model::read_model(&dir) {
                errors += 1;
                assert!(!e.to_string().is_empty());
            }
        }
        assert!(errors > 100, "{format:?}: mutations should mostly be detected, got {errors} errors in 300");
    }
}
