//! `vigil plan TASK` and `vigil plan eval`: STAP on the table domain's tasks.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::bail;
use clap::{Args, Subcommand};
use serde_json::json;
use vigil_envs::table::TableConfig;
use vigil_envs::table::tasks::builtin_task;
use vigil_plan::run::{Runner, sample_instance, skeleton_of};
use vigil_plan::{Method, PlannerConfig, SkillLibrary, UqMode};
use vigil_skills::Skill;

use crate::util::print_json;

/// `vigil plan`: plan one instance, or evaluate planners over many.
#[derive(Debug, Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct PlanArgs {
    #[command(subcommand)]
    command: Option<PlanCommand>,
    #[command(flatten)]
    one: OneArgs,
}

/// Subcommands of `vigil plan`.
#[derive(Debug, Subcommand)]
enum PlanCommand {
    /// Evaluate planners over many instances of tasks; prints one line per task and method, and with
    /// `--json OUT` writes every episode.
    ///
    /// Instance i samples its scene with seed S + i (as `vigil table oracle`).
    Eval(EvalArgs),
    /// A reliability diagram (predicted vs actual success, per method) of `vigil plan eval --json`
    /// files: prints the bins and draws them.
    Calibration(CalibrationArgs),
}

/// `vigil plan calibration`.
#[derive(Debug, Args)]
struct CalibrationArgs {
    /// `vigil plan eval --json` outputs.
    #[arg(required = true)]
    files: Vec<PathBuf>,
    /// Bins over [0, 1].
    #[arg(long, default_value_t = 5)]
    bins: usize,
    /// Only these methods (comma-separated; default all).
    #[arg(long, value_delimiter = ',')]
    methods: Vec<String>,
    /// Write the diagram to this PNG.
    #[arg(long)]
    png: Option<PathBuf>,
}

/// Planner options shared by both forms.
#[derive(Debug, Clone, Args)]
struct PlannerArgs {
    /// Skill models (`vigil skills train`'s output).
    #[arg(long, default_value = "models/table-skills")]
    models: PathBuf,
    /// Uncertainty: none (min over Q heads), threshold (OOD steps score 0), lcb (mean - k std).
    #[arg(long, default_value = "none")]
    uq: String,
    /// k of the LCB.
    #[arg(long, default_value_t = 1.0)]
    lcb_k: f32,
    /// Candidates per plan or CEM iteration (default: the method's).
    #[arg(long)]
    samples: Option<usize>,
    /// CEM iterations.
    #[arg(long, default_value_t = 10)]
    iterations: usize,
    /// Re-plan the remaining steps after each executed step, from the observed state.
    #[arg(long)]
    closed_loop: bool,
    /// Evaluate every candidate in full (the same plans, slower: for checking the pruning).
    #[arg(long)]
    no_prune: bool,
}

impl PlannerArgs {
    fn config(&self, method: &str) -> anyhow::Result<PlannerConfig> {
        let c = PlannerConfig {
            method: Method::parse(method)?,
            samples: self.samples,
            iterations: self.iterations,
            uq: UqMode::parse(&self.uq)?,
            lcb_k: self.lcb_k,
            prune: !self.no_prune,
            ..PlannerConfig::default()
        };
        c.check()?;
        Ok(c.resolved())
    }
}

/// `vigil plan TASK`.
#[derive(Debug, Args)]
struct OneArgs {
    /// Task name (see `vigil table tasks`) or a task file (`*.toml`).
    task: Option<String>,
    /// Seed of the scene (and of the planner's samples).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// policy-cem, policy-shooting, random-cem, random-shooting, greedy or oracle.
    #[arg(long, default_value = "policy-cem")]
    method: String,
    /// The skeleton, e.g. "pick(hook) pull(blue_box, hook)" (default: the task's).
    #[arg(long)]
    skeleton: Option<String>,
    #[command(flatten)]
    planner: PlannerArgs,
    /// Write the initial scene and the scene after each executed step as a GIF.
    #[arg(long)]
    gif: Option<PathBuf>,
    /// Print JSON: the plan, its per-step predicted Q, the executed steps, `success`.
    #[arg(long)]
    json: bool,
}

/// `vigil plan eval`.
#[derive(Debug, Args)]
struct EvalArgs {
    /// Tasks (comma-separated).
    #[arg(long, value_delimiter = ',', required = true)]
    tasks: Vec<String>,
    /// Methods (comma-separated).
    #[arg(long, value_delimiter = ',', default_value = "policy-cem")]
    methods: Vec<String>,
    /// Instances per task.
    #[arg(long, default_value_t = 100)]
    instances: usize,
    /// Seed S.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[command(flatten)]
    planner: PlannerArgs,
    /// Write {"command", "seed", "reports": [TaskReport ...]} to this file.
    #[arg(long)]
    json: Option<PathBuf>,
}

