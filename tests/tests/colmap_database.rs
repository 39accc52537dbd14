//! The COLMAP database against pycolmap 4.2.1.
//!
//! * pycolmap extracts and matches SIFT on fountain-P11 into a database; `db_dump.py` dumps every
//!   row as pycolmap reads it (floats as bit patterns, arrays as .npy); our reader must read every
//!   row identically (bit-exact floats, exact bytes). `import_database` then copies it into a new
//!   file that pycolmap must read identically and reconstruct all 11 images from.
//! * A pycolmap-written database that uses every table and column (rigs with sensor poses,
//!   frames with two images, pose priors, ALIKED descriptors, two-view geometries with every
//!   optional field, pairs written swapped) goes through the same checks, including reads in the
//!   swapped orientation.
//! * 3.x databases written with plain SQL are read as pycolmap reads (migrates) them, and
//!   imported with one trivial rig per camera and one frame per image.
//! * Corrupt inputs give errors that name the file and the problem.
//!
//! Nothing is cached between tests; every test works in its own temporary directory.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use gluemap_core::scene::{Camera, Rigid3, SensorId};
use gluemap_interop::database::{
    image_ids_from_pair_id, import_database, Database, DbError, Descriptors, Keypoints, Matches, PosePrior, SchemaVersion,
    TwoViewGeometry,
};
use gluemap_tests::{python_script, require_pycolmap, run_python, shared_data_dir};
use nalgebra::Matrix3;
use serde_json::Value;

// ------------------------------------------------------------------------------------------
// .npy reading (format 1.0/2.0, little-endian, C order), enough for the dumps.

struct Npy {
    descr: String,
    shape: Vec<usize>,
    data: Vec<u8>,
}

fn read_npy(path: &Path) -> Npy {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert_eq!(&bytes[..6], b"\x93NUMPY", "{}: not a .npy file", path.display());
    let (header_len, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        _ => (u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize, 12),
    };
    let header = std::str::from_utf8(&bytes[start..start + header_len]).unwrap();
    assert!(header.contains("'fortran_order': False"), "{header}");
    let descr = header.split("'descr': '").nth(1).and_then(|s| s.split('\'').next()).unwrap().to_string();
    let shape_str = header.split("'shape': (").nth(1).and_then(|s| s.split(')').next()).unwrap();
    let shape = shape_str.split(',').map(str::trim).filter(|s| !s.is_empty()).map(|s| s.parse().unwrap()).collect();
    Npy { descr, shape, data: bytes[start + header_len..].to_vec() }
}

// ------------------------------------------------------------------------------------------
// Dumps.

struct Dump {
    dir: PathBuf,
    json: Value,
}

impl Dump {
    fn npy(&self, name: &Value) -> Npy {
        read_npy(&self.dir.join(name.as_str().unwrap()))
    }
}

fn dump(py: &Path, db: &Path, out: &Path, swapped: bool) -> Dump {
    let mut args = vec![db.to_str().unwrap(), out.to_str().unwrap()];
    if swapped {
        args.push("--swapped");
    }
    run_python(py, &python_script("db_dump.py"), &args);
    let json = serde_json::from_str(&std::fs::read_to_string(out.join("dump.json")).unwrap()).unwrap();
    Dump { dir: out.to_path_buf(), json }
}

fn u64v(v: &Value) -> u64 {
    v.as_u64().unwrap_or_else(|| panic!("not an unsigned integer: {v}"))
}

/// A dumped list of f64 bit patterns, None for null.
fn bits(v: &Value) -> Option<Vec<u64>> {
    v.as_array().map(|a| a.iter().map(u64v).collect())
}

fn f64_bits(x: &[f64]) -> Vec<u64> {
    x.iter().map(|v| v.to_bits()).collect()
}

fn row_major_bits(m: &Matrix3<f64>) -> Vec<u64> {
    (0..3).flat_map(|r| (0..3).map(move |c| m[(r, c)].to_bits())).collect()
}

