//! Receding-horizon rollouts of a diffusion policy on PushT, and their recording.
//!
//! The loop is the generic [`runner::run_receding_horizon`] with [`PushTAdapter`] (keypoints in,
//! `[x, y]` out) and [`PushTRecorder`] as the last observer; a caller's observer (a monitor, a GIF
//! writer) runs before the recorder ([`rollout_pusht_with`]). At every inference step the runner samples `1 + B` chunks in one batch: chunk 0 is executed
//! (its [`executed_range`](crate::diffusion::DiffusionPolicyConfig::executed_range), up to the end of
//! the episode), the other `B` are an independent batch from the same distribution kept for the failure
//! detectors (STAC compares consecutive batches). With `B = 0` only the executed chunk is sampled, so
//! recording costs nothing when it is off.
//!
//! ## Recorded dataset (LeRobot v2.1 layout, one row per inference step)
//! | column | shape | meaning |
//! | --- | --- | --- |
//! | `observation.window` | `[n_obs, obs_dim]` | the observation window the policy conditioned on (the first observation repeated at the start) |
//! | `observation.state` | `[5]` | PushT state at the inference step |
//! | `action.chunk` | `[h, A]` | the predicted chunk that was executed (raw units) |
//! | `action.samples` | `[B, h, A]` | the extra batch of sampled chunks (only when `B > 0`) |
//! | `env_step` | `[1]` int64 | environment step at which the policy was queried |
//! | `executed_steps` | `[1]` int64 | actions of `action.chunk` executed (fewer than `k` at the end) |
//! | `next.reward`, `next.coverage` | `[1]` | after the executed actions |
//! | `next.success` | `[1]` bool | success reached during the executed actions |
//! | `observation.image` | `[96, 96, 3]` image | frame at the inference step (optional) |
//!
//! Episode metadata (`meta/episodes.jsonl`): `seed`, `variation`, `success`, `max_coverage`,
//! `final_coverage`, `env_steps`, `sample_seed`, `execution_horizon` (`k`: consecutive chunks
//! overlap in `h - k` actions, `prev[k..h]` against `curr[0..h-k]`).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use serde_json::json;
use vigil_core::observer::{Executed, OnQuery, Query};
use vigil_core::{ChunkPolicy, Env as _, Flow, RolloutObserver};
use vigil_data::{ColumnData, DatasetWriter, EpisodeBuffer, WriteOptions, columns};
use vigil_envs::pusht::{PushTConfig, PushTEnv, PushTObs, RgbImage};
use vigil_nn::scheduler::Sampler;

use crate::PolicyError;
use crate::diffusion::DiffusionPolicy;
use crate::runner::{self, EnvAdapter, RunnerOptions};
pub use crate::schema::{PUSHT_TASK, rollout_spec};

/// Observation dimension of the PushT runner: the keypoints (`observation.keypoints`, `[20]`).
pub const PUSHT_OBS_DIM: usize = 20;
/// Action dimension of the PushT runner: the agent's target `[x, y]`.
pub const PUSHT_ACTION_DIM: usize = 2;

/// Success criterion of vigil's PushT evaluations: coverage reaches 0.90 within the step limit.
pub const EVAL_SUCCESS_COVERAGE: f64 = 0.90;

/// Rollout settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RolloutOptions {
    /// Extra sampled chunks recorded per inference step (`B`; 0 = none).
    pub samples: usize,
    /// Sampler override (default: the policy's own).
    pub sampler: Option<Sampler>,
    /// Record the observation image at every inference step.
    pub frames: bool,
    /// Keep a rendered frame of every environment step (for GIFs), this many pixels square (0 = none).
    pub gif_size: u32,
    /// Coverage that counts as success and ends the episode (0.90).
    pub success_coverage: f64,
    /// Environment steps before the episode is cut (300).
    pub max_steps: usize,
    /// Actions executed per inference step (`k`; default: the policy's `n_action_steps`). At most
    /// `horizon - (n_obs_steps - 1)`; the executed actions are always the first `k` of the policy's
    /// executed range, so the overlap between consecutive chunks is `h - k` actions.
    #[serde(default)]
    pub execution_horizon: Option<usize>,
    /// Start from this PushT state `[agent x, agent y, block x, block y, block angle]` instead of the
    /// seeded reset (the reset seed still seeds the variation).
    #[serde(default)]
    pub initial_state: Option<[f64; 5]>,
    /// Run every episode to [`RolloutOptions::max_steps`] (default false: an episode ends when coverage
    /// first reaches [`RolloutOptions::success_coverage`]). The label stays "coverage reached the
    /// threshold at some step"; the first such step is recorded. A failure detector then scores
    /// successes and failures over the same time, so episode length cannot tell them apart.
    #[serde(default)]
    pub fixed_length: bool,
}

