//! Round trips of every table, pair orientation, 3.x files, corrupt inputs, import.

use std::path::{Path, PathBuf};

use gluemap_core::scene::{Camera, CameraModelId, DataId, Frame, Rig, Rigid3, SensorId, SensorType};
use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use rusqlite::Connection;

use super::*;

fn tmp() -> tempfile::TempDir {
    tempfile::tempdir().unwrap()
}

fn camera(id: u32, model: CameraModelId) -> Camera {
    let mut c = Camera::new(id, model, 1000.0 + id as f64, 640, 480);
    for (i, p) in c.params.iter_mut().enumerate().skip(3) {
        *p = 1e-3 * (i as f64) - 0.0037;
    }
    c.has_prior_focal_length = id.is_multiple_of(2);
    c
}

fn pose(a: f64) -> Rigid3 {
    Rigid3::new(UnitQuaternion::from_euler_angles(0.1 * a, -0.2, 0.3 + a), Vector3::new(a, -1.5, 0.25))
}

/// A database with every table filled: 3 cameras, a 2-camera rig + a trivial rig, frames,
/// 4 images, keypoints of all widths, SIFT and ALIKED descriptors, matches (also empty),
/// geometries with and without every optional field, pose priors with NaN and NULL values.
fn fill(db: &Database) -> Fixture {
    let cams = vec![camera(1, CameraModelId::SimpleRadial), camera(2, CameraModelId::OpenCv), camera(5, CameraModelId::Pinhole)];
    let rigs = vec![
        Rig {
            rig_id: 1,
            ref_sensor_id: SensorId::camera(1),
            non_ref_sensors: vec![
                (SensorId::camera(2), Some(pose(0.5))),
                (SensorId { sensor_type: SensorType::Imu, id: 9 }, None),
            ],
        },
        Database::trivial_rig(7, 5),
    ];
    let images = vec![
        ImageRow { image_id: 1, name: "a/0001.jpg".into(), camera_id: 1 },
        ImageRow { image_id: 2, name: "b/0001.jpg".into(), camera_id: 2 },
        ImageRow { image_id: 3, name: "c.png".into(), camera_id: 5 },
        ImageRow { image_id: 10, name: "ünïcode name.jpg".into(), camera_id: 5 },
    ];
    let frames = vec![
        Frame {
            frame_id: 1,
            rig_id: 1,
            rig_from_world: None,
            data_ids: vec![DataId { sensor_id: SensorId::camera(1), id: 1 }, DataId { sensor_id: SensorId::camera(2), id: 2 }],
        },
        Database::trivial_frame(3, 7, &images[2]),
        Database::trivial_frame(4, 7, &images[3]),
    ];
    let kps = vec![
        (1, Keypoints::new(3, 6, (0..18).map(|i| i as f32 * 1.25 + 0.5).collect()).unwrap()),
        (2, Keypoints::new(4, 4, (0..16).map(|i| 100.0 - i as f32 * 0.125).collect()).unwrap()),
        (3, Keypoints::from_xy(&[[0.5, 0.5], [639.5, 479.5], [1.0, 2.0]])),
        (10, Keypoints::new(0, 6, vec![]).unwrap()),
    ];
    let descs = vec![
        (1, Descriptors::sift(3, 128, (0..384).map(|i| (i % 251) as u8).collect()).unwrap()),
        (2, Descriptors { rows: 4, cols: 16, data: (0..64).map(|i| i as u8).collect(), type_: DescriptorType::AlikedN32.id() }),
        (3, Descriptors::sift(3, 128, vec![7; 384]).unwrap()),
    ];
    let mut g12 = TwoViewGeometry::new(TwoViewGeometryConfig::Calibrated, Matches(vec![[0, 1], [2, 3]]));
    g12.f = Some(Matrix3::new(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.5));
    g12.e = Some(Matrix3::new(1.0, -2.0, 0.5, 0.25, 3.0, -1.0, 2.0, 0.0, 1.0));
    g12.h = Some(Matrix3::new(2.0, 0.1, 3.0, -0.2, 1.5, 4.0, 0.001, 0.002, 1.0));
    g12.cam2_from_cam1 = Some(pose(1.0));
    g12.camera1 = Some(cams[0].clone());
    g12.camera2 = Some(cams[1].clone());
    let mut g13 = TwoViewGeometry::new(TwoViewGeometryConfig::PlanarOrPanoramic, Matches(vec![[2, 0]]));
    g13.h = Some(Matrix3::identity());
    let g23 = TwoViewGeometry::new(TwoViewGeometryConfig::Degenerate, Matches(vec![]));
    let priors = vec![
        PosePrior {
            pose_prior_id: 1,
            corr_data_id: DataId { sensor_id: SensorId::camera(1), id: 1 },
            position: Some(Vector3::new(1.0, 2.0, 3.0)),
            position_covariance: Some(Matrix3::new(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0)),
            gravity: Some(Vector3::new(0.0, 0.0, 1.0)),
            coordinate_system: PosePriorCoordinateSystem::Wgs84,
        },
        PosePrior {
            pose_prior_id: 4,
            corr_data_id: DataId { sensor_id: SensorId { sensor_type: SensorType::Imu, id: 9 }, id: 77 },
            position: Some(Vector3::repeat(f64::NAN)),
            position_covariance: None,
            gravity: None,
            coordinate_system: PosePriorCoordinateSystem::Undefined,
        },
    ];
    db.transaction(|db| {
        for c in &cams {
            db.insert_camera(c)?;
        }
        for r in &rigs {
            db.insert_rig(r)?;
        }
        for f in &frames {
            db.insert_frame(f)?;
        }
        for i in &images {
            db.insert_image(i)?;
        }
        for p in &priors {
            db.insert_pose_prior(p)?;
        }
        for (id, k) in &kps {
            db.write_keypoints(*id, k)?;
        }
        for (id, d) in &descs {
            db.write_descriptors(*id, d)?;
        }
        db.write_matches(1, 2, &Matches(vec![[0, 1], [2, 3], [1, 0]]))?;
        // Written swapped: stored as (1, 3) with columns swapped.
        db.write_matches(3, 1, &Matches(vec![[0, 2], [1, 1]]))?;
        db.write_matches(2, 3, &Matches::default())?;
        db.write_two_view_geometry(1, 2, &g12)?;
        db.write_two_view_geometry(3, 1, &g13.inverted())?;
        db.write_two_view_geometry(2, 3, &g23)?;
        Ok(())
    })
    .unwrap();
    Fixture { cams, rigs, frames, images, kps, descs, priors, g12, g13, g23 }
}

