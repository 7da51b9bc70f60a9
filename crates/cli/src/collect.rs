//! `vigil collect pusht` and `vigil expert pusht`: run the scripted expert, record or evaluate
//! ([`vigil_policy::collect`]: episode `i` of a run with `--seed S` resets PushT with seed `S + i`).

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context as _;
use clap::Subcommand;
use vigil_envs::pusht::expert::{ExpertConfig, Quality};
use vigil_envs::pusht::{PushTConfig, Variation};
use vigil_policy::collect::{CollectOptions, Collected, ExpertRun};
use vigil_policy::episodes::Progress;

use crate::util::{print_json, progress};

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
    /// Expert quality tier: high, medium or low [default: high, or the `--expert-config` file's].
    #[arg(long)]
    pub quality: Option<String>,
    /// The expert's settings as a TOML file: any fields of `ExpertConfig` (listed in docs/pusht.md),
    /// unset fields at their defaults, unknown fields an error. Saved in the dataset's
    /// `meta/vigil_run.json`.
    #[arg(long, value_name = "FILE")]
    pub expert_config: Option<PathBuf>,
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
    /// Dataset layout: v3.0 (LeRobot 0.4 and later) or v2.1 (older LeRobot readers).
    #[arg(long, value_name = "VERSION", default_value = "v3.0")]
    pub dataset_version: vigil_data::Version,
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

fn expert_run(args: &EpisodeArgs, images: bool) -> anyhow::Result<ExpertRun> {
    let env = PushTConfig {
        variation: Variation::from_name(&args.variation)?,
        observe_image: images,
        ..PushTConfig::default()
    };
    env.validate()?;
    let mut expert = match &args.expert_config {
        Some(path) => read_expert_config(path)?,
        None => ExpertConfig::default(),
    };
    if let Some(quality) = &args.quality {
        expert.quality = Quality::from_name(quality)?;
    }
    Ok(ExpertRun {
        episodes: args.episodes,
        seed: args.seed,
        env,
        expert,
    })
}

/// Reads and checks an expert settings file (TOML, the fields of [`ExpertConfig`]).
fn read_expert_config(path: &std::path::Path) -> anyhow::Result<ExpertConfig> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let config: ExpertConfig = toml::from_str(&text)
        .with_context(|| format!("parsing the expert settings {}", path.display()))?;
    config
        .validate()
        .with_context(|| format!("the expert settings {}", path.display()))?;
    Ok(config)
}

/// Collects `args.episodes` episodes into the dataset at `args.out` ([`vigil_policy::collect::collect`]);
/// returns the summaries of the episodes this run wrote.
pub fn collect(args: &CollectArgs, command_line: &str) -> anyhow::Result<Vec<Collected>> {
    let run = expert_run(&args.episodes, args.images)?;
    let opts = CollectOptions {
        resume: args.resume,
        overwrite: args.overwrite,
        stop_after: args.stop_after,
        threads: args.episodes.threads,
        dataset_version: args.dataset_version,
    };
    let bar = progress(run.episodes as u64, "collecting");
    let report = vigil_policy::collect::collect(&args.out, &run, &opts, command_line, &mut |p| {
        bar.set_position(p.done as u64);
    })?;
    bar.finish_and_clear();
    if !report.finished {
        eprintln!(
            "stopped after {} of {} episodes (--stop-after); the collection stays staged in {}: \
             continue it with --resume",
            report.done,
            report.total,
            report.staging_dir.display()
        );
    }
    Ok(report.written)
}

/// `vigil collect ...`.
pub fn run_collect(command: CollectCommand) -> anyhow::Result<ExitCode> {
    let CollectCommand::Pusht(args) = command;
    let started = Instant::now();
    let line = std::env::args().collect::<Vec<_>>().join(" ");
    let summaries = collect(&args, &line)?;
    let mean = |v: Vec<f64>| vigil_core::stats::mean_std(&v).map_or(0.0, |(mean, _)| mean);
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
        mean(summaries.iter().map(|s| s.steps as f64).collect()),
        mean(summaries.iter().map(|s| s.max_coverage).collect()),
        started.elapsed().as_secs_f64(),
    );
    if !failed.is_empty() {
        eprintln!("unsuccessful seeds (kept in the dataset, success = false): {failed:?}");
    }
    eprintln!("`vigil dataset info {}` summarises it", args.out.display());
    Ok(ExitCode::SUCCESS)
}

/// `vigil expert ...`.
pub fn run_expert(command: ExpertCommand) -> anyhow::Result<ExitCode> {
    let ExpertCommand::Pusht(args) = command;
    let run = expert_run(&args.episodes, false)?;
    let bar = progress(run.episodes as u64, "episodes");
    let on_progress = |p: Progress| bar.set_position(p.done as u64);
    let report = vigil_policy::collect::evaluate_expert(&run, args.episodes.threads, &on_progress)?;
    bar.finish_and_clear();
    if args.json {
        print_json(&report)?;
        return Ok(ExitCode::SUCCESS);
    }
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
    Ok(ExitCode::SUCCESS)
}