fn camera_matches(ours: &Camera, d: &Value, what: &str) {
    assert_eq!(ours.camera_id as u64, u64v(&d["camera_id"]), "{what}: camera_id");
    assert_eq!(ours.model.id() as u64, u64v(&d["model"]), "{what}: model");
    assert_eq!(ours.width, u64v(&d["width"]), "{what}: width");
    assert_eq!(ours.height, u64v(&d["height"]), "{what}: height");
    assert_eq!(Some(f64_bits(&ours.params)), bits(&d["params"]), "{what}: params");
    assert_eq!(Value::Bool(ours.has_prior_focal_length), d["has_prior_focal_length"], "{what}: prior focal length");
}

fn opt_camera_matches(ours: &Option<Camera>, d: &Value, what: &str) {
    match ours {
        None => assert!(d.is_null(), "{what}: we read no camera, pycolmap reads {d}"),
        Some(c) => camera_matches(c, d, what),
    }
}

fn rigid_bits(p: &Rigid3) -> Value {
    serde_json::json!({ "qvec": f64_bits(&p.quat_wxyz()), "tvec": f64_bits(&p.translation_array()) })
}

fn sensor_json(s: SensorId) -> Value {
    serde_json::json!([s.sensor_type as i64, s.id])
}

/// A stored optional f64 blob against pycolmap's value; COLMAP reads a NULL pose-prior blob
/// as zeros (`ReadStaticMatrixBlob`), we read it as None.
fn opt_vec_matches(ours: Option<Vec<u64>>, d: &Value, what: &str) {
    match ours {
        Some(b) => assert_eq!(Some(b), bits(d), "{what}"),
        None => assert!(bits(d).unwrap().iter().all(|b| f64::from_bits(*b) == 0.0), "{what}: NULL vs {d}"),
    }
}

fn pose_prior_matches(p: &PosePrior, d: &Value) {
    let what = format!("pose prior {}", p.pose_prior_id);
    assert_eq!(p.pose_prior_id as u64, u64v(&d["pose_prior_id"]), "{what}");
    let c = &p.corr_data_id;
    assert_eq!(
        serde_json::json!([c.sensor_id.sensor_type as i64, c.sensor_id.id, c.id]),
        d["corr_data_id"],
        "{what}: corr_data_id"
    );
    opt_vec_matches(p.position.map(|v| f64_bits(v.as_slice())), &d["position"], &format!("{what}: position"));
    opt_vec_matches(p.position_covariance.map(|m| row_major_bits(&m)), &d["position_covariance"], &format!("{what}: covariance"));
    opt_vec_matches(p.gravity.map(|v| f64_bits(v.as_slice())), &d["gravity"], &format!("{what}: gravity"));
    assert_eq!(p.coordinate_system.id() as i64, d["coordinate_system"].as_i64().unwrap(), "{what}: coordinate system");
}

fn matches_npy(m: &Matches, npy: &Npy, what: &str) {
    assert_eq!(npy.descr, "<u4", "{what}");
    assert_eq!(npy.shape, vec![m.len(), 2], "{what}: shape");
    let ours: Vec<u8> = m.0.iter().flat_map(|[a, b]| a.to_le_bytes().into_iter().chain(b.to_le_bytes())).collect();
    assert!(ours == npy.data, "{what}: match indices differ");
}

fn keypoints_npy(k: &Keypoints, npy: &Npy, what: &str) {
    assert_eq!(npy.descr, "<f4", "{what}");
    assert_eq!(npy.shape, vec![k.rows, k.cols], "{what}: shape");
    let ours: Vec<u8> = k.data.iter().flat_map(|v| v.to_le_bytes()).collect();
    assert!(ours == npy.data, "{what}: keypoint values differ");
}

fn descriptors_npy(d: &Descriptors, dd: &Value, npy: &Npy, what: &str) {
    assert_eq!(npy.descr, "|u1", "{what}");
    assert_eq!(d.type_ as i64, dd["type"].as_i64().unwrap(), "{what}: type");
    assert_eq!(npy.shape, vec![d.rows, d.cols], "{what}: shape");
    assert!(d.data == npy.data, "{what}: descriptor bytes differ");
}