struct Fixture {
    cams: Vec<Camera>,
    rigs: Vec<Rig>,
    frames: Vec<Frame>,
    images: Vec<ImageRow>,
    kps: Vec<(u32, Keypoints)>,
    descs: Vec<(u32, Descriptors)>,
    priors: Vec<PosePrior>,
    g12: TwoViewGeometry,
    g13: TwoViewGeometry,
    g23: TwoViewGeometry,
}

/// Pose priors compare NaN-aware, bit for bit.
type PriorBits = (u32, DataId, Option<Vec<u64>>, Option<Vec<u64>>, Option<Vec<u64>>, i32);

fn prior_bits(p: &PosePrior) -> PriorBits {
    let bits = |s: &[f64]| s.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    (
        p.pose_prior_id,
        p.corr_data_id,
        p.position.map(|v| bits(v.as_slice())),
        p.position_covariance.map(|v| bits(v.as_slice())),
        p.gravity.map(|v| bits(v.as_slice())),
        p.coordinate_system.id(),
    )
}

fn check_fixture(db: &Database, fx: &Fixture) {
    assert_eq!(db.read_all_cameras().unwrap(), fx.cams);
    assert_eq!(db.read_camera(2).unwrap().as_ref(), Some(&fx.cams[1]));
    assert_eq!(db.read_camera(3).unwrap(), None);
    assert_eq!(db.read_all_rigs().unwrap(), fx.rigs);
    assert_eq!(db.read_rig(7).unwrap().as_ref(), Some(&fx.rigs[1]));
    assert_eq!(db.read_all_frames().unwrap(), fx.frames);
    assert_eq!(db.read_frame(1).unwrap().as_ref(), Some(&fx.frames[0]));
    assert_eq!(db.read_all_images().unwrap(), fx.images);
    assert_eq!(db.read_image_with_name("ünïcode name.jpg").unwrap().map(|i| i.image_id), Some(10));
    let priors: Vec<_> = db.read_all_pose_priors().unwrap().iter().map(prior_bits).collect();
    assert_eq!(priors, fx.priors.iter().map(prior_bits).collect::<Vec<_>>());
    let kps = db.read_all_keypoints().unwrap();
    assert_eq!(kps, fx.kps);
    assert_eq!(db.read_keypoints(2).unwrap().as_ref(), Some(&fx.kps[1].1));
    assert_eq!(db.num_keypoints_for_image(1).unwrap(), Some(3));
    assert_eq!(db.read_all_descriptors().unwrap(), fx.descs);
    assert_eq!(db.read_descriptors(2).unwrap().unwrap().descriptor_type(), Some(DescriptorType::AlikedN32));

    // Matches: stored orientation in read_all, requested orientation in read_matches.
    let all = db.read_all_matches().unwrap();
    assert_eq!(
        all.iter().map(|(p, _)| *p).collect::<Vec<_>>(),
        vec![pair_id_from_image_ids(1, 2), pair_id_from_image_ids(1, 3), pair_id_from_image_ids(2, 3)]
    );
    assert_eq!(all[1].1, Matches(vec![[2, 0], [1, 1]]));
    assert_eq!(db.read_matches(3, 1).unwrap(), Some(Matches(vec![[0, 2], [1, 1]])));
    assert_eq!(db.read_matches(2, 1).unwrap(), Some(Matches(vec![[1, 0], [3, 2], [0, 1]])));
    assert_eq!(db.read_matches(2, 3).unwrap(), Some(Matches::default()));
    assert_eq!(db.read_matches(1, 10).unwrap(), None);

    let tvgs = db.read_all_two_view_geometries().unwrap();
    assert_eq!(tvgs.len(), 3);
    assert_eq!(tvgs[0].1, fx.g12);
    assert_eq!(tvgs[1].1, fx.g13);
    assert_eq!(tvgs[2].1, fx.g23);
    let g21 = db.read_two_view_geometry(2, 1).unwrap().unwrap();
    assert_eq!(g21.f, fx.g12.f.map(|m| m.transpose()));
    assert_eq!(g21.camera1.as_ref(), Some(&fx.cams[1]));
    assert_eq!(g21.inlier_matches, Matches(vec![[1, 0], [3, 2]]));
    let hh = g21.h.unwrap() * fx.g12.h.unwrap();
    assert!((hh - Matrix3::identity()).norm() < 1e-12);
    let back = g21.cam2_from_cam1.unwrap() * fx.g12.cam2_from_cam1.unwrap();
    assert!(back.rotation.angle() < 1e-12 && back.translation.norm() < 1e-12);

    assert_eq!(db.num_cameras().unwrap(), 3);
    assert_eq!(db.num_images().unwrap(), 4);
    assert_eq!(db.num_rigs().unwrap(), 2);
    assert_eq!(db.num_frames().unwrap(), 3);
    assert_eq!(db.num_pose_priors().unwrap(), 2);
    assert_eq!(db.num_keypoints().unwrap(), 10);
    assert_eq!(db.num_descriptors().unwrap(), 10);
    assert_eq!(db.num_matches().unwrap(), 5);
    assert_eq!(db.num_inlier_matches().unwrap(), 3);
    assert_eq!(db.num_matched_image_pairs().unwrap(), 3);
    assert_eq!(db.num_verified_image_pairs().unwrap(), 3);
}

