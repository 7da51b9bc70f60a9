//! Throughput of the PushT simulator, for `vigil bench pusht`.
//!
//! A [`Workload`] is a list of actions (uniformly random targets in `[0, 512]^2`, drawn before timing) and
//! a first episode seed: episode `k` of the loop resets with `first_episode_seed + k`, on termination or
//! after 300 steps (resets are timed, as in a rollout loop), state observations only. Since a seed gives the
//! same reset in vigil and gym-pusht, `scripts/fidelity/bench_gym_pusht.py --workload FILE` replays the very
//! same workload in gym-pusht: both engines then face the same episodes.

use std::time::Instant;

use rand::Rng as _;
use vigil_core::Env as _;

use super::{PushTConfig, PushTEnv};

/// What a benchmark runs.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Workload {
    /// The targets, in order.
    pub actions: Vec<[f64; 2]>,
    /// Episode `k` resets with this seed plus `k`.
    pub first_episode_seed: u64,
}

impl Workload {
    /// `steps` uniformly random targets from `seed`; episodes from `first_episode_seed`.
    pub fn random(steps: usize, seed: u64, first_episode_seed: u64) -> Self {
        let mut rng = vigil_core::rng::seeded(seed);
        // f32 values, as gym-pusht's action space has them: both engines read the same numbers.
        let mut draw = || f64::from(rng.random_range(0.0_f32..512.0));
        let actions = (0..steps).map(|_| [draw(), draw()]).collect();
        Self {
            actions,
            first_episode_seed,
        }
    }
}

/// One timing.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Throughput {
    /// Control steps taken (10 physics substeps each).
    pub steps: u64,
    /// Wall-clock seconds.
    pub seconds: f64,
    /// `steps / seconds`.
    pub steps_per_sec: f64,
    /// Episodes started after the first (resets in the loop).
    pub resets: u64,
}

/// Runs a workload on one env, single-threaded, after an untimed warm-up of 300 steps.
pub fn run_workload(config: &PushTConfig, workload: &Workload) -> Throughput {
    let mut env = PushTEnv::new(config.clone());
    env.reset(workload.first_episode_seed.wrapping_add(1_000_000));
    for a in workload.actions.iter().take(300) {
        if env.step(a).map_or(true, |s| s.done()) {
            env.reset(workload.first_episode_seed.wrapping_add(1_000_001));
        }
    }
    let mut resets = 0_u64;
    env.reset(workload.first_episode_seed);
    let start = Instant::now();
    for a in &workload.actions {
        if env.step(a).map_or(true, |s| s.done()) {
            resets += 1;
            env.reset(workload.first_episode_seed.wrapping_add(resets));
        }
    }
    let seconds = start.elapsed().as_secs_f64();
    let steps = workload.actions.len() as u64;
    Throughput {
        steps,
        seconds,
        steps_per_sec: steps as f64 / seconds.max(1e-12),
        resets,
    }
}

/// Runs `threads` envs in parallel, thread `t` on its own workload; the throughput counts all steps over
/// the wall-clock time.
pub fn run_parallel(config: &PushTConfig, workloads: &[Workload]) -> Throughput {
    let start = Instant::now();
    let per: Vec<Throughput> = std::thread::scope(|s| {
        let handles: Vec<_> = workloads
            .iter()
            .map(|w| s.spawn(move || run_workload(config, w)))
            .collect();
        handles.into_iter().filter_map(|h| h.join().ok()).collect()
    });
    let seconds = start.elapsed().as_secs_f64();
    let steps: u64 = per.iter().map(|t| t.steps).sum();
    let resets = per.iter().map(|t| t.resets).sum();
    Throughput {
        steps,
        seconds,
        steps_per_sec: steps as f64 / seconds.max(1e-12),
        resets,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn workloads_are_seeded_and_run() {
        let a = Workload::random(400, 3, 10);
        assert_eq!(a, Workload::random(400, 3, 10));
        assert_ne!(a, Workload::random(400, 4, 10));
        assert!(a.actions.iter().flatten().all(|v| (0.0..512.0).contains(v)));
        let t = run_workload(&PushTConfig::default(), &a);
        assert_eq!(t.steps, 400);
        assert_eq!(
            t.resets, 1,
            "400 steps = one 300-step episode and part of another"
        );
    }
}
