//! The policy's multimodality at a mirror-symmetric PushT state (`vigil eval pusht-modes`).
//!
//! The state: the block on the goal's position turned by pi (so it must be rotated half a turn, either
//! way), the agent on the block's symmetry axis beyond the stem tip. The axis is the square's
//! anti-diagonal, so the walls are symmetric too.
//! - Open loop ([`pusht_modes`]): `batch` chunks sampled at that state; each chunk's last predicted
//!   action, in the block frame, says which way round it goes (left, right or straight on).
//! - Closed loop ([`closed_loop_modes`]): rollouts of the policy and of the scripted expert from the
//!   same state, and which way each turns the block: the multimodality of the demonstrations against
//!   the policy's.

use std::path::Path;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use vigil_core::Env as _;
use vigil_envs::pusht::expert::{ExpertConfig, PushTExpert};
use vigil_envs::pusht::geometry::{GOAL_POSE, unwrap_angle};
use vigil_envs::pusht::{PushTConfig, PushTEnv};

use crate::PolicyError;
use crate::diffusion::DiffusionPolicy;
use crate::rollout::{RolloutOptions, rollout_pusht};

/// A chunk whose last action is more than this far left or right of the block's axis goes that way.
pub const LATERAL_THRESHOLD_PX: f64 = 5.0;
/// A closed-loop rollout counts as turning the block one way when it rotates it by more than this.
pub const ROTATION_THRESHOLD_DEG: f64 = 10.0;

/// Settings of the modes analysis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModesConfig {
    /// Chunks sampled at the state.
    pub batch: usize,
    /// Seed of the sampling noise (and of the expert).
    pub seed: u64,
    /// Distance of the agent beyond the block's stem tip along its symmetry axis, pixels.
    pub agent_offset_px: f64,
    /// Closed-loop rollouts of the policy and of the expert each (0 = none).
    pub rollouts: usize,
    /// Environment steps of each closed-loop rollout.
    pub rollout_steps: usize,
}

/// The mirror-symmetric state `[agent x, agent y, block x, block y, block angle]` (module docs).
pub fn mirror_state(agent_offset_px: f64) -> [f64; 5] {
    let angle = GOAL_POSE.angle_rad + std::f64::consts::PI;
    let (sin, cos) = angle.sin_cos();
    let body = [0.0, 120.0 + agent_offset_px];
    let agent = [
        GOAL_POSE.x + cos * body[0] - sin * body[1],
        GOAL_POSE.y + sin * body[0] + cos * body[1],
    ];
    [agent[0], agent[1], GOAL_POSE.x, GOAL_POSE.y, angle]
}

/// The start state as simulated.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ModesState {
    /// Agent position, pixels.
    pub agent: [f64; 2],
    /// Block pose `[x, y, angle]`.
    pub block: [f64; 3],
}

/// A histogram: `edges` (`counts.len() + 1` of them) and `counts`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HistogramData {
    /// Bin edges.
    pub edges: Vec<f64>,
    /// Count per bin.
    pub counts: Vec<f64>,
}

/// Which way closed-loop rollouts turn the block.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RotationModes {
    /// Rollouts.
    pub rollouts: usize,
    /// Rollouts turning it by more than [`ROTATION_THRESHOLD_DEG`] counter-clockwise.
    pub counter_clockwise: usize,
    /// ... clockwise.
    pub clockwise: usize,
    /// Neither.
    pub neither: usize,
    /// Each rollout's rotation, degrees (counter-clockwise positive).
    pub rotation_deg: Vec<f64>,
}

impl RotationModes {
    fn of(deg: &[f64]) -> Self {
        let ccw = deg.iter().filter(|d| **d > ROTATION_THRESHOLD_DEG).count();
        let cw = deg.iter().filter(|d| **d < -ROTATION_THRESHOLD_DEG).count();
        Self {
            rollouts: deg.len(),
            counter_clockwise: ccw,
            clockwise: cw,
            neither: deg.len() - ccw - cw,
            rotation_deg: deg.to_vec(),
        }
    }
}

/// The closed-loop half of the analysis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClosedLoopModes {
    /// Environment steps of each rollout.
    pub steps: usize,
    /// [`ROTATION_THRESHOLD_DEG`].
    pub threshold_deg: f64,
    /// What is measured, in words.
    pub measure: String,
    /// The diffusion policy's rollouts.
    pub policy: RotationModes,
    /// The scripted expert's rollouts.
    pub expert: RotationModes,
}

