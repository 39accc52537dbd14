//! The COLMAP database schema: the 4.x DDL we create, and detection of what an existing file
//! holds (3.x or 4.x, plus the columns that appeared within those series).
//!
//! [`CREATE_STATEMENTS`] is COLMAP 4.2's `SqliteDatabase::CreateTables` DDL character for
//! character (src/colmap/scene/database_sqlite.cc), recovered from the `sqlite_master` of a
//! database created by pycolmap 4.2.1 (`pycolmap.Database.open`), which SQLite stores verbatim
//! minus `IF NOT EXISTS`; the integration test compares the two schemas entry by entry.
//!
//! Version history handled on reading:
//! * `inlier_matches` was renamed `two_view_geometries` (COLMAP 3.x); both names are read.
//! * `F`, `E`, `H`, `qvec`, `tvec` were added to `two_view_geometries` during 3.x;
//!   `camera1`, `camera2` in 4.2. Missing columns read as NULL.
//! * `pose_priors` appeared in 3.9 keyed by `image_id` (`position_covariance` in 3.11) and is
//!   keyed by `pose_prior_id` + `corr_data_id/corr_sensor_id/corr_sensor_type` in 4.x.
//! * 4.x adds `rigs`, `rig_sensors`, `frames`, `frame_data` and `descriptors.type`.

use std::collections::HashSet;
use std::path::Path;

use rusqlite::Connection;

use super::error::DbError;

/// `PRAGMA user_version` of a database created by pycolmap 4.2.1 (COLMAP 4.2.1).
pub const COLMAP_USER_VERSION: i64 = 4_020_100;

/// COLMAP 4.2's DDL, in COLMAP's order (rigs, rig_sensors, cameras, frames, frame_data,
/// images, pose_priors, keypoints, descriptors, matches, two_view_geometries).
pub const CREATE_STATEMENTS: &[&str] = &[
    "CREATE TABLE IF NOT EXISTS rigs   (rig_id               INTEGER  PRIMARY KEY AUTOINCREMENT  NOT NULL,    ref_sensor_id        INTEGER                             NOT NULL,    ref_sensor_type      INTEGER                             NOT NULL)",
    "CREATE UNIQUE INDEX IF NOT EXISTS rig_ref_sensor_assignment ON    rigs(ref_sensor_id, ref_sensor_type)",
    "CREATE TABLE IF NOT EXISTS rig_sensors   (rig_id               INTEGER                             NOT NULL,    sensor_id            INTEGER                             NOT NULL,    sensor_type          INTEGER                             NOT NULL,    sensor_from_rig      BLOB,FOREIGN KEY(rig_id) REFERENCES rigs(rig_id) ON DELETE CASCADE)",
    "CREATE UNIQUE INDEX IF NOT EXISTS rig_sensor_assignment ON    rig_sensors(sensor_id, sensor_type)",
    "CREATE TABLE IF NOT EXISTS cameras   (camera_id            INTEGER  PRIMARY KEY AUTOINCREMENT  NOT NULL,    model                INTEGER                             NOT NULL,    width                INTEGER                             NOT NULL,    height               INTEGER                             NOT NULL,    params               BLOB,    prior_focal_length   INTEGER                             NOT NULL)",
    "CREATE TABLE IF NOT EXISTS frames   (frame_id             INTEGER  PRIMARY KEY AUTOINCREMENT  NOT NULL,    rig_id               INTEGER                             NOT NULL,    FOREIGN KEY(rig_id) REFERENCES rigs(rig_id) ON DELETE CASCADE)",
    "CREATE TABLE IF NOT EXISTS frame_data   (frame_id             INTEGER                             NOT NULL,    data_id              INTEGER                             NOT NULL,    sensor_id            INTEGER                             NOT NULL,    sensor_type          INTEGER                             NOT NULL,    FOREIGN KEY(frame_id) REFERENCES frames(frame_id) ON DELETE CASCADE)",
    "CREATE UNIQUE INDEX IF NOT EXISTS frame_sensor_assignment ON    frame_data(data_id, sensor_type)",
    "CREATE TABLE IF NOT EXISTS images   (image_id   INTEGER  PRIMARY KEY AUTOINCREMENT  NOT NULL,    name       TEXT                                NOT NULL UNIQUE,    camera_id  INTEGER                             NOT NULL,    CONSTRAINT image_id_check CHECK(image_id >= 0 and image_id < 2147483647),    FOREIGN KEY(camera_id) REFERENCES cameras(camera_id))",
    "CREATE UNIQUE INDEX IF NOT EXISTS index_name ON images(name)",
    "CREATE TABLE IF NOT EXISTS pose_priors   (pose_prior_id              INTEGER  PRIMARY KEY  NOT NULL,    corr_data_id               INTEGER               NOT NULL,    corr_sensor_id             INTEGER               NOT NULL,    corr_sensor_type           INTEGER               NOT NULL,    position                   BLOB,    position_covariance        BLOB,    gravity                    BLOB,    coordinate_system          INTEGER               NOT NULL)",
    "CREATE UNIQUE INDEX IF NOT EXISTS pose_prior_data_assignment ON    pose_priors(corr_data_id, corr_sensor_id, corr_sensor_type)",
    "CREATE TABLE IF NOT EXISTS keypoints   (image_id  INTEGER  PRIMARY KEY  NOT NULL,    rows      INTEGER               NOT NULL,    cols      INTEGER               NOT NULL,    data      BLOB,    FOREIGN KEY(image_id) REFERENCES images(image_id) ON DELETE CASCADE)",
    "CREATE TABLE IF NOT EXISTS descriptors   (image_id      INTEGER  PRIMARY KEY  NOT NULL,    type          INTEGER               NOT NULL,    rows          INTEGER               NOT NULL,    cols          INTEGER               NOT NULL,    data          BLOB,    FOREIGN KEY(image_id) REFERENCES images(image_id) ON DELETE CASCADE)",
    "CREATE TABLE IF NOT EXISTS matches   (pair_id  INTEGER  PRIMARY KEY  NOT NULL,    rows     INTEGER               NOT NULL,    cols     INTEGER               NOT NULL,    data     BLOB)",
    "CREATE TABLE IF NOT EXISTS two_view_geometries   (pair_id  INTEGER  PRIMARY KEY  NOT NULL,    rows     INTEGER               NOT NULL,    cols     INTEGER               NOT NULL,    data     BLOB,    config   INTEGER               NOT NULL,    F        BLOB,    E        BLOB,    H        BLOB,    qvec     BLOB,    tvec     BLOB,    camera1  BLOB,    camera2  BLOB)",
];

