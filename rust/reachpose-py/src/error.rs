//! The one place where errors become Python exceptions.
//!
//! Every engine error keeps the engine's own message (it already names the field, dof or
//! target at fault). The exception classes form a small hierarchy under `ValueError`, so
//! callers may catch `ValueError` as the contract promises, or tell a bad model file
//! (`ModelError`) from a bad solve request (`SolveError`):
//!
//! ```text
//! ValueError
//! └── reachpose.ReachposeError      bad input the bindings themselves reject
//!     ├── reachpose.ModelError      reachpose::ModelError (model files, built-in names)
//!     └── reachpose.SolveError      reachpose::SolveError (targets, initial posture, ...)
//! ```
//!
//! Reading a model file that does not exist is an `OSError` (`FileNotFoundError`), as
//! for any other Python file API.

use pyo3::exceptions::{
    PyFileExistsError, PyFileNotFoundError, PyOSError, PyPermissionError, PyRuntimeError,
    PyValueError,
};
use pyo3::{PyErr, create_exception};

create_exception!(
    reachpose,
    ReachposeError,
    PyValueError,
    "Bad input to reachpose: the message names what is at fault."
);
create_exception!(
    reachpose,
    ModelError,
    ReachposeError,
    "A model file or built-in model name the engine rejects."
);
create_exception!(
    reachpose,
    SolveError,
    ReachposeError,
    "A solve request the engine rejects (targets, initial posture, locked dofs, tolerance)."
);

/// Everything a binding call can fail with; converted to a Python exception at the
/// boundary by `From<Error> for PyErr`.
#[derive(Debug)]
pub enum Error {
    /// The engine rejected a model.
    Model(reachpose::ModelError),
    /// The engine rejected the model file at `path`.
    ModelFile {
        path: String,
        error: reachpose::ModelError,
    },
    /// The engine rejected a solve request.
    Solve(reachpose::SolveError),
    /// The bindings rejected an argument before calling the engine.
    Input(String),
    /// A model file could not be read.
    Io {
        path: String,
        source: std::io::Error,
    },
    /// An output file exists and the caller did not ask to overwrite it.
    Exists(String),
    /// An output file could not be written, or an export failed.
    Write { path: String, message: String },
    /// A worker thread pool could not be started.
    Threads(String),
    /// An exception raised by Python code the bindings called (numpy, an `__index__`...).
    Python(PyErr),
}

pub type Result<T> = std::result::Result<T, Error>;

/// An argument the bindings reject, with a message saying what is wrong.
pub fn input_error(message: impl Into<String>) -> Error {
    Error::Input(message.into())
}

impl From<reachpose::ModelError> for Error {
    fn from(error: reachpose::ModelError) -> Self {
        Error::Model(error)
    }
}

impl From<reachpose::SolveError> for Error {
    fn from(error: reachpose::SolveError) -> Self {
        Error::Solve(error)
    }
}

impl From<PyErr> for Error {
    fn from(error: PyErr) -> Self {
        Error::Python(error)
    }
}

impl From<Error> for PyErr {
    fn from(error: Error) -> Self {
        match error {
            Error::Model(error) => ModelError::new_err(error.to_string()),
            Error::ModelFile { path, error } => ModelError::new_err(format!("{path}: {error}")),
            Error::Solve(error) => SolveError::new_err(error.to_string()),
            Error::Input(message) => ReachposeError::new_err(message),
            Error::Io { path, source } => {
                let message = format!("cannot read model file {path:?}: {source}");
                match source.kind() {
                    std::io::ErrorKind::NotFound => PyFileNotFoundError::new_err(message),
                    std::io::ErrorKind::PermissionDenied => PyPermissionError::new_err(message),
                    _ => PyOSError::new_err(message),
                }
            }
            Error::Exists(path) => PyFileExistsError::new_err(format!(
                "{path} exists; pass overwrite=True to replace it"
            )),
            Error::Write { path, message } => {
                PyOSError::new_err(format!("cannot write {path}: {message}"))
            }
            Error::Threads(message) => PyRuntimeError::new_err(message),
            Error::Python(error) => error,
        }
    }
}
