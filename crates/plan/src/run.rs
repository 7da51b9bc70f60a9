//! Planning and executing task instances in the simulator ([`Runner`]): one episode
//! ([`Runner::run_episode`]), open or closed loop, and a task's figures over many instances
//! ([`Runner::evaluate`]).
//!
//! - **Open loop**: plan the whole skeleton from the true initial state, execute the actions in turn,
//!   stop at the first failed step.
//! - **Closed loop** (beyond the thesis): after each successful step, observe the true state and
//!   re-plan the remaining steps from it, warm-started from the previous plan's remaining actions.
//! - **Outcome**: `success` when every step succeeded (and, for a Text2Motion task, its goal holds);
//!   a failure is a `planning-failure` when the plan's predicted success was below
//!   [`FEASIBLE_PREDICTION`] (the planner itself found nothing it believed in) and an
//!   `execution-failure` otherwise.
//!
//! Instance `i` of a run with seed `S` samples its scene with seed `S + i` (as `vigil table oracle`
//! does) and plans with the stream `seeded(derive_seed(S + i, 21))`.

use serde::{Deserialize, Serialize};
use vigil_core::rng::{derive_seed, seeded};
use vigil_envs::table::sampler::{SamplerConfig, sample_scene};
use vigil_envs::table::tasks::Task;
use vigil_envs::table::{Primitive, TableConfig, TableState, execute, parse_plan};
use vigil_skills::eval::Rate;

use crate::Result;
use crate::library::SkillLibrary;
use crate::objective::Problem;
use crate::planner::{Plan, PlannerConfig};
use crate::tamp::{Atom, SymbolicDomain, parse_atom};

/// A failed episode whose plan predicted less than this counts as a planning failure.
pub const FEASIBLE_PREDICTION: f32 = 0.5;

/// How an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Outcome {
    /// Every step succeeded (and the goal holds).
    Success,
    /// Failed, and the plan predicted less than [`FEASIBLE_PREDICTION`].
    PlanningFailure,
    /// Failed, though the plan predicted at least [`FEASIBLE_PREDICTION`].
    ExecutionFailure,
}

impl Outcome {
    /// `success`, `planning-failure` or `execution-failure`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Success => "success",
            Self::PlanningFailure => "planning-failure",
            Self::ExecutionFailure => "execution-failure",
        }
    }
}

/// One executed step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepRecord {
    /// The call, e.g. `pick(hook)`.
    pub call: String,
    /// The action executed.
    pub action: [f32; 4],
    /// The step score the (last) plan predicted for it.
    pub predicted_q: f32,
    /// Whether the simulator's primitive succeeded.
    pub success: bool,
    /// The failure kind, when it failed.
    pub failure: Option<String>,
}

/// One planned and executed instance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Episode {
    /// The task.
    pub task: String,
    /// The scene seed.
    pub scene_seed: u64,
    /// The first plan (from the initial state).
    pub plan: Plan,
    /// The first plan's predicted success.
    pub predicted_success: f32,
    /// The executed steps (up to the first failure).
    pub steps: Vec<StepRecord>,
    /// Whether the task succeeded.
    pub success: bool,
    /// How it ended.
    pub outcome: Outcome,
    /// Plans made (1 open loop; up to `T` closed loop).
    pub plans: usize,
    /// Total planning time, seconds.
    pub plan_secs: f64,
}

/// What plans and executes episodes: the models, the planner, open or closed loop, the simulator.
#[derive(Debug, Clone, Copy)]
pub struct Runner<'a> {
    /// The skill models.
    pub library: &'a SkillLibrary,
    /// The planner.
    pub planner: PlannerConfig,
    /// Re-plan after each executed step.
    pub closed_loop: bool,
    /// The simulator's config.
    pub table: TableConfig,
}

