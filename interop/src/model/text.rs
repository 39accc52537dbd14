//! COLMAP 4.x text sparse-model files: `cameras.txt`, `rigs.txt`, `frames.txt`,
//! `images.txt`, `points3D.txt` (COLMAP `reconstruction_io_text.cc`).
//!
//! ```text
//! cameras.txt   CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]
//! rigs.txt      RIG_ID NUM_SENSORS REF_SENSOR_TYPE REF_SENSOR_ID
//!                      (SENSOR_TYPE SENSOR_ID HAS_POSE [QW QX QY QZ TX TY TZ])×(NUM_SENSORS−1)
//! frames.txt    FRAME_ID RIG_ID QW QX QY QZ TX TY TZ NUM_DATA_IDS (SENSOR_TYPE SENSOR_ID DATA_ID)×NUM_DATA_IDS
//! images.txt    IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME
//!               (X Y POINT3D_ID)×n          ← always the next physical line; POINT3D_ID −1 = none
//! points3D.txt  POINT3D_ID X Y Z R G B ERROR (IMAGE_ID POINT2D_IDX)×n
//! ```
//!
//! Lines are trimmed; empty lines and lines starting with `#` are skipped (except that the
//! POINTS2D line of an image is taken as is, even when empty). Fields are separated by
//! any ASCII whitespace. Doubles are written as C's `%.17g` ([`super::fmt17`]), which
//! round-trips every finite double exactly; the writers reproduce COLMAP's header lines and
//! spacing byte for byte (including the trailing space after each POINTS2D triple and after
//! the ERROR of a point with an empty track).
//!
//! Deliberate difference: an image NAME is the rest of the line after CAMERA_ID (COLMAP
//! stops at the first space, truncating names that contain spaces).

use std::fmt::Write as _;
use std::io::{self, Read, Write};
use std::path::PathBuf;

use gluemap_core::scene::{
    Camera, CameraModelId, DataId, Frame, Point2D, Point3D, Point3DId, Reconstruction, Rig, Rigid3, SensorId,
    SensorType, TrackElement,
};
use nalgebra::{Vector2, Vector3};

use super::binary::has_duplicate;
use super::error::{ErrorKind, ModelError};
use super::fmt17::push_g17;
use super::{registered_images, DupCheck, ImageRecord};

struct TErr {
    line: u64,
    kind: ErrorKind,
}

type TResult<T> = Result<T, TErr>;

fn wrap<T>(file: &str, r: TResult<T>) -> Result<T, ModelError> {
    r.map_err(|e| ModelError::Text { file: PathBuf::from(file), line: e.line, kind: e.kind })
}

/// Physical lines with 1-based numbers, `\r` and surrounding whitespace removed.
struct Lines<'a> {
    rest: &'a [u8],
    line_no: u64,
    done: bool,
}

impl<'a> Lines<'a> {
    fn new(b: &'a [u8]) -> Self {
        Self { rest: b, line_no: 0, done: b.is_empty() }
    }

    /// The next physical line (trimmed), or None at the end.
    fn next_raw(&mut self) -> Option<(u64, &'a [u8])> {
        if self.done {
            return None;
        }
        let (line, rest) = match self.rest.iter().position(|&b| b == b'\n') {
            Some(i) => (&self.rest[..i], &self.rest[i + 1..]),
            None => {
                self.done = true;
                (self.rest, &self.rest[self.rest.len()..])
            }
        };
        if rest.is_empty() {
            self.done = true;
        }
        self.rest = rest;
        self.line_no += 1;
        Some((self.line_no, line.trim_ascii()))
    }

    /// The next line that is neither empty nor a comment, as UTF-8.
    fn next_data(&mut self) -> Option<TResult<(u64, &'a str)>> {
        loop {
            let (no, l) = self.next_raw()?;
            if l.is_empty() || l[0] == b'#' {
                continue;
            }
            return Some(as_str(no, l).map(|s| (no, s)));
        }
    }
}

fn as_str(line: u64, b: &[u8]) -> TResult<&str> {
    std::str::from_utf8(b).map_err(|_| TErr { line, kind: ErrorKind::LineNotUtf8 })
}

/// Whitespace-separated fields of one line.
struct Fields<'a> {
    line: u64,
    toks: Vec<&'a str>,
    pos: usize,
    what: &'static str,
}

impl<'a> Fields<'a> {
    fn new(line: u64, s: &'a str, what: &'static str) -> Self {
        Self { line, toks: s.split_ascii_whitespace().collect(), pos: 0, what }
    }

    fn err(&self, kind: ErrorKind) -> TErr {
        TErr { line: self.line, kind }
    }

