//! `vigil dataset info|validate|convert|dump`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context as _;
use clap::Subcommand;
use serde_json::json;
use vigil_data::{ConvertOptions, Dataset, Version, convert, validate};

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
    /// Print every value of a dataset as vigil reads it, one JSON line per episode: `episode_index`, `length`,
    /// `tasks`, `columns` (flat row-major values per column; strings as they are) and `images` (the sha256 of
    /// each frame's PNG bytes). For comparing with other readers.
    Dump {
        /// The dataset directory (v2.1 or v3.0).
        path: PathBuf,
    },
    /// Convert a dataset between LeRobot layouts (v2.1 <-> v3.0), offline. Nothing appears at OUTPUT until
    /// the whole dataset is written; an interrupted conversion continues with --resume.
    Convert {
        /// The dataset to read (v2.1 or v3.0).
        input: PathBuf,
        /// Where to write the converted dataset (must not exist, unless --overwrite).
        output: PathBuf,
        /// The layout to write: v3.0 (LeRobot 0.4 and later) or v2.1.
        #[arg(long = "to", value_name = "VERSION", default_value = "v3.0")]
        to: Version,
        /// Replace an existing dataset at OUTPUT (atomically, once the new one is complete).
        #[arg(long)]
        overwrite: bool,
        /// Continue an interrupted conversion to OUTPUT after its last complete episode.
        #[arg(long)]
        resume: bool,
        /// v3.0: start a new data file when one would pass this size (MiB, LeRobot's default 100).
        #[arg(long, value_name = "MIB", default_value_t = vigil_data::DEFAULT_DATA_FILE_SIZE_IN_MB)]
        data_file_size_mb: f64,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Write one dataset from episodes of several (same features): `SRC` takes every episode,
    /// `SRC:0,3,7-9` the listed ones, in that order. Atomic; per-episode fields are kept and
    /// `meta/vigil_subset.json` says where each episode came from.
    Merge {
        /// Sources, each `DIR` or `DIR:EPISODES`.
        #[arg(required = true)]
        sources: Vec<String>,
        /// The dataset to write.
        #[arg(long)]
        out: PathBuf,
        /// Keep only the episodes recorded as successful.
        #[arg(long)]
        successful: bool,
        /// Replace an existing dataset at --out.
        #[arg(long)]
        overwrite: bool,
    },
}

/// `DIR` or `DIR:0,3,7-9` -> the directory and its episode indices (`None`: all).
fn parse_source(spec: &str) -> anyhow::Result<(PathBuf, Option<Vec<usize>>)> {
    let Some((dir, list)) = spec.rsplit_once(':').filter(|(_, l)| {
        !l.is_empty()
            && l.chars()
                .all(|c| c.is_ascii_digit() || c == ',' || c == '-')
    }) else {
        return Ok((PathBuf::from(spec), None));
    };
    let mut out = Vec::new();
    for part in list.split(',').filter(|p| !p.is_empty()) {
        if let Some((a, b)) = part.split_once('-') {
            let (a, b): (usize, usize) = (a.parse()?, b.parse()?);
            anyhow::ensure!(a <= b, "{spec}: episode range {part} is empty");
            out.extend(a..=b);
        } else {
            out.push(
                part.parse()
                    .with_context(|| format!("{spec}: episode {part:?}"))?,
            );
        }
    }
    Ok((PathBuf::from(dir), Some(out)))
}

