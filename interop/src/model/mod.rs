//! COLMAP sparse models: read and write `cameras`, `images`, `points3D`, `rigs`, `frames`
//! in COLMAP's binary (`.bin`) and text (`.txt`) formats, value-identical with pycolmap 4.2.1.
//!
//! * [`read_model`] reads binary if `cameras.bin` exists, else text (as pycolmap does).
//! * 4.x layout: rigs and frames come from their files; an image's frame is the frame whose
//!   data ids list it. 3.x layout (no rigs/frames, or both empty): one trivial rig per camera
//!   (rig id = camera id) and one frame per image (frame id = image id, rig id = camera id,
//!   `rig_from_world` = the image's `cam_from_world`), as COLMAP's `CreateOneRigPerCamera`
//!   and `CreateFrameForImage` do.
//! * After assembling, [`Reconstruction::check_consistency`] runs; problems become
//!   [`ModelError::Inconsistent`].
//! * [`write_model`] validates the model (the same problems `check_consistency` finds, via a
//!   faster equivalent proof, plus what COLMAP's format cannot hold), then writes all five
//!   files of the 4.x layout. Like COLMAP it writes only frames that have a pose and only the
//!   images of those frames, images in COLMAP's order (frames by id, then sorted data ids);
//!   an image's stored pose is `cam_from_world` computed bit-for-bit as COLMAP does
//!   ([`pose`]). Output is byte-identical to pycolmap's `write_binary`/`write_text` for the
//!   same model whenever pycolmap registered the frames in ascending id order, which is the
//!   case for every model it read from files it wrote.
//! * Writes are atomic per folder ([`crate::replace_dir`]): the five files are written into a
//!   temporary sibling folder, which is then exchanged with the target (one
//!   `renameat2(RENAME_EXCHANGE)` on Linux), so the target is always the complete old model or
//!   the complete new one — after a failed validation or write, and after a killed process.
//!   Everything else in the target folder (the other format's files, a user's notes,
//!   sub-folders) is carried into the new folder; pycolmap also leaves the other format's
//!   files alone, and [`read_model`] prefers `cameras.bin`. No fsync: this protects against
//!   errors and killed processes, not against power loss.
//!
//! Per-file readers for fuzzing and tools: [`binary`]`::*_from_bytes` / `read_*_from` and
//! [`text`]`::*_from_bytes` / `read_*_from`.

pub mod binary;
pub mod error;
pub mod fmt17;
pub mod pose;
pub mod text;

use std::collections::{BTreeMap, HashMap, HashSet};
use std::fs::File;
use std::io;
use std::path::{Path, PathBuf};

use gluemap_core::scene::{
    Camera, CameraId, DataId, Frame, FrameId, Image, ImageId, Point2D, Point3D, Point3DId, Reconstruction, Rig, Rigid3,
    SensorId, SensorType,
};

pub use error::{ErrorKind, ModelError};

use crate::replace_dir::{replace_dir, Carry};
pub use pose::{colmap_cam_from_world, compose_colmap};

/// On-disk format of a sparse model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ModelFormat {
    Binary,
    Text,
}

impl ModelFormat {
    fn ext(self) -> &'static str {
        match self {
            ModelFormat::Binary => "bin",
            ModelFormat::Text => "txt",
        }
    }
}

/// One record of `images.bin` / `images.txt`, before it is tied to its frame.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageRecord {
    pub image_id: ImageId,
    /// The pose stored in the file. In the 4.x layout COLMAP ignores it on reading (the pose
    /// is the frame's); in the 3.x layout it becomes the image's frame pose.
    pub cam_from_world: Rigid3,
    pub camera_id: CameraId,
    pub name: String,
    pub points2d: Vec<Point2D>,
}

/// The parsed files of one model, before assembly.
struct Parts {
    cameras: Vec<Camera>,
    rigs: Option<Vec<Rig>>,
    frames: Option<Vec<Frame>>,
    images: Vec<ImageRecord>,
    points3d: Vec<(Point3DId, Point3D)>,
}

