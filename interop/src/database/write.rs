//! Writers: `insert_*` (explicit id), `add_*` (SQLite assigns the id), `update_*`,
//! `write_*`/`delete_*` for per-image and per-pair data. Each runs in a savepoint; wrap many
//! calls in [`Database::transaction`] for speed (prepared statements are cached).
//!
//! Values are checked before they are written ([`DbError::InvalidInput`]); empty blobs are
//! stored as NULL and unset optional values as NULL, as COLMAP does.

use gluemap_core::scene::{Camera, CameraId, DataId, Frame, FrameId, ImageId, Rig, RigId, SensorId, SensorType};
use rusqlite::types::Value;

use super::blob;
use super::error::{DbError, DecodeError};
use super::pair_id::{pair_id_from_image_ids, should_swap_image_pair, MAX_NUM_IMAGES};
use super::read::check_camera;
use super::types::{Descriptors, ImageRow, Keypoints, Matches, PosePrior, TwoViewGeometry};
use super::Database;

fn opt_blob(bytes: Vec<u8>) -> Value {
    if bytes.is_empty() {
        Value::Null
    } else {
        Value::Blob(bytes)
    }
}

fn int(v: i64) -> Value {
    Value::Integer(v)
}

fn sensor_type_value(t: SensorType) -> Value {
    int(t as i64)
}

impl Database {
    fn require_writable(&self, table: &'static str) -> Result<(), DbError> {
        if self.read_only {
            return Err(DbError::ReadOnly { path: self.path.clone(), table });
        }
        if !self.schema.is_current() {
            return Err(DbError::UnsupportedSchema {
                path: self.path.clone(),
                detail: format!(
                    "cannot write table '{table}': the file has the {} schema, not the complete COLMAP 4.2 one \
                     (convert it with gluemap_interop::database::import_database)",
                    self.schema.version()
                ),
            });
        }
        Ok(())
    }

    fn invalid(&self, table: &'static str, key: impl Into<String>, source: DecodeError) -> DbError {
        DbError::InvalidInput { path: self.path.clone(), table, key: key.into(), source: Box::new(source) }
    }

    /// Executes one statement; returns the number of changed rows.
    fn exec(&self, table: &'static str, sql: &str, values: &[Value]) -> Result<usize, DbError> {
        let ctx = || format!("writing table '{table}'");
        let mut stmt = self.conn.prepare_cached(sql).map_err(|e| self.sql_err(&ctx(), e))?;
        stmt.execute(rusqlite::params_from_iter(values.iter())).map_err(|e| self.sql_err(&ctx(), e))
    }

    fn exec_update(&self, table: &'static str, key: String, sql: &str, values: &[Value]) -> Result<(), DbError> {
        if self.exec(table, sql, values)? == 0 {
            return Err(DbError::NoSuchRow { path: self.path.clone(), table, key });
        }
        Ok(())
    }

    fn last_id(&self) -> i64 {
        self.conn.last_insert_rowid()
    }

    fn id_u32(&self, table: &'static str, id: i64) -> Result<u32, DbError> {
        u32::try_from(id).map_err(|_| {
            self.invalid(
                table,
                format!("id {id}"),
                DecodeError::OutOfRange { column: "id", value: id, min: 0, max: u32::MAX as i64 },
            )
        })
    }

    fn check_image_id(&self, table: &'static str, image_id: ImageId) -> Result<(), DbError> {
        if image_id as u64 >= MAX_NUM_IMAGES {
            return Err(self.invalid(
                table,
                format!("image_id={image_id}"),
                DecodeError::OutOfRange { column: "image_id", value: image_id as i64, min: 0, max: MAX_NUM_IMAGES as i64 - 1 },
            ));
        }
        Ok(())
    }

    // ---------------------------------------------------------------------------- cameras

