//! Text2Motion episodes in the simulator: predict the goal, plan, execute, and score the outcome
//! against the task's ground truth; and a task's figures over many seeds.

use std::time::Instant;

use serde::Serialize;
use vigil_envs::table::{TableConfig, TableState, execute, tasks::Task};
pub use vigil_plan::run::{Outcome, StepRecord};
use vigil_plan::run::{Runner, sample_instance};
use vigil_plan::tamp::SymbolicDomain;
use vigil_plan::{Method as StapMethod, PlannerConfig, SkillLibrary};
use vigil_skills::eval::Rate;

use crate::goal::{Goal, GoalPrediction};
use crate::planner::{
    Considered, Feasibility, Iteration, Method, Planned, T2mConfig, choose, damped_softmax,
    plan_ahead, stop_candidate,
};
use crate::prompt::{HistoryStep, Scene};
use crate::propose::{LlmUsage, Proposer, STOP};
use crate::scene::objects;
use crate::{LanguageError, Result};
use vigil_envs::table::predicates::describe;

/// One Text2Motion episode.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct T2mEpisode {
    /// The task.
    pub task: String,
    /// The scene seed.
    pub scene_seed: u64,
    /// The method.
    pub method: Method,
    /// The proposer (`local:...`, `openai:...`, `scripted:tamp`).
    pub proposer: String,
    /// The instruction.
    pub instruction: String,
    /// The predicted goal (empty for the myopic baselines, which predict none).
    pub goal: Option<GoalPrediction>,
    /// The planning record (plan-ahead methods).
    pub planned: Option<Planned>,
    /// The myopic baselines' decisions, one per step (`act` iterations).
    pub decisions: Vec<Iteration>,
    /// The plan's calls (plan-ahead) or the executed calls (myopic).
    pub plan: Vec<String>,
    /// What ran in the simulator (`predicted_q`: the plan's step score; the myopic agents: the Q
    /// they chose the skill by).
    pub executed: Vec<StepRecord>,
    /// The outcome: success (the task's true goal holds at the end); planning failure (no plan
    /// reached the predicted goal; the myopic agents: no `stop` within `d_max` skills); execution
    /// failure (a plan was executed, or the agent stopped, but the true goal does not hold).
    pub outcome: Outcome,
    /// Whether the true goal holds at the end.
    pub success: bool,
    /// `1 - L(final) / L(initial)`, `L` the oracle's (shortest symbolic plan's) length to the true
    /// goal (0 when the final state has no plan within the search depth).
    pub subgoal_completion: f64,
    /// The plan's last part came from shooting (hybrid, shooting).
    pub by_shooting: bool,
    /// Greedy steps in the plan.
    pub greedy_steps: usize,
    /// LLM use.
    pub llm: LlmUsage,
    /// STAP calls (planning and closed-loop re-planning).
    pub stap_calls: usize,
    /// Seconds in STAP.
    pub stap_secs: f64,
    /// Seconds in the simulator.
    pub sim_secs: f64,
    /// Wall-clock seconds of the episode.
    pub total_secs: f64,
}

/// Runs Text2Motion episodes.
pub struct T2mRunner<'a> {
    /// The skill models.
    pub library: &'a SkillLibrary,
    /// The planners' settings.
    pub config: T2mConfig,
    /// The simulator's settings.
    pub table: TableConfig,
}

/// The true goal of a Text2Motion task, as a [`Goal`].
pub fn true_goal(task: &Task) -> Goal {
    Goal::new(task.goal.clone())
}

/// The oracle's plan length from `state` to `goal` (the shortest symbolic skeleton over the goal's
/// alternatives, at most `max_depth` steps); `None` when there is none within the depth.
///
/// # Errors
/// [`LanguageError::Plan`] for a goal the PDDL domain cannot express.
pub fn oracle_steps(state: &TableState, goal: &Goal, max_depth: usize) -> Result<Option<usize>> {
    let domain = SymbolicDomain::table()?;
    let start = domain.observe(state)?;
    Ok(goal
        .skeletons(&domain, state, &start, 1, max_depth)?
        .first()
        .map(Vec::len))
}

