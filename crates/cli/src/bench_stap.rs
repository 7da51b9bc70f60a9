//! `vigil bench stap`: policy CEM on one task instance with the shipped skill library, vigil with and
//! without its exact pruning, against PyTorch running the same CEM on the same networks in the same
//! run (`scripts/bench/stap_torch.py`), in paired runs.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context as _;
use serde::Serialize;
use vigil_core::stats::median;
use vigil_envs::table::TableConfig;
use vigil_envs::table::tasks::builtin_task;
use vigil_plan::bench::{ProblemExport, Timed, export, time_plan};
use vigil_plan::run::{sample_instance, skeleton_of};
use vigil_plan::{PlannerConfig, Problem, SkillLibrary};

use crate::util::print_json;

/// `vigil bench stap` options.
#[derive(Debug, clap::Args)]
pub struct StapArgs {
    /// The task (its skeleton; hook_reach_0: pick, pull, place, pick).
    #[arg(long, default_value = "hook_reach_0")]
    task: String,
    /// Scene seed of the instance.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Skill models.
    #[arg(long, default_value = "models/table-skills")]
    models: PathBuf,
    /// Paired runs (vigil pruned, vigil unpruned, then PyTorch, in each); medians are reported.
    #[arg(long, default_value_t = 5)]
    pairs: usize,
    /// Timed plans per implementation in each run (each run keeps their median).
    #[arg(long, default_value_t = 3)]
    repeats: usize,
    #[command(flatten)]
    torch: crate::bench::TorchArgs,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Debug, Serialize)]
struct Report {
    task: String,
    seed: u64,
    skeleton: Vec<String>,
    planner: PlannerConfig,
    pairs: usize,
    repeats: usize,
    threads: usize,
    torch_version: Option<String>,
    /// Per run: the median seconds per plan.
    vigil_pruned_s: Vec<f64>,
    vigil_full_s: Vec<f64>,
    torch_s: Vec<f64>,
    vigil_pruned_median_s: f64,
    vigil_full_median_s: f64,
    torch_median_s: Option<f64>,
    /// Median over runs of PyTorch's time / vigil's (pruned), and of unpruned / pruned.
    speedup_vs_torch: Option<f64>,
    speedup_full_vs_torch: Option<f64>,
    pruning_speedup: f64,
    /// Share of the Q-head rows of a full evaluation that the pruned plan evaluated.
    pruned_q_rows_share: f64,
    /// Best predicted success of the last plan: vigil's (pruned = unpruned, same samples) and
    /// PyTorch's (its own random stream).
    vigil_predicted_success: f32,
    torch_predicted_success: Option<f64>,
}

fn med(v: &[f64]) -> f64 {
    median(&mut v.to_vec()).unwrap_or(f64::NAN)
}

fn timed_median(
    problem: &Problem<'_>,
    config: &PlannerConfig,
    repeats: usize,
) -> anyhow::Result<(f64, Timed)> {
    let mut secs = Vec::new();
    let mut last = None;
    for r in 0..=repeats {
        let t = time_plan(problem, config, r as u64)?;
        if r > 0 {
            secs.push(t.secs);
        }
        last = Some(t);
    }
    Ok((med(&secs), last.context("at least one plan")?))
}

