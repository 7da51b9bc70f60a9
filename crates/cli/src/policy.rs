//! `vigil train pusht-dp`, `vigil rollout pusht`, `vigil eval pusht`: the diffusion policy on PushT.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context as _, bail};
use clap::Subcommand;
use serde_json::json;
use vigil_core::observer::{Flow, Query};
use vigil_envs::pusht::PushTEnv;
use vigil_nn::scheduler::Sampler;
use vigil_policy::diffusion::DiffusionPolicy;
use vigil_policy::episodes::{EpisodeSet, EvalSummary, FnObservers, Progress, run_episode_range};
use vigil_policy::rollout::{PushTRollout, RolloutOptions};
use vigil_policy::train::{TrainConfig, train, write_loss_plot};

use crate::monitor_vlm::{EpisodeMonitor, LiveSentinel};
use crate::util::{print_json, progress};

/// Steps of the moving mean in `loss.png`.
const LOSS_PLOT_WINDOW: usize = 200;

/// `vigil train ...`.
#[derive(Debug, Subcommand)]
pub enum TrainCommand {
    /// Train a diffusion policy on PushT demonstrations (resumes from the checkpoint in --out).
    PushtDp(TrainArgs),
}

/// `vigil train pusht-dp` options.
#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// Demonstration dataset (e.g. from `vigil collect pusht`).
    #[arg(long)]
    pub data: PathBuf,
    /// Output policy directory; a checkpoint there is resumed when its config matches.
    #[arg(long)]
    pub out: PathBuf,
    /// Gradient steps.
    #[arg(long, default_value_t = 40_000)]
    pub steps: u64,
    /// Seed of the initial weights and of every minibatch.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Minibatch size.
    #[arg(long, default_value_t = 64)]
    pub batch_size: usize,
    /// U-Net channels per level, comma-separated.
    #[arg(long, default_value = "32,64,128", value_delimiter = ',')]
    pub down_dims: Vec<usize>,
    /// Peak learning rate.
    #[arg(long, default_value_t = 1e-4)]
    pub lr: f64,
    /// Inference sampler stored with the policy: `ddpm` or `ddim-K`.
    #[arg(long, default_value = "ddim-10")]
    pub sampler: String,
    /// Prediction horizon h (actions per sampled chunk).
    #[arg(long, default_value_t = 16)]
    pub horizon: usize,
    /// Execution horizon k (actions executed per inference step; < h).
    #[arg(long, default_value_t = 8)]
    pub n_action_steps: usize,
    /// Steps between checkpoints.
    #[arg(long, default_value_t = 1000)]
    pub checkpoint_every: u64,
    /// Start again even if --out holds a checkpoint of another config.
    #[arg(long)]
    pub overwrite: bool,
    /// Optional JSON file with a full `TrainConfig` (flags above are ignored when given).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

/// Parses a sampler name, naming the flag in the error.
pub fn parse_sampler(text: &str) -> anyhow::Result<Sampler> {
    Sampler::parse(text)
        .with_context(|| format!("--sampler {text:?}: expected `ddpm` or `ddim-K` (K >= 1)"))
}

fn train_config(args: &TrainArgs) -> anyhow::Result<TrainConfig> {
    if let Some(path) = &args.config {
        return crate::util::read_json::<TrainConfig>(path);
    }
    let mut cfg = TrainConfig {
        steps: args.steps,
        seed: args.seed,
        batch_size: args.batch_size,
        down_dims: args.down_dims.clone(),
        sampler: parse_sampler(&args.sampler)?,
        checkpoint_every: args.checkpoint_every.max(1),
        horizon: args.horizon,
        n_action_steps: args.n_action_steps,
        ..TrainConfig::default()
    };
    cfg.optimizer.lr = args.lr;
    Ok(cfg)
}

