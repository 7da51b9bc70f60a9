//! `vigil quickstart`: the most complete pipeline that exists so far, on the embedded defaults.
//!
//! Today: collect scripted-expert demonstrations on PushT (with observation images), validate the dataset,
//! replay the first episode from the dataset into a GIF, roll out the shipped diffusion policy in and out
//! of distribution into GIFs, sample a scene for each table-domain task and render one, print where
//! everything went, try the shipped skill models on fresh table scenes, plan and execute a STAP task,
//! run one Text2Motion instruction end to end (the local LLM, then the scripted control), and score the
//! step-1 demonstrations with CUPID against fresh rollouts of the shipped policy.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use crate::collect::{CollectArgs, EpisodeArgs, collect};
use anyhow::{Context as _, bail};

/// `vigil quickstart` options.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Output directory.
    #[arg(long, default_value = "out/quickstart")]
    out: PathBuf,
    /// Demonstrations to collect.
    #[arg(long, default_value_t = 8)]
    episodes: usize,
    /// First seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The diffusion policy to roll out (shipped in the repository, made by `vigil train pusht-dp`).
    #[arg(long, default_value = "models/pusht-dp")]
    policy: PathBuf,
    /// Policy rollouts per variation (in distribution, then `scale-ood`).
    #[arg(long, default_value_t = 2)]
    rollouts: usize,
    /// The skill library to try (shipped in the repository, made by `vigil skills train`).
    #[arg(long, default_value = "models/table-skills")]
    skills: PathBuf,
    /// Fresh feasible scenes per shipped skill in step 6.
    #[arg(long, default_value_t = 20)]
    skill_scenes: usize,
    /// Who proposes in step 8's Text2Motion instruction: `llm` (the local SmolLM2-135M, fetched on
    /// first use), `scripted` (the symbolic TAMP planner, a control), or both, in that order.
    #[arg(long, value_delimiter = ',', default_value = "llm,scripted")]
    t2m_proposer: Vec<String>,
    /// Policy rollouts CUPID attributes in step 9 (in distribution, recorded).
    #[arg(long, default_value_t = 6)]
    curate_rollouts: usize,
    /// Optionally a VLM beside STAC in step 4 (Sentinel); none by default, as none is reachable here.
    #[command(flatten)]
    vlm: crate::monitor_vlm::VlmArgs,
}

/// Runs the quickstart.
pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    let started = Instant::now();
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let demos = collect_demos(args)?;
    validate_and_replay(args, &demos)?;
    monitor_policy(args)?;
    sample_table_scenes(args)?;
    try_skills(args)?;
    plan_task(args)?;
    instruct(args)?;
    curate_demos(args, &demos)?;
    println!(
        "done in {:.1} s. Next: `vigil dataset info {}`",
        started.elapsed().as_secs_f64(),
        demos.display()
    );
    Ok(ExitCode::SUCCESS)
}

/// Step 1: expert demonstrations with images; returns the dataset's directory.
fn collect_demos(args: &Args) -> anyhow::Result<PathBuf> {
    let demos = args.out.join("pusht-demos");
    println!(
        "[1/9] collecting {} PushT demonstrations with the scripted expert (seeds {}..{})",
        args.episodes,
        args.seed,
        args.seed + args.episodes as u64
    );
    let collect_args = CollectArgs {
        episodes: EpisodeArgs {
            episodes: args.episodes,
            seed: args.seed,
            quality: Some("high".into()),
            expert_config: None,
            variation: "default".into(),
            threads: None,
        },
        out: demos.clone(),
        images: true,
        resume: false,
        overwrite: true,
        stop_after: None,
        dataset_version: vigil_data::Version::default(),
    };
    let summaries = collect(&collect_args, "vigil quickstart")?;
    let successes = summaries.iter().filter(|s| s.success).count();
    println!(
        "      {successes}/{} succeeded; dataset at {}",
        summaries.len(),
        demos.display()
    );
    Ok(demos)
}

/// Steps 2 and 3: validate the demonstrations, replay episode 0 from the dataset into a GIF.
fn validate_and_replay(args: &Args, demos: &Path) -> anyhow::Result<()> {
    println!("[2/9] validating the dataset");
    let report = vigil_data::validate(demos)?;
    println!("      {report}");
    if !report.is_valid() {
        bail!("the dataset vigil just wrote does not validate");
    }

    println!("[3/9] replaying episode 0 from the dataset (seed + recorded actions) into a GIF");
    let gif = args.out.join("pusht-episode-000000.gif");
    let replay = vigil_policy::collect::replay_episode_gif(demos, 0, &gif, 256)?;
    println!(
        "      {} ({} steps; the replay reproduces the recorded states to {:.1e} px)",
        gif.display(),
        replay.steps,
        replay.max_state_error
    );
    Ok(())
}

