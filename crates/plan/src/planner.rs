//! The planners: one [`Planner`] trait, six methods ([`Method`]), built from a serde [`PlannerConfig`].
//!
//! | method | candidates | how |
//! | --- | --- | --- |
//! | `random-shooting` | 100,000 uniform in `[-1, 1]` | the best of them |
//! | `policy-shooting` | 10,000 actor samples (each step sampled at the predicted state) | the best of them |
//! | `random-cem` | 10 iterations x 10,000, std 1.0, mean 0 | cross-entropy method |
//! | `policy-cem` | 10 iterations x 10,000, std 0.3, mean a deterministic actor rollout | cross-entropy method |
//! | `greedy` | 1: the actor's mean action at each predicted state | |
//! | `oracle` | 1,000 actor samples, each *simulated* | the first that succeeds in the simulator |
//!
//! CEM: in iteration `i`, sample 0 is the current mean and the others `clip(mean + std * N(0, 1))`;
//! the [`PlannerConfig::elites`] best (exactly, with pruning; [`crate::objective`]) give the next mean
//! and per-dimension std; the best candidate of all iterations is the plan. The learned planners never
//! call the simulator or its symbolic checks (that would make OOD detection trivial); only the oracle
//! simulates, from the true state, and its plan's "predicted" success is the simulated outcome.
//!
//! With [`UqMode::Threshold`] the shooting methods keep a candidate only when every step scores above
//! 0.2 and no step is OOD (thesis); a plan with score 0 is reported as not found.

use std::time::Instant;

use rand::Rng;
use serde::{Deserialize, Serialize};
use vigil_core::rng::Pcg64;
use vigil_envs::table::execute;
use vigil_skills::models::ACTION_DIM;

use crate::objective::{Evaluation, Problem, StepScore, UqMode};
use crate::{PlanError, Result};

/// A planner: a skeleton's parameters from a [`Problem`].
pub trait Planner: Send + Sync {
    /// The method's name (`policy-cem`, ...).
    fn name(&self) -> &'static str;

    /// Plans `problem`; `rng` draws every sample (the same seed gives the same plan).
    ///
    /// # Errors
    /// [`PlanError`] from the networks or, for the oracle, the simulator.
    fn plan(&self, problem: &Problem<'_>, rng: &mut Pcg64) -> Result<Plan>;
}

/// A plan and what the planner predicts for it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    /// The method.
    pub method: String,
    /// `[T]` actions in `[-1, 1]`.
    pub actions: Vec<[f32; ACTION_DIM]>,
    /// `[T]` step scores (the min over Q heads, or the UQ mode's score).
    pub step_q: Vec<f32>,
    /// `[T]` mean Q over the heads per step (empty for the oracle, which has no Q).
    pub step_mean_q: Vec<f32>,
    /// `[T]` whether the step's ensemble spread exceeds the skill's OOD threshold.
    pub ood: Vec<bool>,
    /// The product of the step scores.
    pub predicted_success: f32,
    /// Whether a plan with a positive score was found (false: every candidate was filtered out).
    pub found: bool,
    /// Candidates scored.
    pub candidates: usize,
    /// Q-head rows evaluated (with pruning, fewer than `candidates * T * 8`).
    pub q_head_rows: usize,
    /// Wall-clock planning time, seconds.
    pub plan_secs: f64,
}

/// The planning methods.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// Uniform candidates, the best kept.
    RandomShooting,
    /// Actor-sampled candidates, the best kept.
    PolicyShooting,
    /// CEM from mean 0, std 1.
    RandomCem,
    /// CEM from an actor rollout, std 0.3 (STAP's method).
    PolicyCem,
    /// The actor's mean action at each predicted state.
    Greedy,
    /// Actor samples checked in the simulator.
    Oracle,
}

impl Method {
    /// All methods, in the order of the module table.
    pub const ALL: [Self; 6] = [
        Self::RandomShooting,
        Self::PolicyShooting,
        Self::RandomCem,
        Self::PolicyCem,
        Self::Greedy,
        Self::Oracle,
    ];

