//! `vigil bench pusht`: simulator throughput against gym-pusht, measured in the same run.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context as _, bail};
use clap::Subcommand;
use serde::Serialize;
use vigil_envs::pusht::PushTConfig;
use vigil_envs::pusht::bench::{Throughput, Workload, run_parallel, run_workload};

use crate::util::print_json;
use serde_json::json;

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
    let threads = std::thread::available_parallelism().map_or(1, std::num::NonZero::get);
    let scenes = bench::scenes(args.seed)?;
    let repeats = args.repeats.max(1);
    let single: Vec<bench::Throughput> = (0..repeats)
        .map(|r| bench::run(&scenes, args.executions, args.seed + r as u64))
        .collect();
    let parallel: Vec<f64> = (0..repeats)
        .map(|r| {
            let start = std::time::Instant::now();
            let done: u64 = rayon::iter::ParallelIterator::sum(rayon::iter::ParallelIterator::map(
                rayon::iter::IntoParallelIterator::into_par_iter(0..threads),
                |t| {
                    bench::run(
                        &scenes,
                        args.executions,
                        vigil_core::rng::derive_seed(args.seed + r as u64, t as u64),
                    )
                    .executions
                },
            ));
            done as f64 / start.elapsed().as_secs_f64()
        })
        .collect();
    let report = serde_json::json!({
        "executions_per_timing": args.executions,
        "repeats": repeats,
        "single_thread_executions_per_sec": summarize(single.iter().map(bench::Throughput::per_second).collect()),
        "parallel_executions_per_sec": summarize(parallel),
        "threads": threads,
        "success_rate": single[0].successes as f64 / single[0].executions.max(1) as f64,
        "mean_physics_steps": single[0].physics_steps as f64 / single[0].executions.max(1) as f64,
        "simulated_share": single[0].simulated as f64 / single[0].executions.max(1) as f64,
        "mean_physics_steps_per_simulated": single[0].physics_steps as f64 / single[0].simulated.max(1) as f64,
        "single_thread_simulated_executions_per_sec": summarize(single.iter().map(|t| t.simulated as f64 / t.seconds.max(1e-12)).collect()),
    });
    if args.json {
        print_json(&report)?;
    } else {
        println!("{}", serde_json::to_string_pretty(&report)?);
    }
    Ok(ExitCode::SUCCESS)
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

#[derive(Debug, Serialize)]
struct Report {
    steps_per_timing: u64,
    repeats: usize,
    vigil_single_thread_steps_per_sec: Summary,
    vigil_parallel_steps_per_sec: Summary,
    threads: usize,
    gym_pusht_single_thread_steps_per_sec: Option<Summary>,
    ratio_single_thread_vs_gym: Option<f64>,
    ratio_parallel_vs_gym: Option<f64>,
    gym_note: Option<String>,
}

/// Steps per second over the repeats.
#[derive(Debug, Serialize)]
struct Summary {
    median: f64,
    min: f64,
    max: f64,
}

fn summarize(mut v: Vec<f64>) -> Summary {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    let median = if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        v[n / 2]
    } else {
        f64::midpoint(v[n / 2 - 1], v[n / 2])
    };
    Summary {
        median,
        min: v.first().copied().unwrap_or(f64::NAN),
        max: v.last().copied().unwrap_or(f64::NAN),
    }
}

fn default_gym_python() -> PathBuf {
    std::env::var_os("VIGIL_FIDELITY_VENV")
        .map_or_else(|| PathBuf::from(".venv-fidelity"), PathBuf::from)
        .join("bin/python")
}

