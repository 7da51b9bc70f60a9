//! Many PushT rollouts in parallel, each with its own observer, and their evaluation summary.
//!
//! Episode `i` of an [`EpisodeSet`] with first seed `S` resets PushT with seed `S + i` and samples with
//! noise seeded by [`vigil_core::rng::derive_seed`]`(S, i)`, so every episode is reproducible on its own
//! and the set can run on any number of threads, in any order, with the same result.
//!
//! An [`ObserverFactory`] gives every episode its observer (a runtime monitor, say) and turns it into a
//! per-episode record at the end; [`Unobserved`] runs without one, [`FnObservers`] builds one from
//! closures.

use std::marker::PhantomData;
use std::sync::atomic::{AtomicUsize, Ordering};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use vigil_core::observer::Query;
use vigil_core::stats::mean_std;
use vigil_core::{BoxError, Flow, RolloutObserver};
use vigil_envs::pusht::{PushTConfig, PushTEnv};

use crate::PolicyError;
use crate::diffusion::DiffusionPolicy;
use crate::rollout::{PushTRollout, RolloutOptions, rollout_pusht_with};

/// Progress of a long run: `done` of `total` episodes finished.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Progress {
    /// Episodes finished (including those of an earlier, resumed run).
    pub done: usize,
    /// Episodes in the run.
    pub total: usize,
}

/// A set of seeded PushT episodes of one policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeSet {
    /// Number of episodes.
    pub episodes: usize,
    /// Seed of the first episode (see the module docs).
    pub first_seed: u64,
    /// The environment.
    pub env: PushTConfig,
    /// Rollout settings.
    pub options: RolloutOptions,
}

impl EpisodeSet {
    /// The reset seed of episode `index`: `first_seed + index`.
    pub fn reset_seed(&self, index: usize) -> u64 {
        self.first_seed + index as u64
    }

    /// The seed of episode `index`'s sampling noise: `derive_seed(first_seed, index)`.
    pub fn sample_seed(&self, index: usize) -> u64 {
        vigil_core::rng::derive_seed(self.first_seed, index as u64)
    }
}

/// Makes each episode's observer and turns it into that episode's record.
pub trait ObserverFactory: Sync {
    /// The observer of one episode.
    type Observer: RolloutObserver<PushTEnv>;
    /// What each episode leaves behind (e.g. a monitor's JSON record).
    type Record: Send;

    /// The observer of episode `index`, reset with `seed`.
    ///
    /// # Errors
    /// The factory's own failures (reported as [`PolicyError::Observer`]).
    fn start(&self, index: usize, seed: u64) -> Result<Self::Observer, BoxError>;

    /// The record of episode `index` once its rollout is done.
    ///
    /// # Errors
    /// The observer's own failures during the episode, or in finishing it.
    fn finish(
        &self,
        observer: Self::Observer,
        index: usize,
        rollout: &PushTRollout,
    ) -> Result<Self::Record, BoxError>;
}

/// No observer: every record is `()`.
#[derive(Debug, Clone, Copy, Default)]
pub struct Unobserved;

impl ObserverFactory for Unobserved {
    type Observer = ();
    type Record = ();

    fn start(&self, _index: usize, _seed: u64) -> Result<(), BoxError> {
        Ok(())
    }

    fn finish(&self, (): (), _index: usize, _rollout: &PushTRollout) -> Result<(), BoxError> {
        Ok(())
    }
}

/// An [`ObserverFactory`] from three closures: `start(index, seed)` makes an episode's state `M`,
/// `query(&mut M, query)` sees every query (after sampling, before execution) and may stop the
/// episode, `finish(M, index, rollout)` turns the state into the episode's record `R`.
pub struct FnObservers<M, R, S, Q, F> {
    start: S,
    query: Q,
    finish: F,
    _types: PhantomData<fn() -> (M, R)>,
}

