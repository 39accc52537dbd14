//! Readers: one row by key, and all rows (in primary-key order, as a `Vec` or streamed
//! through a callback). Every value is type-checked and every blob size-checked; a bad row is a
//! [`DbError::Row`] naming the file, the table and the row's key.

use std::collections::BTreeMap;

use gluemap_core::scene::{Camera, CameraModelId, DataId, Frame, ImageId, Rig, RigId, Rigid3, SensorId, SensorType};
use rusqlite::types::ValueRef;
use rusqlite::Row;

use super::blob::{self, first_non_finite};
use super::error::{DbError, DecodeError};
use super::pair_id::{decode_stored_pair_id, pair_id_from_image_ids, should_swap_image_pair, PairId, MAX_NUM_IMAGES};
use super::schema::{PosePriorLayout, Table};
use super::types::{
    Descriptors, ImageRow, Keypoints, Matches, PosePrior, PosePriorCoordinateSystem, TwoViewGeometry, TwoViewGeometryConfig,
    TwoViewGeometryConfigExt,
};
use super::Database;

type RowResult<T> = Result<T, (String, DecodeError)>;

/// One row of the rigs ⟕ rig_sensors join: rig id, reference sensor, one non-reference sensor.
type RigJoinRow = (RigId, SensorId, Option<(SensorId, Option<Rigid3>)>);

fn kind(v: &ValueRef<'_>) -> &'static str {
    match v {
        ValueRef::Null => "NULL",
        ValueRef::Integer(_) => "an integer",
        ValueRef::Real(_) => "a real",
        ValueRef::Text(_) => "text",
        ValueRef::Blob(_) => "a blob",
    }
}

fn value<'a>(row: &'a Row<'_>, idx: usize) -> Result<ValueRef<'a>, DecodeError> {
    row.get_ref(idx).map_err(|e| DecodeError::Invalid(format!("cannot read result column {idx}: {e}")))
}

pub(crate) fn get_int(row: &Row<'_>, idx: usize, column: &'static str) -> Result<i64, DecodeError> {
    match value(row, idx)? {
        ValueRef::Integer(i) => Ok(i),
        v => Err(DecodeError::NotInteger { column, found: kind(&v) }),
    }
}

/// A blob column; NULL (and a zero-length blob) read as None.
pub(crate) fn get_blob<'a>(row: &'a Row<'_>, idx: usize, column: &'static str) -> Result<Option<&'a [u8]>, DecodeError> {
    match value(row, idx)? {
        ValueRef::Null => Ok(None),
        ValueRef::Blob([]) => Ok(None),
        ValueRef::Blob(b) => Ok(Some(b)),
        v => Err(DecodeError::NotBlob { column, found: kind(&v) }),
    }
}

fn get_text(row: &Row<'_>, idx: usize, column: &'static str) -> Result<String, DecodeError> {
    match value(row, idx)? {
        ValueRef::Text(t) => String::from_utf8(t.to_vec()).map_err(|_| DecodeError::NotUtf8 { column }),
        v => Err(DecodeError::NotText { column, found: kind(&v) }),
    }
}

fn in_range(value: i64, column: &'static str, min: i64, max: i64) -> Result<i64, DecodeError> {
    if value < min || value > max {
        return Err(DecodeError::OutOfRange { column, value, min, max });
    }
    Ok(value)
}

/// A `u32` id column (`camera_id`, `rig_id`, `frame_id`, sensor ids, ...).
fn get_u32(row: &Row<'_>, idx: usize, column: &'static str) -> Result<u32, DecodeError> {
    Ok(in_range(get_int(row, idx, column)?, column, 0, u32::MAX as i64)? as u32)
}

/// An `image_id` column: `[0, 2147483647)`, the `images.image_id` CHECK of COLMAP.
fn get_image_id(row: &Row<'_>, idx: usize, column: &'static str) -> Result<ImageId, DecodeError> {
    Ok(in_range(get_int(row, idx, column)?, column, 0, MAX_NUM_IMAGES as i64 - 1)? as ImageId)
}

fn sensor_type(v: i64) -> Result<SensorType, DecodeError> {
    i32::try_from(v).ok().and_then(SensorType::from_i32).ok_or(DecodeError::UnknownSensorType(v))
}

