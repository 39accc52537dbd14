//! Errors of the pipeline: bad input (the user's files or config; exit code 2) or a failure of
//! the job itself (exit code 1). Every message names the file or the stage.

use gluemap_core::plugin::PluginError;

#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// The configuration or an input it names is unusable.
    #[error("{0}")]
    BadInput(String),
    #[error(transparent)]
    Plugin(#[from] PluginError),
    /// A stage could not do its job.
    #[error("{stage}: {message}")]
    Failed { stage: &'static str, message: String },
}

impl PipelineError {
    /// Whether the error is the user's input (exit code 2) rather than a failure (exit code 1).
    pub fn is_bad_input(&self) -> bool {
        matches!(self, Self::BadInput(_) | Self::Plugin(_))
    }

    pub fn bad(message: impl Into<String>) -> Self {
        Self::BadInput(message.into())
    }

    pub fn failed(stage: &'static str, message: impl std::fmt::Display) -> Self {
        Self::Failed { stage, message: message.to_string() }
    }
}

/// Shorthand for mapping library errors into pipeline errors.
pub trait ResultExt<T> {
    /// The error is the user's input.
    fn bad_input(self) -> Result<T, PipelineError>;
    /// The error is a failure of `stage`.
    fn failed_in(self, stage: &'static str) -> Result<T, PipelineError>;
}

impl<T, E: std::fmt::Display> ResultExt<T> for Result<T, E> {
    fn bad_input(self) -> Result<T, PipelineError> {
        self.map_err(|e| PipelineError::BadInput(e.to_string()))
    }
    fn failed_in(self, stage: &'static str) -> Result<T, PipelineError> {
        self.map_err(|e| PipelineError::failed(stage, e))
    }
}
