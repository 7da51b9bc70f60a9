//! `vigil skills generate|merge|train`: the skill library's training data and models (issue 14).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context as _, bail};
use clap::Subcommand;
use serde_json::json;
use vigil_skills::Skill;
use vigil_skills::data::SkillData;
use vigil_skills::generate::{GenerateConfig, RunOptions, generate, merge};
use vigil_skills::models::SkillModel;
use vigil_skills::train::{TrainConfig, train};

use crate::util::print_json;

/// Skill-library commands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Generate training tuples for one skill or all four (into OUT/SKILL/): contexts from the 16
    /// tasks, a uniform + object-relative proposal mixture, simulated labels. Resumable; shardable.
    Generate {
        /// `pick`, `place`, `pull`, `push` or `all`.
        #[arg(long, default_value = "all")]
        skill: String,
        /// Output directory (one sub-directory per skill).
        #[arg(long)]
        out: PathBuf,
        /// Scenes per skill (each gives --actions-per-scene tuples). Default: pick/place 40,000,
        /// pull/push 26,000.
        #[arg(long)]
        scenes: Option<usize>,
        /// Actions executed per scene. Default: pick/place 8, pull/push 12.
        #[arg(long)]
        actions_per_scene: Option<usize>,
        /// Scenes per chunk file. Default: 250.
        #[arg(long)]
        scenes_per_chunk: Option<usize>,
        /// Probability of a uniform action (the rest: object-relative). Default: pick/place 0.3,
        /// pull/push 0.1.
        #[arg(long)]
        uniform_share: Option<f64>,
        /// Once a scene has a success, the share of its non-uniform draws that are local steps around
        /// one. Default: pick/place 0.25, pull/push 0.9.
        #[arg(long)]
        local_share: Option<f64>,
        /// A second round: draw actions from the actors of this model directory (of `vigil skills
        /// train`; its `SKILL/actor.safetensors` sha256 is recorded in the config).
        #[arg(long)]
        actor_models: Option<PathBuf>,
        /// With --actor-models: of the draws neither uniform nor local, the share from the actor.
        #[arg(long, default_value_t = 0.7)]
        actor_share: f64,
        /// Seed (a second round's data takes another seed than the first's, for fresh scenes).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// This process's shard `i/n` (chunks k with k % n == i); merge the shard directories after.
        #[arg(long, default_value = "0/1")]
        shard: String,
        /// Continue an interrupted run in OUT (same config).
        #[arg(long)]
        resume: bool,
        /// Worker threads (default: all cores).
        #[arg(long)]
        threads: Option<usize>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Train one skill's models (or all four's) from DATA/SKILL/ into OUT/SKILL/: the Q-ensemble,
    /// the actor, the dynamics. Resumes an interrupted run in OUT (same recipe and data).
    Train {
        /// `pick`, `place`, `pull`, `push` or `all`.
        #[arg(long, default_value = "all")]
        skill: String,
        /// Dataset directory (of `vigil skills generate`, one sub-directory per skill).
        #[arg(long)]
        data: PathBuf,
        /// More dataset directories of the same layout, joined after --data (e.g. a second round's
        /// on-policy data, `vigil skills generate --actor-models`); repeatable.
        #[arg(long)]
        extra_data: Vec<PathBuf>,
        /// Model directory (one sub-directory per skill).
        #[arg(long)]
        out: PathBuf,
        /// Recipe JSON (a `TrainConfig`; missing fields are errors). Default: the scaled recipe.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Multiply every stage's steps by this factor (after --config), e.g. 0.1 for a quick run.
        #[arg(long)]
        steps_scale: Option<f64>,
        /// Use at most this many training tuples (learning curves).
        #[arg(long)]
        max_train_tuples: Option<usize>,
        /// Seed.
        #[arg(long)]
        seed: Option<u64>,
        /// Worker threads (default: all cores).
        #[arg(long)]
        threads: Option<usize>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Evaluate trained skills on fresh feasible scenes: actor success (one try, mean action) against
    /// random and heuristic baselines, Q precision / recall on held-out data, dynamics error, OOD.
    Eval {
        /// Model directory (of `vigil skills train`).
        #[arg(long)]
        models: PathBuf,
        /// Dataset directory (for Q precision / recall on its held-out scenes); optional.
        #[arg(long)]
        data: Option<PathBuf>,
        /// `pick`, `place`, `pull`, `push` or `all` (those with a model).
        #[arg(long, default_value = "all")]
        skill: String,
        /// Fresh feasible scenes per skill.
        #[arg(long, default_value_t = 500)]
        scenes: usize,
        /// Seed of the scenes.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Write each skill's OOD histogram here (`ood-SKILL.png`).
        #[arg(long)]
        plots: Option<PathBuf>,
        /// Store each skill's OOD threshold in its model card (`model.json`).
        #[arg(long)]
        write_ood: bool,
        /// Worker threads (default: all cores).
        #[arg(long)]
        threads: Option<usize>,
        /// Print JSON (per skill: `success_rate` and the other figures).
        #[arg(long)]
        json: bool,
    },
    /// Merge shard directories of one skill into OUT (same config); writes the summary when complete.
    Merge {
        /// Output directory (of one skill).
        #[arg(long)]
        out: PathBuf,
        /// Shard directories (of the same skill).
        #[arg(required = true)]
        inputs: Vec<PathBuf>,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

fn parse_shard(text: &str) -> anyhow::Result<(usize, usize)> {
    let (i, n) = text
        .split_once('/')
        .with_context(|| format!("--shard `{text}`: expected i/n, e.g. 0/4"))?;
    let (i, n): (usize, usize) = (
        i.trim()
            .parse()
            .with_context(|| format!("--shard `{text}`: `{i}` is not a number"))?,
        n.trim()
            .parse()
            .with_context(|| format!("--shard `{text}`: `{n}` is not a number"))?,
    );
    if n == 0 || i >= n {
        bail!("--shard `{text}`: needs 0 <= i < n");
    }
    Ok((i, n))
}

fn parse_skills(text: &str) -> anyhow::Result<Vec<Skill>> {
    Ok(if text == "all" {
        Skill::ALL.to_vec()
    } else {
        vec![Skill::parse(text)?]
    })
}

fn train_config(
    path: Option<&PathBuf>,
    steps_scale: Option<f64>,
    max_train_tuples: Option<usize>,
    seed: Option<u64>,
) -> anyhow::Result<TrainConfig> {
    let mut config = match path {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            serde_json::from_str(&text)
                .with_context(|| format!("{}: not a TrainConfig", p.display()))?
        }
        None => TrainConfig::default(),
    };
    if let Some(f) = steps_scale {
        if !(f > 0.0 && f.is_finite()) {
            bail!("--steps-scale {f}: must be positive");
        }
        for s in [&mut config.q, &mut config.actor, &mut config.dynamics] {
            s.steps = ((s.steps as f64 * f).round() as u64).max(1);
            s.warmup_steps = ((s.warmup_steps as f64 * f).round() as u64).min(s.steps / 2);
        }
        config.checkpoint_every = config.checkpoint_every.min(config.q.steps.max(1));
        config.eval_every = config.eval_every.min(config.q.steps.max(1));
    }
    if max_train_tuples.is_some() {
        config.max_train_tuples = max_train_tuples;
    }
    if let Some(s) = seed {
        config.seed = s;
    }
    Ok(config)
}

/// Runs a skills command.
pub fn run(command: Command) -> anyhow::Result<ExitCode> {
    match command {
        Command::Train {
            skill,
            data,
            extra_data,
            out,
            config,
            steps_scale,
            max_train_tuples,
            seed,
            threads,
            json,
        } => {
            let config = train_config(config.as_ref(), steps_scale, max_train_tuples, seed)?;
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads.unwrap_or(0))
                .build()
                .context("building the worker pool")?;
            let mut reports = Vec::new();
            for s in parse_skills(&skill)? {
                let dirs: Vec<PathBuf> = std::iter::once(&data)
                    .chain(&extra_data)
                    .map(|d| d.join(s.name()))
                    .collect();
                let dataset = SkillData::open_all(&dirs, s).with_context(|| {
                    let shown: Vec<String> = dirs.iter().map(|d| d.display().to_string()).collect();
                    format!("opening the {s} data in {}", shown.join(", "))
                })?;
                let mut last = std::time::Instant::now();
                let report = pool
                    .install(|| {
                        train(&dataset, &out, &config, |p| {
                            if !json && (last.elapsed().as_secs() >= 30 || p.step == p.steps) {
                                last = std::time::Instant::now();
                                eprintln!(
                                    "{s} {}: step {}/{} loss {:.4}",
                                    p.stage.name(),
                                    p.step,
                                    p.steps,
                                    p.loss
                                );
                            }
                            true
                        })
                    })
                    .with_context(|| format!("training {s} into {}", out.display()))?;
                if !json {
                    eprintln!(
                        "{s}: trained in {:.0} s on {} tuples -> {}",
                        report.seconds,
                        report.train_tuples,
                        out.join(s.name()).display()
                    );
                }
                reports.push(report);
            }
            if json {
                print_json(&json!({ "runs": reports }))?;
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Eval {
            models,
            data,
            skill,
            scenes,
            seed,
            plots,
            write_ood,
            threads,
            json,
        } => {
            let config = vigil_skills::eval::EvalConfig {
                scenes,
                seed,
                max_sampled: 20 * scenes.max(1),
                ..Default::default()
            };
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads.unwrap_or(0))
                .build()
                .context("building the worker pool")?;
            let wanted = parse_skills(&skill)?;
            let all = skill == "all";
            let mut evals = Vec::new();
            for s in wanted {
                if all
                    && !SkillModel::skill_dir(&models, s)
                        .join("model.json")
                        .exists()
                {
                    continue;
                }
                let mut model = SkillModel::load(&models, s)
                    .with_context(|| format!("loading the {s} model from {}", models.display()))?;
                let dataset = data
                    .as_ref()
                    .map(|d| {
                        let dir = d.join(s.name());
                        SkillData::open(&dir, Some(s))
                            .with_context(|| format!("opening the {s} data in {}", dir.display()))
                    })
                    .transpose()?;
                let e = pool
                    .install(|| {
                        vigil_skills::eval::evaluate_skill(&model, dataset.as_ref(), &config)
                    })
                    .with_context(|| format!("evaluating {s}"))?;
                if let Some(dir) = &plots {
                    std::fs::create_dir_all(dir)
                        .with_context(|| format!("creating {}", dir.display()))?;
                    vigil_skills::eval::write_ood_histogram(&e, &dir.join(format!("ood-{s}.png")))?;
                }
                if write_ood && let Some(o) = &e.ood {
                    model.card.ood_threshold = Some(o.threshold_var as f32);
                    model.save(&models)?;
                }
                if !json {
                    let q = e.q.map_or_else(
                        || "-".to_owned(),
                        |q| format!("{:.3} / {:.3}", q.precision, q.recall),
                    );
                    eprintln!(
                        "{s}: actor {:.3} [{:.3}, {:.3}] on {} feasible scenes ({} sampled), mean Q there {:.3}; random {:.3}, heuristic {:.3}; Q precision / recall {q}; dynamics {} / {} over {}; OOD {}",
                        e.actor.rate,
                        e.actor.ci95_low,
                        e.actor.ci95_high,
                        e.actor.trials,
                        e.scenes_sampled,
                        e.actor_q_mean,
                        e.random.rate,
                        e.heuristic.rate,
                        e.dynamics_position_error_m
                            .map_or_else(|| "-".into(), |v| format!("{v:.4} m")),
                        e.dynamics_yaw_error_deg
                            .map_or_else(|| "-".into(), |v| format!("{v:.2} deg")),
                        e.dynamics_n,
                        e.ood.as_ref().map_or_else(
                            || "-".into(),
                            |o| format!(
                                "threshold {:.5} flags {:.3} of invalid ({} valid, {} invalid)",
                                o.threshold_var, o.invalid_flagged, o.valid, o.invalid
                            )
                        ),
                    );
                }
                evals.push(e);
            }
            if evals.is_empty() {
                bail!("no model found in {}", models.display());
            }
            if json {
                print_json(&json!({ "config": config, "skills": evals }))?;
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Generate {
            skill,
            out,
            scenes,
            actions_per_scene,
            scenes_per_chunk,
            uniform_share,
            local_share,
            actor_models,
            actor_share,
            seed,
            shard,
            resume,
            threads,
            json,
        } => {
            let skills = parse_skills(&skill)?;
            let shard = parse_shard(&shard)?;
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads.unwrap_or(0))
                .build()
                .context("building the worker pool")?;
            let mut reports = Vec::new();
            for s in skills {
                let mut config = GenerateConfig::for_skill(s);
                config.seed = seed;
                if let Some(v) = scenes {
                    config.scenes = v;
                }
                if let Some(v) = actions_per_scene {
                    config.actions_per_scene = v;
                }
                if let Some(v) = scenes_per_chunk {
                    config.scenes_per_chunk = v;
                }
                if let Some(v) = uniform_share {
                    config.uniform_share = v;
                }
                if let Some(v) = local_share {
                    config.local_share = v;
                }
                if let Some(models) = &actor_models {
                    config.actor = Some(vigil_skills::generate::ActorDraws::of(
                        models,
                        s,
                        actor_share,
                    )?);
                }
                let dir = out.join(s.name());
                let report = pool
                    .install(|| generate(&config, &dir, RunOptions { shard, resume }))
                    .with_context(|| format!("generating {s} into {}", dir.display()))?;
                if !json {
                    eprintln!(
                        "{s}: {} tuples in {:.1} s ({:.0} tuples/s), {} chunks written, {} skipped{}",
                        report.tuples,
                        report.seconds,
                        report.tuples_per_sec,
                        report.chunks_written,
                        report.chunks_skipped,
                        report.summary.as_ref().map_or_else(
                            || "; incomplete (other shards pending)".to_owned(),
                            |m| {
                                let shares: Vec<String> = m
                                    .counts
                                    .by_proposal
                                    .iter()
                                    .map(|(k, t)| format!("{k} {:.3} of {}", t.share(), t.tuples))
                                    .collect();
                                format!(
                                    "; complete: {} tuples, success share {:.3} ({})",
                                    m.counts.tuples,
                                    m.success_share,
                                    shares.join(", ")
                                )
                            }
                        )
                    );
                }
                reports.push(json!({"skill": s, "dir": dir, "report": report}));
            }
            if json {
                print_json(&json!({ "runs": reports }))?;
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Merge { out, inputs, json } => {
            let summary =
                merge(&out, &inputs).with_context(|| format!("merging into {}", out.display()))?;
            if json {
                print_json(&json!({ "out": out, "summary": summary }))?;
            } else {
                match summary {
                    Some(m) => eprintln!(
                        "{}: complete, {} tuples, data sha256 {}",
                        out.display(),
                        m.counts.tuples,
                        m.data_sha256
                    ),
                    None => eprintln!("{}: still incomplete", out.display()),
                }
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}
