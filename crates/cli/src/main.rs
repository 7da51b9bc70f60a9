//! `vigil`: the command-line program of the vigil toolkit, a thin layer over its libraries.
//!
//! Exit codes: 0 success; 1 an error (printed with its causes); 2 bad usage (clap); 3 `dataset validate`
//! found problems.

mod bench;
mod bench_dp;
mod collect;
mod curate;
mod dataset;
mod instruct;
mod lerobot;
mod llm;
mod monitor;
mod monitor_vlm;
mod plan;
mod policy;
mod pusht;
mod quickstart;
mod skills;
mod table;
mod util;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// vigil keeps learned robot policies reliable at deployment time.
#[derive(Debug, Parser)]
#[command(
    name = "vigil",
    version,
    about = "vigil keeps learned robot policies reliable at deployment time.",
    long_about = None
)]
struct Cli {
    /// Log level filter for stderr (e.g. `info`, `debug`, `vigil_envs=trace`); also `RUST_LOG`.
    #[arg(long, global = true, default_value = "warn")]
    log: String,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The most complete end-to-end pipeline so far, on the embedded defaults: collect expert
    /// demonstrations on PushT, validate the dataset, replay it into a GIF, watch the shipped policy
    /// with STAC, sample the table-domain tasks, try the shipped skills, plan and execute a STAP task,
    /// run a Text2Motion instruction, and rank the demonstrations with CUPID.
    Quickstart(quickstart::Args),
    /// Inspect and validate datasets (LeRobot v2.1 layout).
    #[command(subcommand)]
    Dataset(dataset::Command),
    /// The PushT domain: variations, replaying actions, coverage of poses.
    #[command(subcommand)]
    Pusht(pusht::Command),
    /// The table domain (STAP, Text2Motion): tasks, sampled scenes, executing plans.
    #[command(subcommand)]
    Table(table::Command),
    /// The skill library of the table domain: training data (and, next, models and their evaluation).
    #[command(subcommand)]
    Skills(skills::Command),
    /// STAP: plan a task's skill parameters with the learned skill models and execute them
    /// (`vigil plan TASK`), or evaluate planners over many instances (`vigil plan eval`).
    Plan(plan::PlanArgs),
    /// TAMP: skeletons reaching a goal by symbolic search (PDDL), each planned with STAP; the one
    /// with the highest predicted success is executed.
    Tamp(plan::TampArgs),
    /// Text2Motion: a language instruction to a skill plan (LLM goal prediction and proposals,
    /// verified by STAP), executed in the table domain; or an evaluation over tasks and seeds.
    Instruct(Box<instruct::InstructArgs>),
    /// CUPID: curate demonstrations by their influence on the policy's closed-loop success
    /// (featurize, score, filter, select).
    #[command(subcommand)]
    Curate(curate::Command),
    /// Collect demonstrations with a scripted expert.
    #[command(subcommand)]
    Collect(collect::CollectCommand),
    /// Evaluate a scripted expert.
    #[command(subcommand)]
    Expert(collect::ExpertCommand),
    /// Train policies.
    #[command(subcommand)]
    Train(policy::TrainCommand),
    /// Roll out policies and record every inference step.
    #[command(subcommand)]
    Rollout(policy::RolloutCommand),
    /// Evaluate policies.
    #[command(subcommand)]
    Eval(policy::EvalCommand),
    /// Failure detectors (STAC and baselines): calibrate on rollouts, evaluate, print scores.
    #[command(subcommand)]
    Monitor(monitor::Command),
    /// Language models: generate text and score continuations (local GGUF or OpenAI-compatible HTTP).
    #[command(subcommand)]
    Llm(llm::Command),
    /// Benchmarks that print ratios against a baseline measured in the same run.
    #[command(subcommand)]
    Bench(bench::Command),
    /// Write policies for other tools (LeRobot).
    #[command(subcommand)]
    Export(lerobot::ExportCommand),
    /// Read policies of other tools (LeRobot).
    #[command(subcommand)]
    Import(lerobot::ImportCommand),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    init_logging(&cli.log);
    match run(cli.command) {
        Ok(code) => code,
        Err(err) => {
            if is_broken_pipe(&err) {
                return ExitCode::SUCCESS;
            }
            eprintln!("error: {err:#}");
            ExitCode::from(1)
        }
    }
}

fn run(command: Command) -> anyhow::Result<ExitCode> {
    match command {
        Command::Quickstart(args) => quickstart::run(&args),
        Command::Dataset(c) => dataset::run(c),
        Command::Pusht(c) => pusht::run(c),
        Command::Table(c) => table::run(c),
        Command::Skills(c) => skills::run(c),
        Command::Plan(a) => plan::run(a),
        Command::Tamp(a) => plan::run_tamp(&a),
        Command::Instruct(a) => instruct::run(&a),
        Command::Curate(c) => curate::run(c),
        Command::Collect(c) => collect::run_collect(c),
        Command::Expert(c) => collect::run_expert(c),
        Command::Train(c) => policy::run_train(c),
        Command::Rollout(c) => policy::run_rollout(c),
        Command::Eval(c) => policy::run_eval(c),
        Command::Llm(c) => llm::run(c),
        Command::Monitor(c) => monitor::run(c),
        Command::Bench(c) => bench::run(c),
        Command::Export(c) => lerobot::run_export(c),
        Command::Import(c) => lerobot::run_import(c),
    }
}

fn init_logging(level: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .or_else(|_| tracing_subscriber::EnvFilter::try_new(level))
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    // Closed spans print their busy and idle time: `RUST_LOG=debug` shows where time goes (policy
    // sampling, the expert's planning, the scorer).
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_span_events(tracing_subscriber::fmt::format::FmtSpan::CLOSE)
        .with_writer(std::io::stderr)
        .init();
}

fn is_broken_pipe(err: &anyhow::Error) -> bool {
    err.chain().any(|e| {
        e.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
            || e.downcast_ref::<serde_json::Error>()
                .is_some_and(|j| j.io_error_kind() == Some(std::io::ErrorKind::BrokenPipe))
    })
}
