//! The language planners (thesis §5.4, alg. 1-3): shooting, greedy search and the hybrid
//! Text2Motion, verified by STAP; and the myopic baselines SayCan-GS and InnerMono-GS.
//!
//! Geometric feasibility is STAP's ([`vigil_plan`]): every candidate skill sequence is planned from
//! the true initial state `s_1` with the configured STAP planner (policy CEM by default, with a
//! smaller budget than STAP's experiments: [`T2mConfig::stap`]), and its predicted states are
//! decoded into scenes ([`vigil_plan::layout::WorldLayout::decode`]) on which the goal check
//! `F_sat` runs.

use serde::{Deserialize, Serialize};
use vigil_core::rng::{Pcg64, derive_seed, seeded};
use vigil_envs::table::{Primitive, TableConfig, TableState};
use vigil_plan::{Method as StapMethod, Plan, PlannerConfig, Problem, SkillLibrary};

use crate::goal::Goal;
use crate::prompt::{HistoryStep, Scene};
use crate::propose::{Proposed, Proposer, STOP};
use crate::{LanguageError, Result};
use vigil_envs::table::predicates::describe;

/// The language planners.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// Text2Motion: shooting, else one greedy step, repeated (alg. 3).
    Hybrid,
    /// Whole plans from the LLM, each verified by STAP (alg. 1).
    Shooting,
    /// One skill at a time, scored by LLM x feasibility (alg. 2).
    Greedy,
    /// Greedy search that stops when a scored `stop` skill wins instead of at the predicted goal
    /// (the H4 ablation).
    GreedyStop,
    /// SayCan-GS: myopic, LLM x value of the current state, executed step by step until `stop`.
    Saycan,
    /// InnerMono-GS: SayCan-GS with the visited states' descriptions in the prompt.
    Innermono,
}

impl Method {
    /// Every method, in report order.
    pub const ALL: [Self; 6] = [
        Self::Hybrid,
        Self::Shooting,
        Self::Greedy,
        Self::GreedyStop,
        Self::Saycan,
        Self::Innermono,
    ];

    /// The name (`hybrid`, `greedy-stop`, ...).
    pub fn name(self) -> &'static str {
        match self {
            Self::Hybrid => "hybrid",
            Self::Shooting => "shooting",
            Self::Greedy => "greedy",
            Self::GreedyStop => "greedy-stop",
            Self::Saycan => "saycan",
            Self::Innermono => "innermono",
        }
    }

    /// Parses a name.
    ///
    /// # Errors
    /// [`LanguageError::InvalidConfig`] listing the names.
    pub fn parse(text: &str) -> Result<Self> {
        Self::ALL
            .into_iter()
            .find(|m| m.name() == text.trim())
            .ok_or_else(|| LanguageError::InvalidConfig {
                field: "planner",
                value: text.to_string(),
                reason: format!("one of {}", Self::ALL.map(Self::name).join(", ")),
            })
    }

    /// Whether the method plans before executing (the myopic baselines act step by step).
    pub fn plans_ahead(self) -> bool {
        !matches!(self, Self::Saycan | Self::Innermono)
    }
}

/// Settings of the language planners (serde; documented defaults).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct T2mConfig {
    /// The planner (`hybrid`).
    pub method: Method,
    /// Skills or plans asked of the LLM per query, `K` (5).
    pub k: usize,
    /// Most skills in a plan, `d_max` (10).
    pub max_depth: usize,
    /// Damping of the softmax over LLM log-probabilities, `beta` (0.3).
    pub beta: f64,
    /// Shooting keeps a plan only if every step's Q exceeds this (0.2).
    pub min_step_q: f32,
    /// STAP inside the language planners: policy CEM, 5 iterations of 1,000 samples, 10 elites,
    /// std 0.3 (STAP's own experiments use 10 x 10,000; a greedy search plans up to `k * d_max`
    /// sequences, so the budget is cut to keep an instance to minutes on two cores).
    pub stap: PlannerConfig,
    /// Re-plan the rest of the plan with STAP after each executed skill (true, as the thesis).
    pub closed_loop: bool,
    /// Reject a step whose hand precondition fails on the predicted state before it (true): `pick`
    /// with the hand full, `place` of an object not in hand, `pull` / `push` without the hook in
    /// hand. The thesis's OOD detector is calibrated on exactly these symbolically invalid inputs;
    /// ours does not flag place's (the heads agree on Q ~ 0.99 there, `results/skills.md`), so
    /// this check on the dynamics' predicted states stands in for it. False: the OOD filter only.
    pub hand_check: bool,
}

