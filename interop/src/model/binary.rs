//! COLMAP 4.x binary sparse-model files: `cameras.bin`, `rigs.bin`, `frames.bin`,
//! `images.bin`, `points3D.bin`.
//!
//! Layouts (all little-endian, no header; COLMAP `reconstruction_io_binary.cc`):
//!
//! ```text
//! cameras.bin   u64 n; n × { u32 camera_id, i32 model_id, u64 width, u64 height, f64 params[num_params(model)] }
//! rigs.bin      u64 n; n × { u32 rig_id, u32 num_sensors,
//!                            [i32 ref_type, u32 ref_id]                       if num_sensors > 0
//!                            (num_sensors−1) × { i32 type, u32 id, u8 has_pose, [f64 qw qx qy qz tx ty tz] if has_pose } }
//! frames.bin    u64 n; n × { u32 frame_id, u32 rig_id, f64 rig_from_world[qw qx qy qz tx ty tz],
//!                            u32 num_data_ids, num_data_ids × { i32 sensor_type, u32 sensor_id, u64 data_id } }
//! images.bin    u64 n; n × { u32 image_id, f64 cam_from_world[qw qx qy qz tx ty tz], u32 camera_id,
//!                            name bytes + NUL, u64 num_points2D, num_points2D × { f64 x, f64 y, u64 point3D_id } }
//! points3D.bin  u64 n; n × { u64 point3D_id, f64 x y z, u8 r g b, f64 error,
//!                            u64 track_length, track_length × { u32 image_id, u32 point2D_idx } }
//! ```
//!
//! `point3D_id = u64::MAX` (COLMAP's `kInvalidPoint3DId`) marks a 2D point without 3D point.
//! COLMAP writes only frames that have a pose and only images of such frames (in the order
//! of the frames, then of the frame's data ids); a frames.bin record therefore always has a pose.
//!
//! The readers take the whole file as a byte slice, check every count against the bytes
//! left before allocating, reject NaN/inf and trailing bytes, and never panic.

use std::collections::HashSet;
use std::io::{self, BufWriter, Read, Write};
use std::path::PathBuf;

use gluemap_core::scene::{
    Camera, CameraModelId, DataId, Frame, Point2D, Point3D, Point3DId, Reconstruction, Rig, Rigid3, SensorId,
    SensorType, TrackElement,
};
use nalgebra::{Vector2, Vector3};

use super::error::{ErrorKind, ModelError};
use super::{registered_images, DupCheck, ImageRecord};

const INVALID_POINT3D_ID: u64 = u64::MAX;

/// Smallest possible record sizes, used to bound counts before allocating.
const MIN_CAMERA: u64 = 4 + 4 + 8 + 8;
const MIN_RIG: u64 = 4 + 4;
const MIN_SENSOR: u64 = 4 + 4 + 1;
const MIN_FRAME: u64 = 4 + 4 + 56 + 4;
const DATA_ID: u64 = 4 + 4 + 8;
const MIN_IMAGE: u64 = 4 + 56 + 4 + 1 + 8;
const POINT2D: u64 = 8 + 8 + 8;
const MIN_POINT3D: u64 = 8 + 24 + 3 + 8 + 8;
const TRACK_EL: u64 = 4 + 4;

/// A parse failure at a byte offset (turned into [`ModelError::Binary`]).
struct PErr {
    offset: u64,
    kind: ErrorKind,
}

type PResult<T> = Result<T, PErr>;

