//! Throughput of the PushT simulator, for `vigil bench pusht`.
//!
//! The loop matches `scripts/fidelity/bench_gym_pusht.py`: uniformly random targets in `[0, 512]^2`, drawn
//! before timing, a reset on termination or after 300 steps (resets are timed, as in a rollout loop),
//! state observations only.

use std::time::Instant;

use rand::Rng as _;
use vigil_core::Env as _;

use super::{PushTConfig, PushTEnv};

/// One timing.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Throughput {
    /// Control steps taken (10 physics substeps each).
    pub steps: u64,
    /// Wall-clock seconds.
    pub seconds: f64,
    /// `steps / seconds`.
    pub steps_per_sec: f64,
}

/// Runs `steps` random control steps on one env, single-threaded.
pub fn random_rollout(config: &PushTConfig, steps: u64, seed: u64) -> Throughput {
    let mut rng = vigil_core::rng::seeded(seed);
    let actions: Vec<[f64; 2]> = (0..steps.min(1 << 20))
        .map(|_| [rng.random_range(0.0..512.0), rng.random_range(0.0..512.0)])
        .collect();
    let mut env = PushTEnv::new(config.clone());
    let mut episode = seed.wrapping_mul(1_000_003);
    env.reset(episode);
    let start = Instant::now();
    for i in 0..steps {
        let a = actions[(i as usize) % actions.len()];
        match env.step(&a) {
            Ok(s) if !s.done() => {}
            _ => {
                episode += 1;
                env.reset(episode);
            }
        }
    }
    let seconds = start.elapsed().as_secs_f64();
    Throughput {
        steps,
        seconds,
        steps_per_sec: steps as f64 / seconds.max(1e-12),
    }
}

/// Runs `threads` independent envs in parallel (one per thread), `steps_per_thread` steps each; the
/// throughput counts all steps over the wall-clock time.
pub fn random_rollout_parallel(
    config: &PushTConfig,
    steps_per_thread: u64,
    threads: usize,
    seed: u64,
) -> Throughput {
    let threads = threads.max(1);
    let start = Instant::now();
    let per: Vec<Throughput> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                let config = config.clone();
                s.spawn(move || {
                    random_rollout(
                        &config,
                        steps_per_thread,
                        vigil_core::rng::derive_seed(seed, t as u64),
                    )
                })
            })
            .collect();
        handles.into_iter().filter_map(|h| h.join().ok()).collect()
    });
    let seconds = start.elapsed().as_secs_f64();
    let steps: u64 = per.iter().map(|t| t.steps).sum();
    Throughput {
        steps,
        seconds,
        steps_per_sec: steps as f64 / seconds.max(1e-12),
    }
}
