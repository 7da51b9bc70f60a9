//! `vigil quickstart`: the most complete pipeline that exists so far, on the embedded defaults.
//!
//! Today: collect scripted-expert demonstrations on PushT (with observation images), validate the dataset,
//! replay the first episode from the dataset into a GIF, sample a scene for each table-domain task and
//! render one, print where everything went. Later systems (diffusion policy, STAC, CUPID, STAP,
//! Text2Motion) extend it.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use crate::collect::{CollectArgs, EpisodeArgs, collect, replay_episode_gif};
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
}

/// Runs the quickstart.
pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    let started = Instant::now();
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let demos = args.out.join("pusht-demos");
    println!(
        "[1/4] collecting {} PushT demonstrations with the scripted expert (seeds {}..{})",
        args.episodes,
        args.seed,
        args.seed + args.episodes as u64
    );
    let collect_args = CollectArgs {
        episodes: EpisodeArgs {
            episodes: args.episodes,
            seed: args.seed,
            quality: "high".into(),
            variation: "default".into(),
            threads: None,
        },
        out: demos.clone(),
        images: true,
        resume: false,
        overwrite: true,
        stop_after: None,
    };
    let summaries = collect(&collect_args, "vigil quickstart")?;
    let successes = summaries.iter().filter(|s| s.success).count();
    println!(
        "      {successes}/{} succeeded; dataset at {}",
        summaries.len(),
        demos.display()
    );

    println!("[2/4] validating the dataset");
    let report = vigil_data::validate(&demos)?;
    println!("      {report}");
    if !report.is_valid() {
        bail!("the dataset vigil just wrote does not validate");
    }

    println!("[3/4] replaying episode 0 from the dataset (seed + recorded actions) into a GIF");
    let gif = args.out.join("pusht-episode-000000.gif");
    let replay = replay_episode_gif(&demos, 0, &gif)?;
    println!(
        "      {} ({} steps; the replay reproduces the recorded states to {:.1e} px)",
        gif.display(),
        replay.steps,
        replay.max_state_error
    );

    println!(
        "[4/4] sampling a scene for each of the 16 table-domain tasks (STAP, Text2Motion), seed {}",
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

    println!(
        "done in {:.1} s. Next: `vigil dataset info {}`",
        started.elapsed().as_secs_f64(),
        demos.display()
    );
    Ok(ExitCode::SUCCESS)
}
