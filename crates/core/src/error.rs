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
    /// A baseline measured in the same run (a Python reference script) failed.
    #[error("baseline `{command}`: {reason}")]
    Baseline {
        /// The command line.
        command: String,
        /// What went wrong.
        reason: String,
    },
}

/// `Result` with [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Displays an error followed by each of its causes (`error: cause: cause`), each once: vigil's errors
/// name their own context and pass the underlying error as [`std::error::Error::source`], never both.
/// Use it where an error is shown to a person without `anyhow`'s `{:#}` (e.g. a validation report).
///
/// ```
/// let io = std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
/// let err = vigil_core::Error::Baseline { command: "python x.py".into(), reason: "failed".into() };
/// assert_eq!(vigil_core::ErrorChain(&err).to_string(), "baseline `python x.py`: failed");
/// assert_eq!(vigil_core::ErrorChain(&io).to_string(), "no such file");
/// ```
#[derive(Debug, Clone, Copy)]
pub struct ErrorChain<'a>(pub &'a (dyn std::error::Error + 'static));

impl std::fmt::Display for ErrorChain<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.0)?;
        let mut cause = self.0.source();
        while let Some(c) = cause {
            write!(f, ": {c}")?;
            cause = c.source();
        }
        Ok(())
    }
}
