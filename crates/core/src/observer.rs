//! Observer hooks of a receding-horizon rollout: what a runtime monitor, a recorder or a GIF writer sees.
//!
//! The runner (`vigil_policy::runner`) drives an episode and calls a [`RolloutObserver`] at four points:
//! 1. [`begin`](RolloutObserver::begin) after the reset, before the first query;
//! 2. [`before_execute`](RolloutObserver::before_execute) at every inference step, right after sampling
//!    and before any action of the chunk runs: it sees the environment step, the observation window, the
//!    chunk about to be executed and the extra batch `[B, h, A]` of sampled chunks, and the environment
//!    (to render the frame a VLM is shown);
//! 3. [`after_step`](RolloutObserver::after_step) after every environment step;
//! 4. [`finish`](RolloutObserver::finish) once, at the end.
//!
//! Every method has a default that does nothing and returns [`Flow::Continue`]; an observer implements
//! only what it needs. Returning [`Flow::Stop`] ends the episode: from `begin` before any query, from
//! `before_execute` before the chunk runs (e.g. to hand over to a human after an alarm), from
//! `after_step` after that step (e.g. on success). An observer that can fail keeps its error and returns
//! [`Flow::Stop`]; its owner reads the error after the run.
//!
//! Observers compose: `()` and `None` do nothing, `&mut O` and `Some(O)` forward, and a pair `(A, B)` calls `A` then `B`. A
//! query that `A` refuses does not reach `B` (the chunk never runs, so a recorder placed second records
//! only what was executed); every other hook reaches both.
//!
//! ```
//! use vigil_core::observer::{Flow, OnQuery, RolloutObserver as _};
//! # use vigil_core::{Env, Step};
//! # struct Dummy;
//! # impl Env for Dummy {
//! #     type Obs = f64; type Action = f64; type Info = (); type Error = vigil_core::Error;
//! #     fn reset(&mut self, _: u64) -> f64 { 0.0 }
//! #     fn step(&mut self, _: &f64) -> Result<Step<f64, ()>, vigil_core::Error> {
//! #         Err(vigil_core::Error::NotReady { reason: "in a doctest" })
//! #     }
//! #     fn max_episode_steps(&self) -> usize { 1 }
//! #     fn elapsed_steps(&self) -> usize { 0 }
//! # }
//! // Stop at the first query whose extra batch is empty.
//! let mut stop_without_samples = OnQuery(|q: &vigil_core::observer::Query<'_, Dummy>| {
//!     Flow::continue_if(q.batch > 0)
//! });
//! assert_eq!(stop_without_samples.begin(&Dummy, &0.0), Flow::Continue);
//! ```

use crate::{Env, Step};

/// Whether the episode goes on after a hook.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[must_use]
pub enum Flow {
    /// Go on.
    Continue,
    /// End the episode here.
    Stop,
}

impl Flow {
    /// [`Flow::Continue`] when `go_on`, else [`Flow::Stop`].
    pub fn continue_if(go_on: bool) -> Self {
        if go_on { Self::Continue } else { Self::Stop }
    }

    /// This is [`Flow::Stop`].
    pub fn is_stop(self) -> bool {
        self == Self::Stop
    }

    /// [`Flow::Stop`] when either is.
    pub fn and(self, other: Self) -> Self {
        if self.is_stop() || other.is_stop() {
            Self::Stop
        } else {
            Self::Continue
        }
    }
}

/// One inference step, after sampling and before execution.
///
/// # Shapes
/// - `obs_window`: `[n_obs, obs_dim]`
/// - `chunk`: `[h, A]`, the chunk about to be executed (sample 0)
/// - `samples`: `[B, h, A]`, the extra batch (empty when `B = 0`)
pub struct Query<'a, E: Env> {
    /// The environment, before any action of the chunk.
    pub env: &'a E,
    /// The current observation.
    pub obs: &'a E::Obs,
    /// Environment steps taken so far (the step at which the policy is queried).
    pub env_step: usize,
    /// Inference steps before this one.
    pub inference_step: usize,
    /// The observation window the policy conditioned on, `[n_obs, obs_dim]`.
    pub obs_window: &'a [f32],
    /// The chunk about to be executed, `[h, A]` (raw units).
    pub chunk: &'a [f32],
    /// The extra sampled chunks, `[B, h, A]` (raw units).
    pub samples: &'a [f32],
    /// `B`, the number of extra chunks.
    pub batch: usize,
}

