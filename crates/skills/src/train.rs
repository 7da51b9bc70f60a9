//! Training one skill's models from its generated data, resumable exactly after a kill.
//!
//! Three stages, in order, each its own network and optimiser ([`TrainConfig`] holds the recipe):
//! 1. `q`: the [`Q_HEADS`]-head ensemble, binary cross-entropy on the logits against the simulator's
//!    reward, every head on the same minibatch (the heads differ by their initialisation);
//! 2. `actor`: the squashed Gaussian, trained with the max-entropy objective
//!    `E[alpha * log pi(a|s) - min_h Q_h(s, a)]` by the reparameterisation trick through the frozen
//!    Q-ensemble's input gradient (`Q = sigmoid(logit)`, so the objective's scale is a probability);
//! 3. `dynamics`: MSE on the successes' deltas of the dynamic features (each scaled by its standard
//!    deviation on the training successes), rows of absent objects masked out.
//!
//! Every stage draws minibatch `t` from `seeded(derive_seed(stage_seed, t))` and checkpoints its
//! weights, AdamW moments and step to `<out>/<skill>/train/<stage>.safetensors` every
//! [`TrainConfig::checkpoint_every`] steps (atomically), so a killed run resumes from the last
//! checkpoint and ends with the same bytes as one that never stopped. A stage's final weights go to
//! `<stage>.safetensors` beside it; `model.json` is written last, so only a finished skill has one.
//! Skills are independent: adding one never retrains another.

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use rand::Rng as _;
use rand_distr::{Distribution as _, StandardNormal};
use serde::{Deserialize, Serialize};
use vigil_core::rng::{derive_seed, seeded};
use vigil_envs::table::{POLICY_FEATURES, POLICY_MAX_OBJECTS, POLICY_STATE_DIM};
use vigil_nn::mlp::{Mlp, MlpCache, MlpConfig};
use vigil_nn::optim::{AdamW, AdamWConfig, CosineSchedule};
use vigil_nn::params::{read_safetensors, write_safetensors};

use crate::data::{SkillData, Tuples};
use crate::models::{
    ACTION_DIM, DYNAMIC_FEATURES, DYNAMICS_DIM, MODEL_FORMAT, ModelCard, Q_HEADS, SA_DIM, Shapes,
    SkillModel, dynamic_index, row_present, split_actor, squash_log_std,
};
use crate::{Result, Skill, SkillError};

/// One stage's optimisation recipe.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StageConfig {
    /// Optimiser steps.
    pub steps: u64,
    /// Minibatch rows.
    pub batch: usize,
    /// Peak learning rate (linear warm-up, then cosine to 0).
    pub lr: f64,
    /// Warm-up steps.
    pub warmup_steps: u64,
}

/// The recipe for one skill (serde; defaults [`TrainConfig::default`], the scaled recipe of
/// docs/skills.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Seed of the initialisations and minibatches (0).
    pub seed: u64,
    /// Hidden widths of every network (`[256, 256]`, the thesis's).
    pub hidden: Vec<usize>,
    /// Q-ensemble: 30,000 steps, batch 256, lr 3e-4, warm-up 500 (thesis: 3M steps, batch 128,
    /// lr 1e-4).
    pub q: StageConfig,
    /// Actor: 20,000 steps, batch 256, lr 3e-4, warm-up 500 (thesis: 250K).
    pub actor: StageConfig,
    /// Dynamics: 20,000 steps, batch 512, lr 5e-4, warm-up 500 (thesis: 750K, batch 512, lr 5e-4).
    pub dynamics: StageConfig,
    /// The actor's entropy weight `alpha` (0.01: against `Q` in `[0, 1]`, enough to keep the
    /// Gaussian from collapsing early without pulling its mean off the Q-maximum).
    pub alpha: f64,
    /// Use at most this many training tuples (the first ones, whole scenes first; for learning
    /// curves). `None`: all.
    pub max_train_tuples: Option<usize>,
    /// Steps between checkpoints (1,000).
    pub checkpoint_every: u64,
    /// Steps between held-out evaluations in the log (1,000).
    pub eval_every: u64,
    /// Held-out rows used by those evaluations (4,096).
    pub eval_rows: usize,
}