#[test]
fn create_write_read_roundtrip_every_table() {
    let dir = tmp();
    let path = dir.path().join("db.db");
    let db = Database::create(&path).unwrap();
    assert!(db.schema().is_current());
    let fx = fill(&db);
    check_fixture(&db, &fx);
    db.close().unwrap();
    // Reopened (read-write and read-only) it reads the same.
    check_fixture(&Database::open(&path).unwrap(), &fx);
    let ro = Database::open_read_only(&path).unwrap();
    check_fixture(&ro, &fx);
    assert!(matches!(ro.insert_camera(&camera(9, CameraModelId::Pinhole)), Err(DbError::ReadOnly { .. })));
    assert_eq!(ro.schema().user_version, COLMAP_USER_VERSION);
}

#[test]
fn created_ddl_is_colmaps_verbatim() {
    let dir = tmp();
    let path = dir.path().join("db.db");
    Database::create(&path).unwrap().close().unwrap();
    let conn = Connection::open(&path).unwrap();
    let mut stmt =
        conn.prepare("SELECT sql FROM sqlite_master WHERE sql IS NOT NULL AND name != 'sqlite_sequence' ORDER BY rowid").unwrap();
    let stored: Vec<String> = stmt.query_map([], |r| r.get(0)).unwrap().map(|r| r.unwrap()).collect();
    let expected: Vec<String> = schema::CREATE_STATEMENTS.iter().map(|s| s.replacen(" IF NOT EXISTS", "", 1)).collect();
    assert_eq!(stored, expected);
    assert!(Database::create(&path).is_err_and(|e| matches!(e, DbError::AlreadyExists { .. })));
}

