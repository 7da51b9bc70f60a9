//! STAP (thesis ch. 4, app. B): plan the parameters of a skill sequence so that the product of the
//! skills' learned Q-values along the learned dynamics' predictions is as high as possible.
//!
//! # Brief overview
//! - [`SkillLibrary`] ([`library`]): the trained skill models a plan uses (`vigil skills train`'s
//!   output, e.g. `models/table-skills`).
//! - [`layout`]: the planner's world vector (every object's row in one fixed order) and each step's
//!   view of it as the 96-D policy state the skill was trained on.
//! - [`Problem`] ([`objective`]): one skeleton from one true state; [`Problem::evaluate`] scores a
//!   batch of candidates `[N, T, 4]` (product over steps of the min over Q heads, or an uncertainty
//!   mode's score, [`UqMode`]), exactly pruned for a search that keeps the `k` best.
//! - [`Planner`] ([`planner`]): random / policy shooting, random / policy CEM, greedy and the
//!   simulator oracle, built by name from a serde [`PlannerConfig`].
//! - [`run`]: an episode in the simulator (plan, execute, open or closed loop) and a task's figures
//!   over many instances ([`run::TaskReport`]).
//! - [`tamp`]: the symbolic layer of TAMP: skeletons reaching a goal, by breadth-first search over
//!   the table domain's PDDL (`crates/plan/pddl/table.pddl`); [`run::Runner::tamp`] plans each with
//!   STAP and executes the one with the highest predicted success.
//! - [`PlanError`]: this crate's one error enum.
//!
//! Planners never call the simulator's symbolic validity checks; only the oracle simulates.
#![warn(missing_docs)]

pub mod bench;
pub mod layout;
pub mod library;
pub mod objective;
pub mod planner;
pub mod run;
pub mod tamp;

pub use library::SkillLibrary;
pub use objective::{Evaluation, Problem, StepScore, UqMode};
pub use planner::{Method, Plan, Planner, PlannerConfig};

/// Errors of `vigil-plan`; every variant names the value at fault.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PlanError {
    /// A skeleton that does not fit the scene or the library.
    #[error("skeleton step {step} `{call}`: {reason}")]
    Skeleton {
        /// The step index.
        step: usize,
        /// The call.
        call: String,
        /// What is wrong.
        reason: String,
    },
    /// A planner setting out of range.
    #[error("planner field `{field}` = {value}: {reason}")]
    InvalidConfig {
        /// The field.
        field: &'static str,
        /// Its value.
        value: String,
        /// What is allowed.
        reason: String,
    },
    /// A skill-library error (missing or corrupted model files, an unknown skill).
    #[error(transparent)]
    Skill(#[from] vigil_skills::SkillError),
    /// The PDDL domain or a goal for it.
    #[error("PDDL: {reason}")]
    Pddl {
        /// What is wrong.
        reason: String,
    },
    /// A table-domain error (task, sampler, primitive syntax).
    #[error(transparent)]
    Env(#[from] vigil_envs::EnvError),
}

impl From<vigil_nn::NnError> for PlanError {
    fn from(e: vigil_nn::NnError) -> Self {
        Self::Skill(vigil_skills::SkillError::Nn(e))
    }
}

/// The result type of this crate.
pub type Result<T, E = PlanError> = std::result::Result<T, E>;
