//! Text2Motion (thesis ch. 5, app. D): from a natural-language instruction to a skill plan whose
//! geometric feasibility STAP has verified, executed in the table domain.
//!
//! # Brief overview
//! - [`prompt`]: the prompts, built from the thesis appendix's 11 in-context examples (kept verbatim
//!   in `prompts/in_context_examples.txt`); every prompt shares one prefix, which the local model's
//!   prefix cache serves after the first call.
//! - [`pylit`]: a tolerant reader of the Python-literal lists an LLM answers with.
//! - [`goal`]: [`Goal`] (a disjunction of conjunctions of `on` / `under` / `inhand` propositions),
//!   [`goal::predict`] (an answer read into a goal, dropped alternatives recorded with their reason)
//!   and `F_sat` ([`Goal::satisfied`]) on a predicted scene.
//! - [`scene`]: names between the prompts (`red box`) and the scene (`red_box`), answers' calls read
//!   into [`vigil_envs::table::Primitive`]s.
//! - [`propose`]: the [`Proposer`] trait; [`LlmProposer`] over any
//!   [`vigil_models::LanguageModel`] (the embedded SmolLM2 or an OpenAI-compatible server) and
//!   [`ScriptedProposer`], the symbolic TAMP planner as a control.
//! - [`rank`] (beyond the thesis): answers ranked instead of generated: goals decoded over the
//!   grammar of propositions, next skills as the top `K` of every grounded call
//!   ([`AnswerMode::Rank`] in [`LlmSettings`]).
//! - [`planner`]: shooting, greedy search, the hybrid Text2Motion and the stop-scoring ablation
//!   ([`planner::plan_ahead`]), each candidate verified by STAP ([`planner::Feasibility`]);
//!   [`T2mConfig`] holds `K`, `d_max`, `beta` and STAP's budget.
//! - [`run`]: episodes ([`run::T2mRunner`]): goal prediction, planning, closed-loop execution in the
//!   simulator, and the myopic baselines SayCan-GS and InnerMono-GS; outcomes against the task's
//!   true goal, subgoal completion, LLM / STAP / simulator time; per-task reports.
//! - [`LanguageError`]: this crate's one error enum. Everything an LLM answers (garbage, an empty
//!   answer, unknown objects, a goal that never holds) is an *outcome*, recorded in the episode;
//!   errors are the model's or server's failures and bad settings.
#![warn(missing_docs)]

pub mod goal;
pub mod planner;
pub mod prompt;
pub mod propose;
pub mod pylit;
pub mod rank;
pub mod run;
pub mod scene;

pub use goal::{Goal, GoalPrediction};
pub use planner::{Method, T2mConfig};
pub use propose::{AnswerMode, LlmProposer, LlmSettings, Proposer, ScriptedProposer};
pub use run::{Outcome, T2mEpisode, T2mReport, T2mRunner};

/// Errors of `vigil-language`; every variant names the value at fault.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LanguageError {
    /// The language model or its server failed.
    #[error("language model ({query}): {source}")]
    Model {
        /// `generate` or `score`.
        query: &'static str,
        /// The model's error.
        source: vigil_models::ModelError,
    },
    /// A setting out of range.
    #[error("text2motion setting `{field}` = {value}: {reason}")]
    InvalidConfig {
        /// The field.
        field: &'static str,
        /// Its value.
        value: String,
        /// What is allowed.
        reason: String,
    },
    /// STAP, the skill library or the symbolic domain.
    #[error(transparent)]
    Plan(#[from] vigil_plan::PlanError),
    /// The table domain.
    #[error(transparent)]
    Env(#[from] vigil_envs::EnvError),
}

/// The result type of this crate.
pub type Result<T> = std::result::Result<T, LanguageError>;