#[test]
fn updates_and_deletes() {
    let dir = tmp();
    let db = Database::create(dir.path().join("db.db")).unwrap();
    let fx = fill(&db);
    let mut c = fx.cams[0].clone();
    c.params[0] = 1234.5;
    db.update_camera(&c).unwrap();
    assert_eq!(db.read_camera(1).unwrap(), Some(c));
    db.update_image(&ImageRow { image_id: 3, name: "renamed.png".into(), camera_id: 5 }).unwrap();
    assert_eq!(db.read_image(3).unwrap().unwrap().name, "renamed.png");
    let rig = Rig { rig_id: 1, ref_sensor_id: SensorId::camera(2), non_ref_sensors: vec![(SensorId::camera(1), None)] };
    db.update_rig(&rig).unwrap();
    assert_eq!(db.read_rig(1).unwrap(), Some(rig));
    let mut fr = fx.frames[0].clone();
    fr.data_ids.truncate(1);
    db.update_frame(&fr).unwrap();
    assert_eq!(db.read_frame(1).unwrap(), Some(fr));
    let k = Keypoints::from_xy(&[[3.0, 4.0]]);
    db.update_keypoints(1, &k).unwrap();
    assert_eq!(db.read_keypoints(1).unwrap(), Some(k));
    let d = Descriptors::sift(1, 2, vec![9, 8]).unwrap();
    db.update_descriptors(1, &d).unwrap();
    assert_eq!(db.read_descriptors(1).unwrap(), Some(d));
    db.update_matches(2, 1, &Matches(vec![[5, 6]])).unwrap();
    assert_eq!(db.read_all_matches().unwrap()[0].1, Matches(vec![[6, 5]]));
    let g = TwoViewGeometry::new(TwoViewGeometryConfig::Watermark, Matches(vec![[1, 2]]));
    db.update_two_view_geometry(2, 1, &g).unwrap();
    assert_eq!(db.read_two_view_geometry(1, 2).unwrap().unwrap().inlier_matches, Matches(vec![[2, 1]]));
    let mut p = fx.priors[0].clone();
    p.position = None;
    db.update_pose_prior(&p).unwrap();
    assert_eq!(db.read_pose_prior(1).unwrap().unwrap().position, None);
    assert!(db.delete_matches(1, 2).unwrap());
    assert!(!db.delete_matches(1, 2).unwrap());
    assert!(db.delete_two_view_geometry(3, 1).unwrap());
    assert!(matches!(db.update_camera(&camera(99, CameraModelId::Pinhole)), Err(DbError::NoSuchRow { .. })));
    // Auto ids.
    let id = db.add_camera(&camera(0, CameraModelId::SimplePinhole)).unwrap();
    assert_eq!(id, 6);
    let im = db.add_image("new.jpg", id).unwrap();
    assert_eq!(im, 11);
    assert_eq!(db.add_rig(&Database::trivial_rig(0, id)).unwrap(), 8);
    let fid =
        db.add_frame(&Database::trivial_frame(0, 8, &ImageRow { image_id: im, name: String::new(), camera_id: id })).unwrap();
    assert_eq!(fid, 5);
    // The (corr_data_id, sensor) of an existing prior is refused by COLMAP's unique index.
    assert!(db.add_pose_prior(&fx.priors[1]).map_err(|e| e.to_string()).unwrap_err().contains("UNIQUE"));
}

#[test]
fn writers_reject_bad_values() {
    let dir = tmp();
    let db = Database::create(dir.path().join("db.db")).unwrap();
    let mut c = camera(1, CameraModelId::Pinhole);
    c.params[1] = f64::NAN;
    let e = db.insert_camera(&c).unwrap_err();
    assert!(
        matches!(&e, DbError::InvalidInput { source, .. } if matches!(**source, DecodeError::NonFinite { index: 1, .. })),
        "{e}"
    );
    c.params.pop();
    assert!(
        matches!(db.insert_camera(&c), Err(DbError::InvalidInput { source, .. }) if matches!(*source, DecodeError::ParamCount { .. }))
    );
    let k = Keypoints { rows: 2, cols: 2, data: vec![0.0; 3] };
    assert!(matches!(db.write_keypoints(1, &k), Err(DbError::InvalidInput { .. })));
    assert!(matches!(db.write_matches(4, 4, &Matches::default()), Err(DbError::InvalidInput { .. })));
    assert!(matches!(db.write_keypoints(2_147_483_647, &Keypoints::from_xy(&[])), Err(DbError::InvalidInput { .. })));
    let mut g = TwoViewGeometry::new(TwoViewGeometryConfig::Calibrated, Matches::default());
    g.f = Some(Matrix3::repeat(f64::INFINITY));
    assert!(matches!(db.write_two_view_geometry(1, 2, &g), Err(DbError::InvalidInput { .. })));
    // Foreign keys are on, as in COLMAP: an image of an unknown camera is refused.
    assert!(matches!(db.insert_image(&ImageRow { image_id: 1, name: "x".into(), camera_id: 42 }), Err(DbError::Sqlite { .. })));
}