impl Default for T2mConfig {
    fn default() -> Self {
        Self {
            method: Method::Hybrid,
            k: 5,
            max_depth: 10,
            beta: 0.3,
            min_step_q: 0.2,
            stap: PlannerConfig {
                method: StapMethod::PolicyCem,
                samples: Some(1_000),
                iterations: 5,
                elites: 10,
                ..PlannerConfig::default()
            },
            closed_loop: true,
            hand_check: true,
        }
    }
}

impl T2mConfig {
    /// Checks the ranges.
    ///
    /// # Errors
    /// [`LanguageError::InvalidConfig`] naming the field and value.
    pub fn check(&self) -> Result<()> {
        let bad = |field: &'static str, value: String, reason: &str| {
            Err(LanguageError::InvalidConfig {
                field,
                value,
                reason: reason.into(),
            })
        };
        if self.k == 0 {
            return bad("k", "0".into(), "at least 1");
        }
        if self.max_depth == 0 || self.max_depth > 20 {
            return bad("max_depth", self.max_depth.to_string(), "between 1 and 20");
        }
        if !(self.beta.is_finite() && self.beta > 0.0) {
            return bad("beta", self.beta.to_string(), "a positive number");
        }
        if !(0.0..1.0).contains(&self.min_step_q) {
            return bad("min_step_q", self.min_step_q.to_string(), "in [0, 1)");
        }
        self.stap.check()?;
        Ok(())
    }
}

/// `exp(beta * lp_i) / sum_j exp(beta * lp_j)` (thesis app. D.1.3), computed stably.
pub fn damped_softmax(logprobs: &[f64], beta: f64) -> Vec<f64> {
    let m = logprobs
        .iter()
        .map(|l| beta * l)
        .fold(f64::NEG_INFINITY, f64::max);
    if !m.is_finite() {
        return vec![1.0 / logprobs.len().max(1) as f64; logprobs.len()];
    }
    let e: Vec<f64> = logprobs.iter().map(|l| (beta * l - m).exp()).collect();
    let z: f64 = e.iter().sum();
    e.into_iter().map(|v| v / z).collect()
}

/// A skill sequence verified by STAP from `s_1`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Verified {
    /// STAP's plan for them.
    pub plan: Plan,
    /// The predicted relations after each step (`[T]`).
    pub predicted_relations: Vec<Vec<String>>,
    /// The first step count after which the goal holds on the predicted state, if any.
    pub goal_at: Option<usize>,
    /// `[T]` whether the step's hand precondition fails on the (predicted) state before it
    /// ([`hand_allows`]); with [`Feasibility::hand_check`] such steps are also marked OOD in `plan`.
    pub invalid: Vec<bool>,
}

/// Whether `call`'s hand precondition holds in a state with `relations`: `pick` needs an empty
/// hand, `place(x, ..)` needs `inhand(x)`, `pull` / `push` need the hook in hand.
pub fn hand_allows(call: &Primitive, relations: &[String]) -> bool {
    let holds = |x: &str| relations.iter().any(|r| *r == format!("inhand({x})"));
    match call {
        Primitive::Pick { .. } => !relations.iter().any(|r| r.starts_with("inhand(")),
        Primitive::Place { obj, .. } => holds(obj),
        Primitive::Pull { hook, .. } | Primitive::Push { hook, .. } => holds(hook),
    }
}

/// One candidate a planner looked at.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Considered {
    /// The skill (greedy) or the plan (shooting), calls joined by spaces.
    pub calls: String,
    /// The LLM score after the damped softmax (greedy; 1 for shooting).
    pub llm: f64,
    /// The feasibility: the last step's Q (greedy) or the product of Q to the goal (shooting).
    pub feasibility: f64,
    /// Out of distribution, or (with the hand check) symbolically invalid: rejected.
    pub ood: bool,
    /// Its hand precondition fails on the predicted state before it (part of `ood` when the hand
    /// check is on).
    pub invalid: bool,
    /// Reaches the goal on the predicted states (shooting) / after this step (greedy).
    pub reaches_goal: bool,
}

/// The candidate with the highest `llm * feasibility` among the in-distribution ones with a
/// positive feasibility (ties: the earlier); `None` when there is none.
pub fn choose(considered: &[Considered]) -> Option<usize> {
    (0..considered.len())
        .filter(|&i| !considered[i].ood && considered[i].feasibility > 0.0)
        .max_by(|&a, &b| {
            let sa = considered[a].llm * considered[a].feasibility;
            let sb = considered[b].llm * considered[b].feasibility;
            sa.total_cmp(&sb).then(b.cmp(&a))
        })
}