fn non_finite_check(values: &[f64], what: &'static str) -> Result<(), DecodeError> {
    match first_non_finite(values) {
        Some((index, value)) => Err(DecodeError::NonFinite { what, index, value }),
        None => Ok(()),
    }
}

/// Validates a scene camera as COLMAP's `ReadCameraRow` would need it, plus finite params.
pub(crate) fn check_camera(c: &Camera, what: &'static str) -> Result<(), DecodeError> {
    if c.params.len() != c.model.num_params() {
        return Err(DecodeError::ParamCount { model: c.model, expected: c.model.num_params(), actual: c.params.len() });
    }
    non_finite_check(&c.params, what)
}

fn decode_camera(row: &Row<'_>) -> RowResult<Camera> {
    let id = get_u32(row, 0, "camera_id").map_err(|e| ("camera_id ?".to_string(), e))?;
    let key = format!("camera_id={id}");
    let inner = || -> Result<Camera, DecodeError> {
        let model_id = get_int(row, 1, "model")?;
        let model = CameraModelId::from_id(i32::try_from(model_id).unwrap_or(i32::MAX))?;
        let width = in_range(get_int(row, 2, "width")?, "width", 0, i64::MAX)? as u64;
        let height = in_range(get_int(row, 3, "height")?, "height", 0, i64::MAX)? as u64;
        let params = blob::decode_camera_params_blob(get_blob(row, 4, "params")?.unwrap_or(&[]), model)?;
        let prior = get_int(row, 5, "prior_focal_length")? != 0;
        let camera = Camera { camera_id: id, model, width, height, params, has_prior_focal_length: prior };
        check_camera(&camera, "camera params")?;
        Ok(camera)
    };
    inner().map_err(|e| (key, e))
}

fn decode_image(row: &Row<'_>) -> RowResult<ImageRow> {
    let id = get_image_id(row, 0, "image_id").map_err(|e| ("image_id ?".to_string(), e))?;
    let inner = || -> Result<ImageRow, DecodeError> {
        Ok(ImageRow { image_id: id, name: get_text(row, 1, "name")?, camera_id: get_u32(row, 2, "camera_id")? })
    };
    inner().map_err(|e| (format!("image_id={id}"), e))
}

fn decode_keypoints(row: &Row<'_>) -> RowResult<(ImageId, Keypoints)> {
    let id = get_image_id(row, 0, "image_id").map_err(|e| ("image_id ?".to_string(), e))?;
    let inner = || -> Result<Keypoints, DecodeError> {
        let rows = get_int(row, 1, "rows")?;
        let cols = get_int(row, 2, "cols")?;
        blob::decode_keypoints_blob(get_blob(row, 3, "data")?.unwrap_or(&[]), rows, cols)
    };
    inner().map(|k| (id, k)).map_err(|e| (format!("image_id={id}"), e))
}

fn decode_descriptors(row: &Row<'_>) -> RowResult<(ImageId, Descriptors)> {
    let id = get_image_id(row, 0, "image_id").map_err(|e| ("image_id ?".to_string(), e))?;
    let inner = || -> Result<Descriptors, DecodeError> {
        let rows = get_int(row, 1, "rows")?;
        let cols = get_int(row, 2, "cols")?;
        let type_ = in_range(get_int(row, 4, "type")?, "type", i32::MIN as i64, i32::MAX as i64)? as i32;
        blob::decode_descriptors_blob(get_blob(row, 3, "data")?.unwrap_or(&[]), rows, cols, type_)
    };
    inner().map(|d| (id, d)).map_err(|e| (format!("image_id={id}"), e))
}

fn pair_key(pair_id: i64) -> String {
    match decode_stored_pair_id(pair_id) {
        Ok((a, b)) => format!("pair_id={pair_id} (images {a}, {b})"),
        Err(_) => format!("pair_id={pair_id}"),
    }
}

fn decode_matches(row: &Row<'_>) -> RowResult<(PairId, Matches)> {
    let raw = get_int(row, 0, "pair_id").map_err(|e| ("pair_id ?".to_string(), e))?;
    let inner = || -> Result<Matches, DecodeError> {
        decode_stored_pair_id(raw)?;
        let rows = get_int(row, 1, "rows")?;
        let cols = get_int(row, 2, "cols")?;
        blob::decode_matches_blob(get_blob(row, 3, "data")?.unwrap_or(&[]), rows, cols)
    };
    inner().map(|m| (raw as PairId, m)).map_err(|e| (pair_key(raw), e))
}

