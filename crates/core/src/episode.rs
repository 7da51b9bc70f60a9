//! Recorded episodes.

use serde::{Deserialize, Serialize};

/// How an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EpisodeOutcome {
    /// The task's success condition held.
    Success,
    /// The step limit was reached without success.
    Timeout,
    /// The environment terminated without success.
    Failure,
}

/// One recorded rollout: per-step observations (`obs[t]` is seen before `actions[t]`), actions and rewards.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode<O, A> {
    /// The reset seed.
    pub seed: u64,
    /// Observations, one per step, taken before the action of that step.
    pub observations: Vec<O>,
    /// Actions, one per step.
    pub actions: Vec<A>,
    /// Reward after each action.
    pub rewards: Vec<f64>,
    /// How it ended.
    pub outcome: EpisodeOutcome,
}

impl<O, A> Episode<O, A> {
    /// Number of steps.
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    /// No step was taken.
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }

    /// The episode succeeded.
    pub fn success(&self) -> bool {
        self.outcome == EpisodeOutcome::Success
    }

    /// The largest reward reached (`-inf` for an empty episode).
    pub fn max_reward(&self) -> f64 {
        self.rewards
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max)
    }
}
