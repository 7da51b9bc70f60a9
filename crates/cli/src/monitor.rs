//! `vigil monitor ...`: calibrate failure detectors on recorded rollouts, evaluate them, print scores.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, bail};
use clap::Subcommand;
use serde_json::json;
use vigil_monitor::{
    Calibration, EpisodeScores, JointCalibration, QuantileRule, RolloutEpisode, ScoreConfig,
    ScoreKind, Scorer,
};

use crate::monitor_vlm::{Vlm, VlmArgs};
use crate::util::print_json;

/// `vigil monitor` subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Calibrate score functions on the successful episodes of a rollout dataset (conformal threshold).
    Calibrate(Box<CalibrateArgs>),
    /// Evaluate calibrated detectors on rollout datasets: TP/TN/FP/FN, rates, balanced accuracy, F1,
    /// AUROC, detection time (positive = failed episode).
    Eval(Box<EvalArgs>),
    /// Per episode and inference step: the score and the cumulative score.
    Scores(ScoresArgs),
    /// Check the false-positive guarantee on real rollouts: pool the successful episodes of the given
    /// datasets, re-draw calibration/test splits, and report the mean false-positive rate of each rule.
    Splits(SplitsArgs),
}

/// `vigil monitor splits` options.
#[derive(Debug, clap::Args)]
pub struct SplitsArgs {
    /// Rollout datasets whose successful episodes are pooled (in distribution, same policy).
    #[arg(long, num_args = 1.., required = true)]
    pub rollouts: Vec<PathBuf>,
    /// Score functions, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "stac-mmd")]
    pub score: Vec<String>,
    /// Calibration episodes per split, M.
    #[arg(long, default_value_t = 50)]
    pub calibration_episodes: usize,
    /// Random splits.
    #[arg(long, default_value_t = 1000)]
    pub splits: usize,
    /// Miscoverage.
    #[arg(long, default_value_t = 0.05)]
    pub delta: f64,
    /// Seed of the splits.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[command(flatten)]
    pub options: ScoreOptions,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// Options shared by the commands that score rollouts.
#[derive(Debug, clap::Args)]
pub struct ScoreOptions {
    /// The policy (needed by ddpm-loss, temporal-ddpm-loss, recon, temporal-recon,
    /// embedding-mahalanobis).
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// Sampled chunks per step used by the model-based scores.
    #[arg(long, default_value_t = 32)]
    pub model_samples: usize,
    /// Action dimensions to keep, comma-separated (default: all).
    #[arg(long, value_delimiter = ',')]
    pub dims: Option<Vec<usize>>,
    /// Use only the first B sampled chunks of each step (batch-size ablation; default: all).
    #[arg(long)]
    pub batch: Option<usize>,
    /// Only the first T inference steps of every episode count, calibration included (a
    /// horizon-limited evaluation that takes episode length out of the comparison; default: all).
    #[arg(long)]
    pub horizon: Option<usize>,
}

/// `vigil monitor calibrate` options.
#[derive(Debug, clap::Args)]
pub struct CalibrateArgs {
    /// Rollout dataset (from `vigil rollout pusht --batch B`).
    #[arg(long)]
    pub rollouts: PathBuf,
    /// Score functions, comma-separated, or `all`.
    #[arg(long, value_delimiter = ',', default_value = "stac-mmd")]
    pub score: Vec<String>,
    /// Miscoverage: the false-positive rate bound.
    #[arg(long, default_value_t = 0.05)]
    pub delta: f64,
    /// Quantile rule: `conformal` (ceil((M+1)(1-delta))-th smallest; FPR <= delta) or `plain`
    /// (numpy.quantile(1 - delta), the reference code's).
    #[arg(long, default_value = "conformal")]
    pub rule: String,
    /// Successful episodes to calibrate on (the first ones of the dataset).
    #[arg(long, default_value_t = 50)]
    pub episodes: usize,
    #[command(flatten)]
    pub vlm: VlmArgs,
    /// With --vlm and one score: also calibrate STAC OR VLM jointly (one conformal quantile over both,
    /// so that the combination's false-positive rate is <= delta) and write it here.
    #[arg(long)]
    pub joint_out: Option<PathBuf>,
    #[command(flatten)]
    pub options: ScoreOptions,
    /// Output: a calibration file for one score, a directory (one `<score>.json` each) for several.
    #[arg(long)]
    pub out: PathBuf,
}

/// `vigil monitor eval` options.
#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// Calibration files (from `vigil monitor calibrate`), or directories of them.
    #[arg(long, num_args = 1.., required = true)]
    pub calibration: Vec<PathBuf>,
    /// Test rollout datasets (each one split).
    #[arg(long, num_args = 1.., required = true)]
    pub rollouts: Vec<PathBuf>,
    /// Pool splits into one group, `NAME=SPLIT,SPLIT` (a split is named by its directory's name),
    /// repeatable; with several pools each metric is also reported as mean and std over them (e.g. one
    /// pool per rollout seed). Default: one pool of every split.
    #[arg(long)]
    pub pool: Vec<String>,
    #[command(flatten)]
    pub options: ScoreOptions,
    /// Also write metrics.json, report.md and plots (cumulative scores, ROC) into this directory.
    #[arg(long)]
    pub report: Option<PathBuf>,
    #[command(flatten)]
    pub vlm: VlmArgs,
    /// Joint STAC + VLM calibrations (from `vigil monitor calibrate --vlm .. --joint-out FILE`): adds
    /// `sentinel-joint:<score>` rows; the STAC calibration of the same score must be passed too.
    #[arg(long, num_args = 1..)]
    pub joint_calibration: Vec<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// `vigil monitor scores` options.
#[derive(Debug, clap::Args)]
pub struct ScoresArgs {
    /// Rollout dataset.
    #[arg(long)]
    pub rollouts: PathBuf,
    /// Score function.
    #[arg(long, default_value = "stac-mmd")]
    pub score: String,
    /// A calibration file instead of --score (needed by embedding-mahalanobis).
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    #[command(flatten)]
    pub options: ScoreOptions,
    /// Print JSON (otherwise one line per episode).
    #[arg(long)]
    pub json: bool,
}

/// Runs `vigil monitor ...`.
pub fn run(command: Command) -> anyhow::Result<ExitCode> {
    match command {
        Command::Calibrate(args) => calibrate(&args),
        Command::Eval(args) => eval(&args),
        Command::Scores(args) => scores(&args),
        Command::Splits(args) => splits(&args),
    }
}

fn load_policy(
    options: &ScoreOptions,
) -> anyhow::Result<Option<vigil_policy::diffusion::DiffusionPolicy>> {
    options
        .policy
        .as_ref()
        .map(|dir| {
            vigil_policy::diffusion::DiffusionPolicy::load(dir)
                .with_context(|| format!("loading the policy in {}", dir.display()))
        })
        .transpose()
}

/// The settings of `kind` with the command line's options.
fn score_config(kind: ScoreKind, options: &ScoreOptions) -> ScoreConfig {
    ScoreConfig {
        model_samples: options.model_samples,
        dims: options.dims.clone(),
        batch_limit: options.batch,
        horizon: options.horizon,
        ..ScoreConfig::of(kind)
    }
}

fn score_kinds(names: &[String]) -> anyhow::Result<Vec<ScoreKind>> {
    if names.iter().any(|n| n == "all") {
        return Ok(ScoreKind::ALL.to_vec());
    }
    names
        .iter()
        .map(|n| ScoreKind::from_name(n).with_context(|| format!("--score {n}")))
        .collect()
}

fn read(dir: &Path) -> anyhow::Result<Vec<RolloutEpisode>> {
    vigil_monitor::read_rollouts(dir).with_context(|| format!("reading rollouts {}", dir.display()))
}

fn calibrate(args: &CalibrateArgs) -> anyhow::Result<ExitCode> {
    let rule = match args.rule.as_str() {
        "conformal" => QuantileRule::Conformal,
        "plain" => QuantileRule::Plain,
        other => bail!("--rule {other:?}: expected `conformal` or `plain`"),
    };
    let kinds = score_kinds(&args.score)?;
    let policy = load_policy(&args.options)?;
    let episodes = read(&args.rollouts)?;
    let successes: Vec<&RolloutEpisode> = episodes
        .iter()
        .filter(|e| e.success)
        .take(args.episodes)
        .collect();
    if successes.len() < args.episodes {
        eprintln!(
            "warning: {} has only {} successful episodes (asked for {})",
            args.rollouts.display(),
            successes.len(),
            args.episodes
        );
    }
    let several = kinds.len() > 1;
    let vlm = Vlm::from_args(&args.vlm)?;
    if args.joint_out.is_some() && (several || vlm.is_none()) {
        bail!("--joint-out needs exactly one --score and a VLM (--vlm or --vlm-config)");
    }
    if args.joint_out.is_some() && rule != QuantileRule::Conformal {
        bail!(
            "--joint-out calibrates with the conformal rule only (drop --rule {})",
            args.rule
        );
    }
    if several {
        std::fs::create_dir_all(&args.out)
            .with_context(|| format!("creating {}", args.out.display()))?;
    }
    for kind in kinds {
        let start = std::time::Instant::now();
        let config = score_config(kind, &args.options);
        let scorer = Scorer::new(
            config,
            policy
                .as_ref()
                .map(|p| p as &dyn vigil_core::DiffusionScoring),
        )?;
        let calibration = scorer
            .calibrate(&successes, args.delta, rule)
            .with_context(|| format!("calibrating {kind} on {}", args.rollouts.display()))?;
        let path = if several {
            args.out.join(format!("{kind}.json"))
        } else {
            args.out.clone()
        };
        calibration.save(&path)?;
        if let (Some(vlm), Some(joint_out)) = (&vlm, &args.joint_out) {
            let (alarms, _) = vlm.run("calibration", &successes)?;
            let flagged: Vec<bool> = alarms.iter().map(Option::is_some).collect();
            let joint =
                JointCalibration::new(calibration.clone(), flagged, args.delta, vlm.describe())
                    .with_context(|| {
                        format!("joint calibration of {kind} and {}", vlm.row_name())
                    })?;
            joint.save(joint_out)?;
            eprintln!(
                "sentinel ({kind} OR {}): the VLM flagged {} of {} calibration successes; STAC threshold \
                 {:.4} (alone {:.4}) -> {}",
                vlm.row_name(),
                joint.vlm_false_alarms,
                calibration.episodes,
                joint.stac_threshold,
                calibration.threshold,
                joint_out.display()
            );
        }
        eprintln!(
            "{kind}: threshold {:.4} from {} successful episodes (delta {}, {} rule) -> {} ({:.1} s)",
            calibration.threshold,
            calibration.episodes,
            args.delta,
            args.rule,
            path.display(),
            start.elapsed().as_secs_f64()
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn calibration_files(paths: &[PathBuf]) -> anyhow::Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for p in paths {
        if p.is_dir() {
            let mut files: Vec<PathBuf> = std::fs::read_dir(p)
                .with_context(|| format!("listing {}", p.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| f.extension().is_some_and(|x| x == "json"))
                .collect();
            files.sort();
            out.extend(files);
        } else {
            out.push(p.clone());
        }
    }
    // STAC first, then the baselines, in the order of ScoreKind::ALL.
    let rank = |p: &PathBuf| {
        let stem = p.file_stem().and_then(|s| s.to_str()).unwrap_or("");
        ScoreKind::ALL
            .iter()
            .position(|k| k.name() == stem)
            .unwrap_or(usize::MAX)
    };
    out.sort_by_key(rank);
    Ok(out)
}

struct Scored {
    split: String,
    episodes: Vec<EpisodeScores>,
}

fn eval(args: &EvalArgs) -> anyhow::Result<ExitCode> {
    let policy = load_policy(&args.options)?;
    let splits: Vec<(String, Vec<RolloutEpisode>)> = args
        .rollouts
        .iter()
        .map(|d| {
            let name = d.file_name().map_or_else(
                || d.display().to_string(),
                |n| n.to_string_lossy().into_owned(),
            );
            Ok((name, read(d)?))
        })
        .collect::<anyhow::Result<_>>()?;
    let split_names: Vec<String> = splits.iter().map(|(n, _)| n.clone()).collect();
    let pools = parse_pools(&args.pool, &split_names)?;
    let vlm = Vlm::from_args(&args.vlm)?;
    if vlm.is_none() && !args.joint_calibration.is_empty() {
        bail!("--joint-calibration needs the VLM it was calibrated with (--vlm or --vlm-config)");
    }
    // The VLM's first failure per episode and split (the inference step of its query).
    let vlm_alarms: Option<Vec<Vec<Option<usize>>>> = vlm
        .as_ref()
        .map(|v| {
            splits
                .iter()
                .map(|(name, episodes)| {
                    let refs: Vec<&RolloutEpisode> = episodes.iter().collect();
                    Ok(v.run(name, &refs)?.0)
                })
                .collect::<anyhow::Result<_>>()
        })
        .transpose()?;
    let mut table = Table {
        pools: &pools,
        rows: Vec::new(),
        summary: Vec::new(),
    };
    let mut per_score = Vec::new();
    if let (Some(vlm), Some(alarms)) = (&vlm, &vlm_alarms) {
        let scored = alarm_scored(&splits, alarms, None, f64::INFINITY);
        table.add(&vlm.row_name(), ALARM_THRESHOLD, &scored)?;
    }
    for file in calibration_files(&args.calibration)? {
        let calibration = Calibration::load(&file)?;
        let scorer = Scorer::from_calibration(
            &calibration,
            policy
                .as_ref()
                .map(|p| p as &dyn vigil_core::DiffusionScoring),
        )
        .with_context(|| format!("{}", file.display()))?;
        let mut scored = Vec::new();
        for (split, episodes) in &splits {
            let refs: Vec<&RolloutEpisode> = episodes.iter().collect();
            let cumulative = scorer
                .cumulative_all(&refs)
                .with_context(|| format!("scoring {split} with {}", scorer.kind()))?;
            let episodes: Vec<EpisodeScores> = episodes
                .iter()
                .zip(cumulative)
                .map(|(e, c)| EpisodeScores {
                    failed: !e.success,
                    env_steps: Some(e.env_steps[..c.len()].to_vec()),
                    cumulative: c,
                })
                .collect();
            scored.push(Scored {
                split: split.clone(),
                episodes,
            });
        }
        table.add(&calibration.score_name, calibration.threshold, &scored)?;
        if let Some(alarms) = &vlm_alarms {
            let sentinel = alarm_scored(&splits, alarms, Some(&scored), calibration.threshold);
            table.add(
                &format!("sentinel:{}", calibration.score_name),
                ALARM_THRESHOLD,
                &sentinel,
            )?;
        }
        per_score.push((calibration, scored));
    }
    for file in &args.joint_calibration {
        let joint = JointCalibration::load(file)?;
        let Some((_, scored)) = per_score
            .iter()
            .find(|(c, _)| c.score_name == joint.stac.score_name && c.config == joint.stac.config)
        else {
            bail!(
                "--joint-calibration {}: pass the STAC calibration of the same score and config \
                 ({}) with --calibration too",
                file.display(),
                joint.stac.score_name
            );
        };
        let alarms = vlm_alarms
            .as_ref()
            .context("the joint calibration needs --vlm")?;
        let sentinel = alarm_scored(&splits, alarms, Some(scored), joint.stac_threshold);
        table.add(
            &format!("sentinel-joint:{}", joint.stac.score_name),
            ALARM_THRESHOLD,
            &sentinel,
        )?;
    }
    let Table { rows, summary, .. } = table;
    let report = json!({
        "success_criterion": "coverage >= 0.90 within 300 steps; positive = failed episode",
        "rollouts": args.rollouts,
        "pools": pools.iter().map(|(n, m)| json!({"name": n, "splits": m})).collect::<Vec<_>>(),
        "vlm": vlm.as_ref().map(Vlm::describe),
        "results": rows,
        "summary_over_pools": summary,
    });
    if let Some(dir) = &args.report {
        write_report(dir, &report, &per_score)?;
    }
    if args.json {
        print_json(&report)?;
    } else {
        println!("{}", summary_table(&summary_rows(&report)));
        println!("{}", markdown_table(&rows));
    }
    Ok(ExitCode::SUCCESS)
}

/// Alarm-based rows (VLM, Sentinel) are 0/1 series evaluated at this threshold.
const ALARM_THRESHOLD: f64 = 0.5;

/// The result rows of `vigil monitor eval`: per split, per pool, and the summary over pools.
struct Table<'a> {
    pools: &'a [(String, Vec<String>)],
    rows: Vec<serde_json::Value>,
    summary: Vec<serde_json::Value>,
}

impl Table<'_> {
    fn add(&mut self, name: &str, threshold: f64, scored: &[Scored]) -> anyhow::Result<()> {
        for s in scored {
            let metrics = vigil_monitor::evaluate(&s.episodes, threshold)?;
            self.rows
                .push(json!({"score": name, "split": s.split, "metrics": metrics}));
        }
        let mut pool_metrics = Vec::new();
        for (pool, members) in self.pools {
            let pooled: Vec<EpisodeScores> = scored
                .iter()
                .filter(|s| members.contains(&s.split))
                .flat_map(|s| s.episodes.iter().cloned())
                .collect();
            let value = serde_json::to_value(vigil_monitor::evaluate(&pooled, threshold)?)?;
            self.rows
                .push(json!({"score": name, "split": pool, "metrics": value}));
            pool_metrics.push(value);
        }
        self.summary.push(summarise(name, &pool_metrics));
        Ok(())
    }
}

/// Per split, episodes flagged at the earlier of the VLM's alarm and (when `stac` is given) the first
/// step at which the STAC cumulative score exceeds `threshold`.
fn alarm_scored(
    splits: &[(String, Vec<RolloutEpisode>)],
    vlm_alarms: &[Vec<Option<usize>>],
    stac: Option<&[Scored]>,
    threshold: f64,
) -> Vec<Scored> {
    splits
        .iter()
        .enumerate()
        .map(|(i, (split, episodes))| Scored {
            split: split.clone(),
            episodes: episodes
                .iter()
                .enumerate()
                .map(|(j, e)| {
                    let stac_alarm = stac.and_then(|s| {
                        vigil_monitor::first_exceedance(&s[i].episodes[j].cumulative, threshold)
                    });
                    let env_steps = stac.map_or_else(
                        || e.env_steps.clone(),
                        |s| s[i].episodes[j].env_steps.clone().unwrap_or_default(),
                    );
                    vigil_monitor::alarm_episode(
                        !e.success,
                        vigil_monitor::combine_alarms(stac_alarm, vlm_alarms[i][j]),
                        Some(env_steps),
                    )
                })
                .collect(),
        })
        .collect()
}

/// Chart 0 shows every score, 1 STAC and the baselines, 2 STAC, the temporal variants and the
/// elapsed-time control (the two panels of the thesis's PushT figure).
fn chart_keeps(chart: usize, name: &str) -> bool {
    let temporal = name.starts_with("temporal") || name == "elapsed-time";
    match chart {
        0 => true,
        1 => !temporal,
        _ => name.starts_with("stac") || temporal,
    }
}

fn summary_rows(report: &serde_json::Value) -> Vec<serde_json::Value> {
    report["summary_over_pools"]
        .as_array()
        .cloned()
        .unwrap_or_default()
}

fn parse_pools(specs: &[String], splits: &[String]) -> anyhow::Result<Vec<(String, Vec<String>)>> {
    if specs.is_empty() {
        return Ok(vec![("pooled".to_owned(), splits.to_vec())]);
    }
    specs
        .iter()
        .map(|spec| {
            let (name, members) = spec
                .split_once('=')
                .with_context(|| format!("--pool {spec:?}: expected NAME=SPLIT,SPLIT"))?;
            let members: Vec<String> = members.split(',').map(str::to_owned).collect();
            for m in &members {
                if !splits.contains(m) {
                    bail!(
                        "--pool {spec:?}: no split {m:?} among --rollouts ({})",
                        splits.join(", ")
                    );
                }
            }
            Ok((name.to_owned(), members))
        })
        .collect()
}

/// Mean and population std over pools of the headline metrics (pools where a metric is undefined are
/// left out of its mean).
fn summarise(score: &str, pools: &[serde_json::Value]) -> serde_json::Value {
    let mut out = serde_json::Map::new();
    out.insert("score".into(), score.into());
    out.insert("pools".into(), pools.len().into());
    for key in [
        "balanced_accuracy",
        "tpr",
        "tnr",
        "fpr",
        "accuracy",
        "f1",
        "auroc",
        "detection_time_mean",
        "detection_time_env_mean",
    ] {
        let v: Vec<f64> = pools.iter().filter_map(|m| m[key].as_f64()).collect();
        if v.is_empty() {
            out.insert(key.into(), json!({"mean": null, "std": null, "n": 0}));
            continue;
        }
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        let std = (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / v.len() as f64).sqrt();
        out.insert(key.into(), json!({"mean": mean, "std": std, "n": v.len()}));
    }
    serde_json::Value::Object(out)
}

/// Mean +- std over pools of the headline metrics, one row per score function.
fn summary_table(summary: &[serde_json::Value]) -> String {
    let mut s = String::from(
        "| score | pools | balanced acc. | TPR | TNR | AUROC | detection step |\n| --- | --- | --- | --- | --- | --- | --- |\n",
    );
    let cell = |m: &serde_json::Value, digits: usize| match (m["mean"].as_f64(), m["std"].as_f64())
    {
        (Some(mean), Some(std)) => format!("{mean:.digits$} ± {std:.digits$}"),
        _ => "-".to_owned(),
    };
    for m in summary {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} |",
            m["score"].as_str().unwrap_or(""),
            m["pools"],
            cell(&m["balanced_accuracy"], 3),
            cell(&m["tpr"], 2),
            cell(&m["tnr"], 2),
            cell(&m["auroc"], 3),
            cell(&m["detection_time_mean"], 1),
        );
    }
    s
}