impl Default for TrainConfig {
    fn default() -> Self {
        let stage = |steps, batch, lr| StageConfig {
            steps,
            batch,
            lr,
            warmup_steps: 500,
        };
        Self {
            seed: 0,
            hidden: vec![256, 256],
            q: stage(30_000, 256, 3e-4),
            actor: stage(20_000, 256, 3e-4),
            dynamics: stage(20_000, 512, 5e-4),
            alpha: 0.01,
            max_train_tuples: None,
            checkpoint_every: 1000,
            eval_every: 1000,
            eval_rows: 4096,
        }
    }
}

impl TrainConfig {
    /// Checks the ranges.
    ///
    /// # Errors
    /// [`SkillError::InvalidConfig`] naming the field.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &'static str, value: String, reason: &str| {
            Err(SkillError::InvalidConfig {
                field,
                value,
                reason: reason.to_owned(),
            })
        };
        for (name, s) in [
            ("q", &self.q),
            ("actor", &self.actor),
            ("dynamics", &self.dynamics),
        ] {
            if s.steps == 0 || s.batch == 0 {
                return bad(
                    match name {
                        "q" => "q.steps / q.batch",
                        "actor" => "actor.steps / actor.batch",
                        _ => "dynamics.steps / dynamics.batch",
                    },
                    format!("{} / {}", s.steps, s.batch),
                    "both at least 1",
                );
            }
            if !(s.lr > 0.0 && s.lr.is_finite()) {
                return bad("lr", s.lr.to_string(), "a positive learning rate");
            }
        }
        if !(self.alpha >= 0.0 && self.alpha.is_finite()) {
            return bad("alpha", self.alpha.to_string(), "at least 0");
        }
        if self.checkpoint_every == 0 || self.eval_every == 0 {
            return bad(
                "checkpoint_every / eval_every",
                format!("{} / {}", self.checkpoint_every, self.eval_every),
                "both at least 1",
            );
        }
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return bad(
                "hidden",
                format!("{:?}", self.hidden),
                "at least one positive width",
            );
        }
        Ok(())
    }
}

/// A training stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// The Q-ensemble.
    Q,
    /// The actor.
    Actor,
    /// The dynamics.
    Dynamics,
}

impl Stage {
    /// The stage's name (its file names).
    pub fn name(self) -> &'static str {
        match self {
            Self::Q => "q",
            Self::Actor => "actor",
            Self::Dynamics => "dynamics",
        }
    }

    fn index(self) -> u64 {
        match self {
            Self::Q => 0,
            Self::Actor => 1,
            Self::Dynamics => 2,
        }
    }
}

/// What the progress callback sees after each step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    /// The stage.
    pub stage: Stage,
    /// Steps done in this stage.
    pub step: u64,
    /// The stage's steps in all.
    pub steps: u64,
    /// This step's minibatch loss.
    pub loss: f64,
}

/// The outcome of [`train`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainReport {
    /// The skill.
    pub skill: Skill,
    /// Per stage: the step it resumed from.
    pub resumed_from: Vec<(Stage, u64)>,
    /// Stopped by the callback before the end (nothing final written for the unfinished stage).
    pub stopped: bool,
    /// Wall-clock seconds of this call.
    pub seconds: f64,
    /// Training tuples used.
    pub train_tuples: u64,
}

/// Column views of the training data that the stages sample from.
struct Batches<'a> {
    data: &'a Tuples,
}

impl Batches<'_> {
    fn sa_row(&self, i: usize, out: &mut Vec<f32>) {
        out.extend_from_slice(self.data.state(i));
        out.extend_from_slice(self.data.action(i));
    }
}

/// The directory of a skill's training state.
pub fn train_dir(out: &Path, skill: Skill) -> PathBuf {
    SkillModel::skill_dir(out, skill).join("train")
}

