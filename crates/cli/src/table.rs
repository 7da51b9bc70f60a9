//! `vigil table tasks|sample|execute|oracle`.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context as _, bail};
use clap::Subcommand;
use serde_json::json;
use vigil_envs::table::oracle::{OracleConfig, TaskOracleReport, evaluate_task};
use vigil_envs::table::predicates::describe;
use vigil_envs::table::sampler::{SamplerConfig, sample_scene};
use vigil_envs::table::tasks::{Task, builtin_task, builtin_tasks};
use vigil_envs::table::{TableConfig, TableEnv, TableState, check_action, parse_plan, render};

use crate::util::{print_json, read_json};

/// Table-domain commands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// List the 16 built-in tasks (9 STAP, 7 Text2Motion).
    Tasks {
        /// Print JSON: {"tasks": [{"name", "suite", ...}]}.
        #[arg(long)]
        json: bool,
    },
    /// Sample a scene for a task's initial specification; prints objects, poses and the predicates that
    /// hold.
    Sample {
        /// Task name (see `vigil table tasks`).
        task: String,
        /// Seed of the rejection sampler.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Print JSON.
        #[arg(long)]
        json: bool,
        /// Also render the scene (top and side views) to this PNG.
        #[arg(long)]
        png: Option<PathBuf>,
    },
    /// Execute a plan on a sampled scene; prints one JSON line per step (reward, success, failure reason,
    /// predicates after the step).
    ///
    /// FILE: {"actions": [[a0, a1, a2, a3], ...]}, one 4-D action in [-1, 1] per plan step.
    Execute {
        /// Task name.
        task: String,
        /// Seed of the scene.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// The plan, e.g. "pick(hook) pull(blue_box, hook)".
        #[arg(long)]
        plan: String,
        /// JSON file with the actions.
        #[arg(long)]
        actions: PathBuf,
        /// Write the initial scene and the scene after each step as a GIF (1 frame per second).
        #[arg(long)]
        gif: Option<PathBuf>,
    },
    /// Report per task how many sampled instances an oracle solves: the task's plan (a STAP skeleton,
    /// or one built from a Text2Motion goal) with primitive parameters searched in simulation.
    ///
    /// Instance i samples its scene with seed S + i.
    Oracle {
        /// Instances per task.
        #[arg(long, default_value_t = 100)]
        scenes: usize,
        /// Seed S.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Only these tasks (comma-separated; default all 16).
        #[arg(long, value_delimiter = ',')]
        tasks: Vec<String>,
        /// Most primitive executions per instance.
        #[arg(long, default_value_t = OracleConfig::default().max_executions)]
        max_executions: usize,
        /// Print JSON: {"seed", "scenes", "config", "tasks": [{"task", "solved", "success_rate", ...}]}.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct ActionsFile {
    actions: Vec<Vec<f64>>,
}

/// Samples a scene for a task's initial specification.
pub fn sample(task: &Task, seed: u64) -> anyhow::Result<TableState> {
    sample_scene(
        &task.initial,
        &task.objects,
        seed,
        &SamplerConfig::default(),
        &TableConfig::default(),
    )
    .with_context(|| format!("sampling task `{}` with seed {seed}", task.name))
}

/// Runs a table command.
pub fn run(command: Command) -> anyhow::Result<ExitCode> {
    match command {
        Command::Tasks { json } => tasks(json)?,
        Command::Sample {
            task,
            seed,
            json,
            png,
        } => sample_task(&task, seed, json, png.as_deref())?,
        Command::Execute {
            task,
            seed,
            plan,
            actions,
            gif,
        } => execute(&task, seed, &plan, &actions, gif.as_deref())?,
        Command::Oracle {
            scenes,
            seed,
            tasks,
            max_executions,
            json,
        } => oracle(scenes, seed, &tasks, max_executions, json)?,
    }
    Ok(ExitCode::SUCCESS)
}

/// `vigil table tasks`.
fn tasks(json: bool) -> anyhow::Result<()> {
    let tasks = builtin_tasks()?;
    if json {
        print_json(&json!({ "tasks": tasks }))?;
    } else {
        for t in &tasks {
            let what = t
                .instruction
                .clone()
                .unwrap_or_else(|| t.description.clone());
            let suite = serde_json::to_value(t.suite)?;
            println!("{:<24} {:<12} {what}", t.name, suite.as_str().unwrap_or(""));
        }
    }
    Ok(())
}