struct Cursor<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Cursor<'a> {
    fn new(buf: &'a [u8]) -> Self {
        Self { buf, pos: 0 }
    }

    fn remaining(&self) -> u64 {
        (self.buf.len() - self.pos) as u64
    }

    fn err(&self, kind: ErrorKind) -> PErr {
        PErr { offset: self.pos as u64, kind }
    }

    fn take(&mut self, n: u64, what: &'static str) -> PResult<&'a [u8]> {
        if n > self.remaining() {
            return Err(self.err(ErrorKind::Truncated { what, needed: n, available: self.remaining() }));
        }
        let s = &self.buf[self.pos..self.pos + n as usize];
        self.pos += n as usize;
        Ok(s)
    }

    fn array<const N: usize>(&mut self, what: &'static str) -> PResult<[u8; N]> {
        let s = self.take(N as u64, what)?;
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        Ok(a)
    }

    fn u8(&mut self, what: &'static str) -> PResult<u8> {
        Ok(self.array::<1>(what)?[0])
    }
    fn u32(&mut self, what: &'static str) -> PResult<u32> {
        self.array(what).map(u32::from_le_bytes)
    }
    fn i32(&mut self, what: &'static str) -> PResult<i32> {
        self.array(what).map(i32::from_le_bytes)
    }
    fn u64(&mut self, what: &'static str) -> PResult<u64> {
        self.array(what).map(u64::from_le_bytes)
    }

    /// A finite f64.
    fn f64(&mut self, what: &'static str) -> PResult<f64> {
        let at = self.pos as u64;
        let v = f64::from_le_bytes(self.array(what)?);
        if !v.is_finite() {
            return Err(PErr { offset: at, kind: ErrorKind::NonFinite { what, value: v } });
        }
        Ok(v)
    }

    /// `qw qx qy qz tx ty tz`, all finite, quaternion kept exactly as stored.
    fn pose(&mut self, what: &'static str) -> PResult<Rigid3> {
        let mut v = [0.0; 7];
        for x in &mut v {
            *x = self.f64(what)?;
        }
        Ok(Rigid3::from_colmap([v[0], v[1], v[2], v[3]], [v[4], v[5], v[6]]))
    }

    /// A u64 count of records of at least `min_size` bytes each, checked against the bytes left.
    fn count(&mut self, what: &'static str, min_size: u64) -> PResult<usize> {
        let at = self.pos as u64;
        let n = self.u64(what)?;
        self.check_count(at, what, n, min_size)
    }

    fn check_count(&self, at: u64, what: &'static str, n: u64, min_size: u64) -> PResult<usize> {
        let remaining = self.remaining();
        let max = remaining / min_size.max(1);
        if n > max {
            return Err(PErr { offset: at, kind: ErrorKind::CountTooLarge { what, count: n, max, remaining } });
        }
        Ok(n as usize)
    }

    fn sensor_type(&mut self) -> PResult<SensorType> {
        let at = self.pos as u64;
        let v = self.i32("sensor type")?;
        SensorType::from_i32(v).ok_or(PErr { offset: at, kind: ErrorKind::UnknownSensorType(v.to_string()) })
    }

    fn finish(&self) -> PResult<()> {
        if self.remaining() > 0 {
            return Err(self.err(ErrorKind::TrailingBytes { count: self.remaining() }));
        }
        Ok(())
    }
}

fn wrap<T>(file: &str, r: PResult<T>) -> Result<T, ModelError> {
    r.map_err(|e| ModelError::Binary { file: PathBuf::from(file), offset: e.offset, kind: e.kind })
}

fn read_all(r: &mut impl Read, file: &str) -> Result<Vec<u8>, ModelError> {
    let mut v = Vec::new();
    r.read_to_end(&mut v).map_err(|e| ModelError::io(std::path::Path::new(file), e))?;
    Ok(v)
}

fn sensor_string(s: SensorId) -> String {
    format!("{} {}", s.sensor_type.name(), s.id)
}

/// Detects duplicates in small lists without quadratic cost on big ones.
pub(crate) fn has_duplicate<T: Eq + std::hash::Hash + Copy>(items: &[T]) -> Option<T> {
    if items.len() <= 16 {
        for (i, a) in items.iter().enumerate() {
            if items[..i].contains(a) {
                return Some(*a);
            }
        }
        return None;
    }
    let mut seen = HashSet::with_capacity(items.len());
    items.iter().find(|a| !seen.insert(**a)).copied()
}

// ---------------------------------------------------------------- readers

/// Parses `cameras.bin`. Errors name the file `cameras.bin`; [`ModelError::with_file`] sets a path.
pub fn cameras_from_bytes(bytes: &[u8]) -> Result<Vec<Camera>, ModelError> {
    wrap("cameras.bin", parse_cameras(bytes))
}

/// Reads `cameras.bin` from a stream (all of it).
pub fn read_cameras_from(r: &mut impl Read) -> Result<Vec<Camera>, ModelError> {
    cameras_from_bytes(&read_all(r, "cameras.bin")?)
}

fn parse_cameras(bytes: &[u8]) -> PResult<Vec<Camera>> {
    let mut c = Cursor::new(bytes);
    let n = c.count("cameras", MIN_CAMERA)?;
    let mut out: Vec<Camera> = Vec::with_capacity(n);
    let mut dup = DupCheck::default();
    for _ in 0..n {
        let at = c.pos as u64;
        let camera_id = c.u32("camera_id")?;
        if !dup.is_new(camera_id as u64, || out.iter().map(|c| c.camera_id as u64)) {
            return Err(PErr { offset: at, kind: ErrorKind::DuplicateId { what: "camera", id: camera_id as u64 } });
        }
        let model_at = c.pos as u64;
        let model = CameraModelId::from_id(c.i32("camera model id")?)
            .map_err(|e| PErr { offset: model_at, kind: ErrorKind::CameraModel(e) })?;
        let width = c.u64("width")?;
        let height = c.u64("height")?;
        let np = model.num_params();
        let mut params = Vec::with_capacity(np);
        for _ in 0..np {
            params.push(c.f64("camera parameter")?);
        }
        out.push(Camera { camera_id, model, width, height, params, has_prior_focal_length: false });
    }
    c.finish()?;
    Ok(out)
}

