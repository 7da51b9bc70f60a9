//! The oracle: how many sampled task instances a plan with searched primitive parameters solves in
//! simulation (an upper-level check of the tasks and the primitives, not a learned planner).
//!
//! - The plan ([`oracle_plan`]): a STAP task's skeleton; for a Text2Motion task one built from its goal and
//!   the scene: the goal conjunction needing the fewest steps, boxes outside the workspace pulled in with
//!   the hook (`pick(hook)`, `pull(..)` for each, `place(hook, table)`), then `pick` / `place(.., rack)`
//!   for each box; for `under(x, rack)` the boxes in front of the rack moved onto the table, then
//!   `pick(hook)`, `push(x, hook, rack)`.
//!   A Text2Motion task gets one plan per goal conjunction, tried in turn (fewest steps first) within
//!   the instance's budget.
//! - The parameters: a depth-first search over the plan's steps. At each step it draws candidate actions
//!   (pick: uniform over the object's [`grasp_region`](super::held::grasp_region); place: the target's
//!   footprint, 0-1.5 cm above it, any yaw; pull and push: uniform, redrawn (at most 100 times, without
//!   simulating) while the hook would come down on a box or never meet the target along its motion),
//!   executes each in simulation, and
//!   descends from each success; after [`OracleConfig::branch`] successes without a solution below, it
//!   backtracks. Each instance has a budget of [`OracleConfig::max_executions`] primitive executions.
//! - Solved: every step succeeded and, for a Text2Motion task, the goal holds at the end.
//!
//! Instance `i` of a run with seed `S` samples its scene with seed `S + i` and searches with
//! `derive_seed(S + i, 11)`: the figures are deterministic in `S`.

use rand::Rng;
use serde::{Deserialize, Serialize};

use super::held::{PickProposal, propose_pick};
use super::predicates::{infront, inworkspace};
use super::primitive::tool_hook_poses;
use super::sampler::{SamplerConfig, sample_scene};
use super::state::{ObjectKind, TableState};
use super::tasks::Task;
use super::{Primitive, TableConfig, execute, parse_plan};
use crate::{EnvError, Result};

/// Oracle settings (serde; documented defaults).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OracleConfig {
    /// Candidate actions per pick or place step and search node (30).
    pub tries_pick_place: usize,
    /// Candidate actions per pull or push step and search node (150; filtered uniform tool actions
    /// succeed a few per cent of the time).
    pub tries_tool: usize,
    /// Successes per step and node to descend from before backtracking (2).
    pub branch: usize,
    /// Most primitive executions per instance (500: 100 instances of all 16 tasks in about 10 min on
    /// one core).
    pub max_executions: usize,
}

impl Default for OracleConfig {
    fn default() -> Self {
        Self {
            tries_pick_place: 30,
            tries_tool: 150,
            branch: 2,
            max_executions: 500,
        }
    }
}

/// The result of the oracle on one instance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OracleOutcome {
    /// Whether the plan was executed to the end (and reached the goal, for Text2Motion tasks).
    pub solved: bool,
    /// The plan.
    pub plan: Vec<String>,
    /// The actions of the solution (empty when unsolved).
    pub actions: Vec<[f64; 4]>,
    /// Primitive executions spent.
    pub executions: usize,
    /// The most plan steps any branch completed.
    pub deepest_step: usize,
}

/// The plan the oracle executes on `state` for `task` (see the module docs).
///
/// # Errors
/// [`EnvError::InvalidSpec`] for a malformed skeleton, or a goal the builder cannot plan for (a
/// proposition other than `on(x, rack)` / `under(x, rack)`, or no hook when one is needed).
pub fn oracle_plan(task: &Task, state: &TableState) -> Result<Vec<Primitive>> {
    let mut plans = oracle_plans(task, state)?;
    Ok(plans.swap_remove(0))
}