/// Columns after `pair_id`: rows, cols, data, config, F, E, H, qvec, tvec, camera1, camera2
/// (absent optional columns are selected as NULL).
fn decode_two_view_geometry(row: &Row<'_>, offset: usize) -> Result<TwoViewGeometry, DecodeError> {
    let rows = get_int(row, offset, "rows")?;
    let cols = get_int(row, offset + 1, "cols")?;
    let inlier_matches = blob::decode_matches_blob(get_blob(row, offset + 2, "data")?.unwrap_or(&[]), rows, cols)?;
    let config = TwoViewGeometryConfig::from_i64(get_int(row, offset + 3, "config")?)?;
    let mat = |idx: usize, what: &'static str| -> Result<_, DecodeError> {
        get_blob(row, offset + idx, what)?.map(|b| blob::decode_matrix3_row_major(b, what)).transpose()
    };
    let f = mat(4, "F")?;
    let e = mat(5, "E")?;
    let h = mat(6, "H")?;
    let qvec = get_blob(row, offset + 7, "qvec")?;
    let tvec = get_blob(row, offset + 8, "tvec")?;
    let cam2_from_cam1 = match (qvec, tvec) {
        (None, None) => None,
        (Some(q), Some(t)) => Some(blob::decode_qvec_tvec(q, t)?),
        (Some(_), None) => return Err(DecodeError::Invalid("qvec is set but tvec is NULL".into())),
        (None, Some(_)) => return Err(DecodeError::Invalid("tvec is set but qvec is NULL".into())),
    };
    let cam = |idx: usize, what: &'static str| -> Result<Option<Camera>, DecodeError> {
        match get_blob(row, offset + idx, what)? {
            None => Ok(None),
            Some(b) => {
                let c = blob::decode_camera_blob(b)?;
                check_camera(&c, what)?;
                Ok(Some(c))
            }
        }
    };
    let camera1 = cam(9, "camera1")?;
    let camera2 = cam(10, "camera2")?;
    Ok(TwoViewGeometry { config, inlier_matches, f, e, h, cam2_from_cam1, camera1, camera2 })
}

fn decode_pose_prior_v4(row: &Row<'_>) -> RowResult<PosePrior> {
    let id = get_u32(row, 0, "pose_prior_id").map_err(|e| ("pose_prior_id ?".to_string(), e))?;
    let inner = || -> Result<PosePrior, DecodeError> {
        let data_id = in_range(get_int(row, 1, "corr_data_id")?, "corr_data_id", 0, i64::MAX)? as u64;
        let sensor_id = get_u32(row, 2, "corr_sensor_id")?;
        let sensor_type = sensor_type(get_int(row, 3, "corr_sensor_type")?)?;
        let position = get_blob(row, 4, "position")?.map(|b| blob::decode_vector3(b, "position")).transpose()?;
        let position_covariance = get_blob(row, 5, "position_covariance")?
            .map(|b| blob::decode_matrix3_col_major(b, "position_covariance"))
            .transpose()?;
        let gravity = get_blob(row, 6, "gravity")?.map(|b| blob::decode_vector3(b, "gravity")).transpose()?;
        let coordinate_system = PosePriorCoordinateSystem::from_i64(get_int(row, 7, "coordinate_system")?)?;
        Ok(PosePrior {
            pose_prior_id: id,
            corr_data_id: DataId { sensor_id: SensorId { sensor_type, id: sensor_id }, id: data_id },
            position,
            position_covariance,
            gravity,
            coordinate_system,
        })
    };
    inner().map_err(|e| (format!("pose_prior_id={id}"), e))
}