/// `35.0 % [26.4, 44.7]`: a rate and its 95 % interval.
pub(crate) fn rate_text(r: &vigil_skills::eval::Rate) -> String {
    format!(
        "{:5.1} % [{:.1}, {:.1}]",
        100.0 * r.rate,
        100.0 * r.ci95_low,
        100.0 * r.ci95_high
    )
}

/// A built-in task by name, or a task file (`*.toml`, the format of `crates/envs/tasks/`).
pub(crate) fn load_task(name: &str) -> anyhow::Result<vigil_envs::table::tasks::Task> {
    let path = std::path::Path::new(name);
    if path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("toml"))
    {
        Ok(vigil_envs::table::tasks::Task::from_file(path)?)
    } else {
        Ok(builtin_task(name)?)
    }
}

/// Runs `vigil plan`.
///
/// # Errors
/// Bad arguments, models or tasks, named.
pub fn run(args: PlanArgs) -> anyhow::Result<ExitCode> {
    match args.command {
        Some(PlanCommand::Eval(e)) => eval(&e),
        Some(PlanCommand::Calibration(c)) => calibration(&c),
        None => one(&args.one),
    }
}

fn library_for(
    dir: &std::path::Path,
    skeleton: &[vigil_envs::table::Primitive],
) -> anyhow::Result<SkillLibrary> {
    let skills = skeleton
        .iter()
        .map(|p| Skill::parse(p.name()))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(SkillLibrary::load(dir, skills)?)
}

fn one(a: &OneArgs) -> anyhow::Result<ExitCode> {
    let Some(task_name) = a.task.as_deref() else {
        bail!("give a task (see `vigil table tasks`) or a subcommand (`vigil plan eval`)");
    };
    let task = load_task(task_name)?;
    let skeleton = skeleton_of(&task, a.skeleton.as_deref())?;
    let config = a.planner.config(&a.method)?;
    let library = library_for(&a.planner.models, &skeleton)?;
    let table = TableConfig::default();
    let state = sample_instance(&task, a.seed, &table)?;
    let runner = Runner {
        library: &library,
        planner: config,
        closed_loop: a.planner.closed_loop,
        table,
    };
    let (ep, visited) = runner.run_episode(&task, &state, &skeleton, a.seed)?;
    if let Some(path) = &a.gif {
        crate::util::write_table_gif(path, &visited)?;
    }
    if a.json {
        print_json(&json!({
            "task": task.name,
            "seed": a.seed,
            "planner": config,
            "closed_loop": a.planner.closed_loop,
            "skeleton": skeleton.iter().map(ToString::to_string).collect::<Vec<_>>(),
            "episode": ep,
            "success": ep.success,
        }))?;
    } else {
        println!(
            "{} seed {}: {} ({} candidates, {:.2} s), predicted success {:.3}",
            task.name,
            a.seed,
            config.method.name(),
            ep.plan.candidates,
            ep.plan_secs,
            ep.predicted_success
        );
        for s in &ep.steps {
            println!(
                "  {:<28} a = [{:+.3}, {:+.3}, {:+.3}, {:+.3}]  Q {:.3}  {}",
                s.call,
                s.action[0],
                s.action[1],
                s.action[2],
                s.action[3],
                s.predicted_q,
                match &s.failure {
                    None => "ok".to_owned(),
                    Some(f) => format!("failed: {f}"),
                }
            );
        }
        println!("  {}", ep.outcome.name());
    }
    Ok(if ep.success {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(2)
    })
}

/// Writes `{"command", "seed", "instances", "closed_loop", "reports"}` to `path` atomically.
pub(crate) fn write_reports(
    path: &std::path::Path,
    seed: u64,
    instances: usize,
    closed_loop: bool,
    reports: &impl serde::Serialize,
) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(&json!({
        "command": std::env::args().collect::<Vec<_>>().join(" "),
        "seed": seed,
        "instances": instances,
        "closed_loop": closed_loop,
        "reports": reports,
    }))? + "\n";
    crate::util::write_atomic(path, text.as_bytes())
}