#[test]
fn transactions_roll_back_on_error() {
    let dir = tmp();
    let db = Database::create(dir.path().join("db.db")).unwrap();
    let r: Result<(), DbError> = db.transaction(|db| {
        db.insert_camera(&camera(1, CameraModelId::Pinhole))?;
        db.insert_camera(&camera(1, CameraModelId::Pinhole))?; // duplicate id
        Ok(())
    });
    assert!(r.is_err());
    assert_eq!(db.num_cameras().unwrap(), 0);
    // Nested transactions commit with the outer one.
    db.transaction(|db| {
        db.transaction(|db| db.insert_camera(&camera(1, CameraModelId::Pinhole)).map(|_| ()))?;
        db.insert_camera(&camera(2, CameraModelId::Pinhole)).map(|_| ())
    })
    .unwrap();
    assert_eq!(db.num_cameras().unwrap(), 2);
}

#[test]
fn bulk_writes_are_fast() {
    let dir = tmp();
    let db = Database::create(dir.path().join("db.db")).unwrap();
    let t = std::time::Instant::now();
    db.transaction(|db| {
        db.insert_camera(&camera(1, CameraModelId::SimpleRadial))?;
        for i in 1..=200u32 {
            db.insert_image(&ImageRow { image_id: i, name: format!("{i}.jpg"), camera_id: 1 })?;
            db.write_keypoints(i, &Keypoints::new(2000, 6, vec![1.0; 12000]).unwrap())?;
            if i > 1 {
                db.write_matches(i - 1, i, &Matches(vec![[1, 2]; 500]))?;
            }
        }
        Ok(())
    })
    .unwrap();
    let dt = t.elapsed();
    assert_eq!(db.num_keypoints().unwrap(), 400_000);
    assert!(dt.as_secs_f64() < 10.0, "bulk write of 200 images took {dt:?}");
}

#[test]
fn summary_counts() {
    let dir = tmp();
    let db = Database::create(dir.path().join("db.db")).unwrap();
    fill(&db);
    let s = db.summary().unwrap();
    assert_eq!((s.cameras, s.images, s.rigs, s.frames, s.pose_priors), (3, 4, 2, 3, 2));
    assert_eq!((s.keypoint_images, s.keypoints, s.max_keypoints), (4, 10, 4));
    assert_eq!((s.descriptor_images, s.descriptors), (3, 10));
    assert_eq!(s.descriptor_types.get(&0), Some(&2));
    assert_eq!(s.descriptor_types.get(&2), Some(&1));
    assert_eq!((s.matched_pairs, s.matches), (3, 5));
    assert_eq!((s.verified_pairs, s.pairs_with_inliers, s.inlier_matches), (3, 2, 3));
    assert_eq!(s.configs.get(&1).map(|c| (c.pairs, c.pairs_with_inliers)), Some((1, 0)));
    assert_eq!(s.configs.get(&2).map(|c| c.inliers), Some(2));
    let text = s.to_string();
    assert!(text.contains("PLANAR_OR_PANORAMIC") && text.contains("ALIKED_N32"), "{text}");
}

/// COLMAP 3.11's DDL (no rigs/frames, no descriptors.type, image-keyed pose priors).
pub(crate) const V3_DDL: &str = "
CREATE TABLE cameras (camera_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL, model INTEGER NOT NULL, width INTEGER NOT NULL, height INTEGER NOT NULL, params BLOB, prior_focal_length INTEGER NOT NULL);
CREATE TABLE images (image_id INTEGER PRIMARY KEY AUTOINCREMENT NOT NULL, name TEXT NOT NULL UNIQUE, camera_id INTEGER NOT NULL, CONSTRAINT image_id_check CHECK(image_id >= 0 and image_id < 2147483647), FOREIGN KEY(camera_id) REFERENCES cameras(camera_id));
CREATE UNIQUE INDEX index_name ON images(name);
CREATE TABLE pose_priors (image_id INTEGER PRIMARY KEY NOT NULL, position BLOB, coordinate_system INTEGER NOT NULL, position_covariance BLOB, FOREIGN KEY(image_id) REFERENCES images(image_id) ON DELETE CASCADE);
CREATE TABLE keypoints (image_id INTEGER PRIMARY KEY NOT NULL, rows INTEGER NOT NULL, cols INTEGER NOT NULL, data BLOB, FOREIGN KEY(image_id) REFERENCES images(image_id) ON DELETE CASCADE);
CREATE TABLE descriptors (image_id INTEGER PRIMARY KEY NOT NULL, rows INTEGER NOT NULL, cols INTEGER NOT NULL, data BLOB, FOREIGN KEY(image_id) REFERENCES images(image_id) ON DELETE CASCADE);
CREATE TABLE matches (pair_id INTEGER PRIMARY KEY NOT NULL, rows INTEGER NOT NULL, cols INTEGER NOT NULL, data BLOB);
CREATE TABLE two_view_geometries (pair_id INTEGER PRIMARY KEY NOT NULL, rows INTEGER NOT NULL, cols INTEGER NOT NULL, data BLOB, config INTEGER NOT NULL, F BLOB, E BLOB, H BLOB, qvec BLOB, tvec BLOB);
PRAGMA user_version = 3900;
";

