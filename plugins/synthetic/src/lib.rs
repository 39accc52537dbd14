//! `synthetic`: a simulated feedforward local-reconstruction backend (the `local` slot of the
//! pipeline, paper §3.2) built on exact ground truth.
//!
//! For a star it returns what a feedforward backbone (π³, VGGT, MapAnything) returns — member
//! poses in the centre's frame with rotation / translation noise and one unknown scale, focal
//! lengths with error, dense depth with multiplicative and edge artefacts, a confidence map,
//! overlap weights — plus the backbone's failure modes: outlier stars and Doppelganger
//! confusion. Presets ([`Preset`]) are named by the regime they imitate and calibrated against
//! the paper's feedforward rows (docs/synthetic-backend.md).
//!
//! * [`options`]: presets and the noise model; [`backend`]: the simulation;
//!   [`depth`]: depth noise and artefacts; [`source`]: ground truth from a scene folder,
//!   [`analytic`]: from a `gluemap_synth::SynthScene` (ray-cast depth, any resolution);
//!   [`metrics`]: pose errors and AUC of star outputs; [`registration`]: the built-in
//!   plugin entry (`[local] backend = "synthetic"`).

pub mod analytic;
pub mod backend;
pub mod depth;
pub mod metrics;
pub mod options;
pub mod registration;
pub mod source;
pub mod tracker;

use std::path::PathBuf;

pub use analytic::AnalyticSource;
pub use backend::{SimulatedStar, SyntheticBackend};
pub use options::{NoiseModel, Preset, SyntheticBackendOptions, ALL_PRESETS};
pub use registration::register_builtin;
pub use source::{FolderSource, GroundTruthSource};

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SyntheticError {
    #[error("{path}: {message}")]
    Io { path: PathBuf, message: String },
    #[error("{path}: {message}")]
    BadFile { path: PathBuf, message: String },
    #[error("{0}")]
    BadOption(String),
}