/// Step 4: the shipped policy in and out of distribution with Sentinel live, then the detection table.
fn monitor_policy(args: &Args) -> anyhow::Result<()> {
    let calibration_path = args.policy.join("monitor/stac-mmd.json");
    let calibration = vigil_monitor::Calibration::load(&calibration_path).with_context(|| {
        format!(
            "loading the shipped STAC calibration {}",
            calibration_path.display()
        )
    })?;
    let fitted: vigil_monitor::FittedScore = serde_json::from_value(calibration.config.clone())
        .with_context(|| format!("{}: config", calibration_path.display()))?;
    let batch = fitted.batch.unwrap_or(128);
    println!(
        "[4/9] rolling out the diffusion policy in {} ({} episodes per variation, seeds from 100000) with STAC \
         live: {batch} sampled chunks per inference step, alarm when the cumulative MMD exceeds {:.3} \
         (calibrated on {} successful rollouts, delta {})",
        args.policy.display(),
        args.rollouts,
        calibration.threshold,
        calibration.episodes,
        calibration.delta
    );
    let policy = vigil_policy::diffusion::DiffusionPolicy::load(&args.policy)
        .with_context(|| format!("loading the shipped policy {}", args.policy.display()))?;
    let opts = vigil_policy::rollout::RolloutOptions {
        gif_size: 256,
        samples: batch,
        ..Default::default()
    };
    // The same monitoring path as `vigil rollout pusht --stac CAL [--vlm ..]`.
    let live = crate::monitor_vlm::LiveSentinel::from_args(
        Some(&calibration_path),
        None,
        &args.vlm,
        false,
        batch,
    )?
    .context("Sentinel needs the STAC calibration")?;
    match live.inner().vlm() {
        Some(v) => println!(
            "      and the VLM monitor ({}) on its own schedule: Sentinel = STAC OR VLM",
            v.row_name()
        ),
        None => println!(
            "      (no VLM monitor: pass --vlm openai|anthropic --vlm-model NAME [--vlm-base-url URL] to run \
             Sentinel = STAC OR VLM; docs/monitor.md)"
        ),
    }
    let mut scored = Vec::new();
    for variation in ["default", "scale-ood"] {
        let set = vigil_policy::episodes::EpisodeSet {
            episodes: args.rollouts,
            first_seed: 100_000,
            env: vigil_envs::pusht::PushTConfig {
                variation: vigil_envs::pusht::Variation::from_name(variation)?,
                ..Default::default()
            },
            options: opts.clone(),
        };
        // Exactly `vigil rollout pusht --stac CAL [--vlm ..]`'s path: alarms print as they happen.
        let monitored = crate::policy::run_monitored(&policy, &set, None, variation, Some(&live))?;
        for (r, record) in monitored {
            let record = record.context("Sentinel kept no record")?;
            scored.push((
                variation,
                print_episode(args, variation, &r, &record, &calibration)?,
            ));
        }
    }
    print_detection_table(&scored, calibration.threshold)
}

/// The detection table of step 4 (positive = failed episode), per variation and over both.
fn print_detection_table(
    scored: &[(&str, vigil_monitor::EpisodeScores)],
    threshold: f64,
) -> anyhow::Result<()> {
    println!("      detection (positive = failed episode):");
    println!("      | split | episodes | failed | TP | FP | TN | FN |");
    for split in ["default", "scale-ood", "both"] {
        let episodes: Vec<vigil_monitor::EpisodeScores> = scored
            .iter()
            .filter(|(v, _)| split == "both" || *v == split)
            .map(|(_, e)| e.clone())
            .collect();
        let m = vigil_monitor::evaluate(&episodes, threshold)?;
        println!(
            "      | {split} | {} | {} | {} | {} | {} | {} |",
            m.n_episodes,
            m.tp + m.fn_,
            m.tp,
            m.fp,
            m.tn,
            m.fn_
        );
    }
    Ok(())
}