fn geometry_matches(g: &TwoViewGeometry, d: &Value, dump: &Dump, what: &str, exact: bool) {
    assert_eq!(g.config.id() as u64, u64v(&d["config"]), "{what}: config");
    matches_npy(&g.inlier_matches, &dump.npy(&d["inliers"]), &format!("{what}: inliers"));
    for (name, m) in [("F", &g.f), ("E", &g.e)] {
        assert_eq!(m.as_ref().map(row_major_bits), bits(&d[name]), "{what}: {name}");
    }
    let h = g.h.as_ref().map(row_major_bits);
    if exact {
        assert_eq!(h, bits(&d["H"]), "{what}: H");
        assert_eq!(
            g.cam2_from_cam1.as_ref().map(rigid_bits).unwrap_or(Value::Null),
            d["cam2_from_cam1"],
            "{what}: cam2_from_cam1"
        );
    } else {
        // Swapped reads invert H and the pose: ours (nalgebra) and pycolmap's (Eigen) may
        // differ in the last bits.
        let close = |a: &[u64], b: &[u64], tol: f64| {
            a.len() == b.len()
                && a.iter().zip(b).all(|(x, y)| {
                    let (x, y) = (f64::from_bits(*x), f64::from_bits(*y));
                    (x - y).abs() <= tol * (1.0 + x.abs().max(y.abs()))
                })
        };
        match (&h, bits(&d["H"])) {
            (None, None) => {}
            (Some(a), Some(b)) => assert!(close(a, &b, 1e-9), "{what}: H {a:?} vs {b:?}"),
            (a, b) => panic!("{what}: H {a:?} vs {b:?}"),
        }
        match (&g.cam2_from_cam1, &d["cam2_from_cam1"]) {
            (None, Value::Null) => {}
            (Some(p), v) if !v.is_null() => {
                let ours = rigid_bits(p);
                for k in ["qvec", "tvec"] {
                    assert!(close(&bits(&ours[k]).unwrap(), &bits(&v[k]).unwrap(), 1e-12), "{what}: {k} {} vs {}", ours[k], v[k]);
                }
            }
            (a, b) => panic!("{what}: cam2_from_cam1 {a:?} vs {b}"),
        }
    }
    opt_camera_matches(&g.camera1, &d["camera1"], &format!("{what}: camera1"));
    opt_camera_matches(&g.camera2, &d["camera2"], &format!("{what}: camera2"));
}

