//! [`import_database`]: read any COLMAP database (3.x or 4.x), validate every row, and write
//! a fresh COLMAP 4.2 database.
//!
//! * The source is opened read-only and never modified.
//! * The destination is written to a temporary file next to it, in one transaction, and
//!   renamed into place only when complete; it must not exist beforehand.
//! * Ids are kept. Sources without rigs get one trivial rig per camera (`rig_id =
//!   camera_id`); sources without frames get one frame per image (`frame_id = image_id`, in the
//!   rig of the image's camera) — what COLMAP 4's `DatabaseCache::Load` does for such files.
//!   3.x pose priors are converted as COLMAP 4's schema migration does (see
//!   [`super::PosePrior`]).
//! * Validation beyond what the readers check (they already check types, blob sizes, camera
//!   models, parameter counts and finiteness, enum values and pair ids): references between
//!   tables (image → camera, frame → rig → sensors, frame data → image, pose prior → image,
//!   pair → images), one frame per image, unique image names, finite keypoints and two-view
//!   matrices, descriptor count = keypoint count, and match indices below the keypoint counts.
//!   The first problem found is returned as [`DbError::Row`] naming the source file.

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};

use gluemap_core::scene::{CameraId, ImageId, Rig, RigId, SensorId, SensorType};

use super::blob::first_non_finite;
use super::error::{DbError, DecodeError};
use super::pair_id::image_ids_from_pair_id;
use super::schema::{PosePriorLayout, SchemaVersion};
use super::types::{ImageRow, Matches};
use super::Database;

/// What [`import_database`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ImportSummary {
    pub source_version: SchemaVersion,
    pub cameras: usize,
    pub images: usize,
    pub rigs: usize,
    pub frames: usize,
    pub pose_priors: usize,
    /// Rows of keypoints / descriptors / matches / two-view geometries.
    pub keypoints: usize,
    pub descriptors: usize,
    pub matches: usize,
    pub two_view_geometries: usize,
    /// Trivial rigs / frames created because the source had none.
    pub created_rigs: usize,
    pub created_frames: usize,
    /// Pose priors converted from the 3.x (image-keyed) layout.
    pub converted_pose_priors: usize,
}

/// Removes the temporary file (and SQLite side files) unless it was renamed into place.
struct TempFile {
    path: PathBuf,
    keep: bool,
}

impl TempFile {
    fn side_files(&self) -> Vec<PathBuf> {
        ["-journal", "-wal", "-shm"]
            .iter()
            .map(|s| {
                let mut p = self.path.as_os_str().to_owned();
                p.push(s);
                PathBuf::from(p)
            })
            .collect()
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        if !self.keep {
            let _ = std::fs::remove_file(&self.path);
        }
        for p in self.side_files() {
            let _ = std::fs::remove_file(p);
        }
    }
}

fn bad(src: &Database, table: &'static str, key: impl Into<String>, msg: String) -> DbError {
    src.row_err(table, key, DecodeError::Invalid(msg))
}

/// Reads `src` (COLMAP 3.x or 4.x), validates every row and writes a new COLMAP 4.2 database
/// at `dst` (see the module documentation). `src` is never modified; on error nothing is left
/// at `dst`.
pub fn import_database(src: &Path, dst: &Path) -> Result<ImportSummary, DbError> {
    if dst.exists() {
        let same = match (std::fs::canonicalize(src), std::fs::canonicalize(dst)) {
            (Ok(a), Ok(b)) => a == b,
            _ => false,
        };
        return Err(if same {
            DbError::SameFile { path: dst.to_path_buf() }
        } else {
            DbError::AlreadyExists { path: dst.to_path_buf() }
        });
    }
    let source = Database::open_read_only(src)?;

    let file_name = dst.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "database.db".into());
    let dir = match dst.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    if !dir.is_dir() {
        return Err(DbError::Io {
            path: dst.to_path_buf(),
            context: "the destination's directory does not exist",
            source: std::io::Error::from(std::io::ErrorKind::NotFound),
        });
    }
    let temp = TempFile { path: dir.join(format!(".{file_name}.gluemap-import-{}.tmp", std::process::id())), keep: false };
    for p in std::iter::once(temp.path.clone()).chain(temp.side_files()) {
        if p.exists() {
            std::fs::remove_file(&p).map_err(|e| DbError::Io {
                path: p.clone(),
                context: "removing a stale temporary file",
                source: e,
            })?;
        }
    }

    let out = Database::create(&temp.path)?;
    out.set_synchronous_off()?;
    let summary = out.transaction(|out| copy_all(&source, out))?;
    out.close()?;
    drop(source);

    std::fs::File::open(&temp.path).and_then(|f| f.sync_all()).map_err(|e| DbError::Io {
        path: temp.path.clone(),
        context: "flushing the new database to disk",
        source: e,
    })?;
    std::fs::rename(&temp.path, dst).map_err(|e| DbError::Io {
        path: dst.to_path_buf(),
        context: "moving the new database into place",
        source: e,
    })?;
    let mut temp = temp;
    temp.keep = true;
    if let Ok(d) = std::fs::File::open(&dir) {
        let _ = d.sync_all();
    }
    Ok(summary)
}

