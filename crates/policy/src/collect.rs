//! Expert demonstrations on PushT: resumable parallel collection into a dataset, the expert's evaluation,
//! and replaying a recorded episode.
//!
//! Episode `i` of a run with seed `S` resets PushT with seed `S + i` (the same reset as gym-pusht's
//! `reset(seed=S + i)`), and the expert draws its own randomness from a stream derived from that seed
//! ([`PushTExpert::begin_episode`]), so every episode is reproducible on its own and episodes can be
//! computed in parallel, in any order. A collection writes into the dataset's staging directory; an
//! interrupted one is continued with [`CollectOptions::resume`] after [`check_same_run`] has confirmed it
//! is the same run.

use std::path::{Path, PathBuf};
use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use serde_json::json;
use vigil_core::Env as _;
use vigil_core::stats::mean_std;
use vigil_data::{ColumnData, DatasetWriter, EpisodeBuffer, columns};
use vigil_envs::pusht::expert::{EpisodeResult, ExpertConfig, PushTExpert, run_episode};
use vigil_envs::pusht::{PushTConfig, PushTEnv, Variation};

use crate::PolicyError;
use crate::episodes::Progress;
use crate::schema::{PUSHT_TASK, pusht_spec};

/// The expert's own seed; each episode's stream is derived from it and the episode's reset seed
/// ([`PushTExpert::begin_episode`]), so collection and evaluation run the same episode for the same seed.
pub const EXPERT_SEED: u64 = 0;

/// Which expert episodes to run: `episodes` episodes from reset seed `seed` on `env` (whose
/// `observe_image` decides whether images are recorded) with the expert `expert`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExpertRun {
    /// Number of episodes.
    pub episodes: usize,
    /// Seed of the first episode; episode `i` resets with `seed + i`.
    pub seed: u64,
    /// The environment.
    pub env: PushTConfig,
    /// The expert.
    pub expert: ExpertConfig,
}

/// How a collection writes its dataset.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CollectOptions {
    /// Continue an interrupted collection staged at the output.
    pub resume: bool,
    /// Replace an existing dataset (or staged collection) at the output.
    pub overwrite: bool,
    /// Write at most this many new episodes, then stop with the collection still staged.
    pub stop_after: Option<usize>,
    /// Worker threads (default: one per core).
    pub threads: Option<usize>,
    /// The dataset layout to write (default v3.0; v2.1 for older `LeRobot` readers).
    #[serde(default)]
    pub dataset_version: vigil_data::Version,
}

/// The resolved settings of a collection run, saved beside its outputs (`meta/vigil_run.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResolvedRun {
    /// The vigil version.
    pub vigil_version: String,
    /// The command.
    pub command: String,
    /// Episodes.
    pub episodes: usize,
    /// First seed.
    pub seed: u64,
    /// Environment config.
    pub env: PushTConfig,
    /// Expert config.
    pub expert: ExpertConfig,
    /// Images recorded.
    pub images: bool,
}

impl ResolvedRun {
    /// The saved settings of `run`, started by `command`.
    pub fn new(run: &ExpertRun, command: &str) -> Self {
        Self {
            vigil_version: env!("CARGO_PKG_VERSION").to_owned(),
            command: command.to_owned(),
            episodes: run.episodes,
            seed: run.seed,
            env: run.env.clone(),
            expert: run.expert.clone(),
            images: run.env.observe_image,
        }
    }
}

/// One recorded episode.
#[derive(Debug, Clone)]
pub struct Recorded {
    /// Summary.
    pub summary: Collected,
    /// The dataset episode.
    pub buffer: EpisodeBuffer,
}

/// Summary of one collected episode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Collected {
    /// Reset seed.
    pub seed: u64,
    /// Success.
    pub success: bool,
    /// Steps.
    pub steps: usize,
    /// Largest coverage reached.
    pub max_coverage: f64,
}

/// What a collection run did.
#[derive(Debug, Clone)]
pub struct CollectReport {
    /// The episodes written by this run (not those of an earlier run it resumed).
    pub written: Vec<Collected>,
    /// Episodes in the dataset (or staged) after this run.
    pub done: usize,
    /// Episodes of the whole collection.
    pub total: usize,
    /// The collection was published at the output; `false` when it stopped early
    /// ([`CollectOptions::stop_after`]) and stays staged.
    pub finished: bool,
    /// The staging directory (where an unfinished collection stays).
    pub staging_dir: PathBuf,
}