/// The whole analysis (`vigil eval pusht-modes --json`, whose keys are this struct's serialised as a
/// sorted JSON object).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModesReport {
    /// Chunks sampled.
    pub batch: usize,
    /// Seed.
    pub seed: u64,
    /// The closed-loop rollouts.
    pub closed_loop: ClosedLoopModes,
    /// The start state.
    pub state: ModesState,
    /// Chunks ending left of the axis (below `-threshold_px`).
    pub left: usize,
    /// Chunks ending right of it.
    pub right: usize,
    /// The others.
    pub centre: usize,
    /// `left / batch`.
    pub left_fraction: f64,
    /// `right / batch`.
    pub right_fraction: f64,
    /// [`LATERAL_THRESHOLD_PX`].
    pub threshold_px: f64,
    /// Mean lateral offset of the chunks' last actions, pixels.
    pub lateral_mean_px: f64,
    /// Their standard deviation, pixels.
    pub lateral_std_px: f64,
    /// Root mean square of each chunk's mean lateral offset over its executed actions, pixels.
    pub executed_lateral_std_px: f64,
    /// What is measured, in words.
    pub measure: String,
    /// Histogram of the lateral offsets.
    pub histogram: HistogramData,
}

/// Samples `config.batch` chunks at the mirror-symmetric state, measures which way each goes, runs the
/// closed-loop comparison, and writes the histograms to `png` (lateral offsets) and `rotation_png`
/// (closed-loop rotations) when given.
///
/// # Errors
/// Environment, policy and plotting errors.
pub fn pusht_modes(
    policy: &DiffusionPolicy,
    config: &ModesConfig,
    png: Option<&Path>,
    rotation_png: Option<&Path>,
) -> Result<ModesReport, PolicyError> {
    let state = mirror_state(config.agent_offset_px);
    let mut env = PushTEnv::try_new(PushTConfig::default())?;
    let obs = env.reset_to_state(state, false, 0)?;
    let pose = env.sim_state().block;
    let pc = policy.config();
    let keypoints: Vec<f32> = obs.keypoints.iter().map(|v| *v as f32).collect();
    let window: Vec<f32> = keypoints
        .iter()
        .copied()
        .cycle()
        .take(keypoints.len() * pc.n_obs_steps)
        .collect(); // [n_obs, 20]
    let mut rng = vigil_core::rng::seeded(config.seed);
    let chunks = policy.sample(&window, config.batch, &mut rng)?; // [B, h, A]
    let (range, a, h) = (pc.executed_range(), pc.action_dim, pc.horizon);
    let (bs, bc) = pose.angle_rad.sin_cos();
    let to_block_x = |c: &[f32], i: usize| {
        let (dx, dy) = (
            f64::from(c[i * a]) - pose.x,
            f64::from(c[i * a + 1]) - pose.y,
        );
        bc * dx + bs * dy // block-frame x
    };
    // Where each chunk ends (its last predicted action, 1.4 s ahead), in the block frame.
    let lateral: Vec<f64> = (0..config.batch)
        .map(|b| to_block_x(chunks.sample(b), h - 1))
        .collect();
    let executed_mean: Vec<f64> = (0..config.batch)
        .map(|b| {
            range
                .clone()
                .map(|i| to_block_x(chunks.sample(b), i))
                .sum::<f64>()
                / range.len() as f64
        })
        .collect();
    let threshold = LATERAL_THRESHOLD_PX;
    let left = lateral.iter().filter(|v| **v < -threshold).count();
    let right = lateral.iter().filter(|v| **v > threshold).count();
    let n = config.batch.max(1) as f64;
    let mean = lateral.iter().sum::<f64>() / n;
    let var = lateral.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    let (edges, counts) = vigil_report::Histogram::bin(&lateral, -60.0, 60.0, 48);
    if let Some(png) = png {
        vigil_report::Histogram {
            title: format!(
                "{} sampled chunks at a mirror-symmetric state",
                config.batch
            ),
            x_label: "lateral offset of the chunk's last action in the block frame (px)".into(),
            y_label: "chunks".into(),
            bin_edges: edges.clone(),
            groups: vec![(String::new(), counts.clone())],
        }
        .write_png(png, 900, 450)?;
    }
    let closed_loop = closed_loop_modes(policy, state, config, rotation_png)?;
    Ok(ModesReport {
        batch: config.batch,
        seed: config.seed,
        closed_loop,
        state: ModesState {
            agent: [state[0], state[1]],
            block: [pose.x, pose.y, pose.angle_rad],
        },
        left,
        right,
        centre: config.batch - left - right,
        left_fraction: left as f64 / n,
        right_fraction: right as f64 / n,
        threshold_px: threshold,
        lateral_mean_px: mean,
        lateral_std_px: var.sqrt(),
        executed_lateral_std_px: (executed_mean.iter().map(|v| v * v).sum::<f64>() / n).sqrt(),
        measure: "block-frame x of each chunk's last predicted action (index h - 1)".into(),
        histogram: HistogramData { edges, counts },
    })
}