/// Duplicate-id detection that costs nothing while ids come in ascending order (as COLMAP
/// writes them) and falls back to a hash set otherwise.
#[derive(Default)]
pub(crate) struct DupCheck {
    last: Option<u64>,
    seen: Option<HashSet<u64>>,
}

impl DupCheck {
    /// True if `id` was not seen before; `prev` yields the ids seen so far.
    pub(crate) fn is_new<I: Iterator<Item = u64>>(&mut self, id: u64, prev: impl FnOnce() -> I) -> bool {
        if let Some(seen) = &mut self.seen {
            return seen.insert(id);
        }
        match self.last {
            Some(l) if id <= l => {
                let mut s: HashSet<u64> = prev().collect();
                let new = s.insert(id);
                self.seen = Some(s);
                new
            }
            _ => {
                self.last = Some(id);
                true
            }
        }
    }
}

// ---------------------------------------------------------------- reading

fn check_dir(dir: &Path) -> Result<(), ModelError> {
    match std::fs::metadata(dir) {
        Ok(m) if m.is_dir() => Ok(()),
        Ok(_) => Err(ModelError::NotADir(dir.to_path_buf())),
        Err(e) if e.kind() == io::ErrorKind::NotFound => Err(ModelError::MissingDir(dir.to_path_buf())),
        Err(e) => Err(ModelError::io(dir, e)),
    }
}

/// Reads a model directory: binary if `cameras.bin` exists, else text.
pub fn read_model(dir: &Path) -> Result<Reconstruction, ModelError> {
    check_dir(dir)?;
    if dir.join("cameras.bin").is_file() {
        read_model_binary(dir)
    } else if dir.join("cameras.txt").is_file() {
        read_model_text(dir)
    } else {
        Err(ModelError::NoModel(dir.to_path_buf()))
    }
}

/// Reads one model or a mapper's output folder of components: `dir` itself when it holds
/// `cameras.bin` / `cameras.txt`, else its numbered sub-folders `0, 1, …` in numeric order
/// (COLMAP's and gluemap's `<out>/sparse`; other entries are ignored). An empty folder is an
/// output with no component (an empty list); a folder with other entries but no numbered
/// folder is [`ModelError::NoModelOrComponents`].
pub fn read_components(dir: &Path) -> Result<Vec<Reconstruction>, ModelError> {
    check_dir(dir)?;
    if dir.join("cameras.bin").is_file() || dir.join("cameras.txt").is_file() {
        return Ok(vec![read_model(dir)?]);
    }
    let mut any_entry = false;
    let mut numbered: Vec<(u64, std::path::PathBuf)> = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(|e| ModelError::io(dir, e))? {
        let entry = entry.map_err(|e| ModelError::io(dir, e))?;
        any_entry = true;
        let path = entry.path();
        if let Some(index) = entry.file_name().to_str().and_then(|name| name.parse::<u64>().ok()) {
            if path.is_dir() {
                numbered.push((index, path));
            }
        }
    }
    if numbered.is_empty() && any_entry {
        return Err(ModelError::NoModelOrComponents(dir.to_path_buf()));
    }
    numbered.sort();
    numbered.iter().map(|(_, path)| read_model(path)).collect()
}

fn read_file(path: &Path, required: bool) -> Result<Option<Vec<u8>>, ModelError> {
    match std::fs::read(path) {
        Ok(b) => Ok(Some(b)),
        Err(e) if e.kind() == io::ErrorKind::NotFound => {
            if required {
                Err(ModelError::MissingFile(path.to_path_buf()))
            } else {
                Ok(None)
            }
        }
        Err(e) => Err(ModelError::io(path, e)),
    }
}

type Parser<T> = fn(&[u8]) -> Result<T, ModelError>;