/// Runs one expert episode from reset seed `seed` and records it (one row per environment step).
///
/// # Errors
/// Environment errors (bad config, a PNG that cannot be encoded).
pub fn record_episode(
    env_config: &PushTConfig,
    expert_config: &ExpertConfig,
    seed: u64,
) -> Result<Recorded, PolicyError> {
    let _span = tracing::debug_span!("record_episode", seed).entered();
    let mut env = PushTEnv::try_new(env_config.clone())?;
    let mut expert = PushTExpert::new(expert_config.clone(), EXPERT_SEED);
    let mut obs = env.reset(seed);
    expert.begin_episode(seed);
    let (mut state, mut keypoints, mut action) = (Vec::new(), Vec::new(), Vec::new());
    let (mut reward, mut coverage) = (Vec::new(), Vec::new());
    let (mut done, mut success_col, mut images) = (Vec::new(), Vec::new(), Vec::new());
    let mut max_cov = env.coverage();
    let mut final_cov;
    let mut success = false;
    loop {
        // Step with the action as the dataset stores it (f32), so a dataset replays exactly.
        let a = expert.act(&env).map(|v| f64::from(v as f32));
        state.extend(obs.state.iter().map(|v| *v as f32));
        keypoints.extend(obs.keypoints.iter().map(|v| *v as f32));
        if let Some(img) = &obs.image {
            images.push(img.to_png()?);
        }
        let step = env.step(&a)?;
        action.extend(a.iter().map(|v| *v as f32));
        reward.push(step.reward as f32);
        coverage.push(step.info.coverage as f32);
        done.push(step.done());
        success_col.push(step.info.success);
        max_cov = max_cov.max(step.info.coverage);
        final_cov = step.info.coverage;
        success |= step.info.success;
        obs = step.obs;
        if done.last().copied().unwrap_or(true) {
            break;
        }
    }
    let steps = reward.len();
    let mut buffer = EpisodeBuffer::new(PUSHT_TASK);
    buffer.success = Some(success);
    buffer.set(columns::OBSERVATION_STATE, state);
    buffer.set(columns::OBSERVATION_KEYPOINTS, keypoints);
    buffer.set(columns::ACTION, action);
    buffer.set(columns::NEXT_REWARD, reward);
    buffer.set(columns::NEXT_COVERAGE, coverage);
    buffer.set(columns::NEXT_DONE, done);
    buffer.set(columns::NEXT_SUCCESS, success_col);
    if env_config.observe_image {
        buffer.set(columns::OBSERVATION_IMAGE, ColumnData::Image(images));
    }
    let extra = &mut buffer.extra;
    extra.insert("seed".into(), seed.into());
    extra.insert("variation".into(), env_config.variation.name().into());
    extra.insert("variation_params".into(), to_json(env.variation_params())?);
    extra.insert("quality".into(), expert_config.quality.name().into());
    if let Some(strategy) = &expert_config.strategy {
        extra.insert("strategy".into(), strategy.as_str().into());
    }
    extra.insert("expert".into(), "pusht-sampling-planner".into());
    // Which way the expert went around the block, primitive by primitive (its multimodality).
    extra.insert("approach_sides".into(), to_json(&expert.side_counts())?);
    extra.insert("max_coverage".into(), json!(max_cov));
    extra.insert("final_coverage".into(), json!(final_cov));
    Ok(Recorded {
        summary: Collected {
            seed,
            success,
            max_coverage: max_cov,
            steps,
        },
        buffer,
    })
}

fn to_json(value: &impl Serialize) -> Result<serde_json::Value, PolicyError> {
    serde_json::to_value(value).map_err(|e| PolicyError::Config(format!("cannot serialise: {e}")))
}

/// A pool of `threads` workers (default: one per available core).
fn pool(threads: Option<usize>) -> Result<rayon::ThreadPool, PolicyError> {
    let n = threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, std::num::NonZero::get));
    crate::episodes::thread_pool(Some(n.max(1)))
}

