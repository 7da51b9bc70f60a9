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
