//! Throughput of the PushT simulator, for `vigil bench pusht`.
//!
//! A [`Workload`] is a list of actions (uniformly random targets in `[0, 512]^2`, drawn before timing) and
//! a first episode seed: episode `k` of the loop resets with `first_episode_seed + k`, on termination or
//! after 300 steps (resets are timed, as in a rollout loop), state observations only. Since a seed gives the
//! same reset in vigil and gym-pusht, `scripts/fidelity/bench_gym_pusht.py --workload FILE` replays the very
//! same workload in gym-pusht: both engines then face the same episodes.

use std::path::Path;
use std::time::Instant;

use rand::Rng as _;
use vigil_core::Env as _;

use vigil_core::stats::Summary;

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

/// `vigil bench pusht`'s settings.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BenchOptions {
    /// Control steps per timing.
    pub steps: u64,
    /// Timings per engine; medians are reported.
    pub repeats: usize,
    /// Seed of the random actions.
    pub seed: u64,
    /// Threads of the parallel timing (one env each).
    pub threads: usize,
}

/// Where the gym-pusht baseline comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum GymBaseline {
    /// Not measured; the note says why.
    Skip(String),
    /// Measured with this Python (a venv with gym-pusht 0.1.8), running
    /// `scripts/fidelity/bench_gym_pusht.py` on the same workload.
    Python(std::path::PathBuf),
}

/// The report of `vigil bench pusht` (its `--json`).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct BenchReport {
    /// Control steps per timing.
    pub steps_per_timing: u64,
    /// Timings per engine.
    pub repeats: usize,
    /// vigil, one env on one thread, steps per second.
    pub vigil_single_thread_steps_per_sec: Summary,
    /// vigil, one env per thread, steps per second over all threads.
    pub vigil_parallel_steps_per_sec: Summary,
    /// Threads of the parallel timing.
    pub threads: usize,
    /// gym-pusht, single-threaded, on the same workload.
    pub gym_pusht_single_thread_steps_per_sec: Option<Summary>,
    /// vigil single-threaded over gym-pusht (medians).
    pub ratio_single_thread_vs_gym: Option<f64>,
    /// vigil parallel over gym-pusht single-threaded (medians).
    pub ratio_parallel_vs_gym: Option<f64>,
    /// Why gym-pusht was not measured.
    pub gym_note: Option<String>,
}

/// Times vigil single-threaded and with one env per thread, and gym-pusht on the very same workload,
/// in one run.
///
/// # Errors
/// [`EnvError::Core`](crate::EnvError::Core) when the gym-pusht script fails (the message quotes it).
pub fn bench(
    config: &PushTConfig,
    opts: &BenchOptions,
    gym: &GymBaseline,
) -> crate::Result<BenchReport> {
    let _span = tracing::debug_span!("bench_pusht", steps = opts.steps).entered();
    let repeats = opts.repeats.max(1);
    let steps = usize::try_from(opts.steps).unwrap_or(usize::MAX).max(1);
    let workload = Workload::random(steps, opts.seed, opts.seed.wrapping_mul(1_000_003));
    let single: Vec<f64> = (0..repeats)
        .map(|_| run_workload(config, &workload).steps_per_sec)
        .collect();
    // One workload per thread: the first is the single-threaded one, the others from derived seeds.
    let workloads: Vec<Workload> = (0..opts.threads.max(1))
        .map(|t| {
            if t == 0 {
                workload.clone()
            } else {
                let s = vigil_core::rng::derive_seed(opts.seed, t as u64);
                Workload::random(steps, s, s % 1_000_000_007)
            }
        })
        .collect();
    let parallel: Vec<f64> = (0..repeats)
        .map(|_| run_parallel(config, &workloads).steps_per_sec)
        .collect();
    let (gym_rates, gym_note) = match gym {
        GymBaseline::Skip(note) => (None, Some(note.clone())),
        GymBaseline::Python(python) => (Some(gym_bench(python, &workload, repeats)?), None),
    };
    let vs = Summary::of(&single);
    let vp = Summary::of(&parallel);
    let g = gym_rates.as_deref().map(Summary::of);
    Ok(BenchReport {
        steps_per_timing: opts.steps,
        repeats,
        ratio_single_thread_vs_gym: g.map(|g| vs.median / g.median),
        ratio_parallel_vs_gym: g.map(|g| vp.median / g.median),
        vigil_single_thread_steps_per_sec: vs,
        vigil_parallel_steps_per_sec: vp,
        threads: workloads.len(),
        gym_pusht_single_thread_steps_per_sec: g,
        gym_note,
    })
}