/// One executed environment step.
pub struct Executed<'a, E: Env> {
    /// The environment, after the step.
    pub env: &'a E,
    /// Environment steps taken, this one included.
    pub env_steps: usize,
    /// Index of the executed action in its chunk.
    pub chunk_index: usize,
    /// The executed action, `[A]` (the policy's raw f32 values).
    pub action: &'a [f32],
    /// What the environment returned.
    pub step: &'a Step<E::Obs, E::Info>,
}

/// Why an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// An observer returned [`Flow::Stop`].
    Observer,
    /// The environment reported `terminated`.
    Terminated,
    /// The environment reported `truncated`.
    Truncated,
    /// The runner's step limit was reached.
    StepLimit,
}

/// How an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RolloutEnd {
    /// Environment steps taken.
    pub env_steps: usize,
    /// Inference steps whose chunk was (at least partly) executed.
    pub inference_steps: usize,
    /// Why it ended.
    pub reason: StopReason,
}

/// Hooks into a receding-horizon rollout (see the module docs). Every method defaults to doing nothing.
pub trait RolloutObserver<E: Env> {
    /// After the reset, before the first query.
    fn begin(&mut self, env: &E, obs: &E::Obs) -> Flow {
        let _ = (env, obs);
        Flow::Continue
    }

    /// After sampling, before any action of the chunk runs; [`Flow::Stop`] ends the episode before
    /// the chunk runs.
    fn before_execute(&mut self, query: &Query<'_, E>) -> Flow {
        let _ = query;
        Flow::Continue
    }

    /// After every environment step; [`Flow::Stop`] ends the episode after this step.
    fn after_step(&mut self, executed: &Executed<'_, E>) -> Flow {
        let _ = executed;
        Flow::Continue
    }

    /// Once, at the end of the episode.
    fn finish(&mut self, env: &E, end: &RolloutEnd) {
        let _ = (env, end);
    }
}

impl<E: Env> RolloutObserver<E> for () {}

impl<E: Env, O: RolloutObserver<E> + ?Sized> RolloutObserver<E> for &mut O {
    fn begin(&mut self, env: &E, obs: &E::Obs) -> Flow {
        (**self).begin(env, obs)
    }

    fn before_execute(&mut self, query: &Query<'_, E>) -> Flow {
        (**self).before_execute(query)
    }

    fn after_step(&mut self, executed: &Executed<'_, E>) -> Flow {
        (**self).after_step(executed)
    }

    fn finish(&mut self, env: &E, end: &RolloutEnd) {
        (**self).finish(env, end);
    }
}

/// `None` observes nothing.
impl<E: Env, O: RolloutObserver<E>> RolloutObserver<E> for Option<O> {
    fn begin(&mut self, env: &E, obs: &E::Obs) -> Flow {
        self.as_mut().map_or(Flow::Continue, |o| o.begin(env, obs))
    }

    fn before_execute(&mut self, query: &Query<'_, E>) -> Flow {
        self.as_mut()
            .map_or(Flow::Continue, |o| o.before_execute(query))
    }

    fn after_step(&mut self, executed: &Executed<'_, E>) -> Flow {
        self.as_mut()
            .map_or(Flow::Continue, |o| o.after_step(executed))
    }

    fn finish(&mut self, env: &E, end: &RolloutEnd) {
        if let Some(o) = self {
            o.finish(env, end);
        }
    }
}

/// `A` then `B`; a query `A` stops does not reach `B`.
impl<E: Env, A: RolloutObserver<E>, B: RolloutObserver<E>> RolloutObserver<E> for (A, B) {
    fn begin(&mut self, env: &E, obs: &E::Obs) -> Flow {
        let a = self.0.begin(env, obs);
        a.and(self.1.begin(env, obs))
    }

    fn before_execute(&mut self, query: &Query<'_, E>) -> Flow {
        match self.0.before_execute(query) {
            Flow::Stop => Flow::Stop,
            Flow::Continue => self.1.before_execute(query),
        }
    }

    fn after_step(&mut self, executed: &Executed<'_, E>) -> Flow {
        let a = self.0.after_step(executed);
        a.and(self.1.after_step(executed))
    }

    fn finish(&mut self, env: &E, end: &RolloutEnd) {
        self.0.finish(env, end);
        self.1.finish(env, end);
    }
}

