//! `vigil collect pusht` and `vigil expert pusht`: run the scripted expert, record or evaluate.
//!
//! Episode `i` of a run with `--seed S` resets PushT with seed `S + i` (the same reset as gym-pusht's
//! `reset(seed=S + i)`), and the expert draws its own randomness from a stream derived from that seed, so
//! every episode is reproducible on its own and episodes can be computed in parallel, in any order.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context as _;
use clap::Subcommand;
use rayon::prelude::*;
use serde::Serialize;
use serde_json::json;
use vigil_core::Env as _;
use vigil_data::{DType, DatasetSpec, DatasetWriter, EpisodeBuffer, FeatureSpec};
use vigil_envs::pusht::expert::{EpisodeResult, ExpertConfig, PushTExpert, Quality, run_episode};
use vigil_envs::pusht::{PushTConfig, PushTEnv, Variation};

use crate::util::{print_json, progress, write_atomic};

/// The expert's own seed; each episode's stream is derived from it and the episode's reset seed
/// (`PushTExpert::begin_episode`), so `collect` and `expert` run the same episode for the same seed.
const EXPERT_SEED: u64 = 0;

/// The task string of PushT datasets.
pub const PUSHT_TASK: &str = "Push the T-shaped block onto the T-shaped target.";

/// `vigil collect ...`.
#[derive(Debug, Subcommand)]
pub enum CollectCommand {
    /// Write expert demonstrations on PushT to a dataset (LeRobot v2.1 layout).
    Pusht(CollectArgs),
}

/// `vigil expert ...`.
#[derive(Debug, Subcommand)]
pub enum ExpertCommand {
    /// Run the PushT expert and report its success rate.
    Pusht(ExpertArgs),
}

/// Options shared by `collect pusht` and `expert pusht`.
#[derive(Debug, Clone, clap::Args)]
pub struct EpisodeArgs {
    /// Number of episodes.
    #[arg(long, default_value_t = 10)]
    pub episodes: usize,
    /// Seed of the first episode; episode i resets with seed + i.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Expert quality tier: high, medium or low.
    #[arg(long, default_value = "high")]
    pub quality: String,
    /// PushT variation (see `vigil pusht variations`).
    #[arg(long, default_value = "default")]
    pub variation: String,
    /// Worker threads (default: one per core).
    #[arg(long)]
    pub threads: Option<usize>,
}

/// `vigil collect pusht` options.
#[derive(Debug, Clone, clap::Args)]
pub struct CollectArgs {
    #[command(flatten)]
    pub episodes: EpisodeArgs,
    /// Output dataset directory (written atomically: it appears only when complete).
    #[arg(long)]
    pub out: PathBuf,
    /// Also record the 96 x 96 observation image (PNG) of every frame.
    #[arg(long)]
    pub images: bool,
    /// Continue an interrupted collection into the same --out (its staging directory `<out>.partial`).
    #[arg(long)]
    pub resume: bool,
    /// Replace an existing dataset at --out.
    #[arg(long)]
    pub overwrite: bool,
    /// Write at most N new episodes in this run, then stop with the collection still staged: a later
    /// `--resume` completes it (spreads a long collection over several sessions).
    #[arg(long, value_name = "N")]
    pub stop_after: Option<usize>,
}