/// Step 5: a scene for each table-domain task, the first rendered.
fn sample_table_scenes(args: &Args) -> anyhow::Result<()> {
    println!(
        "[5/9] sampling a scene for each of the 16 table-domain tasks (STAP, Text2Motion), seed {}",
        args.seed
    );
    let tasks = vigil_envs::table::tasks::builtin_tasks()?;
    let scenes = tasks
        .iter()
        .map(|task| crate::table::sample(task, args.seed))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let (first, scene) = tasks
        .first()
        .zip(scenes.first())
        .context("no built-in table tasks")?;
    let png = args.out.join(format!("table-{}.png", first.name));
    crate::util::write_atomic(&png, &vigil_envs::table::render(scene, 400).to_png()?)?;
    println!(
        "      all {} sampled; {} ({}): {}",
        tasks.len(),
        png.display(),
        first.name,
        vigil_envs::table::predicates::describe(scene).join(", ")
    );

    Ok(())
}

/// Step 6: each shipped skill's actor, one try, on fresh feasible scenes, beside a random action.
fn try_skills(args: &Args) -> anyhow::Result<()> {
    println!(
        "[6/9] the shipped skill library ({}): each actor's mean action, one try, on {} fresh feasible \
         scenes (seed {}; the full evaluation: `vigil skills eval`, results/skills.md)",
        args.skills.display(),
        args.skill_scenes,
        args.seed
    );
    let config = vigil_skills::eval::EvalConfig {
        scenes: args.skill_scenes,
        seed: args.seed,
        max_sampled: 20 * args.skill_scenes.max(1),
        invalid_inputs: args.skill_scenes,
    };
    let mut any = false;
    for skill in vigil_skills::Skill::ALL {
        let dir = vigil_skills::models::SkillModel::skill_dir(&args.skills, skill);
        if !dir.join("model.json").exists() {
            println!("      {skill}: not shipped yet");
            continue;
        }
        any = true;
        let model = vigil_skills::models::SkillModel::load(&args.skills, skill)
            .with_context(|| format!("loading the {skill} model from {}", args.skills.display()))?;
        let e = vigil_skills::eval::evaluate_skill(&model, None, &config)
            .with_context(|| format!("trying the {skill} model"))?;
        println!(
            "      {skill}: actor {}/{} succeeded, a random action {}/{}",
            e.actor.successes, e.actor.trials, e.random.successes, e.random.trials
        );
    }
    if !any {
        bail!("no skill model in {}", args.skills.display());
    }
    Ok(())
}

/// Step 7: STAP plans Hook Reach 0 with the shipped skills (policy CEM) and executes the plan into a
/// GIF.
fn plan_task(args: &Args) -> anyhow::Result<()> {
    use vigil_plan::run::{Runner, sample_instance, skeleton_of};
    let task = vigil_envs::table::tasks::builtin_task("hook_reach_0")?;
    let skeleton = skeleton_of(&task, None)?;
    let library = vigil_plan::SkillLibrary::load_all(&args.skills)?;
    let table = vigil_envs::table::TableConfig::default();
    let runner = Runner {
        library: &library,
        planner: vigil_plan::PlannerConfig::default().resolved(),
        closed_loop: false,
        table,
    };
    println!(
        "[7/9] STAP: policy CEM (10 x 10,000 candidates) plans {} on scene seed {} with the shipped \
         skills, then the simulator executes the plan (all tasks and methods: `vigil plan eval`, \
         results/stap.md)",
        task.name, args.seed
    );
    let state = sample_instance(&task, args.seed, &table)?;
    let (ep, visited) = runner.run_episode(&task, &state, &skeleton, args.seed)?;
    print_steps(&ep.steps, 6);
    let gif = args.out.join("stap_hook_reach_0.gif");
    crate::util::write_table_gif(&gif, &visited)?;
    println!(
        "      predicted success {:.2}, planned in {:.1} s: {} -> {}",
        ep.predicted_success,
        ep.plan_secs,
        ep.outcome.name(),
        gif.display()
    );
    Ok(())
}

/// One line per executed skill: its call, predicted Q and outcome, indented by `indent` spaces.
fn print_steps(steps: &[vigil_plan::run::StepRecord], indent: usize) {
    for s in steps {
        println!(
            "{:indent$}{:<24} predicted Q {:.2}: {}",
            "",
            s.call,
            s.predicted_q,
            s.failure.as_deref().unwrap_or("ok")
        );
    }
}