fn eval(a: &EvalArgs) -> anyhow::Result<ExitCode> {
    let table = TableConfig::default();
    let mut reports = Vec::new();
    for name in &a.tasks {
        let task = load_task(name)?;
        let skeleton = skeleton_of(&task, None)?;
        let library = library_for(&a.planner.models, &skeleton)?;
        for m in &a.methods {
            let config = a.planner.config(m)?;
            let bar = crate::util::progress(a.instances as u64, &format!("{name} {m}"));
            let runner = Runner {
                library: &library,
                planner: config,
                closed_loop: a.planner.closed_loop,
                table,
            };
            let r = runner.evaluate(&task, &skeleton, a.instances, a.seed, &mut |_| bar.inc(1))?;
            bar.finish_and_clear();
            println!(
                "{:<24} {:<16} success {}  predicted {:5.1} %  planning fail {:3}  execution fail {:3}  median {:.3} s/plan",
                r.task,
                m,
                rate_text(&r.success),
                100.0 * r.mean_predicted_success,
                r.planning_failures,
                r.execution_failures,
                r.median_plan_secs
            );
            reports.push(r);
        }
    }
    if let Some(path) = &a.json {
        write_reports(path, a.seed, a.instances, a.planner.closed_loop, &reports)?;
    }
    Ok(ExitCode::SUCCESS)
}

fn calibration(a: &CalibrationArgs) -> anyhow::Result<ExitCode> {
    use vigil_plan::run::TaskReport;
    #[derive(serde::Deserialize)]
    struct File {
        reports: Vec<TaskReport>,
    }
    let mut by_method: Vec<(String, Vec<(f64, bool)>)> = Vec::new();
    for path in &a.files {
        let f: File = crate::util::read_json(path)?;
        for r in f.reports {
            let m = r.planner.method.name().to_owned();
            if !a.methods.is_empty() && !a.methods.contains(&m) {
                continue;
            }
            let pairs = r
                .episodes
                .iter()
                .map(|e| (f64::from(e.predicted_success), e.success));
            match by_method.iter_mut().find(|(k, _)| *k == m) {
                Some((_, v)) => v.extend(pairs),
                None => by_method.push((m, pairs.collect())),
            }
        }
    }
    let mut series = vec![vigil_report::Series {
        label: "perfect calibration".into(),
        points: vec![(0.0, 0.0), (1.0, 1.0)],
        band: Vec::new(),
    }];
    for (m, pairs) in &by_method {
        let bins = vigil_plan::run::calibration(pairs, a.bins);
        println!("{m} ({} episodes):", pairs.len());
        for b in &bins {
            println!(
                "  predicted [{:.1}, {:.1}): {:4} episodes, mean predicted {:.3}, succeeded {:.3}",
                b.low, b.high, b.episodes, b.mean_predicted, b.success_rate
            );
        }
        series.push(vigil_report::Series {
            label: m.clone(),
            points: bins
                .iter()
                .map(|b| (b.mean_predicted, b.success_rate))
                .collect(),
            band: Vec::new(),
        });
    }
    if let Some(png) = &a.png {
        let plot = vigil_report::LinePlot {
            title: "STAP: predicted vs actual task success".into(),
            x_label: "predicted success (product of Q)".into(),
            y_label: "actual success rate".into(),
            log_y: false,
            series,
        };
        plot.write_png(png, 900, 600)?;
        println!("wrote {}", png.display());
    }
    Ok(ExitCode::SUCCESS)
}