    fn left(&self) -> usize {
        self.toks.len() - self.pos
    }

    fn next(&mut self) -> TResult<&'a str> {
        match self.toks.get(self.pos) {
            Some(t) => {
                self.pos += 1;
                Ok(t)
            }
            None => {
                Err(self.err(ErrorKind::TooFewFields { what: self.what, expected: self.pos + 1, got: self.toks.len() }))
            }
        }
    }

    fn num<T: std::str::FromStr>(&mut self, what: &'static str) -> TResult<T> {
        let t = self.next()?;
        t.parse().map_err(|_| self.err(ErrorKind::BadNumber { what, token: t.to_string() }))
    }

    fn f64(&mut self, what: &'static str) -> TResult<f64> {
        let v: f64 = self.num(what)?;
        if !v.is_finite() {
            return Err(self.err(ErrorKind::NonFinite { what, value: v }));
        }
        Ok(v)
    }

    fn pose(&mut self, what: &'static str) -> TResult<Rigid3> {
        let mut v = [0.0; 7];
        for x in &mut v {
            *x = self.f64(what)?;
        }
        Ok(Rigid3::from_colmap([v[0], v[1], v[2], v[3]], [v[4], v[5], v[6]]))
    }

    fn sensor_type(&mut self) -> TResult<SensorType> {
        let t = self.next()?;
        SensorType::from_name(t).ok_or_else(|| self.err(ErrorKind::UnknownSensorType(t.to_string())))
    }

    fn end(&self, expected: String) -> TResult<()> {
        if self.left() > 0 {
            return Err(self.err(ErrorKind::WrongFieldCount { what: self.what, expected, got: self.toks.len() }));
        }
        Ok(())
    }
}

fn read_all(r: &mut impl Read, file: &str) -> Result<Vec<u8>, ModelError> {
    let mut v = Vec::new();
    r.read_to_end(&mut v).map_err(|e| ModelError::io(std::path::Path::new(file), e))?;
    Ok(v)
}

fn dup_err(line: u64, what: &'static str, id: u64) -> TErr {
    TErr { line, kind: ErrorKind::DuplicateId { what, id } }
}

// ---------------------------------------------------------------- readers

/// Parses `cameras.txt`.
pub fn cameras_from_bytes(text: &[u8]) -> Result<Vec<Camera>, ModelError> {
    wrap("cameras.txt", parse_cameras(text))
}

pub fn read_cameras_from(r: &mut impl Read) -> Result<Vec<Camera>, ModelError> {
    cameras_from_bytes(&read_all(r, "cameras.txt")?)
}

fn parse_cameras(text: &[u8]) -> TResult<Vec<Camera>> {
    let mut lines = Lines::new(text);
    let mut out: Vec<Camera> = Vec::new();
    let mut dup = DupCheck::default();
    while let Some(l) = lines.next_data() {
        let (no, s) = l?;
        let mut f = Fields::new(no, s, "a camera (CAMERA_ID MODEL WIDTH HEIGHT PARAMS[])");
        if f.toks.len() < 4 {
            return Err(f.err(ErrorKind::TooFewFields { what: f.what, expected: 4, got: f.toks.len() }));
        }
        let camera_id: u32 = f.num("CAMERA_ID")?;
        if !dup.is_new(camera_id as u64, || out.iter().map(|c| c.camera_id as u64)) {
            return Err(dup_err(no, "camera", camera_id as u64));
        }
        let name = f.next()?;
        let model: CameraModelId = name.parse().map_err(|e| f.err(ErrorKind::CameraModel(e)))?;
        let width: u64 = f.num("WIDTH")?;
        let height: u64 = f.num("HEIGHT")?;
        let got = f.left();
        if got != model.num_params() {
            return Err(f.err(ErrorKind::WrongParamCount {
                camera_id,
                model: model.name(),
                expected: model.num_params(),
                got,
            }));
        }
        let mut params = Vec::with_capacity(got);
        for _ in 0..got {
            params.push(f.f64("camera parameter")?);
        }
        out.push(Camera { camera_id, model, width, height, params, has_prior_focal_length: false });
    }
    Ok(out)
}

/// Parses `rigs.txt`.
pub fn rigs_from_bytes(text: &[u8]) -> Result<Vec<Rig>, ModelError> {
    wrap("rigs.txt", parse_rigs(text))
}

pub fn read_rigs_from(r: &mut impl Read) -> Result<Vec<Rig>, ModelError> {
    rigs_from_bytes(&read_all(r, "rigs.txt")?)
}

