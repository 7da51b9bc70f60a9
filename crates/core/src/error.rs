//! The error type of `vigil-core`.

/// Errors of `vigil-core`. Every variant carries the values that caused it.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A flat buffer does not have the length its declared shape needs.
    #[error("{what}: expected {expected} values for shape {shape:?}, got {actual}")]
    ShapeMismatch {
        /// What was being built, e.g. "action chunk".
        what: &'static str,
        /// The declared shape.
        shape: Vec<usize>,
        /// The number of values the shape needs.
        expected: usize,
        /// The number of values given.
        actual: usize,
    },
    /// A value is outside the range its field allows.
    #[error("{field} = {value} is out of range ({allowed})")]
    OutOfRange {
        /// The field, e.g. `action[0]`.
        field: String,
        /// The offending value, formatted.
        value: String,
        /// What is allowed, e.g. "finite, in [0, 512]".
        allowed: String,
    },
    /// `step` was called on an environment that has not been reset, or whose episode is over.
    #[error("step called {reason}; call reset first")]
    NotReady {
        /// Why the environment cannot step.
        reason: &'static str,
    },
}

/// `Result` with [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;