/// Parses `rigs.bin`.
pub fn rigs_from_bytes(bytes: &[u8]) -> Result<Vec<Rig>, ModelError> {
    wrap("rigs.bin", parse_rigs(bytes))
}

pub fn read_rigs_from(r: &mut impl Read) -> Result<Vec<Rig>, ModelError> {
    rigs_from_bytes(&read_all(r, "rigs.bin")?)
}

fn parse_rigs(bytes: &[u8]) -> PResult<Vec<Rig>> {
    let mut c = Cursor::new(bytes);
    let n = c.count("rigs", MIN_RIG)?;
    let mut out: Vec<Rig> = Vec::with_capacity(n);
    let mut dup = DupCheck::default();
    for _ in 0..n {
        let at = c.pos as u64;
        let rig_id = c.u32("rig_id")?;
        if !dup.is_new(rig_id as u64, || out.iter().map(|r| r.rig_id as u64)) {
            return Err(PErr { offset: at, kind: ErrorKind::DuplicateId { what: "rig", id: rig_id as u64 } });
        }
        let ns_at = c.pos as u64;
        let num_sensors = c.u32("num_sensors")?;
        if num_sensors == 0 {
            return Err(PErr { offset: ns_at, kind: ErrorKind::EmptyRig(rig_id) });
        }
        let ref_type = c.sensor_type()?;
        let ref_id = c.u32("reference sensor id")?;
        let ref_sensor_id = SensorId { sensor_type: ref_type, id: ref_id };
        let extra = c.check_count(ns_at, "rig sensors", num_sensors as u64 - 1, MIN_SENSOR)?;
        let mut non_ref_sensors = Vec::with_capacity(extra);
        for _ in 0..extra {
            let sensor_type = c.sensor_type()?;
            let id = c.u32("sensor id")?;
            let flag_at = c.pos as u64;
            let pose = match c.u8("has_pose")? {
                0 => None,
                1 => Some(c.pose("sensor_from_rig")?),
                v => return Err(PErr { offset: flag_at, kind: ErrorKind::BadFlag(v.to_string()) }),
            };
            non_ref_sensors.push((SensorId { sensor_type, id }, pose));
        }
        let mut all: Vec<SensorId> = non_ref_sensors.iter().map(|(s, _)| *s).collect();
        all.push(ref_sensor_id);
        if let Some(s) = has_duplicate(&all) {
            return Err(PErr { offset: at, kind: ErrorKind::DuplicateSensor { rig_id, sensor: sensor_string(s) } });
        }
        out.push(Rig { rig_id, ref_sensor_id, non_ref_sensors });
    }
    c.finish()?;
    Ok(out)
}

/// Parses `frames.bin` (every frame read has a pose: COLMAP writes registered frames only).
pub fn frames_from_bytes(bytes: &[u8]) -> Result<Vec<Frame>, ModelError> {
    wrap("frames.bin", parse_frames(bytes))
}

pub fn read_frames_from(r: &mut impl Read) -> Result<Vec<Frame>, ModelError> {
    frames_from_bytes(&read_all(r, "frames.bin")?)
}

fn parse_frames(bytes: &[u8]) -> PResult<Vec<Frame>> {
    let mut c = Cursor::new(bytes);
    let n = c.count("frames", MIN_FRAME)?;
    let mut out: Vec<Frame> = Vec::with_capacity(n);
    let mut dup = DupCheck::default();
    for _ in 0..n {
        let at = c.pos as u64;
        let frame_id = c.u32("frame_id")?;
        if !dup.is_new(frame_id as u64, || out.iter().map(|f| f.frame_id as u64)) {
            return Err(PErr { offset: at, kind: ErrorKind::DuplicateId { what: "frame", id: frame_id as u64 } });
        }
        let rig_id = c.u32("rig_id")?;
        let pose = c.pose("rig_from_world")?;
        let nd = c.count_u32("data ids", DATA_ID)?;
        let mut data_ids = Vec::with_capacity(nd);
        for _ in 0..nd {
            let sensor_type = c.sensor_type()?;
            let sid = c.u32("sensor id")?;
            let id = c.u64("data id")?;
            data_ids.push(DataId { sensor_id: SensorId { sensor_type, id: sid }, id });
        }
        if let Some(d) = has_duplicate(&data_ids) {
            return Err(PErr {
                offset: at,
                kind: ErrorKind::DuplicateDataId { frame_id, data: format!("{} {}", sensor_string(d.sensor_id), d.id) },
            });
        }
        out.push(Frame { frame_id, rig_id, rig_from_world: Some(pose), data_ids });
    }
    c.finish()?;
    Ok(out)
}

