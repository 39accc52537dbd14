//! The COLMAP database (SQLite), read and written exactly as COLMAP 4.x / pycolmap 4.2.1 do.
//!
//! * [`Database::open`] / [`Database::open_read_only`] read COLMAP 3.x and 4.x files and check
//!   first that the file is a COLMAP database ([`DbError::NotSqlite`],
//!   [`DbError::MissingTable`], [`DbError::MissingColumn`] otherwise).
//! * [`Database::create`] makes a new file with COLMAP 4.2's DDL ([`schema::CREATE_STATEMENTS`]).
//! * Typed rows ([`types`]): cameras, rigs and frames are the scene types
//!   ([`Camera`](gluemap_core::scene::Camera), [`Rig`](gluemap_core::scene::Rig),
//!   [`Frame`](gluemap_core::scene::Frame)); images, keypoints, descriptors, matches,
//!   two-view geometries and pose priors have row types here. Every blob goes through the
//!   pure, size-checking decoders of [`blob`].
//! * Pairs use COLMAP's `pair_id = min_id * 2147483647 + max_id` ([`pair_id`]); reading or
//!   writing a pair as `(id1, id2)` with `id1 > id2` swaps the match columns and inverts the
//!   two-view geometry, as COLMAP does.
//! * Writers run in SQLite savepoints (so they nest inside [`Database::transaction`]); bulk
//!   writes inside one transaction reuse cached prepared statements.
//! * [`import_database`] copies and validates any COLMAP database into a fresh 4.x file.
//! * [`Database::summary`] gives the counts `gluemap db info` prints.
//!
//! Reading never modifies the file; in particular, unlike COLMAP, opening a 3.x file does not
//! migrate it. Writing requires the complete 4.2 schema ([`Schema::is_current`]); convert other
//! files with [`import_database`] first.

pub mod blob;
pub mod error;
pub mod import;
pub mod pair_id;
mod read;
pub mod schema;
pub mod summary;
pub mod types;
mod write;

#[cfg(test)]
mod tests;

use std::path::{Path, PathBuf};

use rusqlite::{Connection, OpenFlags};

pub use blob::{
    decode_camera_blob, decode_camera_params_blob, decode_descriptors_blob, decode_keypoints_blob, decode_matches_blob,
    decode_rigid3_blob,
};
pub use error::{DbError, DecodeError};
pub use import::{import_database, ImportSummary};
pub use pair_id::{image_ids_from_pair_id, pair_id_from_image_ids, should_swap_image_pair, PairId, MAX_NUM_IMAGES};
pub use schema::{PosePriorLayout, Schema, SchemaVersion, Table, COLMAP_USER_VERSION};
pub use summary::DatabaseSummary;
pub use types::{
    CameraRow, DescriptorType, Descriptors, ImageRow, Keypoints, Matches, PosePrior, PosePriorCoordinateSystem, TwoViewGeometry,
    TwoViewGeometryConfig, TwoViewGeometryConfigExt,
};

use schema::map_sqlite_err;

/// An open COLMAP database file.
#[derive(Debug)]
pub struct Database {
    conn: Connection,
    path: PathBuf,
    schema: Schema,
    read_only: bool,
}

/// `file:` URI of a path, percent-encoding everything but unreserved characters and `/`.
fn file_uri(path: &Path) -> String {
    let mut s = String::from("file:");
    let bytes = path.as_os_str().as_encoded_bytes();
    for &b in bytes {
        if b.is_ascii_alphanumeric() || b"-._~/".contains(&b) {
            s.push(b as char);
        } else {
            s.push_str(&format!("%{b:02X}"));
        }
    }
    s
}