/// A small 3.x database written with plain SQL.
pub(crate) fn write_v3_database(path: &Path) {
    let conn = Connection::open(path).unwrap();
    conn.execute_batch(V3_DDL).unwrap();
    let f64s = |v: &[f64]| blob::encode_f64s(v);
    conn.execute("INSERT INTO cameras VALUES (1, 1, 100, 80, ?1, 1)", [f64s(&[50.0, 51.0, 50.5, 40.5])]).unwrap();
    conn.execute("INSERT INTO cameras VALUES (2, 2, 100, 80, ?1, 0)", [f64s(&[60.0, 50.0, 40.0, -0.01])]).unwrap();
    conn.execute_batch("INSERT INTO images VALUES (1, 'a.jpg', 1); INSERT INTO images VALUES (2, 'b.jpg', 2); INSERT INTO images VALUES (3, 'c.jpg', 2);").unwrap();
    conn.execute(
        "INSERT INTO pose_priors VALUES (2, ?1, 1, ?2)",
        [f64s(&[1.0, 2.0, 3.0]), f64s(&[1.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 3.0])],
    )
    .unwrap();
    conn.execute("INSERT INTO keypoints VALUES (1, 2, 2, ?1)", [blob::encode_f32s(&[1.5, 2.5, 3.5, 4.5])]).unwrap();
    conn.execute("INSERT INTO keypoints VALUES (2, 3, 4, ?1)", [blob::encode_f32s(&[0.5; 12])]).unwrap();
    conn.execute("INSERT INTO descriptors VALUES (1, 2, 4, ?1)", [vec![1u8, 2, 3, 4, 5, 6, 7, 8]]).unwrap();
    conn.execute(
        "INSERT INTO matches VALUES (?1, 2, 2, ?2)",
        rusqlite::params![pair_id_from_image_ids(1, 2) as i64, blob::encode_matches(&[[0, 2], [1, 0]])],
    )
    .unwrap();
    conn.execute(
        "INSERT INTO two_view_geometries VALUES (?1, 1, 2, ?2, 3, ?3, NULL, NULL, NULL, NULL)",
        rusqlite::params![
            pair_id_from_image_ids(1, 2) as i64,
            blob::encode_matches(&[[1, 0]]),
            f64s(&[0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0])
        ],
    )
    .unwrap();
}

#[test]
fn reads_3x_schema() {
    let dir = tmp();
    let path = dir.path().join("v3.db");
    write_v3_database(&path);
    let db = Database::open_read_only(&path).unwrap();
    assert_eq!(db.version(), SchemaVersion::V3);
    assert!(!db.schema().is_current());
    assert_eq!(db.schema().pose_priors, PosePriorLayout::ImageKeyed { covariance: true });
    assert_eq!(db.read_all_cameras().unwrap().len(), 2);
    assert_eq!(db.read_all_rigs().unwrap(), vec![]);
    assert_eq!(db.read_all_frames().unwrap(), vec![]);
    assert_eq!(db.num_rigs().unwrap(), 0);
    let d = db.read_descriptors(1).unwrap().unwrap();
    assert_eq!((d.rows, d.cols, d.type_), (2, 4, 0));
    let p = db.read_all_pose_priors().unwrap();
    assert_eq!(p.len(), 1);
    assert_eq!(p[0].pose_prior_id, 2);
    assert_eq!(p[0].corr_data_id, DataId { sensor_id: SensorId::camera(2), id: 2 });
    assert_eq!(p[0].position_covariance.unwrap()[(1, 1)], 2.0);
    assert!(p[0].gravity.unwrap().iter().all(|v| v.is_nan()));
    let g = db.read_two_view_geometry(1, 2).unwrap().unwrap();
    assert_eq!(g.config, TwoViewGeometryConfig::Uncalibrated);
    assert_eq!(g.f.unwrap()[(0, 2)], 2.0);
    assert_eq!((g.e, g.cam2_from_cam1, g.camera1), (None, None, None));
    // Writing into a 3.x file is refused (no silent migration).
    let rw = Database::open(&path).unwrap();
    assert!(matches!(rw.insert_camera(&camera(9, CameraModelId::Pinhole)), Err(DbError::UnsupportedSchema { .. })));
}

