//! `vigil instruct`: Text2Motion, from a language instruction to an executed skill plan.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context as _, bail};
use clap::Args;
use serde_json::json;
use vigil_envs::table::TableConfig;
use vigil_envs::table::tasks::{Suite, builtin_tasks};
use vigil_language::run::true_goal;
use vigil_language::{
    AnswerMode, LlmProposer, LlmSettings, Method, Proposer, ScriptedProposer, T2mConfig,
    T2mEpisode, T2mRunner,
};
use vigil_models::LanguageModel;
use vigil_models::check::{CheckConfig, check_scoring, require_passing};
use vigil_plan::SkillLibrary;
use vigil_plan::run::sample_instance;

use crate::llm::BackendArgs;
use crate::util::print_json;

/// `vigil instruct`.
#[derive(Debug, Args)]
pub struct InstructArgs {
    /// The instruction (default: the task's own).
    instruction: Option<String>,
    /// Text2Motion task(s) giving the scene and the true goal (comma-separated; `all`: the 7).
    #[arg(long, value_delimiter = ',', default_value = "lg_po_0")]
    task: Vec<String>,
    /// Scene seed (instance i of an evaluation uses seed + i).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Instances per task; above 1 evaluates (one line per task and planner).
    #[arg(long, default_value_t = 1)]
    instances: usize,
    /// Planner(s): hybrid, shooting, greedy, greedy-stop, saycan, innermono (comma-separated).
    #[arg(long, value_delimiter = ',', default_value = "hybrid")]
    planner: Vec<String>,
    /// Who proposes: the LLM (`--backend`), or the symbolic TAMP planner (`scripted`, a control).
    #[arg(long, default_value = "llm")]
    proposer: String,
    #[command(flatten)]
    settings: T2mArgs,
    /// Write the executed episode as a GIF (one instance only).
    #[arg(long)]
    gif: Option<PathBuf>,
    /// Print the episode as JSON (one instance) or write every episode here (evaluation).
    #[arg(long)]
    json: bool,
    /// Evaluation: write the reports (with every episode) to this JSON file.
    #[arg(long)]
    out: Option<PathBuf>,
}

/// The language planners' settings, the skill models and the LLM backend: the flags `vigil
/// instruct` and `vigil bench t2m` share.
#[derive(Debug, Args)]
pub(crate) struct T2mArgs {
    /// Skills or plans asked per query (K).
    #[arg(long, default_value_t = 5)]
    k: usize,
    /// Most skills in a plan.
    #[arg(long, default_value_t = 10)]
    max_depth: usize,
    /// STAP samples per CEM iteration inside the language planners.
    #[arg(long, default_value_t = 1000)]
    stap_samples: usize,
    /// STAP CEM iterations inside the language planners.
    #[arg(long, default_value_t = 5)]
    stap_iterations: usize,
    /// Goal prediction: `generate` (the thesis) or `rank` (decode over the grammar of propositions;
    /// beyond the thesis, docs/text2motion.md).
    #[arg(long, default_value = "generate")]
    goal_mode: String,
    /// Next-skill proposals: `generate` (the thesis) or `rank` (the top K of every grounded call by
    /// its score, SayCan's scorer).
    #[arg(long, default_value = "generate")]
    skill_mode: String,
    /// Keep steps whose hand precondition fails on the predicted state (the OOD filter only; by
    /// default such steps are rejected, `T2mConfig::hand_check`).
    #[arg(long)]
    no_hand_check: bool,
    /// Skill models.
    #[arg(long, default_value = "models/table-skills")]
    pub(crate) models: PathBuf,
    /// Plan with a server even if it fails the scoring self-test (`vigil llm check`), which otherwise
    /// runs first and refuses a server whose log-probabilities are not the ones it generates by.
    #[arg(long)]
    skip_llm_check: bool,
    #[command(flatten)]
    backend: BackendArgs,
}