/// The `stop()` candidate: its LLM score, feasibility 1.
pub fn stop_candidate(llm: f64) -> Considered {
    Considered {
        calls: STOP.into(),
        llm,
        feasibility: 1.0,
        ood: false,
        invalid: false,
        reaches_goal: false,
    }
}

/// One planning iteration, for the record.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Iteration {
    /// `shooting`, `greedy` or `act` (the myopic baselines).
    pub kind: &'static str,
    /// The answer's raw text.
    pub raw: String,
    /// Proposals the answer held that were not kept, with the reasons.
    pub rejected: Vec<String>,
    /// The candidates scored.
    pub considered: Vec<Considered>,
    /// The candidate chosen (index into `considered`), if any.
    pub chosen: Option<usize>,
}

impl Iteration {
    /// The record of one query: its answer, what the answer held that was not kept, the
    /// candidates and the choice.
    pub fn new<T>(
        kind: &'static str,
        proposed: &Proposed<T>,
        considered: Vec<Considered>,
        chosen: Option<usize>,
    ) -> Self {
        Self {
            kind,
            raw: proposed.raw.clone(),
            rejected: proposed
                .rejected
                .iter()
                .map(|r| format!("{}: {}", r.text, r.reason))
                .collect(),
            considered,
            chosen,
        }
    }
}

/// A language plan, ready for execution.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LanguagePlan {
    /// The calls, scene names.
    pub skeleton: Vec<Primitive>,
    /// STAP's plan for them.
    pub plan: Plan,
    /// The plan's last part came from shooting.
    pub by_shooting: bool,
    /// Greedy steps in it.
    pub greedy_steps: usize,
}

/// Plans skill sequences with STAP from one initial state.
pub struct Feasibility<'a> {
    /// The skill models.
    pub library: &'a SkillLibrary,
    /// The STAP planner's settings.
    pub stap: PlannerConfig,
    /// The simulator's settings (action bounds).
    pub table: TableConfig,
    /// The initial state `s_1`.
    pub state: &'a TableState,
    /// Seed of STAP's sampling; each call derives its own from it and a counter.
    pub seed: u64,
    /// STAP calls so far.
    pub calls: usize,
    /// Seconds in STAP so far.
    pub secs: f64,
    /// Mark steps whose hand precondition fails on the predicted state as OOD
    /// ([`T2mConfig::hand_check`]; true).
    pub hand_check: bool,
}

impl<'a> Feasibility<'a> {
    /// A planner of sequences from `state` (no calls made yet).
    pub fn new(
        library: &'a SkillLibrary,
        stap: PlannerConfig,
        table: TableConfig,
        state: &'a TableState,
        seed: u64,
    ) -> Self {
        Self {
            library,
            stap,
            table,
            state,
            seed,
            calls: 0,
            secs: 0.0,
            hand_check: true,
        }
    }

    /// Plans `skeleton` from `s_1`; returns the plan with the predicted relations after each step
    /// and the first step count at which `goal` holds on them (`None` when no goal is given or it is
    /// never reached).
    ///
    /// # Errors
    /// STAP's errors ([`vigil_plan::PlanError`]); a skeleton that does not fit the scene is
    /// [`LanguageError::Plan`] too, and callers treat it as an infeasible candidate.
    pub fn verify(&mut self, skeleton: &[Primitive], goal: Option<&Goal>) -> Result<Verified> {
        let problem = Problem::new(
            self.library,
            self.state,
            skeleton,
            self.stap.step_score(),
            &self.table,
        )?;
        let planner = self.stap.build()?;
        let mut rng: Pcg64 = seeded(derive_seed(self.seed, 1000 + self.calls as u64));
        self.calls += 1;
        let mut plan = planner.plan(&problem, &mut rng)?;
        self.secs += plan.plan_secs;
        let flat: Vec<f32> = plan.actions.iter().flatten().copied().collect();
        let worlds = problem.predicted_states(&flat)?;
        let layout = problem.layout();
        let mut predicted_relations: Vec<Vec<String>> = Vec::with_capacity(skeleton.len());
        let mut invalid = Vec::with_capacity(skeleton.len());
        let mut goal_at = None;
        let initial = describe(self.state);
        for (t, w) in worlds.iter().enumerate().skip(1) {
            let before = predicted_relations.last().unwrap_or(&initial);
            invalid.push(!hand_allows(&skeleton[t - 1], before));
            let s = layout.decode(self.state, w);
            if goal_at.is_none() && goal.is_some_and(|g| g.satisfied(&s)) {
                goal_at = Some(t);
            }
            predicted_relations.push(describe(&s));
        }
        if self.hand_check {
            for (o, &bad) in plan.ood.iter_mut().zip(&invalid) {
                *o |= bad;
            }
        }
        Ok(Verified {
            plan,
            predicted_relations,
            goal_at,
            invalid,
        })
    }
}