/// Every row our reader returns equals what pycolmap reads, bit for bit.
fn assert_reader_matches_dump(db: &Database, dump: &Dump) {
    let j = &dump.json;
    let counts = &j["counts"];
    let ours: BTreeMap<&str, u64> = [
        ("num_cameras", db.num_cameras().unwrap()),
        ("num_images", db.num_images().unwrap()),
        ("num_rigs", db.num_rigs().unwrap()),
        ("num_frames", db.num_frames().unwrap()),
        ("num_pose_priors", db.num_pose_priors().unwrap()),
        ("num_keypoints", db.num_keypoints().unwrap()),
        ("num_descriptors", db.num_descriptors().unwrap()),
        ("num_matches", db.num_matches().unwrap()),
        ("num_inlier_matches", db.num_inlier_matches().unwrap()),
        ("num_matched_image_pairs", db.num_matched_image_pairs().unwrap()),
        ("num_verified_image_pairs", db.num_verified_image_pairs().unwrap()),
    ]
    .into_iter()
    .collect();
    for (k, v) in &ours {
        assert_eq!(*v, u64v(&counts[*k]), "{k}");
    }

    let cameras = db.read_all_cameras().unwrap();
    let dc = j["cameras"].as_array().unwrap();
    assert_eq!(cameras.len(), dc.len());
    for (c, d) in cameras.iter().zip(dc) {
        camera_matches(c, d, &format!("camera {}", c.camera_id));
    }

    let images = db.read_all_images().unwrap();
    let di = j["images"].as_array().unwrap();
    assert_eq!(images.len(), di.len());
    for (i, d) in images.iter().zip(di) {
        assert_eq!(i.image_id as u64, u64v(&d["image_id"]));
        assert_eq!(i.name, d["name"].as_str().unwrap());
        assert_eq!(i.camera_id as u64, u64v(&d["camera_id"]));
    }

    let rigs = db.read_all_rigs().unwrap();
    let dr = j["rigs"].as_array().unwrap();
    assert_eq!(rigs.len(), dr.len());
    for (r, d) in rigs.iter().zip(dr) {
        assert_eq!(r.rig_id as u64, u64v(&d["rig_id"]));
        assert_eq!(sensor_json(r.ref_sensor_id), d["ref_sensor"], "rig {}", r.rig_id);
        // COLMAP keeps non-reference sensors in a std::map: sorted by (type, id).
        let mut sensors: Vec<(SensorId, Value)> =
            r.non_ref_sensors.iter().map(|(s, p)| (*s, p.as_ref().map(rigid_bits).unwrap_or(Value::Null))).collect();
        sensors.sort_by_key(|(s, _)| *s);
        let ours: Vec<Value> = sensors.into_iter().map(|(s, p)| serde_json::json!([s.sensor_type as i64, s.id, p])).collect();
        assert_eq!(Value::Array(ours), d["sensors"], "rig {} sensors", r.rig_id);
    }

    let frames = db.read_all_frames().unwrap();
    let df = j["frames"].as_array().unwrap();
    assert_eq!(frames.len(), df.len());
    for (f, d) in frames.iter().zip(df) {
        assert_eq!(f.frame_id as u64, u64v(&d["frame_id"]));
        assert_eq!(f.rig_id as u64, u64v(&d["rig_id"]));
        let mut ids: Vec<_> = f.data_ids.iter().map(|x| (x.sensor_id.sensor_type as i64, x.sensor_id.id, x.id)).collect();
        ids.sort();
        let ours: Vec<Value> = ids.into_iter().map(|(t, s, i)| serde_json::json!([t, s, i])).collect();
        assert_eq!(Value::Array(ours), d["data_ids"], "frame {}", f.frame_id);
    }
    // The frame pycolmap assigns to each image is the one listing it.
    for d in di {
        if let Some(fid) = d["frame_id"].as_u64() {
            let f = frames.iter().find(|f| f.frame_id as u64 == fid).expect("frame of an image");
            assert!(f.data_ids.iter().any(|x| x.id == u64v(&d["image_id"])), "image {} not in frame {fid}", d["image_id"]);
        }
    }

    let priors = db.read_all_pose_priors().unwrap();
    let dp = j["pose_priors"].as_array().unwrap();
    assert_eq!(priors.len(), dp.len());
    for (p, d) in priors.iter().zip(dp) {
        pose_prior_matches(p, d);
    }

    let kps = db.read_all_keypoints().unwrap();
    let dk = j["keypoints"].as_array().unwrap();
    assert_eq!(kps.len(), dk.len(), "images with keypoints");
    for ((id, k), d) in kps.iter().zip(dk) {
        assert_eq!(*id as u64, u64v(&d["image_id"]));
        keypoints_npy(k, &dump.npy(&d["npy"]), &format!("keypoints of image {id}"));
    }

    let descs = db.read_all_descriptors().unwrap();
    let dd = j["descriptors"].as_array().unwrap();
    assert_eq!(descs.len(), dd.len(), "images with descriptors");
    for ((id, desc), d) in descs.iter().zip(dd) {
        assert_eq!(*id as u64, u64v(&d["image_id"]));
        descriptors_npy(desc, d, &dump.npy(&d["npy"]), &format!("descriptors of image {id}"));
    }

    let matches = db.read_all_matches().unwrap();
    let dm = j["matches"].as_array().unwrap();
    assert_eq!(matches.len(), dm.len(), "matched pairs");
    for ((pair_id, m), d) in matches.iter().zip(dm) {
        assert_eq!(*pair_id, u64v(&d["pair_id"]));
        let (a, b) = image_ids_from_pair_id(*pair_id).unwrap();
        assert_eq!((a as u64, b as u64), (u64v(&d["image_id1"]), u64v(&d["image_id2"])), "pair id decoding");
        matches_npy(m, &dump.npy(&d["npy"]), &format!("matches of pair {pair_id}"));
    }

    let tvgs = db.read_all_two_view_geometries().unwrap();
    let dt = j["two_view_geometries"].as_array().unwrap();
    assert_eq!(tvgs.len(), dt.len(), "verified pairs");
    for ((pair_id, g), d) in tvgs.iter().zip(dt) {
        assert_eq!(*pair_id, u64v(&d["pair_id"]));
        geometry_matches(g, d, dump, &format!("two-view geometry of pair {pair_id}"), true);
        if !d["swapped"].is_null() {
            let (a, b) = image_ids_from_pair_id(*pair_id).unwrap();
            let sw = db.read_two_view_geometry(b, a).unwrap().unwrap();
            geometry_matches(&sw, &d["swapped"], dump, &format!("two-view geometry of pair {pair_id} read as ({b}, {a})"), false);
        }
    }
}