impl T2mArgs {
    /// The planners' settings for `method`, checked.
    pub(crate) fn config(&self, method: Method) -> anyhow::Result<T2mConfig> {
        let mut config = T2mConfig {
            method,
            k: self.k,
            max_depth: self.max_depth,
            hand_check: !self.no_hand_check,
            ..T2mConfig::default()
        };
        config.stap.samples = Some(self.stap_samples);
        config.stap.iterations = self.stap_iterations;
        config.check()?;
        Ok(config)
    }

    /// The LLM proposer's settings (`--goal-mode`, `--skill-mode`).
    pub(crate) fn llm_settings(&self) -> anyhow::Result<LlmSettings> {
        Ok(LlmSettings {
            goal_mode: AnswerMode::parse("--goal-mode", &self.goal_mode)?,
            skill_mode: AnswerMode::parse("--skill-mode", &self.skill_mode)?,
            ..LlmSettings::default()
        })
    }

    /// The model behind `--backend`; a server first passes the scoring self-test (`vigil llm
    /// check`) unless `--skip-llm-check`.
    pub(crate) fn language_model(&self) -> anyhow::Result<Box<dyn LanguageModel>> {
        let m = self.backend.build()?;
        if self.backend.is_server() && !self.skip_llm_check {
            let report = check_scoring(m.as_ref(), None, &CheckConfig::default())
                .with_context(|| format!("checking {}", m.name()))?;
            require_passing(&report)
                .context("refusing to plan with these scores (--skip-llm-check plans anyway)")?;
        }
        Ok(m)
    }
}

/// `--proposer`: whether the scripted (TAMP) proposer replaces the LLM.
pub(crate) fn scripted_proposer(name: &str) -> anyhow::Result<bool> {
    match name {
        "llm" => Ok(false),
        "scripted" => Ok(true),
        other => bail!("--proposer `{other}`: one of llm, scripted"),
    }
}

fn tasks(names: &[String]) -> anyhow::Result<Vec<vigil_envs::table::tasks::Task>> {
    if names.iter().any(|n| n == "all") {
        return Ok(builtin_tasks()?
            .into_iter()
            .filter(|t| t.suite == Suite::Text2motion)
            .collect());
    }
    names.iter().map(|n| crate::plan::load_task(n)).collect()
}

/// Runs `vigil instruct`.
pub fn run(a: &InstructArgs) -> anyhow::Result<ExitCode> {
    let methods: Vec<Method> = a
        .planner
        .iter()
        .map(|p| Method::parse(p))
        .collect::<Result<_, _>>()?;
    let scripted = scripted_proposer(&a.proposer)?;
    let library = SkillLibrary::load_all(&a.settings.models)?;
    let table = TableConfig::default();
    let tasks = tasks(&a.task)?;
    let model = if scripted {
        None
    } else {
        Some(a.settings.language_model()?)
    };
    let settings = a.settings.llm_settings()?;
    let make_proposer = |task: &vigil_envs::table::tasks::Task,
                         state: &vigil_envs::table::TableState|
     -> vigil_language::Result<Box<dyn Proposer + '_>> {
        Ok(match &model {
            // One model behind every episode's proposer: its prefix cache serves them all.
            Some(m) => Box::new(LlmProposer::new(m.as_ref(), settings)),
            None => Box::new(ScriptedProposer::new(
                state,
                true_goal(task),
                a.settings.max_depth,
            )?),
        })
    };
    let evaluating = a.instances > 1 || tasks.len() > 1 || methods.len() > 1;
    let mut reports = Vec::new();
    for task in &tasks {
        let mut task = task.clone();
        if let Some(i) = &a.instruction {
            task.instruction = Some(i.clone());
        }
        for &method in &methods {
            let config = a.settings.config(method)?;
            let runner = T2mRunner {
                library: &library,
                config,
                table,
            };
            if !evaluating {
                let state = sample_instance(&task, a.seed, &table)?;
                let mut proposer = make_proposer(&task, &state)?;
                let (ep, visited) = runner.run(&task, &state, a.seed, proposer.as_mut())?;
                if let Some(path) = &a.gif {
                    crate::util::write_table_gif(path, &visited)?;
                }
                if a.json {
                    print_json(&json!(ep))?;
                } else {
                    print_episode(&ep);
                }
                return Ok(ExitCode::SUCCESS);
            }
            let name = method.name();
            let r = runner
                .evaluate(
                    &task,
                    a.instances,
                    a.seed,
                    &mut |state| make_proposer(&task, state),
                    &mut |ep| {
                        eprintln!(
                            "{} {name} seed {}: {} ({} skills, {:.1} s: LLM {:.1}, STAP {:.1})",
                            ep.task,
                            ep.scene_seed,
                            ep.outcome.name(),
                            ep.plan.len(),
                            ep.total_secs,
                            ep.llm.secs,
                            ep.stap_secs
                        );
                    },
                )
                .with_context(|| format!("{} ({name})", task.name))?;
            println!(
                "{:<12} {:<12} success {} | planning failures {} | execution failures {} | subgoals {:.0} % | {:.1} s/instance (LLM {:.1}, STAP {:.1}, sim {:.1})",
                r.task,
                method.name(),
                crate::plan::rate_text(&r.success),
                r.planning_failures,
                r.execution_failures,
                100.0 * r.mean_subgoal_completion,
                r.mean_total_secs,
                r.mean_llm_secs,
                r.mean_stap_secs,
                r.mean_sim_secs
            );
            let proposer = if scripted {
                a.proposer.clone()
            } else {
                r.episodes
                    .first()
                    .map_or_else(|| a.proposer.clone(), |e| e.proposer.clone())
            };
            reports.push(json!({"proposer": proposer, "method": method.name(), "report": r}));
        }
    }
    if let Some(out) = &a.out {
        let closed_loop = T2mConfig::default().closed_loop;
        crate::plan::write_reports(out, a.seed, a.instances, closed_loop, &reports)?;
    }
    Ok(ExitCode::SUCCESS)
}