/// Runs `vigil train ...`.
pub fn run_train(command: TrainCommand) -> anyhow::Result<ExitCode> {
    let TrainCommand::PushtDp(args) = command;
    let cfg = train_config(&args)?;
    let bar = progress(cfg.steps, "training");
    let start = std::time::Instant::now();
    let mut smoothed = None::<f32>;
    let report = train(&args.data, &args.out, &cfg, args.overwrite, |p| {
        if bar.position() == 0 && p.step > 1 {
            bar.set_position(p.step - 1);
            bar.reset_eta();
        }
        let s = smoothed.map_or(p.loss, |s| 0.98 * s + 0.02 * p.loss);
        smoothed = Some(s);
        bar.set_position(p.step);
        if p.step % 50 == 0 {
            bar.set_message(format!("loss {s:.4}"));
        }
        true
    })
    .with_context(|| format!("training on {}", args.data.display()))?;
    bar.finish_and_clear();
    let secs = start.elapsed().as_secs_f64();
    let plot = args.out.join("loss.png");
    write_loss_plot(&args.out.join("loss.csv"), &plot, LOSS_PLOT_WINDOW)?;
    let done = report.steps - report.resumed_from;
    print_json(&json!({
        "out": report.out,
        "steps": report.steps,
        "resumed_from": report.resumed_from,
        "final_loss": report.final_loss,
        "seconds": secs,
        "steps_per_second": done as f64 / secs.max(1e-9),
        "loss_plot": plot,
    }))?;
    Ok(ExitCode::SUCCESS)
}

/// `vigil rollout ...`.
#[derive(Debug, Subcommand)]
pub enum RolloutCommand {
    /// Roll out a diffusion policy on PushT and record every inference step (dataset layout).
    Pusht(Box<RolloutArgs>),
}

/// `vigil eval ...`.
#[derive(Debug, Subcommand)]
pub enum EvalCommand {
    /// Evaluate a diffusion policy on PushT: success rate and coverage.
    Pusht(EvalArgs),
    /// Sample a batch of chunks at a mirror-symmetric PushT state and histogram which side of the
    /// block they go round (the policy's multimodality).
    PushtModes(ModesArgs),
}

