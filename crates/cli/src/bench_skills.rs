//! `vigil bench skills`: the skill library's networks (`vigil_nn::mlp`) against PyTorch running the same
//! networks and batches in the same run (`scripts/bench/mlp_torch.py`), in paired runs (vigil, then
//! PyTorch, in each), and PyTorch's check of vigil's forward and backward.

use std::process::ExitCode;

use anyhow::Context as _;
use serde::Serialize;
use vigil_core::stats::median;
use vigil_nn::mlp::bench::{Case, SkillNets, skill_cases, time_case, write_check_files};

use crate::util::print_json;

/// `vigil bench skills` options.
#[derive(Debug, clap::Args)]
pub struct SkillsArgs {
    /// Paired runs (vigil's timings, then PyTorch's, in each); medians over the runs are reported.
    #[arg(long, default_value_t = 5)]
    pairs: usize,
    /// Timings per case in each run (each run keeps their median).
    #[arg(long, default_value_t = 5)]
    repeats: usize,
    /// Rows of the inference timings (STAP's candidates per CEM iteration).
    #[arg(long, default_value_t = 10_000)]
    infer_batch: usize,
    #[command(flatten)]
    torch: crate::bench::TorchArgs,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

/// One case's result over the paired runs.
#[derive(Debug, Serialize)]
struct CaseReport {
    #[serde(flatten)]
    case: Case,
    gflop_per_call: f64,
    /// vigil's median seconds per call, one per run.
    vigil_s: Vec<f64>,
    /// PyTorch's (the faster of its two ensemble implementations), one per run.
    torch_s: Vec<f64>,
    /// Which PyTorch implementation was faster, per run.
    torch_impl: Vec<String>,
    vigil_median_s: f64,
    torch_median_s: Option<f64>,
    vigil_gflops: f64,
    /// Median over the runs of (PyTorch's time / vigil's), and its range.
    speedup_median: Option<f64>,
    speedup_min: Option<f64>,
    speedup_max: Option<f64>,
}

#[derive(Debug, Serialize)]
struct Report {
    pairs: usize,
    repeats: usize,
    threads: usize,
    torch_version: Option<String>,
    torch_threads: Option<u64>,
    cases: Vec<CaseReport>,
    /// PyTorch's comparison of vigil's check files (max relative differences; pass at <= 1e-5).
    checks: serde_json::Value,
}

fn med(values: &[f64]) -> Option<f64> {
    median(&mut values.to_vec())
}

/// Runs `vigil bench skills`.
pub fn run(args: &SkillsArgs) -> anyhow::Result<ExitCode> {
    let threads = std::thread::available_parallelism().map_or(1, std::num::NonZero::get);
    let python = args.torch.python();
    // The shipped library's networks and the default recipe's training batches.
    let recipe = vigil_skills::train::TrainConfig::default();
    let shapes = vigil_skills::models::Shapes::new(&recipe.hidden);
    let nets = SkillNets {
        q: shapes.q,
        q_batch: recipe.q.batch,
        dynamics: shapes.dynamics,
        dynamics_batch: recipe.dynamics.batch,
    };
    let mut cases = skill_cases(&nets);
    for c in &mut cases {
        if c.measure == vigil_nn::mlp::bench::Measure::Infer {
            c.batch = args.infer_batch;
        }
    }
    let check_dir = std::env::temp_dir().join(format!("vigil-bench-skills-{}", std::process::id()));
    std::fs::create_dir_all(&check_dir)
        .with_context(|| format!("creating {}", check_dir.display()))?;
    let check_files = write_check_files(&check_dir, &nets)?;
    let cases_json = serde_json::to_string(&cases)?;
    let pairs = args.pairs.max(1);
    let mut vigil_s = vec![Vec::new(); cases.len()];
    let mut torch_s = vec![Vec::new(); cases.len()];
    let mut torch_impl = vec![Vec::new(); cases.len()];
    let mut torch_meta = None;
    let mut checks = serde_json::Value::Null;
    for pair in 0..pairs {
        for (i, case) in cases.iter().enumerate() {
            let t = time_case(case, args.repeats)?;
            eprintln!(
                "[bench skills] run {pair}: vigil {} {:.3} ms",
                case.name,
                t.median_s * 1e3
            );
            vigil_s[i].push(t.median_s);
        }
        let Some(python) = &python else { continue };
        let mut torch_args = vec![
            "--cases".to_owned(),
            cases_json.clone(),
            "--repeats".to_owned(),
            args.repeats.to_string(),
            "--threads".to_owned(),
            threads.to_string(),
        ];
        if pair == 0 {
            for f in &check_files {
                torch_args.push("--check".to_owned());
                torch_args.push(f.display().to_string());
            }
        }
        let script = std::path::Path::new("scripts/bench/mlp_torch.py");
        let out = vigil_core::external::python_json(python, script, &torch_args)?;
        for (i, case) in cases.iter().enumerate() {
            let entry = &out["cases"][&case.name];
            let s = entry["median_s"]
                .as_f64()
                .with_context(|| format!("PyTorch's output lacks cases.{}.median_s", case.name))?;
            eprintln!(
                "[bench skills] run {pair}: torch {} {:.3} ms",
                case.name,
                s * 1e3
            );
            torch_s[i].push(s);
            torch_impl[i].push(entry["impl"].as_str().unwrap_or("?").to_owned());
        }
        if pair == 0 {
            checks = out["checks"].clone();
            torch_meta = Some((
                out["torch_version"].as_str().unwrap_or("?").to_owned(),
                out["threads"].as_u64().unwrap_or(0),
            ));
        }
    }
    std::fs::remove_dir_all(&check_dir).ok();
    let reports: Vec<CaseReport> = cases
        .into_iter()
        .enumerate()
        .map(|(i, case)| {
            let ratios: Vec<f64> = torch_s[i]
                .iter()
                .zip(&vigil_s[i])
                .map(|(t, v)| t / v)
                .collect();
            let vigil_median_s = med(&vigil_s[i]).unwrap_or(f64::NAN);
            let gflop_per_call = case.gflop_per_call();
            CaseReport {
                gflop_per_call,
                vigil_median_s,
                torch_median_s: med(&torch_s[i]),
                vigil_gflops: gflop_per_call / vigil_median_s,
                speedup_median: med(&ratios),
                speedup_min: ratios.iter().copied().reduce(f64::min),
                speedup_max: ratios.iter().copied().reduce(f64::max),
                vigil_s: std::mem::take(&mut vigil_s[i]),
                torch_s: std::mem::take(&mut torch_s[i]),
                torch_impl: std::mem::take(&mut torch_impl[i]),
                case,
            }
        })
        .collect();
    let report = Report {
        pairs,
        repeats: args.repeats,
        threads,
        torch_version: torch_meta.as_ref().map(|m| m.0.clone()),
        torch_threads: torch_meta.as_ref().map(|m| m.1),
        cases: reports,
        checks,
    };
    if args.json {
        print_json(&report)?;
    } else {
        print_table(&report);
    }
    Ok(ExitCode::SUCCESS)
}

fn print_table(r: &Report) {
    println!(
        "{} paired runs x {} timings, {} threads; PyTorch {}",
        r.pairs,
        r.repeats,
        r.threads,
        r.torch_version.as_deref().unwrap_or("skipped")
    );
    println!(
        "{:<16} {:>6} {:>6} {:>12} {:>10} {:>12} {:>9}  range",
        "case", "heads", "batch", "vigil ms", "GFLOP/s", "torch ms", "speedup"
    );
    for c in &r.cases {
        let opt = |v: Option<f64>, scale: f64| {
            v.map_or_else(|| "-".to_owned(), |v| format!("{:.3}", v * scale))
        };
        println!(
            "{:<16} {:>6} {:>6} {:>12.3} {:>10.1} {:>12} {:>9}  {}-{}",
            c.case.name,
            c.case.config.heads,
            c.case.batch,
            c.vigil_median_s * 1e3,
            c.vigil_gflops,
            opt(c.torch_median_s, 1e3),
            opt(c.speedup_median, 1.0),
            opt(c.speedup_min, 1.0),
            opt(c.speedup_max, 1.0),
        );
    }
    if let Some(checks) = r.checks.as_array() {
        for c in checks {
            println!(
                "check {}: max relative difference output {:.2e}, input gradient {:.2e}, parameter gradients {:.2e} ({})",
                c["file"]
                    .as_str()
                    .unwrap_or("?")
                    .rsplit('/')
                    .next()
                    .unwrap_or("?"),
                c["max_rel_output"].as_f64().unwrap_or(f64::NAN),
                c["max_rel_grad_input"].as_f64().unwrap_or(f64::NAN),
                c["max_rel_grad_params"].as_f64().unwrap_or(f64::NAN),
                if c["pass"].as_bool() == Some(true) {
                    "pass"
                } else {
                    "FAIL"
                },
            );
        }
    }
}