/// gym-pusht's steps per second on `workload`, one value per repeat.
fn gym_bench(python: &Path, workload: &Workload, repeats: usize) -> crate::Result<Vec<f64>> {
    let dir = std::env::temp_dir().join(format!("vigil-bench-{}", std::process::id()));
    let file = dir.join("vigil-bench-workload.json");
    let io = |source| crate::EnvError::Io {
        path: file.clone(),
        source,
    };
    std::fs::create_dir_all(&dir).map_err(io)?;
    let bytes = serde_json::to_vec(workload).map_err(|e| io(std::io::Error::other(e)))?;
    vigil_core::fs::write_atomic(&file, &bytes).map_err(io)?;
    let script = Path::new("scripts/fidelity/bench_gym_pusht.py");
    let args = [
        "--workload".to_owned(),
        file.display().to_string(),
        "--repeats".to_owned(),
        repeats.to_string(),
    ];
    let result = vigil_core::external::python_json(python, script, &args);
    std::fs::remove_file(&file).ok();
    let v = result?;
    if let Some(all) = v.get("repeats_steps_per_sec").and_then(|a| a.as_array()) {
        return Ok(all.iter().filter_map(serde_json::Value::as_f64).collect());
    }
    v.get("median_of_5_steps_per_sec")
        .or_else(|| v.get("steps_per_sec"))
        .and_then(serde_json::Value::as_f64)
        .map(|x| vec![x])
        .ok_or_else(|| {
            vigil_core::Error::Baseline {
                command: script.display().to_string(),
                reason: format!("no steps_per_sec in {v}"),
            }
            .into()
        })
}

impl std::fmt::Display for BenchReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let threads = self.threads;
        writeln!(
            f,
            "PushT control steps per second (10 substeps each), medians of {} x {} steps:",
            self.repeats, self.steps_per_timing
        )?;
        writeln!(
            f,
            "  vigil, 1 thread          {:>10.0}",
            self.vigil_single_thread_steps_per_sec.median
        )?;
        writeln!(
            f,
            "  vigil, {threads} envs on {threads} threads {:>10.0}",
            self.vigil_parallel_steps_per_sec.median
        )?;
        match (
            &self.gym_pusht_single_thread_steps_per_sec,
            self.ratio_single_thread_vs_gym,
            self.ratio_parallel_vs_gym,
        ) {
            (Some(g), Some(r1), Some(rp)) => {
                writeln!(f, "  gym-pusht 0.1.8, 1 thread {:>9.0}", g.median)?;
                write!(
                    f,
                    "  ratio vigil/gym: {r1:.1}x single-threaded, {rp:.1}x with {threads} envs"
                )
            }
            _ => write!(
                f,
                "  gym-pusht: {}",
                self.gym_note.as_deref().unwrap_or("not measured")
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bench_reports_both_timings_and_the_skip_note() {
        let opts = BenchOptions {
            steps: 200,
            repeats: 2,
            seed: 1,
            threads: 2,
        };
        let r = bench(
            &PushTConfig::default(),
            &opts,
            &GymBaseline::Skip("skipped".into()),
        )
        .unwrap();
        assert_eq!((r.steps_per_timing, r.repeats, r.threads), (200, 2, 2));
        let s = r.vigil_single_thread_steps_per_sec;
        assert!(
            s.min > 0.0 && s.min <= s.median && s.median <= s.max,
            "{s:?}"
        );
        assert!(r.vigil_parallel_steps_per_sec.median > 0.0);
        assert_eq!(r.gym_pusht_single_thread_steps_per_sec, None);
        assert_eq!(r.ratio_single_thread_vs_gym, None);
        assert!(r.to_string().contains("gym-pusht: skipped"), "{r}");
    }

    #[test]
    fn a_missing_gym_python_is_an_error_naming_it() {
        let opts = BenchOptions {
            steps: 10,
            repeats: 1,
            seed: 0,
            threads: 1,
        };
        let gym = GymBaseline::Python("/nonexistent/python".into());
        let err = bench(&PushTConfig::default(), &opts, &gym)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("bench_gym_pusht.py") || err.contains("/nonexistent/python"),
            "{err}"
        );
    }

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
