//! `vigil monitor ...`: calibrate failure detectors on recorded rollouts, evaluate them, print scores.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, bail};
use clap::Subcommand;
use serde_json::json;
use vigil_monitor::eval::{
    Evaluator, ScoreSeries, Split, VlmAlarms, calibration_files, parse_pools,
};
use vigil_monitor::report::{markdown_table, summary_table, write_report};
use vigil_monitor::{
    Calibration, CalibrationOptions, EpisodeStatistic, JointCalibration, KdeBandwidth,
    QuantileRule, RolloutEpisode, ScoreConfig, ScoreKind, ScoreRegistry, Scorer, Statistic,
    ThresholdRule,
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
    /// Detection metrics when only the first T inference steps count, for a range of T: each
    /// calibration is re-derived at every T from the series it keeps (episode length taken out).
    Sweep(Box<SweepArgs>),
    /// The false-positive guarantee on fresh episodes: calibrate on each of several rollout datasets
    /// (disjoint calibration sets) and test each on the successes of other datasets.
    Fpr(Box<FprArgs>),
}

/// `vigil monitor sweep` options.
#[derive(Debug, clap::Args)]
pub struct SweepArgs {
    /// Calibration files or directories (version 2: they keep their series).
    #[arg(long, num_args = 1.., required = true)]
    pub calibration: Vec<PathBuf>,
    /// Test rollout datasets (each one split).
    #[arg(long, num_args = 1.., required = true)]
    pub rollouts: Vec<PathBuf>,
    /// Pools `NAME=SPLIT,SPLIT`, as `vigil monitor eval --pool` (default: one pool of every split).
    #[arg(long)]
    pub pool: Vec<String>,
    /// Cut-offs T in inference steps: a list `5,10,20` or a range `FIRST:LAST[:STEP]` (default 5:37).
    #[arg(long, default_value = "5:37")]
    pub cutoffs: String,
    /// Threshold rules, comma-separated: constant, per-step, band.
    #[arg(long, value_delimiter = ',', default_value = "constant")]
    pub rules: Vec<String>,
    /// The policy, for calibrations of scores that need it (the scores' settings come from the
    /// calibration files).
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// Also write sweep.json and the plots (balanced accuracy and AUROC vs T) into this directory.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// `vigil monitor fpr` options.
#[derive(Debug, clap::Args)]
pub struct FprArgs {
    /// Calibration rollout datasets: each one's first --episodes successes form one calibration set.
    #[arg(long, num_args = 1.., required = true)]
    pub calibration_rollouts: Vec<PathBuf>,
    /// Test rollout datasets (other seeds): every successful episode is a test episode.
    #[arg(long, num_args = 1.., required = true)]
    pub test_rollouts: Vec<PathBuf>,
    /// Score functions, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "stac-mmd")]
    pub score: Vec<String>,
    /// Successful episodes per calibration set, M.
    #[arg(long, default_value_t = 50)]
    pub episodes: usize,
    /// Miscoverage.
    #[arg(long, default_value_t = 0.05)]
    pub delta: f64,
    /// Threshold rules, comma-separated: constant, per-step, band.
    #[arg(long, value_delimiter = ',', default_value = "constant,band,per-step")]
    pub rules: Vec<String>,
    /// The band's scale floor, a fraction of its mean scale over steps.
    #[arg(long, default_value_t = vigil_monitor::threshold::SCALE_FLOOR)]
    pub band_floor: f64,
    /// The per-episode statistic of the constant rule: `max` or `final`.
    #[arg(long, default_value = "max")]
    pub calibrate_on: String,
    #[command(flatten)]
    pub options: ScoreOptions,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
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
    /// The KDE bandwidth of stac-fkl and stac-rkl: `max-eig` (sigma = sqrt(lambda_max), the reference
    /// code's) or `thesis-beta` (the thesis's exp(-||x - y||^2 / beta), beta = sqrt(lambda_max)).
    #[arg(long, default_value = "max-eig")]
    pub kde_bandwidth: String,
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
    /// The per-episode statistic a constant threshold is the quantile of: `max` (the maximum of the
    /// cumulative score; what the alarm rule needs) or `final` (its last value, the reference code's).
    #[arg(long, default_value = "max")]
    pub calibrate_on: String,
    /// How the threshold depends on the inference step: `constant`, `per-step` (the conformal quantile
    /// at each step; a per-step guarantee only) or `band` (a split-conformal band; an episode-level
    /// guarantee).
    #[arg(long, default_value = "constant")]
    pub threshold_rule: String,
    /// The band's scale floor, a fraction of its mean scale over steps (band only): a larger floor
    /// flattens the band's early part; any value keeps the guarantee.
    #[arg(long, default_value_t = vigil_monitor::threshold::SCALE_FLOOR)]
    pub band_floor: f64,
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
        Command::Sweep(args) => sweep(&args),
        Command::Fpr(args) => fpr(&args),
    }
}

