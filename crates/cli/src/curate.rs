//! `vigil curate`: CUPID's featurise / score / filter / select steps over `vigil_curate`, and the
//! check bundle for comparing with MadryLab's traker (`scripts/curate/trak_torch.py check`).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context as _;
use clap::{Args, Subcommand};
use vigil_core::OutputGradient as _;
use vigil_curate::curate::{Curation, ScoresFile};
use vigil_curate::features::{self, SetKind};
use vigil_curate::npy::{self, Matrix};
use vigil_curate::{
    Aggregation, FeaturizeConfig, Method, ProjectorConfig, ProjectorKind, ScoreConfig, Shard,
    Sources,
};
use vigil_policy::diffusion::DiffusionPolicy;

use crate::util::{print_json, progress};

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Featurise every sample of the demonstrations (and holdout, rollouts): projected output
    /// gradients of the policy, written in resumable chunks (`--shard i/n` splits the work).
    Featurize(FeaturizeArgs),
    /// Score the demonstrations of a features directory (CUPID, CUPID-Quality, quality, random,
    /// oracle).
    Score(ScoreArgs),
    /// Write the training set without its `k` lowest-scored demonstrations.
    Filter(CurateArgs),
    /// Write the training set plus the `k` highest-scored holdout demonstrations.
    Select(CurateArgs),
    /// Import features computed elsewhere (`.npy` rows + a JSON list of episodes per set) into a
    /// features directory that `score`, `filter` and `select` take like vigil's own.
    Import(ImportArgs),
    /// Evaluate a policy retrained on a subset of the featurised demonstrations on the featurised
    /// rollout samples (output function and training loss, with the featurisation's draws): one
    /// input of `vigil curate lds`.
    Outputs(OutputsArgs),
    /// The linear datamodeling score: how well the influences predict the outputs of models
    /// retrained on subsets (`vigil curate outputs` files, at least 3; TRAK uses 50 or more).
    Lds(LdsArgs),
    /// Write a check bundle (network inputs, projection, vigil's influences) for
    /// `scripts/curate/trak_torch.py check`.
    Bundle(BundleArgs),
}

