//! `vigil train pusht-dp`, `vigil rollout pusht`, `vigil eval pusht`: the diffusion policy on PushT.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context as _;
use clap::Subcommand;
use serde_json::json;
use vigil_nn::scheduler::Sampler;
use vigil_policy::train::{TrainConfig, train};

use crate::util::{print_json, progress};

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

/// Runs `vigil train ...`.
pub fn run_train(command: TrainCommand) -> anyhow::Result<ExitCode> {
    let TrainCommand::PushtDp(args) = command;
    let cfg = if let Some(path) = &args.config {
        crate::util::read_json::<TrainConfig>(path)?
    } else {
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
        cfg
    };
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
    write_loss_plot(&args.out.join("loss.csv"), &plot)?;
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
pub struct RolloutArgs {
    #[command(flatten)]
    pub run: PolicyRunArgs,
    /// Extra sampled chunks recorded per inference step (for STAC; 0 = none).
    #[arg(long, default_value_t = 0)]
    pub batch: usize,
    /// Also record the 96 x 96 frame of every inference step.
    #[arg(long)]
    pub frames: bool,
    /// Output dataset directory (written atomically).
    #[arg(long)]
    pub out: PathBuf,
    /// Replace an existing dataset at --out.
    #[arg(long)]
    pub overwrite: bool,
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

fn load_policy(run: &PolicyRunArgs) -> anyhow::Result<vigil_policy::diffusion::DiffusionPolicy> {
    vigil_policy::diffusion::DiffusionPolicy::load(&run.policy)
        .with_context(|| format!("loading the policy in {}", run.policy.display()))
}

fn run_episodes(
    policy: &vigil_policy::diffusion::DiffusionPolicy,
    run: &PolicyRunArgs,
    opts: &vigil_policy::rollout::RolloutOptions,
    what: &str,
) -> anyhow::Result<Vec<vigil_policy::rollout::PushTRollout>> {
    Ok(run_monitored(policy, run, opts, what, None)?
        .into_iter()
        .map(|(r, _)| r)
        .collect())
}

/// [`run_episodes`] with Sentinel live in each episode; returns each episode's record with it.
fn run_monitored(
    policy: &vigil_policy::diffusion::DiffusionPolicy,
    run: &PolicyRunArgs,
    opts: &vigil_policy::rollout::RolloutOptions,
    what: &str,
    live: Option<&crate::monitor_vlm::LiveSentinel>,
) -> anyhow::Result<
    Vec<(
        vigil_policy::rollout::PushTRollout,
        Option<serde_json::Value>,
    )>,
> {
    use rayon::prelude::*;
    let config = env_config(&run.variation)?;
    let mut opts = opts.clone();
    if let Some(s) = &run.sampler {
        opts.sampler = Some(parse_sampler(s)?);
    }
    if run.execution_horizon.is_some() {
        opts.execution_horizon = run.execution_horizon;
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(run.threads.unwrap_or(0))
        .build()?;
    let bar = progress(run.episodes as u64, what);
    let results: Vec<anyhow::Result<_>> = pool.install(|| {
        (0..run.episodes)
            .into_par_iter()
            .map(|i| {
                let seed = run.seed + i as u64;
                let sample_seed = vigil_core::rng::derive_seed(run.seed, i as u64);
                let r = match live {
                    None => vigil_policy::rollout::rollout_pusht(
                        policy,
                        &config,
                        seed,
                        sample_seed,
                        &opts,
                    )
                    .map(|r| (r, None))
                    .map_err(anyhow::Error::from),
                    Some(live) => live.episode(seed).and_then(|mut monitor| {
                        let batch = opts.samples;
                        let r = vigil_policy::rollout::rollout_pusht_observed(
                            policy,
                            &config,
                            seed,
                            sample_seed,
                            &opts,
                            &mut |env_step, samples, env| {
                                monitor.observe(env_step, samples, batch, env)
                            },
                        )?;
                        let record = monitor.finish(i, r.success)?;
                        Ok((r, Some(record)))
                    }),
                }
                .with_context(|| format!("episode {i} (seed {seed})"));
                bar.inc(1);
                r
            })
            .collect()
    });
    bar.finish_and_clear();
    results.into_iter().collect()
}

fn summary(
    rollouts: &[vigil_policy::rollout::PushTRollout],
    run: &PolicyRunArgs,
    secs: f64,
) -> serde_json::Value {
    let n = rollouts.len().max(1) as f64;
    let successes = rollouts.iter().filter(|r| r.success).count();
    json!({
        "success_rate": successes as f64 / n,
        "mean_max_coverage": rollouts.iter().map(|r| r.max_coverage).sum::<f64>() / n,
        "episodes": rollouts.len(),
        "successes": successes,
        "success_criterion": format!("coverage >= {} within 300 steps", vigil_policy::rollout::EVAL_SUCCESS_COVERAGE),
        "variation": run.variation,
        "first_seed": run.seed,
        "mean_env_steps": rollouts.iter().map(|r| r.env_steps as f64).sum::<f64>() / n,
        "failed_seeds": rollouts.iter().filter(|r| !r.success).map(|r| r.seed).collect::<Vec<_>>(),
        "seconds": secs,
    })
}

/// Runs `vigil eval ...`.
pub fn run_eval(command: EvalCommand) -> anyhow::Result<ExitCode> {
    let args = match command {
        EvalCommand::Pusht(args) => args,
        EvalCommand::PushtModes(args) => return run_modes(&args),
    };
    let start = std::time::Instant::now();
    let opts = vigil_policy::rollout::RolloutOptions::default();
    let policy = load_policy(&args.run)?;
    let rollouts = run_episodes(&policy, &args.run, &opts, "evaluating")?;
    let s = summary(&rollouts, &args.run, start.elapsed().as_secs_f64());
    if args.json {
        print_json(&s)?;
    } else {
        println!(
            "{}: success {}/{} = {:.1} % ({}), mean max coverage {:.3}, {:.1} s",
            args.run.variation,
            s["successes"],
            s["episodes"],
            100.0 * s["success_rate"].as_f64().unwrap_or(0.0),
            s["success_criterion"].as_str().unwrap_or(""),
            s["mean_max_coverage"].as_f64().unwrap_or(0.0),
            s["seconds"].as_f64().unwrap_or(0.0),
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// Runs `vigil rollout ...`.
pub fn run_rollout(command: RolloutCommand) -> anyhow::Result<ExitCode> {
    let RolloutCommand::Pusht(args) = command;
    let start = std::time::Instant::now();
    let opts = vigil_policy::rollout::RolloutOptions {
        samples: args.batch,
        frames: args.frames,
        gif_size: if args.gif_dir.is_some() { 256 } else { 0 },
        execution_horizon: args.run.execution_horizon,
        ..Default::default()
    };
    let policy = load_policy(&args.run)?;
    let spec = vigil_policy::rollout::rollout_spec(&policy, &opts);
    let mut writer = vigil_data::DatasetWriter::create_with(
        &args.out,
        spec,
        vigil_data::WriteOptions {
            overwrite: args.overwrite,
        },
    )
    .with_context(|| format!("creating dataset {}", args.out.display()))?;
    let live = crate::monitor_vlm::LiveSentinel::from_args(
        args.stac.as_deref(),
        args.joint.as_deref(),
        &args.vlm,
        args.stop_on_alarm,
        args.batch,
    )?;
    let monitored = run_monitored(&policy, &args.run, &opts, "rolling out", live.as_ref())?;
    let (rollouts, records): (Vec<_>, Vec<_>) = monitored.into_iter().unzip();
    if let Some(live) = &live {
        let mut text = serde_json::to_string(&json!({"sentinel": live.describe()}))?;
        text.push('\n');
        for record in records.iter().flatten() {
            text.push_str(&serde_json::to_string(record)?);
            text.push('\n');
        }
        crate::util::write_atomic(
            &writer.staging_dir().join("meta/sentinel.jsonl"),
            text.as_bytes(),
        )?;
    }
    for r in &rollouts {
        let buffer = vigil_policy::rollout::rollout_buffer(r, &opts)?;
        writer
            .add_episode(&buffer)
            .with_context(|| format!("writing the episode of seed {}", r.seed))?;
        if let Some(dir) = &args.gif_dir {
            let path = dir.join(format!(
                "seed{}_{}.gif",
                r.seed,
                if r.success { "success" } else { "failure" }
            ));
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            vigil_envs::pusht::write_gif(&path, &r.gif_frames, 10.0)?;
        }
    }
    let run_file = writer.staging_dir().join("meta/vigil_run.json");
    let line = std::env::args().collect::<Vec<_>>().join(" ");
    crate::util::write_atomic(
        &run_file,
        &serde_json::to_vec_pretty(&json!({
            "vigil_version": env!("CARGO_PKG_VERSION"),
            "command": line,
            "policy": args.run.policy,
            "episodes": args.run.episodes,
            "seed": args.run.seed,
            "variation": args.run.variation,
            "options": opts,
        }))?,
    )?;
    writer
        .finish()
        .with_context(|| format!("publishing {}", args.out.display()))?;
    let s = summary(&rollouts, &args.run, start.elapsed().as_secs_f64());
    eprintln!(
        "wrote {}: {} episodes, success {:.1} % ({}), {} sampled chunks per inference step, {:.1} s",
        args.out.display(),
        rollouts.len(),
        100.0 * s["success_rate"].as_f64().unwrap_or(0.0),
        s["success_criterion"].as_str().unwrap_or(""),
        args.batch,
        s["seconds"].as_f64().unwrap_or(0.0),
    );
    Ok(ExitCode::SUCCESS)
}

/// Plots `loss.csv` (step, loss, lr) as a log-scale curve: the per-step loss, a 200-step moving mean.
fn write_loss_plot(csv: &std::path::Path, png: &std::path::Path) -> anyhow::Result<()> {
    let text =
        std::fs::read_to_string(csv).with_context(|| format!("reading {}", csv.display()))?;
    let rows: Vec<(f64, f64)> = text
        .lines()
        .skip(1)
        .filter_map(|l| {
            let mut it = l.split(',');
            Some((it.next()?.parse().ok()?, it.next()?.parse().ok()?))
        })
        .collect();
    let window = 200usize;
    let mut smooth = Vec::with_capacity(rows.len());
    let mut sum = 0.0;
    for (i, (x, y)) in rows.iter().enumerate() {
        sum += y;
        if i >= window {
            sum -= rows[i - window].1;
        }
        smooth.push((*x, sum / (i + 1).min(window) as f64));
    }
    let stride = (rows.len() / 2000).max(1);
    let plot = vigil_report::LinePlot {
        title: "diffusion policy training loss (epsilon MSE)".into(),
        x_label: "step".into(),
        y_label: "loss".into(),
        log_y: true,
        series: vec![
            vigil_report::Series {
                label: "minibatch".into(),
                points: rows.iter().step_by(stride).copied().collect(),
                band: Vec::new(),
            },
            vigil_report::Series {
                label: format!("{window}-step mean"),
                points: smooth.iter().step_by(stride).copied().collect(),
                band: Vec::new(),
            },
        ],
    };
    plot.write_png(png, 900, 500)?;
    Ok(())
}

/// The mirror-symmetric state: the block on the goal's position turned by pi (so it must be rotated
/// half a turn, either way), the agent on the block's symmetry axis beyond the stem tip. The axis is the
/// square's anti-diagonal, so the walls are symmetric too. Each sampled chunk's executed actions are
/// expressed in the block frame; the sign of their mean lateral offset says which way round it goes.
fn run_modes(args: &ModesArgs) -> anyhow::Result<ExitCode> {
    use vigil_envs::pusht::geometry::GOAL_POSE;
    let policy = vigil_policy::diffusion::DiffusionPolicy::load(&args.policy)
        .with_context(|| format!("loading the policy in {}", args.policy.display()))?;
    let angle = GOAL_POSE.angle_rad + std::f64::consts::PI;
    let (sin, cos) = angle.sin_cos();
    let body = [0.0, 120.0 + args.agent_offset];
    let agent = [
        GOAL_POSE.x + cos * body[0] - sin * body[1],
        GOAL_POSE.y + sin * body[0] + cos * body[1],
    ];
    let mut env = vigil_envs::pusht::PushTEnv::try_new(vigil_envs::pusht::PushTConfig::default())?;
    let obs = env.reset_to_state(
        [agent[0], agent[1], GOAL_POSE.x, GOAL_POSE.y, angle],
        false,
        0,
    )?;
    let pose = env.sim_state().block;
    let keypoints: Vec<f32> = obs.keypoints.iter().map(|v| *v as f32).collect();
    let window: Vec<f32> = keypoints
        .iter()
        .copied()
        .cycle()
        .take(keypoints.len() * policy.config().n_obs_steps)
        .collect();
    let mut rng = vigil_core::rng::seeded(args.seed);
    let chunks = policy.sample(&window, args.batch, &mut rng)?;
    let range = policy.config().executed_range();
    let a = policy.config().action_dim;
    let (bs, bc) = pose.angle_rad.sin_cos();
    let to_block_x = |c: &[f32], i: usize| {
        let (dx, dy) = (
            f64::from(c[i * a]) - pose.x,
            f64::from(c[i * a + 1]) - pose.y,
        );
        bc * dx + bs * dy // block-frame x
    };
    // Where each chunk ends (its last predicted action, 1.4 s ahead), in the block frame.
    let h = policy.config().horizon;
    let lateral: Vec<f64> = (0..args.batch)
        .map(|b| to_block_x(chunks.sample(b), h - 1))
        .collect();
    let executed_mean: Vec<f64> = (0..args.batch)
        .map(|b| {
            range
                .clone()
                .map(|i| to_block_x(chunks.sample(b), i))
                .sum::<f64>()
                / range.len() as f64
        })
        .collect();
    let threshold = 5.0;
    let left = lateral.iter().filter(|v| **v < -threshold).count();
    let right = lateral.iter().filter(|v| **v > threshold).count();
    let n = args.batch.max(1) as f64;
    let mean = lateral.iter().sum::<f64>() / n;
    let var = lateral.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    let (edges, counts) = vigil_report::Histogram::bin(&lateral, -60.0, 60.0, 48);
    if let Some(png) = &args.png {
        vigil_report::Histogram {
            title: format!("{} sampled chunks at a mirror-symmetric state", args.batch),
            x_label: "lateral offset of the chunk's last action in the block frame (px)".into(),
            y_label: "chunks".into(),
            bin_edges: edges.clone(),
            groups: vec![(String::new(), counts.clone())],
        }
        .write_png(png, 900, 450)?;
    }
    let closed_loop = closed_loop_modes(
        &policy,
        [agent[0], agent[1], GOAL_POSE.x, GOAL_POSE.y, angle],
        args,
    )?;
    let report = json!({
        "batch": args.batch,
        "seed": args.seed,
        "closed_loop": closed_loop,
        "state": {"agent": agent, "block": [pose.x, pose.y, pose.angle_rad]},
        "left": left, "right": right, "centre": args.batch - left - right,
        "left_fraction": left as f64 / n, "right_fraction": right as f64 / n,
        "threshold_px": threshold,
        "lateral_mean_px": mean, "lateral_std_px": var.sqrt(),
        "executed_lateral_std_px": (executed_mean.iter().map(|v| v * v).sum::<f64>() / n).sqrt(),
        "measure": "block-frame x of each chunk's last predicted action (index h - 1)",
        "histogram": {"edges": edges, "counts": counts},
    });
    if args.json {
        print_json(&report)?;
    } else {
        println!(
            "{} chunks: {} go left (< -{threshold} px), {} right, {} straight; lateral mean {:.1} px, std {:.1} px",
            args.batch,
            left,
            right,
            args.batch - left - right,
            mean,
            var.sqrt()
        );
        for who in ["policy", "expert"] {
            let c = &closed_loop[who];
            println!(
                "closed loop, {who}: {} of {} rollouts turn the block counter-clockwise (> {ROTATION_THRESHOLD_DEG} deg), {} clockwise, {} neither, in {} steps",
                c["counter_clockwise"],
                c["rollouts"],
                c["clockwise"],
                c["neither"],
                args.rollout_steps
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// A closed-loop rollout counts as turning the block one way when it rotates it by more than this.
const ROTATION_THRESHOLD_DEG: f64 = 10.0;

/// Rolls the policy (sampling seeds `derive_seed(seed, i)`) and the scripted expert (episode seeds `i`,
/// whose side is drawn at random when both sides score alike) out from the same state, and counts which
/// way each turns the block: the multimodality of the demonstrations against the policy's.
fn closed_loop_modes(
    policy: &vigil_policy::diffusion::DiffusionPolicy,
    state: [f64; 5],
    args: &ModesArgs,
) -> anyhow::Result<serde_json::Value> {
    use rayon::prelude::*;
    use vigil_core::Env as _;
    use vigil_envs::pusht::expert::{ExpertConfig, PushTExpert};
    let config = vigil_envs::pusht::PushTConfig::default();
    let opts = vigil_policy::rollout::RolloutOptions {
        max_steps: args.rollout_steps,
        success_coverage: f64::INFINITY,
        initial_state: Some(state),
        ..Default::default()
    };
    let policy_deg: Vec<f64> = (0..args.rollouts)
        .into_par_iter()
        .map(|i| {
            let sample_seed = vigil_core::rng::derive_seed(args.seed, i as u64);
            let r = vigil_policy::rollout::rollout_pusht(policy, &config, 0, sample_seed, &opts)?;
            let (first, last) = (
                r.block_poses[0][2],
                r.block_poses[r.block_poses.len() - 1][2],
            );
            Ok((last - first).to_degrees())
        })
        .collect::<anyhow::Result<_>>()?;
    let expert_deg: Vec<f64> = (0..args.rollouts)
        .into_par_iter()
        .map(|i| {
            let mut env = vigil_envs::pusht::PushTEnv::try_new(config.clone())?;
            env.reset_to_state(state, false, 0)?;
            let mut expert = PushTExpert::new(ExpertConfig::default(), args.seed);
            expert.begin_episode(i as u64);
            let first = env.sim_state().block.angle_rad;
            let mut angle = first;
            for _ in 0..args.rollout_steps {
                let action = expert.act(&env);
                env.step(&action)?;
                angle = vigil_envs::pusht::geometry::unwrap_angle(
                    angle,
                    env.sim_state().block.angle_rad,
                );
            }
            Ok((angle - first).to_degrees())
        })
        .collect::<anyhow::Result<_>>()?;
    let summarise = |deg: &[f64]| {
        let ccw = deg.iter().filter(|d| **d > ROTATION_THRESHOLD_DEG).count();
        let cw = deg.iter().filter(|d| **d < -ROTATION_THRESHOLD_DEG).count();
        json!({
            "rollouts": deg.len(),
            "counter_clockwise": ccw,
            "clockwise": cw,
            "neither": deg.len() - ccw - cw,
            "rotation_deg": deg,
        })
    };
    if let Some(png) = &args.rotation_png {
        let (edges, policy_counts) = vigil_report::Histogram::bin(&policy_deg, -240.0, 240.0, 48);
        let (_, expert_counts) = vigil_report::Histogram::bin(&expert_deg, -240.0, 240.0, 48);
        vigil_report::Histogram {
            title: format!(
                "block rotation after {} steps from a mirror-symmetric state ({} rollouts each)",
                args.rollout_steps, args.rollouts
            ),
            x_label: "block rotation (deg, counter-clockwise positive)".into(),
            y_label: "rollouts".into(),
            bin_edges: edges,
            groups: vec![
                ("diffusion policy".into(), policy_counts),
                ("scripted expert (demonstrations)".into(), expert_counts),
            ],
        }
        .write_png(png, 900, 450)?;
    }
    Ok(json!({
        "steps": args.rollout_steps,
        "threshold_deg": ROTATION_THRESHOLD_DEG,
        "measure": "unwrapped block rotation between the start and the last step",
        "policy": summarise(&policy_deg),
        "expert": summarise(&expert_deg),
    }))
}
