//! `vigil export lerobot|predictions` and `vigil import lerobot`: the diffusion policy both ways
//! with LeRobot (`vigil_policy::lerobot`).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context as _, bail};
use clap::{Args, Subcommand};
use vigil_policy::diffusion::DiffusionPolicy;
use vigil_policy::lerobot::{self, ObsSplit, PredictRequest};

use crate::util::{print_json, read_json, write_atomic};

/// Export commands.
#[derive(Debug, Subcommand)]
pub enum ExportCommand {
    /// Write a vigil diffusion policy as a LeRobot 0.4.4 `pretrained_model` folder (config.json,
    /// model.safetensors with LeRobot's names, the normaliser pipelines), loadable with
    /// `DiffusionPolicy.from_pretrained(DIR)` and `make_pre_post_processors(config, pretrained_path=DIR)`.
    Lerobot(ExportArgs),
    /// Denoise given initial noise and evaluate the network at given timesteps, as JSON (compare
    /// with another implementation fed the same noise). Input: `{"obs_window", "batch", "noise",
    /// "timesteps", "sampler"}`; output: `{"sampler", "cond", "chunk_normalized", "chunk", "eps"}`.
    Predictions(PredictArgs),
}

/// Import commands.
#[derive(Debug, Subcommand)]
pub enum ImportCommand {
    /// Turn a state-based LeRobot diffusion policy folder (LeRobot 0.4 layout) into a vigil policy
    /// directory that `vigil eval pusht` and `vigil rollout pusht` run (PushT-shaped policies:
    /// observation.state of 2 values + observation.environment_state of 18).
    Lerobot(ImportArgs),
}

/// `vigil export lerobot`.
#[derive(Debug, Args)]
pub struct ExportArgs {
    /// The vigil policy directory (policy.json + model.safetensors).
    #[arg(long)]
    policy: PathBuf,
    /// The LeRobot folder to write.
    #[arg(long)]
    out: PathBuf,
    /// Observation dimensions that become LeRobot's observation.state (the rest, in order,
    /// observation.environment_state). Default for observation.keypoints (20 values): 18,19 (the agent).
    #[arg(long, value_delimiter = ',')]
    state_dims: Option<Vec<usize>>,
    /// Replace a folder that already holds a config.json.
    #[arg(long)]
    overwrite: bool,
}

/// `vigil export predictions`.
#[derive(Debug, Args)]
pub struct PredictArgs {
    /// The vigil policy directory.
    #[arg(long)]
    policy: PathBuf,
    /// The request (JSON).
    #[arg(long)]
    input: PathBuf,
    /// Where to write the response (JSON); stdout when absent.
    #[arg(long)]
    out: Option<PathBuf>,
}

/// `vigil import lerobot`.
#[derive(Debug, Args)]
pub struct ImportArgs {
    /// The LeRobot folder (config.json, model.safetensors, policy_preprocessor.json, ...).
    dir: PathBuf,
    /// The vigil policy directory to write.
    #[arg(long)]
    out: PathBuf,
    /// Replace a directory that already holds a policy.json.
    #[arg(long)]
    overwrite: bool,
}

fn refuse_existing(dir: &Path, file: &str, overwrite: bool) -> anyhow::Result<()> {
    if !overwrite && dir.join(file).exists() {
        bail!(
            "{} already holds {file}: pass --overwrite to replace it",
            dir.display()
        );
    }
    Ok(())
}

/// Runs an export command.
pub fn run_export(command: ExportCommand) -> anyhow::Result<ExitCode> {
    match command {
        ExportCommand::Lerobot(a) => {
            refuse_existing(&a.out, lerobot::CONFIG_FILE, a.overwrite)?;
            let policy = DiffusionPolicy::load(&a.policy)
                .with_context(|| format!("loading the policy {}", a.policy.display()))?;
            let split = match a.state_dims {
                Some(dims) => ObsSplit::new(policy.config().obs_dim, dims)?,
                None => ObsSplit::default_for(policy.config())?,
            };
            let summary = lerobot::export_lerobot(&policy, &split, &a.out)
                .with_context(|| format!("exporting to {}", a.out.display()))?;
            print_json(&summary)?;
        }
        ExportCommand::Predictions(a) => {
            let policy = DiffusionPolicy::load(&a.policy)
                .with_context(|| format!("loading the policy {}", a.policy.display()))?;
            let request: PredictRequest = read_json(&a.input)?;
            let response = lerobot::predict(&policy, &request)
                .with_context(|| format!("predicting for {}", a.input.display()))?;
            match a.out {
                Some(path) => write_atomic(&path, &serde_json::to_vec(&response)?)?,
                None => print_json(&response)?,
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// Runs an import command.
pub fn run_import(command: ImportCommand) -> anyhow::Result<ExitCode> {
    match command {
        ImportCommand::Lerobot(a) => {
            refuse_existing(&a.out, vigil_policy::diffusion::CONFIG_FILE, a.overwrite)?;
            let summary = lerobot::import_lerobot_to(&a.dir, &a.out)
                .with_context(|| format!("importing {}", a.dir.display()))?;
            print_json(&summary)?;
        }
    }
    Ok(ExitCode::SUCCESS)
}