    fn camera_values(&self, camera: &Camera) -> Result<Vec<Value>, DbError> {
        let key = format!("camera_id={}", camera.camera_id);
        check_camera(camera, "camera params").map_err(|e| self.invalid("cameras", key.clone(), e))?;
        let dim = |v: u64, column: &'static str| {
            i64::try_from(v).map_err(|_| {
                self.invalid("cameras", key.clone(), DecodeError::OutOfRange { column, value: -1, min: 0, max: i64::MAX })
            })
        };
        Ok(vec![
            int(camera.model.id() as i64),
            int(dim(camera.width, "width")?),
            int(dim(camera.height, "height")?),
            Value::Blob(blob::encode_f64s(&camera.params)),
            int(camera.has_prior_focal_length as i64),
        ])
    }

    /// Inserts a camera with its `camera_id`.
    pub fn insert_camera(&self, camera: &Camera) -> Result<CameraId, DbError> {
        self.require_writable("cameras")?;
        let mut v = vec![int(camera.camera_id as i64)];
        v.extend(self.camera_values(camera)?);
        self.exec(
            "cameras",
            "INSERT INTO cameras(camera_id, model, width, height, params, prior_focal_length) VALUES(?1, ?2, ?3, ?4, ?5, ?6)",
            &v,
        )?;
        Ok(camera.camera_id)
    }

    /// Inserts a camera under a new id (its `camera_id` is ignored) and returns the id.
    pub fn add_camera(&self, camera: &Camera) -> Result<CameraId, DbError> {
        self.require_writable("cameras")?;
        let mut v = vec![Value::Null];
        v.extend(self.camera_values(camera)?);
        self.exec(
            "cameras",
            "INSERT INTO cameras(camera_id, model, width, height, params, prior_focal_length) VALUES(?1, ?2, ?3, ?4, ?5, ?6)",
            &v,
        )?;
        self.id_u32("cameras", self.last_id())
    }

    pub fn update_camera(&self, camera: &Camera) -> Result<(), DbError> {
        self.require_writable("cameras")?;
        let mut v = self.camera_values(camera)?;
        v.push(int(camera.camera_id as i64));
        self.exec_update(
            "cameras",
            format!("camera_id={}", camera.camera_id),
            "UPDATE cameras SET model=?1, width=?2, height=?3, params=?4, prior_focal_length=?5 WHERE camera_id=?6",
            &v,
        )
    }

    // ---------------------------------------------------------------------------- images

    pub fn insert_image(&self, image: &ImageRow) -> Result<ImageId, DbError> {
        self.require_writable("images")?;
        self.check_image_id("images", image.image_id)?;
        self.exec(
            "images",
            "INSERT INTO images(image_id, name, camera_id) VALUES(?1, ?2, ?3)",
            &[int(image.image_id as i64), Value::Text(image.name.clone()), int(image.camera_id as i64)],
        )?;
        Ok(image.image_id)
    }

    /// Inserts an image under a new id and returns it.
    pub fn add_image(&self, name: &str, camera_id: CameraId) -> Result<ImageId, DbError> {
        self.require_writable("images")?;
        self.exec(
            "images",
            "INSERT INTO images(image_id, name, camera_id) VALUES(?1, ?2, ?3)",
            &[Value::Null, Value::Text(name.to_string()), int(camera_id as i64)],
        )?;
        self.id_u32("images", self.last_id())
    }

    pub fn update_image(&self, image: &ImageRow) -> Result<(), DbError> {
        self.require_writable("images")?;
        self.exec_update(
            "images",
            format!("image_id={}", image.image_id),
            "UPDATE images SET name=?1, camera_id=?2 WHERE image_id=?3",
            &[Value::Text(image.name.clone()), int(image.camera_id as i64), int(image.image_id as i64)],
        )
    }

    // ---------------------------------------------------------------------------- rigs

    fn write_rig_sensors(&self, rig_id: RigId, rig: &Rig) -> Result<(), DbError> {
        for (sensor, pose) in &rig.non_ref_sensors {
            let pose_blob = match pose {
                Some(p) => {
                    let v = blob::encode_rigid3_blob(p);
                    if !p.is_finite() {
                        return Err(self.invalid(
                            "rig_sensors",
                            format!("rig_id={rig_id}"),
                            DecodeError::Invalid(format!("sensor_from_rig of sensor {:?} is not finite", sensor)),
                        ));
                    }
                    Value::Blob(v)
                }
                None => Value::Null,
            };
            self.exec(
                "rig_sensors",
                "INSERT INTO rig_sensors(rig_id, sensor_id, sensor_type, sensor_from_rig) VALUES(?1, ?2, ?3, ?4)",
                &[int(rig_id as i64), int(sensor.id as i64), sensor_type_value(sensor.sensor_type), pose_blob],
            )?;
        }
        Ok(())
    }

    fn write_rig_impl(&self, rig: &Rig, use_id: bool) -> Result<RigId, DbError> {
        self.require_writable("rigs")?;
        self.savepoint("gluemap_write_rig", |db| {
            let id = if use_id { int(rig.rig_id as i64) } else { Value::Null };
            db.exec(
                "rigs",
                "INSERT INTO rigs(rig_id, ref_sensor_id, ref_sensor_type) VALUES(?1, ?2, ?3)",
                &[id, int(rig.ref_sensor_id.id as i64), sensor_type_value(rig.ref_sensor_id.sensor_type)],
            )?;
            let rig_id = if use_id { rig.rig_id } else { db.id_u32("rigs", db.last_id())? };
            db.write_rig_sensors(rig_id, rig)?;
            Ok(rig_id)
        })
    }

    /// Inserts a rig with its `rig_id` and its non-reference sensors.
    pub fn insert_rig(&self, rig: &Rig) -> Result<RigId, DbError> {
        self.write_rig_impl(rig, true)
    }

    /// Inserts a rig under a new id and returns it.
    pub fn add_rig(&self, rig: &Rig) -> Result<RigId, DbError> {
        self.write_rig_impl(rig, false)
    }

    /// Rewrites a rig's reference sensor and replaces its sensors (COLMAP's `UpdateRig`).
    pub fn update_rig(&self, rig: &Rig) -> Result<(), DbError> {
        self.require_writable("rigs")?;
        self.savepoint("gluemap_update_rig", |db| {
            db.exec_update(
                "rigs",
                format!("rig_id={}", rig.rig_id),
                "UPDATE rigs SET ref_sensor_id=?1, ref_sensor_type=?2 WHERE rig_id=?3",
                &[int(rig.ref_sensor_id.id as i64), sensor_type_value(rig.ref_sensor_id.sensor_type), int(rig.rig_id as i64)],
            )?;
            db.exec("rig_sensors", "DELETE FROM rig_sensors WHERE rig_id = ?1", &[int(rig.rig_id as i64)])?;
            db.write_rig_sensors(rig.rig_id, rig)
        })
    }

    // ---------------------------------------------------------------------------- frames

    fn write_frame_data(&self, frame_id: FrameId, data_ids: &[DataId]) -> Result<(), DbError> {
        for d in data_ids {
            let data_id = i64::try_from(d.id).map_err(|_| {
                self.invalid(
                    "frame_data",
                    format!("frame_id={frame_id}"),
                    DecodeError::OutOfRange { column: "data_id", value: -1, min: 0, max: i64::MAX },
                )
            })?;
            self.exec(
                "frame_data",
                "INSERT INTO frame_data(frame_id, data_id, sensor_id, sensor_type) VALUES(?1, ?2, ?3, ?4)",
                &[int(frame_id as i64), int(data_id), int(d.sensor_id.id as i64), sensor_type_value(d.sensor_id.sensor_type)],
            )?;
        }
        Ok(())
    }

    fn write_frame_impl(&self, frame: &Frame, use_id: bool) -> Result<FrameId, DbError> {
        self.require_writable("frames")?;
        self.savepoint("gluemap_write_frame", |db| {
            let id = if use_id { int(frame.frame_id as i64) } else { Value::Null };
            db.exec("frames", "INSERT INTO frames(frame_id, rig_id) VALUES(?1, ?2)", &[id, int(frame.rig_id as i64)])?;
            let frame_id = if use_id { frame.frame_id } else { db.id_u32("frames", db.last_id())? };
            db.write_frame_data(frame_id, &frame.data_ids)?;
            Ok(frame_id)
        })
    }

    /// Inserts a frame with its `frame_id` and data ids (`rig_from_world` is not stored).
    pub fn insert_frame(&self, frame: &Frame) -> Result<FrameId, DbError> {
        self.write_frame_impl(frame, true)
    }

    /// Inserts a frame under a new id and returns it.
    pub fn add_frame(&self, frame: &Frame) -> Result<FrameId, DbError> {
        self.write_frame_impl(frame, false)
    }

    /// Rewrites a frame's rig and replaces its data ids (COLMAP's `UpdateFrame`).
    pub fn update_frame(&self, frame: &Frame) -> Result<(), DbError> {
        self.require_writable("frames")?;
        self.savepoint("gluemap_update_frame", |db| {
            db.exec_update(
                "frames",
                format!("frame_id={}", frame.frame_id),
                "UPDATE frames SET rig_id=?1 WHERE frame_id=?2",
                &[int(frame.rig_id as i64), int(frame.frame_id as i64)],
            )?;
            db.exec("frame_data", "DELETE FROM frame_data WHERE frame_id = ?1", &[int(frame.frame_id as i64)])?;
            db.write_frame_data(frame.frame_id, &frame.data_ids)
        })
    }

    // ---------------------------------------------------------------------------- pose priors

    fn pose_prior_values(&self, p: &PosePrior) -> Result<Vec<Value>, DbError> {
        let data_id = i64::try_from(p.corr_data_id.id).map_err(|_| {
            self.invalid(
                "pose_priors",
                format!("pose_prior_id={}", p.pose_prior_id),
                DecodeError::OutOfRange { column: "corr_data_id", value: -1, min: 0, max: i64::MAX },
            )
        })?;
        Ok(vec![
            int(data_id),
            int(p.corr_data_id.sensor_id.id as i64),
            sensor_type_value(p.corr_data_id.sensor_id.sensor_type),
            p.position.map(|v| Value::Blob(blob::encode_vector3(&v))).unwrap_or(Value::Null),
            p.position_covariance.map(|m| Value::Blob(blob::encode_matrix3_col_major(&m))).unwrap_or(Value::Null),
            p.gravity.map(|v| Value::Blob(blob::encode_vector3(&v))).unwrap_or(Value::Null),
            int(p.coordinate_system.id() as i64),
        ])
    }

    const INSERT_POSE_PRIOR: &'static str =
        "INSERT INTO pose_priors(pose_prior_id, corr_data_id, corr_sensor_id, corr_sensor_type, \
         position, position_covariance, gravity, coordinate_system) VALUES(?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)";

    /// Inserts a pose prior with its `pose_prior_id`.
    pub fn insert_pose_prior(&self, prior: &PosePrior) -> Result<u32, DbError> {
        self.require_writable("pose_priors")?;
        let mut v = vec![int(prior.pose_prior_id as i64)];
        v.extend(self.pose_prior_values(prior)?);
        self.exec("pose_priors", Self::INSERT_POSE_PRIOR, &v)?;
        Ok(prior.pose_prior_id)
    }

    /// Inserts a pose prior under a new id and returns it.
    pub fn add_pose_prior(&self, prior: &PosePrior) -> Result<u32, DbError> {
        self.require_writable("pose_priors")?;
        let mut v = vec![Value::Null];
        v.extend(self.pose_prior_values(prior)?);
        self.exec("pose_priors", Self::INSERT_POSE_PRIOR, &v)?;
        self.id_u32("pose_priors", self.last_id())
    }

    pub fn update_pose_prior(&self, prior: &PosePrior) -> Result<(), DbError> {
        self.require_writable("pose_priors")?;
        let mut v = self.pose_prior_values(prior)?;
        v.push(int(prior.pose_prior_id as i64));
        self.exec_update(
            "pose_priors",
            format!("pose_prior_id={}", prior.pose_prior_id),
            "UPDATE pose_priors SET corr_data_id=?1, corr_sensor_id=?2, corr_sensor_type=?3, position=?4, \
             position_covariance=?5, gravity=?6, coordinate_system=?7 WHERE pose_prior_id=?8",
            &v,
        )
    }

    // ---------------------------------------------------------------------------- keypoints

    fn keypoint_values(&self, image_id: ImageId, k: &Keypoints) -> Result<[Value; 3], DbError> {
        self.check_image_id("keypoints", image_id)?;
        k.check().map_err(|e| self.invalid("keypoints", format!("image_id={image_id}"), e))?;
        Ok([int(k.rows as i64), int(k.cols as i64), opt_blob(blob::encode_f32s(&k.data))])
    }

    pub fn write_keypoints(&self, image_id: ImageId, keypoints: &Keypoints) -> Result<(), DbError> {
        self.require_writable("keypoints")?;
        let [r, c, d] = self.keypoint_values(image_id, keypoints)?;
        self.exec(
            "keypoints",
            "INSERT INTO keypoints(image_id, rows, cols, data) VALUES(?1, ?2, ?3, ?4)",
            &[int(image_id as i64), r, c, d],
        )?;
        Ok(())
    }

    pub fn update_keypoints(&self, image_id: ImageId, keypoints: &Keypoints) -> Result<(), DbError> {
        self.require_writable("keypoints")?;
        let [r, c, d] = self.keypoint_values(image_id, keypoints)?;
        self.exec_update(
            "keypoints",
            format!("image_id={image_id}"),
            "UPDATE keypoints SET rows=?1, cols=?2, data=?3 WHERE image_id=?4",
            &[r, c, d, int(image_id as i64)],
        )
    }

    // ---------------------------------------------------------------------------- descriptors

    fn descriptor_values(&self, image_id: ImageId, d: &Descriptors) -> Result<[Value; 4], DbError> {
        self.check_image_id("descriptors", image_id)?;
        d.check().map_err(|e| self.invalid("descriptors", format!("image_id={image_id}"), e))?;
        Ok([int(d.type_ as i64), int(d.rows as i64), int(d.cols as i64), opt_blob(d.data.clone())])
    }

    pub fn write_descriptors(&self, image_id: ImageId, descriptors: &Descriptors) -> Result<(), DbError> {
        self.require_writable("descriptors")?;
        let [t, r, c, d] = self.descriptor_values(image_id, descriptors)?;
        self.exec(
            "descriptors",
            "INSERT INTO descriptors(image_id, type, rows, cols, data) VALUES(?1, ?2, ?3, ?4, ?5)",
            &[int(image_id as i64), t, r, c, d],
        )?;
        Ok(())
    }

    pub fn update_descriptors(&self, image_id: ImageId, descriptors: &Descriptors) -> Result<(), DbError> {
        self.require_writable("descriptors")?;
        let [t, r, c, d] = self.descriptor_values(image_id, descriptors)?;
        self.exec_update(
            "descriptors",
            format!("image_id={image_id}"),
            "UPDATE descriptors SET type=?1, rows=?2, cols=?3, data=?4 WHERE image_id=?5",
            &[t, r, c, d, int(image_id as i64)],
        )
    }

    // ---------------------------------------------------------------------------- matches

    fn pair_check(&self, table: &'static str, image_id1: ImageId, image_id2: ImageId) -> Result<i64, DbError> {
        self.check_image_id(table, image_id1)?;
        self.check_image_id(table, image_id2)?;
        if image_id1 == image_id2 {
            return Err(self.invalid(
                table,
                format!("images ({image_id1}, {image_id2})"),
                DecodeError::Invalid("a pair needs two different images".into()),
            ));
        }
        Ok(pair_id_from_image_ids(image_id1, image_id2) as i64)
    }

    fn match_values(&self, image_id1: ImageId, image_id2: ImageId, matches: &Matches) -> [Value; 3] {
        let stored = if should_swap_image_pair(image_id1, image_id2) { matches.swapped() } else { matches.clone() };
        [int(stored.len() as i64), int(2), opt_blob(blob::encode_matches(&stored.0))]
    }

    /// Writes the matches of `(image_id1, image_id2)` given in that orientation (stored with
    /// the smaller id first, columns swapped if needed).
    pub fn write_matches(&self, image_id1: ImageId, image_id2: ImageId, matches: &Matches) -> Result<(), DbError> {
        self.require_writable("matches")?;
        let pair_id = self.pair_check("matches", image_id1, image_id2)?;
        let [r, c, d] = self.match_values(image_id1, image_id2, matches);
        self.exec("matches", "INSERT INTO matches(pair_id, rows, cols, data) VALUES(?1, ?2, ?3, ?4)", &[int(pair_id), r, c, d])?;
        Ok(())
    }

    pub fn update_matches(&self, image_id1: ImageId, image_id2: ImageId, matches: &Matches) -> Result<(), DbError> {
        self.require_writable("matches")?;
        let pair_id = self.pair_check("matches", image_id1, image_id2)?;
        let [r, c, d] = self.match_values(image_id1, image_id2, matches);
        self.exec_update(
            "matches",
            format!("pair_id={pair_id} (images {image_id1}, {image_id2})"),
            "UPDATE matches SET rows=?1, cols=?2, data=?3 WHERE pair_id=?4",
            &[r, c, d, int(pair_id)],
        )
    }

    /// Deletes the matches of a pair; returns whether a row existed.
    pub fn delete_matches(&self, image_id1: ImageId, image_id2: ImageId) -> Result<bool, DbError> {
        self.require_writable("matches")?;
        let pair_id = self.pair_check("matches", image_id1, image_id2)?;
        Ok(self.exec("matches", "DELETE FROM matches WHERE pair_id = ?1", &[int(pair_id)])? > 0)
    }

    // ---------------------------------------------------------------------------- two-view geometries

    fn two_view_values(&self, image_id1: ImageId, image_id2: ImageId, g: &TwoViewGeometry) -> Result<Vec<Value>, DbError> {
        let stored = if should_swap_image_pair(image_id1, image_id2) { g.inverted() } else { g.clone() };
        let key = format!("images ({image_id1}, {image_id2})");
        let mat = |m: &Option<nalgebra::Matrix3<f64>>, what: &'static str| -> Result<Value, DbError> {
            match m {
                None => Ok(Value::Null),
                Some(m) => {
                    if let Some((index, value)) = blob::first_non_finite(m.as_slice()) {
                        return Err(self.invalid(
                            "two_view_geometries",
                            key.clone(),
                            DecodeError::NonFinite { what, index, value },
                        ));
                    }
                    Ok(Value::Blob(blob::encode_matrix3_row_major(m)))
                }
            }
        };
        let cam = |c: &Option<Camera>, what: &'static str| -> Result<Value, DbError> {
            match c {
                None => Ok(Value::Null),
                Some(c) => {
                    check_camera(c, what).map_err(|e| self.invalid("two_view_geometries", key.clone(), e))?;
                    Ok(Value::Blob(blob::encode_camera_blob(c)))
                }
            }
        };
        let (qvec, tvec) = match &stored.cam2_from_cam1 {
            None => (Value::Null, Value::Null),
            Some(p) => (Value::Blob(blob::encode_f64s(&p.quat_wxyz())), Value::Blob(blob::encode_f64s(&p.translation_array()))),
        };
        Ok(vec![
            int(stored.inlier_matches.len() as i64),
            int(2),
            opt_blob(blob::encode_matches(&stored.inlier_matches.0)),
            int(stored.config.id() as i64),
            mat(&stored.f, "F")?,
            mat(&stored.e, "E")?,
            mat(&stored.h, "H")?,
            qvec,
            tvec,
            cam(&stored.camera1, "camera1")?,
            cam(&stored.camera2, "camera2")?,
        ])
    }

    /// Writes the geometry of `(image_id1, image_id2)` given in that orientation (inverted
    /// before storing when `image_id1 > image_id2`, as COLMAP's `WriteTwoViewGeometry`).
    pub fn write_two_view_geometry(
        &self,
        image_id1: ImageId,
        image_id2: ImageId,
        geometry: &TwoViewGeometry,
    ) -> Result<(), DbError> {
        self.require_writable("two_view_geometries")?;
        let pair_id = self.pair_check("two_view_geometries", image_id1, image_id2)?;
        let mut v = vec![int(pair_id)];
        v.extend(self.two_view_values(image_id1, image_id2, geometry)?);
        self.exec(
            "two_view_geometries",
            "INSERT INTO two_view_geometries(pair_id, rows, cols, data, config, F, E, H, qvec, tvec, camera1, camera2) \
             VALUES(?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12)",
            &v,
        )?;
        Ok(())
    }

    pub fn update_two_view_geometry(
        &self,
        image_id1: ImageId,
        image_id2: ImageId,
        geometry: &TwoViewGeometry,
    ) -> Result<(), DbError> {
        self.require_writable("two_view_geometries")?;
        let pair_id = self.pair_check("two_view_geometries", image_id1, image_id2)?;
        let mut v = self.two_view_values(image_id1, image_id2, geometry)?;
        v.push(int(pair_id));
        self.exec_update(
            "two_view_geometries",
            format!("pair_id={pair_id} (images {image_id1}, {image_id2})"),
            "UPDATE two_view_geometries SET rows=?1, cols=?2, data=?3, config=?4, F=?5, E=?6, H=?7, qvec=?8, tvec=?9, \
             camera1=?10, camera2=?11 WHERE pair_id=?12",
            &v,
        )
    }

    /// Deletes the geometry of a pair; returns whether a row existed.
    pub fn delete_two_view_geometry(&self, image_id1: ImageId, image_id2: ImageId) -> Result<bool, DbError> {
        self.require_writable("two_view_geometries")?;
        let pair_id = self.pair_check("two_view_geometries", image_id1, image_id2)?;
        Ok(self.exec("two_view_geometries", "DELETE FROM two_view_geometries WHERE pair_id = ?1", &[int(pair_id)])? > 0)
    }

    /// Deletes every `matches` and `two_view_geometries` row (COLMAP's `ClearMatches` +
    /// `ClearTwoViewGeometries`), in one transaction: the features stay.
    pub fn clear_matches_and_geometries(&self) -> Result<(), DbError> {
        self.require_writable("matches")?;
        self.transaction(|db| {
            db.exec("matches", "DELETE FROM matches", &[])?;
            db.exec("two_view_geometries", "DELETE FROM two_view_geometries", &[])?;
            Ok(())
        })
    }

    /// The trivial rig of a camera (`rig_id` given, the camera as reference sensor), as COLMAP
    /// creates one per camera for databases without rigs.
    pub fn trivial_rig(rig_id: RigId, camera_id: CameraId) -> Rig {
        Rig { rig_id, ref_sensor_id: SensorId::camera(camera_id), non_ref_sensors: Vec::new() }
    }

    /// The trivial frame of an image (one camera datum), as COLMAP creates one per image for
    /// databases without frames.
    pub fn trivial_frame(frame_id: FrameId, rig_id: RigId, image: &ImageRow) -> Frame {
        Frame {
            frame_id,
            rig_id,
            rig_from_world: None,
            data_ids: vec![DataId { sensor_id: SensorId::camera(image.camera_id), id: image.image_id as u64 }],
        }
    }
}
