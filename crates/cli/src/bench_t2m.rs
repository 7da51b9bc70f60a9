//! `vigil bench t2m`: the wall time of Text2Motion instances split into LLM, STAP (planning and
//! closed-loop re-planning), simulation and the rest, against the baseline of one STAP plan of the
//! oracle's skeleton on the same instance with the same CEM budget, measured in the same run.

use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context as _;
use serde::Serialize;
use vigil_core::stats::median;
use vigil_envs::table::TableConfig;
use vigil_language::run::true_goal;
use vigil_language::{LlmProposer, Method, Proposer, ScriptedProposer, T2mConfig, T2mRunner};
use vigil_plan::bench::time_plan;
use vigil_plan::run::sample_instance;
use vigil_plan::tamp::SymbolicDomain;
use vigil_plan::{Problem, SkillLibrary};

use crate::util::print_json;

/// `vigil bench t2m` options.
#[derive(Debug, clap::Args)]
pub struct T2mArgs {
    /// The Text2Motion task.
    #[arg(long, default_value = "lg_po_0")]
    task: String,
    /// The planner: hybrid, shooting, greedy, greedy-stop, saycan, innermono.
    #[arg(long, default_value = "hybrid")]
    planner: String,
    /// Who proposes: the LLM (`--backend`) or the symbolic TAMP planner (`scripted`).
    #[arg(long, default_value = "scripted")]
    proposer: String,
    /// Instances (scene seeds `seed..seed + instances`); medians over them are reported.
    #[arg(long, default_value_t = 5)]
    instances: usize,
    /// First scene seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[command(flatten)]
    settings: crate::instruct::T2mArgs,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

/// One instance's timings.
#[derive(Debug, Serialize)]
struct Instance {
    scene_seed: u64,
    outcome: String,
    skills: usize,
    total_s: f64,
    llm_s: f64,
    stap_s: f64,
    sim_s: f64,
    /// `total - llm - stap - sim`: prompts, parsing, the symbolic checks, F_sat, bookkeeping.
    other_s: f64,
    stap_calls: usize,
    generated_tokens: usize,
    /// The oracle's shortest skeleton (scene names).
    oracle_skeleton: Vec<String>,
    /// One STAP plan of it with the same budget.
    oracle_plan_s: f64,
    /// `total / oracle_plan`.
    ratio: f64,
}

#[derive(Debug, Serialize)]
struct Report {
    task: String,
    planner: String,
    proposer: String,
    config: T2mConfig,
    threads: usize,
    instances: Vec<Instance>,
    median_total_s: f64,
    median_llm_s: f64,
    median_stap_s: f64,
    median_sim_s: f64,
    median_other_s: f64,
    median_oracle_plan_s: f64,
    /// Median over instances of the instance's wall time / one STAP plan of its oracle skeleton.
    median_ratio: f64,
}

fn med(v: impl Iterator<Item = f64>) -> f64 {
    median(&mut v.collect::<Vec<_>>()).unwrap_or(f64::NAN)
}

/// Runs `vigil bench t2m`.
pub fn run(args: &T2mArgs) -> anyhow::Result<ExitCode> {
    let method = Method::parse(&args.planner)?;
    let scripted = crate::instruct::scripted_proposer(&args.proposer)?;
    let task = crate::plan::load_task(&args.task)?;
    let library = SkillLibrary::load_all(&args.settings.models)?;
    let table = TableConfig::default();
    let model = if scripted {
        None
    } else {
        Some(args.settings.language_model()?)
    };
    let config = args.settings.config(method)?;
    let runner = T2mRunner {
        library: &library,
        config,
        table,
    };
    let settings = args.settings.llm_settings()?;
    let domain = SymbolicDomain::table()?;
    let truth = true_goal(&task);
    let mut instances = Vec::new();
    let mut proposer_name = String::new();
    for i in 0..args.instances.max(1) {
        let scene_seed = args.seed.wrapping_add(i as u64);
        let state = sample_instance(&task, scene_seed, &table)?;
        // The baseline: one STAP plan of the oracle's skeleton, same planner settings.
        let start = domain.observe(&state)?;
        let skeleton = truth
            .skeletons(&domain, &state, &start, 1, config.max_depth)?
            .into_iter()
            .next()
            .with_context(|| {
                format!(
                    "{} seed {scene_seed}: no symbolic plan within {} skills",
                    task.name, config.max_depth
                )
            })?;
        let resolved = config.stap.resolved();
        let problem = Problem::new(&library, &state, &skeleton, resolved.step_score(), &table)?;
        let oracle = time_plan(&problem, &resolved, scene_seed)?;
        let mut proposer: Box<dyn Proposer + '_> = match &model {
            Some(m) => Box::new(LlmProposer::new(m.as_ref(), settings)),
            None => Box::new(ScriptedProposer::new(
                &state,
                truth.clone(),
                config.max_depth,
            )?),
        };
        proposer_name = proposer.name();
        let t = Instant::now();
        let (ep, _) = runner.run(&task, &state, scene_seed, proposer.as_mut())?;
        let total_s = t.elapsed().as_secs_f64();
        let other_s = (total_s - ep.llm.secs - ep.stap_secs - ep.sim_secs).max(0.0);
        eprintln!(
            "[bench t2m] seed {scene_seed}: {} in {total_s:.2} s (LLM {:.2}, STAP {:.2}, sim {:.2}); oracle plan {:.2} s",
            ep.outcome.name(),
            ep.llm.secs,
            ep.stap_secs,
            ep.sim_secs,
            oracle.secs
        );
        instances.push(Instance {
            scene_seed,
            outcome: ep.outcome.name().to_owned(),
            skills: ep.plan.len(),
            total_s,
            llm_s: ep.llm.secs,
            stap_s: ep.stap_secs,
            sim_s: ep.sim_secs,
            other_s,
            stap_calls: ep.stap_calls,
            generated_tokens: ep.llm.generated_tokens,
            oracle_skeleton: skeleton.iter().map(ToString::to_string).collect(),
            oracle_plan_s: oracle.secs,
            ratio: total_s / oracle.secs.max(1e-9),
        });
    }
    let report = Report {
        task: task.name.clone(),
        planner: method.name().to_owned(),
        proposer: proposer_name,
        config,
        threads: std::thread::available_parallelism().map_or(1, std::num::NonZero::get),
        median_total_s: med(instances.iter().map(|i| i.total_s)),
        median_llm_s: med(instances.iter().map(|i| i.llm_s)),
        median_stap_s: med(instances.iter().map(|i| i.stap_s)),
        median_sim_s: med(instances.iter().map(|i| i.sim_s)),
        median_other_s: med(instances.iter().map(|i| i.other_s)),
        median_oracle_plan_s: med(instances.iter().map(|i| i.oracle_plan_s)),
        median_ratio: med(instances.iter().map(|i| i.ratio)),
        instances,
    };
    if args.json {
        print_json(&serde_json::to_value(&report)?)?;
    } else {
        println!(
            "{} {} ({}), {} instances on {} threads, STAP policy CEM {} x {}:",
            report.task,
            report.planner,
            report.proposer,
            report.instances.len(),
            report.threads,
            config.stap.iterations,
            config.stap.samples.unwrap_or_default()
        );
        println!(
            "  median per instance {:.2} s: LLM {:.2} s, STAP {:.2} s, simulation {:.2} s, other {:.2} s",
            report.median_total_s,
            report.median_llm_s,
            report.median_stap_s,
            report.median_sim_s,
            report.median_other_s
        );
        println!(
            "  baseline: one STAP plan of the oracle skeleton {:.2} s (median); an instance costs {:.1}x that (median of per-instance ratios)",
            report.median_oracle_plan_s, report.median_ratio
        );
    }
    Ok(ExitCode::SUCCESS)
}