impl Cursor<'_> {
    fn count_u32(&mut self, what: &'static str, min_size: u64) -> PResult<usize> {
        let at = self.pos as u64;
        let n = self.u32(what)? as u64;
        self.check_count(at, what, n, min_size)
    }
}

/// Parses `images.bin`.
pub fn images_from_bytes(bytes: &[u8]) -> Result<Vec<ImageRecord>, ModelError> {
    wrap("images.bin", parse_images(bytes))
}

pub fn read_images_from(r: &mut impl Read) -> Result<Vec<ImageRecord>, ModelError> {
    images_from_bytes(&read_all(r, "images.bin")?)
}

#[inline(always)]
fn le_f64(b: &[u8; 24], o: usize) -> f64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[o..o + 8]);
    f64::from_le_bytes(a)
}

fn parse_images(bytes: &[u8]) -> PResult<Vec<ImageRecord>> {
    let mut c = Cursor::new(bytes);
    let n = c.count("images", MIN_IMAGE)?;
    let mut out: Vec<ImageRecord> = Vec::with_capacity(n);
    let mut dup = DupCheck::default();
    for _ in 0..n {
        let at = c.pos as u64;
        let image_id = c.u32("image_id")?;
        if !dup.is_new(image_id as u64, || out.iter().map(|r| r.image_id as u64)) {
            return Err(PErr { offset: at, kind: ErrorKind::DuplicateId { what: "image", id: image_id as u64 } });
        }
        let cam_from_world = c.pose("cam_from_world")?;
        let camera_id = c.u32("camera_id")?;
        let name_at = c.pos;
        let Some(len) = c.buf[name_at..].iter().position(|&b| b == 0) else {
            return Err(c.err(ErrorKind::UnterminatedName));
        };
        let name =
            std::str::from_utf8(&c.buf[name_at..name_at + len]).map_err(|_| c.err(ErrorKind::NameNotUtf8))?.to_owned();
        c.pos += len + 1;
        let np = c.count("points2D", POINT2D)?;
        let start = c.pos;
        let raw = c.take((np as u64) * POINT2D, "points2D")?;
        let (chunks, _) = raw.as_chunks::<24>();
        let mut points2d = Vec::with_capacity(np);
        for (k, ch) in chunks.iter().enumerate() {
            let x = le_f64(ch, 0);
            let y = le_f64(ch, 8);
            if !(x.is_finite() && y.is_finite()) {
                let off = if x.is_finite() { 8 } else { 0 };
                let value = if x.is_finite() { y } else { x };
                return Err(PErr {
                    offset: (start + k * 24 + off) as u64,
                    kind: ErrorKind::NonFinite { what: "point2D coordinate", value },
                });
            }
            let mut a = [0u8; 8];
            a.copy_from_slice(&ch[16..24]);
            let id = u64::from_le_bytes(a);
            points2d.push(Point2D {
                xy: Vector2::new(x, y),
                point3d_id: if id == INVALID_POINT3D_ID { None } else { Some(id) },
            });
        }
        out.push(ImageRecord { image_id, cam_from_world, camera_id, name, points2d });
    }
    c.finish()?;
    Ok(out)
}

/// Parses `points3D.bin` into `(point3D_id, point)` pairs in file order.
pub fn points3d_from_bytes(bytes: &[u8]) -> Result<Vec<(Point3DId, Point3D)>, ModelError> {
    wrap("points3D.bin", parse_points3d(bytes))
}

pub fn read_points3d_from(r: &mut impl Read) -> Result<Vec<(Point3DId, Point3D)>, ModelError> {
    points3d_from_bytes(&read_all(r, "points3D.bin")?)
}

fn parse_points3d(bytes: &[u8]) -> PResult<Vec<(Point3DId, Point3D)>> {
    let mut c = Cursor::new(bytes);
    let n = c.count("points3D", MIN_POINT3D)?;
    let mut out: Vec<(Point3DId, Point3D)> = Vec::with_capacity(n);
    let mut dup = DupCheck::default();
    for _ in 0..n {
        let at = c.pos as u64;
        let id = c.u64("point3D_id")?;
        if !dup.is_new(id, || out.iter().map(|(id, _)| *id)) {
            return Err(PErr { offset: at, kind: ErrorKind::DuplicateId { what: "point3D", id } });
        }
        let x = c.f64("point3D coordinate")?;
        let y = c.f64("point3D coordinate")?;
        let z = c.f64("point3D coordinate")?;
        let rgb = c.array::<3>("color")?;
        let error = c.f64("point3D error")?;
        let nt = c.count("track elements", TRACK_EL)?;
        let raw = c.take(nt as u64 * TRACK_EL, "track")?;
        let (chunks, _) = raw.as_chunks::<8>();
        let track = chunks
            .iter()
            .map(|ch| TrackElement {
                image_id: u32::from_le_bytes([ch[0], ch[1], ch[2], ch[3]]),
                point2d_idx: u32::from_le_bytes([ch[4], ch[5], ch[6], ch[7]]),
            })
            .collect();
        out.push((id, Point3D { xyz: Vector3::new(x, y, z), color: rgb, error, track }));
    }
    c.finish()?;
    Ok(out)
}

