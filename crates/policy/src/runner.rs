//! The receding-horizon runner over any [`Env`] and any [`ChunkPolicy`].
//!
//! At every inference step the runner builds the observation window `[n_obs, obs_dim]` from the last
//! `n_obs` observations (the first one repeated at the start), samples `1 + B` chunks `[1 + B, h, A]` in
//! one call, shows the query to the [`RolloutObserver`] and, unless it stops the episode, executes the
//! chunk's executed range (the first `k` indices of [`ChunkPolicy::executed_range`]) one action at a time.
//! The episode ends when an observer stops it, the environment reports `terminated` or `truncated`, or
//! [`RunnerOptions::max_steps`] environment steps have been taken.
//!
//! An [`EnvAdapter`] connects the two sides: observation -> f32 features (one row of the window) and f32
//! action `[A]` -> the environment's action type.

use std::borrow::Borrow;
use std::ops::Range;

use rand::RngCore;
use serde::{Deserialize, Serialize};
use vigil_core::observer::{Executed, Query, RolloutEnd, StopReason};
use vigil_core::{ChunkPolicy, Env, Flow, RolloutObserver};

use crate::PolicyError;

/// Converts between an environment's observations and actions and a chunk policy's f32 vectors.
pub trait EnvAdapter<E: Env> {
    /// The environment action built from one policy action (e.g. `[f64; 2]` for PushT's `[f64]`).
    type Action: Borrow<E::Action>;

    /// The feature vector of an observation, `[obs_dim]` (one row of the policy's window).
    fn features(&self, obs: &E::Obs) -> Vec<f32>;

    /// The environment action of a policy action `[A]` (raw units).
    fn action(&self, action: &[f32]) -> Self::Action;
}

/// Settings of the runner.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunnerOptions {
    /// Extra sampled chunks per inference step, `B` (0 = only the executed one is sampled).
    pub samples: usize,
    /// Environment steps before the episode is cut.
    pub max_steps: usize,
    /// Actions executed per inference step, `k` (default: the whole executed range).
    pub execution_horizon: Option<usize>,
}

/// The executed indices of a chunk: the first `k` of the policy's executed range (all of it for `None`).
///
/// # Errors
/// [`PolicyError::Config`] when `k` is 0 or runs past the horizon.
pub fn executed_range<P: ChunkPolicy + ?Sized>(
    policy: &P,
    execution_horizon: Option<usize>,
) -> Result<Range<usize>, PolicyError> {
    let (h, range) = (policy.horizon(), policy.executed_range());
    let Some(k) = execution_horizon else {
        return Ok(range);
    };
    if k == 0 || range.start + k > h {
        return Err(PolicyError::Config(format!(
            "execution horizon {k} must be in 1..={} (horizon {h}, first executed index {})",
            h.saturating_sub(range.start),
            range.start
        )));
    }
    Ok(range.start..range.start + k)
}

/// Runs one episode from the observation `obs` the caller reset `env` to, sampling with `rng`.
///
/// # Errors
/// [`PolicyError::Config`] for a bad execution horizon, [`PolicyError::Shape`] when the adapter's
/// features are not `obs_dim` long or the policy returns a batch of the wrong shape,
/// [`PolicyError::Sample`] and [`PolicyError::EnvStep`] for the policy's and the environment's errors.
pub fn run_receding_horizon<E, P, A, O>(
    env: &mut E,
    obs: E::Obs,
    policy: &P,
    adapter: &A,
    opts: &RunnerOptions,
    rng: &mut dyn RngCore,
    observer: &mut O,
) -> Result<RolloutEnd, PolicyError>
where
    E: Env,
    P: ChunkPolicy + ?Sized,
    A: EnvAdapter<E> + ?Sized,
    O: RolloutObserver<E> + ?Sized,
{
    let range = executed_range(policy, opts.execution_horizon)?;
    let (h, a) = (policy.horizon(), policy.action_dim());
    let first = features_of(adapter, &obs, policy.obs_dim())?;
    let mut history: Vec<Vec<f32>> = vec![first; policy.n_obs_steps()]; // n_obs x [obs_dim]
    let mut obs = obs;
    let mut end = RolloutEnd {
        env_steps: 0,
        inference_steps: 0,
        reason: StopReason::StepLimit,
    };
    let mut done = observer.begin(env, &obs).is_stop();
    if done {
        end.reason = StopReason::Observer;
    }
    while !done && end.env_steps < opts.max_steps {
        let window: Vec<f32> = history.concat(); // [n_obs, obs_dim]
        let batch = sample(policy, &window, 1 + opts.samples, end.env_steps, rng)?; // [1 + B, h, A]
        let (chunk, samples) = batch.as_slice().split_at(h * a); // [h, A], [B, h, A]
        let query = Query {
            env: &*env,
            obs: &obs,
            env_step: end.env_steps,
            inference_step: end.inference_steps,
            obs_window: &window,
            chunk,
            samples,
            batch: opts.samples,
        };
        if observer.before_execute(&query).is_stop() {
            end.reason = StopReason::Observer;
            break;
        }
        end.inference_steps += 1;
        for i in range.clone() {
            let action = &chunk[i * a..(i + 1) * a]; // [A]
            let env_step = end.env_steps;
            let step =
                env.step(adapter.action(action).borrow())
                    .map_err(|e| PolicyError::EnvStep {
                        env_step,
                        source: Box::new(e),
                    })?;
            end.env_steps += 1;
            history.remove(0);
            history.push(features_of(adapter, &step.obs, policy.obs_dim())?);
            let flow = observer.after_step(&Executed {
                env: &*env,
                env_steps: end.env_steps,
                chunk_index: i,
                action,
                step: &step,
            });
            let (terminated, truncated) = (step.terminated, step.truncated);
            obs = step.obs;
            let reason = match flow {
                Flow::Stop => Some(StopReason::Observer),
                Flow::Continue if terminated => Some(StopReason::Terminated),
                Flow::Continue if truncated => Some(StopReason::Truncated),
                Flow::Continue if end.env_steps >= opts.max_steps => Some(StopReason::StepLimit),
                Flow::Continue => None,
            };
            if let Some(reason) = reason {
                end.reason = reason;
                done = true;
                break;
            }
        }
    }
    observer.finish(env, &end);
    Ok(end)
}

fn features_of<E: Env, A: EnvAdapter<E> + ?Sized>(
    adapter: &A,
    obs: &E::Obs,
    obs_dim: usize,
) -> Result<Vec<f32>, PolicyError> {
    let features = adapter.features(obs);
    if features.len() != obs_dim {
        return Err(PolicyError::Shape {
            what: "observation features".into(),
            expected: obs_dim,
            actual: features.len(),
        });
    }
    Ok(features)
}

fn sample<P: ChunkPolicy + ?Sized>(
    policy: &P,
    window: &[f32],
    n: usize,
    env_step: usize,
    rng: &mut dyn RngCore,
) -> Result<vigil_core::ChunkBatch, PolicyError> {
    let _span = tracing::debug_span!("policy_query", env_step, chunks = n).entered();
    let batch = policy
        .sample_chunks(window, n, rng)
        .map_err(|e| PolicyError::Sample {
            env_step,
            source: Box::new(e),
        })?;
    let expected = [n, policy.horizon(), policy.action_dim()];
    if batch.shape() != expected {
        return Err(PolicyError::Shape {
            what: format!(
                "sampled chunks {:?} (expected [1 + B, h, A] = {expected:?})",
                batch.shape()
            ),
            expected: expected.iter().product(),
            actual: batch.as_slice().len(),
        });
    }
    Ok(batch)
}
