//! Simulated domains of vigil.
//!
//! # Brief overview
//! - [`pusht`]: the PushT domain on rapier2d, faithful to gym-pusht 0.1.8 (physics, coverage, resets drawn
//!   exactly as gym-pusht draws them), with observations ([`pusht::PushTObs`]: state, keypoints, optional
//!   96 x 96 image), a renderer, named out-of-distribution [`pusht::Variation`]s and a scripted expert.
//! - [`table`]: the table domain of STAP and Text2Motion on rapier3d: [`table::TableState`] (plain data),
//!   the Pick / Place / Pull / Push [`table::Primitive`]s with the reference success rules, predicates,
//!   the 96-D policy state, a seeded scene sampler and the 16 evaluation tasks.
//! - [`EnvError`] is this crate's one error enum.
//!
//! ```
//! use vigil_core::Env as _;
//! use vigil_envs::pusht::{PushTConfig, PushTEnv};
//!
//! let mut env = PushTEnv::new(PushTConfig::default());
//! let obs = env.reset(0);
//! // Push towards the block for one control step (10 physics substeps at 100 Hz).
//! let step = env.step(&[obs.state[2], obs.state[3]]).unwrap();
//! assert!((0.0..=1.0).contains(&step.reward));
//! ```
#![warn(missing_docs)]

pub mod pusht;
pub mod table;

/// Errors of `vigil-envs`. Every variant carries the offending values.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EnvError {
    /// An action has the wrong length or a non-finite value.
    #[error("action {action:?} is invalid: {reason}")]
    InvalidAction {
        /// The action as given.
        action: Vec<f64>,
        /// What is wrong with it.
        reason: &'static str,
    },
    /// A state vector has the wrong length or a non-finite value.
    #[error("{field} = {value:?} is invalid: {reason}")]
    InvalidState {
        /// Which field (e.g. "initial_state").
        field: &'static str,
        /// The value as given.
        value: Vec<f64>,
        /// What is wrong with it.
        reason: &'static str,
    },
    /// `step` before `reset`.
    #[error("step called before reset")]
    NotReset,
    /// An unknown variation name.
    #[error("unknown variation `{name}` (known: {known})")]
    UnknownVariation {
        /// The name given.
        name: String,
        /// The known names.
        known: String,
    },
    /// A config value out of its range.
    #[error("config field `{field}` = {value} is invalid: {reason}")]
    InvalidConfig {
        /// The field.
        field: &'static str,
        /// The value, formatted.
        value: String,
        /// What is allowed.
        reason: &'static str,
    },
    /// Reading or writing a file (a task file, a GIF, a PNG) failed.
    #[error("{}", path.display())]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A symbolic specification (proposition, plan, task) is malformed or names unknown things.
    #[error("`{what}`: {reason}")]
    InvalidSpec {
        /// The text as given.
        what: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The scene sampler found no scene satisfying a specification.
    #[error("no scene satisfies [{spec}] after {tries} tries")]
    Unsatisfiable {
        /// The specification, joined.
        spec: String,
        /// How many whole-scene attempts were made.
        tries: usize,
    },
    /// An action value outside `[-1, 1]` (or not finite) for a table-domain primitive.
    #[error("{field} = {value} is outside [-1, 1] (primitive `{primitive}`)")]
    ActionOutOfRange {
        /// Which value, e.g. `actions[0][2]` or `action[2]`.
        field: String,
        /// The value as given.
        value: f64,
        /// The primitive it was meant for.
        primitive: String,
    },
    /// Generating a held state: no pick of the object succeeded.
    #[error("no pick of `{object}` succeeded in {tries} tries (scene seeds from {seed})")]
    PickFailed {
        /// The object to hold.
        object: String,
        /// Picks tried in all.
        tries: usize,
        /// The first scene seed.
        seed: u64,
    },
    /// A task file is malformed.
    #[error("{file}: field `{field}` = {value}: {reason}")]
    InvalidTask {
        /// The file (or the embedded task's name).
        file: String,
        /// The field.
        field: String,
        /// The value, formatted.
        value: String,
        /// What is wrong.
        reason: String,
    },
    /// Encoding an image failed.
    #[error("encoding {what}: {reason}")]
    Encode {
        /// What was being encoded.
        what: &'static str,
        /// The encoder's message.
        reason: String,
    },
    /// A core error (e.g. a benchmark's baseline script failed).
    #[error(transparent)]
    Core(#[from] vigil_core::Error),
}

/// `Result` with [`EnvError`].
pub type Result<T, E = EnvError> = std::result::Result<T, E>;