// ---------------------------------------------------------------- writers

/// Large buffer: the files are written with many small fields.
const BUF: usize = 1 << 20;

fn pose_bytes(w: &mut impl Write, p: &Rigid3) -> io::Result<()> {
    let mut b = [0u8; 56];
    for (i, v) in p.quat_wxyz().iter().chain(p.translation_array().iter()).enumerate() {
        b[i * 8..i * 8 + 8].copy_from_slice(&v.to_le_bytes());
    }
    w.write_all(&b)
}

/// Writes `cameras.bin`, cameras in ascending id order (COLMAP `WriteCamerasBinary`).
pub fn write_cameras<W: Write>(rec: &Reconstruction, w: &mut W) -> io::Result<()> {
    let mut w = BufWriter::with_capacity(BUF, w);
    w.write_all(&(rec.cameras.len() as u64).to_le_bytes())?;
    for (&id, cam) in &rec.cameras {
        w.write_all(&id.to_le_bytes())?;
        w.write_all(&cam.model.id().to_le_bytes())?;
        w.write_all(&cam.width.to_le_bytes())?;
        w.write_all(&cam.height.to_le_bytes())?;
        for p in &cam.params {
            w.write_all(&p.to_le_bytes())?;
        }
    }
    w.flush()
}

/// Writes `rigs.bin`, rigs in ascending id order, non-reference sensors sorted by
/// `(type, id)` as COLMAP's `std::map` iterates them.
pub fn write_rigs<W: Write>(rec: &Reconstruction, w: &mut W) -> io::Result<()> {
    let mut w = BufWriter::with_capacity(BUF, w);
    w.write_all(&(rec.rigs.len() as u64).to_le_bytes())?;
    for (&id, rig) in &rec.rigs {
        w.write_all(&id.to_le_bytes())?;
        w.write_all(&(rig.num_sensors() as u32).to_le_bytes())?;
        w.write_all(&(rig.ref_sensor_id.sensor_type as i32).to_le_bytes())?;
        w.write_all(&rig.ref_sensor_id.id.to_le_bytes())?;
        for (s, pose) in super::sorted_sensors(rig) {
            w.write_all(&(s.sensor_type as i32).to_le_bytes())?;
            w.write_all(&s.id.to_le_bytes())?;
            match pose {
                Some(p) => {
                    w.write_all(&[1u8])?;
                    pose_bytes(&mut w, p)?;
                }
                None => w.write_all(&[0u8])?,
            }
        }
    }
    w.flush()
}

/// Writes `frames.bin`: frames with a pose only, ascending id, data ids sorted.
pub fn write_frames<W: Write>(rec: &Reconstruction, w: &mut W) -> io::Result<()> {
    let mut w = BufWriter::with_capacity(BUF, w);
    let frames: Vec<&Frame> = rec.frames.values().filter(|f| f.rig_from_world.is_some()).collect();
    w.write_all(&(frames.len() as u64).to_le_bytes())?;
    for f in frames {
        let Some(pose) = f.rig_from_world else { continue };
        w.write_all(&f.frame_id.to_le_bytes())?;
        w.write_all(&f.rig_id.to_le_bytes())?;
        pose_bytes(&mut w, &pose)?;
        let mut ids = f.data_ids.clone();
        ids.sort();
        w.write_all(&(ids.len() as u32).to_le_bytes())?;
        for d in ids {
            w.write_all(&(d.sensor_id.sensor_type as i32).to_le_bytes())?;
            w.write_all(&d.sensor_id.id.to_le_bytes())?;
            w.write_all(&d.id.to_le_bytes())?;
        }
    }
    w.flush()
}

