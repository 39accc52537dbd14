//! The package's exceptions: `gluemap.InputError` for the user's input (a file that is not
//! what it should be, a bad option; the CLI's exit code 2) and `gluemap.GluemapError`, its
//! base, for failures of the job itself (exit code 1).

use pyo3::create_exception;
use pyo3::exceptions::PyException;
use pyo3::PyErr;

create_exception!(gluemap, GluemapError, PyException, "A gluemap operation failed.");
create_exception!(
    gluemap,
    InputError,
    GluemapError,
    "The input (a file, a folder, an option) is unusable; the message names it."
);

/// The user's input is at fault.
pub fn input(message: impl std::fmt::Display) -> PyErr {
    InputError::new_err(message.to_string())
}

/// The job failed.
pub fn failure(message: impl std::fmt::Display) -> PyErr {
    GluemapError::new_err(message.to_string())
}
