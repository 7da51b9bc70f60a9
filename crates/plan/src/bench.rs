//! What `vigil bench stap` times: policy CEM on one task instance, vigil's (pruned and unpruned) and
//! the problem exported for the PyTorch baseline (`scripts/bench/stap_torch.py`), which runs the same
//! CEM on the same networks, candidates and initial mean.

use std::time::Instant;

use serde::Serialize;
use vigil_core::rng::seeded;

use crate::Result;
use crate::objective::Problem;
use crate::planner::PlannerConfig;

/// The problem as the PyTorch baseline reads it.
#[derive(Debug, Clone, Serialize)]
pub struct ProblemExport {
    /// The skill library's directory (the baseline loads the same safetensors).
    pub models: String,
    /// The skill of each step.
    pub skills: Vec<String>,
    /// The true initial state's world vector, `[rows * 12]`.
    pub world0: Vec<f32>,
    /// Each step's world rows in policy-state order.
    pub step_rows: Vec<Vec<usize>>,
    /// Each step's dynamics scale, `[48]`.
    pub dynamics_scale: Vec<Vec<f32>>,
    /// CEM's initial mean (vigil's deterministic actor rollout), `[T * 4]`.
    pub initial_mean: Vec<f32>,
    /// Candidates per iteration.
    pub samples: usize,
    /// Iterations.
    pub iterations: usize,
    /// Elites.
    pub elites: usize,
    /// Initial std.
    pub std: f32,
}

/// The export of `problem` for CEM with `config` (resolved).
///
/// # Errors
/// From the actor rollout.
pub fn export(problem: &Problem<'_>, config: &PlannerConfig) -> Result<ProblemExport> {
    let c = config.resolved();
    let lib = problem.library();
    Ok(ProblemExport {
        models: lib.dir().display().to_string(),
        skills: problem
            .skills()
            .iter()
            .map(|s| s.name().to_owned())
            .collect(),
        world0: problem.world0().to_vec(),
        step_rows: (0..problem.steps())
            .map(|t| problem.layout().step_rows(t).to_vec())
            .collect(),
        dynamics_scale: problem
            .skills()
            .iter()
            .map(|s| {
                lib.get(*s)
                    .map(|m| m.card.dynamics_scale.clone())
                    .unwrap_or_default()
            })
            .collect(),
        initial_mean: problem.policy_rollout(1, false, &mut seeded(0))?,
        samples: c.samples.unwrap_or(10_000),
        iterations: c.iterations,
        elites: c.elites,
        std: c.std.unwrap_or(0.3),
    })
}

/// One timed plan: seconds, its predicted success and the Q-head rows it evaluated.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Timed {
    /// Wall-clock seconds.
    pub secs: f64,
    /// The plan's predicted success.
    pub predicted_success: f32,
    /// Q-head rows evaluated.
    pub q_head_rows: usize,
}

/// Plans `problem` with `config`, its samples drawn from `seeded(seed)`.
///
/// # Errors
/// From the planner.
pub fn time_plan(problem: &Problem<'_>, config: &PlannerConfig, seed: u64) -> Result<Timed> {
    let planner = config.build()?;
    let start = Instant::now();
    let plan = planner.plan(problem, &mut seeded(seed))?;
    Ok(Timed {
        secs: start.elapsed().as_secs_f64(),
        predicted_success: plan.predicted_success,
        q_head_rows: plan.q_head_rows,
    })
}