/// Trains (or resumes) skill `data`'s models into `out/<skill>/`.
///
/// `on_step` runs after every step; returning `false` stops at once without a checkpoint, as a kill
/// would (the tests' way to prove resuming exact).
///
/// # Errors
/// [`SkillError::ConfigMismatch`] when `out` holds a run of another recipe or dataset, data and I/O
/// errors naming the file.
pub fn train(
    data: &SkillData,
    out: &Path,
    config: &TrainConfig,
    mut on_step: impl FnMut(&Progress) -> bool,
) -> Result<TrainReport> {
    config.validate()?;
    let started = Instant::now();
    let skill = data.config.config.skill;
    let tdir = train_dir(out, skill);
    std::fs::create_dir_all(&tdir).map_err(|e| SkillError::io(&tdir, e))?;
    let recipe = RecipeFile {
        data_sha256: data.summary.data_sha256.clone(),
        config: config.clone(),
    };
    check_or_write_recipe(&tdir.join("recipe.json"), &recipe)?;

    let train_rows = config
        .max_train_tuples
        .map_or(data.train.len(), |m| m.min(data.train.len()));
    let train_set = data.train.filter(|i| i < train_rows);
    if train_set.is_empty() {
        return Err(SkillError::Incomplete {
            path: out.to_path_buf(),
            reason: "the dataset has no training tuples".into(),
        });
    }
    let holdout = data.holdout.filter(|i| i < config.eval_rows);
    let shapes = Shapes::new(&config.hidden);
    let mut report = TrainReport {
        skill,
        resumed_from: Vec::new(),
        stopped: false,
        seconds: 0.0,
        train_tuples: train_rows as u64,
    };
    let stage_seed =
        |s: Stage| derive_seed(derive_seed(config.seed, 2000 + skill.index()), s.index());

    // 1. Q.
    let q = {
        let b = Batches { data: &train_set };
        let eval = &holdout;
        run_stage(
            &StageSpec {
                stage: Stage::Q,
                dir: &tdir,
                net: &shapes.q,
                recipe: &config.q,
                seed: stage_seed(Stage::Q),
                rows: train_set.len(),
                checkpoint_every: config.checkpoint_every,
                eval_every: config.eval_every,
            },
            &mut report,
            &mut on_step,
            |net, idx, grads, _rng| q_step(net, &b, idx, grads),
            |net| q_eval(net, eval),
        )?
    };
    let Some(q) = q else {
        return Ok(finish(report, started));
    };

    // 2. Actor (against the finished Q).
    let actor = {
        let alpha = config.alpha as f32;
        let q = &q;
        let mut qcache = MlpCache::new();
        let eval = &holdout;
        run_stage(
            &StageSpec {
                stage: Stage::Actor,
                dir: &tdir,
                net: &shapes.actor,
                recipe: &config.actor,
                seed: stage_seed(Stage::Actor),
                rows: train_set.len(),
                checkpoint_every: config.checkpoint_every,
                eval_every: config.eval_every,
            },
            &mut report,
            &mut on_step,
            |net, idx, grads, rng| {
                actor_step(net, q, &mut qcache, &train_set, idx, grads, rng, alpha)
            },
            |net| actor_eval(net, q, eval),
        )?
    };
    let Some(actor) = actor else {
        return Ok(finish(report, started));
    };

    // 3. Dynamics on the successes.
    let successes = train_set.filter(|i| train_set.reward[i] > 0.5);
    let held_successes = holdout.filter(|i| holdout.reward[i] > 0.5);
    if successes.is_empty() {
        return Err(SkillError::Incomplete {
            path: out.to_path_buf(),
            reason: "the training data has no successes to fit the dynamics on".into(),
        });
    }
    let scale = delta_scale(&successes);
    let dynamics = {
        let scale = &scale;
        let s = &successes;
        let e = &held_successes;
        run_stage(
            &StageSpec {
                stage: Stage::Dynamics,
                dir: &tdir,
                net: &shapes.dynamics,
                recipe: &config.dynamics,
                seed: stage_seed(Stage::Dynamics),
                rows: successes.len(),
                checkpoint_every: config.checkpoint_every,
                eval_every: config.eval_every,
            },
            &mut report,
            &mut on_step,
            |net, idx, grads, _rng| dynamics_step(net, s, scale, idx, grads),
            |net| dynamics_eval(net, e, scale),
        )?
    };
    let Some(dynamics) = dynamics else {
        return Ok(finish(report, started));
    };

    let model = SkillModel {
        card: ModelCard {
            format: MODEL_FORMAT.to_owned(),
            skill,
            shapes,
            dynamics_scale: scale,
            alpha: config.alpha,
            ood_threshold: None,
            recipe: serde_json::to_value(config).expect("plain data"),
            data_sha256: data.summary.data_sha256.clone(),
            train_tuples: train_rows as u64,
        },
        q,
        actor,
        dynamics,
    };
    model.save(out)?;
    Ok(finish(report, started))
}

