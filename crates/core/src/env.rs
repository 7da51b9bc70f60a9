//! The environment trait.

/// What [`Env::step`] returns.
#[derive(Debug, Clone, PartialEq)]
pub struct Step<O, I> {
    /// The observation after the action.
    pub obs: O,
    /// The reward of this step.
    pub reward: f64,
    /// The episode ended inside the task (success, or a terminal failure).
    pub terminated: bool,
    /// The episode was cut off from outside the task (the step limit).
    pub truncated: bool,
    /// Extra diagnostics (e.g. PushT's coverage).
    pub info: I,
}

impl<O, I> Step<O, I> {
    /// The episode is over, for either reason.
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// A seeded, simulated environment.
///
/// The same seed gives the same episode on the same machine. The episode length comes from the
/// environment's config ([`Env::max_episode_steps`]); after that many steps, `step` returns
/// `truncated = true`.
pub trait Env {
    /// The observation type.
    type Obs;
    /// The action type.
    type Action: ?Sized;
    /// Per-step diagnostics.
    type Info;
    /// The error type of a step (bad action values, simulator failure).
    type Error: std::error::Error + Send + Sync + 'static;

    /// Starts a new episode drawn from `seed` and returns its first observation.
    fn reset(&mut self, seed: u64) -> Self::Obs;

    /// Applies one action.
    ///
    /// # Errors
    /// When the action is malformed (wrong length, not finite) or the episode has not been reset.
    fn step(&mut self, action: &Self::Action) -> Result<Step<Self::Obs, Self::Info>, Self::Error>;

    /// The step limit of an episode (from config).
    fn max_episode_steps(&self) -> usize;

    /// Steps taken since the last reset.
    fn elapsed_steps(&self) -> usize;

    /// Control frequency, for timestamps.
    fn control_hz(&self) -> f64 {
        10.0
    }
}
