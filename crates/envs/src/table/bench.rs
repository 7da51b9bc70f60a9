//! Primitive-execution throughput: the workload skill-learning data collection runs (uniform random
//! actions on sampled scenes).
//!
//! One round, per STAP task scene (sampled with the round's seed): `pick(box)` with a uniform action;
//! `pick(hook)` with a fixed handle grasp; then, from the hook-in-hand state, `pull(box, hook)`,
//! `push(box, hook, rack)` and `place(hook, table)` with uniform actions. Every call counts as one
//! execution (scene sampling is not timed).

use std::time::Instant;

use rand::Rng as _;

use super::sampler::{SamplerConfig, sample_scene};
use super::tasks::{Suite, builtin_tasks};
use super::{ObjectKind, Primitive, TableConfig, TableState, execute};
use vigil_core::stats::Summary;

use crate::Result;

/// Result of one timing.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Throughput {
    /// Primitive executions.
    pub executions: u64,
    /// Of which succeeded.
    pub successes: u64,
    /// Of which ran the simulator (the others failed a symbolic or reach check first).
    pub simulated: u64,
    /// Physics steps simulated.
    pub physics_steps: u64,
    /// Wall time, seconds.
    pub seconds: f64,
}

impl Throughput {
    /// Executions per second.
    pub fn per_second(&self) -> f64 {
        self.executions as f64 / self.seconds.max(1e-12)
    }
}

/// The scenes of one round (one per STAP task) for `seed`.
///
/// # Errors
/// Sampling errors (none expected for the built-in tasks).
pub fn scenes(seed: u64) -> Result<Vec<TableState>> {
    let config = TableConfig::default();
    builtin_tasks()?
        .iter()
        .filter(|t| t.suite == Suite::Stap)
        .map(|t| {
            sample_scene(
                &t.initial,
                &t.objects,
                seed,
                &SamplerConfig::default(),
                &config,
            )
        })
        .collect()
}

/// Runs rounds over `scenes` until at least `min_executions` executions, single-threaded.
pub fn run(scenes: &[TableState], min_executions: u64, seed: u64) -> Throughput {
    let config = TableConfig::default();
    let mut rng = vigil_core::rng::seeded(seed);
    let mut uniform = move || -> [f64; 4] { [0; 4].map(|_| rng.random_range(-1.0..=1.0)) };
    let mut t = Throughput {
        executions: 0,
        successes: 0,
        simulated: 0,
        physics_steps: 0,
        seconds: 0.0,
    };
    let start = Instant::now();
    let record = |t: &mut Throughput, r: &super::PrimitiveResult| {
        t.executions += 1;
        t.successes += u64::from(r.success);
        t.simulated += u64::from(r.physics_steps > 0);
        t.physics_steps += r.physics_steps;
    };
    'outer: loop {
        for s in scenes {
            let boxes: Vec<&str> = s
                .objects
                .iter()
                .filter(|o| o.kind == ObjectKind::Box)
                .map(|o| o.name.as_str())
                .collect();
            let Some(target) = boxes.first().copied() else {
                continue;
            };
            let pick = Primitive::Pick { obj: target.into() };
            let r = execute(s, &pick, &uniform(), &config);
            record(&mut t, &r);
            if s.object("hook").is_some() {
                let r = execute(
                    s,
                    &Primitive::Pick { obj: "hook".into() },
                    &[-0.5, 0.15, 0.0, -0.5],
                    &config,
                );
                record(&mut t, &r);
                if r.success {
                    let held = r.state;
                    let mut calls = vec![
                        Primitive::Pull {
                            obj: target.into(),
                            hook: "hook".into(),
                        },
                        Primitive::Place {
                            obj: "hook".into(),
                            target: "table".into(),
                        },
                    ];
                    if held.object("rack").is_some() {
                        calls.push(Primitive::Push {
                            obj: target.into(),
                            hook: "hook".into(),
                            rack: "rack".into(),
                        });
                    }
                    for c in &calls {
                        let r = execute(&held, c, &uniform(), &config);
                        record(&mut t, &r);
                    }
                }
            }
            if t.executions >= min_executions {
                break 'outer;
            }
        }
        if scenes.is_empty() {
            break;
        }
    }
    t.seconds = start.elapsed().as_secs_f64();
    t
}