/// `vigil expert pusht` options.
#[derive(Debug, Clone, clap::Args)]
pub struct ExpertArgs {
    #[command(flatten)]
    pub episodes: EpisodeArgs,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// The resolved settings of a collection run, saved beside its outputs.
#[derive(Debug, Clone, Serialize)]
pub struct ResolvedRun {
    /// The vigil version.
    pub vigil_version: &'static str,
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

/// One recorded episode.
pub struct Recorded {
    /// Reset seed.
    pub seed: u64,
    /// Success.
    pub success: bool,
    /// Largest coverage reached.
    pub max_coverage: f64,
    /// Steps taken.
    pub steps: usize,
    /// The dataset episode.
    pub buffer: EpisodeBuffer,
}

fn resolve(args: &EpisodeArgs, images: bool) -> anyhow::Result<(PushTConfig, ExpertConfig)> {
    let variation = Variation::from_name(&args.variation)?;
    let quality = Quality::from_name(&args.quality)?;
    let env = PushTConfig {
        variation,
        observe_image: images,
        ..PushTConfig::default()
    };
    env.validate()?;
    let expert = ExpertConfig {
        quality,
        ..ExpertConfig::default()
    };
    Ok((env, expert))
}

/// Runs one expert episode and records it.
pub fn record_episode(
    env_config: &PushTConfig,
    expert_config: &ExpertConfig,
    seed: u64,
) -> anyhow::Result<Recorded> {
    let mut env = PushTEnv::try_new(env_config.clone())?;
    let mut expert = PushTExpert::new(expert_config.clone(), EXPERT_SEED);
    let mut obs = env.reset(seed);
    expert.begin_episode(seed);
    let mut state = Vec::new();
    let mut keypoints = Vec::new();
    let mut action = Vec::new();
    let mut reward = Vec::new();
    let mut coverage = Vec::new();
    let mut done = Vec::new();
    let mut success_col = Vec::new();
    let mut images = Vec::new();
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
    buffer.set("observation.state", state);
    buffer.set("observation.keypoints", keypoints);
    buffer.set("action", action);
    buffer.set("next.reward", reward);
    buffer.set("next.coverage", coverage);
    buffer.set("next.done", done);
    buffer.set("next.success", success_col);
    if env_config.observe_image {
        buffer.set("observation.image", vigil_data::ColumnData::Image(images));
    }
    let params = env.variation_params();
    buffer.extra.insert("seed".into(), seed.into());
    buffer
        .extra
        .insert("variation".into(), env_config.variation.name().into());
    buffer
        .extra
        .insert("variation_params".into(), serde_json::to_value(params)?);
    buffer
        .extra
        .insert("quality".into(), expert_config.quality.name().into());
    buffer
        .extra
        .insert("expert".into(), "pusht-sampling-planner".into());
    // Which way the expert went around the block, primitive by primitive (its multimodality).
    buffer.extra.insert(
        "approach_sides".into(),
        serde_json::to_value(expert.side_counts())?,
    );
    buffer.extra.insert("max_coverage".into(), json!(max_cov));
    buffer
        .extra
        .insert("final_coverage".into(), json!(final_cov));
    Ok(Recorded {
        seed,
        success,
        max_coverage: max_cov,
        steps,
        buffer,
    })
}

/// The dataset spec of PushT demonstrations.
pub fn pusht_spec(images: bool) -> DatasetSpec {
    let names =
        |n: &[&str]| serde_json::Value::from(n.iter().map(|s| (*s).to_owned()).collect::<Vec<_>>());
    let mut spec = DatasetSpec::new(10, "pusht")
        .with_feature(
            "observation.state",
            FeatureSpec::new(DType::Float32, [5]).with_names(names(&[
                "agent_x",
                "agent_y",
                "block_x",
                "block_y",
                "block_angle",
            ])),
        )
        .with_feature(
            "observation.keypoints",
            FeatureSpec::new(DType::Float32, [20]),
        )
        .with_feature(
            "action",
            FeatureSpec::new(DType::Float32, [2]).with_names(names(&["target_x", "target_y"])),
        )
        .with_feature("next.reward", FeatureSpec::new(DType::Float32, [1]))
        .with_feature("next.coverage", FeatureSpec::new(DType::Float32, [1]))
        .with_feature("next.done", FeatureSpec::new(DType::Bool, [1]))
        .with_feature("next.success", FeatureSpec::new(DType::Bool, [1]));
    if images {
        spec = spec.with_feature(
            "observation.image",
            FeatureSpec::new(DType::Image, [96, 96, 3]),
        );
    }
    spec
}

fn pool(threads: Option<usize>) -> anyhow::Result<rayon::ThreadPool> {
    let n = threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, std::num::NonZero::get));
    rayon::ThreadPoolBuilder::new()
        .num_threads(n.max(1))
        .build()
        .context("starting worker threads")
}

/// Summary of one collected episode.
#[derive(Debug, Clone, Copy)]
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

/// A resumed collection must continue the same run: same seeds, env, expert and columns.
fn check_same_run(path: &Path, now: &ResolvedRun) -> anyhow::Result<()> {
    let before: serde_json::Value = crate::util::read_json(path)?;
    let now = serde_json::to_value(now)?;
    for key in ["seed", "env", "expert", "images"] {
        if before.get(key) != now.get(key) {
            anyhow::bail!(
                "{}: the staged collection was started with {key} = {}, this run has {key} = {}; \
                 resume with the same options or pass --overwrite",
                path.display(),
                before
                    .get(key)
                    .map_or_else(|| "nothing".to_owned(), ToString::to_string),
                now.get(key)
                    .map_or_else(|| "nothing".to_owned(), ToString::to_string),
            );
        }
    }
    Ok(())
}

