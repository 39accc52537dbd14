//! Errors of the command line, each with its exit code (1 failure, 2 bad usage or bad input).

use std::fmt;

pub struct CliError {
    code: u8,
    error: anyhow::Error,
}

impl CliError {
    /// Bad usage or bad input: exit code 2.
    pub fn input(error: impl Into<anyhow::Error>) -> Self {
        Self { code: 2, error: error.into() }
    }

    pub fn usage(message: &str) -> Self {
        Self { code: 2, error: anyhow::anyhow!(message.to_string()) }
    }

    /// The job could not be done: exit code 1.
    pub fn failure(error: impl Into<anyhow::Error>) -> Self {
        Self { code: 1, error: error.into() }
    }

    pub fn code(&self) -> u8 {
        self.code
    }
}

impl fmt::Display for CliError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if f.alternate() {
            write!(f, "{:#}", self.error)
        } else {
            write!(f, "{}", self.error)
        }
    }
}

/// Shorthand: map any error into a bad-input CliError.
pub trait InputContext<T> {
    fn bad_input(self) -> Result<T, CliError>;
    fn failed(self) -> Result<T, CliError>;
}

impl<T, E: Into<anyhow::Error>> InputContext<T> for Result<T, E> {
    fn bad_input(self) -> Result<T, CliError> {
        self.map_err(CliError::input)
    }
    fn failed(self) -> Result<T, CliError> {
        self.map_err(CliError::failure)
    }
}