/// An observer that only looks at queries, from a closure (`FnMut(&Query) -> Flow`).
pub struct OnQuery<F>(pub F);

impl<E: Env, F: FnMut(&Query<'_, E>) -> Flow> RolloutObserver<E> for OnQuery<F> {
    fn before_execute(&mut self, query: &Query<'_, E>) -> Flow {
        (self.0)(query)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Line;

    impl Env for Line {
        type Obs = f64;
        type Action = f64;
        type Info = ();
        type Error = crate::Error;

        fn reset(&mut self, _seed: u64) -> f64 {
            0.0
        }

        fn step(&mut self, action: &f64) -> crate::Result<Step<f64, ()>> {
            Ok(Step {
                obs: *action,
                reward: 0.0,
                terminated: false,
                truncated: false,
                info: (),
            })
        }

        fn max_episode_steps(&self) -> usize {
            10
        }

        fn elapsed_steps(&self) -> usize {
            0
        }
    }

    #[derive(Default)]
    struct Count {
        queries: usize,
        steps: usize,
        stop_at_query: Option<usize>,
        finished: Option<RolloutEnd>,
    }

    impl RolloutObserver<Line> for Count {
        fn before_execute(&mut self, query: &Query<'_, Line>) -> Flow {
            self.queries += 1;
            Flow::continue_if(self.stop_at_query != Some(query.inference_step))
        }

        fn after_step(&mut self, _executed: &Executed<'_, Line>) -> Flow {
            self.steps += 1;
            Flow::Continue
        }

        fn finish(&mut self, _env: &Line, end: &RolloutEnd) {
            self.finished = Some(*end);
        }
    }

    fn query<'a>(env: &'a Line, obs: &'a f64, inference_step: usize) -> Query<'a, Line> {
        Query {
            env,
            obs,
            env_step: 0,
            inference_step,
            obs_window: &[],
            chunk: &[],
            samples: &[],
            batch: 0,
        }
    }

    fn finish_via<O: RolloutObserver<Line>>(mut o: O, env: &Line, end: &RolloutEnd) {
        o.finish(env, end);
    }

    #[test]
    fn a_pair_stops_a_query_before_the_second_sees_it() {
        let (env, obs) = (Line, 0.0);
        let mut pair = (
            Count {
                stop_at_query: Some(1),
                ..Count::default()
            },
            Count::default(),
        );
        assert_eq!(pair.begin(&env, &obs), Flow::Continue);
        assert_eq!(pair.before_execute(&query(&env, &obs, 0)), Flow::Continue);
        assert_eq!(pair.before_execute(&query(&env, &obs, 1)), Flow::Stop);
        assert_eq!((pair.0.queries, pair.1.queries), (2, 1));
        let step = Line.step(&1.0).unwrap();
        let executed = Executed {
            env: &env,
            env_steps: 1,
            chunk_index: 0,
            action: &[1.0],
            step: &step,
        };
        assert_eq!(pair.after_step(&executed), Flow::Continue);
        assert_eq!((pair.0.steps, pair.1.steps), (1, 1));
        let end = RolloutEnd {
            env_steps: 1,
            inference_steps: 1,
            reason: StopReason::Observer,
        };
        finish_via(&mut pair, &env, &end);
        assert_eq!(pair.1.finished, Some(end));
    }

    #[test]
    fn closures_and_unit_observe() {
        let (env, obs) = (Line, 0.0);
        let mut seen = Vec::new();
        let mut o = OnQuery(|q: &Query<'_, Line>| {
            seen.push(q.inference_step);
            Flow::continue_if(q.inference_step < 1)
        });
        assert_eq!(o.before_execute(&query(&env, &obs, 0)), Flow::Continue);
        assert_eq!(o.before_execute(&query(&env, &obs, 1)), Flow::Stop);
        assert_eq!(seen, [0, 1]);
        assert_eq!(().before_execute(&query(&env, &obs, 0)), Flow::Continue);
        let mut none: Option<Count> = None;
        assert_eq!(none.before_execute(&query(&env, &obs, 0)), Flow::Continue);
        let mut some = Some(Count {
            stop_at_query: Some(0),
            ..Count::default()
        });
        assert_eq!(some.before_execute(&query(&env, &obs, 0)), Flow::Stop);
        assert!(Flow::Continue.and(Flow::Stop).is_stop());
    }
}