/// `vigil eval pusht-modes` options.
#[derive(Debug, clap::Args)]
pub struct ModesArgs {
    /// Policy directory.
    #[arg(long)]
    pub policy: PathBuf,
    /// Chunks to sample.
    #[arg(long, default_value_t = 256)]
    pub batch: usize,
    /// Seed of the sampling noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Distance of the agent beyond the block's stem tip along its symmetry axis, pixels.
    #[arg(long, default_value_t = 40.0)]
    pub agent_offset: f64,
    /// Write the histogram here (PNG).
    #[arg(long)]
    pub png: Option<PathBuf>,
    /// Closed-loop rollouts of the policy and of the scripted expert from the same state (0 = none).
    #[arg(long, default_value_t = 128)]
    pub rollouts: usize,
    /// Environment steps of each closed-loop rollout.
    #[arg(long, default_value_t = 120)]
    pub rollout_steps: usize,
    /// Write the histogram of the closed-loop block rotations (policy and expert) here (PNG).
    #[arg(long)]
    pub rotation_png: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// Options shared by `rollout pusht` and `eval pusht`.
#[derive(Debug, Clone, clap::Args)]
pub struct PolicyRunArgs {
    /// Policy directory (from `vigil train pusht-dp`).
    #[arg(long)]
    pub policy: PathBuf,
    /// Number of episodes.
    #[arg(long, default_value_t = 50)]
    pub episodes: usize,
    /// Seed of the first episode: episode i resets PushT with seed + i and samples with noise seeded
    /// from (seed, i).
    #[arg(long, default_value_t = 100_000)]
    pub seed: u64,
    /// PushT variation (see `vigil pusht variations`).
    #[arg(long, default_value = "default")]
    pub variation: String,
    /// Sampler override: `ddpm` or `ddim-K` (default: the policy's).
    #[arg(long)]
    pub sampler: Option<String>,
    /// Worker threads (default: one per core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Actions executed per inference step, k (default: the policy's n_action_steps).
    #[arg(long)]
    pub execution_horizon: Option<usize>,
}

/// `vigil rollout pusht` options.
#[derive(Debug, clap::Args)]
#[allow(clippy::struct_excessive_bools)] // independent command-line flags, not a state
pub struct RolloutArgs {
    #[command(flatten)]
    pub run: PolicyRunArgs,
    /// Extra sampled chunks recorded per inference step (for STAC; 0 = none).
    #[arg(long, default_value_t = 0)]
    pub batch: usize,
    /// Also record the 96 x 96 frame of every inference step.
    #[arg(long)]
    pub frames: bool,
    /// Run every episode to the step limit (300) instead of ending it at success; the label stays
    /// "coverage reached 0.90 at some step" (its first step is in the episode metadata). Successes and
    /// failures then last equally long, so a detector cannot separate them by length.
    #[arg(long)]
    pub fixed_length: bool,
    /// Output dataset directory (written atomically).
    #[arg(long)]
    pub out: PathBuf,
    /// Replace an existing dataset at --out.
    #[arg(long)]
    pub overwrite: bool,
    /// Continue an interrupted recording into the same --out (its staging directory `<out>.partial`,
    /// where episodes are written a few at a time): the same command with --resume records only the
    /// missing episodes, and the dataset comes out as if it had run whole. Not with a live monitor.
    #[arg(long)]
    pub resume: bool,
    /// Record at most N new episodes in this run, then stop with the dataset still staged: a later
    /// `--resume` completes it (spreads a long recording over several sessions).
    #[arg(long, value_name = "N")]
    pub stop_after: Option<usize>,
    /// Dataset layout: v3.0 (LeRobot 0.4 and later) or v2.1 (older LeRobot readers).
    #[arg(long, value_name = "VERSION", default_value = "v3.0")]
    pub dataset_version: vigil_data::Version,
    /// Also write one GIF per episode into this directory.
    #[arg(long)]
    pub gif_dir: Option<PathBuf>,
    /// Run Sentinel live: STAC with this calibration (from `vigil monitor calibrate`) on the sampled
    /// chunks (needs --batch), OR the VLM (--vlm ..) on the frames; alarms are printed as they happen
    /// and every score, query and verdict is recorded in `meta/sentinel.jsonl`.
    #[arg(long)]
    pub stac: Option<PathBuf>,
    /// A joint STAC + VLM calibration instead (`vigil monitor calibrate --joint-out`).
    #[arg(long)]
    pub joint: Option<PathBuf>,
    /// Stop an episode at Sentinel's first alarm (hand over to a human), before the chunk runs.
    #[arg(long)]
    pub stop_on_alarm: bool,
    #[command(flatten)]
    pub vlm: crate::monitor_vlm::VlmArgs,
}

/// `vigil eval pusht` options.
#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    #[command(flatten)]
    pub run: PolicyRunArgs,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

fn env_config(variation: &str) -> anyhow::Result<vigil_envs::pusht::PushTConfig> {
    let variation = vigil_envs::pusht::Variation::from_name(variation)
        .with_context(|| format!("--variation {variation:?}"))?;
    Ok(vigil_envs::pusht::PushTConfig {
        variation,
        ..Default::default()
    })
}

fn load_policy(path: &std::path::Path) -> anyhow::Result<DiffusionPolicy> {
    DiffusionPolicy::load(path).with_context(|| format!("loading the policy in {}", path.display()))
}

/// The episodes of `run`: `opts` with the run's sampler and execution-horizon overrides.
pub(crate) fn episode_set(
    run: &PolicyRunArgs,
    opts: &RolloutOptions,
) -> anyhow::Result<EpisodeSet> {
    let mut options = opts.clone();
    if let Some(s) = &run.sampler {
        options.sampler = Some(parse_sampler(s)?);
    }
    if run.execution_horizon.is_some() {
        options.execution_horizon = run.execution_horizon;
    }
    Ok(EpisodeSet {
        episodes: run.episodes,
        first_seed: run.seed,
        env: env_config(&run.variation)?,
        options,
    })
}

/// Runs the episodes of `set` with Sentinel live in each when `live` is given; returns each
/// episode's record with it.
pub(crate) fn run_monitored(
    policy: &DiffusionPolicy,
    set: &EpisodeSet,
    threads: Option<usize>,
    what: &str,
    live: Option<&LiveSentinel>,
) -> anyhow::Result<Vec<(PushTRollout, Option<vigil_monitor::EpisodeRecord>)>> {
    let bar = progress(set.episodes as u64, what);
    let out = run_monitored_range(policy, set, 0..set.episodes, threads, live, &|done| {
        bar.set_position(done as u64);
    })?;
    bar.finish_and_clear();
    Ok(out)
}

/// [`run_monitored`] for the episodes `indices` of `set`; `on_done` gets the count done in the range.
fn run_monitored_range(
    policy: &DiffusionPolicy,
    set: &EpisodeSet,
    indices: std::ops::Range<usize>,
    threads: Option<usize>,
    live: Option<&LiveSentinel>,
    on_done: &(dyn Fn(usize) + Sync),
) -> anyhow::Result<Vec<(PushTRollout, Option<vigil_monitor::EpisodeRecord>)>> {
    let batch = set.options.samples;
    let factory = FnObservers::new(
        |_, seed| Ok(live.map(|l| l.episode(seed)).transpose()?),
        move |m: &mut Option<EpisodeMonitor>, q: &Query<'_, PushTEnv>| {
            m.as_mut().map_or(Flow::Continue, |m| {
                Flow::continue_if(m.observe(q.env_step, q.samples, batch, q.env))
            })
        },
        |m: Option<EpisodeMonitor>, i, r: &PushTRollout| {
            Ok(m.map(|m| m.finish(i, r.success)).transpose()?)
        },
    );
    let on_progress = |p: Progress| on_done(p.done);
    Ok(run_episode_range(
        policy,
        set,
        indices,
        threads,
        &factory,
        &on_progress,
    )?)
}

