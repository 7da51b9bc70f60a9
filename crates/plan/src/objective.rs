//! STAP's objective: the probability that a whole plan succeeds, predicted by the skills' models.
//!
//! For a candidate `(a_1 .. a_T)` from the true initial state `s_1`: step `t` reads its policy state
//! from the predicted world vector ([`crate::layout`]), scores `(s_t, a_t)` with the skill's Q-ensemble
//! and, unless it is the last step, predicts `s_{t+1}` with the skill's dynamics. The plan's score is
//! the product of the step scores ([`StepScore`]: by default the min over the [`Q_HEADS`] heads, each
//! head `sigmoid(logit)` in `[0, 1]`).
//!
//! # Exact pruning
//! Every step score lies in `[0, 1]`, so a candidate's partial product can only shrink as steps are
//! added, and within a step the min over the heads seen so far bounds the min over all of them. A
//! search that keeps the `k` best candidates ([`Problem::evaluate`] with `keep = Some(k)`) therefore
//! stops evaluating a candidate as soon as this bound falls *strictly* below the current `k`-th best
//! full score: its final score is at most the bound, so it cannot be among the `k` best. Candidates are
//! taken in chunks: the first chunk is evaluated in full, which sets the threshold; later chunks are
//! pruned against it, and it rises after each chunk. The `k` best candidates, their scores and their
//! per-step values are exactly those of the unpruned search: a row's network outputs do not depend on
//! the other rows of its batch or on evaluating one head at a time (tested in `vigil-nn` and here).
//! With the LCB score a head's partial bound is the mean with the unseen heads at 1.

use rand::Rng;
use serde::{Deserialize, Serialize};
use vigil_envs::table::{POLICY_STATE_DIM, Primitive, TableConfig, TableState};
use vigil_nn::mlp::{SharedPrefix, TILE_ROWS};
use vigil_skills::Skill;
use vigil_skills::models::{ACTION_DIM, DYNAMICS_DIM, Q_HEADS, SA_DIM, SkillModel, apply_delta};

use crate::layout::WorldLayout;
use crate::library::SkillLibrary;
use crate::{PlanError, Result};

/// How a step's `Q` over the heads becomes its score in `[0, 1]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum UqMode {
    /// The min over the heads (the thesis's critic).
    #[default]
    None,
    /// The min over the heads, 0 where the heads' variance exceeds the skill's OOD threshold.
    Threshold,
    /// The lower confidence bound `mean - k * std` over the heads, clipped to `[0, 1]`.
    Lcb,
}

impl UqMode {
    /// Parses `none`, `threshold` or `lcb`.
    ///
    /// # Errors
    /// [`PlanError::InvalidConfig`] naming the value.
    pub fn parse(text: &str) -> Result<Self> {
        match text.trim() {
            "none" => Ok(Self::None),
            "threshold" => Ok(Self::Threshold),
            "lcb" => Ok(Self::Lcb),
            other => Err(PlanError::InvalidConfig {
                field: "uq",
                value: other.to_owned(),
                reason: "expected none, threshold or lcb".into(),
            }),
        }
    }
}

/// The step score (serde; documented defaults).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StepScore {
    /// The uncertainty mode (`none`).
    pub uq: UqMode,
    /// `k` of the LCB (1.0).
    pub lcb_k: f32,
    /// Steps scoring at most this count as 0 (0.0; the thesis's shooting with thresholds uses 0.2).
    pub min_step_q: f32,
}

impl Default for StepScore {
    fn default() -> Self {
        Self {
            uq: UqMode::None,
            lcb_k: 1.0,
            min_step_q: 0.0,
        }
    }
}

impl StepScore {
    fn score(&self, min: f32, mean: f32, var: f32, ood_threshold: f32) -> (f32, bool) {
        let ood = var > ood_threshold;
        let s = match self.uq {
            UqMode::None => min,
            UqMode::Threshold => {
                if ood {
                    0.0
                } else {
                    min
                }
            }
            UqMode::Lcb => self.lcb_k.mul_add(-var.sqrt(), mean),
        }
        .clamp(0.0, 1.0);
        (if s <= self.min_step_q { 0.0 } else { s }, ood)
    }

    /// An upper bound of the step score after `seen` heads with running min `min` and sum `sum`.
    fn head_bound(&self, min: f32, sum: f32, seen: usize) -> f32 {
        match self.uq {
            UqMode::None | UqMode::Threshold => min,
            UqMode::Lcb => ((sum + (Q_HEADS - seen) as f32) / Q_HEADS as f32).min(1.0),
        }
    }
}

