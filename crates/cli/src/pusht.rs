//! `vigil pusht variations|replay|coverage`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context as _, bail};
use clap::Subcommand;
use serde::Deserialize;
use serde_json::json;
use vigil_core::Env as _;
use vigil_envs::pusht::{GOAL_POSE, Pose2, PushTConfig, PushTEnv, Variation, write_gif};

use crate::util::{print_json, read_json};

/// PushT commands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// List the named variations (in- and out-of-distribution).
    Variations {
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Replay actions from an initial state; prints one JSON line per step.
    ///
    /// FILE: {"initial_state": [agent_x, agent_y, block_x, block_y, block_angle], "actions": [[x, y], ...],
    /// "legacy_reset": false, "variation_seed": 0}. With "legacy_reset": true the state is placed as
    /// gym-pusht's reset(options={"reset_to_state": ...}) places it (the block rotates about its centre of
    /// gravity after its position is set); otherwise the block's origin lands exactly at block_x, block_y.
    Replay {
        /// The JSON file.
        #[arg(long)]
        input: PathBuf,
        /// Variation whose parameters the episode uses (drawn from "variation_seed").
        #[arg(long, default_value = "default")]
        variation: String,
        /// Also write the replay as a GIF (512 x 512) here.
        #[arg(long)]
        gif: Option<PathBuf>,
    },
    /// Coverage of block poses: FILE {"poses": [[block_x, block_y, block_angle], ...]} -> {"coverage": [...]}.
    Coverage {
        /// The JSON file.
        #[arg(long)]
        input: PathBuf,
        /// Variation (its T shape is used; drawn from "variation_seed" in FILE, default 0).
        #[arg(long, default_value = "default")]
        variation: String,
    },
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ReplayFile {
    initial_state: Vec<f64>,
    actions: Vec<Vec<f64>>,
    #[serde(default)]
    legacy_reset: bool,
    #[serde(default)]
    variation_seed: u64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CoverageFile {
    poses: Vec<Vec<f64>>,
    #[serde(default)]
    variation_seed: u64,
}

/// Runs a PushT command.
pub fn run(command: Command) -> anyhow::Result<ExitCode> {
    match command {
        Command::Variations { json } => {
            if json {
                let list: Vec<_> = Variation::ALL
                    .iter()
                    .map(|v| json!({"name": v.name(), "description": v.description(), "in_distribution": v.in_distribution()}))
                    .collect();
                print_json(&json!({ "variations": list }))?;
            } else {
                for v in Variation::ALL {
                    let tag = if v.in_distribution() {
                        "in-dist"
                    } else {
                        "OOD"
                    };
                    println!("{:<16} {tag:<8} {}", v.name(), v.description());
                }
            }
        }
        Command::Replay {
            input,
            variation,
            gif,
        } => replay(&input, &variation, gif.as_deref())?,
        Command::Coverage { input, variation } => {
            let file: CoverageFile = read_json(&input)?;
            let variation = Variation::from_name(&variation)?;
            let shape = variation.sample(file.variation_seed).shape;
            let mut out = Vec::with_capacity(file.poses.len());
            for (i, p) in file.poses.iter().enumerate() {
                let [x, y, a] = p.as_slice() else {
                    bail!(
                        "{}: poses[{i}] = {p:?} must be [block_x, block_y, block_angle]",
                        input.display()
                    );
                };
                if !(x.is_finite() && y.is_finite() && a.is_finite()) {
                    bail!("{}: poses[{i}] = {p:?} must be finite", input.display());
                }
                out.push(shape.coverage(&Pose2::new(*x, *y, *a), &GOAL_POSE));
            }
            print_json(&json!({ "coverage": out }))?;
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn replay(
    input: &std::path::Path,
    variation: &str,
    gif: Option<&std::path::Path>,
) -> anyhow::Result<()> {
    let file: ReplayFile = read_json(input)?;
    let state: [f64; 5] = file.initial_state.as_slice().try_into().map_err(|_| {
        anyhow::anyhow!(
            "{}: initial_state = {:?} must have 5 values [agent_x, agent_y, block_x, block_y, block_angle]",
            input.display(),
            file.initial_state
        )
    })?;
    let variation = Variation::from_name(variation)?;
    // No step limit, no early termination: replay every action given.
    let config = PushTConfig {
        variation,
        max_episode_steps: file.actions.len().max(1),
        terminate_on_success: false,
        ..PushTConfig::default()
    };
    let mut env = PushTEnv::new(config);
    env.reset_to_state(state, file.legacy_reset, file.variation_seed)
        .with_context(|| format!("{}: initial_state", input.display()))?;
    let mut frames = Vec::new();
    if gif.is_some() {
        frames.push(env.render(512, false));
    }
    let mut out = std::io::stdout().lock();
    for (i, a) in file.actions.iter().enumerate() {
        let step = env
            .step(a)
            .with_context(|| format!("{}: actions[{i}] = {a:?}", input.display()))?;
        let line = json!({
            "step": i,
            "state": step.obs.state,
            "reward": step.reward,
            "coverage": step.info.coverage,
            "done": step.info.success,
        });
        serde_json::to_writer(&mut out, &line)?;
        std::io::Write::write_all(&mut out, b"\n")?;
        if gif.is_some() {
            frames.push(env.render(512, true));
        }
    }
    if let Some(path) = gif {
        write_gif(path, &frames, env.control_hz())?;
    }
    Ok(())
}