/// Runs `vigil eval ...`.
pub fn run_eval(command: EvalCommand) -> anyhow::Result<ExitCode> {
    let args = match command {
        EvalCommand::Pusht(args) => args,
        EvalCommand::PushtModes(args) => return run_modes(&args),
    };
    let start = std::time::Instant::now();
    let set = episode_set(&args.run, &RolloutOptions::default())?;
    let policy = load_policy(&args.run.policy)?;
    let rollouts: Vec<_> = run_monitored(&policy, &set, args.run.threads, "evaluating", None)?
        .into_iter()
        .map(|(r, _)| r)
        .collect();
    let s = EvalSummary::of(&rollouts, &set, start.elapsed().as_secs_f64());
    if args.json {
        print_json(&s)?;
    } else {
        println!(
            "{}: success {}/{} = {:.1} % ({}), mean max coverage {:.3}, {:.1} s",
            s.variation,
            s.successes,
            s.episodes,
            100.0 * s.success_rate,
            s.success_criterion,
            s.mean_max_coverage,
            s.seconds,
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// Runs `vigil rollout ...`.
pub fn run_rollout(command: RolloutCommand) -> anyhow::Result<ExitCode> {
    let RolloutCommand::Pusht(args) = command;
    let start = std::time::Instant::now();
    let opts = RolloutOptions {
        samples: args.batch,
        frames: args.frames,
        gif_size: if args.gif_dir.is_some() { 256 } else { 0 },
        execution_horizon: args.run.execution_horizon,
        fixed_length: args.fixed_length,
        ..Default::default()
    };
    let set = episode_set(&args.run, &opts)?;
    let policy = load_policy(&args.run.policy)?;
    let live = LiveSentinel::from_args(
        args.stac.as_deref(),
        args.joint.as_deref(),
        &args.vlm,
        args.stop_on_alarm,
        args.batch,
    )?;
    let staged = vigil_data::staging_dir(&args.out)?;
    let resuming = args.resume && staged.exists();
    if (args.resume || args.stop_after.is_some()) && (live.is_some() || args.gif_dir.is_some()) {
        bail!(
            "--resume and --stop-after are for recordings without a live monitor (--stac / \
             --joint-calibration / --vlm) or --gif-dir: those write their records at the end"
        );
    }
    let mut writer = if resuming {
        vigil_data::DatasetWriter::resume(&args.out)?
    } else {
        if staged.exists() && !args.overwrite {
            bail!(
                "{} holds an unfinished recording: continue it with --resume (the same command), or \
                 start again with --overwrite",
                staged.display()
            );
        }
        vigil_policy::rollout::create_rollout_dataset(
            &args.out,
            &policy,
            &set.env,
            &opts,
            vigil_data::WriteOptions {
                overwrite: args.overwrite,
                version: args.dataset_version,
                ..vigil_data::WriteOptions::default()
            },
        )?
    };
    let run_file = writer.staging_dir().join("meta/vigil_run.json");
    let run = run_json(&args, &opts, &policy);
    // A staging directory without a run file and without episodes (left by an older vigil, which
    // wrote both at the end) has nothing to continue or to check.
    if resuming && (run_file.exists() || writer.num_episodes() > 0) {
        check_same_rollout_run(&run_file, &run)?;
    }
    crate::util::write_atomic(&run_file, &serde_json::to_vec_pretty(&run)?)?;
    let total = set.episodes;
    let first = writer.num_episodes();
    let stop_at = args.stop_after.map_or(total, |n| (first + n).min(total));
    // Episodes a few at a time, each chunk written (journaled) before the next: an interrupted
    // recording keeps what it wrote, and every episode is seeded by its index, so the chunking
    // changes nothing in the dataset.
    let threads = args
        .run
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, std::num::NonZero::get));
    let chunk = (threads.max(1) * 4).max(8);
    let bar = progress(total as u64, "rolling out");
    bar.set_position(first as u64);
    let mut rollouts = Vec::new();
    let mut records = Vec::new();
    let mut done = first;
    while done < stop_at {
        let end = (done + chunk).min(stop_at);
        let monitored = run_monitored_range(
            &policy,
            &set,
            done..end,
            args.run.threads,
            live.as_ref(),
            &|n| bar.set_position((done + n) as u64),
        )?;
        let (new, recs): (Vec<_>, Vec<_>) = monitored.into_iter().unzip();
        vigil_policy::rollout::write_rollouts_from(
            &mut writer,
            done,
            &new,
            &opts,
            args.gif_dir.as_deref(),
        )?;
        rollouts.extend(new);
        records.extend(recs);
        done = end;
    }
    bar.finish_and_clear();
    if done < total {
        eprintln!(
            "stopped after {done} of {total} episodes (--stop-after); the recording stays staged in \
             {}: continue it with --resume",
            writer.staging_dir().display()
        );
        return Ok(ExitCode::SUCCESS);
    }
    if let Some(live) = &live {
        write_sentinel_records(writer.staging_dir(), live, &records)?;
    }
    writer.finish()?;
    let s = EvalSummary::of(&rollouts, &set, start.elapsed().as_secs_f64());
    let earlier = if first > 0 {
        format!(
            " ({first} from an earlier run; the success rate is this run's {})",
            rollouts.len()
        )
    } else {
        String::new()
    };
    eprintln!(
        "wrote {}: {total} episodes{earlier}, success {:.1} % ({}), {} sampled chunks per inference \
         step, {:.1} s",
        args.out.display(),
        100.0 * s.success_rate,
        s.success_criterion,
        args.batch,
        s.seconds,
    );
    Ok(ExitCode::SUCCESS)
}

/// The settings a resumed recording must share with the staged one: every key of the run file but
/// the command line and the version.
const SAME_RUN_KEYS: [&str; 6] = [
    "policy",
    "policy_id",
    "episodes",
    "seed",
    "variation",
    "options",
];

/// Refuses to resume a staged recording of another run, naming the first setting that differs.
fn check_same_rollout_run(path: &std::path::Path, now: &serde_json::Value) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading the staged run file {}", path.display()))?;
    let before: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    let show =
        |v: Option<&serde_json::Value>| v.map_or_else(|| "missing".to_owned(), ToString::to_string);
    for key in SAME_RUN_KEYS {
        if before.get(key) != now.get(key) {
            bail!(
                "{}: --resume continues the same recording, but `{key}` was {} and is now {}",
                path.display(),
                show(before.get(key)),
                show(now.get(key)),
            );
        }
    }
    Ok(())
}