/// One planning problem: the skeleton, its models, the true initial state.
#[derive(Debug)]
pub struct Problem<'a> {
    library: &'a SkillLibrary,
    skeleton: Vec<Primitive>,
    skills: Vec<Skill>,
    layout: WorldLayout,
    world0: Vec<f32>,
    score: StepScore,
    ood_thresholds: Vec<f32>,
    state: TableState,
    table: TableConfig,
    warm_start: Option<Vec<[f32; ACTION_DIM]>>,
    /// Step 0's policy state is the same for every candidate: its share of the first layers of
    /// step 0's models, computed once.
    step0: Step0,
}

/// Step 0's policy state's share of the first layer of step 0's Q ensemble and dynamics model
/// (`Mlp::shared_prefix`); step 0's rows then carry only the action.
#[derive(Debug)]
struct Step0 {
    q: SharedPrefix,
    dynamics: SharedPrefix,
}

/// The result of evaluating a batch of candidates.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    /// Per candidate: its score, or `None` when pruning proved it is not among the `k` best.
    pub scores: Vec<Option<f32>>,
    /// `[N, T]` step scores (NaN for pruned candidates).
    pub step_scores: Vec<f32>,
    /// `[N, T]` whether the step's ensemble variance exceeds the skill's OOD threshold.
    pub ood: Vec<bool>,
    /// `[N, T]` the step's mean `Q` over the heads (NaN for pruned candidates).
    pub step_mean_q: Vec<f32>,
    /// Rows evaluated by one Q head, summed over heads and steps (unpruned: `N * T * 8`).
    pub q_head_rows: usize,
    /// Rows through a dynamics model (unpruned: `N * (T - 1)`).
    pub dynamics_rows: usize,
}

impl Evaluation {
    /// The `k` best fully evaluated candidates, best first (ties: lower index first).
    pub fn top(&self, k: usize) -> Vec<usize> {
        let mut idx: Vec<usize> = (0..self.scores.len())
            .filter(|&i| self.scores[i].is_some())
            .collect();
        idx.sort_by(|&a, &b| {
            let (sa, sb) = (self.scores[a].unwrap_or(0.0), self.scores[b].unwrap_or(0.0));
            sb.total_cmp(&sa).then(a.cmp(&b))
        });
        idx.truncate(k);
        idx
    }
}

/// Candidates in the first chunk of a pruned evaluation (evaluated in full, they set the threshold).
const WARM_CHUNK: usize = 512;
/// Candidates per later chunk of a pruned evaluation.
const CHUNK: usize = 2048;

/// The `k` best scores seen so far.
struct TopK {
    k: usize,
    best: Vec<f32>,
}

impl TopK {
    fn new(k: usize) -> Self {
        Self {
            k,
            best: Vec::with_capacity(k + 1),
        }
    }

    /// The `k`-th best score, or 0 while fewer than `k` are known (nothing can be pruned yet).
    fn threshold(&self) -> f32 {
        if self.best.len() >= self.k {
            self.best[self.k - 1]
        } else {
            0.0
        }
    }

    fn extend(&mut self, scores: impl Iterator<Item = f32>) {
        self.best.extend(scores);
        self.best.sort_by(|a, b| b.total_cmp(a));
        self.best.truncate(self.k);
    }
}

type Selected = (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>);