impl Runner<'_> {
    /// Plans and executes `skeleton` from `state`; returns the episode and the states it visited
    /// (the initial state first).
    ///
    /// # Errors
    /// As [`Problem::new`] and the planner.
    pub fn run_episode(
        &self,
        task: &Task,
        state: &TableState,
        skeleton: &[Primitive],
        scene_seed: u64,
    ) -> Result<(Episode, Vec<TableState>)> {
        self.execute(task, state, skeleton, scene_seed, None)
    }

    /// TAMP: up to `max_skeletons` skeletons reaching `goal` from the scene's symbolic state
    /// ([`SymbolicDomain::skeletons`], at most `max_depth` steps), each planned with STAP; the one
    /// with the highest predicted success is executed (open or closed loop as configured). Success
    /// also needs every goal atom to hold in the final scene.
    ///
    /// # Errors
    /// [`crate::PlanError::Pddl`] for a bad goal; as [`Self::run_episode`].
    pub fn tamp(
        &self,
        task: &Task,
        state: &TableState,
        goal: &[Atom],
        max_skeletons: usize,
        max_depth: usize,
        scene_seed: u64,
    ) -> Result<(TampEpisode, Vec<TableState>)> {
        let start = std::time::Instant::now();
        let domain = SymbolicDomain::table()?;
        let symbolic = domain.observe(state)?;
        let skeletons = domain.skeletons(state, &symbolic, goal, max_skeletons, max_depth)?;
        let symbolic_secs = start.elapsed().as_secs_f64();
        let built = self.planner.build()?;
        let mut candidates = Vec::with_capacity(skeletons.len());
        for (k, sk) in skeletons.iter().enumerate() {
            let problem = Problem::new(
                self.library,
                state,
                sk,
                self.planner.step_score(),
                &self.table,
            )?;
            let mut rng = seeded(derive_seed(scene_seed, 31 + k as u64));
            candidates.push(built.plan(&problem, &mut rng)?);
        }
        let chosen = (0..candidates.len()).max_by(|&a, &b| {
            candidates[a]
                .predicted_success
                .total_cmp(&candidates[b].predicted_success)
                .then(b.cmp(&a))
        });
        let plan_secs: f64 = candidates.iter().map(|p| p.plan_secs).sum();
        let (episode, visited) = match chosen {
            Some(c) => {
                let (mut ep, visited) = self.execute(
                    task,
                    state,
                    &skeletons[c],
                    scene_seed,
                    Some(candidates[c].clone()),
                )?;
                let final_state = visited.last().unwrap_or(state);
                if ep.success && !goal_holds(final_state, goal)? {
                    ep.success = false;
                    ep.outcome = if ep.predicted_success < FEASIBLE_PREDICTION {
                        Outcome::PlanningFailure
                    } else {
                        Outcome::ExecutionFailure
                    };
                }
                (Some(ep), visited)
            }
            None => (None, vec![state.clone()]),
        };
        Ok((
            TampEpisode {
                goal: goal.iter().map(atom_text).collect(),
                skeletons: skeletons
                    .iter()
                    .map(|s| s.iter().map(ToString::to_string).collect())
                    .collect(),
                predicted: candidates.iter().map(|p| p.predicted_success).collect(),
                chosen,
                success: episode.as_ref().is_some_and(|e| e.success),
                episode,
                symbolic_secs,
                plan_secs,
            },
            visited,
        ))
    }

    /// TAMP over instances `0..instances` of `task` (scene seeds `seed + i`), each with its default
    /// goal ([`default_goal`]) unless `goal` is given; `progress` after each.
    ///
    /// # Errors
    /// As [`Self::tamp`] and [`sample_instance`].
    #[allow(clippy::too_many_arguments)]
    pub fn tamp_evaluate(
        &self,
        task: &Task,
        goal: Option<&[Atom]>,
        max_skeletons: usize,
        max_depth: usize,
        instances: usize,
        seed: u64,
        progress: &mut dyn FnMut(&TampEpisode),
    ) -> Result<TampReport> {
        let mut episodes = Vec::with_capacity(instances);
        for i in 0..instances {
            let scene_seed = seed.wrapping_add(i as u64);
            let state = sample_instance(task, scene_seed, &self.table)?;
            let g = match goal {
                Some(g) => g.to_vec(),
                None => default_goal(task, &state)?,
            };
            let (ep, _) = self.tamp(task, &state, &g, max_skeletons, max_depth, scene_seed)?;
            progress(&ep);
            episodes.push(ep);
        }
        let n = episodes.len().max(1) as f64;
        Ok(TampReport {
            task: task.name.clone(),
            planner: self.planner.resolved(),
            closed_loop: self.closed_loop,
            max_skeletons,
            success: Rate::new(
                episodes.iter().filter(|e| e.success).count(),
                episodes.len(),
            ),
            mean_skeletons: episodes
                .iter()
                .map(|e| e.skeletons.len() as f64)
                .sum::<f64>()
                / n,
            chose_shortest: episodes.iter().filter(|e| e.chosen == Some(0)).count(),
            mean_secs: episodes
                .iter()
                .map(|e| e.symbolic_secs + e.plan_secs)
                .sum::<f64>()
                / n,
            episodes,
        })
    }

    /// Plans (unless `first` is the plan already made for `state`) and executes `skeleton`, open or
    /// closed loop (closed: the rest of the skeleton is re-planned from each observed state, warm
    /// started from the previous plan). Returns the episode and the states visited (the initial
    /// state first).
    ///
    /// # Errors
    /// As [`Problem::new`] and the planner.
    pub fn execute(
        &self,
        task: &Task,
        state: &TableState,
        skeleton: &[Primitive],
        scene_seed: u64,
        first: Option<Plan>,
    ) -> Result<(Episode, Vec<TableState>)> {
        let (library, planner, closed_loop, table) =
            (self.library, &self.planner, self.closed_loop, &self.table);
        let built = planner.build()?;
        let mut rng = seeded(derive_seed(scene_seed, 21));
        let first = if let Some(p) = first {
            p
        } else {
            let problem = Problem::new(library, state, skeleton, planner.step_score(), table)?;
            built.plan(&problem, &mut rng)?
        };
        let mut plan = first.clone();
        let mut plan_offset = 0; // skeleton index of `plan`'s step 0
        let (mut plans, mut plan_secs) = (1, first.plan_secs);
        let mut current = state.clone();
        let mut visited = vec![current.clone()];
        let mut steps = Vec::with_capacity(skeleton.len());
        let mut all_ok = true;
        for (t, call) in skeleton.iter().enumerate() {
            if closed_loop && t > 0 {
                let rest = &skeleton[t..];
                let warm = plan.actions[t - plan_offset..].to_vec();
                let p = Problem::new(library, &current, rest, planner.step_score(), table)?
                    .with_warm_start(warm);
                plan = built.plan(&p, &mut rng)?;
                plan_offset = t;
                plans += 1;
                plan_secs += plan.plan_secs;
            }
            let k = t - plan_offset;
            let action = plan.actions[k];
            let r = execute(&current, call, &action.map(f64::from), table);
            steps.push(StepRecord {
                call: call.to_string(),
                action,
                predicted_q: plan.step_q[k],
                success: r.success,
                failure: r.failure.as_ref().map(|f| f.kind().to_owned()),
            });
            current = r.state;
            visited.push(current.clone());
            if !r.success {
                all_ok = false;
                break;
            }
        }
        let success = all_ok && (task.goal.is_empty() || task.goal_reached(&current)?);
        let outcome = if success {
            Outcome::Success
        } else if first.predicted_success < FEASIBLE_PREDICTION {
            Outcome::PlanningFailure
        } else {
            Outcome::ExecutionFailure
        };
        Ok((
            Episode {
                task: task.name.clone(),
                scene_seed,
                predicted_success: first.predicted_success,
                plan: first,
                steps,
                success,
                outcome,
                plans,
                plan_secs,
            },
            visited,
        ))
    }

    /// Runs instances `0..instances` of `task` (scene seeds `seed + i`); `progress` after each.
    ///
    /// # Errors
    /// As [`Self::run_episode`] and [`sample_instance`].
    pub fn evaluate(
        &self,
        task: &Task,
        skeleton: &[Primitive],
        instances: usize,
        seed: u64,
        progress: &mut dyn FnMut(&Episode),
    ) -> Result<TaskReport> {
        let (planner, closed_loop, table) = (&self.planner, self.closed_loop, &self.table);
        let mut episodes = Vec::with_capacity(instances);
        for i in 0..instances {
            let scene_seed = seed.wrapping_add(i as u64);
            let state = sample_instance(task, scene_seed, table)?;
            let (ep, _) = self.run_episode(task, &state, skeleton, scene_seed)?;
            progress(&ep);
            episodes.push(ep);
        }
        let n = episodes.len().max(1) as f64;
        let count = |o: Outcome| episodes.iter().filter(|e| e.outcome == o).count();
        let mut secs: Vec<f64> = episodes.iter().map(|e| e.plan_secs).collect();
        secs.sort_by(f64::total_cmp);
        let median = if secs.is_empty() {
            0.0
        } else if secs.len() % 2 == 1 {
            secs[secs.len() / 2]
        } else {
            f64::midpoint(secs[secs.len() / 2 - 1], secs[secs.len() / 2])
        };
        Ok(TaskReport {
            task: task.name.clone(),
            planner: planner.resolved(),
            closed_loop,
            success: Rate::new(count(Outcome::Success), episodes.len()),
            planning_failures: count(Outcome::PlanningFailure),
            execution_failures: count(Outcome::ExecutionFailure),
            mean_predicted_success: episodes
                .iter()
                .map(|e| f64::from(e.predicted_success))
                .sum::<f64>()
                / n,
            mean_steps_completed: episodes
                .iter()
                .map(|e| {
                    e.steps.iter().filter(|s| s.success).count() as f64
                        / skeleton.len().max(1) as f64
                })
                .sum::<f64>()
                / n,
            median_plan_secs: median,
            mean_plan_secs: secs.iter().sum::<f64>() / n,
            episodes,
        })
    }
}