    /// The method's name.
    pub fn name(self) -> &'static str {
        match self {
            Self::RandomShooting => "random-shooting",
            Self::PolicyShooting => "policy-shooting",
            Self::RandomCem => "random-cem",
            Self::PolicyCem => "policy-cem",
            Self::Greedy => "greedy",
            Self::Oracle => "oracle",
        }
    }

    /// Parses a method name.
    ///
    /// # Errors
    /// [`PlanError::InvalidConfig`] naming the value and the known names.
    pub fn parse(text: &str) -> Result<Self> {
        Self::ALL
            .into_iter()
            .find(|m| m.name() == text.trim())
            .ok_or_else(|| PlanError::InvalidConfig {
                field: "method",
                value: text.to_owned(),
                reason: format!("known methods: {}", Self::ALL.map(Self::name).join(", ")),
            })
    }
}

/// A planner's settings (serde; a `None` takes the method's default from the module table).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlannerConfig {
    /// The method (`policy-cem`).
    pub method: Method,
    /// Candidates per plan (shooting, oracle) or per CEM iteration (default per method).
    pub samples: Option<usize>,
    /// CEM iterations (10).
    pub iterations: usize,
    /// CEM elites (10).
    pub elites: usize,
    /// CEM initial std in the normalised action space (policy 0.3, random 1.0).
    pub std: Option<f32>,
    /// The step score: uncertainty mode and LCB `k`.
    pub uq: UqMode,
    /// `k` of the LCB score (1.0).
    pub lcb_k: f32,
    /// Exact pruning of candidates that cannot become elites (true; false evaluates all in full).
    pub prune: bool,
}

impl Default for PlannerConfig {
    fn default() -> Self {
        Self {
            method: Method::PolicyCem,
            samples: None,
            iterations: 10,
            elites: 10,
            std: None,
            uq: UqMode::None,
            lcb_k: 1.0,
            prune: true,
        }
    }
}

impl PlannerConfig {
    /// The config with every `None` resolved to the method's default.
    #[must_use]
    pub fn resolved(mut self) -> Self {
        self.samples = Some(self.samples.unwrap_or(match self.method {
            Method::RandomShooting => 100_000,
            Method::PolicyShooting | Method::RandomCem | Method::PolicyCem => 10_000,
            Method::Greedy => 1,
            Method::Oracle => 1_000,
        }));
        self.std = Some(self.std.unwrap_or(match self.method {
            Method::RandomCem => 1.0,
            _ => 0.3,
        }));
        self
    }

    /// The step score this config plans with.
    pub fn step_score(&self) -> StepScore {
        StepScore {
            uq: self.uq,
            lcb_k: self.lcb_k,
            min_step_q: match (self.method, self.uq) {
                (Method::RandomShooting | Method::PolicyShooting, UqMode::Threshold) => 0.2,
                _ => 0.0,
            },
        }
    }

    /// Checks the ranges.
    ///
    /// # Errors
    /// [`PlanError::InvalidConfig`] naming the field and value.
    pub fn check(&self) -> Result<()> {
        let c = self.resolved();
        let bad = |field: &'static str, value: String, reason: &str| {
            Err(PlanError::InvalidConfig {
                field,
                value,
                reason: reason.into(),
            })
        };
        if c.samples == Some(0) {
            return bad("samples", "0".into(), "at least 1");
        }
        if c.iterations == 0 {
            return bad("iterations", "0".into(), "at least 1");
        }
        if matches!(c.method, Method::RandomCem | Method::PolicyCem)
            && (c.elites == 0 || c.elites > c.samples.unwrap_or(1))
        {
            return bad(
                "elites",
                c.elites.to_string(),
                "between 1 and the samples per iteration",
            );
        }
        if let Some(s) = c.std
            && !(s.is_finite() && s > 0.0)
        {
            return bad("std", s.to_string(), "a positive number");
        }
        if !(self.lcb_k.is_finite() && self.lcb_k >= 0.0) {
            return bad("lcb_k", self.lcb_k.to_string(), "a number >= 0");
        }
        Ok(())
    }

    /// The planner this config describes.
    ///
    /// # Errors
    /// As [`Self::check`].
    pub fn build(&self) -> Result<Box<dyn Planner>> {
        self.check()?;
        let c = self.resolved();
        let samples = c.samples.unwrap_or(1);
        let std = c.std.unwrap_or(0.3);
        Ok(match c.method {
            Method::RandomShooting => Box::new(Shooting {
                samples,
                policy: false,
                prune: c.prune,
            }),
            Method::PolicyShooting => Box::new(Shooting {
                samples,
                policy: true,
                prune: c.prune,
            }),
            Method::RandomCem | Method::PolicyCem => Box::new(Cem {
                iterations: c.iterations,
                samples,
                elites: c.elites,
                std,
                policy: c.method == Method::PolicyCem,
                prune: c.prune,
            }),
            Method::Greedy => Box::new(Greedy),
            Method::Oracle => Box::new(Oracle { samples }),
        })
    }
}