/// The tables of a COLMAP 4.x database.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Table {
    Cameras,
    Images,
    Rigs,
    RigSensors,
    Frames,
    FrameData,
    PosePriors,
    Keypoints,
    Descriptors,
    Matches,
    TwoViewGeometries,
}

impl Table {
    pub const ALL: [Table; 11] = [
        Table::Cameras,
        Table::Images,
        Table::Rigs,
        Table::RigSensors,
        Table::Frames,
        Table::FrameData,
        Table::PosePriors,
        Table::Keypoints,
        Table::Descriptors,
        Table::Matches,
        Table::TwoViewGeometries,
    ];

    /// The 4.x table name.
    pub fn name(self) -> &'static str {
        match self {
            Table::Cameras => "cameras",
            Table::Images => "images",
            Table::Rigs => "rigs",
            Table::RigSensors => "rig_sensors",
            Table::Frames => "frames",
            Table::FrameData => "frame_data",
            Table::PosePriors => "pose_priors",
            Table::Keypoints => "keypoints",
            Table::Descriptors => "descriptors",
            Table::Matches => "matches",
            Table::TwoViewGeometries => "two_view_geometries",
        }
    }
}

/// 3.x (no rigs/frames) or 4.x (rig and frame tables present).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SchemaVersion {
    V3,
    V4,
}

impl std::fmt::Display for SchemaVersion {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            SchemaVersion::V3 => "COLMAP 3.x",
            SchemaVersion::V4 => "COLMAP 4.x",
        })
    }
}

/// Layout of the `pose_priors` table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PosePriorLayout {
    /// No `pose_priors` table (COLMAP ≤ 3.8).
    Absent,
    /// 3.9–3.11: `image_id` primary key, `position`, `coordinate_system`
    /// (+ `position_covariance` from 3.11).
    ImageKeyed { covariance: bool },
    /// 4.x: `pose_prior_id`, `corr_data_id`, `corr_sensor_id`, `corr_sensor_type`, `position`,
    /// `coordinate_system` (+ `position_covariance`, `gravity`).
    DataKeyed { covariance: bool, gravity: bool },
}