type Policy = vigil_policy::diffusion::DiffusionPolicy;

fn load_policy(options: &ScoreOptions) -> anyhow::Result<Option<Policy>> {
    load_policy_dir(options.policy.as_deref())
}

fn load_policy_dir(dir: Option<&Path>) -> anyhow::Result<Option<Policy>> {
    dir.map(|dir| {
        Policy::load(dir).with_context(|| format!("loading the policy in {}", dir.display()))
    })
    .transpose()
}

fn scoring(policy: Option<&Policy>) -> Option<&dyn vigil_core::DiffusionScoring> {
    policy.map(|p| p as &dyn vigil_core::DiffusionScoring)
}

/// The settings of score `name` with the command line's options.
fn score_config(
    registry: &ScoreRegistry,
    name: &str,
    options: &ScoreOptions,
) -> anyhow::Result<ScoreConfig> {
    let mut config = ScoreConfig {
        model_samples: options.model_samples,
        dims: options.dims.clone(),
        batch_limit: options.batch,
        horizon: options.horizon,
        ..registry.config(name)?
    };
    let bandwidth = match options.kde_bandwidth.as_str() {
        "max-eig" => KdeBandwidth::MaxEig,
        "thesis-beta" => KdeBandwidth::ThesisBeta,
        other => bail!("--kde-bandwidth {other:?}: expected `max-eig` or `thesis-beta`"),
    };
    if bandwidth != KdeBandwidth::default() {
        config.statistic = match config.kind {
            ScoreKind::StacFkl => Some(Statistic::ForwardKl { bandwidth }),
            ScoreKind::StacRkl => Some(Statistic::ReverseKl { bandwidth }),
            _ => config.statistic,
        };
    }
    Ok(config)
}

fn quantile_rule(name: &str) -> anyhow::Result<QuantileRule> {
    match name {
        "conformal" => Ok(QuantileRule::Conformal),
        "plain" => Ok(QuantileRule::Plain),
        other => bail!("--rule {other:?}: expected `conformal` or `plain`"),
    }
}

fn episode_statistic(name: &str) -> anyhow::Result<EpisodeStatistic> {
    match name {
        "max" => Ok(EpisodeStatistic::MaxCumulative),
        "final" => Ok(EpisodeStatistic::FinalCumulative),
        other => bail!("--calibrate-on {other:?}: expected `max` or `final`"),
    }
}

fn threshold_rules(names: &[String]) -> anyhow::Result<Vec<ThresholdRule>> {
    names
        .iter()
        .map(|n| ThresholdRule::from_name(n).with_context(|| format!("--rules {n}")))
        .collect()
}

/// Parses `5,10,20` or `FIRST:LAST[:STEP]` into cut-offs (each at least 1).
fn parse_cutoffs(spec: &str) -> anyhow::Result<Vec<usize>> {
    let bad =
        || format!("--cutoffs {spec:?}: expected `5,10,20` or `FIRST:LAST[:STEP]` (steps >= 1)");
    let cutoffs: Vec<usize> = if spec.contains(':') {
        let parts: Vec<usize> = spec
            .split(':')
            .map(|p| p.trim().parse::<usize>())
            .collect::<Result<_, _>>()
            .with_context(bad)?;
        let (first, last, step) = match parts[..] {
            [a, b] => (a, b, 1),
            [a, b, c] => (a, b, c),
            _ => bail!(bad()),
        };
        if step == 0 || first > last {
            bail!(bad());
        }
        (first..=last).step_by(step).collect()
    } else {
        spec.split(',')
            .map(|p| p.trim().parse::<usize>())
            .collect::<Result<_, _>>()
            .with_context(bad)?
    };
    if cutoffs.is_empty() || cutoffs.contains(&0) {
        bail!(bad());
    }
    Ok(cutoffs)
}

/// The names `--score` selects (`all`: every registered score).
fn score_names(registry: &ScoreRegistry, names: &[String]) -> anyhow::Result<Vec<String>> {
    let scores = registry
        .select(names)
        .with_context(|| format!("--score {}", names.join(",")))?;
    Ok(scores.iter().map(|s| s.name().to_owned()).collect())
}

fn read(dir: &Path) -> anyhow::Result<Vec<RolloutEpisode>> {
    // The library's error names the dataset and the file that failed.
    Ok(vigil_monitor::read_rollouts(dir)?)
}