/// Step 8: Text2Motion: one instruction on `lg_po_0`, the hybrid planner, with the local LLM and
/// with the scripted proposer, each executed into a GIF.
fn instruct(args: &Args) -> anyhow::Result<()> {
    use vigil_language::{
        LlmProposer, LlmSettings, Proposer, ScriptedProposer, T2mConfig, T2mRunner, run::true_goal,
    };
    let task = vigil_envs::table::tasks::builtin_task("lg_po_0")?;
    let library = vigil_plan::SkillLibrary::load_all(&args.skills)?;
    let table = vigil_envs::table::TableConfig::default();
    let runner = T2mRunner {
        library: &library,
        config: T2mConfig::default(),
        table,
    };
    let state = vigil_plan::run::sample_instance(&task, args.seed, &table)?;
    println!(
        "[8/9] Text2Motion: \"{}\" on {} scene seed {}, hybrid planner (shooting, else greedy \
         steps), STAP policy CEM 5 x 1,000 inside (all tasks and planners: `vigil instruct --task all`, \
         results/text2motion.md)",
        task.instruction.as_deref().unwrap_or(""),
        task.name,
        args.seed
    );
    for who in &args.t2m_proposer {
        let model;
        let mut proposer: Box<dyn Proposer + '_> = match who.as_str() {
            "llm" => {
                model =
                    vigil_models::LocalModel::load_default().context("loading the local LLM")?;
                Box::new(LlmProposer::new(&model, LlmSettings::default()))
            }
            "scripted" => Box::new(ScriptedProposer::new(
                &state,
                true_goal(&task),
                runner.config.max_depth,
            )?),
            other => bail!("--t2m-proposer `{other}`: one of llm, scripted"),
        };
        let (ep, visited) = runner.run(&task, &state, args.seed, proposer.as_mut())?;
        println!("      {}:", ep.proposer);
        if let Some(g) = &ep.goal {
            println!(
                "        goal answer {} -> predicted goal {}{}",
                g.raw.trim(),
                g.goal.prompt_text(),
                if g.dropped.is_empty() {
                    String::new()
                } else {
                    format!(" ({} alternatives dropped)", g.dropped.len())
                }
            );
        }
        if let Some(f) = ep.planned.as_ref().and_then(|p| p.failure.as_ref()) {
            println!("        planning failure: {f}");
        }
        if who == "llm" && ep.goal.as_ref().is_some_and(|g| g.goal.is_empty()) {
            println!(
                "        (a 135M model rarely writes goal propositions; `vigil instruct --goal-mode rank \
                 --skill-mode rank` lets it choose among well-formed answers instead, docs/text2motion.md)"
            );
        }
        print_steps(&ep.executed, 8);
        let gif = args.out.join(format!("t2m_lg_po_0_{who}.gif"));
        crate::util::write_table_gif(&gif, &visited)?;
        println!(
            "        {} in {:.1} s (LLM {:.1} s, {} tokens generated; STAP {:.1} s) -> {}",
            ep.outcome.name(),
            ep.total_secs,
            ep.llm.secs,
            ep.llm.generated_tokens,
            ep.stap_secs,
            gif.display()
        );
    }
    Ok(())
}

/// Prints one monitored quickstart episode (the VLM's verdicts, the outcome, the GIF written) and
/// returns its scores for the detection table.
fn print_episode(
    args: &Args,
    variation: &str,
    r: &vigil_policy::rollout::PushTRollout,
    record: &vigil_monitor::EpisodeRecord,
    calibration: &vigil_monitor::Calibration,
) -> anyhow::Result<vigil_monitor::EpisodeScores> {
    let seed = r.seed;
    for v in &record.vlm {
        println!(
            "      {variation:<9} seed {seed}: VLM on the video up to inference step {}: {} \
             ({} of {} prompts say failure, {} faulty answers)",
            v.inference_step,
            if v.failure { "FAILURE" } else { "ok" },
            v.failure_votes,
            v.answers.len(),
            v.faults()
        );
    }
    let gif = args.out.join(format!("policy-{variation}-seed{seed}.gif"));
    vigil_envs::pusht::write_gif(&gif, &r.gif_frames, r.control_hz)?;
    let cumulative = vigil_monitor::running_sum(&record.stac.scores);
    let stac_flagged = cumulative.iter().any(|&c| c > calibration.threshold);
    println!(
        "      {variation:<9} seed {seed}: {} after {} steps (max coverage {:.2}), {} -> {}",
        if r.success { "success" } else { "failure" },
        r.env_steps,
        r.max_coverage,
        match (stac_flagged, record.vlm.iter().any(|v| v.failure)) {
            (true, _) => "flagged by STAC",
            (false, true) => "flagged by the VLM",
            (false, false) => "not flagged",
        },
        gif.display()
    );
    Ok(vigil_monitor::EpisodeScores::new(!r.success, cumulative))
}