/// Runs `vigil bench stap`.
pub fn run(args: &StapArgs) -> anyhow::Result<ExitCode> {
    let threads = std::thread::available_parallelism().map_or(1, std::num::NonZero::get);
    let python = args.torch.python();
    let table = TableConfig::default();
    let task = builtin_task(&args.task)?;
    let skeleton = skeleton_of(&task, None)?;
    let library = SkillLibrary::load_all(&args.models)?;
    let state = sample_instance(&task, args.seed, &table)?;
    let config = PlannerConfig::default().resolved();
    let problem = Problem::new(&library, &state, &skeleton, config.step_score(), &table)?;
    let full = PlannerConfig {
        prune: false,
        ..config
    };
    let exported: ProblemExport = export(&problem, &config)?;
    let problem_file =
        std::env::temp_dir().join(format!("vigil-bench-stap-{}.json", std::process::id()));
    std::fs::write(&problem_file, serde_json::to_vec(&exported)?)
        .with_context(|| format!("writing {}", problem_file.display()))?;
    let pairs = args.pairs.max(1);
    let (mut pruned_s, mut full_s, mut torch_s) = (Vec::new(), Vec::new(), Vec::new());
    let (mut ratios, mut ratios_full, mut prune_ratios) = (Vec::new(), Vec::new(), Vec::new());
    let (mut rows_share, mut vigil_pred, mut torch_pred, mut torch_version) =
        (0.0, 0.0, None, None);
    for pair in 0..pairs {
        let (p, tp) = timed_median(&problem, &config, args.repeats)?;
        let (f, tf) = timed_median(&problem, &full, args.repeats)?;
        eprintln!("[bench stap] run {pair}: vigil pruned {p:.3} s, unpruned {f:.3} s per plan");
        pruned_s.push(p);
        full_s.push(f);
        prune_ratios.push(f / p);
        rows_share = tp.q_head_rows as f64 / tf.q_head_rows.max(1) as f64;
        vigil_pred = tp.predicted_success;
        let Some(python) = &python else { continue };
        let out = vigil_core::external::python_json(
            python,
            std::path::Path::new("scripts/bench/stap_torch.py"),
            &[
                "--problem".to_owned(),
                problem_file.display().to_string(),
                "--repeats".to_owned(),
                args.repeats.to_string(),
                "--threads".to_owned(),
                threads.to_string(),
            ],
        )?;
        let t = out["median_s"]
            .as_f64()
            .context("PyTorch's output lacks median_s")?;
        eprintln!("[bench stap] run {pair}: torch {t:.3} s per plan");
        torch_s.push(t);
        ratios.push(t / p);
        ratios_full.push(t / f);
        torch_pred = out["best_score"].as_f64();
        torch_version = out["torch_version"].as_str().map(str::to_owned);
    }
    std::fs::remove_file(&problem_file).ok();
    let report = Report {
        task: task.name.clone(),
        seed: args.seed,
        skeleton: skeleton.iter().map(ToString::to_string).collect(),
        planner: config,
        pairs,
        repeats: args.repeats,
        threads,
        torch_version,
        vigil_pruned_median_s: med(&pruned_s),
        vigil_full_median_s: med(&full_s),
        torch_median_s: (!torch_s.is_empty()).then(|| med(&torch_s)),
        speedup_vs_torch: (!ratios.is_empty()).then(|| med(&ratios)),
        speedup_full_vs_torch: (!ratios_full.is_empty()).then(|| med(&ratios_full)),
        pruning_speedup: med(&prune_ratios),
        pruned_q_rows_share: rows_share,
        vigil_predicted_success: vigil_pred,
        torch_predicted_success: torch_pred,
        vigil_pruned_s: pruned_s,
        vigil_full_s: full_s,
        torch_s,
    };
    if args.json {
        print_json(&report)?;
    } else {
        println!(
            "policy CEM on {} seed {} ({} steps, {} x {} candidates), {} threads, medians of {} runs:",
            report.task,
            report.seed,
            report.skeleton.len(),
            config.iterations,
            config.samples.unwrap_or(0),
            threads,
            pairs
        );
        println!(
            "  vigil (pruned)    {:.3} s per plan ({:.0} % of the Q-head rows)",
            report.vigil_pruned_median_s,
            100.0 * report.pruned_q_rows_share
        );
        println!(
            "  vigil (unpruned)  {:.3} s per plan (pruning: {:.2}x)",
            report.vigil_full_median_s, report.pruning_speedup
        );
        if let (Some(t), Some(r), Some(rf)) = (
            report.torch_median_s,
            report.speedup_vs_torch,
            report.speedup_full_vs_torch,
        ) {
            println!(
                "  PyTorch           {t:.3} s per plan: vigil {r:.2}x faster pruned, {rf:.2}x unpruned"
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}