impl Database {
    /// Opens an existing COLMAP database (3.x or 4.x) for reading and writing.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, DbError> {
        Self::open_impl(path.as_ref(), false)
    }

    /// Opens an existing COLMAP database for reading only; the file is never written.
    ///
    /// A database in WAL mode whose `-wal` file is absent or empty (cleanly closed, as pycolmap
    /// leaves them) is opened `immutable`, so SQLite creates no `-shm`/`-wal` files next to it;
    /// otherwise it is opened read-only normally so that pending WAL content is seen.
    pub fn open_read_only(path: impl AsRef<Path>) -> Result<Self, DbError> {
        Self::open_impl(path.as_ref(), true)
    }

    fn open_impl(path: &Path, read_only: bool) -> Result<Self, DbError> {
        let p = path.to_path_buf();
        match std::fs::metadata(path) {
            Err(e) => return Err(DbError::Open { path: p, reason: e.to_string() }),
            Ok(m) if m.is_dir() => return Err(DbError::Open { path: p, reason: "it is a directory".into() }),
            Ok(_) => {}
        }
        let conn = if read_only {
            let flags = OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX | OpenFlags::SQLITE_OPEN_URI;
            let mut wal = path.as_os_str().to_owned();
            wal.push("-wal");
            let pending_wal = std::fs::metadata(PathBuf::from(wal)).map(|m| m.len() > 0).unwrap_or(false);
            if pending_wal {
                Connection::open_with_flags(path, flags)
            } else {
                Connection::open_with_flags(format!("{}?immutable=1", file_uri(path)), flags)
            }
        } else {
            Connection::open_with_flags(path, OpenFlags::SQLITE_OPEN_READ_WRITE | OpenFlags::SQLITE_OPEN_NO_MUTEX)
        }
        .map_err(|e| DbError::Open { path: p.clone(), reason: e.to_string() })?;
        let schema = schema::detect_schema(&conn, path)?;
        let db = Self { conn, path: p, schema, read_only };
        db.configure()?;
        Ok(db)
    }

    /// Creates a new, empty COLMAP 4.2 database; fails if `path` exists.
    ///
    /// Tables and indices are created with COLMAP's exact DDL, in COLMAP's order, and
    /// `user_version` is set to [`COLMAP_USER_VERSION`], so pycolmap 4.2.1 finds nothing to
    /// migrate. The journal mode is SQLite's default (rollback journal), not COLMAP's WAL: the
    /// file is self-contained whenever it is closed (pycolmap switches it to WAL when it opens it).
    pub fn create(path: impl AsRef<Path>) -> Result<Self, DbError> {
        let path = path.as_ref();
        let p = path.to_path_buf();
        if path.exists() {
            return Err(DbError::AlreadyExists { path: p });
        }
        let flags = OpenFlags::SQLITE_OPEN_READ_WRITE | OpenFlags::SQLITE_OPEN_CREATE | OpenFlags::SQLITE_OPEN_NO_MUTEX;
        let conn =
            Connection::open_with_flags(path, flags).map_err(|e| DbError::Open { path: p.clone(), reason: e.to_string() })?;
        let mut ddl = String::from("BEGIN;\n");
        for stmt in schema::CREATE_STATEMENTS {
            ddl.push_str(stmt);
            ddl.push_str(";\n");
        }
        ddl.push_str(&format!("PRAGMA user_version = {COLMAP_USER_VERSION};\nCOMMIT;"));
        conn.execute_batch(&ddl).map_err(|e| map_sqlite_err(path, "creating the COLMAP schema", e))?;
        let schema = schema::detect_schema(&conn, path)?;
        let db = Self { conn, path: p, schema, read_only: false };
        db.configure()?;
        Ok(db)
    }

    fn configure(&self) -> Result<(), DbError> {
        self.conn.set_prepared_statement_cache_capacity(64);
        self.conn.busy_timeout(std::time::Duration::from_secs(5)).map_err(|e| self.sql_err("setting the busy timeout", e))?;
        if !self.read_only {
            // COLMAP enables foreign keys on every connection.
            self.conn.execute_batch("PRAGMA foreign_keys = ON;").map_err(|e| self.sql_err("enabling foreign keys", e))?;
        }
        Ok(())
    }

    /// Closes the connection, reporting any error SQLite has while doing so.
    pub fn close(self) -> Result<(), DbError> {
        let path = self.path;
        self.conn.close().map_err(|(_, e)| map_sqlite_err(&path, "closing the database", e))
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn schema(&self) -> &Schema {
        &self.schema
    }

    pub fn version(&self) -> SchemaVersion {
        self.schema.version()
    }

    pub fn is_read_only(&self) -> bool {
        self.read_only
    }

    /// Trades durability for speed (COLMAP's `PRAGMA synchronous=OFF`): a crash of the machine
    /// (not of the process) may corrupt the file. Used for temporary files that are renamed
    /// into place only after they are complete.
    pub fn set_synchronous_off(&self) -> Result<(), DbError> {
        self.conn.execute_batch("PRAGMA synchronous = OFF;").map_err(|e| self.sql_err("setting synchronous=OFF", e))
    }

    /// Runs `f` in one transaction (a SQLite savepoint, so calls nest): everything `f` writes
    /// is committed if it returns `Ok`, rolled back if it returns `Err` or panics.
    pub fn transaction<T>(&self, f: impl FnOnce(&Self) -> Result<T, DbError>) -> Result<T, DbError> {
        self.savepoint("gluemap_transaction", f)
    }

    pub(crate) fn savepoint<T>(&self, name: &str, f: impl FnOnce(&Self) -> Result<T, DbError>) -> Result<T, DbError> {
        struct Guard<'a> {
            conn: &'a Connection,
            name: &'a str,
            done: bool,
        }
        impl Drop for Guard<'_> {
            fn drop(&mut self) {
                if !self.done {
                    let _ = self.conn.execute_batch(&format!("ROLLBACK TO {0}; RELEASE {0};", self.name));
                }
            }
        }
        self.conn.execute_batch(&format!("SAVEPOINT {name};")).map_err(|e| self.sql_err("starting a transaction", e))?;
        let mut guard = Guard { conn: &self.conn, name, done: false };
        let value = f(self)?;
        self.conn.execute_batch(&format!("RELEASE {name};")).map_err(|e| self.sql_err("committing a transaction", e))?;
        guard.done = true;
        Ok(value)
    }

    pub(crate) fn sql_err(&self, context: &str, e: rusqlite::Error) -> DbError {
        map_sqlite_err(&self.path, context, e)
    }

    pub(crate) fn row_err(&self, table: &'static str, key: impl Into<String>, source: DecodeError) -> DbError {
        DbError::Row { path: self.path.clone(), table, key: key.into(), source: Box::new(source) }
    }

    /// The table name this file uses for `table`, or None when the file has no such table
    /// (rig tables and `pose_priors` in 3.x files).
    pub(crate) fn table_name(&self, table: Table) -> Option<&'static str> {
        match table {
            Table::Rigs | Table::RigSensors | Table::Frames | Table::FrameData if !self.schema.has_rig_tables => None,
            Table::PosePriors if self.schema.pose_priors == PosePriorLayout::Absent => None,
            Table::TwoViewGeometries => Some(self.schema.two_view_table),
            t => Some(t.name()),
        }
    }

    fn scalar(&self, sql: &str, context: &str) -> Result<u64, DbError> {
        let v: i64 = self.conn.query_row(sql, [], |r| r.get(0)).map_err(|e| self.sql_err(context, e))?;
        Ok(v.max(0) as u64)
    }

    /// Number of rows of `table` (0 for tables this file does not have).
    pub fn count_rows(&self, table: Table) -> Result<u64, DbError> {
        match self.table_name(table) {
            None => Ok(0),
            Some(name) => self.scalar(&format!("SELECT COUNT(*) FROM {name}"), &format!("counting the rows of '{name}'")),
        }
    }

    /// Sum of the `rows` column of `table` (keypoints, descriptors, matches, inliers).
    fn sum_rows(&self, table: Table) -> Result<u64, DbError> {
        match self.table_name(table) {
            None => Ok(0),
            Some(name) => self.scalar(&format!("SELECT COALESCE(SUM(rows), 0) FROM {name}"), &format!("summing '{name}.rows'")),
        }
    }

    pub fn num_cameras(&self) -> Result<u64, DbError> {
        self.count_rows(Table::Cameras)
    }

    pub fn num_images(&self) -> Result<u64, DbError> {
        self.count_rows(Table::Images)
    }

    pub fn num_rigs(&self) -> Result<u64, DbError> {
        self.count_rows(Table::Rigs)
    }

    pub fn num_frames(&self) -> Result<u64, DbError> {
        self.count_rows(Table::Frames)
    }

    pub fn num_pose_priors(&self) -> Result<u64, DbError> {
        self.count_rows(Table::PosePriors)
    }

    /// Total number of keypoints over all images (COLMAP's `NumKeypoints`).
    pub fn num_keypoints(&self) -> Result<u64, DbError> {
        self.sum_rows(Table::Keypoints)
    }

    /// Total number of descriptors over all images.
    pub fn num_descriptors(&self) -> Result<u64, DbError> {
        self.sum_rows(Table::Descriptors)
    }

    /// Total number of raw matches over all pairs.
    pub fn num_matches(&self) -> Result<u64, DbError> {
        self.sum_rows(Table::Matches)
    }

    /// Total number of inlier matches over all two-view geometries.
    pub fn num_inlier_matches(&self) -> Result<u64, DbError> {
        self.sum_rows(Table::TwoViewGeometries)
    }

    /// Number of rows of `matches`.
    pub fn num_matched_image_pairs(&self) -> Result<u64, DbError> {
        self.count_rows(Table::Matches)
    }

    /// Number of rows of `two_view_geometries`.
    pub fn num_verified_image_pairs(&self) -> Result<u64, DbError> {
        self.count_rows(Table::TwoViewGeometries)
    }
}
