//! Errors of the sparse-model readers and writers.
//!
//! Every error names the file and says where: a byte offset for binary files, a 1-based
//! line number for text files, or the record id for problems that only show when the
//! files are put together (an image that no frame lists, say).

use std::fmt;
use std::path::{Path, PathBuf};

use gluemap_core::scene::{CameraModelError, ConsistencyError};

/// What is wrong with a record (the location is in [`ModelError`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ErrorKind {
    /// The file ends inside a record.
    #[error("file ends early: {what} needs {needed} bytes, {available} left")]
    Truncated { what: &'static str, needed: u64, available: u64 },
    /// A count that the rest of the file cannot possibly hold (checked before allocating).
    #[error("{what} count {count} is impossible: the remaining {remaining} bytes hold at most {max}")]
    CountTooLarge { what: &'static str, count: u64, max: u64, remaining: u64 },
    /// Bytes after the last record announced by the file's count.
    #[error("{count} unexpected bytes after the last record")]
    TrailingBytes { count: u64 },
    #[error("{0}")]
    CameraModel(#[from] CameraModelError),
    #[error("camera {camera_id} ({model}) has {got} parameters, the model needs {expected}")]
    WrongParamCount { camera_id: u32, model: &'static str, expected: usize, got: usize },
    /// NaN or ±inf where a finite number is required.
    #[error("{what} is not finite ({value})")]
    NonFinite { what: &'static str, value: f64 },
    #[error("unknown sensor type {0}")]
    UnknownSensorType(String),
    #[error("duplicate {what} id {id}")]
    DuplicateId { what: &'static str, id: u64 },
    #[error("rig {rig_id} lists sensor {sensor} twice")]
    DuplicateSensor { rig_id: u32, sensor: String },
    #[error("frame {frame_id} lists data id {data} twice")]
    DuplicateDataId { frame_id: u32, data: String },
    #[error("rig {0} has no sensors (gluemap rigs always have a reference sensor)")]
    EmptyRig(u32),
    #[error("image name is not valid UTF-8")]
    NameNotUtf8,
    #[error("image name has no terminating NUL byte")]
    UnterminatedName,
    #[error("line is not valid UTF-8")]
    LineNotUtf8,
    /// A text line with fewer fields than the record needs.
    #[error("too few fields for {what}: need {expected}, the line has {got}")]
    TooFewFields { what: &'static str, expected: usize, got: usize },
    /// A text line whose field count does not fit the record layout.
    #[error("wrong number of fields for {what}: expected {expected}, the line has {got}")]
    WrongFieldCount { what: &'static str, expected: String, got: usize },
    #[error("cannot parse {what} from '{token}'")]
    BadNumber { what: &'static str, token: String },
    #[error("has_pose flag must be 0 or 1, got {0}")]
    BadFlag(String),
    #[error("color component {0} is outside 0..=255")]
    BadColor(String),
    #[error("image {image_id} has no POINTS2D line")]
    MissingPointsLine { image_id: u32 },
    /// An image (4.x layout) that no frame lists.
    #[error("image {image_id} is not listed in any frame{hint}")]
    ImageWithoutFrame { image_id: u32, hint: &'static str },
    #[error("image {image_id} is listed in frames {first} and {second}")]
    ImageInTwoFrames { image_id: u32, first: u32, second: u32 },
    #[error("image {image_id} has camera {camera_id} but frame {frame_id} lists it under sensor {sensor}")]
    SensorMismatch { image_id: u32, camera_id: u32, frame_id: u32, sensor: String },
}

/// An error reading or writing a COLMAP sparse model.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("model directory {0} does not exist")]
    MissingDir(PathBuf),
    #[error("{0} is not a directory")]
    NotADir(PathBuf),
    #[error("{0}: required file is missing")]
    MissingFile(PathBuf),
    #[error("{0}: no sparse model here (neither cameras.bin nor cameras.txt)")]
    NoModel(PathBuf),
    #[error("{0}: neither a COLMAP model (cameras.bin / cameras.txt) nor a folder of components 0, 1, …")]
    NoModelOrComponents(PathBuf),
    /// A worker thread died while handling the file (a bug, never caused by input data).
    #[error("{0}: internal error: the worker thread for this file panicked")]
    WorkerPanicked(PathBuf),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A problem in a binary file, at byte `offset` (start of the field that is wrong).
    #[error("{}: byte {offset}: {kind}", file.display())]
    Binary { file: PathBuf, offset: u64, kind: ErrorKind },
    /// A problem in a text file, on 1-based line `line`.
    #[error("{}:{line}: {kind}", file.display())]
    Text { file: PathBuf, line: u64, kind: ErrorKind },
    /// A problem between records of different files, reported against `file`.
    #[error("{}: {kind}", file.display())]
    Reference { file: PathBuf, kind: ErrorKind },
    /// The assembled model fails [`Reconstruction::check_consistency`](gluemap_core::scene::Reconstruction::check_consistency).
    #[error("{}: inconsistent model: {}", dir.display(), ConsistencyList(errors))]
    Inconsistent { dir: PathBuf, errors: Vec<ConsistencyError> },
    /// The model cannot be written in COLMAP's format (why is in `problem`).
    #[error("cannot write model to {}: {problem}", dir.display())]
    Unwritable { dir: PathBuf, problem: String },
}

impl ModelError {
    /// The same error, reported against `path` instead of the bare file name the
    /// byte-level readers use.
    pub fn with_file(self, path: &Path) -> Self {
        match self {
            ModelError::Binary { offset, kind, .. } => ModelError::Binary { file: path.to_path_buf(), offset, kind },
            ModelError::Text { line, kind, .. } => ModelError::Text { file: path.to_path_buf(), line, kind },
            ModelError::Reference { kind, .. } => ModelError::Reference { file: path.to_path_buf(), kind },
            other => other,
        }
    }

    /// The record-level problem, if this error has one.
    pub fn kind(&self) -> Option<&ErrorKind> {
        match self {
            ModelError::Binary { kind, .. } | ModelError::Text { kind, .. } | ModelError::Reference { kind, .. } => {
                Some(kind)
            }
            _ => None,
        }
    }

    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        ModelError::Io { path: path.to_path_buf(), source }
    }
}

/// Formats the first few consistency errors and how many there are.
struct ConsistencyList<'a>(&'a [ConsistencyError]);

impl fmt::Display for ConsistencyList<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        const SHOWN: usize = 5;
        write!(f, "{} problem(s)", self.0.len())?;
        for e in self.0.iter().take(SHOWN) {
            write!(f, "; {e}")?;
        }
        if self.0.len() > SHOWN {
            write!(f, "; ...")?;
        }
        Ok(())
    }
}