/// The rows `rows` of the inputs `x` `[m, width]`, states `s` `[m, 96]`, world vectors `[m, d]` and
/// partial products `[m]`.
fn select_rows(
    rows: &[usize],
    (x, width): (&[f32], usize),
    s: &[f32],
    world: &[f32],
    partial: &[f32],
    d: usize,
) -> Selected {
    let k = rows.len();
    let mut xs = Vec::with_capacity(k * width);
    let mut ss = Vec::with_capacity(k * POLICY_STATE_DIM);
    let mut w2 = Vec::with_capacity(k * d);
    let mut p2 = Vec::with_capacity(k);
    for &r in rows {
        xs.extend_from_slice(&x[r * width..(r + 1) * width]);
        ss.extend_from_slice(&s[r * POLICY_STATE_DIM..(r + 1) * POLICY_STATE_DIM]);
        w2.extend_from_slice(&world[r * d..(r + 1) * d]);
        p2.push(partial[r]);
    }
    (xs, ss, w2, p2)
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

impl<'a> Problem<'a> {
    /// A problem: plan `skeleton` from `state` with `library`'s models, scoring steps by `score`.
    ///
    /// # Errors
    /// [`PlanError::Skeleton`] for an empty skeleton, an argument absent from the scene or a skill the
    /// library lacks; [`PlanError::InvalidConfig`] for the threshold mode on a model without a
    /// calibrated OOD threshold.
    pub fn new(
        library: &'a SkillLibrary,
        state: &TableState,
        skeleton: &[Primitive],
        score: StepScore,
        table: &TableConfig,
    ) -> Result<Self> {
        if skeleton.is_empty() {
            return Err(PlanError::Skeleton {
                step: 0,
                call: String::new(),
                reason: "the skeleton is empty".into(),
            });
        }
        let layout = WorldLayout::new(state, skeleton)?;
        let world0 = layout.encode(state);
        let mut skills = Vec::with_capacity(skeleton.len());
        let mut ood_thresholds = Vec::with_capacity(skeleton.len());
        let mut step0 = None;
        for (t, call) in skeleton.iter().enumerate() {
            let skill = Skill::parse(call.name())?;
            let model = library.get(skill).ok_or_else(|| PlanError::Skeleton {
                step: t,
                call: call.to_string(),
                reason: format!(
                    "the skill library at {} has no `{skill}` model (it has {})",
                    library.dir().display(),
                    library.skill_names()
                ),
            })?;
            let thr = match (score.uq, model.card.ood_threshold) {
                (_, Some(v)) => v,
                (UqMode::Threshold, None) => {
                    return Err(PlanError::InvalidConfig {
                        field: "uq",
                        value: "threshold".into(),
                        reason: format!("the `{skill}` model has no calibrated ood_threshold"),
                    });
                }
                (_, None) => f32::INFINITY,
            };
            if t == 0 {
                let mut s0 = vec![0.0; POLICY_STATE_DIM];
                layout.gather(0, &world0, 1, &mut s0);
                step0 = Some(Step0 {
                    q: model.q.shared_prefix(&s0)?,
                    dynamics: model.dynamics.shared_prefix(&s0)?,
                });
            }
            skills.push(skill);
            ood_thresholds.push(thr);
        }
        // The skeleton is not empty (checked above), so step 0 was seen.
        let Some(step0) = step0 else {
            unreachable!("a non-empty skeleton has a step 0")
        };
        Ok(Self {
            library,
            skeleton: skeleton.to_vec(),
            skills,
            world0,
            step0,
            layout,
            score,
            ood_thresholds,
            state: state.clone(),
            table: *table,
            warm_start: None,
        })
    }

    /// The same problem with a warm start (a previous plan's actions for these steps): CEM starts its
    /// mean there, shooting evaluates it as one candidate.
    #[must_use]
    pub fn with_warm_start(mut self, actions: Vec<[f32; ACTION_DIM]>) -> Self {
        if actions.len() == self.skeleton.len() {
            self.warm_start = Some(actions);
        }
        self
    }

    /// The warm start, if any.
    pub fn warm_start(&self) -> Option<&[[f32; ACTION_DIM]]> {
        self.warm_start.as_deref()
    }

    /// The world layout.
    pub fn layout(&self) -> &WorldLayout {
        &self.layout
    }

    /// The true initial state's world vector.
    pub fn world0(&self) -> &[f32] {
        &self.world0
    }

    /// The skill of each step.
    pub fn skills(&self) -> &[Skill] {
        &self.skills
    }

    /// The library.
    pub fn library(&self) -> &SkillLibrary {
        self.library
    }

    /// Plan steps `T`.
    pub fn steps(&self) -> usize {
        self.skeleton.len()
    }

    /// The skeleton.
    pub fn skeleton(&self) -> &[Primitive] {
        &self.skeleton
    }

    /// The true initial state (only the oracle may simulate from it).
    pub fn state(&self) -> &TableState {
        &self.state
    }

    /// The simulator's config (for the oracle).
    pub fn table(&self) -> &TableConfig {
        &self.table
    }

    /// The step score.
    pub fn step_score(&self) -> StepScore {
        self.score
    }

    fn model(&self, t: usize) -> &SkillModel {
        self.library
            .get(self.skills[t])
            .expect("checked in Problem::new")
    }

    /// Rolls `n` candidates forward with the actors: the deterministic action `tanh(mean)` when
    /// `stochastic` is false, else `tanh(mean + std * eps)`. Returns `[n, T, 4]` actions.
    ///
    /// # Errors
    /// [`PlanError::Skill`] from the networks (never for a well-formed problem).
    pub fn policy_rollout(
        &self,
        n: usize,
        stochastic: bool,
        rng: &mut impl Rng,
    ) -> Result<Vec<f32>> {
        let (t_steps, d) = (self.steps(), self.layout.dim());
        let mut world: Vec<f32> = self.world0.repeat(n);
        let mut actions = vec![0f32; n * t_steps * ACTION_DIM];
        let mut s = vec![0f32; n * POLICY_STATE_DIM];
        for t in 0..t_steps {
            self.layout.gather(t, &world, n, &mut s);
            let model = self.model(t);
            let (mean, log_std) = model.actor_gaussian(&s)?;
            let mut a_t = vec![0f32; n * ACTION_DIM];
            for i in 0..n * ACTION_DIM {
                let z = if stochastic {
                    let eps: f32 = rng.sample(rand_distr::StandardNormal);
                    log_std[i].exp().mul_add(eps, mean[i])
                } else {
                    mean[i]
                };
                a_t[i] = z.tanh().clamp(-1.0, 1.0);
            }
            for b in 0..n {
                let dst = (b * t_steps + t) * ACTION_DIM;
                actions[dst..dst + ACTION_DIM]
                    .copy_from_slice(&a_t[b * ACTION_DIM..(b + 1) * ACTION_DIM]);
            }
            if t + 1 < t_steps {
                let next = model.predict(&s, &a_t)?;
                self.layout.scatter(t, &next, n, &mut world);
            }
        }
        debug_assert_eq!(world.len(), n * d);
        Ok(actions)
    }

    /// The predicted world vectors after each step of one candidate (`actions` `[T, 4]`):
    /// `T + 1` vectors of [`WorldLayout::dim`] values, the first the true initial state's.
    ///
    /// # Errors
    /// As [`Self::evaluate`].
    pub fn predicted_states(&self, actions: &[f32]) -> Result<Vec<Vec<f32>>> {
        self.check_actions(actions, 1)?;
        let mut world = self.world0.clone();
        let mut out = vec![world.clone()];
        let mut s = vec![0f32; POLICY_STATE_DIM];
        for t in 0..self.steps() {
            self.layout.gather(t, &world, 1, &mut s);
            let a = &actions[t * ACTION_DIM..(t + 1) * ACTION_DIM];
            let next = self.model(t).predict(&s, a)?;
            self.layout.scatter(t, &next, 1, &mut world);
            out.push(world.clone());
        }
        Ok(out)
    }

    fn check_actions(&self, actions: &[f32], n: usize) -> Result<()> {
        let want = n * self.steps() * ACTION_DIM;
        if actions.len() != want {
            return Err(PlanError::InvalidConfig {
                field: "actions",
                value: format!("{} values", actions.len()),
                reason: format!(
                    "expected N * T * 4 = {n} * {} * {ACTION_DIM} = {want}",
                    self.steps()
                ),
            });
        }
        if let Some((i, v)) = actions
            .iter()
            .enumerate()
            .find(|(_, v)| !(-1.0..=1.0).contains(*v))
        {
            return Err(PlanError::InvalidConfig {
                field: "actions",
                value: format!("{v} at index {i}"),
                reason: "actions are normalised to [-1, 1]".into(),
            });
        }
        Ok(())
    }

    /// Scores `n` candidates (`actions` `[n, T, 4]` in `[-1, 1]`). With `keep = Some(k)` the
    /// evaluation is pruned exactly for a search that keeps the `k` best (module docs); with `None`
    /// every candidate is evaluated in full.
    ///
    /// # Errors
    /// [`PlanError::InvalidConfig`] naming the length or the first action outside `[-1, 1]`.
    pub fn evaluate(&self, actions: &[f32], n: usize, keep: Option<usize>) -> Result<Evaluation> {
        let order: Vec<usize> = (0..n).collect();
        self.evaluate_in_order(actions, n, keep, &order)
    }

    /// [`Self::evaluate`], taking the candidates in `order` (a permutation of `0..n`) when pruning:
    /// the same scores and top candidates whatever the order; an order that puts the likely best
    /// first (CEM: the samples nearest the mean) raises the threshold early and prunes more.
    ///
    /// # Errors
    /// As [`Self::evaluate`]; [`PlanError::InvalidConfig`] when `order` is not `n` long.
    pub fn evaluate_in_order(
        &self,
        actions: &[f32],
        n: usize,
        keep: Option<usize>,
        order: &[usize],
    ) -> Result<Evaluation> {
        if order.len() != n {
            return Err(PlanError::InvalidConfig {
                field: "order",
                value: format!("{} entries", order.len()),
                reason: format!("a permutation of the {n} candidates"),
            });
        }
        self.check_actions(actions, n)?;
        let t_steps = self.steps();
        let mut ev = Evaluation {
            scores: vec![None; n],
            step_scores: vec![f32::NAN; n * t_steps],
            ood: vec![false; n * t_steps],
            step_mean_q: vec![f32::NAN; n * t_steps],
            q_head_rows: 0,
            dynamics_rows: 0,
        };
        match keep {
            None => self.evaluate_chunk(actions, &(0..n).collect::<Vec<_>>(), 0.0, &mut ev)?,
            Some(k) => self.pruned(actions, order, k, &mut ev)?,
        }
        Ok(ev)
    }

    /// Chunks evaluated step by step in `order`, each candidate dropped once its bound is below the
    /// current `k`-th best.
    fn pruned(
        &self,
        actions: &[f32],
        order: &[usize],
        k: usize,
        ev: &mut Evaluation,
    ) -> Result<()> {
        let (k, n) = (k.max(1), order.len());
        let mut best = TopK::new(k);
        let mut start = 0;
        while start < n {
            let len = if start == 0 { WARM_CHUNK } else { CHUNK }.min(n - start);
            let idx: Vec<usize> = order[start..start + len].to_vec();
            self.evaluate_chunk(actions, &idx, best.threshold(), ev)?;
            best.extend(idx.iter().filter_map(|&i| ev.scores[i]));
            start += len;
        }
        Ok(())
    }

    /// The model inputs of the candidates `alive` (`s` their step-`t` states) and their width:
    /// `[s, a_t]` rows `[m, 100]`, or at `t == 0` the actions alone `[m, 4]` (the state is the
    /// shared prefix `step0`).
    fn inputs(&self, s: &[f32], actions: &[f32], alive: &[usize], t: usize) -> (Vec<f32>, usize) {
        let t_steps = self.steps();
        let width = if t == 0 { ACTION_DIM } else { SA_DIM };
        let mut x = Vec::with_capacity(alive.len() * width);
        for (r, &c) in alive.iter().enumerate() {
            if t > 0 {
                x.extend_from_slice(&s[r * POLICY_STATE_DIM..(r + 1) * POLICY_STATE_DIM]);
            }
            let a = (c * t_steps + t) * ACTION_DIM;
            x.extend_from_slice(&actions[a..a + ACTION_DIM]);
        }
        (x, width)
    }

    /// Every Q head on `m` rows `[H, m]` (step 0: through the shared prefix).
    fn q_all(&self, model: &SkillModel, x: &[f32], m: usize, t: usize) -> Result<Vec<f32>> {
        if t == 0 {
            let mut out = vec![0.0; Q_HEADS * m];
            model.q.forward_shared_into(&self.step0.q, x, m, &mut out)?;
            Ok(out)
        } else {
            Ok(model.q.forward(x, m)?)
        }
    }

    /// Q head `h` on `m` rows into `out` `[m]` (step 0: through the shared prefix).
    fn q_head(
        &self,
        model: &SkillModel,
        h: usize,
        x: &[f32],
        t: usize,
        out: &mut [f32],
    ) -> Result<()> {
        let m = out.len();
        if t == 0 {
            model
                .q
                .forward_head_shared_into(h, &self.step0.q, x, m, out)?;
        } else {
            model.q.forward_head_into(h, x, m, out)?;
        }
        Ok(())
    }

    /// The dynamics model's deltas `[k, 96]` (step 0: through the shared prefix).
    fn dynamics(&self, model: &SkillModel, x: &[f32], k: usize, t: usize) -> Result<Vec<f32>> {
        if t == 0 {
            let mut out = vec![0.0; k * DYNAMICS_DIM];
            model
                .dynamics
                .forward_shared_into(&self.step0.dynamics, x, k, &mut out)?;
            Ok(out)
        } else {
            Ok(model.dynamics.forward(x, k)?)
        }
    }

    /// Evaluates candidates `idx`, dropping a candidate once its bound falls below `tau`.
    #[allow(clippy::too_many_lines)]
    fn evaluate_chunk(
        &self,
        actions: &[f32],
        idx: &[usize],
        tau: f32,
        ev: &mut Evaluation,
    ) -> Result<()> {
        let (t_steps, d) = (self.steps(), self.layout.dim());
        // Alive candidates (indices into `actions`) and their world vectors and partial products.
        let mut alive: Vec<usize> = idx.to_vec();
        let mut world: Vec<f32> = self.world0.repeat(alive.len());
        let mut partial: Vec<f32> = vec![1.0; alive.len()];
        let mut s = Vec::new();
        for t in 0..t_steps {
            let m = alive.len();
            if m == 0 {
                return Ok(());
            }
            let model = self.model(t);
            s.resize(m * POLICY_STATE_DIM, 0.0);
            self.layout.gather(t, &world, m, &mut s);
            let (x, width) = self.inputs(&s, actions, &alive, t);
            // Per-head statistics of the rows still alive within this step (`rows` index into
            // this step's `alive`).
            let mut rows: Vec<usize> = (0..m).collect();
            let mut min = vec![f32::INFINITY; m];
            let mut sum = vec![0f32; m];
            let mut sumsq = vec![0f32; m];
            if tau <= 0.0 || m < 2 * TILE_ROWS {
                // Nothing can be pruned, or too few rows to keep both cores busy one head at a
                // time: all heads in one batched call.
                let logits = self.q_all(model, &x, m, t)?; // [H, m]
                ev.q_head_rows += Q_HEADS * m;
                for h in 0..Q_HEADS {
                    for r in 0..m {
                        let q = sigmoid(logits[h * m + r]);
                        min[r] = min[r].min(q);
                        sum[r] += q;
                        sumsq[r] = q.mul_add(q, sumsq[r]);
                    }
                }
            } else {
                let mut xh = x.clone();
                let mut out = Vec::new();
                for h in 0..Q_HEADS {
                    let k = rows.len();
                    if k == 0 {
                        break;
                    }
                    out.resize(k, 0.0);
                    self.q_head(model, h, &xh, t, &mut out[..k])?;
                    ev.q_head_rows += k;
                    let mut kept = Vec::with_capacity(k);
                    for (j, &r) in rows.iter().enumerate() {
                        let q = sigmoid(out[j]);
                        min[r] = min[r].min(q);
                        sum[r] += q;
                        sumsq[r] = q.mul_add(q, sumsq[r]);
                        if partial[r] * self.score.head_bound(min[r], sum[r], h + 1) >= tau {
                            kept.push(r);
                        }
                    }
                    if kept.len() < k && h + 1 < Q_HEADS {
                        xh.clear();
                        for &r in &kept {
                            xh.extend_from_slice(&x[r * width..(r + 1) * width]);
                        }
                    }
                    rows = kept;
                }
            }
            // Step scores of the rows that saw every head; the others are pruned.
            let mut next_alive = Vec::with_capacity(rows.len());
            let mut next_rows = Vec::with_capacity(rows.len());
            for &r in &rows {
                let c = alive[r];
                let mean = sum[r] / Q_HEADS as f32;
                let var = (sumsq[r] / Q_HEADS as f32 - mean * mean).max(0.0);
                let (score, ood) = self.score.score(min[r], mean, var, self.ood_thresholds[t]);
                ev.step_scores[c * t_steps + t] = score;
                ev.step_mean_q[c * t_steps + t] = mean;
                ev.ood[c * t_steps + t] = ood;
                let p = partial[r] * score;
                if p >= tau {
                    partial[r] = p;
                    next_alive.push(c);
                    next_rows.push(r);
                }
            }
            if t + 1 == t_steps {
                for (&c, &r) in next_alive.iter().zip(&next_rows) {
                    ev.scores[c] = Some(partial[r]);
                }
                return Ok(());
            }
            // Dynamics of the survivors.
            let k = next_rows.len();
            let (xs, ss, mut w2, p2) =
                select_rows(&next_rows, (&x, width), &s, &world, &partial, d);
            let delta = self.dynamics(model, &xs, k, t)?;
            ev.dynamics_rows += k;
            let next = apply_delta(&ss, &delta, &model.card.dynamics_scale);
            self.layout.scatter(t, &next, k, &mut w2);
            world = w2;
            partial = p2;
            alive = next_alive;
        }
        Ok(())
    }
}