#[test]
fn import_3x_creates_trivial_rigs_and_frames() {
    let dir = tmp();
    let src = dir.path().join("v3.db");
    let dst = dir.path().join("v4.db");
    write_v3_database(&src);
    let before = std::fs::read(&src).unwrap();
    let s = import_database(&src, &dst).unwrap();
    assert_eq!(std::fs::read(&src).unwrap(), before, "the source was modified");
    assert_eq!((s.cameras, s.images, s.rigs, s.frames, s.created_rigs, s.created_frames), (2, 3, 2, 3, 2, 3));
    assert_eq!(
        (s.pose_priors, s.converted_pose_priors, s.keypoints, s.descriptors, s.matches, s.two_view_geometries),
        (1, 1, 2, 1, 1, 1)
    );
    let db = Database::open(&dst).unwrap();
    assert!(db.schema().is_current());
    assert_eq!(db.read_all_rigs().unwrap(), vec![Database::trivial_rig(1, 1), Database::trivial_rig(2, 2)]);
    let frames = db.read_all_frames().unwrap();
    assert_eq!(frames.len(), 3);
    assert_eq!(
        frames[2],
        Frame { frame_id: 3, rig_id: 2, rig_from_world: None, data_ids: vec![DataId { sensor_id: SensorId::camera(2), id: 3 }] }
    );
    let v3 = Database::open_read_only(&src).unwrap();
    assert_eq!(db.read_all_cameras().unwrap(), v3.read_all_cameras().unwrap());
    assert_eq!(db.read_all_keypoints().unwrap(), v3.read_all_keypoints().unwrap());
    assert_eq!(db.read_all_two_view_geometries().unwrap(), v3.read_all_two_view_geometries().unwrap());
    let (a, b) = (db.read_all_pose_priors().unwrap(), v3.read_all_pose_priors().unwrap());
    assert_eq!(a.iter().map(prior_bits).collect::<Vec<_>>(), b.iter().map(prior_bits).collect::<Vec<_>>());
    // No temporary files are left behind.
    let left: Vec<PathBuf> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().path()).collect();
    assert_eq!(left.len(), 2, "{left:?}");
    assert!(matches!(import_database(&src, &dst), Err(DbError::AlreadyExists { .. })));
    assert!(matches!(import_database(&src, &src), Err(DbError::SameFile { .. })));
}

#[test]
fn import_4x_is_exact() {
    let dir = tmp();
    let src = dir.path().join("a.db");
    let dst = dir.path().join("b.db");
    let db = Database::create(&src).unwrap();
    let fx = fill(&db);
    db.close().unwrap();
    let s = import_database(&src, &dst).unwrap();
    assert_eq!((s.created_rigs, s.created_frames), (0, 0));
    check_fixture(&Database::open(&dst).unwrap(), &fx);
}

fn expect_err(path: &Path, f: impl FnOnce(&Database) -> Result<(), DbError>) -> String {
    let e = match Database::open(path) {
        Err(e) => e,
        Ok(db) => f(&db).expect_err("reading the corrupt row succeeded"),
    };
    let msg = e.to_string();
    assert!(msg.contains(&path.display().to_string()), "error does not name the file: {msg}");
    msg
}