fn copy_all(src: &Database, out: &Database) -> Result<ImportSummary, DbError> {
    let mut s = ImportSummary {
        source_version: src.version(),
        cameras: 0,
        images: 0,
        rigs: 0,
        frames: 0,
        pose_priors: 0,
        keypoints: 0,
        descriptors: 0,
        matches: 0,
        two_view_geometries: 0,
        created_rigs: 0,
        created_frames: 0,
        converted_pose_priors: 0,
    };

    // Cameras (the reader checks model, parameter count and finiteness).
    let cameras = src.read_all_cameras()?;
    let camera_ids: HashSet<CameraId> = cameras.iter().map(|c| c.camera_id).collect();
    for c in &cameras {
        out.insert_camera(c)?;
    }
    s.cameras = cameras.len();

    // Images.
    let images = src.read_all_images()?;
    let mut names = HashSet::new();
    let mut image_camera: HashMap<ImageId, CameraId> = HashMap::new();
    for im in &images {
        let key = format!("image_id={}", im.image_id);
        if !camera_ids.contains(&im.camera_id) {
            return Err(bad(src, "images", key, format!("camera_id {} is not in table 'cameras'", im.camera_id)));
        }
        if !names.insert(im.name.as_str()) {
            return Err(bad(src, "images", key, format!("name '{}' is used by another image", im.name)));
        }
        image_camera.insert(im.image_id, im.camera_id);
    }

    // Rigs: the source's, or one trivial rig per camera.
    let mut rigs = src.read_all_rigs()?;
    if rigs.is_empty() {
        rigs = cameras.iter().map(|c| Database::trivial_rig(c.camera_id, c.camera_id)).collect();
        s.created_rigs = rigs.len();
    }
    let mut rig_of_sensor: HashMap<SensorId, RigId> = HashMap::new();
    for rig in &rigs {
        let key = format!("rig_id={}", rig.rig_id);
        let sensors = std::iter::once((rig.ref_sensor_id, None)).chain(rig.non_ref_sensors.iter().map(|(s, p)| (*s, Some(p))));
        for (sensor, pose) in sensors {
            if sensor.sensor_type == SensorType::Invalid {
                return Err(bad(src, "rigs", key, "a sensor has type INVALID".into()));
            }
            if sensor.sensor_type == SensorType::Camera && !camera_ids.contains(&sensor.id) {
                return Err(bad(src, "rigs", key, format!("camera sensor {} is not in table 'cameras'", sensor.id)));
            }
            if let Some(other) = rig_of_sensor.insert(sensor, rig.rig_id) {
                return Err(bad(
                    src,
                    "rigs",
                    key,
                    format!("sensor {:?} {} is also in rig {other}", sensor.sensor_type, sensor.id),
                ));
            }
            if let Some(Some(p)) = pose {
                if !p.is_finite() {
                    return Err(bad(src, "rig_sensors", key, format!("sensor_from_rig of sensor {} is not finite", sensor.id)));
                }
            }
        }
        out.insert_rig(rig)?;
    }
    s.rigs = rigs.len();
    let rigs_by_id: HashMap<RigId, &Rig> = rigs.iter().map(|r| (r.rig_id, r)).collect();

    // Frames: the source's, or one trivial frame per image.
    let mut frames = src.read_all_frames()?;
    if frames.is_empty() {
        for im in &images {
            let Some(&rig_id) = rig_of_sensor.get(&SensorId::camera(im.camera_id)) else {
                return Err(bad(
                    src,
                    "images",
                    format!("image_id={}", im.image_id),
                    format!("the database has no frames, and camera {} is in no rig to make one from", im.camera_id),
                ));
            };
            frames.push(Database::trivial_frame(im.image_id, rig_id, im));
        }
        s.created_frames = frames.len();
    }
    let mut frame_of_image: HashMap<ImageId, u32> = HashMap::new();
    for frame in &frames {
        let key = format!("frame_id={}", frame.frame_id);
        let Some(rig) = rigs_by_id.get(&frame.rig_id) else {
            return Err(bad(src, "frames", key, format!("rig_id {} is not in table 'rigs'", frame.rig_id)));
        };
        for d in &frame.data_ids {
            if !rig.has_sensor(d.sensor_id) {
                return Err(bad(
                    src,
                    "frame_data",
                    key,
                    format!("sensor {:?} {} is not in rig {}", d.sensor_id.sensor_type, d.sensor_id.id, rig.rig_id),
                ));
            }
            if d.sensor_id.sensor_type == SensorType::Camera {
                let image_id = ImageId::try_from(d.id).ok().filter(|i| image_camera.contains_key(i));
                let Some(image_id) = image_id else {
                    return Err(bad(src, "frame_data", key, format!("image {} is not in table 'images'", d.id)));
                };
                if image_camera.get(&image_id) != Some(&d.sensor_id.id) {
                    return Err(bad(
                        src,
                        "frame_data",
                        key,
                        format!(
                            "image {image_id} is listed with camera {}, but its camera is {:?}",
                            d.sensor_id.id,
                            image_camera.get(&image_id)
                        ),
                    ));
                }
                if let Some(other) = frame_of_image.insert(image_id, frame.frame_id) {
                    return Err(bad(src, "frame_data", key, format!("image {image_id} is also in frame {other}")));
                }
            }
        }
        out.insert_frame(frame)?;
    }
    s.frames = frames.len();
    for im in &images {
        if !frame_of_image.contains_key(&im.image_id) {
            return Err(bad(src, "images", format!("image_id={}", im.image_id), "the image is in no frame".into()));
        }
        out.insert_image(&ImageRow { image_id: im.image_id, name: im.name.clone(), camera_id: im.camera_id })?;
    }
    s.images = images.len();

    // Pose priors.
    for p in src.read_all_pose_priors()? {
        let d = p.corr_data_id;
        if d.sensor_id.sensor_type == SensorType::Camera {
            let image = ImageId::try_from(d.id).ok().and_then(|i| image_camera.get(&i));
            if image != Some(&d.sensor_id.id) {
                return Err(bad(
                    src,
                    "pose_priors",
                    format!("pose_prior_id={}", p.pose_prior_id),
                    format!("corr_data_id {} / camera {} is not an image of that camera", d.id, d.sensor_id.id),
                ));
            }
        }
        out.insert_pose_prior(&p)?;
        s.pose_priors += 1;
    }
    if matches!(src.schema().pose_priors, PosePriorLayout::ImageKeyed { .. }) {
        s.converted_pose_priors = s.pose_priors;
    }

    // Keypoints.
    let mut num_keypoints: HashMap<ImageId, usize> = HashMap::new();
    src.for_each_keypoints(|(image_id, k)| {
        let key = format!("image_id={image_id}");
        if !image_camera.contains_key(&image_id) {
            return Err(bad(src, "keypoints", key, "the image is not in table 'images'".into()));
        }
        if let Some((i, v)) = k.data.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(src.row_err("keypoints", key, DecodeError::NonFinite { what: "keypoints", index: i, value: *v as f64 }));
        }
        out.write_keypoints(image_id, &k)?;
        num_keypoints.insert(image_id, k.rows);
        s.keypoints += 1;
        Ok(())
    })?;

    // Descriptors.
    src.for_each_descriptors(|(image_id, d)| {
        let key = format!("image_id={image_id}");
        if !image_camera.contains_key(&image_id) {
            return Err(bad(src, "descriptors", key, "the image is not in table 'images'".into()));
        }
        if let Some(&n) = num_keypoints.get(&image_id) {
            if n != d.rows {
                return Err(bad(src, "descriptors", key, format!("{} descriptors but {} keypoints", d.rows, n)));
            }
        }
        out.write_descriptors(image_id, &d)?;
        s.descriptors += 1;
        Ok(())
    })?;

    // Matches and two-view geometries: images exist, indices within the keypoints.
    let check_pair = |table: &'static str, pair_id: u64, m: &Matches| -> Result<(ImageId, ImageId), DbError> {
        let key = format!("pair_id={pair_id}");
        let (a, b) = image_ids_from_pair_id(pair_id).map_err(|e| src.row_err(table, key.clone(), e))?;
        for id in [a, b] {
            if !image_camera.contains_key(&id) {
                return Err(bad(src, table, key, format!("image {id} is not in table 'images'")));
            }
        }
        let (na, nb) = (num_keypoints.get(&a).copied().unwrap_or(0), num_keypoints.get(&b).copied().unwrap_or(0));
        if let Some((i, [x, y])) = m.0.iter().enumerate().find(|(_, [x, y])| *x as usize >= na || *y as usize >= nb) {
            return Err(bad(
                src,
                table,
                key,
                format!("match {i} = ({x}, {y}) is out of range: image {a} has {na} keypoints, image {b} has {nb}"),
            ));
        }
        Ok((a, b))
    };
    src.for_each_matches(|(pair_id, m)| {
        let (a, b) = check_pair("matches", pair_id, &m)?;
        out.write_matches(a, b, &m)?;
        s.matches += 1;
        Ok(())
    })?;
    src.for_each_two_view_geometry(|(pair_id, g)| {
        let (a, b) = check_pair("two_view_geometries", pair_id, &g.inlier_matches)?;
        let key = format!("pair_id={pair_id}");
        for (what, m) in [("F", &g.f), ("E", &g.e), ("H", &g.h)] {
            if let Some((index, value)) = m.as_ref().and_then(|m| first_non_finite(m.as_slice())) {
                return Err(src.row_err("two_view_geometries", key, DecodeError::NonFinite { what, index, value }));
            }
        }
        if g.cam2_from_cam1.is_some_and(|p| !p.is_finite()) {
            return Err(bad(src, "two_view_geometries", key, "qvec/tvec are not finite".into()));
        }
        out.write_two_view_geometry(a, b, &g)?;
        s.two_view_geometries += 1;
        Ok(())
    })?;
    Ok(s)
}
