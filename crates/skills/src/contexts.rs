//! The symbolic states in which the tasks call each skill.
//!
//! A [`Context`] is one call of a skill in one task: the primitive with its arguments, the objects of the
//! scene, the sampler's specification of the scene just before the call, and the object in hand. The
//! contexts are walked from the 16 evaluation tasks:
//! - a STAP task: its skeleton, from its initial specification;
//! - a Text2Motion task: the plan of [`vigil_envs::table::oracle::oracle_plan`] on the task's scene of
//!   seed 0 (pull boxes outside the workspace in with the hook, put it down, pick and place onto the rack;
//!   for `under`, clear the boxes in front of the rack and push).
//!
//! Walking a plan applies each step's symbolic effect to the specification: every proposition naming
//! the moved object is dropped (its old pose no longer holds), then `pick(x)` puts `x` in hand,
//! `place(x, t)` adds `on(x, t)` (and `inworkspace(x)`: a placement point must be in the workspace),
//! `pull(x, hook)` adds `on(x, table)` and `inworkspace(x)`, `push(x, hook, rack)` adds `under(x, rack)`.
//! The held object's scene comes from a real simulated pick ([`vigil_envs::table::held`]).

use serde::{Deserialize, Serialize};
use vigil_envs::table::held::{HeldConfig, sample_held_state};
use vigil_envs::table::oracle::oracle_plan;
use vigil_envs::table::predicates::parse_proposition;
use vigil_envs::table::sampler::{SamplerConfig, sample_scene};
use vigil_envs::table::tasks::{Suite, Task, builtin_tasks};
use vigil_envs::table::{Primitive, TableConfig, TableState, parse_plan};

use crate::{Result, Skill};

/// One call of a skill in one task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Context {
    /// The task.
    pub task: String,
    /// The step of the task's plan (0-based).
    pub step: usize,
    /// The call, e.g. `pull(blue_box, hook)`.
    pub call: Primitive,
    /// The scene's objects (the table implied).
    pub objects: Vec<String>,
    /// The sampler's specification of the scene before the call (about the objects not in hand).
    pub spec: Vec<String>,
    /// The object in hand before the call.
    pub held: Option<String>,
}

impl Context {
    /// The skill this context calls.
    pub fn skill(&self) -> Skill {
        Skill::parse(self.call.name()).expect("the four primitives are the four skills")
    }

    /// Samples a scene of this context for `seed` (with the held object from a real pick).
    ///
    /// # Errors
    /// The sampler's or the held-state generator's error.
    pub fn sample(
        &self,
        seed: u64,
        sampler: &SamplerConfig,
        held: &HeldConfig,
        table: &TableConfig,
    ) -> Result<TableState> {
        Ok(match &self.held {
            Some(h) => {
                sample_held_state(&self.spec, &self.objects, h, seed, sampler, held, table)?.state
            }
            None => sample_scene(&self.spec, &self.objects, seed, sampler, table)?,
        })
    }
}

/// Seeds [`Context::sample_retrying`] tries before it gives up on an instance.
pub const SAMPLE_TRIES: u64 = 8;

impl Context {
    /// The first instance that samples among the seeds `derive_seed(seed, 1..=SAMPLE_TRIES)` (`None`
    /// when all fail).
    pub fn sample_retrying(
        &self,
        seed: u64,
        sampler: &SamplerConfig,
        held: &HeldConfig,
        table: &TableConfig,
    ) -> Option<TableState> {
        (1..=SAMPLE_TRIES).find_map(|t| {
            self.sample(vigil_core::rng::derive_seed(seed, t), sampler, held, table)
                .ok()
        })
    }
}

/// Whether `literal` (possibly `not ...`) names `object` among its arguments.
fn names_object(literal: &str, object: &str) -> bool {
    let t = literal.trim();
    let body = t
        .strip_prefix("not ")
        .or_else(|| t.strip_prefix('!'))
        .unwrap_or(t);
    parse_proposition(body.trim()).is_ok_and(|(_, args)| args.iter().any(|a| a == object))
}