#[derive(Debug, Args)]
pub struct FeaturizeArgs {
    /// The policy (a directory with policy.json and model.safetensors).
    #[arg(long)]
    policy: PathBuf,
    /// The demonstrations the policy was trained on.
    #[arg(long)]
    demos: PathBuf,
    /// Demonstrations the policy was not trained on (for select-k).
    #[arg(long)]
    holdout: Option<PathBuf>,
    /// The policy's rollouts (`vigil rollout pusht`): the test samples and their returns.
    #[arg(long)]
    rollouts: Option<PathBuf>,
    /// The features directory (created, or resumed).
    #[arg(long)]
    out: PathBuf,
    /// Projection dimension d.
    #[arg(long, default_value_t = 4000)]
    proj_dim: usize,
    /// Projection: srht (structured, fast), gaussian (dense, for checks), identity, matrix.
    #[arg(long, default_value = "srht")]
    projector: ProjectorKind,
    /// The `[p, d]` .npy matrix of `--projector matrix`.
    #[arg(long)]
    matrix: Option<PathBuf>,
    /// Seed of the projection.
    #[arg(long, default_value_t = 0)]
    proj_seed: u64,
    /// (timestep, noise) draws per sample.
    #[arg(long, default_value_t = 64)]
    draws: usize,
    /// Seed of the draws.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Rows per chunk file (the unit of resumption and sharding).
    #[arg(long, default_value_t = 128)]
    chunk_rows: usize,
    /// This run's shard, i/n.
    #[arg(long, default_value = "0/1")]
    shard: Shard,
    /// Print the result as JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Debug, Args)]
pub struct ScoreArgs {
    /// The features directory.
    #[arg(long)]
    features: PathBuf,
    /// cupid, cupid-quality, quality, random, oracle, success-similarity or demo-score.
    #[arg(long, default_value = "cupid")]
    method: Method,
    /// Ridge of the kernel X^T X + lambda I.
    #[arg(long, default_value_t = 0.0)]
    lambda: f64,
    /// Rollout weights: sum (R, the reference code) or mean (R / (m H), the thesis).
    #[arg(long, default_value = "sum", value_parser = parse_aggregation)]
    aggregation: Aggregation,
    /// Subtract the mean return from every rollout's return (beyond the thesis).
    #[arg(long)]
    baseline: bool,
    /// Seed of the random method and the oracle's tie-break.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The oracle ranks by the demonstrations' recorded `strategy` labels in this order, best first
    /// (e.g. `normal-pushes,oblique`), instead of by their quality tiers.
    #[arg(long, value_name = "LABEL,...", value_delimiter = ',')]
    oracle_strategies: Option<Vec<String>>,
    /// Write the scores file here (what filter / select read).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print the scores as JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Debug, Args)]
pub struct CurateArgs {
    /// A scores file (`vigil curate score --out`).
    #[arg(long)]
    scores: PathBuf,
    /// Demonstrations to remove (filter) or add (select).
    #[arg(long)]
    k: usize,
    /// The curated dataset (LeRobot layout, written atomically).
    #[arg(long)]
    out: PathBuf,
    /// Replace an existing dataset at --out.
    #[arg(long)]
    overwrite: bool,
    /// The policy whose sample layout the scores were featurised with, for scores whose features
    /// directory is not on this machine and that do not record the layout themselves (files written
    /// before they did); the datasets' sample fingerprints are checked either way.
    #[arg(long)]
    policy: Option<PathBuf>,
    /// Print the result as JSON.
    #[arg(long)]
    json: bool,
}

#[derive(Debug, Args)]
pub struct ImportArgs {
    /// The training set's features, `[rows, d]` `.npy` (float32 or float64).
    #[arg(long)]
    train: PathBuf,
    /// Its episodes: a JSON list of `{"episode_index", "rows"}` in row order.
    #[arg(long)]
    train_episodes: PathBuf,
    /// The training dataset (what filter-k copies episodes of).
    #[arg(long)]
    demos: PathBuf,
    /// Holdout features (select-k).
    #[arg(long, requires_all = ["holdout_episodes", "holdout_demos"])]
    holdout: Option<PathBuf>,
    /// Holdout episodes (JSON).
    #[arg(long)]
    holdout_episodes: Option<PathBuf>,
    /// The holdout dataset.
    #[arg(long)]
    holdout_demos: Option<PathBuf>,
    /// Rollout features.
    #[arg(long)]
    rollouts: PathBuf,
    /// Rollout episodes: JSON `{"episode_index", "rows", "success"}` in row order.
    #[arg(long)]
    rollout_episodes: PathBuf,
    /// The features directory to write.
    #[arg(long)]
    out: PathBuf,
}

#[derive(Debug, Args)]
pub struct OutputsArgs {
    /// The features directory (of the policy trained on all the demonstrations).
    #[arg(long)]
    features: PathBuf,
    /// The retrained policy.
    #[arg(long)]
    policy: PathBuf,
    /// The dataset it was trained on: a subset of the featurised training demonstrations (each
    /// episode is found by its samples' fingerprint).
    #[arg(long)]
    trained_on: PathBuf,
    /// The outputs file to write (atomically).
    #[arg(long)]
    out: PathBuf,
}

#[derive(Debug, Args)]
pub struct LdsArgs {
    /// The features directory.
    #[arg(long)]
    features: PathBuf,
    /// Ridge of the kernel X^T X + lambda I.
    #[arg(long, default_value_t = 0.0)]
    lambda: f64,
    /// Seed of the control's permutations of the demonstrations (one per sample and rollout).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Write the report here as JSON.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
    /// The outputs files (`vigil curate outputs`), one per retrained model.
    #[arg(required = true)]
    outputs: Vec<PathBuf>,
}

#[derive(Debug, Args)]
pub struct BundleArgs {
    /// A features directory featurised with `--projector identity` or `gaussian` / `matrix` on a
    /// small policy (the projection is written as a dense matrix).
    #[arg(long)]
    features: PathBuf,
    /// The policy it was featurised with.
    #[arg(long)]
    policy: PathBuf,
    /// Ridge of the kernel.
    #[arg(long, default_value_t = 0.0)]
    lambda: f64,
    /// Training samples in the bundle (the first N rows; the kernel uses these only).
    #[arg(long, default_value_t = 256)]
    train_rows: usize,
    /// Test (rollout) samples in the bundle (the first M rows).
    #[arg(long, default_value_t = 32)]
    test_rows: usize,
    /// The bundle directory.
    #[arg(long)]
    out: PathBuf,
}

fn parse_aggregation(s: &str) -> Result<Aggregation, String> {
    match s {
        "sum" => Ok(Aggregation::Sum),
        "mean" => Ok(Aggregation::Mean),
        other => Err(format!("unknown aggregation {other:?} (sum, mean)")),
    }
}

pub fn run(command: Command) -> anyhow::Result<ExitCode> {
    match command {
        Command::Featurize(a) => featurize(&a),
        Command::Score(a) => score(&a),
        Command::Filter(a) => curate(&a, false),
        Command::Select(a) => curate(&a, true),
        Command::Import(a) => import(&a),
        Command::Outputs(a) => outputs(&a),
        Command::Lds(a) => lds(&a),
        Command::Bundle(a) => bundle(&a),
    }
}

fn outputs(a: &OutputsArgs) -> anyhow::Result<ExitCode> {
    let policy = load(&a.policy)?;
    let start = std::time::Instant::now();
    let o = vigil_curate::lds::evaluate_outputs(&policy, &a.features, &a.trained_on).with_context(
        || {
            format!(
                "evaluating {} on the rollout samples of {}",
                a.policy.display(),
                a.features.display()
            )
        },
    )?;
    vigil_curate::lds::write_outputs(&a.out, &o)?;
    let mean = |v: &[f32]| v.iter().map(|&x| f64::from(x)).sum::<f64>() / v.len().max(1) as f64;
    println!(
        "{}: {} rollout samples, trained on {} of the featurised demonstrations; mean output {:.5}, mean loss {:.5} ({:.1} s)",
        a.out.display(),
        o.loss.len(),
        o.subset.len(),
        mean(&o.output),
        mean(&o.loss),
        start.elapsed().as_secs_f64()
    );
    Ok(ExitCode::SUCCESS)
}

fn lds(a: &LdsArgs) -> anyhow::Result<ExitCode> {
    let outputs = a
        .outputs
        .iter()
        .map(|p| Ok((p.clone(), vigil_curate::lds::read_outputs(p)?)))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let report = vigil_curate::lds::lds(&a.features, a.lambda, a.seed, &outputs)
        .with_context(|| format!("the LDS of {}", a.features.display()))?;
    if let Some(out) = &a.out {
        crate::util::write_atomic(out, &serde_json::to_vec_pretty(&report)?)?;
    }
    if a.json {
        print_json(&report)?;
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "LDS of {} over {} subsets (mean {:.1} of {} demonstrations), lambda {}",
        report.features.display(),
        report.subsets,
        report.mean_subset_size,
        report.demonstrations,
        report.lambda
    );
    println!(
        "{:<12} {:>28} {:>28} {:>28}",
        "unit", "LDS (-loss)", "vs output function", "control (shuffled)"
    );
    for (unit, f) in [
        ("per sample", &report.per_sample),
        ("per rollout", &report.per_rollout),
    ] {
        let c = |c: &vigil_curate::lds::Correlation| {
            if c.units == c.clusters {
                format!("{:+.3} ± {:.3} (n {})", c.mean, c.ci95, c.units)
            } else {
                format!(
                    "{:+.3} ± {:.3} (n {} in {})",
                    c.mean, c.ci95, c.units, c.clusters
                )
            }
        };
        println!(
            "{unit:<12} {:>28} {:>28} {:>28}",
            c(&f.neg_loss),
            c(&f.output),
            c(&f.shuffled_neg_loss)
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn load(dir: &std::path::Path) -> anyhow::Result<DiffusionPolicy> {
    DiffusionPolicy::load(dir).with_context(|| format!("loading the policy in {}", dir.display()))
}

fn featurize(a: &FeaturizeArgs) -> anyhow::Result<ExitCode> {
    let policy = load(&a.policy)?;
    let config = FeaturizeConfig {
        projector: ProjectorConfig {
            kind: a.projector,
            dim: a.proj_dim,
            seed: a.proj_seed,
        },
        matrix: a.matrix.clone(),
        draws: a.draws,
        seed: a.seed,
        chunk_rows: a.chunk_rows,
    };
    let sources = Sources {
        train: a.demos.clone(),
        holdout: a.holdout.clone(),
        rollouts: a.rollouts.clone(),
    };
    let bar = progress(0, "featurize");
    let start = std::time::Instant::now();
    let mut resumed = 0;
    let meta = vigil_curate::featurize(&policy, &sources, &config, &a.out, a.shard, |p| {
        bar.set_length(p.total as u64);
        bar.set_position(p.done as u64);
        resumed = p.resumed;
    })
    .with_context(|| format!("featurising into {}", a.out.display()))?;
    bar.finish_and_clear();
    let rows: usize = meta.sets.iter().map(|s| s.rows).sum();
    if a.json {
        print_json(&meta)?;
    } else {
        println!(
            "featurised {} ({} sets, {rows} samples, p = {}, d = {}, shard {}/{}; {resumed} chunks were already done) in {:.1} s",
            a.out.display(),
            meta.sets.len(),
            meta.num_params,
            meta.dim,
            a.shard.index,
            a.shard.count,
            start.elapsed().as_secs_f64()
        );
        for s in &meta.sets {
            println!(
                "  {:<9} {:>4} episodes {:>7} samples  {}",
                s.kind.name(),
                s.episodes.len(),
                s.rows,
                s.dataset.display()
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn score(a: &ScoreArgs) -> anyhow::Result<ExitCode> {
    let config = ScoreConfig {
        method: a.method,
        aggregation: a.aggregation,
        baseline: a.baseline,
        seed: a.seed,
        oracle_strategies: a.oracle_strategies.clone(),
    };
    let scores = vigil_curate::curate::score_features(&a.features, a.lambda, &config)
        .with_context(|| format!("scoring {}", a.features.display()))?;
    if let Some(out) = &a.out {
        crate::util::write_atomic(out, &serde_json::to_vec_pretty(&scores)?)?;
    }
    if a.json {
        print_json(&scores)?;
    } else {
        print_scores(&scores);
    }
    Ok(ExitCode::SUCCESS)
}

fn print_scores(s: &ScoresFile) {
    println!(
        "{} scores of {} demonstrations from {} rollouts ({} successes), lambda {}",
        s.config.method.name(),
        s.demos.len(),
        s.rollouts,
        s.successes,
        s.lambda
    );
    let mut demos: Vec<_> = s.demos.iter().collect();
    demos.sort_by(|a, b| b.score.total_cmp(&a.score));
    println!(
        "{:>8} {:>8} {:>12} {:>12} {:>12} {:>12}  quality / strategy",
        "set", "episode", "score", "performance", "max_of_min", "min_of_max"
    );
    for d in demos {
        println!(
            "{:>8} {:>8} {:>12.4e} {:>12.4e} {:>12.4e} {:>12.4e}  {}{}",
            d.set.name(),
            d.episode_index,
            d.score,
            d.performance,
            d.max_of_min,
            d.min_of_max,
            d.quality.as_deref().unwrap_or("-"),
            d.strategy
                .as_deref()
                .map(|s| format!(" / {s}"))
                .unwrap_or_default()
        );
    }
}

fn curate(a: &CurateArgs, select: bool) -> anyhow::Result<ExitCode> {
    let scores = vigil_curate::curate::read_scores(&a.scores)?;
    // The sample layout: the scores file's own; for older files the features directory's when it
    // is here (a broken one is an error, not a fallback), else --policy's. A wrong layout cannot
    // pass: the datasets' sample fingerprints would not match.
    let layout = match (&scores.layout, &a.policy) {
        (Some(layout), _) => layout.clone(),
        (None, Some(policy)) if !scores.features.exists() => load(policy)?.sample_layout(),
        (None, _) => {
            features::read_meta(&scores.features)
                .with_context(|| {
                    format!(
                        "the features the scores in {} came from (or pass --policy DIR: the \
                         policy they were featurised with gives the sample layout)",
                        a.scores.display()
                    )
                })?
                .layout
        }
    };
    let curation = if select {
        Curation::Select(a.k)
    } else {
        Curation::Filter(a.k)
    };
    let options = vigil_data::ConvertOptions {
        overwrite: a.overwrite,
        ..vigil_data::ConvertOptions::default()
    };
    let report = vigil_curate::curate::write_curated(&scores, &layout, curation, &a.out, options)
        .with_context(|| format!("writing {}", a.out.display()))?;
    if a.json {
        print_json(&report)?;
    } else if select {
        println!(
            "wrote {} ({} episodes, {} frames): added holdout episodes {:?}",
            report.output.display(),
            report.episodes,
            report.frames,
            report.added
        );
    } else {
        println!(
            "wrote {} ({} episodes, {} frames): removed training episodes {:?}",
            report.output.display(),
            report.episodes,
            report.frames,
            report.removed
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn import(a: &ImportArgs) -> anyhow::Result<ExitCode> {
    use vigil_curate::features::ImportSet;
    let mut sets = vec![ImportSet {
        kind: SetKind::Train,
        features: a.train.clone(),
        episodes: a.train_episodes.clone(),
        dataset: a.demos.clone(),
    }];
    if let (Some(f), Some(e), Some(d)) = (&a.holdout, &a.holdout_episodes, &a.holdout_demos) {
        sets.push(ImportSet {
            kind: SetKind::Holdout,
            features: f.clone(),
            episodes: e.clone(),
            dataset: d.clone(),
        });
    }
    sets.push(ImportSet {
        kind: SetKind::Rollouts,
        features: a.rollouts.clone(),
        episodes: a.rollout_episodes.clone(),
        dataset: PathBuf::new(),
    });
    let meta = features::import(&sets, &a.out)
        .with_context(|| format!("importing into {}", a.out.display()))?;
    println!(
        "imported {} sets (d = {}) into {} as model {}",
        meta.sets.len(),
        meta.dim,
        a.out.display(),
        meta.model_id
    );
    Ok(ExitCode::SUCCESS)
}

/// The check bundle of `scripts/curate/README.md`: the network inputs of the first rows, the
/// projection as a dense matrix, and vigil's action influences of those rows.
fn bundle(a: &BundleArgs) -> anyhow::Result<ExitCode> {
    let policy = load(&a.policy)?;
    let meta = features::read_meta(&a.features)?;
    anyhow::ensure!(
        meta.model_id == policy.model_id(),
        "{} was featurised with another policy than {}",
        a.features.display(),
        a.policy.display()
    );
    let p = meta.num_params;
    let projector = match meta.config.projector.kind {
        ProjectorKind::Matrix => vigil_curate::Projector::from_matrix(npy::read(
            meta.config
                .matrix
                .as_ref()
                .context("a matrix featurisation names its matrix")?,
        )?),
        _ => vigil_curate::Projector::new(&meta.config.projector, p)?,
    };
    anyhow::ensure!(
        p * projector.output_dim() <= 200_000_000,
        "the dense projection would be {p} x {} values: bundles are for small policies",
        projector.output_dim()
    );
    std::fs::create_dir_all(&a.out)?;
    let take = |kind: SetKind, rows: usize, name: &str| -> anyhow::Result<Matrix> {
        let layout = &meta.layout;
        let set = meta
            .set(kind)
            .with_context(|| format!("no {} set", kind.name()))?;
        let samples = match kind {
            SetKind::Rollouts => features::rollout_samples(&set.dataset, layout)?,
            _ => features::demo_samples(&set.dataset, kind, layout)?,
        };
        let n = rows.min(samples.meta.rows);
        let (wl, cl) = (layout.window_len(), layout.chunk_len());
        let (mut cond, mut noisy, mut ts) = (Vec::new(), Vec::new(), Vec::<i64>::new());
        for r in 0..n {
            let (t, noise) = features::draws(
                meta.config.seed,
                kind,
                r,
                meta.config.draws,
                policy.diffusion_steps(),
                cl,
            );
            let (c, x) = policy.output_function_inputs(
                &samples.windows[r * wl..(r + 1) * wl],
                &samples.chunks[r * cl..(r + 1) * cl],
                &t,
                &noise,
            )?;
            cond.extend(c);
            noisy.extend(x);
            ts.extend(t.iter().map(|&v| i64::try_from(v).unwrap_or(i64::MAX)));
        }
        let d = meta.config.draws;
        npy::write(
            &a.out.join(format!("{name}_cond.npy")),
            &Matrix {
                rows: n,
                cols: wl,
                data: cond,
            },
        )?;
        npy::write_shaped(
            &a.out.join(format!("{name}_noisy.npy")),
            &[n, d, layout.horizon, layout.action_dim],
            &noisy,
        )?;
        npy::write_i64(&a.out.join(format!("{name}_timesteps.npy")), n, d, &ts)?;
        let all = features::read_set(&a.features, &meta, kind)?;
        Ok(Matrix {
            rows: n,
            cols: all.cols,
            data: all.data[..n * all.cols].to_vec(),
        })
    };
    let train = take(SetKind::Train, a.train_rows, "train")?;
    let test = take(SetKind::Rollouts, a.test_rows, "test")?;
    let kernel = vigil_curate::Kernel::fit(&train, a.lambda)?;
    let scores = vigil_curate::influence::action_influences(&kernel, &test, &train);
    npy::write(&a.out.join("vigil_scores.npy"), &scores)?;
    if projector.kind() != ProjectorKind::Identity {
        npy::write(&a.out.join("projection.npy"), &projector.dense())?;
    }
    let policy_dir = a.out.join("policy");
    std::fs::create_dir_all(&policy_dir)?;
    for f in [
        vigil_policy::diffusion::CONFIG_FILE,
        vigil_policy::diffusion::WEIGHTS_FILE,
    ] {
        std::fs::copy(a.policy.join(f), policy_dir.join(f))
            .with_context(|| format!("copying {f}"))?;
    }
    let order = policy.param_order();
    crate::util::write_atomic(
        &a.out.join("params.json"),
        &serde_json::to_vec(&serde_json::json!({ "order": order }))?,
    )?;
    let info = serde_json::json!({
        "lambda": a.lambda, "p": p, "d": projector.output_dim(), "draws": meta.config.draws,
        "n_train": train.rows, "n_test": test.rows,
        "horizon": meta.layout.horizon, "action_dim": meta.layout.action_dim,
    });
    crate::util::write_atomic(
        &a.out.join("bundle.json"),
        &serde_json::to_vec_pretty(&info)?,
    )?;
    println!(
        "wrote the check bundle {} ({} train x {} test samples, p = {p}, d = {})",
        a.out.display(),
        train.rows,
        test.rows,
        projector.output_dim()
    );
    Ok(ExitCode::SUCCESS)
}