/// `vigil table sample`.
fn sample_task(task: &str, seed: u64, json: bool, png: Option<&Path>) -> anyhow::Result<()> {
    let task = builtin_task(task)?;
    let state = sample(&task, seed)?;
    let predicates = describe(&state);
    if json {
        print_json(&json!({
            "task": task.name,
            "seed": seed,
            "objects": state.objects,
            "gripper": state.gripper,
            "predicates": predicates,
        }))?;
    } else {
        println!("task {} seed {seed}", task.name);
        for o in &state.objects {
            let p = o.pose.position;
            println!(
                "  {:<12} ({:.3}, {:.3}, {:.3}) yaw {:.3}",
                o.name,
                p[0],
                p[1],
                p[2],
                o.pose.yaw_rad()
            );
        }
        println!("  {}", predicates.join(", "));
    }
    if let Some(path) = png {
        let bytes = render(&state, 400).to_png()?;
        crate::util::write_atomic(path, &bytes)?;
    }
    Ok(())
}

/// `vigil table execute`: one JSON line per step.
fn execute(
    task: &str,
    seed: u64,
    plan: &str,
    actions: &Path,
    gif: Option<&Path>,
) -> anyhow::Result<()> {
    let task = builtin_task(task)?;
    let steps = parse_plan(plan)?;
    let file: ActionsFile = read_json(actions)?;
    if file.actions.len() != steps.len() {
        bail!(
            "{}: actions has {} entries, the plan {} steps",
            actions.display(),
            file.actions.len(),
            steps.len()
        );
    }
    // Every action is checked before anything runs: 4 values, each finite and in [-1, 1].
    let mut checked: Vec<[f64; 4]> = Vec::with_capacity(steps.len());
    for (i, (step, a)) in steps.iter().zip(&file.actions).enumerate() {
        let action: [f64; 4] = a.as_slice().try_into().map_err(|_| {
            anyhow::anyhow!(
                "{}: actions[{i}] = {a:?} must have 4 values",
                actions.display()
            )
        })?;
        check_action(step, &action, &format!("actions[{i}]"))
            .with_context(|| actions.display().to_string())?;
        checked.push(action);
    }
    let mut env = TableEnv::new(TableConfig::default(), sample(&task, seed)?);
    let mut states = vec![env.state().clone()];
    let mut out = std::io::stdout().lock();
    for (i, (step, action)) in steps.iter().zip(checked).enumerate() {
        let r = env.execute(step, &action);
        let line = json!({
            "step": i,
            "primitive": step.to_string(),
            "action": action,
            "reward": r.reward,
            "success": r.success,
            "failure": r.failure.as_ref().map(ToString::to_string),
            "failure_kind": r.failure,
            "predicates": describe(&r.state),
        });
        serde_json::to_writer(&mut out, &line)?;
        std::io::Write::write_all(&mut out, b"\n")?;
        states.push(env.state().clone());
    }
    if let Some(path) = gif {
        crate::util::write_table_gif(path, &states)?;
    }
    Ok(())
}

/// `vigil table oracle`.
fn oracle(
    scenes: usize,
    seed: u64,
    names: &[String],
    max_executions: usize,
    json: bool,
) -> anyhow::Result<()> {
    let tasks: Vec<Task> = if names.is_empty() {
        builtin_tasks()?
    } else {
        names
            .iter()
            .map(|n| builtin_task(n))
            .collect::<Result<_, _>>()?
    };
    let config = OracleConfig {
        max_executions,
        ..OracleConfig::default()
    };
    let table = TableConfig::default();
    let bar = crate::util::progress((tasks.len() * scenes) as u64, "oracle");
    let start = std::time::Instant::now();
    let mut reports: Vec<TaskOracleReport> = Vec::new();
    for t in &tasks {
        let r = evaluate_task(t, scenes, seed, &config, &table, &mut || bar.inc(1))
            .with_context(|| format!("oracle on task `{}`", t.name))?;
        reports.push(r);
    }
    bar.finish_and_clear();
    let elapsed = start.elapsed().as_secs_f64();
    if json {
        print_json(&json!({
            "seed": seed,
            "scenes": scenes,
            "config": config,
            "elapsed_secs": elapsed,
            "tasks": reports,
        }))?;
    } else {
        println!(
            "{:<24} {:>8} {:>8} {:>10}  plan (instance 0)",
            "task", "solved", "rate", "mean exec"
        );
        for r in &reports {
            println!(
                "{:<24} {:>4}/{:<3} {:>8.2} {:>10.0}  {}",
                r.task,
                r.solved,
                r.scenes,
                r.success_rate,
                r.mean_executions,
                r.plan.join(" ")
            );
        }
        println!("{elapsed:.0} s");
    }
    Ok(())
}