/// What counts as success in the rollouts `vigil rollout pusht` records.
fn success_criterion() -> String {
    format!(
        "coverage >= {:.2} within {} steps; positive = failed episode",
        vigil_policy::rollout::EVAL_SUCCESS_COVERAGE,
        vigil_policy::rollout::RolloutOptions::default().max_steps
    )
}

fn calibrate(args: &CalibrateArgs) -> anyhow::Result<ExitCode> {
    let rule = quantile_rule(&args.rule)?;
    let options = CalibrationOptions {
        delta: args.delta,
        quantile: rule,
        threshold: ThresholdRule::from_name(&args.threshold_rule)
            .with_context(|| format!("--threshold-rule {}", args.threshold_rule))?,
        statistic: episode_statistic(&args.calibrate_on)?,
        cutoff: None,
        band_floor: args.band_floor,
    };
    let registry = ScoreRegistry::builtin();
    let names = score_names(&registry, &args.score)?;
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
    let several = names.len() > 1;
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
    for name in &names {
        let start = std::time::Instant::now();
        let config = score_config(&registry, name, &args.options)?;
        let scorer = registry.scorer(config, scoring(policy.as_ref()))?;
        let calibration = scorer
            .calibrate_with(&successes, &options)
            .with_context(|| format!("calibrating {name} on {}", args.rollouts.display()))?;
        let path = if several {
            args.out.join(format!("{name}.json"))
        } else {
            args.out.clone()
        };
        calibration.save(&path)?;
        if let (Some(vlm), Some(joint_out)) = (&vlm, &args.joint_out) {
            calibrate_joint(vlm, &calibration, &successes, args.delta, joint_out)?;
        }
        eprintln!(
            "{name}: threshold {:.4} ({} on the {}) from {} successful episodes (delta {}, {} rule) -> \
             {} ({:.1} s)",
            calibration.threshold,
            options.threshold,
            if options.threshold == ThresholdRule::Constant {
                format!("{} cumulative score", args.calibrate_on)
            } else {
                "margin".to_owned()
            },
            calibration.episodes,
            args.delta,
            args.rule,
            path.display(),
            start.elapsed().as_secs_f64()
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// STAC OR the VLM calibrated jointly on the same successes, written to `out`.
fn calibrate_joint(
    vlm: &Vlm,
    calibration: &Calibration,
    successes: &[&RolloutEpisode],
    delta: f64,
    out: &Path,
) -> anyhow::Result<()> {
    let name = &calibration.score_name;
    let row = vlm.setup.row_name();
    let replay = vlm.run("calibration", successes)?;
    let joint = vlm
        .setup
        .calibrate_joint(calibration, &replay, delta)
        .with_context(|| format!("joint calibration of {name} and {row}"))?;
    joint.save(out)?;
    eprintln!(
        "sentinel ({name} OR {row}): the VLM flagged {} of {} calibration successes; STAC threshold \
         {:.4} (alone {:.4}) -> {}",
        joint.vlm_false_alarms,
        calibration.episodes,
        joint.stac_threshold,
        calibration.threshold,
        out.display()
    );
    Ok(())
}

fn eval(args: &EvalArgs) -> anyhow::Result<ExitCode> {
    let policy = load_policy(&args.options)?;
    let registry = ScoreRegistry::builtin();
    let splits = args
        .rollouts
        .iter()
        .map(|d| Ok(Split::read(d)?))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let names: Vec<String> = splits.iter().map(|s| s.name.clone()).collect();
    let pools = parse_pools(&args.pool, &names)?;
    let vlm = Vlm::from_args(&args.vlm)?;
    if vlm.is_none() && !args.joint_calibration.is_empty() {
        bail!("--joint-calibration needs the VLM it was calibrated with (--vlm or --vlm-config)");
    }
    let alarms = match &vlm {
        Some(v) => Some(VlmAlarms {
            row_name: v.setup.row_name(),
            alarms: (splits.iter())
                .map(|s| Ok(v.run(&s.name, &s.refs())?.alarms))
                .collect::<anyhow::Result<_>>()?,
        }),
        None => None,
    };
    let mut evaluator = Evaluator::new(&splits, pools, alarms)?;
    for file in calibration_files(&args.calibration, &registry)? {
        let calibration = Calibration::load(&file)?;
        let scorer = registry
            .from_calibration(&calibration, scoring(policy.as_ref()))
            .with_context(|| format!("{}", file.display()))?;
        evaluator.add_calibration(calibration, &scorer)?;
    }
    for file in &args.joint_calibration {
        let joint = JointCalibration::load(file)?;
        (evaluator.add_joint(&joint))
            .with_context(|| format!("--joint-calibration {}", file.display()))?;
    }
    let description = vlm.as_ref().map(|v| v.setup.describe());
    let evaluation = evaluator.finish(success_criterion(), args.rollouts.clone(), description);
    if let Some(dir) = &args.report {
        write_report(dir, &evaluation, &registry)?;
    }
    let report = &evaluation.report;
    if args.json {
        print_json(report)?;
    } else {
        println!("{}", summary_table(&report.summary_over_pools));
        println!("{}", markdown_table(&report.results));
    }
    Ok(ExitCode::SUCCESS)
}

/// A scorer for `vigil monitor scores`: from a calibration file, or a score that needs no fit.
fn scores_scorer<'p>(
    args: &ScoresArgs,
    registry: &ScoreRegistry,
    policy: Option<&'p Policy>,
) -> anyhow::Result<Scorer<'p>> {
    if let Some(file) = &args.calibration {
        return Ok(registry.from_calibration(&Calibration::load(file)?, scoring(policy))?);
    }
    let config = score_config(registry, &args.score, &args.options)?;
    if registry.get(&args.score)?.fits_on_calibration() {
        bail!(
            "{} is fitted on calibration rollouts: pass --calibration FILE",
            args.score
        );
    }
    Ok(registry.scorer(config, scoring(policy))?)
}

fn scores(args: &ScoresArgs) -> anyhow::Result<ExitCode> {
    let policy = load_policy(&args.options)?;
    let scorer = scores_scorer(args, &ScoreRegistry::builtin(), policy.as_ref())?;
    let mut episodes = Vec::new();
    for ep in &read(&args.rollouts)? {
        let series = ScoreSeries::of(&scorer, ep)?;
        if !args.json {
            println!("{series}");
        }
        episodes.push(series);
    }
    if args.json {
        let out = json!({"score": scorer.name(), "rollouts": args.rollouts, "episodes": episodes});
        print_json(&out)?;
    }
    Ok(ExitCode::SUCCESS)
}

fn splits(args: &SplitsArgs) -> anyhow::Result<ExitCode> {
    let policy = load_policy(&args.options)?;
    let registry = ScoreRegistry::builtin();
    let mut pool = Vec::new();
    for dir in &args.rollouts {
        pool.extend(read(dir)?.into_iter().filter(|e| e.success));
    }
    let refs: Vec<&RolloutEpisode> = pool.iter().collect();
    let mut out = Vec::new();
    for name in score_names(&registry, &args.score)? {
        if registry.get(&name)?.fits_on_calibration() {
            bail!("{name} is fitted per calibration set; `splits` checks fixed scores");
        }
        let config = score_config(&registry, &name, &args.options)?;
        let scorer = registry.scorer(config, scoring(policy.as_ref()))?;
        let statistic = scorer.score().calibration_statistic();
        let finals: Vec<f64> = scorer
            .cumulative_all(&refs)?
            .iter()
            .map(|c| statistic.of(c))
            .collect();
        for rule in [QuantileRule::Conformal, QuantileRule::Plain] {
            let (m, delta) = (args.calibration_episodes, args.delta);
            let c = vigil_monitor::split_check(&finals, m, delta, rule, args.splits, args.seed)?;
            if !args.json {
                println!("{name} ({rule:?}): {c}");
            }
            out.push(json!({"score": name, "check": c}));
        }
    }
    if args.json {
        print_json(&json!({"rollouts": args.rollouts, "results": out}))?;
    }
    Ok(ExitCode::SUCCESS)
}

fn sweep(args: &SweepArgs) -> anyhow::Result<ExitCode> {
    let cutoffs = parse_cutoffs(&args.cutoffs)?;
    let rules = threshold_rules(&args.rules)?;
    let policy = load_policy_dir(args.policy.as_deref())?;
    let registry = ScoreRegistry::builtin();
    let splits = args
        .rollouts
        .iter()
        .map(|d| Ok(Split::read(d)?))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let names: Vec<String> = splits.iter().map(|s| s.name.clone()).collect();
    let pools = parse_pools(&args.pool, &names)?;
    let (mut rows, mut summary) = (Vec::new(), Vec::new());
    for file in calibration_files(&args.calibration, &registry)? {
        let calibration = Calibration::load(&file)?;
        let scorer = registry
            .from_calibration(&calibration, scoring(policy.as_ref()))
            .with_context(|| format!("{}", file.display()))?;
        let scored = splits
            .iter()
            .map(|s| Ok(vigil_monitor::eval::score_split(&scorer, s)?))
            .collect::<anyhow::Result<Vec<_>>>()?;
        let (r, s) =
            vigil_monitor::sweep::cutoff_sweep(&calibration, &scored, &pools, &cutoffs, &rules)
                .with_context(|| format!("sweeping {}", file.display()))?;
        rows.extend(r);
        summary.extend(s);
    }
    let report = vigil_monitor::sweep::SweepReport {
        cutoffs,
        pools,
        rows,
        summary,
    };
    if let Some(dir) = &args.report {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let mut bytes = serde_json::to_vec_pretty(&report)?;
        bytes.push(b'\n');
        vigil_core::fs::write_atomic(&dir.join("sweep.json"), &bytes)
            .with_context(|| format!("writing {}", dir.join("sweep.json").display()))?;
        vigil_monitor::sweep::sweep_plots(dir, &report.summary)?;
    }
    if args.json {
        print_json(&report)?;
    } else {
        println!("| score | rule | T | balanced accuracy | AUROC | TPR | TNR |");
        println!("|---|---|---|---|---|---|---|");
        let f = |m: &vigil_monitor::eval::MetricSummary| {
            m.mean.map_or_else(|| "-".to_owned(), |v| format!("{v:.3}"))
        };
        for s in &report.summary {
            println!(
                "| {} | {} | {} | {} | {} | {} | {} |",
                s.score,
                s.rule,
                s.cutoff,
                f(&s.balanced_accuracy),
                f(&s.auroc),
                f(&s.tpr),
                f(&s.tnr)
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn fpr(args: &FprArgs) -> anyhow::Result<ExitCode> {
    let rules = threshold_rules(&args.rules)?;
    let statistic = episode_statistic(&args.calibrate_on)?;
    let policy = load_policy(&args.options)?;
    let registry = ScoreRegistry::builtin();
    let mut sets = Vec::new();
    for dir in &args.calibration_rollouts {
        let successes: Vec<RolloutEpisode> = read(dir)?
            .into_iter()
            .filter(|e| e.success)
            .take(args.episodes)
            .collect();
        if successes.len() < args.episodes {
            bail!(
                "{} has {} successful episodes, fewer than --episodes {}",
                dir.display(),
                successes.len(),
                args.episodes
            );
        }
        let name = dir.file_name().map_or_else(
            || dir.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        );
        sets.push((name, successes));
    }
    let mut tests = Vec::new();
    for dir in &args.test_rollouts {
        tests.extend(read(dir)?.into_iter().filter(|e| e.success));
    }
    let test_refs: Vec<&RolloutEpisode> = tests.iter().collect();
    let mut out = Vec::new();
    for name in score_names(&registry, &args.score)? {
        let config = score_config(&registry, &name, &args.options)?;
        let fitted = registry.get(&name)?.fits_on_calibration();
        // A score fitted on the calibration set scores the tests with each set's fit.
        let shared = if fitted {
            Vec::new()
        } else {
            registry
                .scorer(config.clone(), scoring(policy.as_ref()))?
                .cumulative_all(&test_refs)?
        };
        for &rule in &rules {
            let options = CalibrationOptions {
                delta: args.delta,
                threshold: rule,
                statistic,
                band_floor: args.band_floor,
                ..CalibrationOptions::default()
            };
            let calibrations = sets
                .iter()
                .map(|(set, episodes)| {
                    let refs: Vec<&RolloutEpisode> = episodes.iter().collect();
                    let scorer = registry.scorer(config.clone(), scoring(policy.as_ref()))?;
                    let calibration = scorer
                        .calibrate_with(&refs, &options)
                        .with_context(|| format!("calibrating {name} ({rule}) on {set}"))?;
                    let tests = if fitted {
                        registry
                            .from_calibration(&calibration, scoring(policy.as_ref()))?
                            .cumulative_all(&test_refs)?
                    } else {
                        shared.clone()
                    };
                    Ok(vigil_monitor::fpr::CalibratedSet {
                        name: set.clone(),
                        calibration,
                        tests,
                    })
                })
                .collect::<anyhow::Result<Vec<_>>>()?;
            let check = vigil_monitor::fpr::fresh_fpr(&calibrations)?;
            if !args.json {
                println!("{check}");
            }
            out.push(check);
        }
    }
    if args.json {
        print_json(&json!({
            "calibration_rollouts": args.calibration_rollouts,
            "test_rollouts": args.test_rollouts,
            "test_successes": tests.len(),
            "episodes_per_set": args.episodes,
            "calibrate_on": args.calibrate_on,
            "results": out,
        }))?;
    }
    Ok(ExitCode::SUCCESS)
}