fn merge(
    sources: &[String],
    out: &std::path::Path,
    successful: bool,
    overwrite: bool,
) -> anyhow::Result<ExitCode> {
    let mut parts = Vec::new();
    for spec in sources {
        let (dir, episodes) = parse_source(spec)?;
        let ds = vigil_data::Dataset::open(&dir)?;
        let mut episodes = episodes.unwrap_or_else(|| (0..ds.num_episodes()).collect());
        if successful {
            episodes.retain(|&i| {
                ds.episodes()
                    .get(i)
                    .is_some_and(|e| e.success == Some(true))
            });
        }
        parts.push((dir, episodes));
    }
    let refs: Vec<(&std::path::Path, &[usize])> = parts
        .iter()
        .map(|(d, e)| (d.as_path(), e.as_slice()))
        .collect();
    let report = vigil_data::subset(
        &refs,
        out,
        ConvertOptions {
            overwrite,
            ..ConvertOptions::default()
        },
    )
    .with_context(|| format!("writing {}", out.display()))?;
    println!(
        "wrote {} ({} episodes, {} frames from {} sources)",
        report.output.display(),
        report.episodes,
        report.frames,
        parts.len()
    );
    Ok(ExitCode::SUCCESS)
}

/// Runs a dataset command.
pub fn run(command: Command) -> anyhow::Result<ExitCode> {
    match command {
        Command::Info { path, json } => info(&path, json),
        Command::Dump { path } => dump(&path),
        Command::Merge {
            sources,
            out,
            successful,
            overwrite,
        } => merge(&sources, &out, successful, overwrite),
        Command::Convert {
            input,
            output,
            to,
            overwrite,
            resume,
            data_file_size_mb,
            json,
        } => {
            let options = ConvertOptions {
                version: to,
                overwrite,
                resume,
                data_files_size_in_mb: data_file_size_mb,
            };
            let report = convert(&input, &output, options).with_context(|| {
                format!(
                    "converting {} to {to} at {}",
                    input.display(),
                    output.display()
                )
            })?;
            if json {
                print_json(&json!({
                    "input": input,
                    "output": report.output,
                    "from": report.from.as_str(),
                    "to": report.to.as_str(),
                    "episodes": report.episodes,
                    "resumed_episodes": report.resumed_episodes,
                    "frames": report.frames,
                    "dropped_columns": report.dropped_columns,
                }))?;
            } else {
                println!(
                    "{} ({}) -> {} ({}): {} episodes, {} frames{}",
                    input.display(),
                    report.from,
                    report.output.display(),
                    report.to,
                    report.episodes,
                    report.frames,
                    if report.resumed_episodes > 0 {
                        format!(" ({} already written, resumed)", report.resumed_episodes)
                    } else {
                        String::new()
                    }
                );
                if !report.dropped_columns.is_empty() {
                    println!(
                        "  left out columns not declared in meta/info.json: {}",
                        report.dropped_columns.join(", ")
                    );
                }
            }
            Ok(ExitCode::SUCCESS)
        }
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

fn dump(path: &std::path::Path) -> anyhow::Result<ExitCode> {
    use sha2::Digest as _;
    use std::io::Write as _;
    use vigil_data::ColumnData;
    let ds = Dataset::open(path).with_context(|| format!("opening dataset {}", path.display()))?;
    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
    for meta in ds.episodes() {
        let episode = ds.read_episode(meta.episode_index)?;
        let mut columns = serde_json::Map::new();
        let mut images = serde_json::Map::new();
        for (name, column) in episode.columns() {
            let value = match column.data() {
                ColumnData::F32(v) => json!(v),
                ColumnData::F64(v) => json!(v),
                ColumnData::I64(v) => json!(v),
                ColumnData::Bool(v) => json!(v),
                ColumnData::String(v) => json!(v),
                ColumnData::Image(pngs) => {
                    let hashes: Vec<String> = pngs
                        .iter()
                        .map(|png| format!("{:x}", sha2::Sha256::digest(png)))
                        .collect();
                    images.insert(name.clone(), json!(hashes));
                    continue;
                }
            };
            columns.insert(name.clone(), value);
        }
        let line = json!({
            "episode_index": meta.episode_index,
            "length": episode.len(),
            "tasks": meta.tasks,
            "columns": columns,
            "images": images,
        });
        writeln!(out, "{line}")?;
    }
    out.flush()?;
    Ok(ExitCode::SUCCESS)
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