fn parse_file<T>(dir: &Path, name: &str, required: bool, parse: Parser<T>) -> Result<Option<T>, ModelError> {
    let path = dir.join(name);
    match read_file(&path, required)? {
        Some(bytes) => parse(&bytes).map(Some).map_err(|e| e.with_file(&path)),
        None => Ok(None),
    }
}

fn required<T>(v: Option<T>, dir: &Path, name: &str) -> Result<T, ModelError> {
    v.ok_or_else(|| ModelError::MissingFile(dir.join(name)))
}

/// Reads `cameras.bin`, `images.bin`, `points3D.bin` and, if present, `rigs.bin` and `frames.bin`.
///
/// `images.bin` and `points3D.bin` (the big ones) are parsed on two threads.
pub fn read_model_binary(dir: &Path) -> Result<Reconstruction, ModelError> {
    check_dir(dir)?;
    let (small, images, points3d) = std::thread::scope(|s| {
        let im = s.spawn(|| parse_file(dir, "images.bin", true, binary::images_from_bytes));
        let small = (|| {
            let cameras = parse_file(dir, "cameras.bin", true, binary::cameras_from_bytes)?;
            let rigs = parse_file(dir, "rigs.bin", false, binary::rigs_from_bytes)?;
            let frames = parse_file(dir, "frames.bin", false, binary::frames_from_bytes)?;
            Ok::<_, ModelError>((cameras, rigs, frames))
        })();
        let pts = parse_file(dir, "points3D.bin", true, binary::points3d_from_bytes);
        let im = im.join().unwrap_or_else(|_| Err(ModelError::WorkerPanicked(dir.join("images.bin"))));
        (small, im, pts)
    });
    let (cameras, rigs, frames) = small?;
    let parts = Parts {
        cameras: required(cameras, dir, "cameras.bin")?,
        rigs,
        frames,
        images: required(images?, dir, "images.bin")?,
        points3d: required(points3d?, dir, "points3D.bin")?,
    };
    assemble(parts, dir, ModelFormat::Binary)
}

/// Reads `cameras.txt`, `images.txt`, `points3D.txt` and, if present, `rigs.txt` and `frames.txt`.
pub fn read_model_text(dir: &Path) -> Result<Reconstruction, ModelError> {
    check_dir(dir)?;
    let parts = Parts {
        cameras: required(parse_file(dir, "cameras.txt", true, text::cameras_from_bytes)?, dir, "cameras.txt")?,
        rigs: parse_file(dir, "rigs.txt", false, text::rigs_from_bytes)?,
        frames: parse_file(dir, "frames.txt", false, text::frames_from_bytes)?,
        images: required(parse_file(dir, "images.txt", true, text::images_from_bytes)?, dir, "images.txt")?,
        points3d: required(parse_file(dir, "points3D.txt", true, text::points3d_from_bytes)?, dir, "points3D.txt")?,
    };
    assemble(parts, dir, ModelFormat::Text)
}

