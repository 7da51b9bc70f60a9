//! Policies of vigil.
//!
//! - [`diffusion::DiffusionPolicy`] (config [`diffusion::DiffusionPolicyConfig`]): the diffusion
//!   policy over action chunks, batched sampling with DDPM or DDIM, and what the baseline failure
//!   detectors need from it (DDPM loss of given chunks, reconstruction from a partial noising, the
//!   observation embedding). Its time convention (which predicted actions are executed) is in the
//!   module docs.
//! - [`train::train`] (config [`train::TrainConfig`]): resumable training on a demonstration dataset.
//! - [`bench`]: the diffusion policy's sampling and training throughput against PyTorch (`vigil bench dp`).
//! - [`rollout`]: the receding-horizon runner on PushT, recording the executed chunk, a batch of `B`
//!   sampled chunks, the observation and frame at every inference step.

use std::path::PathBuf;

pub mod bench;
pub mod diffusion;
pub mod rollout;
pub mod train;

/// Errors of this crate.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PolicyError {
    /// Reading or writing a file failed.
    #[error("{path}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A config or state file could not be parsed or is inconsistent.
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// What is wrong, naming the field.
        message: String,
    },
    /// An inconsistent configuration.
    #[error("invalid config: {0}")]
    Config(String),
    /// A buffer of the wrong size.
    #[error("{what}: expected {expected} values, got {actual}")]
    Shape {
        /// Which input.
        what: String,
        /// Expected size.
        expected: usize,
        /// Actual size.
        actual: usize,
    },
    /// A dataset lacks what training needs.
    #[error("{path}: {message}")]
    Dataset {
        /// The dataset directory.
        path: PathBuf,
        /// What is missing.
        message: String,
    },
    /// The output directory holds a checkpoint of a different config.
    #[error(
        "{path}: cannot resume, the checkpoint was trained with a different config ({message}); pass --overwrite to start again"
    )]
    ResumeMismatch {
        /// The saved config.
        path: PathBuf,
        /// The differing fields.
        message: String,
    },
    /// The loss became NaN or infinite.
    #[error("training diverged at step {step} (loss {loss})")]
    Diverged {
        /// The step.
        step: u64,
        /// The loss.
        loss: f32,
    },
    /// A network or checkpoint error.
    #[error(transparent)]
    Nn(#[from] vigil_nn::NnError),
    /// A dataset error.
    #[error(transparent)]
    Data(#[from] vigil_data::DataError),
    /// A core type error.
    #[error(transparent)]
    Core(#[from] vigil_core::Error),
    /// An environment error.
    #[error(transparent)]
    Env(#[from] vigil_envs::EnvError),
}

/// The result type of this crate.
pub type Result<T, E = PolicyError> = std::result::Result<T, E>;