fn completion(initial: Option<usize>, final_: Option<usize>) -> f64 {
    match (initial, final_) {
        (_, Some(0)) | (Some(0), _) => 1.0,
        (Some(i), Some(f)) => (1.0 - f as f64 / i as f64).clamp(0.0, 1.0),
        _ => 0.0,
    }
}

impl T2mRunner<'_> {
    /// One episode of `task` from `state` with `proposer`; returns it and the states the simulator
    /// visited (the initial state first).
    ///
    /// # Errors
    /// The proposer's errors (the model or server) and STAP's; everything the LLM answers is an
    /// outcome, not an error.
    pub fn run(
        &self,
        task: &Task,
        state: &TableState,
        scene_seed: u64,
        proposer: &mut dyn Proposer,
    ) -> Result<(T2mEpisode, Vec<TableState>)> {
        self.config.check()?;
        let start = Instant::now();
        let instruction = task
            .instruction
            .clone()
            .ok_or_else(|| LanguageError::InvalidConfig {
                field: "task",
                value: task.name.clone(),
                reason: "is not a Text2Motion task (it has no instruction)".into(),
            })?;
        let scene = Scene {
            objects: objects(state),
            relations: describe(state),
            instruction: instruction.clone(),
        };
        let truth = true_goal(task);
        let oracle_initial = oracle_steps(state, &truth, 12)?;
        let mut feasibility = Feasibility::new(
            self.library,
            self.config.stap,
            self.table,
            state,
            scene_seed,
        );
        feasibility.hand_check = self.config.hand_check;
        let mut ep = T2mEpisode {
            task: task.name.clone(),
            scene_seed,
            method: self.config.method,
            proposer: proposer.name(),
            instruction,
            goal: None,
            planned: None,
            decisions: Vec::new(),
            plan: Vec::new(),
            executed: Vec::new(),
            outcome: Outcome::PlanningFailure,
            success: false,
            subgoal_completion: 0.0,
            by_shooting: false,
            greedy_steps: 0,
            llm: LlmUsage::default(),
            stap_calls: 0,
            stap_secs: 0.0,
            sim_secs: 0.0,
            total_secs: 0.0,
        };
        let visited = if self.config.method.plans_ahead() {
            self.plan_and_execute(
                task,
                state,
                &scene,
                scene_seed,
                proposer,
                &mut feasibility,
                &mut ep,
            )?
        } else {
            self.act_myopically(task, state, &scene, proposer, &mut feasibility, &mut ep)?
        };
        let final_state = visited.last().unwrap_or(state);
        ep.subgoal_completion = completion(oracle_initial, oracle_steps(final_state, &truth, 12)?);
        ep.llm = proposer.usage();
        ep.stap_calls += feasibility.calls;
        ep.stap_secs += feasibility.secs;
        ep.total_secs = start.elapsed().as_secs_f64();
        Ok((ep, visited))
    }

    #[allow(clippy::too_many_arguments)]
    fn plan_and_execute(
        &self,
        task: &Task,
        state: &TableState,
        scene: &Scene,
        scene_seed: u64,
        proposer: &mut dyn Proposer,
        feasibility: &mut Feasibility<'_>,
        ep: &mut T2mEpisode,
    ) -> Result<Vec<TableState>> {
        let goal = if self.config.method == Method::GreedyStop {
            None
        } else {
            Some(proposer.goal(scene)?)
        };
        let empty = Goal::default();
        let g = goal.as_ref().map_or(&empty, |p| &p.goal);
        // The stop-scoring ablation predicts no goal: its search ends at `stop`, and F_sat is unused.
        let planned = plan_ahead(&self.config, proposer, feasibility, scene, g)?;
        ep.goal = goal;
        let Some(lp) = planned.plan.clone() else {
            ep.planned = Some(planned);
            ep.outcome = Outcome::PlanningFailure;
            return Ok(vec![state.clone()]);
        };
        ep.planned = Some(planned);
        ep.plan = lp.skeleton.iter().map(ToString::to_string).collect();
        ep.by_shooting = lp.by_shooting;
        ep.greedy_steps = lp.greedy_steps;
        let runner = Runner {
            library: self.library,
            planner: self.config.stap,
            closed_loop: self.config.closed_loop,
            table: self.table,
        };
        let t = Instant::now();
        let first_secs = lp.plan.plan_secs;
        let (episode, visited) =
            runner.execute(task, state, &lp.skeleton, scene_seed, Some(lp.plan))?;
        let replan_secs = (episode.plan_secs - first_secs).max(0.0);
        ep.stap_calls += episode.plans.saturating_sub(1);
        ep.stap_secs += replan_secs;
        ep.sim_secs = (t.elapsed().as_secs_f64() - replan_secs).max(0.0);
        ep.executed = episode.steps;
        let final_state = visited.last().unwrap_or(state);
        ep.success = task.goal_reached(final_state)?;
        ep.outcome = if ep.success {
            Outcome::Success
        } else {
            Outcome::ExecutionFailure
        };
        Ok(visited)
    }

    /// SayCan-GS / InnerMono-GS: at each step the LLM proposes `K` skills, each is scored by its
    /// LLM probability (damped softmax, `stop` included) times the skill's value in the current
    /// state (the Q of its policy's action there, [`StapMethod::Greedy`]); OOD skills are dropped;
    /// the best is executed, until `stop` wins or `d_max` skills ran.
    fn act_myopically(
        &self,
        task: &Task,
        state: &TableState,
        scene: &Scene,
        proposer: &mut dyn Proposer,
        feasibility: &mut Feasibility<'_>,
        ep: &mut T2mEpisode,
    ) -> Result<Vec<TableState>> {
        let inner = self.config.method == Method::Innermono;
        let value = PlannerConfig {
            method: StapMethod::Greedy,
            ..PlannerConfig::default()
        };
        let mut visited = vec![state.clone()];
        let mut history: Vec<HistoryStep> = Vec::new();
        let mut stopped = false;
        for _ in 0..self.config.max_depth {
            let proposed = proposer.skills(scene, None, &history, self.config.k)?;
            let mut texts: Vec<String> = proposed.items.iter().map(ToString::to_string).collect();
            texts.push(STOP.to_string());
            let llm = damped_softmax(
                &proposer.score(scene, None, &history, &texts)?,
                self.config.beta,
            );
            let current = visited.last().unwrap_or(state);
            let seed = feasibility.seed.wrapping_add(history.len() as u64 + 1);
            let mut here = Feasibility::new(self.library, value, self.table, current, seed);
            here.hand_check = self.config.hand_check;
            let mut considered = Vec::new();
            let mut actions = Vec::new();
            for (i, call) in proposed.items.iter().enumerate() {
                let v = here.verify(std::slice::from_ref(call), None).ok();
                let (q, ood, invalid, a) = v.map_or((0.0, true, false, [0.0; 4]), |v| {
                    (
                        f64::from(v.plan.step_q[0]),
                        v.plan.ood[0],
                        v.invalid[0],
                        v.plan.actions[0],
                    )
                });
                considered.push(Considered {
                    calls: call.to_string(),
                    llm: llm[i],
                    feasibility: q,
                    ood,
                    invalid,
                    reaches_goal: false,
                });
                actions.push(a);
            }
            considered.push(stop_candidate(llm[texts.len() - 1]));
            feasibility.calls += here.calls;
            feasibility.secs += here.secs;
            let chosen = choose(&considered);
            let q = chosen.map(|i| considered[i].feasibility);
            ep.decisions
                .push(Iteration::new("act", &proposed, considered, chosen));
            let Some(i) = chosen.filter(|&i| i < proposed.items.len()) else {
                stopped = chosen.is_some();
                break;
            };
            let call = &proposed.items[i];
            let t = Instant::now();
            let r = execute(current, call, &actions[i].map(f64::from), &self.table);
            ep.sim_secs += t.elapsed().as_secs_f64();
            ep.executed.push(StepRecord {
                call: call.to_string(),
                action: actions[i],
                predicted_q: q.unwrap_or(0.0) as f32,
                success: r.success,
                failure: r.failure.as_ref().map(|f| f.kind().to_owned()),
            });
            ep.plan.push(call.to_string());
            history.push(HistoryStep {
                call: call.to_string(),
                relations: inner.then(|| describe(&r.state)),
            });
            visited.push(r.state);
        }
        let current = visited.last().unwrap_or(state);
        ep.success = stopped && task.goal_reached(current)?;
        ep.outcome = match (ep.success, stopped) {
            (true, _) => Outcome::Success,
            (false, true) => Outcome::ExecutionFailure,
            (false, false) => Outcome::PlanningFailure,
        };
        Ok(visited)
    }

    /// Episodes of `task` for scene seeds `seed..seed + instances`; `make` builds the proposer of
    /// each (the scripted one needs the scene); `progress` after each.
    ///
    /// # Errors
    /// As [`Self::run`] and the sampler.
    pub fn evaluate<'m>(
        &self,
        task: &Task,
        instances: usize,
        seed: u64,
        make: &mut dyn FnMut(&TableState) -> Result<Box<dyn Proposer + 'm>>,
        progress: &mut dyn FnMut(&T2mEpisode),
    ) -> Result<T2mReport> {
        let mut episodes = Vec::with_capacity(instances);
        for i in 0..instances {
            let scene_seed = seed.wrapping_add(i as u64);
            let state = sample_instance(task, scene_seed, &self.table)?;
            let mut proposer = make(&state)?;
            let (ep, _) = self.run(task, &state, scene_seed, proposer.as_mut())?;
            progress(&ep);
            episodes.push(ep);
        }
        Ok(T2mReport::of(task, self.config, episodes))
    }
}