/// The plan of candidate `i` of an evaluation.
fn plan_of(
    method: &'static str,
    actions: &[f32],
    ev: &Evaluation,
    i: usize,
    t_steps: usize,
    start: Instant,
) -> Plan {
    let score = ev.scores[i].unwrap_or(0.0);
    Plan {
        method: method.into(),
        actions: candidate(actions, i, t_steps),
        step_q: ev.step_scores[i * t_steps..(i + 1) * t_steps].to_vec(),
        step_mean_q: ev.step_mean_q[i * t_steps..(i + 1) * t_steps].to_vec(),
        ood: ev.ood[i * t_steps..(i + 1) * t_steps].to_vec(),
        predicted_success: score,
        found: score > 0.0,
        candidates: ev.scores.len(),
        q_head_rows: ev.q_head_rows,
        plan_secs: start.elapsed().as_secs_f64(),
    }
}

/// Candidate `i`'s `[T]` actions out of `[N, T, 4]`.
fn candidate(actions: &[f32], i: usize, t_steps: usize) -> Vec<[f32; ACTION_DIM]> {
    actions[i * t_steps * ACTION_DIM..(i + 1) * t_steps * ACTION_DIM]
        .chunks_exact(ACTION_DIM)
        .map(|a| [a[0], a[1], a[2], a[3]])
        .collect()
}

fn flatten(actions: &[[f32; ACTION_DIM]]) -> Vec<f32> {
    actions.iter().flatten().copied().collect()
}

/// Random or policy shooting.
#[derive(Debug, Clone, Copy)]
struct Shooting {
    samples: usize,
    policy: bool,
    prune: bool,
}

impl Planner for Shooting {
    fn name(&self) -> &'static str {
        if self.policy {
            "policy-shooting"
        } else {
            "random-shooting"
        }
    }

    fn plan(&self, problem: &Problem<'_>, rng: &mut Pcg64) -> Result<Plan> {
        let start = Instant::now();
        let t_steps = problem.steps();
        let mut actions = if self.policy {
            problem.policy_rollout(self.samples, true, rng)?
        } else {
            (0..self.samples * t_steps * ACTION_DIM)
                .map(|_| rng.random_range(-1.0f32..=1.0))
                .collect()
        };
        if let Some(w) = problem.warm_start() {
            actions[..t_steps * ACTION_DIM].copy_from_slice(&flatten(w));
        }
        let ev = problem.evaluate(&actions, self.samples, self.prune.then_some(1))?;
        let best = ev.top(1)[0];
        Ok(plan_of(self.name(), &actions, &ev, best, t_steps, start))
    }
}

/// The cross-entropy method.
#[derive(Debug, Clone, Copy)]
struct Cem {
    iterations: usize,
    samples: usize,
    elites: usize,
    std: f32,
    policy: bool,
    prune: bool,
}

