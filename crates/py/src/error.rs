//! The crate's error type and the Python exception each error becomes.
//!
//! A library error is shown with its whole cause chain ([`vigil_core::ErrorChain`]), so the Python
//! message names the file, field and value exactly as the Rust error does. I/O failures become `OSError`
//! (`FileNotFoundError` when the file is missing), everything the caller can fix in its arguments
//! `ValueError`, misuse of an object's state (stepping an environment before `reset`) `RuntimeError`.

use std::fmt::Display;

use pyo3::PyErr;
use pyo3::exceptions::{PyFileNotFoundError, PyOSError, PyRuntimeError, PyValueError};
use vigil_core::ErrorChain;

/// Errors raised by the bindings themselves (the libraries' errors pass through [`monitor()`],
/// [`data()`] and [`env()`]).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BindingError {
    /// An argument has the wrong type, dtype, shape or layout, or holds a value it does not allow.
    #[error("{argument}: {reason}")]
    Argument {
        /// The argument, with the index inside it where one applies (`episodes[2][5]`).
        argument: String,
        /// What is wrong, with the value found.
        reason: String,
    },
    /// An index is out of range.
    #[error("{what} {index} out of range (len {len})")]
    Index {
        /// What is indexed, e.g. "environment".
        what: &'static str,
        /// The index given.
        index: usize,
        /// The number of items.
        len: usize,
    },
}

impl BindingError {
    /// An [`BindingError::Argument`].
    pub fn argument(argument: impl Into<String>, reason: impl Display) -> Self {
        Self::Argument {
            argument: argument.into(),
            reason: reason.to_string(),
        }
    }
}

impl From<BindingError> for PyErr {
    fn from(e: BindingError) -> Self {
        match e {
            BindingError::Argument { .. } => PyValueError::new_err(e.to_string()),
            BindingError::Index { .. } => pyo3::exceptions::PyIndexError::new_err(e.to_string()),
        }
    }
}

/// The I/O error at the bottom of `e`'s chain, if any.
fn io_kind(e: &(dyn std::error::Error + 'static)) -> Option<std::io::ErrorKind> {
    let mut cause: Option<&(dyn std::error::Error + 'static)> = Some(e);
    while let Some(c) = cause {
        if let Some(io) = c.downcast_ref::<std::io::Error>() {
            return Some(io.kind());
        }
        cause = c.source();
    }
    None
}

/// The exception for a library error: `OSError` (or `FileNotFoundError`) when an I/O error caused it,
/// else `ValueError`; the message is the whole chain.
fn library(e: &(dyn std::error::Error + 'static)) -> PyErr {
    let message = ErrorChain(e).to_string();
    match io_kind(e) {
        Some(std::io::ErrorKind::NotFound) => PyFileNotFoundError::new_err(message),
        Some(_) => PyOSError::new_err(message),
        None => PyValueError::new_err(message),
    }
}

/// A [`vigil_monitor::MonitorError`] as a Python exception.
pub fn monitor(e: &vigil_monitor::MonitorError) -> PyErr {
    library(e)
}

/// A [`vigil_data::DataError`] as a Python exception.
pub fn data(e: &vigil_data::DataError) -> PyErr {
    if matches!(e, vigil_data::DataError::MissingFile { .. }) {
        PyFileNotFoundError::new_err(ErrorChain(e).to_string())
    } else {
        library(e)
    }
}

/// A [`vigil_envs::EnvError`] as a Python exception: `RuntimeError` for a step before `reset`.
pub fn env(e: &vigil_envs::EnvError) -> PyErr {
    if matches!(e, vigil_envs::EnvError::NotReset) {
        PyRuntimeError::new_err(ErrorChain(e).to_string())
    } else {
        library(e)
    }
}

/// A [`vigil_models::ModelError`] as a Python exception.
pub fn models(e: &vigil_models::ModelError) -> PyErr {
    library(e)
}

/// An I/O error on `path` as `OSError` (`FileNotFoundError` when it is missing), naming the file.
pub fn io(path: &std::path::Path, e: &std::io::Error) -> PyErr {
    let message = format!("{}: {e}", path.display());
    if e.kind() == std::io::ErrorKind::NotFound {
        PyFileNotFoundError::new_err(message)
    } else {
        PyOSError::new_err(message)
    }
}