/// A task's figures over its episodes.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct T2mReport {
    /// The task.
    pub task: String,
    /// The settings.
    pub config: T2mConfig,
    /// Successes.
    pub success: Rate,
    /// Planning failures.
    pub planning_failures: usize,
    /// Execution failures.
    pub execution_failures: usize,
    /// Mean subgoal completion.
    pub mean_subgoal_completion: f64,
    /// Mean LLM generation calls per episode.
    pub mean_generate_calls: f64,
    /// Mean generated tokens per episode.
    pub mean_generated_tokens: f64,
    /// Mean LLM seconds per episode.
    pub mean_llm_secs: f64,
    /// Mean STAP seconds per episode.
    pub mean_stap_secs: f64,
    /// Mean simulator seconds per episode.
    pub mean_sim_secs: f64,
    /// Mean wall-clock seconds per episode.
    pub mean_total_secs: f64,
    /// The episodes.
    pub episodes: Vec<T2mEpisode>,
}

impl T2mReport {
    /// The figures of `episodes`.
    pub fn of(task: &Task, config: T2mConfig, episodes: Vec<T2mEpisode>) -> Self {
        let n = episodes.len().max(1) as f64;
        let mean = |f: &dyn Fn(&T2mEpisode) -> f64| episodes.iter().map(f).sum::<f64>() / n;
        Self {
            task: task.name.clone(),
            config,
            success: Rate::new(
                episodes.iter().filter(|e| e.success).count(),
                episodes.len(),
            ),
            planning_failures: episodes
                .iter()
                .filter(|e| e.outcome == Outcome::PlanningFailure)
                .count(),
            execution_failures: episodes
                .iter()
                .filter(|e| e.outcome == Outcome::ExecutionFailure)
                .count(),
            mean_subgoal_completion: mean(&|e| e.subgoal_completion),
            mean_generate_calls: mean(&|e| e.llm.generate_calls as f64),
            mean_generated_tokens: mean(&|e| e.llm.generated_tokens as f64),
            mean_llm_secs: mean(&|e| e.llm.secs),
            mean_stap_secs: mean(&|e| e.stap_secs),
            mean_sim_secs: mean(&|e| e.sim_secs),
            mean_total_secs: mean(&|e| e.total_secs),
            episodes,
        }
    }
}