fn gym_bench(python: &Path, workload: &Path, repeats: usize) -> anyhow::Result<Vec<f64>> {
    let script = Path::new("scripts/fidelity/bench_gym_pusht.py");
    if !script.exists() {
        bail!(
            "{} not found: run from the repository root",
            script.display()
        );
    }
    let out = std::process::Command::new(python)
        .arg(script)
        .arg("--workload")
        .arg(workload)
        .args(["--repeats", &repeats.to_string()])
        .output()
        .with_context(|| format!("running {} {}", python.display(), script.display()))?;
    if !out.status.success() {
        bail!(
            "{} failed: {}",
            script.display(),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let v: serde_json::Value = text
        .lines()
        .rev()
        .find_map(|l| serde_json::from_str(l).ok())
        .with_context(|| format!("no JSON line in the output of {}: {text}", script.display()))?;
    if let Some(all) = v.get("repeats_steps_per_sec").and_then(|a| a.as_array()) {
        return Ok(all.iter().filter_map(serde_json::Value::as_f64).collect());
    }
    v.get("median_of_5_steps_per_sec")
        .or_else(|| v.get("steps_per_sec"))
        .and_then(serde_json::Value::as_f64)
        .map(|x| vec![x])
        .with_context(|| format!("no steps_per_sec in {v}"))
}

fn tempfile_dir() -> anyhow::Result<PathBuf> {
    let dir = std::env::temp_dir().join(format!("vigil-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    Ok(dir)
}

/// Runs a benchmark.
pub fn run(command: Command) -> anyhow::Result<ExitCode> {
    let args = match command {
        Command::Pusht(args) => args,
        Command::Table(args) => return run_table(&args),
        Command::Dp(args) => return crate::bench_dp::run(&args),
        Command::Llm(args) => return run_llm(&args),
        Command::Stac(args) => return run_stac(&args),
    };
    let config = PushTConfig::default();
    let threads = std::thread::available_parallelism().map_or(1, std::num::NonZero::get);
    let repeats = args.repeats.max(1);
    let steps = usize::try_from(args.steps).unwrap_or(usize::MAX).max(1);
    let workload = Workload::random(steps, args.seed, args.seed.wrapping_mul(1_000_003));
    let single: Vec<Throughput> = (0..repeats)
        .map(|_| run_workload(&config, &workload))
        .collect();
    // One workload per thread: the first is the single-threaded one, the others from derived seeds.
    let workloads: Vec<Workload> = (0..threads)
        .map(|t| {
            if t == 0 {
                workload.clone()
            } else {
                let s = vigil_core::rng::derive_seed(args.seed, t as u64);
                Workload::random(steps, s, s % 1_000_000_007)
            }
        })
        .collect();
    let par: Vec<Throughput> = (0..repeats)
        .map(|_| run_parallel(&config, &workloads))
        .collect();
    let (gym, gym_note) = if args.no_gym {
        (None, Some("skipped (--no-gym)".to_owned()))
    } else {
        let python = args.gym_python.clone().unwrap_or_else(default_gym_python);
        if python.exists() {
            let dir = tempfile_dir()?;
            let file = dir.join("vigil-bench-workload.json");
            crate::util::write_atomic(&file, &serde_json::to_vec(&workload)?)?;
            let r = gym_bench(&python, &file, repeats);
            std::fs::remove_file(&file).ok();
            (Some(r?), None)
        } else {
            (
                None,
                Some(format!(
                    "{} not found: run `bash scripts/fidelity/setup.sh` for the gym-pusht baseline",
                    python.display()
                )),
            )
        }
    };
    let vs = summarize(single.iter().map(|t| t.steps_per_sec).collect());
    let vp = summarize(par.iter().map(|t| t.steps_per_sec).collect());
    let g = gym.map(summarize);
    let report = Report {
        steps_per_timing: args.steps,
        repeats,
        ratio_single_thread_vs_gym: g.as_ref().map(|g| vs.median / g.median),
        ratio_parallel_vs_gym: g.as_ref().map(|g| vp.median / g.median),
        vigil_single_thread_steps_per_sec: vs,
        vigil_parallel_steps_per_sec: vp,
        threads,
        gym_pusht_single_thread_steps_per_sec: g,
        gym_note,
    };
    if args.json {
        print_json(&report)?;
    } else {
        println!(
            "PushT control steps per second (10 substeps each), medians of {repeats} x {} steps:",
            args.steps
        );
        println!(
            "  vigil, 1 thread          {:>10.0}",
            report.vigil_single_thread_steps_per_sec.median
        );
        println!(
            "  vigil, {threads} envs on {threads} threads {:>10.0}",
            report.vigil_parallel_steps_per_sec.median
        );
        match (
            &report.gym_pusht_single_thread_steps_per_sec,
            report.ratio_single_thread_vs_gym,
            report.ratio_parallel_vs_gym,
        ) {
            (Some(g), Some(r1), Some(rp)) => {
                println!("  gym-pusht 0.1.8, 1 thread {:>9.0}", g.median);
                println!(
                    "  ratio vigil/gym: {r1:.1}x single-threaded, {rp:.1}x with {threads} envs"
                );
            }
            _ => println!(
                "  gym-pusht: {}",
                report.gym_note.as_deref().unwrap_or("not measured")
            ),
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn run_stac(args: &StacArgs) -> anyhow::Result<ExitCode> {
    let policy = vigil_policy::diffusion::DiffusionPolicy::load(&args.policy)
        .with_context(|| format!("loading the policy in {}", args.policy.display()))?;
    let pc = policy.config().clone();
    let window = vec![0.0_f32; pc.n_obs_steps * pc.obs_dim];
    let mut rng = vigil_core::rng::seeded(0);
    policy.sample(&window, 1 + args.batch, &mut rng)?; // warm-up
    let mut sampling: Vec<f64> = (0..args.sampling_repeats.max(1))
        .map(|_| {
            let t = std::time::Instant::now();
            policy
                .sample(&window, 1 + args.batch, &mut rng)
                .map(|_| t.elapsed().as_secs_f64())
        })
        .collect::<Result<_, _>>()?;
    let sampling_s = median(&mut sampling);
    let k = pc.n_action_steps;
    let report =
        vigil_monitor::bench_stac(args.batch, pc.horizon, k, pc.action_dim, args.repeats, 0)?;
    let python = match args.python.as_deref() {
        Some("none") => None,
        Some(p) => Some(p.to_owned()),
        None => std::path::Path::new(".venv-monitor/bin/python")
            .exists()
            .then(|| ".venv-monitor/bin/python".to_owned()),
    };
    let numpy: Option<serde_json::Value> = match &python {
        Some(py) => {
            let out = std::process::Command::new(py)
                .args(["scripts/monitor/stac_reference.py", "--bench", "--batch"])
                .arg(args.batch.to_string())
                .output()
                .with_context(|| format!("running {py} scripts/monitor/stac_reference.py"))?;
            if !out.status.success() {
                bail!(
                    "the NumPy reference failed: {}",
                    String::from_utf8_lossy(&out.stderr)
                );
            }
            Some(serde_json::from_slice(&out.stdout).context("parsing the NumPy timings")?)
        }
        None => None,
    };
    let numpy_ns = |label: &str| -> Option<f64> {
        numpy.as_ref()?["timings"]
            .as_array()?
            .iter()
            .find(|t| t["statistic"] == label)?["median_ns"]
            .as_f64()
    };
    let rows: Vec<serde_json::Value> = report
        .timings
        .iter()
        .map(|t| {
            let np = numpy_ns(&t.statistic);
            json!({
                "statistic": t.statistic,
                "vigil_ms": t.median_ns / 1e6,
                "numpy_ms": np.map(|v| v / 1e6),
                "numpy_over_vigil": np.map(|v| v / t.median_ns),
                "fraction_of_sampling": t.median_ns / 1e9 / sampling_s,
            })
        })
        .collect();
    let out = json!({
        "batch": args.batch,
        "horizon": pc.horizon,
        "execution_horizon": k,
        "overlap": format!("{} x {}", pc.horizon - k, pc.action_dim),
        "sampler": pc.sampler,
        "sampling_chunks": 1 + args.batch,
        "sampling_median_s": sampling_s,
        "threads": std::thread::available_parallelism().map_or(1, std::num::NonZero::get),
        "stac_threads": 1,
        "numpy": numpy.as_ref().map(|n| n["numpy"].clone()),
        "rows": rows,
    });
    if args.json {
        print_json(&out)?;
    } else {
        println!(
            "policy sampling of {} chunks ({:?}): {:.1} ms (median of {})",
            1 + args.batch,
            pc.sampler,
            sampling_s * 1e3,
            args.sampling_repeats.max(1)
        );
        println!("| statistic | vigil (ms) | NumPy (ms) | NumPy / vigil | vigil / sampling |");
        println!("| --- | --- | --- | --- | --- |");
        for r in &rows {
            println!(
                "| {} | {:.3} | {} | {} | {:.2} % |",
                r["statistic"].as_str().unwrap_or(""),
                r["vigil_ms"].as_f64().unwrap_or(f64::NAN),
                r["numpy_ms"]
                    .as_f64()
                    .map_or("-".into(), |v| format!("{v:.3}")),
                r["numpy_over_vigil"]
                    .as_f64()
                    .map_or("-".into(), |v| format!("{v:.1}x")),
                100.0 * r["fraction_of_sampling"].as_f64().unwrap_or(f64::NAN),
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        values[n / 2]
    } else {
        0.5 * (values[n / 2 - 1] + values[n / 2])
    }
}