/// `vigil bench table`'s settings.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BenchOptions {
    /// Executions per timing.
    pub executions: u64,
    /// Timings; medians are reported.
    pub repeats: usize,
    /// Seed of the scenes and actions.
    pub seed: u64,
    /// Workers of the parallel timing (one thread each).
    pub threads: usize,
}

/// The report of `vigil bench table` (its `--json`).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct BenchReport {
    /// Executions per timing.
    pub executions_per_timing: u64,
    /// Timings.
    pub repeats: usize,
    /// One thread, executions per second.
    pub single_thread_executions_per_sec: Summary,
    /// All workers together, executions per second.
    pub parallel_executions_per_sec: Summary,
    /// Workers of the parallel timing.
    pub threads: usize,
    /// Share of the first timing's executions that succeeded.
    pub success_rate: f64,
    /// Physics steps per execution (first timing).
    pub mean_physics_steps: f64,
    /// Share of the executions that ran the simulator (first timing).
    pub simulated_share: f64,
    /// Physics steps per simulated execution (first timing).
    pub mean_physics_steps_per_simulated: f64,
    /// One thread, simulated executions per second.
    pub single_thread_simulated_executions_per_sec: Summary,
}

/// Times [`run`] single-threaded and on `threads` workers (each with its own derived seed).
///
/// # Errors
/// Scene sampling errors (none expected for the built-in tasks).
pub fn bench(opts: &BenchOptions) -> Result<BenchReport> {
    let _span = tracing::debug_span!("bench_table", executions = opts.executions).entered();
    let scenes = scenes(opts.seed)?;
    let repeats = opts.repeats.max(1);
    let threads = opts.threads.max(1);
    let single: Vec<Throughput> = (0..repeats)
        .map(|r| run(&scenes, opts.executions, opts.seed + r as u64))
        .collect();
    let parallel: Vec<f64> = (0..repeats)
        .map(|r| {
            let start = Instant::now();
            let done: u64 = std::thread::scope(|s| {
                let handles: Vec<_> = (0..threads)
                    .map(|t| {
                        let seed = vigil_core::rng::derive_seed(opts.seed + r as u64, t as u64);
                        let scenes = &scenes;
                        s.spawn(move || run(scenes, opts.executions, seed).executions)
                    })
                    .collect();
                handles.into_iter().filter_map(|h| h.join().ok()).sum()
            });
            done as f64 / start.elapsed().as_secs_f64()
        })
        .collect();
    let first = single[0];
    let n = first.executions.max(1) as f64;
    let per_sec: Vec<f64> = single.iter().map(Throughput::per_second).collect();
    let simulated_per_sec: Vec<f64> = single
        .iter()
        .map(|t| t.simulated as f64 / t.seconds.max(1e-12))
        .collect();
    Ok(BenchReport {
        executions_per_timing: opts.executions,
        repeats,
        single_thread_executions_per_sec: Summary::of(&per_sec),
        parallel_executions_per_sec: Summary::of(&parallel),
        threads,
        success_rate: first.successes as f64 / n,
        mean_physics_steps: first.physics_steps as f64 / n,
        simulated_share: first.simulated as f64 / n,
        mean_physics_steps_per_simulated: first.physics_steps as f64
            / first.simulated.max(1) as f64,
        single_thread_simulated_executions_per_sec: Summary::of(&simulated_per_sec),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bench_counts_executions_and_shares() {
        let opts = BenchOptions {
            executions: 40,
            repeats: 2,
            seed: 0,
            threads: 2,
        };
        let r = bench(&opts).unwrap();
        assert_eq!((r.executions_per_timing, r.repeats, r.threads), (40, 2, 2));
        assert!(r.single_thread_executions_per_sec.median > 0.0);
        assert!(r.parallel_executions_per_sec.median > 0.0);
        assert!((0.0..=1.0).contains(&r.success_rate));
        assert!((0.0..=1.0).contains(&r.simulated_share));
        assert!(r.mean_physics_steps_per_simulated >= r.mean_physics_steps);
    }
}
