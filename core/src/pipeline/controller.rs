//! The controller: validates a configuration, resolves its plugins, and runs the stages in
//! order. Stages that this build does not have yet are reported plainly as unavailable — the
//! controller never writes a partial or fake output.

use std::path::PathBuf;

use super::config::PipelineConfig;
use crate::plugin::{PluginError, PluginRegistry};

/// The stages of a run, in order (ARCHITECTURE.md, "What the program does").
pub const STAGES: &[StageInfo] = &[
    StageInfo { name: "features", what: "SIFT keypoints and descriptors into the COLMAP database", available: false, tracking: "not wired into the controller yet; standalone: gluemap features" },
    StageInfo { name: "retrieval", what: "candidate pairs (exhaustive / global descriptor kNN)", available: false, tracking: "not wired into the controller yet; standalone: gluemap match --pairs" },
    StageInfo { name: "pair_scoring", what: "matching, geometric verification, pair scores, view graph", available: false, tracking: "not wired into the controller yet; standalone: gluemap match" },
    StageInfo { name: "local", what: "star (local) reconstructions", available: false, tracking: "not wired into the controller yet; backends: [local] backend = \"synthetic\" (plugins/synthetic)" },
    StageInfo { name: "motion_averaging", what: "intrinsics, rotation and similarity averaging", available: false, tracking: "not wired into the controller yet; standalone: gluemap merge-stars" },
    StageInfo { name: "bundle_adjustment", what: "augmented bundle adjustment", available: false, tracking: "not wired into the controller yet; plain BA standalone: gluemap bundle-adjust" },
];

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StageInfo {
    pub name: &'static str,
    pub what: &'static str,
    pub available: bool,
    pub tracking: &'static str,
}

#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// The configuration or an input it names is unusable (bad input).
    #[error("{0}")]
    BadInput(String),
    #[error(transparent)]
    Plugin(#[from] PluginError),
    /// A stage this build does not implement yet.
    #[error("stage '{stage}' ({what}) is not available in this build yet ({tracking}); stopped before it, nothing was written")]
    StageUnavailable { stage: &'static str, what: &'static str, tracking: &'static str },
}

impl PipelineError {
    /// Whether the error is the user's input (exit code 2) rather than a failure (exit code 1).
    pub fn is_bad_input(&self) -> bool {
        matches!(self, Self::BadInput(_) | Self::Plugin(_))
    }
}

/// Checks everything that can be checked before any work: paths, plugins, plugin names.
pub fn validate(cfg: &PipelineConfig) -> Result<PluginRegistry, PipelineError> {
    let images = cfg.resolve(&cfg.run.images);
    let database = cfg.resolve(&cfg.run.database);
    if cfg.run.images.as_os_str().is_empty() && cfg.run.database.as_os_str().is_empty() {
        return Err(PipelineError::BadInput("[run] images is empty: name the folder of input images".into()));
    }
    if !cfg.run.images.as_os_str().is_empty() && !images.is_dir() {
        return Err(PipelineError::BadInput(format!("[run] images: {} is not a directory", images.display())));
    }
    if !cfg.run.database.as_os_str().is_empty() && !database.is_file() {
        return Err(PipelineError::BadInput(format!("[run] database: {} does not exist", database.display())));
    }
    if cfg.run.output.as_os_str().is_empty() {
        return Err(PipelineError::BadInput("[run] output is empty: name an output folder".into()));
    }
    let output: PathBuf = cfg.resolve(&cfg.run.output);
    if output.exists() && !output.is_dir() {
        return Err(PipelineError::BadInput(format!("[run] output: {} exists and is not a directory", output.display())));
    }
    let registry = PluginRegistry::with_dynamic(&cfg.plugins.load, &cfg.base_dir)?;
    let ba = &cfg.bundle_adjustment;
    registry.create_loss(&ba.loss, ba.loss_scale, &toml::Table::new())?;
    registry.create_loss(&ba.virtual_loss, ba.virtual_loss_scale, &toml::Table::new())?;
    let ma = &cfg.motion_averaging;
    registry.create_loss(&ma.rotation_loss, ma.rotation_loss_scale, &toml::Table::new())?;
    registry.create_loss(&ma.similarity_loss, ma.similarity_loss_scale, &toml::Table::new())?;
    Ok(registry)
}

/// Runs the pipeline. In this build it validates the configuration and stops at the first
/// stage that is not available.
pub fn run(cfg: &PipelineConfig) -> Result<(), PipelineError> {
    let _registry = validate(cfg)?;
    for stage in STAGES {
        if !stage.available {
            return Err(PipelineError::StageUnavailable { stage: stage.name, what: stage.what, tracking: stage.tracking });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unavailable_stage_is_an_error_not_an_output() {
        let dir = tempfile::tempdir().unwrap();
        let mut cfg = PipelineConfig::default();
        cfg.run.images = dir.path().to_path_buf();
        cfg.run.output = dir.path().join("out");
        let err = run(&cfg).unwrap_err();
        assert!(matches!(err, PipelineError::StageUnavailable { stage: "features", .. }), "{err}");
        assert!(!err.is_bad_input());
        assert!(!dir.path().join("out").exists());
    }

    #[test]
    fn bad_paths_and_unknown_loss_are_bad_input() {
        let mut cfg = PipelineConfig::default();
        cfg.run.images = "/nonexistent/images".into();
        cfg.run.output = "/tmp/x".into();
        assert!(validate(&cfg).unwrap_err().is_bad_input());
        let dir = tempfile::tempdir().unwrap();
        cfg.run.images = dir.path().to_path_buf();
        cfg.bundle_adjustment.loss = "no_such_loss".into();
        let err = validate(&cfg).unwrap_err();
        assert!(err.is_bad_input() && err.to_string().contains("no_such_loss"), "{err}");
    }
}