/// Writes `images.bin`: registered images only, in COLMAP's order (frames by id, then the
/// frame's sorted data ids), each with `cam_from_world` composed as COLMAP does.
pub fn write_images<W: Write>(rec: &Reconstruction, w: &mut W) -> io::Result<()> {
    let reg = registered_images(rec).map_err(|e| io::Error::new(io::ErrorKind::InvalidData, e))?;
    let mut w = BufWriter::with_capacity(BUF, w);
    w.write_all(&(reg.len() as u64).to_le_bytes())?;
    let mut scratch: Vec<u8> = Vec::new();
    for (im, pose) in reg {
        w.write_all(&im.image_id.to_le_bytes())?;
        pose_bytes(&mut w, &pose)?;
        w.write_all(&im.camera_id.to_le_bytes())?;
        w.write_all(im.name.as_bytes())?;
        w.write_all(&[0u8])?;
        w.write_all(&(im.points2d.len() as u64).to_le_bytes())?;
        scratch.clear();
        scratch.reserve(im.points2d.len() * 24);
        for p in &im.points2d {
            scratch.extend_from_slice(&p.xy.x.to_le_bytes());
            scratch.extend_from_slice(&p.xy.y.to_le_bytes());
            scratch.extend_from_slice(&p.point3d_id.unwrap_or(INVALID_POINT3D_ID).to_le_bytes());
        }
        w.write_all(&scratch)?;
    }
    w.flush()
}