impl<M, R, S, Q, F> FnObservers<M, R, S, Q, F>
where
    S: Fn(usize, u64) -> Result<M, BoxError> + Sync,
    Q: Fn(&mut M, &Query<'_, PushTEnv>) -> Flow + Clone + Sync,
    F: Fn(M, usize, &PushTRollout) -> Result<R, BoxError> + Sync,
    R: Send,
{
    /// The factory of the three closures (see the type's docs).
    pub fn new(start: S, query: Q, finish: F) -> Self {
        Self {
            start,
            query,
            finish,
            _types: PhantomData,
        }
    }
}

/// The per-episode observer of [`FnObservers`]: its state and a copy of the query closure.
pub struct FnObserver<M, Q> {
    state: M,
    query: Q,
}

impl<M, Q> RolloutObserver<PushTEnv> for FnObserver<M, Q>
where
    Q: Fn(&mut M, &Query<'_, PushTEnv>) -> Flow,
{
    fn before_execute(&mut self, query: &Query<'_, PushTEnv>) -> Flow {
        (self.query)(&mut self.state, query)
    }
}

impl<M, R, S, Q, F> ObserverFactory for FnObservers<M, R, S, Q, F>
where
    S: Fn(usize, u64) -> Result<M, BoxError> + Sync,
    Q: Fn(&mut M, &Query<'_, PushTEnv>) -> Flow + Clone + Sync,
    F: Fn(M, usize, &PushTRollout) -> Result<R, BoxError> + Sync,
    R: Send,
{
    type Observer = FnObserver<M, Q>;
    type Record = R;

    fn start(&self, index: usize, seed: u64) -> Result<FnObserver<M, Q>, BoxError> {
        Ok(FnObserver {
            state: (self.start)(index, seed)?,
            query: self.query.clone(),
        })
    }

    fn finish(
        &self,
        observer: FnObserver<M, Q>,
        index: usize,
        rollout: &PushTRollout,
    ) -> Result<R, BoxError> {
        (self.finish)(observer.state, index, rollout)
    }
}

/// A rayon pool of `threads` workers (`None`: rayon's default, one per core).
///
/// # Errors
/// [`PolicyError::ThreadPool`].
pub fn thread_pool(threads: Option<usize>) -> Result<rayon::ThreadPool, PolicyError> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads.unwrap_or(0))
        .build()
        .map_err(PolicyError::ThreadPool)
}

/// Runs every episode of `set` on `threads` workers, each with the observer `factory` gives it, and
/// returns the rollouts with their records in episode order. `progress` is called from the workers as
/// episodes finish.
///
/// # Errors
/// The first failed episode's error (in episode order), as [`PolicyError::Episode`].
pub fn run_episodes<F: ObserverFactory>(
    policy: &DiffusionPolicy,
    set: &EpisodeSet,
    threads: Option<usize>,
    factory: &F,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<Vec<(PushTRollout, F::Record)>, PolicyError> {
    run_episode_range(policy, set, 0..set.episodes, threads, factory, progress)
}

/// [`run_episodes`] for the episodes `indices` of `set` only (each seeded by its index, so running a
/// set in several ranges gives the same rollouts as running it whole); `progress` counts within the
/// range.
///
/// # Errors
/// As [`run_episodes`].
pub fn run_episode_range<F: ObserverFactory>(
    policy: &DiffusionPolicy,
    set: &EpisodeSet,
    indices: std::ops::Range<usize>,
    threads: Option<usize>,
    factory: &F,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<Vec<(PushTRollout, F::Record)>, PolicyError> {
    let pool = thread_pool(threads)?;
    let done = AtomicUsize::new(0);
    let total = indices.len();
    let results: Vec<Result<_, PolicyError>> = pool.install(|| {
        indices
            .into_par_iter()
            .map(|index| {
                let seed = set.reset_seed(index);
                let r = run_one(policy, set, factory, index).map_err(|e| PolicyError::Episode {
                    index,
                    seed,
                    source: Box::new(e),
                });
                let finished = done.fetch_add(1, Ordering::Relaxed) + 1;
                progress(Progress {
                    done: finished,
                    total,
                });
                r
            })
            .collect()
    });
    results.into_iter().collect()
}

fn run_one<F: ObserverFactory>(
    policy: &DiffusionPolicy,
    set: &EpisodeSet,
    factory: &F,
    index: usize,
) -> Result<(PushTRollout, F::Record), PolicyError> {
    let seed = set.reset_seed(index);
    let mut observer = factory.start(index, seed).map_err(PolicyError::Observer)?;
    let rollout = rollout_pusht_with(
        policy,
        &set.env,
        seed,
        set.sample_seed(index),
        &set.options,
        &mut observer,
    )?;
    let record = factory
        .finish(observer, index, &rollout)
        .map_err(PolicyError::Observer)?;
    Ok((rollout, record))
}

/// The evaluation summary of a set of rollouts (`vigil eval pusht --json`). Fields are declared in
/// alphabetical order, so it serialises exactly as the JSON object it replaces.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalSummary {
    /// Episodes.
    pub episodes: usize,
    /// Reset seeds of the unsuccessful episodes.
    pub failed_seeds: Vec<u64>,
    /// Seed of the first episode.
    pub first_seed: u64,
    /// Mean environment steps per episode.
    pub mean_env_steps: f64,
    /// Mean over episodes of the highest coverage.
    pub mean_max_coverage: f64,
    /// Wall-clock seconds of the run.
    pub seconds: f64,
    /// The success criterion in words ([`RolloutOptions::success_criterion`]).
    pub success_criterion: String,
    /// Fraction of successful episodes.
    pub success_rate: f64,
    /// Successful episodes.
    pub successes: usize,
    /// The PushT variation.
    pub variation: String,
}

impl EvalSummary {
    /// Summarises `rollouts` of `set` that took `seconds` (means over no episodes are 0).
    pub fn of(rollouts: &[PushTRollout], set: &EpisodeSet, seconds: f64) -> Self {
        let n = rollouts.len().max(1) as f64;
        let successes = rollouts.iter().filter(|r| r.success).count();
        let mean = |v: Vec<f64>| mean_std(&v).map_or(0.0, |(mean, _)| mean);
        Self {
            success_rate: successes as f64 / n,
            mean_max_coverage: mean(rollouts.iter().map(|r| r.max_coverage).collect()),
            episodes: rollouts.len(),
            successes,
            success_criterion: set.options.success_criterion(),
            variation: set.env.variation.name().to_owned(),
            first_seed: set.first_seed,
            mean_env_steps: mean(rollouts.iter().map(|r| r.env_steps as f64).collect()),
            failed_seeds: rollouts
                .iter()
                .filter(|r| !r.success)
                .map(|r| r.seed)
                .collect(),
            seconds,
        }
    }
}