/// One TAMP instance: the skeletons found, STAP's prediction for each, the one executed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TampEpisode {
    /// The goal atoms.
    pub goal: Vec<String>,
    /// The skeletons the symbolic search found, shortest first.
    pub skeletons: Vec<Vec<String>>,
    /// STAP's predicted success of each.
    pub predicted: Vec<f32>,
    /// The index of the executed skeleton (`None`: the search found none).
    pub chosen: Option<usize>,
    /// Whether every step succeeded and the goal holds at the end.
    pub success: bool,
    /// The executed episode.
    pub episode: Option<Episode>,
    /// Symbolic search time, seconds.
    pub symbolic_secs: f64,
    /// STAP planning time over all skeletons, seconds.
    pub plan_secs: f64,
}

/// TAMP's figures for one task over many instances.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TampReport {
    /// The task.
    pub task: String,
    /// The STAP planner used for every skeleton.
    pub planner: PlannerConfig,
    /// Closed-loop execution.
    pub closed_loop: bool,
    /// Most skeletons planned per instance.
    pub max_skeletons: usize,
    /// Task success (all steps and the goal), with its 95 % interval.
    pub success: Rate,
    /// Mean skeletons found per instance.
    pub mean_skeletons: f64,
    /// Instances whose executed skeleton was the shortest (the first found).
    pub chose_shortest: usize,
    /// Mean symbolic search + STAP planning time per instance, seconds.
    pub mean_secs: f64,
    /// Every instance.
    pub episodes: Vec<TampEpisode>,
}