/// Collects `args.episodes` episodes into the dataset at `out`; returns the recorded summaries.
pub fn collect(args: &CollectArgs, command_line: &str) -> anyhow::Result<Vec<Collected>> {
    let (env_config, expert_config) = resolve(&args.episodes, args.images)?;
    let spec = pusht_spec(args.images);
    let staged = vigil_data::staging_dir(&args.out)?;
    if staged.exists() && !args.resume && !args.overwrite {
        anyhow::bail!(
            "{} holds an unfinished collection: pass --resume to continue it or --overwrite to start over",
            staged.display()
        );
    }
    let mut writer = if args.resume && staged.exists() {
        DatasetWriter::resume(&args.out)
            .with_context(|| format!("resuming {}", args.out.display()))?
    } else {
        DatasetWriter::create_with(
            &args.out,
            spec,
            vigil_data::WriteOptions {
                overwrite: args.overwrite,
            },
        )
        .with_context(|| format!("creating dataset {}", args.out.display()))?
    };
    let total = args.episodes.episodes;
    let resolved = ResolvedRun {
        vigil_version: env!("CARGO_PKG_VERSION"),
        command: command_line.to_owned(),
        episodes: total,
        seed: args.episodes.seed,
        env: env_config.clone(),
        expert: expert_config.clone(),
        images: args.images,
    };
    let run_file = writer.staging_dir().join("meta/vigil_run.json");
    if args.resume && run_file.exists() {
        check_same_run(&run_file, &resolved)?;
    }
    write_atomic(&run_file, &serde_json::to_vec_pretty(&resolved)?)?;
    let done = writer.num_episodes();
    let bar = progress(total as u64, "collecting");
    bar.set_position(done as u64);
    let pool = pool(args.episodes.threads)?;
    let mut summaries = Vec::new();
    let batch = pool.current_num_threads().max(1) * 2;
    let mut next = done;
    let stop_at = args.stop_after.map_or(total, |n| (done + n).min(total));
    while next < stop_at {
        let end = (next + batch).min(stop_at);
        let seeds: Vec<u64> = (next..end).map(|i| args.episodes.seed + i as u64).collect();
        let recorded: Vec<anyhow::Result<Recorded>> = pool.install(|| {
            seeds
                .par_iter()
                .map(|&s| record_episode(&env_config, &expert_config, s))
                .collect()
        });
        for r in recorded {
            let r = r?;
            writer
                .add_episode(&r.buffer)
                .with_context(|| format!("writing the episode of seed {}", r.seed))?;
            summaries.push(Collected {
                seed: r.seed,
                success: r.success,
                steps: r.steps,
                max_coverage: r.max_coverage,
            });
            bar.inc(1);
        }
        next = end;
    }
    bar.finish_and_clear();
    if stop_at < total {
        eprintln!(
            "stopped after {stop_at} of {total} episodes (--stop-after); the collection stays staged in {}: \
             continue it with --resume",
            writer.staging_dir().display()
        );
        return Ok(summaries);
    }
    writer
        .finish()
        .with_context(|| format!("publishing {}", args.out.display()))?;
    Ok(summaries)
}

/// `vigil collect ...`.
pub fn run_collect(command: CollectCommand) -> anyhow::Result<ExitCode> {
    let CollectCommand::Pusht(args) = command;
    let started = Instant::now();
    let line = std::env::args().collect::<Vec<_>>().join(" ");
    let summaries = collect(&args, &line)?;
    let n = summaries.len().max(1) as f64;
    let successes = summaries.iter().filter(|s| s.success).count();
    let failed: Vec<u64> = summaries
        .iter()
        .filter(|s| !s.success)
        .map(|s| s.seed)
        .collect();
    eprintln!(
        "wrote {}: {} new episodes ({} successful, mean {:.0} steps, mean max coverage {:.3}) in {:.1} s",
        args.out.display(),
        summaries.len(),
        successes,
        summaries.iter().map(|s| s.steps as f64).sum::<f64>() / n,
        summaries.iter().map(|s| s.max_coverage).sum::<f64>() / n,
        started.elapsed().as_secs_f64(),
    );
    if !failed.is_empty() {
        eprintln!("unsuccessful seeds (kept in the dataset, success = false): {failed:?}");
    }
    eprintln!("`vigil dataset info {}` summarises it", args.out.display());
    Ok(ExitCode::SUCCESS)
}