/// Rolls the policy (sampling seeds `derive_seed(seed, i)`) and the scripted expert (episode seeds `i`,
/// whose side is drawn at random when both sides score alike) out from `state` for
/// `config.rollout_steps` steps, `config.rollouts` times each, and counts which way each turns the
/// block; writes the histogram of both to `rotation_png` when given.
///
/// # Errors
/// Environment, policy and plotting errors.
pub fn closed_loop_modes(
    policy: &DiffusionPolicy,
    state: [f64; 5],
    config: &ModesConfig,
    rotation_png: Option<&Path>,
) -> Result<ClosedLoopModes, PolicyError> {
    let env_config = PushTConfig::default();
    let opts = RolloutOptions {
        max_steps: config.rollout_steps,
        success_coverage: f64::INFINITY,
        initial_state: Some(state),
        ..Default::default()
    };
    let policy_deg: Vec<f64> = (0..config.rollouts)
        .into_par_iter()
        .map(|i| {
            let sample_seed = vigil_core::rng::derive_seed(config.seed, i as u64);
            let r = rollout_pusht(policy, &env_config, 0, sample_seed, &opts)?;
            let (first, last) = (
                r.block_poses[0][2],
                r.block_poses[r.block_poses.len() - 1][2],
            );
            Ok((last - first).to_degrees())
        })
        .collect::<Result<_, PolicyError>>()?;
    let expert_deg: Vec<f64> = (0..config.rollouts)
        .into_par_iter()
        .map(|i| expert_rotation_deg(&env_config, state, config, i as u64))
        .collect::<Result<_, PolicyError>>()?;
    if let Some(png) = rotation_png {
        let (edges, policy_counts) = vigil_report::Histogram::bin(&policy_deg, -240.0, 240.0, 48);
        let (_, expert_counts) = vigil_report::Histogram::bin(&expert_deg, -240.0, 240.0, 48);
        vigil_report::Histogram {
            title: format!(
                "block rotation after {} steps from a mirror-symmetric state ({} rollouts each)",
                config.rollout_steps, config.rollouts
            ),
            x_label: "block rotation (deg, counter-clockwise positive)".into(),
            y_label: "rollouts".into(),
            bin_edges: edges,
            groups: vec![
                ("diffusion policy".into(), policy_counts),
                ("scripted expert (demonstrations)".into(), expert_counts),
            ],
        }
        .write_png(png, 900, 450)?;
    }
    Ok(ClosedLoopModes {
        steps: config.rollout_steps,
        threshold_deg: ROTATION_THRESHOLD_DEG,
        measure: "unwrapped block rotation between the start and the last step".into(),
        policy: RotationModes::of(&policy_deg),
        expert: RotationModes::of(&expert_deg),
    })
}

/// The unwrapped block rotation (degrees) of expert episode `episode` from `state`.
fn expert_rotation_deg(
    env_config: &PushTConfig,
    state: [f64; 5],
    config: &ModesConfig,
    episode: u64,
) -> Result<f64, PolicyError> {
    let mut env = PushTEnv::try_new(env_config.clone())?;
    env.reset_to_state(state, false, 0)?;
    let mut expert = PushTExpert::new(ExpertConfig::default(), config.seed);
    expert.begin_episode(episode);
    let first = env.sim_state().block.angle_rad;
    let mut angle = first;
    for _ in 0..config.rollout_steps {
        let action = expert.act(&env);
        env.step(&action)?;
        angle = unwrap_angle(angle, env.sim_state().block.angle_rad);
    }
    Ok((angle - first).to_degrees())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_mirror_state_puts_the_agent_on_the_turned_blocks_axis() {
        let [ax, ay, bx, by, angle] = mirror_state(40.0);
        assert_eq!((bx, by), (GOAL_POSE.x, GOAL_POSE.y));
        assert!((angle - GOAL_POSE.angle_rad - std::f64::consts::PI).abs() < 1e-12);
        // 160 px from the block origin, along the block frame's y axis.
        let (dx, dy) = (ax - bx, ay - by);
        assert!(((dx * dx + dy * dy).sqrt() - 160.0).abs() < 1e-9);
        let (sin, cos) = angle.sin_cos();
        assert!(
            (cos * dx + sin * dy).abs() < 1e-9,
            "no block-frame x offset"
        );
    }

    #[test]
    fn rotations_are_counted_by_sign_beyond_the_threshold() {
        let m = RotationModes::of(&[30.0, -12.0, 5.0, -9.9, 11.0]);
        assert_eq!(
            (m.rollouts, m.counter_clockwise, m.clockwise, m.neither),
            (5, 2, 1, 2)
        );
    }

    #[test]
    fn the_expert_turns_the_block_from_the_mirror_state_deterministically() {
        let config = ModesConfig {
            batch: 1,
            seed: 0,
            agent_offset_px: 40.0,
            rollouts: 1,
            rollout_steps: 30,
        };
        let state = mirror_state(config.agent_offset_px);
        let a = expert_rotation_deg(&PushTConfig::default(), state, &config, 0).unwrap();
        let b = expert_rotation_deg(&PushTConfig::default(), state, &config, 0).unwrap();
        assert_eq!(a, b);
        assert!(a.is_finite());
    }
}