fn parse_rigs(text: &[u8]) -> TResult<Vec<Rig>> {
    let mut lines = Lines::new(text);
    let mut out: Vec<Rig> = Vec::new();
    let mut dup = DupCheck::default();
    while let Some(l) = lines.next_data() {
        let (no, s) = l?;
        let mut f = Fields::new(no, s, "a rig");
        let rig_id: u32 = f.num("RIG_ID")?;
        if !dup.is_new(rig_id as u64, || out.iter().map(|r| r.rig_id as u64)) {
            return Err(dup_err(no, "rig", rig_id as u64));
        }
        let num_sensors: u64 = f.num("NUM_SENSORS")?;
        if num_sensors == 0 {
            return Err(f.err(ErrorKind::EmptyRig(rig_id)));
        }
        // Each further sensor needs at least 3 fields: bound the count by the line.
        if num_sensors - 1 > (f.left() as u64) / 3 {
            return Err(f.err(ErrorKind::TooFewFields {
                what: "a rig",
                expected: num_sensors.saturating_mul(3).saturating_add(1).min(usize::MAX as u64) as usize,
                got: f.toks.len(),
            }));
        }
        let ref_sensor_id = SensorId { sensor_type: f.sensor_type()?, id: f.num("REF_SENSOR_ID")? };
        let mut non_ref_sensors = Vec::with_capacity((num_sensors - 1) as usize);
        for _ in 1..num_sensors {
            let sensor = SensorId { sensor_type: f.sensor_type()?, id: f.num("SENSOR_ID")? };
            let pose = match f.next()? {
                "0" => None,
                "1" => Some(f.pose("sensor_from_rig")?),
                t => return Err(f.err(ErrorKind::BadFlag(t.to_string()))),
            };
            non_ref_sensors.push((sensor, pose));
        }
        f.end("exactly NUM_SENSORS sensors".into())?;
        let mut all: Vec<SensorId> = non_ref_sensors.iter().map(|(s, _)| *s).collect();
        all.push(ref_sensor_id);
        if let Some(s) = has_duplicate(&all) {
            return Err(
                f.err(ErrorKind::DuplicateSensor { rig_id, sensor: format!("{} {}", s.sensor_type.name(), s.id) })
            );
        }
        out.push(Rig { rig_id, ref_sensor_id, non_ref_sensors });
    }
    Ok(out)
}

/// Parses `frames.txt` (every frame has a pose).
pub fn frames_from_bytes(text: &[u8]) -> Result<Vec<Frame>, ModelError> {
    wrap("frames.txt", parse_frames(text))
}

pub fn read_frames_from(r: &mut impl Read) -> Result<Vec<Frame>, ModelError> {
    frames_from_bytes(&read_all(r, "frames.txt")?)
}

fn parse_frames(text: &[u8]) -> TResult<Vec<Frame>> {
    let mut lines = Lines::new(text);
    let mut out: Vec<Frame> = Vec::new();
    let mut dup = DupCheck::default();
    while let Some(l) = lines.next_data() {
        let (no, s) = l?;
        let mut f = Fields::new(no, s, "a frame");
        if f.toks.len() < 10 {
            return Err(f.err(ErrorKind::TooFewFields { what: f.what, expected: 10, got: f.toks.len() }));
        }
        let frame_id: u32 = f.num("FRAME_ID")?;
        if !dup.is_new(frame_id as u64, || out.iter().map(|f| f.frame_id as u64)) {
            return Err(dup_err(no, "frame", frame_id as u64));
        }
        let rig_id: u32 = f.num("RIG_ID")?;
        let pose = f.pose("rig_from_world")?;
        let n: u64 = f.num("NUM_DATA_IDS")?;
        if Some(f.left() as u64) != n.checked_mul(3) {
            return Err(f.err(ErrorKind::WrongFieldCount {
                what: f.what,
                expected: format!("10 + 3 × NUM_DATA_IDS ({n})"),
                got: f.toks.len(),
            }));
        }
        let mut data_ids = Vec::with_capacity(n as usize);
        for _ in 0..n {
            let sensor_type = f.sensor_type()?;
            let sid: u32 = f.num("SENSOR_ID")?;
            let id: u64 = f.num("DATA_ID")?;
            data_ids.push(DataId { sensor_id: SensorId { sensor_type, id: sid }, id });
        }
        if let Some(d) = has_duplicate(&data_ids) {
            return Err(f.err(ErrorKind::DuplicateDataId {
                frame_id,
                data: format!("{} {} {}", d.sensor_id.sensor_type.name(), d.sensor_id.id, d.id),
            }));
        }
        out.push(Frame { frame_id, rig_id, rig_from_world: Some(pose), data_ids });
    }
    Ok(out)
}

