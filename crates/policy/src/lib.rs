//! Policies of vigil.
//!
//! - [`diffusion::DiffusionPolicy`] (config [`diffusion::DiffusionPolicyConfig`]): the diffusion
//!   policy over action chunks, batched sampling with DDPM or DDIM, and what the baseline failure
//!   detectors need from it (DDPM loss of given chunks, reconstruction from a partial noising, the
//!   observation embedding). Its time convention (which predicted actions are executed) is in the
//!   module docs.
//! - [`train::train`] (config [`train::TrainConfig`]): resumable training on a demonstration dataset.
//!   [`train::write_loss_plot`] draws its `loss.csv`.
//! - [`mod@bench`]: the diffusion policy's sampling and training throughput against PyTorch (`vigil bench dp`).
//! - [`runner::run_receding_horizon`]: the receding-horizon runner over any [`vigil_core::Env`] and
//!   any [`vigil_core::ChunkPolicy`] (the diffusion policy implements it; [`diffusion::WithSampler`]
//!   overrides its sampler), with an [`runner::EnvAdapter`] for observation features and actions and a
//!   [`vigil_core::RolloutObserver`] (monitor, recorder, GIF writer) in the loop.
//! - [`rollout`]: PushT rollouts on that runner ([`rollout::rollout_pusht`],
//!   [`rollout::rollout_pusht_with`] an observer), recorded by [`rollout::PushTRecorder`] into a
//!   [`rollout::PushTRollout`]: the executed chunk, a batch of `B` sampled chunks, the observation and
//!   frame at every inference step; [`rollout::rollout_buffer`] turns it into a dataset episode.
//! - [`episodes::run_episodes`]: many seeded PushT rollouts in parallel, each with the observer an
//!   [`episodes::ObserverFactory`] gives it (Sentinel live, in the CLI), and their
//!   [`episodes::EvalSummary`].
//! - [`collect`]: resumable parallel collection of scripted-expert demonstrations
//!   ([`collect::collect`]), the expert's evaluation, replaying a recorded episode into a GIF.
//! - [`schema`]: the PushT dataset schemas (demonstrations, rollouts) with the column names of
//!   [`vigil_data::columns`].
//! - [`lerobot`]: the diffusion policy both ways with LeRobot 0.4.4: [`lerobot::export_lerobot`] writes
//!   a LeRobot `pretrained_model` folder, [`lerobot::import_lerobot`] reads a state-based LeRobot
//!   diffusion policy (the tensor-name map, the observation split, the normaliser conversion).
//! - [`modes`]: the policy's multimodality at a mirror-symmetric state, open and closed loop.
//! - [`PolicyError`] is the one error enum of this crate.
//!
//! ```
//! use vigil_policy::rollout::RolloutOptions;
//!
//! // The success label comes from the options.
//! assert_eq!(
//!     RolloutOptions::default().success_criterion(),
//!     "coverage >= 0.9 within 300 steps"
//! );
//! ```

use std::path::PathBuf;

use vigil_core::BoxError;

pub mod bench;
pub mod collect;
pub mod diffusion;
pub mod episodes;
pub mod lerobot;
pub mod modes;
pub mod rollout;
pub mod runner;
pub mod schema;
pub mod train;

/// `Result` with [`PolicyError`].
pub type Result<T, E = PolicyError> = std::result::Result<T, E>;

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
    /// A LeRobot policy file holds a value vigil cannot take (policy type, image features, sampler,
    /// normalisation, ...).
    #[error("{path}: {field} = {value}: {reason}")]
    LeRobotField {
        /// The file.
        path: PathBuf,
        /// The field (a JSON path such as `input_features.observation.image`).
        field: String,
        /// Its value.
        value: String,
        /// What vigil needs instead.
        reason: String,
    },
    /// A LeRobot weights or statistics file lacks a tensor, has an unexpected one, or one of the
    /// wrong shape.
    #[error("{path}: tensor {name}: expected {expected}, found {actual}")]
    LeRobotTensor {
        /// The file.
        path: PathBuf,
        /// The tensor (LeRobot's name).
        name: String,
        /// What was expected (a shape).
        expected: String,
        /// What was found (a shape, `missing`, `unexpected`).
        actual: String,
    },
    /// A split of the observation into LeRobot's `observation.state` and
    /// `observation.environment_state` that does not fit.
    #[error("observation split: state dimensions {state:?} of a {obs_dim}-D observation: {reason}")]
    ObsSplit {
        /// The observation dimension.
        obs_dim: usize,
        /// The state dimensions asked for.
        state: Vec<usize>,
        /// What is wrong.
        reason: String,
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
    /// A plot could not be drawn or written.
    #[error(transparent)]
    Report(#[from] vigil_report::ReportError),
    /// The chunk policy failed to sample at an inference step.
    #[error("sampling the policy at env step {env_step}")]
    Sample {
        /// The environment step of the query.
        env_step: usize,
        /// The policy's error.
        #[source]
        source: BoxError,
    },
    /// The environment rejected a step of the runner.
    #[error("env step {env_step}")]
    EnvStep {
        /// Environment steps taken before the failed one.
        env_step: usize,
        /// The environment's error.
        #[source]
        source: BoxError,
    },
    /// An observer (or its factory) failed, e.g. a runtime monitor.
    #[error(transparent)]
    Observer(BoxError),
    /// One episode of a run failed.
    #[error("episode {index} (seed {seed})")]
    Episode {
        /// The episode's index in the run.
        index: usize,
        /// Its reset seed.
        seed: u64,
        /// What failed.
        #[source]
        source: Box<PolicyError>,
    },
    /// The worker threads could not start.
    #[error("starting worker threads")]
    ThreadPool(#[source] rayon::ThreadPoolBuildError),
    /// The output directory holds a staged collection and neither resume nor overwrite was asked for.
    #[error(
        "{staging} holds an unfinished collection: pass --resume to continue it or --overwrite to start over"
    )]
    CollectionUnfinished {
        /// The staging directory.
        staging: PathBuf,
    },
    /// A resumed collection was started with other settings.
    #[error(
        "{path}: the staged collection was started with {key} = {before}, this run has {key} = {now}; \
         resume with the same options or pass --overwrite"
    )]
    CollectionMismatch {
        /// The staged run file (`meta/vigil_run.json`).
        path: PathBuf,
        /// The differing setting.
        key: &'static str,
        /// Its value in the staged run (JSON).
        before: String,
        /// Its value in this run (JSON).
        now: String,
    },
}