/// `on(red_box, rack)` of an atom.
pub fn atom_text(a: &Atom) -> String {
    format!("{}({})", a.0, a.1.join(", "))
}

/// Whether every atom of `goal` holds in `state` (the simulator's predicates).
///
/// # Errors
/// [`crate::PlanError::Env`] for an unknown predicate or object.
pub fn goal_holds(state: &TableState, goal: &[Atom]) -> Result<bool> {
    for a in goal {
        if !vigil_envs::table::predicates::holds(state, &atom_text(a))? {
            return Ok(false);
        }
    }
    Ok(true)
}

/// The default TAMP goal of `task`: a Text2Motion task's first goal conjunction, or what a STAP
/// task's skeleton achieves symbolically from `state` ([`SymbolicDomain::achieved`]).
///
/// # Errors
/// As [`SymbolicDomain::achieved`] and [`crate::tamp::parse_atom`].
pub fn default_goal(task: &Task, state: &TableState) -> Result<Vec<Atom>> {
    if let Some(first) = task.goal.first() {
        return first.iter().map(|g| parse_atom(g)).collect();
    }
    let domain = SymbolicDomain::table()?;
    let start = domain.observe(state)?;
    domain.achieved(state, &start, &skeleton_of(task, None)?)
}

/// The skeleton of `task`: its own (STAP) or `text` parsed.
///
/// # Errors
/// [`crate::PlanError::Skeleton`] when the task has no skeleton and none is given, or the text does
/// not parse.
pub fn skeleton_of(task: &Task, text: Option<&str>) -> Result<Vec<Primitive>> {
    match text {
        Some(t) => Ok(parse_plan(t)?),
        None if task.skeleton.is_empty() => Err(crate::PlanError::Skeleton {
            step: 0,
            call: String::new(),
            reason: format!(
                "task `{}` has no skeleton (a Text2Motion task): give one with --skeleton",
                task.name
            ),
        }),
        None => Ok(parse_plan(&task.skeleton.join(" "))?),
    }
}

