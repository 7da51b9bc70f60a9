//! Receding-horizon rollouts of a diffusion policy on PushT, and their recording.
//!
//! At every inference step the runner samples `1 + B` chunks in one batch: chunk 0 is executed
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

use serde::{Deserialize, Serialize};
use serde_json::json;
use vigil_core::Env as _;
use vigil_data::{ColumnData, DType, DatasetSpec, EpisodeBuffer, FeatureSpec};
use vigil_envs::pusht::{PushTConfig, PushTEnv, RgbImage};
use vigil_nn::scheduler::Sampler;

use crate::PolicyError;
use crate::diffusion::DiffusionPolicy;

/// The task string of PushT rollouts.
pub const PUSHT_TASK: &str = "Push the T-shaped block onto the T-shaped target.";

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
}

impl Default for RolloutOptions {
    fn default() -> Self {
        Self {
            samples: 0,
            sampler: None,
            frames: false,
            gif_size: 0,
            success_coverage: EVAL_SUCCESS_COVERAGE,
            max_steps: 300,
            execution_horizon: None,
            initial_state: None,
        }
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
    rollout_pusht_observed(
        policy,
        env_config,
        seed,
        sample_seed,
        opts,
        &mut |_, _, _| true,
    )
}

/// [`rollout_pusht`] with a runtime monitor in the loop: at every inference step, right after sampling
/// and before any of the chunk is executed, `observe(env_step, samples, env)` sees the extra batch of
/// `B` sampled chunks (`[B, h, A]`, raw units; empty when `B = 0`) and the environment (to render the
/// frame a VLM monitor is shown). Returning `false` stops the episode
/// there, before the chunk runs (e.g. to hand over to a human after an alarm); that step is not
/// recorded.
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
    let pc = policy.config();
    if pc.obs_key != "observation.keypoints" || pc.obs_dim != 20 || pc.action_dim != 2 {
        return Err(PolicyError::Config(format!(
            "the PushT runner feeds observation.keypoints (20) and takes 2-D actions; the policy wants {} ({}) -> {}",
            pc.obs_key, pc.obs_dim, pc.action_dim
        )));
    }
    let mut config = env_config.clone();
    config.terminate_on_success = false;
    config.max_episode_steps = opts.max_steps;
    config.observe_image = opts.frames;
    let mut env = PushTEnv::try_new(config)?;
    let mut rng = vigil_core::rng::seeded(sample_seed);
    let mut obs = match opts.initial_state {
        Some(state) => env.reset_to_state(state, false, seed)?,
        None => env.reset(seed),
    };
    let keypoints = |o: &vigil_envs::pusht::PushTObs| -> Vec<f32> {
        o.keypoints.iter().map(|v| *v as f32).collect()
    };
    let mut history: Vec<Vec<f32>> = vec![keypoints(&obs); pc.n_obs_steps];
    let sampler = opts.sampler.unwrap_or(pc.sampler);
    let (h, a) = (pc.horizon, pc.action_dim);
    let mut range = pc.executed_range();
    if let Some(k) = opts.execution_horizon {
        if k == 0 || range.start + k > h {
            return Err(PolicyError::Config(format!(
                "execution horizon {k} must be in 1..={} (horizon {h}, first executed index {})",
                h - range.start,
                range.start
            )));
        }
        range = range.start..range.start + k;
    }
    let block_pose = |env: &PushTEnv| {
        let p = env.sim_state().block;
        [p.x, p.y, p.angle_rad]
    };
    let mut out = PushTRollout {
        seed,
        sample_seed,
        variation: env_config.variation.name().to_string(),
        env_steps: 0,
        execution_horizon: range.len(),
        success: false,
        max_coverage: env.coverage(),
        final_coverage: env.coverage(),
        steps: Vec::new(),
        actions: Vec::new(),
        block_poses: vec![block_pose(&env)],
        gif_frames: Vec::new(),
    };
    if opts.gif_size > 0 {
        out.gif_frames.push(env.render(opts.gif_size, false));
    }
    let mut done = out.max_coverage >= opts.success_coverage;
    out.success = done;
    while !done && out.env_steps < opts.max_steps {
        let window: Vec<f32> = history.concat();
        let batch = policy.sample_with(&window, 1 + opts.samples, sampler, &mut rng)?;
        let chunk = batch.sample(0).to_vec();
        let samples = batch.as_slice()[h * a..].to_vec();
        if !observe(out.env_steps, &samples, &env) {
            break;
        }
        let state = obs.state.map(|v| v as f32);
        let frame = obs.image.take();
        let env_step = out.env_steps;
        let mut executed = 0;
        let (mut reward, mut success_now) = (0.0, false);
        for i in range.clone() {
            let action = [f64::from(chunk[i * a]), f64::from(chunk[i * a + 1])];
            let step = env.step(&action)?;
            out.actions.push([chunk[i * a], chunk[i * a + 1]]);
            let [x, y, angle] = block_pose(&env);
            let last = out.block_poses.last().map_or(angle, |p| p[2]);
            // The step's rotation is far below half a turn.
            let unwrapped = vigil_envs::pusht::geometry::unwrap_angle(last, angle);
            out.block_poses.push([x, y, unwrapped]);
            out.env_steps += 1;
            executed += 1;
            reward = step.reward;
            out.final_coverage = step.info.coverage;
            out.max_coverage = out.max_coverage.max(step.info.coverage);
            if opts.gif_size > 0 {
                out.gif_frames.push(env.render(opts.gif_size, true));
            }
            history.remove(0);
            history.push(keypoints(&step.obs));
            obs = step.obs;
            if step.info.coverage >= opts.success_coverage {
                success_now = true;
                done = true;
                break;
            }
            if step.truncated || out.env_steps >= opts.max_steps {
                done = true;
                break;
            }
        }
        out.success |= success_now;
        out.steps.push(InferenceStep {
            env_step,
            obs_window: window,
            state,
            chunk,
            samples,
            frame,
            executed,
            reward,
            coverage: out.final_coverage,
            success: success_now,
        });
    }
    Ok(out)
}