/// Parses `images.txt`.
pub fn images_from_bytes(text: &[u8]) -> Result<Vec<ImageRecord>, ModelError> {
    wrap("images.txt", parse_images(text))
}

pub fn read_images_from(r: &mut impl Read) -> Result<Vec<ImageRecord>, ModelError> {
    images_from_bytes(&read_all(r, "images.txt")?)
}

/// Byte offset in `s` just after the first `n` whitespace-separated fields.
fn after_fields(s: &str, n: usize) -> usize {
    let b = s.as_bytes();
    let mut i = 0;
    for _ in 0..n {
        while i < b.len() && b[i].is_ascii_whitespace() {
            i += 1;
        }
        while i < b.len() && !b[i].is_ascii_whitespace() {
            i += 1;
        }
    }
    i
}

fn parse_images(text: &[u8]) -> TResult<Vec<ImageRecord>> {
    let mut lines = Lines::new(text);
    let mut out: Vec<ImageRecord> = Vec::new();
    let mut dup = DupCheck::default();
    while let Some(l) = lines.next_data() {
        let (no, s) = l?;
        let what = "an image (IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME)";
        let mut f = Fields::new(no, s, what);
        if f.toks.len() < 10 {
            return Err(f.err(ErrorKind::TooFewFields { what, expected: 10, got: f.toks.len() }));
        }
        let image_id: u32 = f.num("IMAGE_ID")?;
        if !dup.is_new(image_id as u64, || out.iter().map(|r| r.image_id as u64)) {
            return Err(dup_err(no, "image", image_id as u64));
        }
        let cam_from_world = f.pose("cam_from_world")?;
        let camera_id: u32 = f.num("CAMERA_ID")?;
        let name = s[after_fields(s, 9)..].trim_ascii().to_owned();

        let Some((pno, pl)) = lines.next_raw() else {
            return Err(TErr { line: no, kind: ErrorKind::MissingPointsLine { image_id } });
        };
        let ps = as_str(pno, pl)?;
        let toks: Vec<&str> = ps.split_ascii_whitespace().collect();
        if !toks.len().is_multiple_of(3) {
            return Err(TErr {
                line: pno,
                kind: ErrorKind::WrongFieldCount {
                    what: "POINTS2D (X Y POINT3D_ID triples)",
                    expected: "a multiple of 3".into(),
                    got: toks.len(),
                },
            });
        }
        let mut points2d = Vec::with_capacity(toks.len() / 3);
        for t in toks.chunks_exact(3) {
            let num = |tok: &str, what: &'static str| -> TResult<f64> {
                let v: f64 = tok
                    .parse()
                    .map_err(|_| TErr { line: pno, kind: ErrorKind::BadNumber { what, token: tok.to_string() } })?;
                if !v.is_finite() {
                    return Err(TErr { line: pno, kind: ErrorKind::NonFinite { what, value: v } });
                }
                Ok(v)
            };
            let x = num(t[0], "point2D X")?;
            let y = num(t[1], "point2D Y")?;
            let point3d_id = if t[2] == "-1" {
                None
            } else {
                let id: u64 = t[2].parse().map_err(|_| TErr {
                    line: pno,
                    kind: ErrorKind::BadNumber { what: "POINT3D_ID", token: t[2].to_string() },
                })?;
                if id == u64::MAX {
                    None
                } else {
                    Some(id)
                }
            };
            points2d.push(Point2D { xy: Vector2::new(x, y), point3d_id });
        }
        out.push(ImageRecord { image_id, cam_from_world, camera_id, name, points2d });
    }
    Ok(out)
}

/// Parses `points3D.txt`.
pub fn points3d_from_bytes(text: &[u8]) -> Result<Vec<(Point3DId, Point3D)>, ModelError> {
    wrap("points3D.txt", parse_points3d(text))
}

pub fn read_points3d_from(r: &mut impl Read) -> Result<Vec<(Point3DId, Point3D)>, ModelError> {
    points3d_from_bytes(&read_all(r, "points3D.txt")?)
}