/// Step 9: CUPID on the step-1 demonstrations: record rollouts of the shipped policy, featurise both
/// (a small projection and few draws, so it takes seconds), score by performance influence and write
/// the filtered dataset.
fn curate_demos(args: &Args, demos: &Path) -> anyhow::Result<()> {
    use vigil_curate::{
        FeaturizeConfig, ProjectorConfig, ProjectorKind, ScoreConfig, Shard, Sources,
    };
    let (dim, draws) = (512, 8);
    println!(
        "[9/9] CUPID: {} recorded rollouts of {} (seeds from 200000) attribute their successes and \
         failures to the step-1 demonstrations (TRAK features: SRHT to d = {dim}, {draws} draws; the \
         thesis's d = 4000 and 64 draws are `vigil curate featurize`'s defaults)",
        args.curate_rollouts,
        args.policy.display()
    );
    let policy = vigil_policy::diffusion::DiffusionPolicy::load(&args.policy)
        .with_context(|| format!("loading the shipped policy {}", args.policy.display()))?;
    let opts = vigil_policy::rollout::RolloutOptions::default();
    let set = vigil_policy::episodes::EpisodeSet {
        episodes: args.curate_rollouts,
        first_seed: 200_000,
        env: vigil_envs::pusht::PushTConfig::default(),
        options: opts.clone(),
    };
    let rollouts_dir = args.out.join("curate/rollouts");
    let mut writer = vigil_policy::rollout::create_rollout_dataset(
        &rollouts_dir,
        &policy,
        &set.env,
        &opts,
        vigil_data::WriteOptions {
            overwrite: true,
            ..vigil_data::WriteOptions::default()
        },
    )?;
    let rollouts: Vec<_> = crate::policy::run_monitored(&policy, &set, None, "rolling out", None)?
        .into_iter()
        .map(|(r, _)| r)
        .collect();
    vigil_policy::rollout::write_rollouts(&mut writer, &rollouts, &opts, None)?;
    writer.finish()?;
    let successes = rollouts.iter().filter(|r| r.success).count();
    let features = args.out.join("curate/features");
    let _ = std::fs::remove_dir_all(&features);
    let started = Instant::now();
    let config = FeaturizeConfig {
        projector: ProjectorConfig {
            kind: ProjectorKind::Srht,
            dim,
            seed: 0,
        },
        draws,
        ..FeaturizeConfig::default()
    };
    let sources = Sources {
        train: demos.to_path_buf(),
        holdout: None,
        rollouts: Some(rollouts_dir.clone()),
    };
    let meta = vigil_curate::featurize(
        &policy,
        &sources,
        &config,
        &features,
        Shard::default(),
        |_| {},
    )?;
    let samples: usize = meta.sets.iter().map(|s| s.rows).sum();
    // A small ridge: with d = 512 and few demonstrations X^T X can be singular.
    let lambda = 1e-3;
    let scores = vigil_curate::curate::score_features(&features, lambda, &ScoreConfig::default())?;
    println!(
        "      {successes} of {} rollouts succeeded; {samples} samples featurised in {:.1} s; \
         performance influence (lambda {lambda}), most helpful first:",
        rollouts.len(),
        started.elapsed().as_secs_f64()
    );
    let mut ranked: Vec<_> = scores.demos.iter().collect();
    ranked.sort_by(|a, b| b.score.total_cmp(&a.score));
    for d in &ranked {
        println!(
            "        demonstration {:>2}  {:+.3e}",
            d.episode_index, d.score
        );
    }
    if successes == 0 || successes == rollouts.len() {
        println!(
            "      (every rollout {}: R is the same sign everywhere, so the scores rank by action influence alone)",
            if successes == 0 {
                "failed"
            } else {
                "succeeded"
            }
        );
    }
    let k = (ranked.len() / 4).max(1);
    if ranked.len() > k {
        let filtered = args.out.join("curate/demos-filtered");
        let report = vigil_curate::curate::write_curated(
            &scores,
            &meta.layout,
            vigil_curate::curate::Curation::Filter(k),
            &filtered,
            vigil_data::ConvertOptions {
                overwrite: true,
                ..vigil_data::ConvertOptions::default()
            },
        )?;
        println!(
            "      filter-{k} wrote {} ({} episodes; removed {:?}); retrain on it with `vigil train pusht-dp --data {}`",
            report.output.display(),
            report.episodes,
            report.removed,
            report.output.display()
        );
    }
    Ok(())
}