/// Two dumps are identical: every JSON value and every .npy file.
fn assert_dumps_equal(a: &Dump, b: &Dump, skip: &[&str]) {
    let (ja, jb) = (a.json.as_object().unwrap(), b.json.as_object().unwrap());
    for (k, va) in ja {
        if skip.contains(&k.as_str()) {
            continue;
        }
        assert!(va == &jb[k], "dumps differ in '{k}':\n{va}\nvs\n{}", jb[k]);
    }
    for e in std::fs::read_dir(&a.dir).unwrap() {
        let name = e.unwrap().file_name();
        if name.to_string_lossy().ends_with(".npy") {
            let (x, y) = (std::fs::read(a.dir.join(&name)).unwrap(), std::fs::read(b.dir.join(&name)));
            assert!(y.as_ref().is_ok_and(|y| *y == x), "{} differs", name.to_string_lossy());
        }
    }
}

fn registered_images(py: &Path, db: &Path, images: &Path, out: &Path) -> u64 {
    std::fs::create_dir_all(out).unwrap();
    let stdout =
        run_python(py, &python_script("db_map.py"), &[db.to_str().unwrap(), images.to_str().unwrap(), out.to_str().unwrap()]);
    let line = stdout.lines().rev().find(|l| l.starts_with('{')).expect("db_map.py printed no JSON");
    let v: Value = serde_json::from_str(line).unwrap();
    v["models"].as_object().unwrap().values().map(u64v).max().unwrap_or(0)
}

// ------------------------------------------------------------------------------------------

#[test]
fn pycolmap_sift_database_reads_identically_and_import_reconstructs() {
    let Some(py) = require_pycolmap("pycolmap_sift_database_reads_identically_and_import_reconstructs") else { return };
    let images = shared_data_dir().join("fountain-P11").join("images");
    assert!(images.is_dir(), "missing {}", images.display());
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join("pycolmap.db");

    let t = Instant::now();
    let out = run_python(
        &py,
        &python_script("db_extract.py"),
        &[src.to_str().unwrap(), images.to_str().unwrap(), "--max-features", "4096", "--first-octave", "0"],
    );
    eprintln!("pycolmap extraction + matching: {:.1} s ({})", t.elapsed().as_secs_f64(), out.trim());
    let d1 = dump(&py, &src, &tmp.path().join("dump_pycolmap"), false);
    assert_eq!(u64v(&d1.json["counts"]["num_images"]), 11);
    assert!(u64v(&d1.json["counts"]["num_inlier_matches"]) > 1000);

    // Our reader reads every row as pycolmap does.
    let db = Database::open_read_only(&src).unwrap();
    assert_eq!(db.version(), SchemaVersion::V4);
    assert!(db.schema().is_current());
    let t = Instant::now();
    assert_reader_matches_dump(&db, &d1);
    eprintln!("read + compare every row: {:.2} s", t.elapsed().as_secs_f64());
    let summary = db.summary().unwrap();
    assert_eq!((summary.images, summary.verified_pairs), (11, 55));
    drop(db);

    // Import into a new file: the source is untouched, pycolmap reads the copy identically
    // (schema included) and reconstructs every image from it.
    let before = std::fs::read(&src).unwrap();
    let dst = tmp.path().join("ours.db");
    let t = Instant::now();
    let s = import_database(&src, &dst).unwrap();
    eprintln!("import_database: {:.2} s ({s:?})", t.elapsed().as_secs_f64());
    assert!(std::fs::read(&src).unwrap() == before, "import_database modified its source");
    for side in ["pycolmap.db-wal", "pycolmap.db-shm", "pycolmap.db-journal"] {
        assert!(!tmp.path().join(side).exists(), "reading the source left {side} next to it");
    }
    assert_eq!((s.images, s.cameras, s.keypoints, s.descriptors, s.matches, s.two_view_geometries), (11, 11, 11, 11, 55, 55));
    assert_eq!((s.created_rigs, s.created_frames), (0, 0));
    let d2 = dump(&py, &dst, &tmp.path().join("dump_ours"), false);
    assert_dumps_equal(&d1, &d2, &[]);
    assert_reader_matches_dump(&Database::open_read_only(&dst).unwrap(), &d2);

    let t = Instant::now();
    let n = registered_images(&py, &dst, &images, &tmp.path().join("sparse"));
    eprintln!("pycolmap.incremental_mapping on our database: {n} images in {:.1} s", t.elapsed().as_secs_f64());
    assert_eq!(n, 11, "pycolmap registered {n} of 11 images from our database");
}