fn parse_points3d(text: &[u8]) -> TResult<Vec<(Point3DId, Point3D)>> {
    let mut lines = Lines::new(text);
    let mut out: Vec<(Point3DId, Point3D)> = Vec::new();
    let mut dup = DupCheck::default();
    while let Some(l) = lines.next_data() {
        let (no, s) = l?;
        let what = "a point (POINT3D_ID X Y Z R G B ERROR TRACK[])";
        let mut f = Fields::new(no, s, what);
        if f.toks.len() < 8 {
            return Err(f.err(ErrorKind::TooFewFields { what, expected: 8, got: f.toks.len() }));
        }
        if !(f.toks.len() - 8).is_multiple_of(2) {
            return Err(f.err(ErrorKind::WrongFieldCount {
                what,
                expected: "8 + 2 × track length".into(),
                got: f.toks.len(),
            }));
        }
        let id: u64 = f.num("POINT3D_ID")?;
        if !dup.is_new(id, || out.iter().map(|(id, _)| *id)) {
            return Err(dup_err(no, "point3D", id));
        }
        let x = f.f64("X")?;
        let y = f.f64("Y")?;
        let z = f.f64("Z")?;
        let mut color = [0u8; 3];
        for c in &mut color {
            let t = f.next()?;
            *c = t.parse().map_err(|_| f.err(ErrorKind::BadColor(t.to_string())))?;
        }
        let error = f.f64("ERROR")?;
        let mut track = Vec::with_capacity(f.left() / 2);
        while f.left() > 0 {
            let image_id: u32 = f.num("track IMAGE_ID")?;
            let point2d_idx: u32 = f.num("track POINT2D_IDX")?;
            track.push(TrackElement { image_id, point2d_idx });
        }
        out.push((id, Point3D { xyz: Vector3::new(x, y, z), color, error, track }));
    }
    Ok(out)
}

// ---------------------------------------------------------------- writers

/// Flushes the line buffer to the writer once it is this big.
const CHUNK: usize = 1 << 20;

fn flush_if_big(buf: &mut String, w: &mut impl Write) -> io::Result<()> {
    if buf.len() >= CHUNK {
        w.write_all(buf.as_bytes())?;
        buf.clear();
    }
    Ok(())
}

fn push_pose(buf: &mut String, p: &Rigid3) {
    for v in p.quat_wxyz().iter().chain(p.translation_array().iter()) {
        push_g17(buf, *v);
        buf.push(' ');
    }
}

/// Writes `cameras.txt` as COLMAP's `WriteCamerasText`.
pub fn write_cameras<W: Write>(rec: &Reconstruction, w: &mut W) -> io::Result<()> {
    let mut buf = String::new();
    buf.push_str("# Camera list with one line of data per camera:\n");
    buf.push_str("#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n");
    let _ = writeln!(buf, "# Number of cameras: {}", rec.cameras.len());
    for (&id, cam) in &rec.cameras {
        let _ = write!(buf, "{} {} {} {}", id, cam.model.name(), cam.width, cam.height);
        for p in &cam.params {
            buf.push(' ');
            push_g17(&mut buf, *p);
        }
        buf.push('\n');
        flush_if_big(&mut buf, w)?;
    }
    w.write_all(buf.as_bytes())?;
    w.flush()
}

/// Writes `rigs.txt` as COLMAP's `WriteRigsText` (non-reference sensors sorted).
pub fn write_rigs<W: Write>(rec: &Reconstruction, w: &mut W) -> io::Result<()> {
    let mut buf = String::new();
    buf.push_str("# Rig calib list with one line of data per calib:\n");
    buf.push_str(
        "#   RIG_ID, NUM_SENSORS, REF_SENSOR_TYPE, REF_SENSOR_ID, SENSORS[] as (SENSOR_TYPE, SENSOR_ID, HAS_POSE, [QW, QX, QY, QZ, TX, TY, TZ])\n",
    );
    let _ = writeln!(buf, "# Number of rigs: {}", rec.rigs.len());
    for (&id, rig) in &rec.rigs {
        let start = buf.len();
        let _ = write!(
            buf,
            "{} {} {} {} ",
            id,
            rig.num_sensors(),
            rig.ref_sensor_id.sensor_type.name(),
            rig.ref_sensor_id.id
        );
        for (s, pose) in super::sorted_sensors(rig) {
            let _ = write!(buf, "{} {} ", s.sensor_type.name(), s.id);
            match pose {
                Some(p) => {
                    buf.push_str("1 ");
                    push_pose(&mut buf, p);
                }
                None => buf.push_str("0 "),
            }
        }
        // COLMAP drops the last character (a space) of the line.
        if buf.len() > start {
            buf.pop();
        }
        buf.push('\n');
        flush_if_big(&mut buf, w)?;
    }
    w.write_all(buf.as_bytes())?;
    w.flush()
}