fn fmt_opt(v: &serde_json::Value, digits: usize) -> String {
    v.as_f64()
        .map_or_else(|| "-".to_owned(), |x| format!("{x:.digits$}"))
}

fn markdown_table(rows: &[serde_json::Value]) -> String {
    let mut s = String::from(
        "| score | split | episodes | failed | TPR | TNR | balanced acc. | F1 | AUROC | detection step (mean) |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n",
    );
    for r in rows {
        let m = &r["metrics"];
        let failed = m["tp"].as_u64().unwrap_or(0) + m["fn"].as_u64().unwrap_or(0);
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            r["score"].as_str().unwrap_or(""),
            r["split"].as_str().unwrap_or(""),
            m["n_episodes"],
            failed,
            fmt_opt(&m["tpr"], 2),
            fmt_opt(&m["tnr"], 2),
            fmt_opt(&m["balanced_accuracy"], 3),
            fmt_opt(&m["f1"], 2),
            fmt_opt(&m["auroc"], 3),
            fmt_opt(&m["detection_time_mean"], 1),
        );
    }
    s
}

/// Per inference step across `episodes`: (step, median, 5 %, 95 %) of the cumulative score of the
/// episodes still running at that step.
fn bands(episodes: &[&EpisodeScores]) -> Vec<(f64, f64, f64, f64)> {
    let longest = episodes
        .iter()
        .map(|e| e.cumulative.len())
        .max()
        .unwrap_or(0);
    let mut out = Vec::new();
    for t in 0..longest {
        let mut v: Vec<f64> = episodes
            .iter()
            .filter_map(|e| e.cumulative.get(t).copied())
            .collect();
        if v.len() < 3 {
            break;
        }
        v.sort_by(f64::total_cmp);
        let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
        out.push((t as f64, q(0.5), q(0.05), q(0.95)));
    }
    out
}

