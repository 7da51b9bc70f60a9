//! Neural networks of vigil: small, CPU-first, hand-written where a general framework is slow.
//!
//! - [`unet::ConditionalUnet1D`] (config [`unet::UnetConfig`]): diffusion policy's 1-D temporal U-Net,
//!   forward and backward, its values in a [`params::ParamSet`] (PyTorch names and layouts on disk).
//! - [`mlp::Mlp`] (config [`mlp::MlpConfig`]): ReLU MLPs and ensembles of them (`[B, in] -> [H, B, out]`,
//!   every head in one call), forward and backward (parameters and input), for the skill library's
//!   Q-ensembles, actors and dynamics; PyTorch names and layouts on disk.
//! - [`scheduler::NoiseSchedule`] (config [`scheduler::ScheduleConfig`]): the DDPM noise schedule and
//!   the DDPM / DDIM reverse steps ([`scheduler::Sampler`]).
//! - [`optim::AdamW`], [`optim::CosineSchedule`], [`optim::Ema`]: training utilities whose state is
//!   plain data, so that checkpoints resume exactly.
//! - [`normalizer::RangeNormalizer`]: per-dimension affine maps to `[-1, 1]`, fitted on data.
//! - [`ops`]: the channels-last kernels (im2col convolutions, GroupNorm, Mish) they are built from;
//!   [`fused`]: the U-Net's `GroupNorm -> Mish -> FiLM` in one vectorised pass, forward and backward.
//! - [`peak::fma_peak`]: the CPU's measured FMA peak, what benchmarks compare their GFLOP/s with.

use std::path::{Path, PathBuf};

pub mod fused;
pub mod mlp;
pub mod normalizer;
pub mod ops;
pub mod optim;
pub mod params;
pub mod peak;
pub mod scheduler;
mod scratch;
pub mod unet;

/// Errors of this crate.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum NnError {
    /// Reading or writing a file failed.
    #[error("{path}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A safetensors file could not be parsed or written.
    #[error("{path}: invalid safetensors file: {message}")]
    Safetensors {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// A checkpoint lacks a tensor the model needs.
    #[error("{file}: tensor {name} is missing (does the config beside it match the weights?)")]
    MissingTensor {
        /// The file.
        file: PathBuf,
        /// The tensor.
        name: String,
    },
    /// A checkpoint holds a tensor the model does not have (it was written for another config).
    #[error("{file}: unexpected tensor {name} (does the config beside it match the weights?)")]
    UnexpectedTensor {
        /// The file.
        file: PathBuf,
        /// The tensor.
        name: String,
    },
    /// A tensor or buffer has the wrong shape.
    #[error("{what}: expected shape {expected:?}, found {actual:?}")]
    Shape {
        /// Which tensor.
        what: String,
        /// Expected shape.
        expected: Vec<usize>,
        /// Actual shape.
        actual: Vec<usize>,
    },
    /// A configuration value is invalid.
    #[error("invalid config: {field} = {value}: {reason}")]
    InvalidConfig {
        /// The config field (e.g. `kernel_size`).
        field: &'static str,
        /// Its value.
        value: String,
        /// What is wrong with it.
        reason: String,
    },
    /// An input buffer of a forward or backward pass has the wrong length for the batch.
    #[error("{what} has {actual} values, expected {expected} ({layout})")]
    InputLength {
        /// Which input (`sample`, `timesteps`, `global_cond`).
        what: &'static str,
        /// Its length.
        actual: usize,
        /// The length the batch needs.
        expected: usize,
        /// How the expected length is made (e.g. `B*T*A = 4*16*2`).
        layout: String,
    },
}

/// The result type of this crate.
pub type Result<T, E = NnError> = std::result::Result<T, E>;

impl NnError {
    pub(crate) fn config(
        field: &'static str,
        value: impl std::fmt::Display,
        reason: impl Into<String>,
    ) -> Self {
        Self::InvalidConfig {
            field,
            value: value.to_string(),
            reason: reason.into(),
        }
    }
}

/// Writes `bytes` to `path` atomically ([`vigil_core::fs::write_atomic`]: temporary file, sync, rename).
///
/// # Errors
/// [`NnError::Io`] naming the path.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), NnError> {
    vigil_core::fs::write_atomic(path, bytes).map_err(|source| NnError::Io {
        path: path.to_path_buf(),
        source,
    })
}