/// Samples instance `scene_seed` of `task`.
///
/// # Errors
/// As [`sample_scene`].
pub fn sample_instance(task: &Task, scene_seed: u64, table: &TableConfig) -> Result<TableState> {
    Ok(sample_scene(
        &task.initial,
        &task.objects,
        scene_seed,
        &SamplerConfig::default(),
        table,
    )?)
}

/// A task's figures for one planner over many instances.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskReport {
    /// The task.
    pub task: String,
    /// The resolved planner config.
    pub planner: PlannerConfig,
    /// Closed-loop re-planning.
    pub closed_loop: bool,
    /// Task success over the instances, with its 95 % interval.
    pub success: Rate,
    /// Failures the planner predicted (plan below [`FEASIBLE_PREDICTION`]).
    pub planning_failures: usize,
    /// Failures of plans predicted feasible.
    pub execution_failures: usize,
    /// Mean predicted success of the first plans.
    pub mean_predicted_success: f64,
    /// Mean over instances of the share of steps that succeeded (sub-goal completion).
    pub mean_steps_completed: f64,
    /// Median planning time per instance, seconds.
    pub median_plan_secs: f64,
    /// Mean planning time per instance, seconds.
    pub mean_plan_secs: f64,
    /// Every episode.
    pub episodes: Vec<Episode>,
}

/// One bin of a reliability diagram: the episodes whose first plan predicted a success in
/// `[low, high)` (the last bin includes 1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CalibrationBin {
    /// Lower edge.
    pub low: f64,
    /// Upper edge.
    pub high: f64,
    /// Episodes in the bin.
    pub episodes: usize,
    /// Their mean predicted success.
    pub mean_predicted: f64,
    /// Their actual success rate.
    pub success_rate: f64,
}

/// The reliability diagram of `(predicted, succeeded)` pairs over `bins` equal bins of `[0, 1]`
/// (empty bins are left out).
pub fn calibration(pairs: &[(f64, bool)], bins: usize) -> Vec<CalibrationBin> {
    let bins = bins.max(1);
    let mut acc = vec![(0usize, 0.0f64, 0usize); bins];
    for &(p, ok) in pairs {
        let b = ((p.clamp(0.0, 1.0) * bins as f64) as usize).min(bins - 1);
        acc[b].0 += 1;
        acc[b].1 += p;
        acc[b].2 += usize::from(ok);
    }
    acc.iter()
        .enumerate()
        .filter(|(_, a)| a.0 > 0)
        .map(|(i, &(n, sum, ok))| CalibrationBin {
            low: i as f64 / bins as f64,
            high: (i + 1) as f64 / bins as f64,
            episodes: n,
            mean_predicted: sum / n as f64,
            success_rate: ok as f64 / n as f64,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn calibration_bins_predictions_and_counts_successes() {
        let pairs = [
            (0.05, false),
            (0.15, true),
            (0.95, true),
            (1.0, false),
            (0.5, true),
        ];
        let c = calibration(&pairs, 5);
        assert_eq!(c.len(), 3);
        assert_eq!((c[0].episodes, c[0].success_rate), (2, 0.5));
        assert!((c[0].mean_predicted - 0.1).abs() < 1e-12);
        assert_eq!((c[1].low, c[1].episodes), (0.4, 1));
        assert_eq!((c[2].high, c[2].episodes, c[2].success_rate), (1.0, 2, 0.5));
    }
}