/// `meta/sentinel.jsonl`: what the records depend on, then one record per episode.
fn write_sentinel_records(
    staging: &std::path::Path,
    live: &LiveSentinel,
    records: &[Option<vigil_monitor::EpisodeRecord>],
) -> anyhow::Result<()> {
    let mut text = serde_json::to_string(&json!({"sentinel": live.describe()}))?;
    text.push('\n');
    for record in records.iter().flatten() {
        // Through a `Value`: the line's keys sorted at every level, as the records have always been.
        text.push_str(&serde_json::to_string(&serde_json::to_value(record)?)?);
        text.push('\n');
    }
    crate::util::write_atomic(&staging.join("meta/sentinel.jsonl"), text.as_bytes())
}

/// `meta/vigil_run.json`: the command and the options of a rollout run.
fn run_json(
    args: &RolloutArgs,
    opts: &RolloutOptions,
    policy: &DiffusionPolicy,
) -> serde_json::Value {
    use vigil_core::OutputGradient as _;
    let line = std::env::args().collect::<Vec<_>>().join(" ");
    json!({
        "vigil_version": env!("CARGO_PKG_VERSION"),
        "command": line,
        "policy": args.run.policy,
        // The policy's fingerprint: `vigil curate featurize` refuses rollouts of another policy.
        "policy_id": policy.model_id(),
        "episodes": args.run.episodes,
        "seed": args.run.seed,
        "variation": args.run.variation,
        "options": opts,
    })
}