#[test]
fn pycolmap_database_with_every_column_roundtrips() {
    let Some(py) = require_pycolmap("pycolmap_database_with_every_column_roundtrips") else { return };
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join("synthetic.db");
    run_python(&py, &python_script("db_synthetic.py"), &[src.to_str().unwrap()]);
    let d1 = dump(&py, &src, &tmp.path().join("dump_pycolmap"), true);

    let db = Database::open_read_only(&src).unwrap();
    assert_reader_matches_dump(&db, &d1);
    // The fixture really exercises the optional fields.
    let tvgs = db.read_all_two_view_geometries().unwrap();
    assert!(tvgs.iter().any(|(_, g)| g.camera1.is_some() && g.camera2.is_some() && g.e.is_some() && g.cam2_from_cam1.is_some()));
    assert!(tvgs.iter().any(|(_, g)| g.camera1.is_none() && g.camera2.is_some()), "a geometry written swapped");
    assert!(db.read_all_rigs().unwrap().iter().any(|r| r.non_ref_sensors.len() == 2));
    assert!(db.read_all_descriptors().unwrap().iter().any(|(_, d)| d.type_ != 0));
    assert!(db.read_all_keypoints().unwrap().iter().any(|(_, k)| k.rows == 0));
    drop(db);

    let dst = tmp.path().join("ours.db");
    import_database(&src, &dst).unwrap();
    let d2 = dump(&py, &dst, &tmp.path().join("dump_ours"), true);
    assert_dumps_equal(&d1, &d2, &[]);
}

#[test]
fn colmap_3x_databases_read_like_pycolmap_migrates_them() {
    let Some(py) = require_pycolmap("colmap_3x_databases_read_like_pycolmap_migrates_them") else { return };
    let tmp = tempfile::tempdir().unwrap();
    for variant in ["3.11", "3.8"] {
        let src = tmp.path().join(format!("v{variant}.db"));
        run_python(&py, &python_script("db_make_v3.py"), &[src.to_str().unwrap(), "--variant", variant]);
        let before = std::fs::read(&src).unwrap();
        // pycolmap migrates a copy in place; we read the original as that migration would.
        let d1 = dump(&py, &src, &tmp.path().join(format!("dump_{variant}")), true);
        let db = Database::open_read_only(&src).unwrap();
        assert_eq!(db.version(), SchemaVersion::V3, "{variant}");
        assert_reader_matches_dump(&db, &d1);
        assert_eq!(db.read_all_pose_priors().unwrap().len(), if variant == "3.11" { 1 } else { 0 });
        drop(db);

        let dst = tmp.path().join(format!("v{variant}-imported.db"));
        let s = import_database(&src, &dst).unwrap();
        assert!(std::fs::read(&src).unwrap() == before, "{variant}: the source was modified");
        assert_eq!((s.created_rigs, s.created_frames), (2, 3), "{variant}");
        let d2 = dump(&py, &dst, &tmp.path().join(format!("dump_{variant}_imported")), true);
        // Everything pycolmap reads is the same, plus COLMAP 4's trivial rigs and frames.
        assert_dumps_equal(&d1, &d2, &["schema", "user_version", "rigs", "frames", "counts", "images"]);
        let rigs = d2.json["rigs"].as_array().unwrap();
        assert_eq!(rigs.len(), 2);
        for (i, r) in rigs.iter().enumerate() {
            assert_eq!(r["rig_id"], serde_json::json!(i + 1));
            assert_eq!(r["ref_sensor"], serde_json::json!([0, i + 1]));
            assert_eq!(r["sensors"], serde_json::json!([]));
        }
        for im in d2.json["images"].as_array().unwrap() {
            let (id, cam) = (u64v(&im["image_id"]), u64v(&im["camera_id"]));
            assert_eq!(im["frame_id"], serde_json::json!(id), "{variant}: image {id} frame");
            let f = d2.json["frames"].as_array().unwrap().iter().find(|f| u64v(&f["frame_id"]) == id).unwrap();
            assert_eq!(f["rig_id"], serde_json::json!(cam));
            assert_eq!(f["data_ids"], serde_json::json!([[0, cam, id]]));
        }
        for k in [
            "num_cameras",
            "num_images",
            "num_keypoints",
            "num_descriptors",
            "num_matches",
            "num_inlier_matches",
            "num_pose_priors",
        ] {
            assert_eq!(d1.json["counts"][k], d2.json["counts"][k], "{variant}: {k}");
        }
        assert_eq!(u64v(&d2.json["counts"]["num_frames"]), 3);
    }
}