/// Ties images to frames (4.x) or creates trivial rigs and frames (3.x), builds the
/// reconstruction and checks it.
fn assemble(parts: Parts, dir: &Path, format: ModelFormat) -> Result<Reconstruction, ModelError> {
    let ext = format.ext();
    let images_file = dir.join(format!("images.{ext}"));
    let frames_file = dir.join(format!("frames.{ext}"));
    let legacy = parts.rigs.as_ref().is_none_or(|r| r.is_empty()) && parts.frames.as_ref().is_none_or(|f| f.is_empty());
    let frames_missing = parts.frames.is_none();

    let cameras: BTreeMap<CameraId, Camera> = parts.cameras.into_iter().map(|c| (c.camera_id, c)).collect();
    let rigs: BTreeMap<_, Rig>;
    let frames: BTreeMap<FrameId, Frame>;
    let images: BTreeMap<ImageId, Image>;
    if legacy {
        // COLMAP CreateOneRigPerCamera + CreateFrameForImage.
        rigs = cameras.keys().map(|&id| (id, Rig::trivial(id, id))).collect();
        let mut fr = Vec::with_capacity(parts.images.len());
        let mut im = Vec::with_capacity(parts.images.len());
        for r in parts.images {
            fr.push((
                r.image_id,
                Frame {
                    frame_id: r.image_id,
                    rig_id: r.camera_id,
                    rig_from_world: Some(r.cam_from_world),
                    data_ids: vec![DataId { sensor_id: SensorId::camera(r.camera_id), id: r.image_id as u64 }],
                },
            ));
            im.push((
                r.image_id,
                Image {
                    image_id: r.image_id,
                    name: r.name,
                    camera_id: r.camera_id,
                    frame_id: r.image_id,
                    points2d: r.points2d,
                },
            ));
        }
        frames = fr.into_iter().collect();
        images = im.into_iter().collect();
    } else {
        rigs = parts.rigs.unwrap_or_default().into_iter().map(|r| (r.rig_id, r)).collect::<BTreeMap<_, _>>();
        let frame_list = parts.frames.unwrap_or_default();
        let mut image_to_frame: HashMap<ImageId, (FrameId, SensorId)> = HashMap::with_capacity(parts.images.len());
        for f in &frame_list {
            for d in &f.data_ids {
                if d.sensor_id.sensor_type != SensorType::Camera || d.id > u32::MAX as u64 {
                    continue; // non-image data, or an id no image can have (check_consistency reports it)
                }
                let image_id = d.id as ImageId;
                if let Some((first, _)) = image_to_frame.insert(image_id, (f.frame_id, d.sensor_id)) {
                    return Err(ModelError::Reference {
                        file: frames_file,
                        kind: ErrorKind::ImageInTwoFrames { image_id, first, second: f.frame_id },
                    });
                }
            }
        }
        let mut im = Vec::with_capacity(parts.images.len());
        for r in parts.images {
            let Some(&(frame_id, sensor)) = image_to_frame.get(&r.image_id) else {
                return Err(ModelError::Reference {
                    file: images_file,
                    kind: ErrorKind::ImageWithoutFrame {
                        image_id: r.image_id,
                        hint: if frames_missing {
                            " (the frames file is missing; a 4.x model needs rigs and frames)"
                        } else {
                            ""
                        },
                    },
                });
            };
            if sensor != SensorId::camera(r.camera_id) {
                return Err(ModelError::Reference {
                    file: images_file,
                    kind: ErrorKind::SensorMismatch {
                        image_id: r.image_id,
                        camera_id: r.camera_id,
                        frame_id,
                        sensor: format!("{} {}", sensor.sensor_type.name(), sensor.id),
                    },
                });
            }
            im.push((
                r.image_id,
                Image { image_id: r.image_id, name: r.name, camera_id: r.camera_id, frame_id, points2d: r.points2d },
            ));
        }
        frames = frame_list.into_iter().map(|f| (f.frame_id, f)).collect();
        images = im.into_iter().collect();
    }
    let points3d: BTreeMap<Point3DId, Point3D> = parts.points3d.into_iter().collect();
    let rec = Reconstruction { cameras, rigs, frames, images, points3d };
    rec.check_consistency().map_err(|errors| ModelError::Inconsistent { dir: dir.to_path_buf(), errors })?;
    Ok(rec)
}

// ---------------------------------------------------------------- writing helpers

/// A rig's non-reference sensors sorted by `(type, id)`, the order of COLMAP's `std::map`.
pub(crate) fn sorted_sensors(rig: &Rig) -> Vec<&(SensorId, Option<Rigid3>)> {
    let mut v: Vec<_> = rig.non_ref_sensors.iter().collect();
    v.sort_by_key(|(s, _)| *s);
    v
}