/// `vigil tamp`: skeletons from a goal by symbolic search, each planned with STAP, the best executed.
#[derive(Debug, Args)]
pub struct TampArgs {
    /// Task names or task files (`*.toml`), comma-separated (their initial scenes; their goals unless
    /// --goal is given).
    #[arg(long, value_delimiter = ',', required = true)]
    task: Vec<String>,
    /// Instances per task: with more than 1, prints one line per task (and with `--out FILE` writes
    /// every instance) instead of the one episode.
    #[arg(long, default_value_t = 1)]
    instances: usize,
    /// With --instances: write {"command", "seed", "reports": [TampReport ...]} to this file.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Seed of the scene (and of the planner's samples).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Goal propositions, e.g. "on(red_box, rack) on(yellow_box, rack)" (default: a Text2Motion
    /// task's first goal conjunction, or what a STAP task's skeleton achieves symbolically).
    #[arg(long)]
    goal: Option<String>,
    /// Most skeletons to plan.
    #[arg(long, default_value_t = 5)]
    max_skeletons: usize,
    /// Longest skeleton searched.
    #[arg(long, default_value_t = 8)]
    max_depth: usize,
    /// STAP's method for each skeleton.
    #[arg(long, default_value = "policy-cem")]
    method: String,
    #[command(flatten)]
    planner: PlannerArgs,
    /// Write the executed episode as a GIF.
    #[arg(long)]
    gif: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

/// Splits `on(a, b) under(c, rack)` (spaces or commas between propositions) into propositions.
fn split_goal(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut cur = String::new();
    let mut depth = 0;
    for ch in text.chars() {
        match ch {
            '(' => depth += 1,
            ')' => depth -= 1,
            _ => {}
        }
        if depth == 0 && (ch == ' ' || ch == ',' || ch == ';') {
            if !cur.trim().is_empty() {
                out.push(cur.trim().to_owned());
            }
            cur.clear();
        } else {
            cur.push(ch);
        }
    }
    if !cur.trim().is_empty() {
        out.push(cur.trim().to_owned());
    }
    out
}

/// Runs `vigil tamp`.
///
/// # Errors
/// Bad arguments, models, tasks or goals, named.
pub fn run_tamp(a: &TampArgs) -> anyhow::Result<ExitCode> {
    let config = a.planner.config(&a.method)?;
    let library = SkillLibrary::load_all(&a.planner.models)?;
    let table = TableConfig::default();
    let given_goal = match &a.goal {
        Some(g) => Some(
            split_goal(g)
                .iter()
                .map(|p| vigil_plan::tamp::parse_atom(p))
                .collect::<Result<Vec<_>, _>>()?,
        ),
        None => None,
    };
    let runner = Runner {
        library: &library,
        planner: config,
        closed_loop: a.planner.closed_loop,
        table,
    };
    if a.instances > 1 || a.task.len() > 1 {
        return tamp_eval(a, &runner, given_goal.as_deref());
    }
    let task = load_task(&a.task[0])?;
    let state = sample_instance(&task, a.seed, &table)?;
    let goal = match given_goal {
        Some(g) => g,
        None => vigil_plan::run::default_goal(&task, &state)?,
    };
    let (ep, visited) = runner.tamp(&task, &state, &goal, a.max_skeletons, a.max_depth, a.seed)?;
    if let Some(path) = &a.gif {
        crate::util::write_table_gif(path, &visited)?;
    }
    if a.json {
        print_json(&json!({
            "task": task.name,
            "seed": a.seed,
            "planner": config,
            "tamp": ep,
            "success": ep.success,
        }))?;
    } else {
        println!(
            "{} seed {}: goal {} ({} skeletons in {:.3} s, STAP {:.2} s)",
            task.name,
            a.seed,
            ep.goal.join(" "),
            ep.skeletons.len(),
            ep.symbolic_secs,
            ep.plan_secs
        );
        for (k, (sk, p)) in ep.skeletons.iter().zip(&ep.predicted).enumerate() {
            let mark = if ep.chosen == Some(k) { "*" } else { " " };
            println!(" {mark} predicted {p:.3}: {}", sk.join(" "));
        }
        match &ep.episode {
            None => println!(
                "  no skeleton reaches the goal within {} steps",
                a.max_depth
            ),
            Some(e) => {
                for s in &e.steps {
                    println!(
                        "  {:<28} Q {:.3}  {}",
                        s.call,
                        s.predicted_q,
                        s.failure.as_deref().unwrap_or("ok")
                    );
                }
                println!(
                    "  {}",
                    if ep.success {
                        "success"
                    } else {
                        e.outcome.name()
                    }
                );
            }
        }
    }
    Ok(if ep.success {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(2)
    })
}

fn tamp_eval(
    a: &TampArgs,
    runner: &Runner<'_>,
    goal: Option<&[(String, Vec<String>)]>,
) -> anyhow::Result<ExitCode> {
    let mut reports = Vec::new();
    for name in &a.task {
        let task = load_task(name)?;
        let bar = crate::util::progress(a.instances as u64, &format!("tamp {name}"));
        let r = runner.tamp_evaluate(
            &task,
            goal,
            a.max_skeletons,
            a.max_depth,
            a.instances,
            a.seed,
            &mut |_| bar.inc(1),
        )?;
        bar.finish_and_clear();
        println!(
            "{:<24} tamp {:<12} uq {:<9} success {}  skeletons {:.1}  shortest chosen {:3}  {:.2} s/instance",
            r.task,
            r.planner.method.name(),
            format!("{:?}", r.planner.uq).to_lowercase(),
            rate_text(&r.success),
            r.mean_skeletons,
            r.chose_shortest,
            r.mean_secs
        );
        reports.push(r);
    }
    if let Some(path) = &a.out {
        write_reports(path, a.seed, a.instances, a.planner.closed_loop, &reports)?;
    }
    Ok(ExitCode::SUCCESS)
}