impl Default for RolloutOptions {
    fn default() -> Self {
        Self {
            samples: 0,
            sampler: None,
            frames: false,
            gif_size: 0,
            success_coverage: EVAL_SUCCESS_COVERAGE,
            max_steps: PushTConfig::default().max_episode_steps,
            execution_horizon: None,
            initial_state: None,
            fixed_length: false,
        }
    }
}

impl RolloutOptions {
    /// The runner's share of the options.
    pub fn runner_options(&self) -> RunnerOptions {
        RunnerOptions {
            samples: self.samples,
            max_steps: self.max_steps,
            execution_horizon: self.execution_horizon,
        }
    }

    /// The success criterion in words, from the options: "coverage >= 0.9 within 300 steps" for the
    /// defaults.
    pub fn success_criterion(&self) -> String {
        let run = if self.fixed_length {
            " (every episode runs all of them)"
        } else {
            ""
        };
        format!(
            "coverage >= {} within {} steps{run}",
            self.success_coverage, self.max_steps
        )
    }
}

/// One inference step of a rollout.
#[derive(Debug, Clone)]
pub struct InferenceStep {
    /// Environment step at which the policy was queried.
    pub env_step: usize,
    /// The observation window (`[n_obs, obs_dim]`, raw).
    pub obs_window: Vec<f32>,
    /// PushT state at the query.
    pub state: [f32; 5],
    /// The executed predicted chunk `[h, A]`.
    pub chunk: Vec<f32>,
    /// The extra batch `[B, h, A]` (empty when `B = 0`).
    pub samples: Vec<f32>,
    /// The observation image at the query (when recorded).
    pub frame: Option<RgbImage>,
    /// Actions executed from the chunk.
    pub executed: usize,
    /// Reward after the executed actions.
    pub reward: f64,
    /// Coverage after the executed actions.
    pub coverage: f64,
    /// Success reached during the executed actions.
    pub success: bool,
}

/// A finished rollout.
#[derive(Debug, Clone)]
pub struct PushTRollout {
    /// Reset seed.
    pub seed: u64,
    /// Seed of the policy's sampling noise.
    pub sample_seed: u64,
    /// Variation name.
    pub variation: String,
    /// Environment steps taken.
    pub env_steps: usize,
    /// Actions executed per inference step (`k`; fewer only at the end of the episode).
    pub execution_horizon: usize,
    /// Coverage reached [`RolloutOptions::success_coverage`].
    pub success: bool,
    /// The first environment step after which coverage reached
    /// [`RolloutOptions::success_coverage`] (0 when the reset already covers it; `None` for a failure).
    pub success_env_step: Option<usize>,
    /// Highest coverage.
    pub max_coverage: f64,
    /// Coverage at the end.
    pub final_coverage: f64,
    /// The inference steps.
    pub steps: Vec<InferenceStep>,
    /// Every executed action `(x, y)`.
    pub actions: Vec<[f32; 2]>,
    /// The block pose `[x, y, angle]` before the first action and after every executed action (the
    /// angle unwrapped: it accumulates whole turns instead of wrapping).
    pub block_poses: Vec<[f64; 3]>,
    /// Rendered frames of every environment step (when `gif_size > 0`), the first before any action.
    pub gif_frames: Vec<RgbImage>,
    /// The environment's control frequency ([`vigil_core::Env::control_hz`]): the frame rate of
    /// [`Self::gif_frames`].
    pub control_hz: f64,
}

