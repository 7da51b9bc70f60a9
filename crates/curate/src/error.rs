//! The one error enum of `vigil-curate`.

use std::path::PathBuf;

/// Everything that can go wrong while featurising, scoring or curating. Each variant names the file,
/// field and value it is about.
#[derive(Debug, thiserror::Error)]
pub enum CurateError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A file's content is not what vigil wrote (or what the format says).
    #[error("{path}: {field} = {value}: {reason}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The field or part of the file.
        field: String,
        /// The offending value.
        value: String,
        /// Why it is rejected.
        reason: String,
    },
    /// Two inputs that must belong together do not (another policy, another demo set, another
    /// projection).
    #[error("{path}: {field} is {found}, expected {expected}")]
    Mismatch {
        /// The file that disagrees.
        path: PathBuf,
        /// What was compared.
        field: String,
        /// What the file holds.
        found: String,
        /// What the other input says.
        expected: String,
    },
    /// A featurisation is not complete yet: some chunks of rows are missing.
    #[error(
        "{dir}: featurisation incomplete: set `{set}` lacks {missing} of {total} chunks (first: {first}); run `vigil curate featurize` again with the same arguments (it resumes)"
    )]
    Incomplete {
        /// The features directory.
        dir: PathBuf,
        /// The set.
        set: String,
        /// Missing chunks.
        missing: usize,
        /// Chunks in all.
        total: usize,
        /// The first missing chunk's file.
        first: String,
    },
    /// A gradient or feature that is NaN or infinite.
    #[error("set `{set}`, episode {episode}, sample {sample}: {what} is not finite ({value})")]
    NonFinite {
        /// The set.
        set: String,
        /// The episode index in its dataset.
        episode: usize,
        /// The sample within the episode.
        sample: usize,
        /// What was not finite.
        what: String,
        /// The value.
        value: f32,
    },
    /// A bad argument (not about a file).
    #[error("{name} = {value}: {reason}")]
    Argument {
        /// The argument.
        name: String,
        /// Its value.
        value: String,
        /// Why it is rejected.
        reason: String,
    },
    /// The kernel `X^T X + lambda I` is not positive definite.
    #[error(
        "the kernel X^T X + {lambda} I of {rows} training rows in {dim} dimensions is not positive definite: raise --lambda (or the number of training samples: with lambda 0 it needs at least as many rows as dimensions)"
    )]
    Singular {
        /// The ridge.
        lambda: f64,
        /// Training rows.
        rows: usize,
        /// Feature dimension.
        dim: usize,
    },
    /// The model failed to give a gradient.
    #[error("set `{set}`, episode {episode}, sample {sample}: the model's gradient failed")]
    Model {
        /// The set.
        set: String,
        /// The episode.
        episode: usize,
        /// The sample.
        sample: usize,
        /// The model's error.
        source: vigil_core::BoxError,
    },
    /// A dataset error.
    #[error(transparent)]
    Data(#[from] vigil_data::DataError),
}

impl CurateError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }
}

/// `Result` with [`CurateError`].
pub type Result<T> = std::result::Result<T, CurateError>;