fn expect_open_or_read_error(path: &Path) -> DbError {
    match Database::open(path) {
        Err(e) => e,
        Ok(db) => db
            .read_all_cameras()
            .and_then(|_| db.read_all_keypoints().map(|_| ()))
            .expect_err("reading the corrupt database succeeded"),
    }
}

#[test]
fn corrupt_databases_give_clear_errors() {
    let tmp = tempfile::tempdir().unwrap();
    // A text file (needs no Python).
    let text = tmp.path().join("README.db");
    std::fs::write(&text, "# not a database\n".repeat(20)).unwrap();
    let e = expect_open_or_read_error(&text);
    assert!(matches!(e, DbError::NotSqlite { .. }), "{e}");
    assert_eq!(e.to_string(), format!("{}: not a SQLite database file", text.display()));
    let e = import_database(&text, &tmp.path().join("out.db")).unwrap_err();
    assert!(matches!(e, DbError::NotSqlite { .. }), "{e}");
    assert!(!tmp.path().join("out.db").exists());

    let Some(py) = require_pycolmap("corrupt_databases_give_clear_errors") else { return };
    let cases: &[(&str, &[&str])] = &[
        ("other_schema", &["not a COLMAP database", "no table 'cameras'"]),
        ("missing_column", &["table 'keypoints' has no column 'cols'"]),
        ("truncated_keypoints", &["table 'keypoints', image_id=2", "blob has 13 bytes", "rows=3 x cols=4 x 4 bytes = 48 bytes"]),
        ("unknown_model", &["table 'cameras', camera_id=2", "unknown camera model id 42"]),
        ("nan_params", &["table 'cameras', camera_id=1", "camera params: element 0 is not finite (NaN)"]),
    ];
    for (kind, needles) in cases {
        let path = tmp.path().join(format!("{kind}.db"));
        run_python(&py, &python_script("db_make_v3.py"), &[path.to_str().unwrap(), "--corrupt", kind]);
        let msg = expect_open_or_read_error(&path).to_string();
        assert!(msg.starts_with(&path.display().to_string()), "{kind}: error does not name the file: {msg}");
        for n in *needles {
            assert!(msg.contains(n), "{kind}: '{msg}' does not say '{n}'");
        }
        let out = tmp.path().join(format!("{kind}-imported.db"));
        let imp = import_database(&path, &out).unwrap_err().to_string();
        assert!(needles.iter().all(|n| imp.contains(n)), "{kind}: import error '{imp}'");
        assert!(!out.exists(), "{kind}: a failed import left {}", out.display());
    }
    let left: Vec<_> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains("gluemap-import"))
        .collect();
    assert!(left.is_empty(), "temporary files left behind: {left:?}");
}