/// Summary of an expert evaluation.
#[derive(Debug, Clone, Serialize)]
pub struct ExpertReport {
    /// Fraction of episodes with coverage > 0.95 within 300 steps.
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

/// Evaluates the expert.
pub fn evaluate(args: &EpisodeArgs) -> anyhow::Result<ExpertReport> {
    let (env_config, expert_config) = resolve(args, false)?;
    let pool = pool(args.threads)?;
    let bar = progress(args.episodes as u64, "episodes");
    let started = Instant::now();
    let results: Vec<anyhow::Result<EpisodeResult>> = pool.install(|| {
        (0..args.episodes)
            .into_par_iter()
            .map(|i| {
                let seed = args.seed + i as u64;
                let mut env = PushTEnv::try_new(env_config.clone())?;
                let mut expert = PushTExpert::new(expert_config.clone(), EXPERT_SEED);
                // Resets with `seed` and starts the expert's episode, as `record_episode` does.
                let r = run_episode(&mut env, &mut expert, seed);
                bar.inc(1);
                Ok(r)
            })
            .collect()
    });
    bar.finish_and_clear();
    let results: Vec<_> = results.into_iter().collect::<anyhow::Result<_>>()?;
    let n = results.len().max(1) as f64;
    Ok(ExpertReport {
        success_rate: results.iter().filter(|r| r.success).count() as f64 / n,
        mean_coverage: results.iter().map(|r| r.max_coverage).sum::<f64>() / n,
        mean_final_coverage: results.iter().map(|r| r.final_coverage).sum::<f64>() / n,
        mean_steps: results.iter().map(|r| r.steps as f64).sum::<f64>() / n,
        episodes: results.len(),
        seed: args.seed,
        quality: expert_config.quality.name().to_owned(),
        variation: env_config.variation.name().to_owned(),
        seconds: started.elapsed().as_secs_f64(),
        failed_seeds: results
            .iter()
            .filter(|r| !r.success)
            .map(|r| r.seed)
            .collect(),
    })
}

/// `vigil expert ...`.
pub fn run_expert(command: ExpertCommand) -> anyhow::Result<ExitCode> {
    let ExpertCommand::Pusht(args) = command;
    let report = evaluate(&args.episodes)?;
    if args.json {
        print_json(&report)?;
    } else {
        println!(
            "PushT expert ({}, {}): success {:.1} % over {} episodes (seeds {}..{}), mean max coverage {:.3}, mean steps {:.0}, {:.1} s",
            report.quality,
            report.variation,
            100.0 * report.success_rate,
            report.episodes,
            report.seed,
            report.seed + report.episodes as u64,
            report.mean_coverage,
            report.mean_steps,
            report.seconds
        );
        if !report.failed_seeds.is_empty() {
            println!("failed seeds: {:?}", report.failed_seeds);
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// What replaying a recorded episode gave.
pub struct Replayed {
    /// Steps replayed.
    pub steps: usize,
    /// Largest difference between a recorded `observation.state` value and the replayed one.
    pub max_state_error: f64,
}

/// Replays episode `index` of a PushT dataset (its reset seed and recorded actions) and writes a 256 x 256
/// GIF of it; checks the replayed states against the recorded ones.
pub fn replay_episode_gif(dataset: &Path, index: usize, gif: &Path) -> anyhow::Result<Replayed> {
    let ds = vigil_data::Dataset::open(dataset)?;
    let meta = ds
        .episodes()
        .get(index)
        .with_context(|| format!("{}: no episode {index}", dataset.display()))?;
    let seed = meta
        .extra
        .get("seed")
        .and_then(serde_json::Value::as_u64)
        .with_context(|| format!("{}: episode {index} has no `seed` field", dataset.display()))?;
    let variation = match meta
        .extra
        .get("variation")
        .and_then(serde_json::Value::as_str)
    {
        Some(name) => Variation::from_name(name)?,
        None => Variation::Default,
    };
    let episode = ds.read_episode(index)?;
    let actions = episode.f32_column("action")?;
    let states = episode.f32_column("observation.state")?;
    let mut env = PushTEnv::try_new(PushTConfig {
        variation,
        ..PushTConfig::default()
    })?;
    env.reset(seed);
    let mut frames = vec![env.render(256, false)];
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
        frames.push(env.render(256, true));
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