/// A 3.x prior (`image_id, position, coordinate_system, position_covariance, images.camera_id`)
/// as COLMAP 4's migration rewrites it.
fn decode_pose_prior_v3(row: &Row<'_>) -> RowResult<PosePrior> {
    let id = get_image_id(row, 0, "image_id").map_err(|e| ("image_id ?".to_string(), e))?;
    let inner = || -> Result<PosePrior, DecodeError> {
        let position = get_blob(row, 1, "position")?.map(|b| blob::decode_vector3(b, "position")).transpose()?;
        let coordinate_system = PosePriorCoordinateSystem::from_i64(get_int(row, 2, "coordinate_system")?)?;
        let position_covariance = get_blob(row, 3, "position_covariance")?
            .map(|b| blob::decode_matrix3_col_major(b, "position_covariance"))
            .transpose()?;
        let camera_id = match value(row, 4)? {
            ValueRef::Null => {
                return Err(DecodeError::Invalid(format!("pose prior of image {id}, which is not in table 'images'")))
            }
            _ => get_u32(row, 4, "images.camera_id")?,
        };
        Ok(PosePrior {
            pose_prior_id: id,
            corr_data_id: DataId { sensor_id: SensorId::camera(camera_id), id: id as u64 },
            position,
            position_covariance,
            gravity: Some(nalgebra::Vector3::repeat(f64::NAN)),
            coordinate_system,
        })
    };
    inner().map_err(|e| (format!("image_id={id}"), e))
}