/// The plans the oracle tries in turn: a STAP task's skeleton; for a Text2Motion task one per goal
/// conjunction (distinct plans, fewest steps first).
///
/// # Errors
/// As [`oracle_plan`].
pub fn oracle_plans(task: &Task, state: &TableState) -> Result<Vec<Vec<Primitive>>> {
    if !task.skeleton.is_empty() {
        return Ok(vec![parse_plan(&task.skeleton.join(" "))?]);
    }
    let bad = |what: &str, reason: &str| EnvError::InvalidSpec {
        what: what.to_owned(),
        reason: reason.to_owned(),
    };
    let mut plans: Vec<Vec<String>> = Vec::new();
    for conj in &task.goal {
        let mut far = Vec::new();
        let mut near = Vec::new();
        let mut pushes = Vec::new();
        for p in conj {
            let (name, args) = super::predicates::parse_proposition(p)?;
            match (name.as_str(), args.as_slice()) {
                ("on", [x, t]) if t == "rack" => {
                    let o = state.object(x).ok_or_else(|| bad(p, "unknown object"))?;
                    if inworkspace(o) {
                        near.push(x.clone());
                    } else {
                        far.push(x.clone());
                    }
                }
                ("under", [x, r]) if r == "rack" => pushes.push(x.clone()),
                _ => {
                    return Err(bad(
                        p,
                        "the oracle plans only on(x, rack) and under(x, rack)",
                    ));
                }
            }
        }
        let mut steps = Vec::new();
        if !far.is_empty() {
            steps.push("pick(hook)".to_owned());
            steps.extend(far.iter().map(|x| format!("pull({x}, hook)")));
            steps.push("place(hook, table)".to_owned());
        }
        for x in near.iter().chain(&far) {
            steps.push(format!("pick({x})"));
            steps.push(format!("place({x}, rack)"));
        }
        if !pushes.is_empty() {
            let rack = state
                .object("rack")
                .ok_or_else(|| bad("rack", "no rack to push under"))?;
            for o in &state.objects {
                if o.kind == ObjectKind::Box && !pushes.contains(&o.name) && infront(o, rack) {
                    steps.push(format!("pick({})", o.name));
                    steps.push(format!("place({}, table)", o.name));
                }
            }
            steps.push("pick(hook)".to_owned());
            steps.extend(pushes.iter().map(|x| format!("push({x}, hook, rack)")));
        }
        if !plans.contains(&steps) {
            plans.push(steps);
        }
    }
    if plans.is_empty() {
        return Err(bad(
            &task.name,
            "the task has neither a skeleton nor a goal",
        ));
    }
    // Stable: equally long plans keep the goal's order.
    plans.sort_by_key(Vec::len);
    plans
        .iter()
        .map(|steps| {
            if steps.iter().any(|s| s.contains("hook")) && state.object("hook").is_none() {
                return Err(bad(
                    &task.name,
                    "the plan needs the hook, which is not in the scene",
                ));
            }
            parse_plan(&steps.join(" "))
        })
        .collect()
}

struct Search<'a, R> {
    task: &'a Task,
    plan: Vec<Primitive>,
    config: &'a OracleConfig,
    table: &'a TableConfig,
    rng: R,
    actions: Vec<[f64; 4]>,
    executions: usize,
    deepest: usize,
}

impl<R: Rng> Search<'_, R> {
    fn propose(&mut self, step: &Primitive, state: &TableState) -> [f64; 4] {
        let rng = &mut self.rng;
        match step {
            Primitive::Pick { obj } => match state.object(obj) {
                Some(o) => propose_pick(o, PickProposal::GraspRegion, rng),
                None => [0.0; 4],
            },
            Primitive::Place { target, .. } => {
                let spread = if target == "table" { 1.0 } else { 0.7 };
                [
                    rng.random_range(-spread..spread),
                    rng.random_range(-spread..spread),
                    rng.random_range(-1.0..-0.7),
                    rng.random_range(-1.0..1.0),
                ]
            }
            Primitive::Pull { obj, .. } | Primitive::Push { obj, .. } => {
                // Uniform, filtered: the hook must not come down on a box, and must meet the target
                // somewhere along its motion (else the step cannot succeed). At most 100 draws.
                let mut a = [0.0; 4];
                for _ in 0..100 {
                    a = [0; 4].map(|_| rng.random_range(-1.0..1.0));
                    if tool_may_work(state, step, obj, &a, self.table) {
                        break;
                    }
                }
                a
            }
        }
    }

    fn run(&mut self, state: &TableState, i: usize) -> Result<bool> {
        let plan = std::mem::take(&mut self.plan);
        let out = self.run_in(&plan, state, i);
        self.plan = plan;
        out
    }

    fn run_in(&mut self, plan: &[Primitive], state: &TableState, i: usize) -> Result<bool> {
        self.deepest = self.deepest.max(i);
        let Some(step) = plan.get(i) else {
            return if self.task.goal.is_empty() {
                Ok(true)
            } else {
                self.task.goal_reached(state)
            };
        };
        let tries = match step {
            Primitive::Pick { .. } | Primitive::Place { .. } => self.config.tries_pick_place,
            Primitive::Pull { .. } | Primitive::Push { .. } => self.config.tries_tool,
        };
        let mut successes = 0;
        for _ in 0..tries {
            if self.executions >= self.config.max_executions {
                return Ok(false);
            }
            let action = self.propose(step, state);
            self.executions += 1;
            let r = execute(state, step, &action, self.table);
            if !r.success {
                continue;
            }
            self.actions.push(action);
            if self.run_in(plan, &r.state, i + 1)? {
                return Ok(true);
            }
            self.actions.pop();
            successes += 1;
            if successes >= self.config.branch {
                return Ok(false);
            }
        }
        Ok(false)
    }
}