/// The first `t` steps of a plan.
pub fn slice_plan(plan: &Plan, t: usize) -> Plan {
    let mut p = plan.clone();
    let t = t.min(p.actions.len());
    p.actions.truncate(t);
    p.step_q.truncate(t);
    p.step_mean_q.truncate(t);
    p.ood.truncate(t);
    p.predicted_success = p.step_q.iter().product();
    p
}

/// What a planning run gives: a plan, or a planning failure with the reason.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Planned {
    /// The plan, if one reaching the predicted goal was found.
    pub plan: Option<LanguagePlan>,
    /// Why there is none.
    pub failure: Option<String>,
    /// The iterations, in order.
    pub iterations: Vec<Iteration>,
}

/// The running plan of a search.
struct Running {
    calls: Vec<Primitive>,
    history: Vec<HistoryStep>,
    /// STAP's plan of `calls` (none before the first greedy step).
    plan: Option<Plan>,
    greedy_steps: usize,
}

impl Running {
    /// The running plan as the result of the search.
    fn finish(self, plan: Plan) -> LanguagePlan {
        LanguagePlan {
            skeleton: self.calls,
            plan,
            by_shooting: false,
            greedy_steps: self.greedy_steps,
        }
    }
}

/// Plans ahead with `config.method` (hybrid, shooting, greedy, greedy-stop) for `scene` from `s_1`.
///
/// # Errors
/// The proposer's errors (an unreachable server, ...) and STAP's model errors; an LLM answer that
/// yields nothing usable is a planning failure, not an error.
pub fn plan_ahead(
    config: &T2mConfig,
    proposer: &mut dyn Proposer,
    feasibility: &mut Feasibility<'_>,
    scene: &Scene,
    goal: &Goal,
) -> Result<Planned> {
    let mut iterations = Vec::new();
    let mut run = Running {
        calls: Vec::new(),
        history: Vec::new(),
        plan: None,
        greedy_steps: 0,
    };
    let fail = |reason: String, iterations: Vec<Iteration>| Planned {
        plan: None,
        failure: Some(reason),
        iterations,
    };
    let found = |plan: LanguagePlan, iterations: Vec<Iteration>| Planned {
        plan: Some(plan),
        failure: None,
        iterations,
    };
    if goal.is_empty() && config.method != Method::GreedyStop {
        return Ok(fail("the predicted goal is empty".into(), iterations));
    }
    let stop_scoring = config.method == Method::GreedyStop;
    while run.calls.len() < config.max_depth {
        if matches!(config.method, Method::Hybrid | Method::Shooting) {
            let (it, shot) = shooting(config, proposer, feasibility, scene, goal, &run)?;
            iterations.push(it);
            if let Some(mut plan) = shot {
                plan.greedy_steps = run.greedy_steps;
                return Ok(found(plan, iterations));
            }
            if config.method == Method::Shooting {
                return Ok(fail(
                    "no proposed plan reaches the predicted goal feasibly".into(),
                    iterations,
                ));
            }
        }
        let (it, stepped) = greedy_step(
            config,
            proposer,
            feasibility,
            scene,
            goal,
            &run,
            stop_scoring,
        )?;
        iterations.push(it);
        match stepped {
            Step::None => {
                return Ok(fail(
                    "no proposed skill is feasible and in distribution".into(),
                    iterations,
                ));
            }
            Step::Stop => {
                return Ok(match run.plan.take() {
                    Some(plan) => found(run.finish(plan), iterations),
                    None => fail("`stop` won before any skill".into(), iterations),
                });
            }
            Step::Skill(call, v) => {
                run.history.push(HistoryStep {
                    call: call.to_string(),
                    relations: v.predicted_relations.last().cloned(),
                });
                run.calls.push(call);
                run.greedy_steps += 1;
                if !stop_scoring && v.goal_at == Some(run.calls.len()) {
                    return Ok(found(run.finish(v.plan), iterations));
                }
                run.plan = Some(v.plan);
            }
        }
    }
    Ok(fail(
        format!(
            "the predicted goal was not reached within {} skills",
            config.max_depth
        ),
        iterations,
    ))
}

