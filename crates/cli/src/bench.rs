//! `vigil bench ...`: thin drivers over the benchmarks of the crates they measure
//! (`vigil_envs::pusht::bench`, `vigil_envs::table::bench`, `vigil_policy::bench`, `vigil_monitor::bench`,
//! `vigil_models::bench`), each against its baseline measured in the same run.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context as _;
use clap::Subcommand;
use serde_json::json;

use crate::util::print_json;

// `vigil bench skills`, `vigil bench stap` and `vigil bench t2m` live beside this file
// (`src/bench_skills.rs`, `src/bench_stap.rs`, `src/bench_t2m.rs`).
#[path = "bench_skills.rs"]
mod bench_skills;
#[path = "bench_stap.rs"]
mod bench_stap;
#[path = "bench_t2m.rs"]
mod bench_t2m;

/// Where a benchmark's PyTorch baseline runs.
#[derive(Debug, Clone, clap::Args)]
pub struct TorchArgs {
    /// Python of the PyTorch venv (default: .venv-torch/bin/python; made by
    /// `bash scripts/bench/setup_torch.sh`).
    #[arg(long)]
    torch_python: Option<PathBuf>,
    /// Skip the PyTorch baseline (and its checks).
    #[arg(long)]
    no_torch: bool,
}

impl TorchArgs {
    /// The venv's python, or `None` (with a note on stderr) when it is absent or skipped.
    pub fn python(&self) -> Option<PathBuf> {
        if self.no_torch {
            return None;
        }
        let python = self
            .torch_python
            .clone()
            .unwrap_or_else(|| PathBuf::from(".venv-torch/bin/python"));
        if python.exists() {
            Some(python)
        } else {
            eprintln!(
                "note: {} not found, PyTorch baseline skipped (make it with `bash scripts/bench/setup_torch.sh`)",
                python.display()
            );
            None
        }
    }
}

/// Benchmarks.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// PushT control steps per second (10 physics substeps each): vigil single-threaded, vigil with one env
    /// per core, and gym-pusht 0.1.8 (single-threaded, through the fidelity venv) in the same run.
    Pusht(PushtArgs),
    /// Diffusion-policy batch sampling (DDPM / DDIM) and training-step throughput, against PyTorch
    /// (CPU, through the torch venv) running the same network, scheduler and batch in the same run.
    Dp(crate::bench_dp::DpArgs),
    /// Table-domain primitive executions per second (uniform random actions on sampled STAP scenes),
    /// single-threaded and with one worker per core.
    Table(TableArgs),
    /// The local LLM: prefill and decode tokens per second, and scoring 5 candidates with a shared
    /// prompt cache against one prefill and against 5 independent scorings, in the same run.
    Llm(LlmArgs),
    /// STAC's per-step cost (each statistic, B sampled chunks against B) against the policy's batch
    /// sampling time at the same step, and against the NumPy reference implementation (through the
    /// monitor venv, `bash scripts/monitor/setup.sh`) in the same run.
    Stac(StacArgs),
    /// The skill library's networks: 8-head Q-ensemble and dynamics MLP inference at the CEM batch and
    /// their training steps, against PyTorch (CPU, through the torch venv) on the same networks and
    /// batches in paired runs, plus PyTorch's check of vigil's forward and backward.
    Skills(bench_skills::SkillsArgs),
    /// STAP's policy CEM (10 x 10,000 candidates, the shipped skills) with and without exact pruning,
    /// against PyTorch running the same CEM on the same networks in paired runs.
    Stap(bench_stap::StapArgs),
    /// Text2Motion instances' wall time split into LLM, STAP, simulation and the rest, against one
    /// STAP plan of the oracle's skeleton on the same instance (same CEM budget) in the same run.
    T2m(Box<bench_t2m::T2mArgs>),
    /// CUPID's featurisation: per-sample output gradient and projection of the shipped U-Net
    /// (d = 4000, 64 draws), one by one and as `vigil curate featurize` runs them, against MadryLab's
    /// traker 0.3.2 on the same network in the same run (`bash scripts/curate/setup_trak.sh`).
    Curate(CurateArgs),
}