/// The contexts of one task's plan, walked from its initial specification.
pub fn walk(task: &Task, plan: &[Primitive]) -> Vec<Context> {
    let mut spec: Vec<String> = task.initial.clone();
    let mut held: Option<String> = None;
    let mut out = Vec::with_capacity(plan.len());
    for (step, call) in plan.iter().enumerate() {
        out.push(Context {
            task: task.name.clone(),
            step,
            call: call.clone(),
            objects: task.objects.clone(),
            spec: spec.clone(),
            held: held.clone(),
        });
        let moved = call.arguments()[0].to_owned();
        spec.retain(|l| !names_object(l, &moved));
        match call {
            Primitive::Pick { obj } => held = Some(obj.clone()),
            Primitive::Place { obj, target } => {
                held = None;
                spec.push(format!("on({obj}, {target})"));
                spec.push(format!("inworkspace({obj})"));
            }
            Primitive::Pull { obj, .. } => {
                spec.push(format!("on({obj}, table)"));
                spec.push(format!("inworkspace({obj})"));
            }
            Primitive::Push { obj, rack, .. } => spec.push(format!("under({obj}, {rack})")),
        }
    }
    out
}

/// The plan the contexts of `task` are walked from (see the module docs).
///
/// # Errors
/// A malformed skeleton, or a Text2Motion task whose scene or oracle plan cannot be made.
pub fn task_plan(
    task: &Task,
    sampler: &SamplerConfig,
    table: &TableConfig,
) -> Result<Vec<Primitive>> {
    Ok(match task.suite {
        Suite::Stap => parse_plan(&task.skeleton.join(" "))?,
        Suite::Text2motion => {
            let scene = sample_scene(&task.initial, &task.objects, 0, sampler, table)?;
            oracle_plan(task, &scene)?
        }
    })
}

/// Every context of `skill` in the 16 built-in tasks, in task order.
///
/// # Errors
/// As [`task_plan`].
pub fn skill_contexts(
    skill: Skill,
    sampler: &SamplerConfig,
    table: &TableConfig,
) -> Result<Vec<Context>> {
    let mut out = Vec::new();
    for task in builtin_tasks()? {
        let plan = task_plan(&task, sampler, table)?;
        out.extend(
            walk(&task, &plan)
                .into_iter()
                .filter(|c| c.skill() == skill),
        );
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use vigil_envs::table::tasks::builtin_task;

    #[test]
    fn hook_reach_walk_moves_the_box_in_and_holds_the_hook() {
        let task = builtin_task("hook_reach_0").unwrap();
        let plan = parse_plan(&task.skeleton.join(" ")).unwrap();
        let c = walk(&task, &plan);
        assert_eq!(c.len(), 4);
        assert_eq!(c[1].held.as_deref(), Some("hook"));
        assert!(c[1].spec.iter().any(|l| l == "beyondworkspace(blue_box)"));
        // After the pull the box is in the workspace, after the place the hook is on the table.
        assert!(c[3].spec.iter().any(|l| l == "inworkspace(blue_box)"));
        assert!(
            !c[3]
                .spec
                .iter()
                .any(|l| l.contains("beyondworkspace(blue_box)"))
        );
        assert!(c[3].spec.iter().any(|l| l == "on(hook, table)"));
        assert_eq!(c[3].held, None);
    }

    #[test]
    fn every_skill_has_contexts_and_every_context_samples() {
        let (sampler, table) = (SamplerConfig::default(), TableConfig::default());
        for skill in Skill::ALL {
            let contexts = skill_contexts(skill, &sampler, &table).unwrap();
            assert!(!contexts.is_empty(), "{skill}");
            for c in &contexts {
                assert_eq!(c.skill(), skill);
                let s = c.sample(1, &sampler, &HeldConfig::default(), &table);
                let s = s.unwrap_or_else(|e| panic!("{} step {}: {e}", c.task, c.step));
                assert_eq!(s.held(), c.held.as_deref(), "{} step {}", c.task, c.step);
            }
        }
    }
}