/// `vigil eval pusht-modes`: [`vigil_policy::modes::pusht_modes`], printed.
fn run_modes(args: &ModesArgs) -> anyhow::Result<ExitCode> {
    use vigil_policy::modes::{LATERAL_THRESHOLD_PX, ModesConfig, ROTATION_THRESHOLD_DEG};
    let policy = load_policy(&args.policy)?;
    let config = ModesConfig {
        batch: args.batch,
        seed: args.seed,
        agent_offset_px: args.agent_offset,
        rollouts: args.rollouts,
        rollout_steps: args.rollout_steps,
    };
    let report = vigil_policy::modes::pusht_modes(
        &policy,
        &config,
        args.png.as_deref(),
        args.rotation_png.as_deref(),
    )?;
    if args.json {
        // Through a JSON value: its keys come out sorted, as they always have.
        print_json(&serde_json::to_value(&report)?)?;
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "{} chunks: {} go left (< -{LATERAL_THRESHOLD_PX} px), {} right, {} straight; lateral mean {:.1} px, std {:.1} px",
        report.batch,
        report.left,
        report.right,
        report.centre,
        report.lateral_mean_px,
        report.lateral_std_px
    );
    let c = &report.closed_loop;
    for (who, m) in [("policy", &c.policy), ("expert", &c.expert)] {
        println!(
            "closed loop, {who}: {} of {} rollouts turn the block counter-clockwise (> {ROTATION_THRESHOLD_DEG} deg), {} clockwise, {} neither, in {} steps",
            m.counter_clockwise, m.rollouts, m.clockwise, m.neither, c.steps
        );
    }
    Ok(ExitCode::SUCCESS)
}