/// `vigil bench curate` options.
#[derive(Debug, clap::Args)]
pub struct CurateArgs {
    /// Policy directory.
    #[arg(long, default_value = "models/pusht-dp")]
    policy: PathBuf,
    /// Projection dimension d.
    #[arg(long, default_value_t = 4000)]
    proj_dim: usize,
    /// Projection: srht or gaussian.
    #[arg(long, default_value = "srht")]
    projector: vigil_curate::ProjectorKind,
    /// (timestep, noise) draws per sample.
    #[arg(long, default_value_t = 64)]
    draws: usize,
    /// Samples timed (traker's projector batch is the same).
    #[arg(long, default_value_t = 16)]
    samples: usize,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Python of the traker venv (default: $TRAK_VENV/bin/python, else /work/venvs/trak/bin/python).
    #[arg(long)]
    traker_python: Option<PathBuf>,
    /// Skip the traker baseline.
    #[arg(long)]
    no_traker: bool,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

fn run_curate(args: &CurateArgs) -> anyhow::Result<ExitCode> {
    let policy = vigil_policy::diffusion::DiffusionPolicy::load(&args.policy)
        .with_context(|| format!("loading the policy in {}", args.policy.display()))?;
    let traker = if args.no_traker {
        None
    } else {
        let python = args.traker_python.clone().unwrap_or_else(|| {
            std::env::var_os("TRAK_VENV")
                .map_or_else(|| PathBuf::from("/work/venvs/trak"), PathBuf::from)
                .join("bin/python")
        });
        if python.exists() {
            Some((
                python,
                PathBuf::from("scripts/curate/trak_torch.py"),
                args.policy.clone(),
            ))
        } else {
            eprintln!(
                "note: {} not found, traker baseline skipped (make it with `bash scripts/curate/setup_trak.sh`)",
                python.display()
            );
            None
        }
    };
    let report = vigil_curate::bench::bench_featurize(
        &policy,
        &vigil_curate::bench::BenchOptions {
            projector: vigil_curate::ProjectorConfig {
                kind: args.projector,
                dim: args.proj_dim,
                seed: args.seed,
            },
            draws: args.draws,
            samples: args.samples,
            seed: args.seed,
            traker,
        },
    )?;
    if args.json {
        print_json(&report)?;
    } else {
        print!("{report}");
    }
    Ok(ExitCode::SUCCESS)
}

/// `vigil bench stac` options.
#[derive(Debug, clap::Args)]
pub struct StacArgs {
    /// Policy directory whose sampling time is the reference.
    #[arg(long, default_value = "models/pusht-dp")]
    policy: std::path::PathBuf,
    /// Sampled chunks per step (each batch).
    #[arg(long, default_value_t = 256)]
    batch: usize,
    /// Timed STAC calls per statistic.
    #[arg(long, default_value_t = 100)]
    repeats: usize,
    /// Timed policy sampling calls (1 + B chunks each).
    #[arg(long, default_value_t = 5)]
    sampling_repeats: usize,
    /// Python with numpy and scipy (default: .venv-monitor/bin/python when it exists; `none` skips).
    #[arg(long)]
    python: Option<String>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

/// `vigil bench llm` options.
#[derive(Debug, clap::Args)]
pub struct LlmArgs {
    /// Prompt length in tokens.
    #[arg(long, default_value_t = 128)]
    prompt_tokens: usize,
    /// Tokens per decode timing.
    #[arg(long, default_value_t = 32)]
    decode_tokens: usize,
    /// Timings per measurement; medians are reported.
    #[arg(long, default_value_t = 5)]
    repeats: usize,
    /// Weight formats to measure (repeatable): f32, quantized, mixed.
    #[arg(long = "weights", default_values_t = vec!["f32".to_string()])]
    weights: Vec<String>,
    /// A GGUF file instead of the embedded default.
    #[arg(long)]
    gguf: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

fn run_llm(args: &LlmArgs) -> anyhow::Result<ExitCode> {
    use vigil_models::{LocalConfig, LocalModel, WeightFormat, bench};
    let config = bench::BenchConfig {
        prompt_tokens: args.prompt_tokens,
        decode_tokens: args.decode_tokens,
        repeats: args.repeats,
    };
    let mut reports = Vec::new();
    for w in &args.weights {
        let local = LocalConfig {
            gguf: args.gguf.clone(),
            weights: w.parse::<WeightFormat>()?,
            seed: 0,
            // The bench times prefills: no prompt may be served from the previous call's cache.
            reuse_prefix: false,
        };
        let start = std::time::Instant::now();
        let model = LocalModel::from_config(&local).context("loading the local model")?;
        let load_secs = start.elapsed().as_secs_f64();
        let report = bench::run(&model, &config)?;
        if !args.json {
            println!(
                "{w:>9}: load {load_secs:.2} s | prefill {:.0} tok/s | decode {:.1} tok/s | score {} candidates: shared {:.3} s = {:.2}x one prefill, independent {:.2}x shared",
                report.prefill_tokens_per_sec.median,
                report.decode_tokens_per_sec.median,
                report.candidates,
                report.shared_scoring_secs.median,
                report.shared_over_prefill,
                report.independent_over_shared,
            );
        }
        let mut v = serde_json::to_value(&report)?;
        v["load_secs"] = serde_json::json!(load_secs);
        reports.push(v);
    }
    if args.json {
        print_json(&serde_json::json!({ "reports": reports }))?;
    }
    Ok(ExitCode::SUCCESS)
}

/// `vigil bench table` options.
#[derive(Debug, clap::Args)]
pub struct TableArgs {
    /// Executions per timing.
    #[arg(long, default_value_t = 2_000)]
    executions: u64,
    /// Timings; medians are reported.
    #[arg(long, default_value_t = 3)]
    repeats: usize,
    /// Seed of the scenes and actions.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

fn run_table(args: &TableArgs) -> anyhow::Result<ExitCode> {
    use vigil_envs::table::bench;
    let report = bench::bench(&bench::BenchOptions {
        executions: args.executions,
        repeats: args.repeats,
        seed: args.seed,
        threads: available_threads(),
    })?;
    if args.json {
        print_json(&report)?;
    } else {
        println!("{}", serde_json::to_string_pretty(&report)?);
    }
    Ok(ExitCode::SUCCESS)
}

fn available_threads() -> usize {
    std::thread::available_parallelism().map_or(1, std::num::NonZero::get)
}

/// `vigil bench pusht` options.
#[derive(Debug, clap::Args)]
pub struct PushtArgs {
    /// Control steps per timing.
    #[arg(long, default_value_t = 20_000)]
    steps: u64,
    /// Timings per engine; medians are reported.
    #[arg(long, default_value_t = 5)]
    repeats: usize,
    /// Seed of the random actions.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Python of the gym-pusht venv (default: $VIGIL_FIDELITY_VENV/bin/python or .venv-fidelity/bin/python;
    /// made by `bash scripts/fidelity/setup.sh`).
    #[arg(long)]
    gym_python: Option<PathBuf>,
    /// Skip the gym-pusht baseline.
    #[arg(long)]
    no_gym: bool,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

fn default_gym_python() -> PathBuf {
    std::env::var_os("VIGIL_FIDELITY_VENV")
        .map_or_else(|| PathBuf::from(".venv-fidelity"), PathBuf::from)
        .join("bin/python")
}

/// Runs a benchmark.
pub fn run(command: Command) -> anyhow::Result<ExitCode> {
    let args = match command {
        Command::Pusht(args) => args,
        Command::Table(args) => return run_table(&args),
        Command::Dp(args) => return crate::bench_dp::run(&args),
        Command::Llm(args) => return run_llm(&args),
        Command::Stac(args) => return run_stac(&args),
        Command::Skills(args) => return bench_skills::run(&args),
        Command::Stap(args) => return bench_stap::run(&args),
        Command::T2m(args) => return bench_t2m::run(&args),
        Command::Curate(args) => return run_curate(&args),
    };
    run_pusht(&args)
}

fn run_pusht(args: &PushtArgs) -> anyhow::Result<ExitCode> {
    use vigil_envs::pusht::bench::{BenchOptions, GymBaseline, bench};
    let gym = if args.no_gym {
        GymBaseline::Skip("skipped (--no-gym)".to_owned())
    } else {
        let python = args.gym_python.clone().unwrap_or_else(default_gym_python);
        if python.exists() {
            GymBaseline::Python(python)
        } else {
            GymBaseline::Skip(format!(
                "{} not found: run `bash scripts/fidelity/setup.sh` for the gym-pusht baseline",
                python.display()
            ))
        }
    };
    let opts = BenchOptions {
        steps: args.steps,
        repeats: args.repeats,
        seed: args.seed,
        threads: available_threads(),
    };
    let report = bench(&vigil_envs::pusht::PushTConfig::default(), &opts, &gym)?;
    if args.json {
        print_json(&report)?;
    } else {
        println!("{report}");
    }
    Ok(ExitCode::SUCCESS)
}

fn run_stac(args: &StacArgs) -> anyhow::Result<ExitCode> {
    use vigil_monitor::bench::{NumpyTimings, compare, comparison_table};
    let policy = vigil_policy::diffusion::DiffusionPolicy::load(&args.policy)
        .with_context(|| format!("loading the policy in {}", args.policy.display()))?;
    let pc = policy.config().clone();
    let sampling_s =
        vigil_policy::bench::time_sampling(&policy, 1 + args.batch, args.sampling_repeats)?;
    let k = pc.n_action_steps;
    let report =
        vigil_monitor::bench_stac(args.batch, pc.horizon, k, pc.action_dim, args.repeats, 0)?;
    let default_python = std::path::Path::new(".venv-monitor/bin/python");
    let python = match args.python.as_deref() {
        Some("none") => None,
        Some(p) => Some(PathBuf::from(p)),
        None => default_python
            .exists()
            .then(|| default_python.to_path_buf()),
    };
    let numpy = match &python {
        Some(py) => NumpyTimings::measure(py, args.batch)?,
        None => NumpyTimings::default(),
    };
    let rows = compare(&report, sampling_s, &numpy);
    if args.json {
        print_json(&json!({
            "batch": args.batch,
            "horizon": pc.horizon,
            "execution_horizon": k,
            "overlap": format!("{} x {}", pc.horizon - k, pc.action_dim),
            "sampler": pc.sampler,
            "sampling_chunks": 1 + args.batch,
            "sampling_median_s": sampling_s,
            "threads": available_threads(),
            "stac_threads": 1,
            "numpy": numpy.about,
            "rows": rows,
        }))?;
    } else {
        println!(
            "policy sampling of {} chunks ({:?}): {:.1} ms (median of {})",
            1 + args.batch,
            pc.sampler,
            sampling_s * 1e3,
            args.sampling_repeats.max(1)
        );
        print!("{}", comparison_table(&rows));
    }
    Ok(ExitCode::SUCCESS)
}