fn finish(mut report: TrainReport, started: Instant) -> TrainReport {
    report.seconds = started.elapsed().as_secs_f64();
    report
}

/// `train/recipe.json`: the recipe and the data a run belongs to.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RecipeFile {
    data_sha256: String,
    config: TrainConfig,
}

fn check_or_write_recipe(path: &Path, recipe: &RecipeFile) -> Result<()> {
    if path.exists() {
        let text = std::fs::read_to_string(path).map_err(|e| SkillError::io(path, e))?;
        let old: RecipeFile = serde_json::from_str(&text)
            .map_err(|e| SkillError::bad_file(path, "recipe.json", e.to_string()))?;
        if old != *recipe {
            let a = serde_json::to_value(&old).expect("plain data");
            let b = serde_json::to_value(recipe).expect("plain data");
            let (field, existing, requested) = crate::generate::first_difference(&a, &b, "")
                .unwrap_or(("recipe".into(), "?".into(), "?".into()));
            return Err(SkillError::ConfigMismatch {
                path: path.to_path_buf(),
                field,
                existing,
                requested,
            });
        }
        return Ok(());
    }
    let text = serde_json::to_string_pretty(recipe).expect("plain data") + "\n";
    vigil_core::fs::write_atomic(path, text.as_bytes()).map_err(|e| SkillError::io(path, e))
}

struct StageSpec<'a> {
    stage: Stage,
    dir: &'a Path,
    net: &'a MlpConfig,
    recipe: &'a StageConfig,
    seed: u64,
    /// Rows the minibatches are drawn from.
    rows: usize,
    checkpoint_every: u64,
    eval_every: u64,
}