/// Which optional columns `two_view_geometries` has.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TwoViewColumns {
    pub f: bool,
    pub e: bool,
    pub h: bool,
    pub qvec: bool,
    pub tvec: bool,
    pub camera1: bool,
    pub camera2: bool,
}

/// What a database file holds.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Schema {
    /// `PRAGMA user_version` (COLMAP writes its version number, e.g. 4020100).
    pub user_version: i64,
    /// `two_view_geometries`, or `inlier_matches` in old 3.x files.
    pub two_view_table: &'static str,
    pub two_view_columns: TwoViewColumns,
    /// `rigs`, `rig_sensors`, `frames` and `frame_data` all exist.
    pub has_rig_tables: bool,
    /// `descriptors.type` exists.
    pub descriptors_type: bool,
    pub pose_priors: PosePriorLayout,
}

impl Schema {
    pub fn version(&self) -> SchemaVersion {
        if self.has_rig_tables {
            SchemaVersion::V4
        } else {
            SchemaVersion::V3
        }
    }

    /// True when every table and column of COLMAP 4.2 is present (what
    /// [`super::Database::create`] makes; required for writing).
    pub fn is_current(&self) -> bool {
        let c = self.two_view_columns;
        self.has_rig_tables
            && self.descriptors_type
            && self.two_view_table == "two_view_geometries"
            && c.f
            && c.e
            && c.h
            && c.qvec
            && c.tvec
            && c.camera1
            && c.camera2
            && self.pose_priors == PosePriorLayout::DataKeyed { covariance: true, gravity: true }
    }

    /// The schema [`super::Database::create`] writes.
    pub fn current() -> Self {
        let all = TwoViewColumns { f: true, e: true, h: true, qvec: true, tvec: true, camera1: true, camera2: true };
        Self {
            user_version: COLMAP_USER_VERSION,
            two_view_table: "two_view_geometries",
            two_view_columns: all,
            has_rig_tables: true,
            descriptors_type: true,
            pose_priors: PosePriorLayout::DataKeyed { covariance: true, gravity: true },
        }
    }
}

fn sqlite_err(path: &Path, context: &str, e: rusqlite::Error) -> DbError {
    if let rusqlite::Error::SqliteFailure(f, _) = &e {
        if f.code == rusqlite::ErrorCode::NotADatabase {
            return DbError::NotSqlite { path: path.to_path_buf() };
        }
    }
    DbError::Sqlite { path: path.to_path_buf(), context: context.to_string(), source: e }
}

/// Names of all tables in the file. This is the first query on a freshly opened file, so a
/// non-SQLite file surfaces here as [`DbError::NotSqlite`].
fn table_names(conn: &Connection, path: &Path) -> Result<HashSet<String>, DbError> {
    let ctx = "listing the tables";
    let mut stmt = conn.prepare("SELECT name FROM sqlite_master WHERE type = 'table'").map_err(|e| sqlite_err(path, ctx, e))?;
    let rows = stmt.query_map([], |r| r.get::<_, String>(0)).map_err(|e| sqlite_err(path, ctx, e))?;
    rows.collect::<Result<HashSet<_>, _>>().map_err(|e| sqlite_err(path, ctx, e))
}

fn column_names(conn: &Connection, path: &Path, table: &str) -> Result<HashSet<String>, DbError> {
    let ctx = format!("listing the columns of table '{table}'");
    let mut stmt = conn.prepare("SELECT name FROM pragma_table_info(?1)").map_err(|e| sqlite_err(path, &ctx, e))?;
    let rows = stmt.query_map([table], |r| r.get::<_, String>(0)).map_err(|e| sqlite_err(path, &ctx, e))?;
    rows.collect::<Result<HashSet<_>, _>>().map_err(|e| sqlite_err(path, &ctx, e))
}