/// The images COLMAP writes, in its order, with their `cam_from_world`: frames with a pose by
/// ascending id (the order in which COLMAP registers frames read from a file), then the
/// frame's camera data ids in sorted order.
pub(crate) fn registered_images(rec: &Reconstruction) -> Result<Vec<(&Image, Rigid3)>, String> {
    let mut out = Vec::new();
    for f in rec.frames.values() {
        if f.rig_from_world.is_none() {
            continue;
        }
        let rig = rec
            .rigs
            .get(&f.rig_id)
            .ok_or_else(|| format!("frame {} refers to missing rig {}", f.frame_id, f.rig_id))?;
        let mut ids: Vec<&DataId> =
            f.data_ids.iter().filter(|d| d.sensor_id.sensor_type == SensorType::Camera).collect();
        ids.sort();
        for d in ids {
            let im = u32::try_from(d.id)
                .ok()
                .and_then(|id| rec.images.get(&id))
                .ok_or_else(|| format!("frame {} lists missing image {}", f.frame_id, d.id))?;
            let pose = pose::sensor_from_world_colmap(rig, f, SensorId::camera(im.camera_id)).ok_or_else(|| {
                format!(
                    "image {} (camera {}) is registered in frame {} but rig {} has no pose for its sensor",
                    im.image_id, im.camera_id, f.frame_id, rig.rig_id
                )
            })?;
            out.push((im, pose));
        }
    }
    Ok(out)
}

/// Checks that `rec` can be written in COLMAP's format and read back unchanged.
fn validate_for_write(rec: &Reconstruction, format: ModelFormat, dir: &Path) -> Result<(), ModelError> {
    let unwritable = |problem: String| ModelError::Unwritable { dir: dir.to_path_buf(), problem };
    rec.check_consistency().map_err(|errors| ModelError::Inconsistent { dir: dir.to_path_buf(), errors })?;
    // Frames and images must agree on membership (COLMAP derives an image's frame from the
    // frames' data ids).
    let mut image_to_frame: HashMap<ImageId, (FrameId, u32)> = HashMap::with_capacity(rec.images.len());
    for f in rec.frames.values() {
        for d in f.data_ids.iter().filter(|d| d.sensor_id.sensor_type == SensorType::Camera) {
            let id = d.id as ImageId; // check_consistency ensured the image exists
            if let Some((first, _)) = image_to_frame.insert(id, (f.frame_id, d.sensor_id.id)) {
                return Err(unwritable(format!("image {id} is listed in frames {first} and {}", f.frame_id)));
            }
        }
    }
    for im in rec.images.values() {
        match image_to_frame.get(&im.image_id) {
            Some(&(fid, cam)) if fid == im.frame_id && cam == im.camera_id => {}
            Some(&(fid, cam)) => {
                return Err(unwritable(format!(
                    "image {} says frame {} camera {}, but frame {fid} lists it under camera {cam}",
                    im.image_id, im.frame_id, im.camera_id
                )))
            }
            None => {
                return Err(unwritable(format!(
                    "image {}'s frame {} does not list it in its data ids",
                    im.image_id, im.frame_id
                )))
            }
        }
        let registered = rec.frames.get(&im.frame_id).is_some_and(|f| f.is_registered());
        if !registered {
            if let Some(p) = im.points2d.iter().find_map(|p| p.point3d_id) {
                return Err(unwritable(format!(
                    "image {} is not registered but observes point3D {p}; COLMAP stores registered images only \
                     (delete the observations before deregistering)",
                    im.image_id
                )));
            }
            continue;
        }
        match format {
            ModelFormat::Binary if im.name.as_bytes().contains(&0) => {
                return Err(unwritable(format!("image {} name contains a NUL byte", im.image_id)));
            }
            ModelFormat::Text
                if im.name.is_empty() || im.name.contains(['\n', '\r']) || im.name.trim_ascii() != im.name =>
            {
                return Err(unwritable(format!(
                    "image {} name {:?} cannot be stored in images.txt (empty, line break, or leading/trailing space)",
                    im.image_id, im.name
                )));
            }
            _ => {}
        }
    }
    for rig in rec.rigs.values() {
        if rig.non_ref_sensors.iter().any(|(_, p)| p.is_some_and(|p| !p.is_finite())) {
            return Err(unwritable(format!("rig {} has a non-finite sensor_from_rig", rig.rig_id)));
        }
        let mut all: Vec<SensorId> = rig.non_ref_sensors.iter().map(|(s, _)| *s).collect();
        all.push(rig.ref_sensor_id);
        if binary::has_duplicate(&all).is_some() {
            return Err(unwritable(format!("rig {} lists a sensor twice", rig.rig_id)));
        }
    }
    for f in rec.frames.values() {
        if binary::has_duplicate(&f.data_ids).is_some() {
            return Err(unwritable(format!("frame {} lists a data id twice", f.frame_id)));
        }
    }
    if let Some((id, _)) = rec.points3d.iter().find(|(_, p)| !p.error.is_finite()) {
        return Err(unwritable(format!("point3D {id} has a non-finite error")));
    }
    if let Some(id) = rec.points3d.keys().find(|&&id| id == u64::MAX) {
        return Err(unwritable(format!("point3D id {id} is COLMAP's invalid id")));
    }
    // Every registered image must have a known sensor pose.
    registered_images(rec).map_err(unwritable)?;
    Ok(())
}