/// A resumed collection must continue the same run: same seeds, env, expert and columns. `path` is the
/// staged `meta/vigil_run.json`.
///
/// # Errors
/// [`PolicyError::CollectionMismatch`] naming the first differing setting and both values;
/// [`PolicyError::Io`] / [`PolicyError::Parse`] when the file cannot be read.
pub fn check_same_run(path: &Path, now: &ResolvedRun) -> Result<(), PolicyError> {
    let text = std::fs::read_to_string(path).map_err(|source| PolicyError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let before: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| PolicyError::Parse {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
    let now = to_json(now)?;
    let show =
        |v: Option<&serde_json::Value>| v.map_or_else(|| "nothing".to_owned(), ToString::to_string);
    for key in ["seed", "env", "expert", "images"] {
        if before.get(key) != now.get(key) {
            return Err(PolicyError::CollectionMismatch {
                path: path.to_path_buf(),
                key,
                before: show(before.get(key)),
                now: show(now.get(key)),
            });
        }
    }
    Ok(())
}

fn open_writer(
    out: &Path,
    run: &ExpertRun,
    opts: &CollectOptions,
) -> Result<DatasetWriter, PolicyError> {
    let staged = vigil_data::staging_dir(out)?;
    if staged.exists() && !opts.resume && !opts.overwrite {
        return Err(PolicyError::CollectionUnfinished { staging: staged });
    }
    Ok(if opts.resume && staged.exists() {
        DatasetWriter::resume(out)?
    } else {
        DatasetWriter::create_with(
            out,
            pusht_spec(&run.env),
            vigil_data::WriteOptions {
                overwrite: opts.overwrite,
                version: opts.dataset_version,
                ..vigil_data::WriteOptions::default()
            },
        )?
    })
}

/// Collects the episodes of `run` into the dataset at `out` (written atomically: it appears only when
/// complete), continuing a staged collection when [`CollectOptions::resume`] is set. `command` is saved
/// in `meta/vigil_run.json`; `progress` is called once the writer is open and after every episode.
///
/// # Errors
/// [`PolicyError::CollectionUnfinished`] when `out` has a staged collection and neither `resume` nor
/// `overwrite` is set, [`PolicyError::CollectionMismatch`] when resuming another run, dataset and
/// environment errors.
pub fn collect(
    out: &Path,
    run: &ExpertRun,
    opts: &CollectOptions,
    command: &str,
    progress: &mut dyn FnMut(Progress),
) -> Result<CollectReport, PolicyError> {
    let mut writer = open_writer(out, run, opts)?;
    let resolved = ResolvedRun::new(run, command);
    let run_file = writer.staging_dir().join("meta/vigil_run.json");
    if opts.resume && run_file.exists() {
        check_same_run(&run_file, &resolved)?;
    }
    let text = serde_json::to_vec_pretty(&resolved)
        .map_err(|e| PolicyError::Config(format!("cannot serialise the run: {e}")))?;
    vigil_core::fs::write_atomic(&run_file, &text).map_err(|source| PolicyError::Io {
        path: run_file.clone(),
        source,
    })?;
    let total = run.episodes;
    let mut done = writer.num_episodes();
    progress(Progress { done, total });
    let pool = pool(opts.threads)?;
    let batch = pool.current_num_threads().max(1) * 2;
    let stop_at = opts.stop_after.map_or(total, |n| (done + n).min(total));
    let mut written = Vec::new();
    while done < stop_at {
        let end = (done + batch).min(stop_at);
        let recorded: Vec<Result<Recorded, PolicyError>> = pool.install(|| {
            (done..end)
                .into_par_iter()
                .map(|i| record_episode(&run.env, &run.expert, run.seed + i as u64))
                .collect()
        });
        for (i, r) in (done..end).zip(recorded) {
            let r = r?;
            writer
                .add_episode(&r.buffer)
                .map_err(|e| PolicyError::Episode {
                    index: i,
                    seed: r.summary.seed,
                    source: Box::new(e.into()),
                })?;
            written.push(r.summary);
            progress(Progress { done: i + 1, total });
        }
        done = end;
    }
    let staging_dir = writer.staging_dir().to_path_buf();
    let finished = stop_at >= total;
    if finished {
        writer.finish()?;
    }
    Ok(CollectReport {
        written,
        done,
        total,
        finished,
        staging_dir,
    })
}

/// Summary of an expert evaluation (`vigil expert pusht --json`, in this field order).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExpertReport {
    /// Fraction of successful episodes (coverage above the env's `success_coverage` within its
    /// `max_episode_steps`).
    pub success_rate: f64,
    /// Mean over episodes of the largest coverage reached.
    pub mean_coverage: f64,
    /// Mean final coverage.
    pub mean_final_coverage: f64,
    /// Mean steps per episode.
    pub mean_steps: f64,
    /// Episodes.
    pub episodes: usize,
    /// First seed.
    pub seed: u64,
    /// Quality tier.
    pub quality: String,
    /// Variation.
    pub variation: String,
    /// Wall-clock seconds.
    pub seconds: f64,
    /// Seeds of the failed episodes.
    pub failed_seeds: Vec<u64>,
}

/// Runs the expert's episodes of `run` (without recording them) on `threads` workers and summarises
/// them; the same episodes [`collect`] records.
///
/// # Errors
/// An invalid environment config or a worker pool that cannot start.
pub fn evaluate_expert(
    run: &ExpertRun,
    threads: Option<usize>,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<ExpertReport, PolicyError> {
    let pool = pool(threads)?;
    let started = Instant::now();
    let finished = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<Result<EpisodeResult, PolicyError>> = pool.install(|| {
        (0..run.episodes)
            .into_par_iter()
            .map(|i| {
                let seed = run.seed + i as u64;
                let mut env = PushTEnv::try_new(run.env.clone())?;
                let mut expert = PushTExpert::new(run.expert.clone(), EXPERT_SEED);
                // Resets with `seed` and starts the expert's episode, as `record_episode` does.
                let r = run_episode(&mut env, &mut expert, seed);
                let done = finished.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                progress(Progress {
                    done,
                    total: run.episodes,
                });
                Ok(r)
            })
            .collect()
    });
    let results: Vec<_> = results.into_iter().collect::<Result<_, _>>()?;
    let n = results.len().max(1) as f64;
    let mean = |v: Vec<f64>| mean_std(&v).map_or(0.0, |(mean, _)| mean);
    Ok(ExpertReport {
        success_rate: results.iter().filter(|r| r.success).count() as f64 / n,
        mean_coverage: mean(results.iter().map(|r| r.max_coverage).collect()),
        mean_final_coverage: mean(results.iter().map(|r| r.final_coverage).collect()),
        mean_steps: mean(results.iter().map(|r| r.steps as f64).collect()),
        episodes: results.len(),
        seed: run.seed,
        quality: run.expert.quality.name().to_owned(),
        variation: run.env.variation.name().to_owned(),
        seconds: started.elapsed().as_secs_f64(),
        failed_seeds: results
            .iter()
            .filter(|r| !r.success)
            .map(|r| r.seed)
            .collect(),
    })
}

/// What replaying a recorded episode gave.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Replayed {
    /// Steps replayed.
    pub steps: usize,
    /// Largest difference between a recorded `observation.state` value and the replayed one.
    pub max_state_error: f64,
}

/// Replays episode `index` of a PushT dataset (its reset seed and recorded actions) and writes a
/// `gif_px`-square GIF of it at the environment's control rate; checks the replayed states against the
/// recorded ones.
///
/// # Errors
/// [`PolicyError::Dataset`] when the episode or its `seed` is missing; dataset and environment errors.
pub fn replay_episode_gif(
    dataset: &Path,
    index: usize,
    gif: &Path,
    gif_px: u32,
) -> Result<Replayed, PolicyError> {
    let ds = vigil_data::Dataset::open(dataset)?;
    let meta = ds
        .episodes()
        .get(index)
        .ok_or_else(|| PolicyError::Dataset {
            path: dataset.to_path_buf(),
            message: format!("no episode {index}"),
        })?;
    let bad_seed = || PolicyError::Dataset {
        path: dataset.to_path_buf(),
        message: format!("episode {index} has no `seed` field"),
    };
    let seed = meta
        .extra
        .get("seed")
        .and_then(serde_json::Value::as_u64)
        .ok_or_else(bad_seed)?;
    let variation = match meta
        .extra
        .get("variation")
        .and_then(serde_json::Value::as_str)
    {
        Some(name) => Variation::from_name(name)?,
        None => Variation::Default,
    };
    let episode = ds.read_episode(index)?;
    let actions = episode.f32_column(columns::ACTION)?; // [T, 2]
    let states = episode.f32_column(columns::OBSERVATION_STATE)?; // [T, 5]
    let mut env = PushTEnv::try_new(PushTConfig {
        variation,
        ..PushTConfig::default()
    })?;
    env.reset(seed);
    let mut frames = vec![env.render(gif_px, false)];
    let mut max_err = 0.0_f64;
    let steps = actions.len() / 2;
    for t in 0..steps {
        let obs = env.observe();
        for (k, v) in obs.state.iter().enumerate() {
            if let Some(rec) = states.get(t * 5 + k) {
                let mut d = (v - f64::from(*rec)).abs();
                if k == 4 {
                    d = d.min(std::f64::consts::TAU - d);
                }
                max_err = max_err.max(d);
            }
        }
        let a = [f64::from(actions[2 * t]), f64::from(actions[2 * t + 1])];
        let step = env.step(&a)?;
        frames.push(env.render(gif_px, true));
        if step.done() {
            break;
        }
    }
    vigil_envs::pusht::write_gif(gif, &frames, env.control_hz())?;
    Ok(Replayed {
        steps,
        max_state_error: max_err,
    })
}