fn print_episode(ep: &T2mEpisode) {
    println!(
        "{} seed {} ({}, {}): {}",
        ep.task,
        ep.scene_seed,
        ep.method.name(),
        ep.proposer,
        ep.instruction
    );
    if let Some(g) = &ep.goal {
        println!("  goal answer: {}", g.raw.trim());
        println!("  predicted goal: {}", g.goal.prompt_text());
        for d in &g.dropped {
            println!("  dropped: {} ({})", d.text, d.reason);
        }
    }
    let iterations = ep
        .planned
        .iter()
        .flat_map(|p| &p.iterations)
        .chain(&ep.decisions);
    for it in iterations {
        println!("  {}: answer {}", it.kind, it.raw.trim());
        for r in &it.rejected {
            println!("    rejected {r}");
        }
        for (i, c) in it.considered.iter().enumerate() {
            let mark = if it.chosen == Some(i) { "*" } else { " " };
            println!(
                "   {mark} {:<40} llm {:.3} feasibility {:.3}{}{}",
                c.calls,
                c.llm,
                c.feasibility,
                match (c.invalid, c.ood) {
                    (true, true) => " INVALID",
                    (true, false) => " invalid (kept: --no-hand-check)",
                    (false, true) => " OOD",
                    (false, false) => "",
                },
                if c.reaches_goal { " reaches goal" } else { "" }
            );
        }
    }
    if let Some(f) = ep.planned.as_ref().and_then(|p| p.failure.as_ref()) {
        println!("  planning failure: {f}");
    }
    println!("  plan: {}", ep.plan.join(" "));
    for e in &ep.executed {
        println!(
            "  executed {:<32} {}",
            e.call,
            if e.success {
                "ok".to_string()
            } else {
                format!("FAILED ({})", e.failure.as_deref().unwrap_or("?"))
            }
        );
    }
    println!(
        "  outcome: {} | subgoal completion {:.0} % | LLM {} generations, {} tokens, {:.1} s | STAP {} calls, {:.1} s | sim {:.1} s | total {:.1} s",
        ep.outcome.name(),
        100.0 * ep.subgoal_completion,
        ep.llm.generate_calls,
        ep.llm.generated_tokens,
        ep.llm.secs,
        ep.stap_calls,
        ep.stap_secs,
        ep.sim_secs,
        ep.total_secs
    );
}