type FileWriter = fn(&Reconstruction, &mut File) -> io::Result<()>;

/// Writes a model into `dir` (created if missing): all five files of the 4.x layout.
pub fn write_model(rec: &Reconstruction, dir: &Path, format: ModelFormat) -> Result<(), ModelError> {
    validate_for_write(rec, format, dir)?;
    std::fs::create_dir_all(dir).map_err(|e| ModelError::io(dir, e))?;
    let files: [(&str, FileWriter); 5] = match format {
        ModelFormat::Binary => [
            ("cameras.bin", binary::write_cameras::<File>),
            ("images.bin", binary::write_images::<File>),
            ("points3D.bin", binary::write_points3d::<File>),
            ("rigs.bin", binary::write_rigs::<File>),
            ("frames.bin", binary::write_frames::<File>),
        ],
        ModelFormat::Text => [
            ("cameras.txt", text::write_cameras::<File>),
            ("images.txt", text::write_images::<File>),
            ("points3D.txt", text::write_points3d::<File>),
            ("rigs.txt", text::write_rigs::<File>),
            ("frames.txt", text::write_frames::<File>),
        ],
    };
    replace_dir(dir, Carry::OtherEntries, ModelError::io, |tmp| write_files(rec, tmp, &files))
}

/// Writes every file into the fresh folder `dir` (the two big ones on their own threads).
fn write_files(rec: &Reconstruction, dir: &Path, files: &[(&str, FileWriter)]) -> Result<(), ModelError> {
    let write_one = |path: &Path, f: FileWriter| -> Result<(), ModelError> {
        let mut file = File::options().write(true).create_new(true).open(path).map_err(|e| ModelError::io(path, e))?;
        f(rec, &mut file).map_err(|e| ModelError::io(path, e))
    };
    let paths: Vec<PathBuf> = files.iter().map(|(name, _)| dir.join(name)).collect();
    let results: Vec<Result<(), ModelError>> = std::thread::scope(|s| {
        let handles: Vec<_> = files
            .iter()
            .zip(&paths)
            .map(|((name, f), path)| {
                let big = name.starts_with("images") || name.starts_with("points3D");
                if big {
                    let f = *f;
                    Err(s.spawn(move || write_one(path, f)))
                } else {
                    Ok(write_one(path, *f))
                }
            })
            .collect();
        handles
            .into_iter()
            .zip(&paths)
            .map(|(h, path)| match h {
                Ok(r) => r,
                Err(j) => j.join().unwrap_or_else(|_| Err(ModelError::WorkerPanicked(path.clone()))),
            })
            .collect()
    });
    results.into_iter().find_map(Result::err).map_or(Ok(()), Err)
}

#[cfg(test)]
mod tests;