/// Writes `frames.txt` as COLMAP's `WriteFramesText`: frames with a pose only.
pub fn write_frames<W: Write>(rec: &Reconstruction, w: &mut W) -> io::Result<()> {
    let frames: Vec<&Frame> = rec.frames.values().filter(|f| f.rig_from_world.is_some()).collect();
    let mut buf = String::new();
    buf.push_str("# Frame list with one line of data per frame:\n");
    buf.push_str(
        "#   FRAME_ID, RIG_ID, RIG_FROM_WORLD[QW, QX, QY, QZ, TX, TY, TZ], NUM_DATA_IDS, DATA_IDS[] as (SENSOR_TYPE, SENSOR_ID, DATA_ID)\n",
    );
    let _ = writeln!(buf, "# Number of frames: {}", frames.len());
    for f in frames {
        let Some(pose) = f.rig_from_world else { continue };
        let _ = write!(buf, "{} {} ", f.frame_id, f.rig_id);
        push_pose(&mut buf, &pose);
        let mut ids = f.data_ids.clone();
        ids.sort();
        let _ = write!(buf, "{}", ids.len());
        for d in ids {
            let _ = write!(buf, " {} {} {}", d.sensor_id.sensor_type.name(), d.sensor_id.id, d.id);
        }
        buf.push('\n');
        flush_if_big(&mut buf, w)?;
    }
    w.write_all(buf.as_bytes())?;
    w.flush()
}

/// Writes `images.txt` as COLMAP's `WriteImagesText`: registered images only, in COLMAP's
/// order, with the mean-observations header computed as COLMAP does.
pub fn write_images<W: Write>(rec: &Reconstruction, w: &mut W) -> io::Result<()> {
    let reg = registered_images(rec).map_err(|e| io::Error::new(io::ErrorKind::InvalidData, e))?;
    let num_obs: usize = reg.iter().map(|(im, _)| im.num_points3d()).sum();
    let mean = if reg.is_empty() { 0.0 } else { num_obs as f64 / reg.len() as f64 };
    let mut buf = String::new();
    buf.push_str("# Image list with two lines of data per image:\n");
    buf.push_str("#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n");
    buf.push_str("#   POINTS2D[] as (X, Y, POINT3D_ID)\n");
    let _ = write!(buf, "# Number of images: {}, mean observations per image: ", reg.len());
    push_g17(&mut buf, mean);
    buf.push('\n');
    for (im, pose) in reg {
        let _ = write!(buf, "{} ", im.image_id);
        push_pose(&mut buf, &pose);
        let _ = writeln!(buf, "{} {}", im.camera_id, im.name);
        for p in &im.points2d {
            push_g17(&mut buf, p.xy.x);
            buf.push(' ');
            push_g17(&mut buf, p.xy.y);
            buf.push(' ');
            match p.point3d_id {
                Some(id) => {
                    let _ = write!(buf, "{id} ");
                }
                None => buf.push_str("-1 "),
            }
        }
        buf.push('\n');
        flush_if_big(&mut buf, w)?;
    }
    w.write_all(buf.as_bytes())?;
    w.flush()
}