/// Runs one stage to its end (or until `on_step` says stop: `None`). `step_fn` fills the gradients
/// of one minibatch (indices given) and returns its loss; `eval_fn` returns held-out figures for the
/// log.
fn run_stage(
    spec: &StageSpec<'_>,
    report: &mut TrainReport,
    on_step: &mut impl FnMut(&Progress) -> bool,
    mut step_fn: impl FnMut(&Mlp, &[usize], &mut [Vec<f32>], &mut vigil_core::rng::Pcg64) -> Result<f64>,
    eval_fn: impl Fn(&Mlp) -> Result<Vec<(&'static str, f64)>>,
) -> Result<Option<Mlp>> {
    let name = spec.stage.name();
    let final_path = spec.dir.join(format!("{name}.safetensors"));
    if final_path.exists() {
        report.resumed_from.push((spec.stage, spec.recipe.steps));
        return Ok(Some(Mlp::load(spec.net.clone(), &final_path)?));
    }
    let state_path = spec.dir.join(format!("{name}-state.safetensors"));
    let log_path = spec.dir.join(format!("{name}-log.csv"));
    let opt_config = AdamWConfig {
        lr: spec.recipe.lr,
        beta1: 0.9,
        beta2: 0.999,
        eps: 1e-8,
        weight_decay: 0.0,
    };
    let (mut net, mut opt) = if state_path.exists() {
        load_state(&state_path, spec.net, &opt_config)?
    } else {
        let net = Mlp::new(spec.net.clone(), spec.seed)?;
        let opt = AdamW::new(opt_config, net.params());
        let header = "step,loss,lr,eval\n";
        vigil_core::fs::write_atomic(&log_path, header.as_bytes())
            .map_err(|e| SkillError::io(&log_path, e))?;
        (net, opt)
    };
    let start = opt.step;
    report.resumed_from.push((spec.stage, start));
    let schedule = CosineSchedule {
        peak_lr: spec.recipe.lr,
        warmup_steps: spec.recipe.warmup_steps,
        total_steps: spec.recipe.steps,
    };
    let mut grads = net.params().zeros_like();
    let mut log = String::new();
    for step in start..spec.recipe.steps {
        let mut rng = seeded(derive_seed(spec.seed, step));
        let n = spec.rows;
        let idx: Vec<usize> = (0..spec.recipe.batch)
            .map(|_| rng.random_range(0..n))
            .collect();
        for g in &mut grads {
            g.fill(0.0);
        }
        let loss = step_fn(&net, &idx, &mut grads, &mut rng)?;
        let lr = schedule.lr(step);
        opt.update(net.params_mut(), &grads, lr);
        let done = step + 1;
        let mut line = format!("{done},{loss:.6},{lr:.3e},");
        if done % spec.eval_every == 0 || done == spec.recipe.steps {
            let figures = eval_fn(&net)?;
            let text: Vec<String> = figures.iter().map(|(k, v)| format!("{k}={v:.5}")).collect();
            line.push_str(&text.join(" "));
        }
        let _ = writeln!(log, "{line}");
        if !on_step(&Progress {
            stage: spec.stage,
            step: done,
            steps: spec.recipe.steps,
            loss,
        }) {
            report.stopped = true;
            return Ok(None);
        }
        if done % spec.checkpoint_every == 0 || done == spec.recipe.steps {
            append(&log_path, &log)?;
            log.clear();
            save_state(&state_path, &net, &opt)?;
        }
    }
    net.save(&final_path)?;
    Ok(Some(net))
}

fn append(path: &Path, text: &str) -> Result<()> {
    let mut f = std::fs::OpenOptions::new()
        .append(true)
        .create(true)
        .open(path)
        .map_err(|e| SkillError::io(path, e))?;
    f.write_all(text.as_bytes())
        .map_err(|e| SkillError::io(path, e))
}

fn save_state(path: &Path, net: &Mlp, opt: &AdamW) -> Result<()> {
    let mut tensors = net.params().torch_tensors("param.");
    let mut as_set = net.params().clone();
    for (prefix, values) in [("adam_m.", &opt.m), ("adam_v.", &opt.v)] {
        as_set.set_flat(values)?;
        tensors.extend(as_set.torch_tensors(prefix));
    }
    let meta = std::collections::HashMap::from([("adam_step".to_owned(), opt.step.to_string())]);
    write_safetensors(path, &tensors, Some(meta))?;
    Ok(())
}

fn load_state(path: &Path, config: &MlpConfig, opt_config: &AdamWConfig) -> Result<(Mlp, AdamW)> {
    let (tensors, meta) = read_safetensors(path)?;
    let mut net = Mlp::new(config.clone(), 0)?;
    let template = net.params().clone();
    let load = |prefix: &str| -> Result<vigil_nn::params::ParamSet> {
        let mut p = template.clone();
        p.load_from(&tensors, prefix, path)?;
        Ok(p)
    };
    *net.params_mut() = load("param.")?;
    let mut opt = AdamW::new(opt_config.clone(), net.params());
    opt.m = load("adam_m.")?.flat();
    opt.v = load("adam_v.")?.flat();
    opt.step = meta
        .get("adam_step")
        .and_then(|s| s.parse().ok())
        .ok_or_else(|| SkillError::bad_file(path, "adam_step", "missing or not a number"))?;
    Ok((net, opt))
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// BCE-with-logits loss and gradient of the Q-ensemble on one minibatch.
fn q_step(net: &Mlp, b: &Batches<'_>, idx: &[usize], grads: &mut [Vec<f32>]) -> Result<f64> {
    let n = idx.len();
    let mut x = Vec::with_capacity(n * SA_DIM);
    for &i in idx {
        b.sa_row(i, &mut x);
    }
    let mut cache = MlpCache::new();
    let logits = net.forward_cached(&x, n, &mut cache)?; // [H, B, 1]
    let mut grad = vec![0f32; logits.len()];
    let mut loss = 0f64;
    for h in 0..Q_HEADS {
        for (r, &i) in idx.iter().enumerate() {
            let z = logits[h * n + r];
            let y = b.data.reward[i];
            // log(1 + e^-|z|) + max(z, 0) - z y
            loss += f64::from((-z.abs()).exp().ln_1p() + z.max(0.0) - z * y);
            grad[h * n + r] = (sigmoid(z) - y) / n as f32;
        }
    }
    net.backward(&cache, &grad, grads, None)?;
    Ok(loss / (n * Q_HEADS) as f64)
}

/// Held-out precision / recall / accuracy of the ensemble mean (threshold 0.5).
fn q_eval(net: &Mlp, eval: &Tuples) -> Result<Vec<(&'static str, f64)>> {
    let n = eval.len();
    if n == 0 {
        return Ok(Vec::new());
    }
    let x = SkillModel::concat(&eval.state, &eval.action);
    let logits = net.forward(&x, n)?;
    let mut c = Confusion::default();
    for r in 0..n {
        let q = (0..Q_HEADS)
            .map(|h| sigmoid(logits[h * n + r]))
            .sum::<f32>()
            / Q_HEADS as f32;
        c.add(q > 0.5, eval.reward[r] > 0.5);
    }
    Ok(vec![
        ("precision", c.precision()),
        ("recall", c.recall()),
        ("accuracy", c.accuracy()),
    ])
}

/// Binary confusion counts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Confusion {
    /// Predicted success, was success.
    pub tp: u64,
    /// Predicted success, was failure.
    pub fp: u64,
    /// Predicted failure, was success.
    pub fn_: u64,
    /// Predicted failure, was failure.
    pub tn: u64,
}

impl Confusion {
    /// Counts one prediction.
    pub fn add(&mut self, predicted: bool, actual: bool) {
        match (predicted, actual) {
            (true, true) => self.tp += 1,
            (true, false) => self.fp += 1,
            (false, true) => self.fn_ += 1,
            (false, false) => self.tn += 1,
        }
    }

    /// `tp / (tp + fp)` (1 when nothing was predicted positive).
    pub fn precision(&self) -> f64 {
        if self.tp + self.fp == 0 {
            1.0
        } else {
            self.tp as f64 / (self.tp + self.fp) as f64
        }
    }

    /// `tp / (tp + fn)` (1 when there were no positives).
    pub fn recall(&self) -> f64 {
        if self.tp + self.fn_ == 0 {
            1.0
        } else {
            self.tp as f64 / (self.tp + self.fn_) as f64
        }
    }

    /// Share of correct predictions.
    pub fn accuracy(&self) -> f64 {
        let all = self.tp + self.fp + self.fn_ + self.tn;
        (self.tp + self.tn) as f64 / all.max(1) as f64
    }
}

/// Numerical floor of `1 - tanh(u)^2` in the squashing correction.
const SQUASH_EPS: f32 = 1e-6;

/// One max-entropy actor step against the frozen Q-ensemble.
#[allow(clippy::too_many_arguments)]
fn actor_step(
    net: &Mlp,
    q: &Mlp,
    qcache: &mut MlpCache,
    data: &Tuples,
    idx: &[usize],
    grads: &mut [Vec<f32>],
    rng: &mut vigil_core::rng::Pcg64,
    alpha: f32,
) -> Result<f64> {
    let n = idx.len();
    let mut s = Vec::with_capacity(n * POLICY_STATE_DIM);
    for &i in idx {
        s.extend_from_slice(data.state(i));
    }
    let mut cache = MlpCache::new();
    let out = net.forward_cached(&s, n, &mut cache)?; // [B, 8]
    let (mean, log_std) = split_actor(&out, n);
    let eps: Vec<f32> = (0..n * ACTION_DIM)
        .map(|_| StandardNormal.sample(&mut *rng))
        .collect();
    let std: Vec<f32> = log_std.iter().map(|l| l.exp()).collect();
    let a: Vec<f32> = (0..n * ACTION_DIM)
        .map(|k| (mean[k] + std[k] * eps[k]).tanh())
        .collect();
    let x = SkillModel::concat(&s, &a);
    let logits = q.forward_cached(&x, n, qcache)?; // [H, B, 1]
    let mut gq = vec![0f32; logits.len()];
    let mut loss = 0f64;
    for r in 0..n {
        let (h_min, z) = (0..Q_HEADS)
            .map(|h| (h, logits[h * n + r]))
            .fold((0, f32::INFINITY), |m, v| if v.1 < m.1 { v } else { m });
        let qv = sigmoid(z);
        // d(-Q_min)/dz, averaged over the batch.
        gq[h_min * n + r] = -qv * (1.0 - qv) / n as f32;
        let mut logp = 0f32;
        for j in 0..ACTION_DIM {
            let k = r * ACTION_DIM + j;
            logp += -log_std[k]
                - 0.5 * eps[k] * eps[k]
                - 0.5 * (2.0 * std::f32::consts::PI).ln()
                - (1.0 - a[k] * a[k] + SQUASH_EPS).ln();
        }
        loss += f64::from(alpha * logp - qv);
    }
    let mut gx = vec![0f32; n * SA_DIM];
    q.input_gradient(qcache, &gq, &mut gx)?;
    let mut gout = vec![0f32; n * 2 * ACTION_DIM];
    let half_range = 0.5 * (crate::models::LOG_STD_MAX - crate::models::LOG_STD_MIN);
    let inv_n = 1.0 / n as f32;
    for r in 0..n {
        for j in 0..ACTION_DIM {
            let k = r * ACTION_DIM + j;
            let da = gx[r * SA_DIM + POLICY_STATE_DIM + j];
            let one_m = 1.0 - a[k] * a[k];
            let du = da * one_m + alpha * inv_n * 2.0 * a[k] * one_m / (one_m + SQUASH_EPS);
            let dlog_std = du * std[k] * eps[k] - alpha * inv_n;
            let raw = out[r * 2 * ACTION_DIM + ACTION_DIM + j];
            let t = raw.tanh();
            gout[r * 2 * ACTION_DIM + j] = du;
            gout[r * 2 * ACTION_DIM + ACTION_DIM + j] = dlog_std * half_range * (1.0 - t * t);
        }
    }
    debug_assert!(
        log_std
            .iter()
            .all(|l| *l >= squash_log_std(f32::NEG_INFINITY))
    );
    net.backward(&cache, &gout, grads, None)?;
    Ok(loss / n as f64)
}

/// Mean `min_h Q` of the deterministic actions on held-out states, and the share above 0.5.
fn actor_eval(net: &Mlp, q: &Mlp, eval: &Tuples) -> Result<Vec<(&'static str, f64)>> {
    let n = eval.len();
    if n == 0 {
        return Ok(Vec::new());
    }
    let out = net.forward(&eval.state, n)?;
    let (mean, log_std) = split_actor(&out, n);
    let a: Vec<f32> = mean.iter().map(|m| m.tanh()).collect();
    let logits = q.forward(&SkillModel::concat(&eval.state, &a), n)?;
    let (mut sum, mut above) = (0f64, 0u64);
    for r in 0..n {
        let qmin = (0..Q_HEADS)
            .map(|h| sigmoid(logits[h * n + r]))
            .fold(f32::INFINITY, f32::min);
        sum += f64::from(qmin);
        above += u64::from(qmin > 0.5);
    }
    let mean_log_std = log_std.iter().map(|v| f64::from(*v)).sum::<f64>() / log_std.len() as f64;
    Ok(vec![
        ("q_min", sum / n as f64),
        ("q_min_above_half", above as f64 / n as f64),
        ("log_std", mean_log_std),
    ])
}

/// Standard deviation of each dynamic feature's delta over the present rows of `successes`,
/// floored at 1e-3 (about a millimetre), `[48]`.
pub fn delta_scale(successes: &Tuples) -> Vec<f32> {
    let mut sum = vec![0f64; DYNAMICS_DIM];
    let mut sq = vec![0f64; DYNAMICS_DIM];
    let mut count = vec![0u64; DYNAMICS_DIM];
    for i in 0..successes.len() {
        let (s, n) = (successes.state(i), successes.next_state(i));
        for r in 0..POLICY_MAX_OBJECTS {
            if !row_present(s, r) {
                continue;
            }
            for j in 0..DYNAMIC_FEATURES {
                let k = r * DYNAMIC_FEATURES + j;
                let d = f64::from(n[dynamic_index(r, j)] - s[dynamic_index(r, j)]);
                sum[k] += d;
                sq[k] += d * d;
                count[k] += 1;
            }
        }
    }
    (0..DYNAMICS_DIM)
        .map(|k| {
            let c = count[k].max(1) as f64;
            let mean = sum[k] / c;
            ((sq[k] / c - mean * mean).max(0.0).sqrt() as f32).max(1e-3)
        })
        .collect()
}

/// The scaled delta targets of row `i` and the mask of present rows, `[48]` each.
fn delta_target(data: &Tuples, i: usize, scale: &[f32], target: &mut [f32], mask: &mut [f32]) {
    let (s, n) = (data.state(i), data.next_state(i));
    for r in 0..POLICY_MAX_OBJECTS {
        let present = row_present(s, r);
        for j in 0..DYNAMIC_FEATURES {
            let k = r * DYNAMIC_FEATURES + j;
            let idx = r * POLICY_FEATURES + j;
            target[k] = if present {
                (n[idx] - s[idx]) / scale[k]
            } else {
                0.0
            };
            mask[k] = if present { 1.0 } else { 0.0 };
        }
    }
}

fn dynamics_step(
    net: &Mlp,
    data: &Tuples,
    scale: &[f32],
    idx: &[usize],
    grads: &mut [Vec<f32>],
) -> Result<f64> {
    let n = idx.len();
    let mut x = Vec::with_capacity(n * SA_DIM);
    let mut target = vec![0f32; n * DYNAMICS_DIM];
    let mut mask = vec![0f32; n * DYNAMICS_DIM];
    for (r, &i) in idx.iter().enumerate() {
        x.extend_from_slice(data.state(i));
        x.extend_from_slice(data.action(i));
        delta_target(
            data,
            i,
            scale,
            &mut target[r * DYNAMICS_DIM..(r + 1) * DYNAMICS_DIM],
            &mut mask[r * DYNAMICS_DIM..(r + 1) * DYNAMICS_DIM],
        );
    }
    let mut cache = MlpCache::new();
    let pred = net.forward_cached(&x, n, &mut cache)?;
    let count = mask.iter().sum::<f32>().max(1.0);
    let mut grad = vec![0f32; pred.len()];
    let mut loss = 0f64;
    for k in 0..pred.len() {
        let d = (pred[k] - target[k]) * mask[k];
        loss += f64::from(d * d);
        grad[k] = 2.0 * d / count;
    }
    net.backward(&cache, &grad, grads, None)?;
    Ok(loss / f64::from(count))
}

/// Held-out scaled MSE of the dynamics.
fn dynamics_eval(net: &Mlp, eval: &Tuples, scale: &[f32]) -> Result<Vec<(&'static str, f64)>> {
    let n = eval.len();
    if n == 0 {
        return Ok(Vec::new());
    }
    let x = SkillModel::concat(&eval.state, &eval.action);
    let pred = net.forward(&x, n)?;
    let (mut target, mut mask) = (vec![0f32; DYNAMICS_DIM], vec![0f32; DYNAMICS_DIM]);
    let (mut sum, mut count) = (0f64, 0f64);
    for r in 0..n {
        delta_target(eval, r, scale, &mut target, &mut mask);
        for k in 0..DYNAMICS_DIM {
            let d = (pred[r * DYNAMICS_DIM + k] - target[k]) * mask[k];
            sum += f64::from(d * d);
            count += f64::from(mask[k]);
        }
    }
    Ok(vec![("mse", sum / count.max(1.0))])
}
