//! Errors of the database module.
//!
//! [`DecodeError`] is what the pure blob/row decoders return: it says what is wrong with one
//! value, without knowing where it came from. [`DbError`] is what every [`super::Database`]
//! method returns: it names the database file, and for row problems the table and the row
//! (its primary key), wrapping the [`DecodeError`].

use std::path::PathBuf;

use gluemap_core::scene::{CameraModelError, CameraModelId};

/// What is wrong with one stored value (a blob, a column, a row).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    #[error("column '{column}' holds {found}, expected an integer")]
    NotInteger { column: &'static str, found: &'static str },
    #[error("column '{column}' holds {found}, expected text")]
    NotText { column: &'static str, found: &'static str },
    #[error("column '{column}' holds {found}, expected a blob or NULL")]
    NotBlob { column: &'static str, found: &'static str },
    #[error("column '{column}' is not valid UTF-8 text")]
    NotUtf8 { column: &'static str },
    #[error("{what}: negative dimensions rows={rows} cols={cols}")]
    NegativeDimensions { what: &'static str, rows: i64, cols: i64 },
    #[error("{what}: dimensions rows={rows} cols={cols} overflow the address space")]
    DimensionsTooLarge { what: &'static str, rows: i64, cols: i64 },
    #[error("{what}: cols={cols} is not supported (allowed: {allowed:?})")]
    UnsupportedCols { what: &'static str, cols: i64, allowed: &'static [i64] },
    #[error("{what}: blob has {actual} bytes, but rows={rows} x cols={cols} x {elem_size} bytes = {expected} bytes")]
    BlobSize { what: &'static str, rows: i64, cols: i64, elem_size: usize, expected: usize, actual: usize },
    #[error("{what}: blob has {actual} bytes, expected {expected}")]
    FixedBlobSize { what: &'static str, expected: usize, actual: usize },
    #[error("{what}: blob ends at byte {len}, but {needed} more bytes are needed at byte offset {offset}")]
    Truncated { what: &'static str, offset: usize, needed: usize, len: usize },
    #[error("{what}: {extra} unexpected trailing bytes after byte offset {offset}")]
    TrailingBytes { what: &'static str, offset: usize, extra: usize },
    #[error(transparent)]
    CameraModel(#[from] CameraModelError),
    #[error("camera model {model} needs {expected} parameters, the blob holds {actual}")]
    ParamCount { model: CameraModelId, expected: usize, actual: usize },
    #[error("{what}: element {index} is not finite ({value})")]
    NonFinite { what: &'static str, index: usize, value: f64 },
    #[error("column '{column}' = {value} is out of range [{min}, {max}]")]
    OutOfRange { column: &'static str, value: i64, min: i64, max: i64 },
    #[error("pair_id {pair_id}: {reason}")]
    InvalidPairId { pair_id: i64, reason: &'static str },
    #[error("unknown two-view geometry config {0} (COLMAP knows 0..=9)")]
    UnknownConfig(i64),
    #[error("unknown sensor type {0} (COLMAP knows -1 INVALID, 0 CAMERA, 1 IMU)")]
    UnknownSensorType(i64),
    #[error("unknown pose prior coordinate system {0} (COLMAP knows -1 UNDEFINED, 0 WGS84, 1 CARTESIAN)")]
    UnknownCoordinateSystem(i64),
    #[error("{0}")]
    Invalid(String),
}

/// An error of a database operation; always names the database file.
#[derive(Debug, thiserror::Error)]
pub enum DbError {
    #[error("{}: cannot open the database: {reason}", path.display())]
    Open { path: PathBuf, reason: String },
    #[error("{}: not a SQLite database file", path.display())]
    NotSqlite { path: PathBuf },
    #[error("{}: not a COLMAP database: it has no table '{table}'", path.display())]
    MissingTable { path: PathBuf, table: &'static str },
    #[error("{}: not a COLMAP database: table '{table}' has no column '{column}'", path.display())]
    MissingColumn { path: PathBuf, table: &'static str, column: &'static str },
    #[error("{}: unsupported COLMAP schema: {detail}", path.display())]
    UnsupportedSchema { path: PathBuf, detail: String },
    #[error("{}: table '{table}', {key}: {source}", path.display())]
    Row { path: PathBuf, table: &'static str, key: String, source: Box<DecodeError> },
    #[error("{}: refusing to write table '{table}', {key}: {source}", path.display())]
    InvalidInput { path: PathBuf, table: &'static str, key: String, source: Box<DecodeError> },
    #[error("{}: table '{table}' has no row with {key}", path.display())]
    NoSuchRow { path: PathBuf, table: &'static str, key: String },
    #[error("{}: SQLite error while {context}: {source}", path.display())]
    Sqlite { path: PathBuf, context: String, source: rusqlite::Error },
    #[error("{}: cannot write table '{table}': the database was opened read-only", path.display())]
    ReadOnly { path: PathBuf, table: &'static str },
    #[error("{}: already exists (refusing to overwrite it)", path.display())]
    AlreadyExists { path: PathBuf },
    #[error("{}: {context}: {source}", path.display())]
    Io { path: PathBuf, context: &'static str, source: std::io::Error },
    #[error("{}: cannot import a database into itself", path.display())]
    SameFile { path: PathBuf },
}

impl DbError {
    /// The database file the error is about.
    pub fn path(&self) -> &std::path::Path {
        match self {
            DbError::Open { path, .. }
            | DbError::NotSqlite { path }
            | DbError::MissingTable { path, .. }
            | DbError::MissingColumn { path, .. }
            | DbError::UnsupportedSchema { path, .. }
            | DbError::Row { path, .. }
            | DbError::InvalidInput { path, .. }
            | DbError::NoSuchRow { path, .. }
            | DbError::Sqlite { path, .. }
            | DbError::ReadOnly { path, .. }
            | DbError::AlreadyExists { path }
            | DbError::Io { path, .. }
            | DbError::SameFile { path } => path,
        }
    }
}