/// Detects and validates the schema of an opened database file.
pub fn detect_schema(conn: &Connection, path: &Path) -> Result<Schema, DbError> {
    let tables = table_names(conn, path)?;
    let p = || path.to_path_buf();
    let require_table = |t: &'static str| -> Result<(), DbError> {
        if tables.contains(t) {
            Ok(())
        } else {
            Err(DbError::MissingTable { path: p(), table: t })
        }
    };
    let require_columns = |t: &'static str, cols: &[&'static str]| -> Result<HashSet<String>, DbError> {
        let have = column_names(conn, path, t)?;
        for &c in cols {
            if !have.contains(c) {
                return Err(DbError::MissingColumn { path: p(), table: t, column: c });
            }
        }
        Ok(have)
    };

    require_table("cameras")?;
    require_columns("cameras", &["camera_id", "model", "width", "height", "params", "prior_focal_length"])?;
    require_table("images")?;
    require_columns("images", &["image_id", "name", "camera_id"])?;
    require_table("keypoints")?;
    require_columns("keypoints", &["image_id", "rows", "cols", "data"])?;
    require_table("descriptors")?;
    let desc = require_columns("descriptors", &["image_id", "rows", "cols", "data"])?;
    require_table("matches")?;
    require_columns("matches", &["pair_id", "rows", "cols", "data"])?;

    let two_view_table = if tables.contains("two_view_geometries") {
        "two_view_geometries"
    } else if tables.contains("inlier_matches") {
        "inlier_matches"
    } else {
        return Err(DbError::MissingTable { path: p(), table: "two_view_geometries" });
    };
    let tvg = require_columns(two_view_table, &["pair_id", "rows", "cols", "data", "config"])?;
    let two_view_columns = TwoViewColumns {
        f: tvg.contains("F"),
        e: tvg.contains("E"),
        h: tvg.contains("H"),
        qvec: tvg.contains("qvec"),
        tvec: tvg.contains("tvec"),
        camera1: tvg.contains("camera1"),
        camera2: tvg.contains("camera2"),
    };

    const RIG_TABLES: [&str; 4] = ["rigs", "rig_sensors", "frames", "frame_data"];
    let present = RIG_TABLES.iter().filter(|t| tables.contains(**t)).count();
    let has_rig_tables = present == RIG_TABLES.len();
    if present > 0 && !has_rig_tables {
        // Some but not all of the 4.x rig tables: neither a 3.x nor a 4.x database.
        let missing = RIG_TABLES.iter().copied().find(|t| !tables.contains(*t)).unwrap_or("rigs");
        return Err(DbError::MissingTable { path: p(), table: missing });
    }
    if has_rig_tables {
        require_columns("rigs", &["rig_id", "ref_sensor_id", "ref_sensor_type"])?;
        require_columns("rig_sensors", &["rig_id", "sensor_id", "sensor_type", "sensor_from_rig"])?;
        require_columns("frames", &["frame_id", "rig_id"])?;
        require_columns("frame_data", &["frame_id", "data_id", "sensor_id", "sensor_type"])?;
    }

    let pose_priors = if tables.contains("pose_priors") {
        let cols = column_names(conn, path, "pose_priors")?;
        if cols.contains("pose_prior_id") {
            require_columns(
                "pose_priors",
                &["pose_prior_id", "corr_data_id", "corr_sensor_id", "corr_sensor_type", "position", "coordinate_system"],
            )?;
            PosePriorLayout::DataKeyed { covariance: cols.contains("position_covariance"), gravity: cols.contains("gravity") }
        } else if cols.contains("image_id") {
            require_columns("pose_priors", &["image_id", "position", "coordinate_system"])?;
            PosePriorLayout::ImageKeyed { covariance: cols.contains("position_covariance") }
        } else {
            return Err(DbError::MissingColumn { path: p(), table: "pose_priors", column: "pose_prior_id" });
        }
    } else {
        PosePriorLayout::Absent
    };

    let user_version: i64 =
        conn.query_row("PRAGMA user_version", [], |r| r.get(0)).map_err(|e| sqlite_err(path, "reading user_version", e))?;

    Ok(Schema {
        user_version,
        two_view_table,
        two_view_columns,
        has_rig_tables,
        descriptors_type: desc.contains("type"),
        pose_priors,
    })
}

pub(crate) fn map_sqlite_err(path: &Path, context: &str, e: rusqlite::Error) -> DbError {
    sqlite_err(path, context, e)
}