#[test]
fn corrupt_inputs_give_clear_errors() {
    let dir = tmp();
    // A text file.
    let text = dir.path().join("notes.db");
    std::fs::write(&text, "this is not a database, just some text that is long enough ......................................")
        .unwrap();
    assert!(matches!(Database::open(&text), Err(DbError::NotSqlite { .. })));
    assert!(matches!(Database::open_read_only(&text), Err(DbError::NotSqlite { .. })));
    assert!(expect_err(&text, |_| Ok(())).contains("not a SQLite database"));
    // A missing file, a directory.
    assert!(matches!(Database::open(dir.path().join("missing.db")), Err(DbError::Open { .. })));
    assert!(matches!(Database::open(dir.path()), Err(DbError::Open { .. })));
    // Another schema.
    let other = dir.path().join("other.db");
    Connection::open(&other).unwrap().execute_batch("CREATE TABLE users (id INTEGER, name TEXT);").unwrap();
    let msg = expect_err(&other, |_| Ok(()));
    assert!(msg.contains("no table 'cameras'"), "{msg}");
    // A missing column.
    let nocol = dir.path().join("nocol.db");
    write_v3_database(&nocol);
    Connection::open(&nocol).unwrap().execute_batch("ALTER TABLE keypoints DROP COLUMN cols;").unwrap();
    let msg = expect_err(&nocol, |_| Ok(()));
    assert!(msg.contains("table 'keypoints' has no column 'cols'"), "{msg}");
    // Partial 4.x tables.
    let partial = dir.path().join("partial.db");
    write_v3_database(&partial);
    Connection::open(&partial)
        .unwrap()
        .execute_batch("CREATE TABLE rigs (rig_id INTEGER, ref_sensor_id INTEGER, ref_sensor_type INTEGER);")
        .unwrap();
    assert!(expect_err(&partial, |_| Ok(())).contains("no table 'rig_sensors'"));

    // Row problems in an otherwise valid file.
    let make = |name: &str, sql: &str| -> PathBuf {
        let p = dir.path().join(name);
        write_v3_database(&p);
        Connection::open(&p).unwrap().execute_batch(sql).unwrap();
        p
    };
    let p = make("trunc.db", "UPDATE keypoints SET data = substr(data, 1, 13) WHERE image_id = 2;");
    let msg = expect_err(&p, |db| db.read_all_keypoints().map(|_| ()));
    assert!(msg.contains("table 'keypoints', image_id=2") && msg.contains("13 bytes") && msg.contains("48 bytes"), "{msg}");
    assert!(expect_err(&p, |db| db.read_keypoints(2).map(|_| ())).contains("image_id=2"));
    let p = make("model.db", "UPDATE cameras SET model = 42 WHERE camera_id = 2;");
    let msg = expect_err(&p, |db| db.read_all_cameras().map(|_| ()));
    assert!(msg.contains("camera_id=2") && msg.contains("unknown camera model id 42"), "{msg}");
    let p = make("fov.db", "UPDATE cameras SET model = 7 WHERE camera_id = 2;");
    assert!(expect_err(&p, |db| db.read_all_cameras().map(|_| ())).contains("FOV"));
    let p = make(
        "nan.db",
        "UPDATE cameras SET params = X'000000000000F87F000000000000F87F000000000000F87F000000000000F87F' WHERE camera_id = 1;",
    );
    let msg = expect_err(&p, |db| db.read_camera(1).map(|_| ()));
    assert!(msg.contains("camera_id=1") && msg.contains("not finite"), "{msg}");
    let p = make("params.db", "UPDATE cameras SET params = X'0000000000000000' WHERE camera_id = 1;");
    assert!(expect_err(&p, |db| db.read_all_cameras().map(|_| ())).contains("needs 4 parameters"));
    let p = make("cols.db", "UPDATE matches SET cols = 3;");
    assert!(expect_err(&p, |db| db.read_all_matches().map(|_| ())).contains("cols=3"));
    let p = make("config.db", "UPDATE two_view_geometries SET config = 12;");
    assert!(expect_err(&p, |db| db.read_all_two_view_geometries().map(|_| ())).contains("config 12"));
    let p = make("rowtype.db", "UPDATE keypoints SET rows = 'many' WHERE image_id = 1;");
    assert!(expect_err(&p, |db| db.read_all_keypoints().map(|_| ())).contains("expected an integer"));
    let p = make("fblob.db", "UPDATE two_view_geometries SET F = X'00';");
    assert!(expect_err(&p, |db| db.read_all_two_view_geometries().map(|_| ())).contains("F: blob has 1 bytes, expected 72"));
    // 3 * 2147483647 + 2: images (3, 2), the larger id first.
    let p = make("pair.db", "UPDATE matches SET pair_id = 6442450943;");
    assert!(expect_err(&p, |db| db.read_all_matches().map(|_| ())).contains("pair_id 6442450943"));

    // Import validates references.
    let p = make("dangling.db", "UPDATE matches SET data = X'0000000009000000', rows = 1;");
    let e = import_database(&p, &dir.path().join("out1.db")).unwrap_err().to_string();
    assert!(e.contains("out of range") && e.contains("image 1 has 2 keypoints, image 2 has 3"), "{e}");
    assert!(!dir.path().join("out1.db").exists());
    let p = make("noimage.db", "PRAGMA foreign_keys=OFF; UPDATE images SET camera_id = 9 WHERE image_id = 3;");
    let e = import_database(&p, &dir.path().join("out2.db")).unwrap_err().to_string();
    assert!(e.contains("image_id=3") && e.contains("camera_id 9"), "{e}");
    let p = make("desc.db", "UPDATE descriptors SET rows = 1, cols = 8;");
    let e = import_database(&p, &dir.path().join("out3.db")).unwrap_err().to_string();
    assert!(e.contains("1 descriptors but 2 keypoints"), "{e}");
    // Nothing but the inputs is left in the directory.
    for e in std::fs::read_dir(dir.path()).unwrap() {
        let name = e.unwrap().file_name().to_string_lossy().into_owned();
        assert!(!name.contains("gluemap-import") && !name.starts_with("out"), "left behind: {name}");
    }
}