/// Writes `points3D.bin`, points in ascending id order, tracks in stored order.
pub fn write_points3d<W: Write>(rec: &Reconstruction, w: &mut W) -> io::Result<()> {
    let mut w = BufWriter::with_capacity(BUF, w);
    w.write_all(&(rec.points3d.len() as u64).to_le_bytes())?;
    let mut rec_buf = [0u8; MIN_POINT3D as usize];
    let mut scratch: Vec<u8> = Vec::new();
    for (&id, p) in &rec.points3d {
        rec_buf[0..8].copy_from_slice(&id.to_le_bytes());
        rec_buf[8..16].copy_from_slice(&p.xyz.x.to_le_bytes());
        rec_buf[16..24].copy_from_slice(&p.xyz.y.to_le_bytes());
        rec_buf[24..32].copy_from_slice(&p.xyz.z.to_le_bytes());
        rec_buf[32..35].copy_from_slice(&p.color);
        rec_buf[35..43].copy_from_slice(&p.error.to_le_bytes());
        rec_buf[43..51].copy_from_slice(&(p.track.len() as u64).to_le_bytes());
        w.write_all(&rec_buf)?;
        scratch.clear();
        for t in &p.track {
            scratch.extend_from_slice(&t.image_id.to_le_bytes());
            scratch.extend_from_slice(&t.point2d_idx.to_le_bytes());
        }
        w.write_all(&scratch)?;
    }
    w.flush()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn u32b(v: u32) -> [u8; 4] {
        v.to_le_bytes()
    }
    fn u64b(v: u64) -> [u8; 8] {
        v.to_le_bytes()
    }
    fn f64b(v: f64) -> [u8; 8] {
        v.to_le_bytes()
    }

    fn camera_bytes(id: u32, model: i32, params: &[f64]) -> Vec<u8> {
        let mut b = Vec::new();
        b.extend(u32b(id));
        b.extend(model.to_le_bytes());
        b.extend(u64b(640));
        b.extend(u64b(480));
        for p in params {
            b.extend(f64b(*p));
        }
        b
    }

    fn kind(e: &ModelError) -> (u64, ErrorKind) {
        match e {
            ModelError::Binary { offset, kind, .. } => (*offset, kind.clone()),
            other => panic!("expected a binary error, got {other:?}"),
        }
    }

    #[test]
    fn cameras_parse_and_errors() {
        let mut ok = u64b(1).to_vec();
        ok.extend(camera_bytes(3, 1, &[500.0, 501.0, 320.0, 240.0]));
        let cams = cameras_from_bytes(&ok).unwrap();
        assert_eq!(cams.len(), 1);
        assert_eq!(cams[0].model, CameraModelId::Pinhole);
        assert_eq!(cams[0].params, vec![500.0, 501.0, 320.0, 240.0]);

        // Truncated in the last parameter.
        let (off, k) = kind(&cameras_from_bytes(&ok[..ok.len() - 3]).unwrap_err());
        assert_eq!(off, (8 + 24 + 24) as u64);
        assert!(matches!(k, ErrorKind::Truncated { needed: 8, available: 5, .. }), "{k:?}");

        // Unknown and unsupported model ids.
        let mut bad = u64b(1).to_vec();
        bad.extend(camera_bytes(3, 99, &[]));
        let (off, k) = kind(&cameras_from_bytes(&bad).unwrap_err());
        assert_eq!(off, 12);
        assert!(matches!(k, ErrorKind::CameraModel(gluemap_core::scene::CameraModelError::UnknownId(99))));
        let mut fov = u64b(1).to_vec();
        fov.extend(camera_bytes(3, 7, &[1.0; 5]));
        assert!(matches!(kind(&cameras_from_bytes(&fov).unwrap_err()).1, ErrorKind::CameraModel(_)));

        // NaN parameter, at the right offset.
        let mut nan = u64b(1).to_vec();
        nan.extend(camera_bytes(3, 0, &[500.0, f64::NAN, 240.0]));
        let (off, k) = kind(&cameras_from_bytes(&nan).unwrap_err());
        assert_eq!(off, 8 + 24 + 8);
        assert!(matches!(k, ErrorKind::NonFinite { .. }));
        let mut inf = u64b(1).to_vec();
        inf.extend(camera_bytes(3, 0, &[f64::INFINITY, 1.0, 240.0]));
        assert!(matches!(kind(&cameras_from_bytes(&inf).unwrap_err()).1, ErrorKind::NonFinite { .. }));

        // Absurd count: rejected before allocating.
        let mut huge = u64b(u64::MAX).to_vec();
        huge.extend(camera_bytes(3, 0, &[1.0, 2.0, 3.0]));
        let (off, k) = kind(&cameras_from_bytes(&huge).unwrap_err());
        assert_eq!(off, 0);
        assert!(matches!(k, ErrorKind::CountTooLarge { count: u64::MAX, .. }));

        // Duplicate id and trailing bytes.
        let mut dup = u64b(2).to_vec();
        dup.extend(camera_bytes(3, 0, &[1.0, 2.0, 3.0]));
        dup.extend(camera_bytes(3, 0, &[1.0, 2.0, 3.0]));
        assert!(matches!(kind(&cameras_from_bytes(&dup).unwrap_err()).1, ErrorKind::DuplicateId { id: 3, .. }));
        let mut trail = ok.clone();
        trail.push(0);
        assert!(matches!(kind(&cameras_from_bytes(&trail).unwrap_err()).1, ErrorKind::TrailingBytes { count: 1 }));

        // Empty input: truncated count.
        assert!(matches!(kind(&cameras_from_bytes(&[]).unwrap_err()).1, ErrorKind::Truncated { .. }));
    }

    fn image_bytes(id: u32, name: &[u8], pts: &[(f64, f64, u64)]) -> Vec<u8> {
        let mut b = u32b(id).to_vec();
        for v in [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0] {
            b.extend(f64b(v));
        }
        b.extend(u32b(1));
        b.extend(name);
        b.push(0);
        b.extend(u64b(pts.len() as u64));
        for &(x, y, p) in pts {
            b.extend(f64b(x));
            b.extend(f64b(y));
            b.extend(u64b(p));
        }
        b
    }

    #[test]
    fn images_parse_and_errors() {
        let mut ok = u64b(1).to_vec();
        ok.extend(image_bytes(7, b"a/b.png", &[(1.0, 2.0, u64::MAX), (3.0, 4.0, 5)]));
        let ims = images_from_bytes(&ok).unwrap();
        assert_eq!(ims[0].name, "a/b.png");
        assert_eq!(ims[0].points2d[0].point3d_id, None);
        assert_eq!(ims[0].points2d[1].point3d_id, Some(5));

        // Every truncation is an error, never a panic.
        for cut in 0..ok.len() {
            assert!(images_from_bytes(&ok[..cut]).is_err(), "cut at {cut}");
        }
        // Name without NUL.
        let mut no_nul = u64b(1).to_vec();
        no_nul.extend(&image_bytes(7, b"abc", &[])[..4 + 56 + 4 + 3]);
        no_nul.extend([b'A'; 80]);
        assert!(matches!(kind(&images_from_bytes(&no_nul).unwrap_err()).1, ErrorKind::UnterminatedName));
        // Non-UTF-8 name.
        let mut latin = u64b(1).to_vec();
        latin.extend(image_bytes(7, b"caf\xe9", &[]));
        assert!(matches!(kind(&images_from_bytes(&latin).unwrap_err()).1, ErrorKind::NameNotUtf8));
        // Absurd points2D count.
        let mut huge = u64b(1).to_vec();
        let mut im = image_bytes(7, b"x", &[]);
        let n = im.len();
        im[n - 8..].copy_from_slice(&u64b(1 << 60));
        huge.extend(im);
        let (off, k) = kind(&images_from_bytes(&huge).unwrap_err());
        assert_eq!(off, (8 + 4 + 56 + 4 + 2) as u64);
        assert!(matches!(k, ErrorKind::CountTooLarge { what: "points2D", .. }));
        // NaN y coordinate: offset of y.
        let mut nan = u64b(1).to_vec();
        nan.extend(image_bytes(7, b"x", &[(1.0, f64::NAN, 1)]));
        let (off, k) = kind(&images_from_bytes(&nan).unwrap_err());
        assert_eq!(off, (8 + 4 + 56 + 4 + 2 + 8 + 8) as u64);
        assert!(matches!(k, ErrorKind::NonFinite { .. }));
        // Too many images for the bytes.
        let mut many = u64b(1000).to_vec();
        many.extend(image_bytes(7, b"x", &[]));
        assert!(matches!(kind(&images_from_bytes(&many).unwrap_err()).1, ErrorKind::CountTooLarge { .. }));
    }

    #[test]
    fn rigs_frames_points_errors() {
        // Rig with a bad has_pose flag.
        let mut rig = u64b(1).to_vec();
        rig.extend(u32b(1));
        rig.extend(u32b(2));
        rig.extend(0i32.to_le_bytes());
        rig.extend(u32b(1));
        rig.extend(0i32.to_le_bytes());
        rig.extend(u32b(2));
        rig.push(2);
        assert!(matches!(kind(&rigs_from_bytes(&rig).unwrap_err()).1, ErrorKind::BadFlag(_)));
        let n = rig.len();
        rig[n - 1] = 0;
        let rigs = rigs_from_bytes(&rig).unwrap();
        assert_eq!(rigs[0].non_ref_sensors, vec![(SensorId::camera(2), None)]);
        // Unknown sensor type.
        let mut bad_type = rig.clone();
        bad_type[8 + 8..8 + 12].copy_from_slice(&5i32.to_le_bytes());
        assert!(matches!(kind(&rigs_from_bytes(&bad_type).unwrap_err()).1, ErrorKind::UnknownSensorType(_)));
        // Sensor listed twice.
        let mut twice = rig.clone();
        twice[28..32].copy_from_slice(&u32b(1));
        assert!(matches!(kind(&rigs_from_bytes(&twice).unwrap_err()).1, ErrorKind::DuplicateSensor { .. }));
        // Empty rig and a huge sensor count.
        let mut empty = u64b(1).to_vec();
        empty.extend(u32b(1));
        empty.extend(u32b(0));
        assert!(matches!(kind(&rigs_from_bytes(&empty).unwrap_err()).1, ErrorKind::EmptyRig(1)));
        let mut huge = rig.clone();
        huge[12..16].copy_from_slice(&u32b(u32::MAX));
        assert!(matches!(kind(&rigs_from_bytes(&huge).unwrap_err()).1, ErrorKind::CountTooLarge { .. }));

        // Frame with a huge data-id count.
        let mut fr = u64b(1).to_vec();
        fr.extend(u32b(1));
        fr.extend(u32b(1));
        for v in [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0] {
            fr.extend(f64b(v));
        }
        fr.extend(u32b(1));
        fr.extend(0i32.to_le_bytes());
        fr.extend(u32b(1));
        fr.extend(u64b(1));
        let frames = frames_from_bytes(&fr).unwrap();
        assert_eq!(frames[0].data_ids.len(), 1);
        assert!(frames[0].rig_from_world.is_some());
        let mut huge = fr.clone();
        huge[8 + 8 + 56..8 + 8 + 60].copy_from_slice(&u32b(100));
        assert!(matches!(kind(&frames_from_bytes(&huge).unwrap_err()).1, ErrorKind::CountTooLarge { .. }));

        // Point with a huge track.
        let mut pt = u64b(1).to_vec();
        pt.extend(u64b(1));
        for v in [1.0, 2.0, 3.0] {
            pt.extend(f64b(v));
        }
        pt.extend([1, 2, 3]);
        pt.extend(f64b(0.5));
        pt.extend(u64b(1));
        pt.extend(u32b(1));
        pt.extend(u32b(0));
        let pts = points3d_from_bytes(&pt).unwrap();
        assert_eq!(pts[0].1.track, vec![TrackElement { image_id: 1, point2d_idx: 0 }]);
        let mut huge = pt.clone();
        huge[8 + 43..8 + 51].copy_from_slice(&u64b(u64::MAX / 2));
        assert!(matches!(kind(&points3d_from_bytes(&huge).unwrap_err()).1, ErrorKind::CountTooLarge { .. }));
        let mut inf = pt.clone();
        inf[8 + 35..8 + 43].copy_from_slice(&f64b(f64::NEG_INFINITY));
        let (off, k) = kind(&points3d_from_bytes(&inf).unwrap_err());
        assert_eq!(off, 8 + 35);
        assert!(matches!(k, ErrorKind::NonFinite { .. }));
    }

    #[test]
    fn garbage_never_panics() {
        let mut x = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        for len in 0..300usize {
            let mut b: Vec<u8> = (0..len).map(|_| next() as u8).collect();
            // Small counts so parsing goes deeper than the first field.
            if b.len() >= 8 {
                b[..8].copy_from_slice(&(next() % 4).to_le_bytes());
            }
            let _ = cameras_from_bytes(&b);
            let _ = rigs_from_bytes(&b);
            let _ = frames_from_bytes(&b);
            let _ = images_from_bytes(&b);
            let _ = points3d_from_bytes(&b);
        }
    }
}