impl Planner for Cem {
    fn name(&self) -> &'static str {
        if self.policy {
            "policy-cem"
        } else {
            "random-cem"
        }
    }

    fn plan(&self, problem: &Problem<'_>, rng: &mut Pcg64) -> Result<Plan> {
        let start = Instant::now();
        let t_steps = problem.steps();
        let dim = t_steps * ACTION_DIM;
        let mut mean: Vec<f32> = match problem.warm_start() {
            Some(w) => flatten(w),
            None if self.policy => problem.policy_rollout(1, false, rng)?,
            None => vec![0.0; dim],
        };
        let mut std = vec![self.std; dim];
        let mut best: Option<Plan> = None;
        let (mut candidates, mut head_rows) = (0, 0);
        for _ in 0..self.iterations {
            let mut actions = Vec::with_capacity(self.samples * dim);
            actions.extend(mean.iter().map(|m| m.clamp(-1.0, 1.0)));
            // Squared length of each sample's noise: nearest the mean first when pruning.
            let mut dist = vec![0f32; self.samples];
            for d2 in dist.iter_mut().skip(1) {
                for j in 0..dim {
                    let eps: f32 = rng.sample(rand_distr::StandardNormal);
                    *d2 = eps.mul_add(eps, *d2);
                    actions.push(std[j].mul_add(eps, mean[j]).clamp(-1.0, 1.0));
                }
            }
            let mut order: Vec<usize> = (0..self.samples).collect();
            order.sort_by(|&a, &b| dist[a].total_cmp(&dist[b]).then(a.cmp(&b)));
            let ev = problem.evaluate_in_order(
                &actions,
                self.samples,
                self.prune.then_some(self.elites),
                &order,
            )?;
            candidates += self.samples;
            head_rows += ev.q_head_rows;
            let elites = ev.top(self.elites);
            let top = plan_of(self.name(), &actions, &ev, elites[0], t_steps, start);
            if best
                .as_ref()
                .is_none_or(|b| top.predicted_success > b.predicted_success)
            {
                best = Some(top);
            }
            for j in 0..dim {
                let vals = elites.iter().map(|&e| actions[e * dim + j]);
                let m = vals.clone().sum::<f32>() / elites.len() as f32;
                // The elites' sample std (n - 1), at least 1e-4, as the reference.
                let v =
                    vals.map(|x| (x - m) * (x - m)).sum::<f32>() / (elites.len().max(2) - 1) as f32;
                mean[j] = m;
                std[j] = v.sqrt().max(1e-4);
            }
        }
        let mut plan = best.expect("at least one iteration");
        plan.candidates = candidates;
        plan.q_head_rows = head_rows;
        plan.plan_secs = start.elapsed().as_secs_f64();
        Ok(plan)
    }
}

/// The actor's mean action at each predicted state.
#[derive(Debug, Clone, Copy)]
struct Greedy;

impl Planner for Greedy {
    fn name(&self) -> &'static str {
        "greedy"
    }

    fn plan(&self, problem: &Problem<'_>, rng: &mut Pcg64) -> Result<Plan> {
        let start = Instant::now();
        let actions = problem.policy_rollout(1, false, rng)?;
        let ev = problem.evaluate(&actions, 1, None)?;
        Ok(plan_of(
            self.name(),
            &actions,
            &ev,
            0,
            problem.steps(),
            start,
        ))
    }
}

/// Actor samples, each checked in the simulator from the true state; the first that succeeds.
#[derive(Debug, Clone, Copy)]
struct Oracle {
    samples: usize,
}

impl Planner for Oracle {
    fn name(&self) -> &'static str {
        "oracle"
    }

    fn plan(&self, problem: &Problem<'_>, rng: &mut Pcg64) -> Result<Plan> {
        let start = Instant::now();
        let t_steps = problem.steps();
        let mut actions = problem.policy_rollout(self.samples, true, rng)?;
        // Candidate 0: the deterministic rollout (or the warm start).
        let first = match problem.warm_start() {
            Some(w) => flatten(w),
            None => problem.policy_rollout(1, false, rng)?,
        };
        actions[..t_steps * ACTION_DIM].copy_from_slice(&first);
        let mut deepest = (0usize, 0usize); // (steps succeeded, candidate)
        let mut tried = 0;
        for c in 0..self.samples {
            tried += 1;
            let mut state = problem.state().clone();
            let mut done = 0;
            for (t, call) in problem.skeleton().iter().enumerate() {
                let a = (c * t_steps + t) * ACTION_DIM;
                let act = [0, 1, 2, 3].map(|j| f64::from(actions[a + j]));
                let r = execute(&state, call, &act, problem.table());
                if !r.success {
                    break;
                }
                state = r.state;
                done += 1;
            }
            if done > deepest.0 || c == 0 {
                deepest = (done, c);
            }
            if done == t_steps {
                break;
            }
        }
        let (done, c) = deepest;
        let solved = done == t_steps;
        Ok(Plan {
            method: self.name().into(),
            actions: candidate(&actions, c, t_steps),
            step_q: (0..t_steps)
                .map(|t| if t < done { 1.0 } else { 0.0 })
                .collect(),
            step_mean_q: Vec::new(),
            ood: vec![false; t_steps],
            predicted_success: if solved { 1.0 } else { 0.0 },
            found: solved,
            candidates: tried,
            q_head_rows: 0,
            plan_secs: start.elapsed().as_secs_f64(),
        })
    }
}