/// Runs one episode of `policy` on PushT from reset seed `seed`, sampling with noise seeded by
/// `sample_seed`.
///
/// # Errors
/// Environment or policy errors.
pub fn rollout_pusht(
    policy: &DiffusionPolicy,
    env_config: &PushTConfig,
    seed: u64,
    sample_seed: u64,
    opts: &RolloutOptions,
) -> Result<PushTRollout, PolicyError> {
    rollout_pusht_with(policy, env_config, seed, sample_seed, opts, &mut ())
}

/// [`rollout_pusht`] with a runtime monitor in the loop: at every inference step, right after sampling
/// and before any of the chunk is executed, `observe(env_step, samples, env)` sees the extra batch of
/// `B` sampled chunks (`[B, h, A]`, raw units; empty when `B = 0`) and the environment (to render the
/// frame a VLM monitor is shown). Returning `false` stops the episode
/// there, before the chunk runs (e.g. to hand over to a human after an alarm); that step is not
/// recorded. [`rollout_pusht_with`] takes any [`RolloutObserver`] instead.
///
/// # Errors
/// Environment or policy errors.
pub fn rollout_pusht_observed(
    policy: &DiffusionPolicy,
    env_config: &PushTConfig,
    seed: u64,
    sample_seed: u64,
    opts: &RolloutOptions,
    observe: &mut dyn FnMut(usize, &[f32], &PushTEnv) -> bool,
) -> Result<PushTRollout, PolicyError> {
    let mut observer =
        OnQuery(|q: &Query<'_, PushTEnv>| Flow::continue_if(observe(q.env_step, q.samples, q.env)));
    rollout_pusht_with(policy, env_config, seed, sample_seed, opts, &mut observer)
}

/// [`rollout_pusht`] with an observer in the loop (a monitor, a GIF writer, ...). It sees every hook
/// before the recorder of the returned [`PushTRollout`]: a query it stops is not recorded.
///
/// # Errors
/// [`PolicyError::Config`] when the policy does not take PushT's keypoints (20) and 2-D actions, or
/// for a bad execution horizon; environment and policy errors.
pub fn rollout_pusht_with<O: RolloutObserver<PushTEnv> + ?Sized>(
    policy: &DiffusionPolicy,
    env_config: &PushTConfig,
    seed: u64,
    sample_seed: u64,
    opts: &RolloutOptions,
    observer: &mut O,
) -> Result<PushTRollout, PolicyError> {
    let pc = policy.config();
    if pc.obs_key != columns::OBSERVATION_KEYPOINTS {
        return Err(PolicyError::Config(format!(
            "the PushT runner feeds {} ({PUSHT_OBS_DIM}) and takes {PUSHT_ACTION_DIM}-D actions; the policy wants {} ({}) -> {}",
            columns::OBSERVATION_KEYPOINTS,
            pc.obs_key,
            pc.obs_dim,
            pc.action_dim
        )));
    }
    let sampler = opts.sampler.unwrap_or(pc.sampler);
    let chunk_policy = policy.with_sampler(sampler);
    rollout_pusht_chunks(&chunk_policy, env_config, seed, sample_seed, opts, observer)
}

/// A rollout of any [`ChunkPolicy`] over PushT's keypoints (`[20]`) and 2-D actions, recorded as
/// [`rollout_pusht`] records it ([`RolloutOptions::sampler`] is the diffusion policy's and is ignored).
///
/// # Errors
/// [`PolicyError::Config`] for other dimensions or a bad execution horizon; environment and policy
/// errors.
pub fn rollout_pusht_chunks<P, O>(
    policy: &P,
    env_config: &PushTConfig,
    seed: u64,
    sample_seed: u64,
    opts: &RolloutOptions,
    observer: &mut O,
) -> Result<PushTRollout, PolicyError>
where
    P: ChunkPolicy + ?Sized,
    O: RolloutObserver<PushTEnv> + ?Sized,
{
    if policy.obs_dim() != PUSHT_OBS_DIM || policy.action_dim() != PUSHT_ACTION_DIM {
        return Err(PolicyError::Config(format!(
            "the PushT runner feeds {} ({PUSHT_OBS_DIM}) and takes {PUSHT_ACTION_DIM}-D actions; the policy wants {} -> {}",
            columns::OBSERVATION_KEYPOINTS,
            policy.obs_dim(),
            policy.action_dim()
        )));
    }
    let mut config = env_config.clone();
    config.terminate_on_success = false;
    config.max_episode_steps = opts.max_steps;
    config.observe_image = opts.frames;
    let mut env = PushTEnv::try_new(config)?;
    let mut rng = vigil_core::rng::seeded(sample_seed);
    let obs = match opts.initial_state {
        Some(state) => env.reset_to_state(state, false, seed)?,
        None => env.reset(seed),
    };
    let range = runner::executed_range(policy, opts.execution_horizon)?;
    let mut recorder = PushTRecorder::new(seed, sample_seed, env_config, range.len(), opts);
    runner::run_receding_horizon(
        &mut env,
        obs,
        policy,
        &PushTAdapter,
        &opts.runner_options(),
        &mut rng,
        &mut (observer, &mut recorder),
    )?;
    Ok(recorder.into_rollout())
}

/// PushT's observation features (the keypoints, `[20]`) and actions (`[x, y]`) for the runner.
#[derive(Debug, Clone, Copy, Default)]
pub struct PushTAdapter;

impl EnvAdapter<PushTEnv> for PushTAdapter {
    type Action = [f64; 2];

    fn features(&self, obs: &PushTObs) -> Vec<f32> {
        obs.keypoints.iter().map(|v| *v as f32).collect()
    }

    fn action(&self, action: &[f32]) -> [f64; 2] {
        [f64::from(action[0]), f64::from(action[1])]
    }
}

/// The observer that records a PushT rollout into a [`PushTRollout`] (inference steps, executed
/// actions, block poses, GIF frames) and ends the episode once coverage reaches
/// [`RolloutOptions::success_coverage`] (also before the first query, when the reset already covers it),
/// unless [`RolloutOptions::fixed_length`] asks for every step.
#[derive(Debug, Clone)]
pub struct PushTRecorder {
    rollout: PushTRollout,
    success_coverage: f64,
    gif_size: u32,
    fixed_length: bool,
}

impl PushTRecorder {
    /// A recorder of the episode of `seed` / `sample_seed` executing `execution_horizon` actions per
    /// inference step.
    pub fn new(
        seed: u64,
        sample_seed: u64,
        env_config: &PushTConfig,
        execution_horizon: usize,
        opts: &RolloutOptions,
    ) -> Self {
        Self {
            rollout: PushTRollout {
                seed,
                sample_seed,
                variation: env_config.variation.name().to_string(),
                env_steps: 0,
                execution_horizon,
                success: false,
                success_env_step: None,
                max_coverage: 0.0,
                final_coverage: 0.0,
                steps: Vec::new(),
                actions: Vec::new(),
                block_poses: Vec::new(),
                gif_frames: Vec::new(),
                control_hz: 0.0,
            },
            success_coverage: opts.success_coverage,
            gif_size: opts.gif_size,
            fixed_length: opts.fixed_length,
        }
    }

    /// The recorded rollout.
    pub fn into_rollout(self) -> PushTRollout {
        self.rollout
    }
}

fn block_pose(env: &PushTEnv) -> [f64; 3] {
    let p = env.sim_state().block;
    [p.x, p.y, p.angle_rad]
}

impl RolloutObserver<PushTEnv> for PushTRecorder {
    fn begin(&mut self, env: &PushTEnv, _obs: &PushTObs) -> Flow {
        let r = &mut self.rollout;
        r.max_coverage = env.coverage();
        r.final_coverage = env.coverage();
        r.block_poses.push(block_pose(env));
        r.control_hz = env.control_hz();
        if self.gif_size > 0 {
            r.gif_frames.push(env.render(self.gif_size, false));
        }
        r.success = r.max_coverage >= self.success_coverage;
        if r.success {
            r.success_env_step = Some(0);
        }
        Flow::continue_if(!r.success || self.fixed_length)
    }

    fn before_execute(&mut self, q: &Query<'_, PushTEnv>) -> Flow {
        self.rollout.steps.push(InferenceStep {
            env_step: q.env_step,
            obs_window: q.obs_window.to_vec(),
            state: q.obs.state.map(|v| v as f32),
            chunk: q.chunk.to_vec(),
            samples: q.samples.to_vec(),
            frame: q.obs.image.clone(),
            executed: 0,
            reward: 0.0,
            coverage: self.rollout.final_coverage,
            success: false,
        });
        Flow::Continue
    }

    fn after_step(&mut self, x: &Executed<'_, PushTEnv>) -> Flow {
        let r = &mut self.rollout;
        r.actions.push([x.action[0], x.action[1]]);
        let [bx, by, angle] = block_pose(x.env);
        let last = r.block_poses.last().map_or(angle, |p| p[2]);
        // The step's rotation is far below half a turn.
        let unwrapped = vigil_envs::pusht::geometry::unwrap_angle(last, angle);
        r.block_poses.push([bx, by, unwrapped]);
        r.env_steps = x.env_steps;
        let coverage = x.step.info.coverage;
        r.final_coverage = coverage;
        r.max_coverage = r.max_coverage.max(coverage);
        if self.gif_size > 0 {
            r.gif_frames.push(x.env.render(self.gif_size, true));
        }
        let reached = coverage >= self.success_coverage;
        if reached && !r.success {
            r.success_env_step = Some(x.env_steps);
        }
        r.success |= reached;
        if let Some(step) = r.steps.last_mut() {
            step.executed += 1;
            step.reward = x.step.reward;
            step.coverage = coverage;
            step.success = reached;
        }
        Flow::continue_if(!reached || self.fixed_length)
    }
}

/// The episode buffer of a rollout (see the module docs).
///
/// # Errors
/// A PNG encoding error of a frame.
pub fn rollout_buffer(
    r: &PushTRollout,
    opts: &RolloutOptions,
) -> Result<EpisodeBuffer, PolicyError> {
    let mut b = EpisodeBuffer::new(PUSHT_TASK);
    b.success = Some(r.success);
    b.set(
        columns::OBSERVATION_WINDOW,
        r.steps
            .iter()
            .flat_map(|s| s.obs_window.iter().copied())
            .collect::<Vec<f32>>(),
    );
    b.set(
        columns::OBSERVATION_STATE,
        r.steps.iter().flat_map(|s| s.state).collect::<Vec<f32>>(),
    );
    b.set(
        columns::ACTION_CHUNK,
        r.steps
            .iter()
            .flat_map(|s| s.chunk.iter().copied())
            .collect::<Vec<f32>>(),
    );
    b.set(
        columns::ENV_STEP,
        r.steps
            .iter()
            .map(|s| s.env_step as i64)
            .collect::<Vec<i64>>(),
    );
    b.set(
        columns::EXECUTED_STEPS,
        r.steps
            .iter()
            .map(|s| s.executed as i64)
            .collect::<Vec<i64>>(),
    );
    b.set(
        columns::NEXT_REWARD,
        r.steps
            .iter()
            .map(|s| s.reward as f32)
            .collect::<Vec<f32>>(),
    );
    b.set(
        columns::NEXT_COVERAGE,
        r.steps
            .iter()
            .map(|s| s.coverage as f32)
            .collect::<Vec<f32>>(),
    );
    b.set(
        columns::NEXT_SUCCESS,
        r.steps.iter().map(|s| s.success).collect::<Vec<bool>>(),
    );
    if opts.samples > 0 {
        b.set(
            columns::ACTION_SAMPLES,
            r.steps
                .iter()
                .flat_map(|s| s.samples.iter().copied())
                .collect::<Vec<f32>>(),
        );
    }
    if opts.frames {
        let mut pngs = Vec::with_capacity(r.steps.len());
        for s in &r.steps {
            let png = match &s.frame {
                Some(f) => f.to_png()?,
                None => Vec::new(),
            };
            pngs.push(png);
        }
        b.set(columns::OBSERVATION_IMAGE, ColumnData::Image(pngs));
    }
    b.extra.insert("seed".into(), r.seed.into());
    b.extra.insert("sample_seed".into(), r.sample_seed.into());
    b.extra
        .insert("variation".into(), r.variation.clone().into());
    b.extra.insert("max_coverage".into(), json!(r.max_coverage));
    b.extra
        .insert("final_coverage".into(), json!(r.final_coverage));
    b.extra.insert("env_steps".into(), r.env_steps.into());
    b.extra
        .insert("execution_horizon".into(), r.execution_horizon.into());
    b.extra
        .insert("success_coverage".into(), json!(opts.success_coverage));
    b.extra
        .insert("fixed_length".into(), opts.fixed_length.into());
    if let Some(step) = r.success_env_step {
        b.extra.insert("success_env_step".into(), step.into());
    }
    Ok(b)
}

/// Writes the GIF of a rollout recorded with `gif_size > 0` into `dir` (created if needed) as
/// `seed<seed>_<success|failure>.gif`, at the environment's control rate; returns its path.
///
/// # Errors
/// [`PolicyError::Io`] when `dir` cannot be created; encoding and write errors (a rollout without
/// frames has none to write).
pub fn write_rollout_gif(dir: &Path, r: &PushTRollout) -> Result<PathBuf, PolicyError> {
    let outcome = if r.success { "success" } else { "failure" };
    let path = dir.join(format!("seed{}_{outcome}.gif", r.seed));
    std::fs::create_dir_all(dir).map_err(|source| PolicyError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    vigil_envs::pusht::write_gif(&path, &r.gif_frames, r.control_hz)?;
    Ok(path)
}

/// Creates (atomically, in a staging directory) the dataset of recorded rollouts of `policy` on
/// `env_config` at `out` ([`rollout_spec`]); add episodes with [`write_rollouts`].
///
/// # Errors
/// Dataset errors (e.g. `out` exists and `write.overwrite` is not set), naming the path.
pub fn create_rollout_dataset(
    out: &Path,
    policy: &DiffusionPolicy,
    env_config: &PushTConfig,
    opts: &RolloutOptions,
    write: WriteOptions,
) -> Result<DatasetWriter, PolicyError> {
    let spec = rollout_spec(policy, env_config, opts);
    Ok(DatasetWriter::create_with(out, spec, write)?)
}

/// Appends `rollouts` to `writer` as episodes ([`rollout_buffer`]), and writes each one's GIF into
/// `gif_dir` when given ([`write_rollout_gif`]).
///
/// # Errors
/// [`PolicyError::Episode`] naming the episode whose buffer, write or GIF failed.
pub fn write_rollouts(
    writer: &mut DatasetWriter,
    rollouts: &[PushTRollout],
    opts: &RolloutOptions,
    gif_dir: Option<&Path>,
) -> Result<(), PolicyError> {
    write_rollouts_from(writer, 0, rollouts, opts, gif_dir)
}

/// [`write_rollouts`] of the episodes of a set from index `first` on (what errors name).
///
/// # Errors
/// As [`write_rollouts`].
pub fn write_rollouts_from(
    writer: &mut DatasetWriter,
    first: usize,
    rollouts: &[PushTRollout],
    opts: &RolloutOptions,
    gif_dir: Option<&Path>,
) -> Result<(), PolicyError> {
    for (index, r) in (first..).zip(rollouts) {
        let episode = |source: PolicyError| PolicyError::Episode {
            index,
            seed: r.seed,
            source: Box::new(source),
        };
        let buffer = rollout_buffer(r, opts).map_err(episode)?;
        writer.add_episode(&buffer).map_err(|e| episode(e.into()))?;
        if let Some(dir) = gif_dir {
            write_rollout_gif(dir, r).map_err(episode)?;
        }
    }
    Ok(())
}