/// Writes `points3D.txt` as COLMAP's `WritePoints3DText`. The header's mean track length is
/// COLMAP's: observations in registered images divided by the number of points.
pub fn write_points3d<W: Write>(rec: &Reconstruction, w: &mut W) -> io::Result<()> {
    let reg = registered_images(rec).map_err(|e| io::Error::new(io::ErrorKind::InvalidData, e))?;
    let num_obs: usize = reg.iter().map(|(im, _)| im.num_points3d()).sum();
    let mean = if rec.points3d.is_empty() { 0.0 } else { num_obs as f64 / rec.points3d.len() as f64 };
    let mut buf = String::new();
    buf.push_str("# 3D point list with one line of data per point:\n");
    buf.push_str("#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n");
    let _ = write!(buf, "# Number of points: {}, mean track length: ", rec.points3d.len());
    push_g17(&mut buf, mean);
    buf.push('\n');
    for (&id, p) in &rec.points3d {
        let _ = write!(buf, "{id} ");
        for v in [p.xyz.x, p.xyz.y, p.xyz.z] {
            push_g17(&mut buf, v);
            buf.push(' ');
        }
        let _ = write!(buf, "{} {} {} ", p.color[0], p.color[1], p.color[2]);
        push_g17(&mut buf, p.error);
        buf.push(' ');
        if !p.track.is_empty() {
            for t in &p.track {
                let _ = write!(buf, "{} {} ", t.image_id, t.point2d_idx);
            }
            buf.pop();
        }
        buf.push('\n');
        flush_if_big(&mut buf, w)?;
    }
    w.write_all(buf.as_bytes())?;
    w.flush()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kind(e: &ModelError) -> (u64, ErrorKind) {
        match e {
            ModelError::Text { line, kind, .. } => (*line, kind.clone()),
            other => panic!("expected a text error, got {other:?}"),
        }
    }

    #[test]
    fn cameras_ok_and_errors() {
        let ok = b"# c\n\n1 PINHOLE 640 480 500 501 320 240\r\n2 SIMPLE_RADIAL 10 20 1 2 3 4e-2\n";
        let cams = cameras_from_bytes(ok).unwrap();
        assert_eq!(cams.len(), 2);
        assert_eq!(cams[1].params, vec![1.0, 2.0, 3.0, 0.04]);

        let (line, k) = kind(&cameras_from_bytes(b"# x\n1 PINHOLE 640 480 500 501 320\n").unwrap_err());
        assert_eq!(line, 2);
        assert!(matches!(k, ErrorKind::WrongParamCount { expected: 4, got: 3, .. }), "{k:?}");
        let (line, k) = kind(&cameras_from_bytes(b"1 PINHOLE 640\n").unwrap_err());
        assert_eq!(line, 1);
        assert!(matches!(k, ErrorKind::TooFewFields { .. }));
        assert!(matches!(
            kind(&cameras_from_bytes(b"1 FOV 640 480 1 2 3 4 5\n").unwrap_err()).1,
            ErrorKind::CameraModel(_)
        ));
        assert!(matches!(
            kind(&cameras_from_bytes(b"1 PINHOLE 640 480 500 x 320 240\n").unwrap_err()).1,
            ErrorKind::BadNumber { .. }
        ));
        assert!(matches!(
            kind(&cameras_from_bytes(b"1 PINHOLE 640 480 500 nan 320 240\n").unwrap_err()).1,
            ErrorKind::NonFinite { .. }
        ));
        assert!(matches!(
            kind(&cameras_from_bytes(b"1 PINHOLE 640 480 500 inf 320 240\n").unwrap_err()).1,
            ErrorKind::NonFinite { .. }
        ));
        assert!(matches!(
            kind(&cameras_from_bytes(b"-1 PINHOLE 640 480 500 1 320 240\n").unwrap_err()).1,
            ErrorKind::BadNumber { .. }
        ));
        assert!(matches!(
            kind(&cameras_from_bytes(b"1 SIMPLE_PINHOLE 1 1 1 1 1\n1 SIMPLE_PINHOLE 1 1 1 1 1\n").unwrap_err()),
            (2, ErrorKind::DuplicateId { id: 1, .. })
        ));
        assert!(matches!(
            kind(&cameras_from_bytes(b"1 SIMPLE_PINHOLE 1 1 1 1 \xff\n").unwrap_err()).1,
            ErrorKind::LineNotUtf8
        ));
    }

    #[test]
    fn images_ok_and_errors() {
        let ok = b"# h\n1 1 0 0 0 0 0 0 2 dir/a b.png\n1.5 2.5 -1 3 4 7\n2 1 0 0 0 0 0 0 2 c.png\n\n";
        let ims = images_from_bytes(ok).unwrap();
        assert_eq!(ims.len(), 2);
        assert_eq!(ims[0].name, "dir/a b.png");
        assert_eq!(ims[0].points2d.len(), 2);
        assert_eq!(ims[0].points2d[1].point3d_id, Some(7));
        assert!(ims[1].points2d.is_empty());

        let (line, k) = kind(&images_from_bytes(b"1 1 0 0 0 0 0 0 2 a.png\n").unwrap_err());
        assert_eq!(line, 1);
        assert!(matches!(k, ErrorKind::MissingPointsLine { image_id: 1 }));
        let (line, k) = kind(&images_from_bytes(b"1 1 0 0 0 0 0 0 2 a.png\n1 2\n").unwrap_err());
        assert_eq!(line, 2);
        assert!(matches!(k, ErrorKind::WrongFieldCount { .. }));
        assert!(matches!(
            kind(&images_from_bytes(b"1 1 0 0 0 0 0 0 a.png\n\n").unwrap_err()).1,
            ErrorKind::TooFewFields { .. }
        ));
        assert!(matches!(
            kind(&images_from_bytes(b"1 1 0 0 0 0 0 0 2 a.png\n1 2 -2\n").unwrap_err()).1,
            ErrorKind::BadNumber { .. }
        ));
        assert!(matches!(
            kind(&images_from_bytes(b"1 1 0 0 0 0 0 0 2 a.png\n1 NaN -1\n").unwrap_err()).1,
            ErrorKind::NonFinite { .. }
        ));
        assert!(matches!(
            kind(&images_from_bytes(b"1 1 0 0 inf 0 0 0 2 a.png\n\n").unwrap_err()).1,
            ErrorKind::NonFinite { .. }
        ));
    }

    #[test]
    fn rigs_frames_points_ok_and_errors() {
        let rigs = rigs_from_bytes(b"1 3 CAMERA 1 CAMERA 2 1 1 0 0 0 0.1 0.2 0.3 CAMERA 3 0\n2 1 IMU 4\n").unwrap();
        assert_eq!(rigs[0].non_ref_sensors.len(), 2);
        assert_eq!(rigs[1].ref_sensor_id.sensor_type, SensorType::Imu);
        assert!(matches!(kind(&rigs_from_bytes(b"1 2 CAMERA 1 CAMERA 2 2\n").unwrap_err()).1, ErrorKind::BadFlag(_)));
        assert!(matches!(
            kind(&rigs_from_bytes(b"1 2 CAMERA 1 LIDAR 2 0\n").unwrap_err()).1,
            ErrorKind::UnknownSensorType(_)
        ));
        assert!(matches!(
            kind(&rigs_from_bytes(b"1 9999999999 CAMERA 1\n").unwrap_err()).1,
            ErrorKind::TooFewFields { .. }
        ));
        assert!(matches!(
            kind(&rigs_from_bytes(b"1 1 CAMERA 1 CAMERA 2 0\n").unwrap_err()).1,
            ErrorKind::WrongFieldCount { .. }
        ));
        assert!(matches!(
            kind(&rigs_from_bytes(b"1 2 CAMERA 1 CAMERA 1 0\n").unwrap_err()).1,
            ErrorKind::DuplicateSensor { .. }
        ));
        assert!(matches!(kind(&rigs_from_bytes(b"1 0\n").unwrap_err()).1, ErrorKind::EmptyRig(1)));

        let frames = frames_from_bytes(b"1 1 1 0 0 0 0 0 0 2 CAMERA 1 1 CAMERA 2 2\n").unwrap();
        assert_eq!(frames[0].data_ids.len(), 2);
        assert!(matches!(
            kind(&frames_from_bytes(b"1 1 1 0 0 0 0 0 0 3 CAMERA 1 1\n").unwrap_err()).1,
            ErrorKind::WrongFieldCount { .. }
        ));
        assert!(matches!(
            kind(&frames_from_bytes(b"1 1 1 0 0 0 0 0\n").unwrap_err()).1,
            ErrorKind::TooFewFields { .. }
        ));
        assert!(matches!(
            kind(&frames_from_bytes(b"1 1 1 0 0 0 0 0 0 2 CAMERA 1 1 CAMERA 1 1\n").unwrap_err()).1,
            ErrorKind::DuplicateDataId { .. }
        ));

        let pts = points3d_from_bytes(b"5 1 2 3 10 20 30 0.5 1 0 2 3\n6 1 2 3 0 0 0 -1\n").unwrap();
        assert_eq!(pts[0].1.track.len(), 2);
        assert!(pts[1].1.track.is_empty());
        assert!(matches!(
            kind(&points3d_from_bytes(b"5 1 2 3 10 20 30 0.5 1\n").unwrap_err()).1,
            ErrorKind::WrongFieldCount { .. }
        ));
        assert!(matches!(
            kind(&points3d_from_bytes(b"5 1 2 3 256 20 30 0.5\n").unwrap_err()).1,
            ErrorKind::BadColor(_)
        ));
        assert!(matches!(
            kind(&points3d_from_bytes(b"5 1 2 3 1 20 30\n").unwrap_err()).1,
            ErrorKind::TooFewFields { .. }
        ));
        assert!(matches!(
            kind(&points3d_from_bytes(b"5 1 2 -inf 1 20 30 1\n").unwrap_err()).1,
            ErrorKind::NonFinite { .. }
        ));
    }

    #[test]
    fn garbage_never_panics() {
        let mut x = 0x2545_f491_4f6c_dd1du64;
        let alphabet = b"0123456789 -.eE\n#CAMERA PINHOLE nan 1 2 3\n\r\t\xff";
        for len in 0..400usize {
            let b: Vec<u8> = (0..len)
                .map(|_| {
                    x ^= x << 13;
                    x ^= x >> 7;
                    x ^= x << 17;
                    alphabet[(x % alphabet.len() as u64) as usize]
                })
                .collect();
            let _ = cameras_from_bytes(&b);
            let _ = rigs_from_bytes(&b);
            let _ = frames_from_bytes(&b);
            let _ = images_from_bytes(&b);
            let _ = points3d_from_bytes(&b);
        }
    }
}