/// The dataset spec of recorded rollouts (see the module docs).
pub fn rollout_spec(policy: &DiffusionPolicy, opts: &RolloutOptions) -> DatasetSpec {
    let pc = policy.config();
    let mut spec = DatasetSpec::new(10, "pusht")
        .with_feature(
            "observation.window",
            FeatureSpec::new(DType::Float32, [pc.n_obs_steps, pc.obs_dim]),
        )
        .with_feature("observation.state", FeatureSpec::new(DType::Float32, [5]))
        .with_feature(
            "action.chunk",
            FeatureSpec::new(DType::Float32, [pc.horizon, pc.action_dim]),
        )
        .with_feature("env_step", FeatureSpec::new(DType::Int64, [1]))
        .with_feature("executed_steps", FeatureSpec::new(DType::Int64, [1]))
        .with_feature("next.reward", FeatureSpec::new(DType::Float32, [1]))
        .with_feature("next.coverage", FeatureSpec::new(DType::Float32, [1]))
        .with_feature("next.success", FeatureSpec::new(DType::Bool, [1]));
    if opts.samples > 0 {
        spec = spec.with_feature(
            "action.samples",
            FeatureSpec::new(DType::Float32, [opts.samples, pc.horizon, pc.action_dim]),
        );
    }
    if opts.frames {
        spec = spec.with_feature(
            "observation.image",
            FeatureSpec::new(DType::Image, [96, 96, 3]),
        );
    }
    spec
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
        "observation.window",
        r.steps
            .iter()
            .flat_map(|s| s.obs_window.iter().copied())
            .collect::<Vec<f32>>(),
    );
    b.set(
        "observation.state",
        r.steps.iter().flat_map(|s| s.state).collect::<Vec<f32>>(),
    );
    b.set(
        "action.chunk",
        r.steps
            .iter()
            .flat_map(|s| s.chunk.iter().copied())
            .collect::<Vec<f32>>(),
    );
    b.set(
        "env_step",
        r.steps
            .iter()
            .map(|s| s.env_step as i64)
            .collect::<Vec<i64>>(),
    );
    b.set(
        "executed_steps",
        r.steps
            .iter()
            .map(|s| s.executed as i64)
            .collect::<Vec<i64>>(),
    );
    b.set(
        "next.reward",
        r.steps
            .iter()
            .map(|s| s.reward as f32)
            .collect::<Vec<f32>>(),
    );
    b.set(
        "next.coverage",
        r.steps
            .iter()
            .map(|s| s.coverage as f32)
            .collect::<Vec<f32>>(),
    );
    b.set(
        "next.success",
        r.steps.iter().map(|s| s.success).collect::<Vec<bool>>(),
    );
    if opts.samples > 0 {
        b.set(
            "action.samples",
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
        b.set("observation.image", ColumnData::Image(pngs));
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
    Ok(b)
}
