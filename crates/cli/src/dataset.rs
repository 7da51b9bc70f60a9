//! `vigil dataset info|validate`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context as _;
use clap::Subcommand;
use serde_json::json;
use vigil_data::{Dataset, validate};

use crate::util::print_json;

/// Dataset commands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Summarise a dataset: episodes, frames, features, success rate, per-episode fields.
    Info {
        /// The dataset directory (contains meta/ and data/).
        path: PathBuf,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Check a dataset; exit 0 when valid, 3 with one line per problem (file, field, value) otherwise.
    Validate {
        /// The dataset directory.
        path: PathBuf,
        /// Print JSON (`{"valid": bool, "problems": [...]}`) instead of text.
        #[arg(long)]
        json: bool,
    },
}

/// Runs a dataset command.
pub fn run(command: Command) -> anyhow::Result<ExitCode> {
    match command {
        Command::Info { path, json } => info(&path, json),
        Command::Validate { path, json } => {
            let report =
                validate(&path).with_context(|| format!("validating {}", path.display()))?;
            if json {
                let problems: Vec<String> =
                    report.problems().iter().map(ToString::to_string).collect();
                print_json(&json!({
                    "path": path,
                    "valid": report.is_valid(),
                    "episodes_checked": report.episodes_checked(),
                    "frames_checked": report.frames_checked(),
                    "problems": problems,
                }))?;
            } else {
                println!("{report}");
            }
            Ok(if report.is_valid() {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(3)
            })
        }
    }
}

fn info(path: &std::path::Path, as_json: bool) -> anyhow::Result<ExitCode> {
    let ds = Dataset::open(path).with_context(|| format!("opening dataset {}", path.display()))?;
    let info = ds.info();
    let known: Vec<bool> = ds.episodes().iter().filter_map(|e| e.success).collect();
    let success_rate = (!known.is_empty())
        .then(|| known.iter().filter(|s| **s).count() as f64 / known.len() as f64);
    let count_by = |key: &str| {
        let mut m = std::collections::BTreeMap::<String, usize>::new();
        for e in ds.episodes() {
            if let Some(v) = e.extra.get(key) {
                let k = v.as_str().map_or_else(|| v.to_string(), str::to_owned);
                *m.entry(k).or_default() += 1;
            }
        }
        m
    };
    let variations = count_by("variation");
    let qualities = count_by("quality");
    if as_json {
        print_json(&json!({
            "path": path,
            "codebase_version": info.codebase_version,
            "robot_type": info.robot_type,
            "fps": info.fps,
            "total_episodes": info.total_episodes,
            "total_frames": info.total_frames,
            "total_tasks": info.total_tasks,
            "features": info.features,
            "tasks": ds.tasks(),
            "success_rate": success_rate,
            "episodes_with_success_field": known.len(),
            "variations": variations,
            "qualities": qualities,
        }))?;
        return Ok(ExitCode::SUCCESS);
    }
    print_info(
        path,
        &ds,
        success_rate,
        known.len(),
        &variations,
        &qualities,
    );
    Ok(ExitCode::SUCCESS)
}

/// `vigil dataset info`'s text output.
fn print_info(
    path: &std::path::Path,
    ds: &Dataset,
    success_rate: Option<f64>,
    with_success_field: usize,
    variations: &std::collections::BTreeMap<String, usize>,
    qualities: &std::collections::BTreeMap<String, usize>,
) {
    let info = ds.info();
    println!("{}", path.display());
    println!(
        "  codebase {}  robot {}  fps {}",
        info.codebase_version,
        info.robot_type.as_deref().unwrap_or("-"),
        info.fps
    );
    println!(
        "  {} episodes, {} frames, {} tasks",
        info.total_episodes, info.total_frames, info.total_tasks
    );
    if let Some(rate) = success_rate {
        println!(
            "  success {:.1} % ({} of {} episodes report it)",
            100.0 * rate,
            with_success_field,
            info.total_episodes
        );
    }
    if !variations.is_empty() {
        println!("  variations {variations:?}");
    }
    if !qualities.is_empty() {
        println!("  quality tiers {qualities:?}");
    }
    println!("  features:");
    for (name, f) in &info.features {
        println!("    {name:<28} {:<8} {:?}", f.dtype.as_str(), f.shape);
    }
    for t in ds.tasks() {
        println!("  task {}: {}", t.task_index, t.task);
    }
}