fn write_report(
    dir: &Path,
    report: &serde_json::Value,
    per_score: &[(Calibration, Vec<Scored>)],
) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    vigil_core::fs::write_atomic(
        &dir.join("metrics.json"),
        &serde_json::to_vec_pretty(report)?,
    )?;
    let rows = report["results"].as_array().cloned().unwrap_or_default();
    let summary = report["summary_over_pools"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    let text = format!("{}\n{}", summary_table(&summary), markdown_table(&rows));
    vigil_core::fs::write_atomic(&dir.join("report.md"), text.as_bytes())?;
    let mut roc_series = Vec::new();
    for (calibration, scored) in per_score {
        let all: Vec<&EpisodeScores> = scored.iter().flat_map(|s| s.episodes.iter()).collect();
        let name = &calibration.score_name;
        let mut series = Vec::new();
        for (label, failed) in [("successes", false), ("failures", true)] {
            let group: Vec<&EpisodeScores> =
                all.iter().copied().filter(|e| e.failed == failed).collect();
            let b = bands(&group);
            series.push(vigil_report::Series {
                label: format!("{label} ({}), median and 5-95 %", group.len()),
                points: b.iter().map(|(t, m, _, _)| (*t, *m)).collect(),
                band: b.iter().map(|(t, _, lo, hi)| (*t, *lo, *hi)).collect(),
            });
        }
        let longest = all.iter().map(|e| e.cumulative.len()).max().unwrap_or(1);
        series.push(vigil_report::Series {
            label: format!("threshold {:.3}", calibration.threshold),
            points: vec![
                (0.0, calibration.threshold),
                ((longest - 1) as f64, calibration.threshold),
            ],
            band: Vec::new(),
        });
        vigil_report::LinePlot {
            title: format!(
                "{name}: cumulative score, successes vs failures ({})",
                scored
                    .iter()
                    .map(|s| s.split.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            x_label: "inference step".into(),
            y_label: "cumulative score".into(),
            log_y: false,
            series,
        }
        .write_png(&dir.join(format!("cumulative-{name}.png")), 900, 500)?;
        let scores: Vec<f64> = all
            .iter()
            .map(|e| {
                e.cumulative
                    .iter()
                    .copied()
                    .fold(f64::NEG_INFINITY, f64::max)
            })
            .collect();
        let labels: Vec<bool> = all.iter().map(|e| e.failed).collect();
        if let Ok(curve) = vigil_monitor::roc_curve(&scores, &labels) {
            roc_series.push(vigil_report::Series {
                label: name.clone(),
                points: curve,
                band: Vec::new(),
            });
        }
    }
    let summary = report["summary_over_pools"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    let bars: Vec<(String, f64, f64)> = summary
        .iter()
        .map(|m| {
            (
                m["score"].as_str().unwrap_or("").to_owned(),
                m["balanced_accuracy"]["mean"].as_f64().unwrap_or(0.0),
                m["balanced_accuracy"]["std"].as_f64().unwrap_or(0.0),
            )
        })
        .collect();
    let pools = report["pools"].as_array().map_or(0, Vec::len);
    let color = |name: &str| {
        if name.starts_with("stac") {
            0
        } else if name.starts_with("temporal") {
            2
        } else if name == "elapsed-time" {
            3
        } else {
            1
        }
    };
    // The thesis's PushT figure: left, STAC against the baselines; right, the temporal variants and the
    // non-distributional ablation (with STAC again for reference). Plus everything in one chart.
    let charts = [
        ("balanced-accuracy.png", "all scores"),
        ("balanced-accuracy-baselines.png", "STAC vs baselines"),
        (
            "balanced-accuracy-temporal.png",
            "STAC vs temporal variants",
        ),
    ];
    for (chart, (file, what)) in charts.iter().enumerate() {
        let chosen: Vec<(String, f64, f64)> = bars
            .iter()
            .filter(|b| chart_keeps(chart, &b.0))
            .cloned()
            .collect();
        if chosen.is_empty() {
            continue;
        }
        vigil_report::BarChart {
            title: format!("balanced accuracy, {what} ({pools} pools)"),
            y_label: "balanced accuracy".into(),
            y_range: Some((0.0, 1.0)),
            colors: chosen.iter().map(|b| color(&b.0)).collect(),
            bars: chosen,
        }
        .write_png(&dir.join(file), 900, 120 + 40 * bars.len() as u32)?;
    }
    if !roc_series.is_empty() {
        vigil_report::LinePlot {
            title: "ROC of the episode's highest cumulative score (positive = failure)".into(),
            x_label: "false-positive rate".into(),
            y_label: "true-positive rate".into(),
            log_y: false,
            series: roc_series,
        }
        .write_png(&dir.join("roc.png"), 800, 700)?;
    }
    Ok(())
}

fn scores(args: &ScoresArgs) -> anyhow::Result<ExitCode> {
    let policy = load_policy(&args.options)?;
    let dyn_policy = policy
        .as_ref()
        .map(|p| p as &dyn vigil_core::DiffusionScoring);
    let scorer = if let Some(file) = &args.calibration {
        Scorer::from_calibration(&Calibration::load(file)?, dyn_policy)?
    } else {
        let kind = ScoreKind::from_name(&args.score)?;
        if kind == ScoreKind::EmbeddingMahalanobis {
            bail!(
                "embedding-mahalanobis is fitted on calibration rollouts: pass --calibration FILE"
            );
        }
        Scorer::new(score_config(kind, &args.options), dyn_policy)?
    };
    let episodes = read(&args.rollouts)?;
    let mut out = Vec::new();
    for ep in &episodes {
        // One scoring pass: the model-based scores cost forward passes of the policy.
        let steps = scorer.counted_scores(ep)?;
        let cumulative = vigil_monitor::running_sum(&steps);
        if !args.json {
            println!(
                "episode {} (seed {}, {}): {} steps, final cumulative {:.4}",
                ep.index,
                ep.seed.map_or_else(|| "-".into(), |s| s.to_string()),
                if ep.success { "success" } else { "failure" },
                steps.len(),
                cumulative.last().copied().unwrap_or(0.0)
            );
        }
        out.push(json!({
            "episode": ep.index,
            "seed": ep.seed,
            "success": ep.success,
            "env_step": ep.env_steps,
            "score": steps,
            "cumulative": cumulative,
        }));
    }
    if args.json {
        print_json(
            &json!({"score": scorer.kind().name(), "rollouts": args.rollouts, "episodes": out}),
        )?;
    }
    Ok(ExitCode::SUCCESS)
}

fn splits(args: &SplitsArgs) -> anyhow::Result<ExitCode> {
    let policy = load_policy(&args.options)?;
    let mut pool = Vec::new();
    for dir in &args.rollouts {
        pool.extend(read(dir)?.into_iter().filter(|e| e.success));
    }
    let refs: Vec<&RolloutEpisode> = pool.iter().collect();
    let mut out = Vec::new();
    for kind in score_kinds(&args.score)? {
        if kind == ScoreKind::EmbeddingMahalanobis {
            bail!(
                "embedding-mahalanobis is fitted per calibration set; `splits` checks fixed scores"
            );
        }
        let scorer = Scorer::new(
            score_config(kind, &args.options),
            policy
                .as_ref()
                .map(|p| p as &dyn vigil_core::DiffusionScoring),
        )?;
        let finals: Vec<f64> = scorer
            .cumulative_all(&refs)?
            .iter()
            .map(|c| c.last().copied().unwrap_or(0.0))
            .collect();
        for rule in [QuantileRule::Conformal, QuantileRule::Plain] {
            let c = vigil_monitor::split_check(
                &finals,
                args.calibration_episodes,
                args.delta,
                rule,
                args.splits,
                args.seed,
            )?;
            if !args.json {
                println!(
                    "{kind} ({rule:?}): mean FPR {:.4} ± {:.4} (SE) over {} splits of {} successful episodes (M = {}); delta {}, conformal expectation {:.4}; {}",
                    c.mean_fpr,
                    c.mean_fpr_se,
                    c.splits,
                    c.episodes,
                    c.calibration_episodes,
                    c.delta,
                    c.conformal_expectation,
                    if c.within_bound {
                        "within delta + 3 SE"
                    } else {
                        "ABOVE delta + 3 SE"
                    }
                );
            }
            out.push(json!({"score": kind.name(), "check": c}));
        }
    }
    if args.json {
        print_json(&json!({"rollouts": args.rollouts, "results": out}))?;
    }
    Ok(ExitCode::SUCCESS)
}