/// Runs the oracle on one scene of `task` with the search seeded by `seed`.
///
/// # Errors
/// As [`oracle_plan`]; [`EnvError::InvalidSpec`] for goal propositions naming unknown objects.
pub fn solve(
    task: &Task,
    state: &TableState,
    seed: u64,
    config: &OracleConfig,
    table: &TableConfig,
) -> Result<OracleOutcome> {
    let plans = oracle_plans(task, state)?;
    let mut search = Search {
        task,
        plan: Vec::new(),
        config,
        table,
        rng: vigil_core::rng::seeded(seed),
        actions: Vec::new(),
        executions: 0,
        deepest: 0,
    };
    let mut solved_plan = None;
    for plan in &plans {
        search.plan.clone_from(plan);
        search.actions.clear();
        if search.run(state, 0)? {
            solved_plan = Some(plan);
            break;
        }
        if search.executions >= config.max_executions {
            break;
        }
    }
    let shown = solved_plan.unwrap_or(&plans[0]);
    Ok(OracleOutcome {
        solved: solved_plan.is_some(),
        plan: shown.iter().map(ToString::to_string).collect(),
        actions: if solved_plan.is_some() {
            search.actions
        } else {
            Vec::new()
        },
        executions: search.executions,
        deepest_step: search.deepest,
    })
}

/// A cheap geometric filter for a tool action: at the reach point the hook's parts overlap no box, and at
/// some point of its motion (5 samples) they overlap the target's footprint.
fn tool_may_work(
    state: &TableState,
    step: &Primitive,
    target: &str,
    action: &[f64; 4],
    table: &TableConfig,
) -> bool {
    let (Some((reach, end)), Some(hook), Some(obj)) = (
        tool_hook_poses(state, step, action, table),
        state.held().and_then(|h| state.object(h)),
        state.object(target),
    ) else {
        return true;
    };
    let at = |t: f64| {
        let mut h = hook.clone();
        h.pose.position =
            [0, 1, 2].map(|k| reach.position[k] + t * (end.position[k] - reach.position[k]));
        h.pose.rotation = reach.rotation;
        h.part_footprints()
    };
    let lands_on_box = at(0.0).iter().any(|p| {
        state
            .objects
            .iter()
            .filter(|o| o.kind == ObjectKind::Box)
            .any(|o| rects_overlap(p, &o.footprint()))
    });
    let target_fp = obj.footprint();
    let meets = [0.2, 0.4, 0.6, 0.8, 1.0]
        .iter()
        .any(|t| at(*t).iter().any(|p| rects_overlap(p, &target_fp)));
    !lands_on_box && meets
}

fn rects_overlap(a: &[[f64; 2]; 4], b: &[[f64; 2]; 4]) -> bool {
    super::state::rect_distance(a, b) == 0.0
}

/// The oracle's figures for one task over `scenes` instances.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskOracleReport {
    /// The task.
    pub task: String,
    /// Instances run.
    pub scenes: usize,
    /// Instances solved.
    pub solved: usize,
    /// `solved / scenes`.
    pub success_rate: f64,
    /// Mean primitive executions per instance.
    pub mean_executions: f64,
    /// How many unsolved instances got no further than each plan step (index = step; the last index,
    /// the plan's length, counts instances whose every step succeeded but whose goal did not hold).
    pub stuck_at_step: Vec<usize>,
    /// The plan of instance 0.
    pub plan: Vec<String>,
}

/// Runs the oracle on instances `0..scenes` of `task` (scene seed `seed + i`, search seed
/// `derive_seed(seed + i, 11)`); `progress` is called after each instance.
///
/// # Errors
/// [`EnvError::Unsatisfiable`] when a scene cannot be sampled; as [`solve`].
pub fn evaluate_task(
    task: &Task,
    scenes: usize,
    seed: u64,
    config: &OracleConfig,
    table: &TableConfig,
    progress: &mut dyn FnMut(),
) -> Result<TaskOracleReport> {
    let mut solved = 0;
    let mut executions = 0;
    let mut stuck: Vec<usize> = Vec::new();
    let mut plan0 = Vec::new();
    for i in 0..scenes {
        let scene_seed = seed.wrapping_add(i as u64);
        let state = sample_scene(
            &task.initial,
            &task.objects,
            scene_seed,
            &SamplerConfig::default(),
            table,
        )?;
        let out = solve(
            task,
            &state,
            vigil_core::rng::derive_seed(scene_seed, 11),
            config,
            table,
        )?;
        if i == 0 {
            plan0.clone_from(&out.plan);
        }
        executions += out.executions;
        if out.solved {
            solved += 1;
        } else {
            if stuck.len() <= out.plan.len() {
                stuck.resize(out.plan.len() + 1, 0);
            }
            if let Some(s) = stuck.get_mut(out.deepest_step) {
                *s += 1;
            }
        }
        progress();
    }
    let n = scenes.max(1) as f64;
    Ok(TaskOracleReport {
        task: task.name.clone(),
        scenes,
        solved,
        success_rate: solved as f64 / n,
        mean_executions: executions as f64 / n,
        stuck_at_step: stuck,
        plan: plan0,
    })
}