/// Alg. 1 from the running plan: `K` whole plans continuing it, each verified with the running
/// plan in front; the goal-reaching, in-distribution ones with every step's Q above the minimum,
/// the highest product of Q to the goal wins.
fn shooting(
    config: &T2mConfig,
    proposer: &mut dyn Proposer,
    feasibility: &mut Feasibility<'_>,
    scene: &Scene,
    goal: &Goal,
    run: &Running,
) -> Result<(Iteration, Option<LanguagePlan>)> {
    let proposed = proposer.plans(scene, goal, &run.history, config.k)?;
    let mut considered = Vec::new();
    let mut best: Option<(f64, usize, LanguagePlan)> = None;
    for cont in &proposed.items {
        let mut full = run.calls.clone();
        full.extend(cont.iter().cloned());
        full.truncate(config.max_depth);
        let calls = cont
            .iter()
            .map(ToString::to_string)
            .collect::<Vec<_>>()
            .join(" ");
        let Ok(v) = feasibility.verify(&full, Some(goal)) else {
            considered.push(Considered {
                calls,
                llm: 1.0,
                feasibility: 0.0,
                ood: true,
                invalid: false,
                reaches_goal: false,
            });
            continue;
        };
        let reach = v.goal_at.filter(|&t| t > run.calls.len());
        let upto = reach.unwrap_or(full.len());
        let sliced = slice_plan(&v.plan, upto);
        let ood = sliced.ood.iter().any(|&o| o);
        let all_above = sliced.step_q.iter().all(|&q| q > config.min_step_q);
        let score = f64::from(sliced.predicted_success);
        considered.push(Considered {
            calls,
            llm: 1.0,
            feasibility: score,
            ood,
            invalid: v.invalid[..upto].iter().any(|&b| b),
            reaches_goal: reach.is_some(),
        });
        if reach.is_some() && !ood && all_above && best.as_ref().is_none_or(|(s, _, _)| score > *s)
        {
            best = Some((
                score,
                considered.len() - 1,
                LanguagePlan {
                    skeleton: full[..upto].to_vec(),
                    plan: sliced,
                    by_shooting: true,
                    greedy_steps: 0,
                },
            ));
        }
    }
    let chosen = best.as_ref().map(|(_, i, _)| *i);
    Ok((
        Iteration::new("shooting", &proposed, considered, chosen),
        best.map(|(_, _, p)| p),
    ))
}

enum Step {
    None,
    Stop,
    Skill(Primitive, Box<Verified>),
}

/// Alg. 2's greedy step: `K` next skills, each verified with the running plan in front;
/// `S_llm * S_geo` over the in-distribution ones (with `stop_scoring`, `stop` competes with
/// `S_geo = 1`).
fn greedy_step(
    config: &T2mConfig,
    proposer: &mut dyn Proposer,
    feasibility: &mut Feasibility<'_>,
    scene: &Scene,
    goal: &Goal,
    run: &Running,
    stop_scoring: bool,
) -> Result<(Iteration, Step)> {
    let goal_arg = (!stop_scoring).then_some(goal);
    let proposed = proposer.skills(scene, goal_arg, &run.history, config.k)?;
    let mut texts: Vec<String> = proposed.items.iter().map(ToString::to_string).collect();
    if stop_scoring {
        texts.push(STOP.to_string());
    }
    let lps = proposer.score(scene, goal_arg, &run.history, &texts)?;
    let llm = damped_softmax(&lps, config.beta);
    let mut considered = Vec::new();
    let mut verified: Vec<Option<Verified>> = Vec::new();
    for (i, call) in proposed.items.iter().enumerate() {
        let mut full = run.calls.clone();
        full.push(call.clone());
        let v = feasibility.verify(&full, Some(goal)).ok();
        let (q, ood, invalid, reaches) = v.as_ref().map_or((0.0, true, false, false), |v| {
            let t = full.len() - 1;
            (
                f64::from(v.plan.step_q[t]),
                v.plan.ood[t],
                v.invalid[t],
                v.goal_at == Some(full.len()),
            )
        });
        considered.push(Considered {
            calls: call.to_string(),
            llm: llm[i],
            feasibility: q,
            ood,
            invalid,
            reaches_goal: reaches,
        });
        verified.push(v);
    }
    if stop_scoring {
        considered.push(stop_candidate(llm[texts.len() - 1]));
    }
    let chosen = choose(&considered);
    let step = match chosen {
        None => Step::None,
        Some(i) if i == proposed.items.len() => Step::Stop,
        Some(i) => match verified[i].take() {
            Some(v) => Step::Skill(proposed.items[i].clone(), Box::new(v)),
            None => Step::None,
        },
    };
    Ok((
        Iteration::new("greedy", &proposed, considered, chosen),
        step,
    ))
}