impl Database {
    /// Runs `sql` and hands every decoded row to `f`, stopping at the first error.
    fn for_each_row<T>(
        &self,
        table: &'static str,
        sql: &str,
        params: impl rusqlite::Params,
        decode: impl Fn(&Row<'_>) -> RowResult<T>,
        mut f: impl FnMut(T) -> Result<(), DbError>,
    ) -> Result<(), DbError> {
        let ctx = || format!("reading table '{table}'");
        let mut stmt = self.conn.prepare_cached(sql).map_err(|e| self.sql_err(&ctx(), e))?;
        let mut rows = stmt.query(params).map_err(|e| self.sql_err(&ctx(), e))?;
        while let Some(row) = rows.next().map_err(|e| self.sql_err(&ctx(), e))? {
            let item = decode(row).map_err(|(key, e)| self.row_err(table, key, e))?;
            f(item)?;
        }
        Ok(())
    }

    fn collect_rows<T>(
        &self,
        table: &'static str,
        sql: &str,
        params: impl rusqlite::Params,
        decode: impl Fn(&Row<'_>) -> RowResult<T>,
    ) -> Result<Vec<T>, DbError> {
        let mut out = Vec::new();
        self.for_each_row(table, sql, params, decode, |t| {
            out.push(t);
            Ok(())
        })?;
        Ok(out)
    }

    fn first_row<T>(
        &self,
        table: &'static str,
        sql: &str,
        params: impl rusqlite::Params,
        decode: impl Fn(&Row<'_>) -> RowResult<T>,
    ) -> Result<Option<T>, DbError> {
        let mut out = None;
        self.for_each_row(table, sql, params, decode, |t| {
            if out.is_none() {
                out = Some(t);
            }
            Ok(())
        })?;
        Ok(out)
    }

    // ---------------------------------------------------------------------------- cameras

    const CAMERA_SQL: &'static str = "SELECT camera_id, model, width, height, params, prior_focal_length FROM cameras";

    pub fn read_camera(&self, camera_id: u32) -> Result<Option<Camera>, DbError> {
        self.first_row("cameras", &format!("{} WHERE camera_id = ?1", Self::CAMERA_SQL), [camera_id as i64], decode_camera)
    }

    pub fn read_all_cameras(&self) -> Result<Vec<Camera>, DbError> {
        self.collect_rows("cameras", &format!("{} ORDER BY camera_id", Self::CAMERA_SQL), [], decode_camera)
    }

    // ---------------------------------------------------------------------------- images

    const IMAGE_SQL: &'static str = "SELECT image_id, name, camera_id FROM images";

    pub fn read_image(&self, image_id: ImageId) -> Result<Option<ImageRow>, DbError> {
        self.first_row("images", &format!("{} WHERE image_id = ?1", Self::IMAGE_SQL), [image_id as i64], decode_image)
    }

    pub fn read_image_with_name(&self, name: &str) -> Result<Option<ImageRow>, DbError> {
        self.first_row("images", &format!("{} WHERE name = ?1", Self::IMAGE_SQL), [name], decode_image)
    }

    pub fn read_all_images(&self) -> Result<Vec<ImageRow>, DbError> {
        self.collect_rows("images", &format!("{} ORDER BY image_id", Self::IMAGE_SQL), [], decode_image)
    }

    // ---------------------------------------------------------------------------- rigs

    /// Rigs with their non-reference sensors (rig_sensors in insertion order), as COLMAP's
    /// `ReadAllRigs` (a LEFT JOIN, so sensors of unknown rigs are not seen).
    fn read_rigs_where(&self, where_clause: &str, params: impl rusqlite::Params) -> Result<Vec<Rig>, DbError> {
        if !self.schema.has_rig_tables {
            return Ok(Vec::new());
        }
        let sql = format!(
            "SELECT rigs.rig_id, rigs.ref_sensor_id, rigs.ref_sensor_type, rig_sensors.sensor_id, \
             rig_sensors.sensor_type, rig_sensors.sensor_from_rig FROM rigs \
             LEFT OUTER JOIN rig_sensors ON rigs.rig_id = rig_sensors.rig_id {where_clause} \
             ORDER BY rigs.rig_id, rig_sensors.rowid"
        );
        let mut rigs: Vec<Rig> = Vec::new();
        self.for_each_row(
            "rigs",
            &sql,
            params,
            |row| {
                let rig_id = get_u32(row, 0, "rig_id").map_err(|e| ("rig_id ?".to_string(), e))?;
                let inner = || -> Result<RigJoinRow, DecodeError> {
                    let ref_sensor = SensorId {
                        sensor_type: sensor_type(get_int(row, 2, "ref_sensor_type")?)?,
                        id: get_u32(row, 1, "ref_sensor_id")?,
                    };
                    let sensor = match value(row, 3)? {
                        ValueRef::Null => None,
                        _ => {
                            let s = SensorId {
                                sensor_type: sensor_type(get_int(row, 4, "rig_sensors.sensor_type")?)?,
                                id: get_u32(row, 3, "rig_sensors.sensor_id")?,
                            };
                            let pose = get_blob(row, 5, "sensor_from_rig")?.map(blob::decode_rigid3_blob).transpose()?;
                            Some((s, pose))
                        }
                    };
                    Ok((rig_id, ref_sensor, sensor))
                };
                inner().map_err(|e| (format!("rig_id={rig_id}"), e))
            },
            |(rig_id, ref_sensor, sensor)| {
                if rigs.last().map(|r| r.rig_id) != Some(rig_id) {
                    rigs.push(Rig { rig_id, ref_sensor_id: ref_sensor, non_ref_sensors: Vec::new() });
                }
                if let (Some(s), Some(rig)) = (sensor, rigs.last_mut()) {
                    rig.non_ref_sensors.push(s);
                }
                Ok(())
            },
        )?;
        Ok(rigs)
    }

    pub fn read_rig(&self, rig_id: RigId) -> Result<Option<Rig>, DbError> {
        Ok(self.read_rigs_where("WHERE rigs.rig_id = ?1", [rig_id as i64])?.into_iter().next())
    }

    /// All rigs by id; empty for 3.x files.
    pub fn read_all_rigs(&self) -> Result<Vec<Rig>, DbError> {
        self.read_rigs_where("", [])
    }

    // ---------------------------------------------------------------------------- frames

    fn read_frames_where(&self, where_clause: &str, params: impl rusqlite::Params) -> Result<Vec<Frame>, DbError> {
        if !self.schema.has_rig_tables {
            return Ok(Vec::new());
        }
        let sql = format!(
            "SELECT frames.frame_id, frames.rig_id, frame_data.data_id, frame_data.sensor_id, frame_data.sensor_type \
             FROM frames LEFT OUTER JOIN frame_data ON frames.frame_id = frame_data.frame_id {where_clause} \
             ORDER BY frames.frame_id, frame_data.rowid"
        );
        let mut frames: Vec<Frame> = Vec::new();
        self.for_each_row(
            "frames",
            &sql,
            params,
            |row| {
                let frame_id = get_u32(row, 0, "frame_id").map_err(|e| ("frame_id ?".to_string(), e))?;
                let inner = || -> Result<(u32, RigId, Option<DataId>), DecodeError> {
                    let rig_id = get_u32(row, 1, "rig_id")?;
                    let data = match value(row, 2)? {
                        ValueRef::Null => None,
                        _ => Some(DataId {
                            sensor_id: SensorId {
                                sensor_type: sensor_type(get_int(row, 4, "frame_data.sensor_type")?)?,
                                id: get_u32(row, 3, "frame_data.sensor_id")?,
                            },
                            id: in_range(get_int(row, 2, "frame_data.data_id")?, "frame_data.data_id", 0, i64::MAX)? as u64,
                        }),
                    };
                    Ok((frame_id, rig_id, data))
                };
                inner().map_err(|e| (format!("frame_id={frame_id}"), e))
            },
            |(frame_id, rig_id, data)| {
                if frames.last().map(|f| f.frame_id) != Some(frame_id) {
                    frames.push(Frame { frame_id, rig_id, rig_from_world: None, data_ids: Vec::new() });
                }
                if let (Some(d), Some(f)) = (data, frames.last_mut()) {
                    f.data_ids.push(d);
                }
                Ok(())
            },
        )?;
        Ok(frames)
    }

    /// A frame with its data ids (`rig_from_world` is never stored in the database: None).
    pub fn read_frame(&self, frame_id: u32) -> Result<Option<Frame>, DbError> {
        Ok(self.read_frames_where("WHERE frames.frame_id = ?1", [frame_id as i64])?.into_iter().next())
    }

    /// All frames by id; empty for 3.x files.
    pub fn read_all_frames(&self) -> Result<Vec<Frame>, DbError> {
        self.read_frames_where("", [])
    }

    // ---------------------------------------------------------------------------- pose priors

    fn pose_prior_sql(&self) -> Option<String> {
        match self.schema.pose_priors {
            PosePriorLayout::Absent => None,
            PosePriorLayout::DataKeyed { covariance, gravity } => {
                // Missing columns read as the NaN values COLMAP's schema update writes.
                let nan3 = "X'000000000000F87F000000000000F87F000000000000F87F'";
                let nan9 = "X'000000000000F87F000000000000F87F000000000000F87F000000000000F87F000000000000F87F000000000000F87F000000000000F87F000000000000F87F000000000000F87F'";
                Some(format!(
                    "SELECT pose_prior_id, corr_data_id, corr_sensor_id, corr_sensor_type, position, {}, {}, coordinate_system FROM pose_priors",
                    if covariance { "position_covariance" } else { nan9 },
                    if gravity { "gravity" } else { nan3 },
                ))
            }
            PosePriorLayout::ImageKeyed { covariance } => {
                let nan9 = "X'000000000000F87F000000000000F87F000000000000F87F000000000000F87F000000000000F87F000000000000F87F000000000000F87F000000000000F87F000000000000F87F'";
                Some(format!(
                    "SELECT p.image_id, p.position, p.coordinate_system, {}, images.camera_id FROM pose_priors AS p \
                     LEFT JOIN images ON images.image_id = p.image_id",
                    if covariance { "p.position_covariance" } else { nan9 },
                ))
            }
        }
    }

    /// A pose prior by id (3.x files: the prior of image `pose_prior_id`).
    pub fn read_pose_prior(&self, pose_prior_id: u32) -> Result<Option<PosePrior>, DbError> {
        let Some(sql) = self.pose_prior_sql() else { return Ok(None) };
        match self.schema.pose_priors {
            PosePriorLayout::ImageKeyed { .. } => self.first_row(
                "pose_priors",
                &format!("{sql} WHERE p.image_id = ?1"),
                [pose_prior_id as i64],
                decode_pose_prior_v3,
            ),
            _ => self.first_row(
                "pose_priors",
                &format!("{sql} WHERE pose_prior_id = ?1"),
                [pose_prior_id as i64],
                decode_pose_prior_v4,
            ),
        }
    }

    /// All pose priors by id; 3.x priors are converted to the 4.x layout (see [`PosePrior`]).
    pub fn read_all_pose_priors(&self) -> Result<Vec<PosePrior>, DbError> {
        let Some(sql) = self.pose_prior_sql() else { return Ok(Vec::new()) };
        match self.schema.pose_priors {
            PosePriorLayout::ImageKeyed { .. } => {
                self.collect_rows("pose_priors", &format!("{sql} ORDER BY p.image_id"), [], decode_pose_prior_v3)
            }
            _ => self.collect_rows("pose_priors", &format!("{sql} ORDER BY pose_prior_id"), [], decode_pose_prior_v4),
        }
    }

    // ---------------------------------------------------------------------------- keypoints

    const KEYPOINTS_SQL: &'static str = "SELECT image_id, rows, cols, data FROM keypoints";

    pub fn read_keypoints(&self, image_id: ImageId) -> Result<Option<Keypoints>, DbError> {
        let sql = format!("{} WHERE image_id = ?1", Self::KEYPOINTS_SQL);
        Ok(self.first_row("keypoints", &sql, [image_id as i64], decode_keypoints)?.map(|(_, k)| k))
    }

    /// Streams every keypoints row in image-id order.
    pub fn for_each_keypoints(&self, f: impl FnMut((ImageId, Keypoints)) -> Result<(), DbError>) -> Result<(), DbError> {
        self.for_each_row("keypoints", &format!("{} ORDER BY image_id", Self::KEYPOINTS_SQL), [], decode_keypoints, f)
    }

    pub fn read_all_keypoints(&self) -> Result<Vec<(ImageId, Keypoints)>, DbError> {
        self.collect_rows("keypoints", &format!("{} ORDER BY image_id", Self::KEYPOINTS_SQL), [], decode_keypoints)
    }

    /// The `rows` of an image's keypoints (without reading the blob), None if it has none.
    pub fn num_keypoints_for_image(&self, image_id: ImageId) -> Result<Option<u64>, DbError> {
        self.first_row("keypoints", "SELECT image_id, rows FROM keypoints WHERE image_id = ?1", [image_id as i64], |row| {
            let n = get_int(row, 1, "rows").and_then(|r| in_range(r, "rows", 0, i64::MAX));
            n.map(|n| n as u64).map_err(|e| (format!("image_id={image_id}"), e))
        })
    }

    // ---------------------------------------------------------------------------- descriptors

    fn descriptors_sql(&self) -> String {
        let type_col = if self.schema.descriptors_type { "type" } else { "0" };
        format!("SELECT image_id, rows, cols, data, {type_col} FROM descriptors")
    }

    pub fn read_descriptors(&self, image_id: ImageId) -> Result<Option<Descriptors>, DbError> {
        let sql = format!("{} WHERE image_id = ?1", self.descriptors_sql());
        Ok(self.first_row("descriptors", &sql, [image_id as i64], decode_descriptors)?.map(|(_, d)| d))
    }

    /// Streams every descriptors row in image-id order.
    pub fn for_each_descriptors(&self, f: impl FnMut((ImageId, Descriptors)) -> Result<(), DbError>) -> Result<(), DbError> {
        self.for_each_row("descriptors", &format!("{} ORDER BY image_id", self.descriptors_sql()), [], decode_descriptors, f)
    }

    pub fn read_all_descriptors(&self) -> Result<Vec<(ImageId, Descriptors)>, DbError> {
        self.collect_rows("descriptors", &format!("{} ORDER BY image_id", self.descriptors_sql()), [], decode_descriptors)
    }

    // ---------------------------------------------------------------------------- matches

    const MATCHES_SQL: &'static str = "SELECT pair_id, rows, cols, data FROM matches";

    /// Matches of `(image_id1, image_id2)` in that orientation (columns swapped when
    /// `image_id1 > image_id2`, as COLMAP's `ReadMatches`).
    pub fn read_matches(&self, image_id1: ImageId, image_id2: ImageId) -> Result<Option<Matches>, DbError> {
        let pair_id = pair_id_from_image_ids(image_id1, image_id2);
        let sql = format!("{} WHERE pair_id = ?1", Self::MATCHES_SQL);
        let m = self.first_row("matches", &sql, [pair_id as i64], decode_matches)?.map(|(_, m)| m);
        Ok(if should_swap_image_pair(image_id1, image_id2) { m.map(|m| m.swapped()) } else { m })
    }

    /// Streams every matches row (all rows, also empty ones) in pair-id order, in stored
    /// orientation (`image_id1 < image_id2`, see [`super::image_ids_from_pair_id`]).
    pub fn for_each_matches(&self, f: impl FnMut((PairId, Matches)) -> Result<(), DbError>) -> Result<(), DbError> {
        self.for_each_row("matches", &format!("{} ORDER BY pair_id", Self::MATCHES_SQL), [], decode_matches, f)
    }

    pub fn read_all_matches(&self) -> Result<Vec<(PairId, Matches)>, DbError> {
        self.collect_rows("matches", &format!("{} ORDER BY pair_id", Self::MATCHES_SQL), [], decode_matches)
    }

    // ---------------------------------------------------------------------------- two-view geometries

    fn two_view_sql(&self) -> String {
        let c = self.schema.two_view_columns;
        let col = |has: bool, name: &'static str| if has { name } else { "NULL" };
        format!(
            "SELECT pair_id, rows, cols, data, config, {}, {}, {}, {}, {}, {}, {} FROM {}",
            col(c.f, "F"),
            col(c.e, "E"),
            col(c.h, "H"),
            col(c.qvec, "qvec"),
            col(c.tvec, "tvec"),
            col(c.camera1, "camera1"),
            col(c.camera2, "camera2"),
            self.schema.two_view_table
        )
    }

    fn decode_two_view_row(row: &Row<'_>) -> RowResult<(PairId, TwoViewGeometry)> {
        let raw = get_int(row, 0, "pair_id").map_err(|e| ("pair_id ?".to_string(), e))?;
        let inner = || -> Result<TwoViewGeometry, DecodeError> {
            decode_stored_pair_id(raw)?;
            decode_two_view_geometry(row, 1)
        };
        inner().map(|g| (raw as PairId, g)).map_err(|e| (pair_key(raw), e))
    }

    /// The geometry of `(image_id1, image_id2)` in that orientation (inverted when
    /// `image_id1 > image_id2`, as COLMAP's `ReadTwoViewGeometry`).
    pub fn read_two_view_geometry(&self, image_id1: ImageId, image_id2: ImageId) -> Result<Option<TwoViewGeometry>, DbError> {
        let pair_id = pair_id_from_image_ids(image_id1, image_id2);
        let sql = format!("{} WHERE pair_id = ?1", self.two_view_sql());
        let g = self.first_row("two_view_geometries", &sql, [pair_id as i64], Self::decode_two_view_row)?.map(|(_, g)| g);
        Ok(if should_swap_image_pair(image_id1, image_id2) { g.map(|g| g.inverted()) } else { g })
    }

    /// Streams every two-view geometry row (all rows, also those without inliers, unlike
    /// COLMAP's `ReadTwoViewGeometries`) in pair-id order, in stored orientation.
    pub fn for_each_two_view_geometry(
        &self,
        f: impl FnMut((PairId, TwoViewGeometry)) -> Result<(), DbError>,
    ) -> Result<(), DbError> {
        let sql = format!("{} ORDER BY pair_id", self.two_view_sql());
        self.for_each_row("two_view_geometries", &sql, [], Self::decode_two_view_row, f)
    }

    pub fn read_all_two_view_geometries(&self) -> Result<Vec<(PairId, TwoViewGeometry)>, DbError> {
        let sql = format!("{} ORDER BY pair_id", self.two_view_sql());
        self.collect_rows("two_view_geometries", &sql, [], Self::decode_two_view_row)
    }

    /// Number of inliers per verified pair, without reading blobs: `(pair_id, rows, config)`.
    pub fn read_two_view_geometry_stats(&self) -> Result<BTreeMap<PairId, (u64, TwoViewGeometryConfig)>, DbError> {
        let sql = format!("SELECT pair_id, rows, config FROM {} ORDER BY pair_id", self.schema.two_view_table);
        let mut out = BTreeMap::new();
        self.for_each_row(
            "two_view_geometries",
            &sql,
            [],
            |row| {
                let raw = get_int(row, 0, "pair_id").map_err(|e| ("pair_id ?".to_string(), e))?;
                let inner = || -> Result<(u64, TwoViewGeometryConfig), DecodeError> {
                    decode_stored_pair_id(raw)?;
                    let rows = in_range(get_int(row, 1, "rows")?, "rows", 0, i64::MAX)? as u64;
                    Ok((rows, TwoViewGeometryConfig::from_i64(get_int(row, 2, "config")?)?))
                };
                inner().map(|v| (raw as PairId, v)).map_err(|e| (pair_key(raw), e))
            },
            |(k, v)| {
                out.insert(k, v);
                Ok(())
            },
        )?;
        Ok(out)
    }

    /// The table handles of this file, for callers that need to know what exists.
    pub fn has_table(&self, table: Table) -> bool {
        self.table_name(table).is_some()
    }
}
