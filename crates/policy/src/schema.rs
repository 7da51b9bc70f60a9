//! The dataset schemas of PushT: expert demonstrations (one row per environment step) and recorded
//! policy rollouts (one row per inference step). Column names come from [`vigil_data::columns`]; the
//! frame rate is the environment's control frequency ([`vigil_core::Env::control_hz`]).

use vigil_data::{DType, DatasetSpec, FeatureSpec, columns};
use vigil_envs::pusht::PushTConfig;

use crate::diffusion::DiffusionPolicy;
use crate::rollout::RolloutOptions;

/// The task string of PushT datasets (demonstrations and rollouts).
pub const PUSHT_TASK: &str = "Push the T-shaped block onto the T-shaped target.";

/// `robot_type` of PushT datasets.
pub const PUSHT_ROBOT: &str = "pusht";

/// Side of PushT's observation image in the datasets, pixels.
pub const PUSHT_IMAGE_PX: usize = 96;

/// The frame rate of a PushT dataset: the environment's control frequency, rounded (10 Hz).
pub fn pusht_fps(env_config: &PushTConfig) -> u32 {
    env_config.control_hz().round() as u32
}

fn names(n: &[&str]) -> serde_json::Value {
    serde_json::Value::from(n.iter().map(|s| (*s).to_owned()).collect::<Vec<_>>())
}

fn image_feature() -> FeatureSpec {
    FeatureSpec::new(DType::Image, [PUSHT_IMAGE_PX, PUSHT_IMAGE_PX, 3])
}

/// The dataset spec of PushT demonstrations; with `observation.image` when `env_config.observe_image`.
///
/// | column | shape |
/// | --- | --- |
/// | `observation.state` | `[5]`: agent x, y, block x, y, angle |
/// | `observation.keypoints` | `[20]` |
/// | `action` | `[2]`: target x, y |
/// | `next.reward`, `next.coverage` | `[1]` |
/// | `next.done`, `next.success` | `[1]` bool |
/// | `observation.image` | `[96, 96, 3]` image (optional) |
pub fn pusht_spec(env_config: &PushTConfig) -> DatasetSpec {
    let mut spec = DatasetSpec::new(pusht_fps(env_config), PUSHT_ROBOT)
        .with_feature(
            columns::OBSERVATION_STATE,
            FeatureSpec::new(DType::Float32, [5]).with_names(names(&[
                "agent_x",
                "agent_y",
                "block_x",
                "block_y",
                "block_angle",
            ])),
        )
        .with_feature(
            columns::OBSERVATION_KEYPOINTS,
            FeatureSpec::new(DType::Float32, [20]),
        )
        .with_feature(
            columns::ACTION,
            FeatureSpec::new(DType::Float32, [2]).with_names(names(&["target_x", "target_y"])),
        )
        .with_feature(columns::NEXT_REWARD, FeatureSpec::new(DType::Float32, [1]))
        .with_feature(
            columns::NEXT_COVERAGE,
            FeatureSpec::new(DType::Float32, [1]),
        )
        .with_feature(columns::NEXT_DONE, FeatureSpec::new(DType::Bool, [1]))
        .with_feature(columns::NEXT_SUCCESS, FeatureSpec::new(DType::Bool, [1]));
    if env_config.observe_image {
        spec = spec.with_feature(columns::OBSERVATION_IMAGE, image_feature());
    }
    spec
}

/// The dataset spec of recorded rollouts of `policy` on `env_config` (see [`crate::rollout`]).
pub fn rollout_spec(
    policy: &DiffusionPolicy,
    env_config: &PushTConfig,
    opts: &RolloutOptions,
) -> DatasetSpec {
    let pc = policy.config();
    let mut spec = DatasetSpec::new(pusht_fps(env_config), PUSHT_ROBOT)
        .with_feature(
            columns::OBSERVATION_WINDOW,
            FeatureSpec::new(DType::Float32, [pc.n_obs_steps, pc.obs_dim]),
        )
        .with_feature(
            columns::OBSERVATION_STATE,
            FeatureSpec::new(DType::Float32, [5]),
        )
        .with_feature(
            columns::ACTION_CHUNK,
            FeatureSpec::new(DType::Float32, [pc.horizon, pc.action_dim]),
        )
        .with_feature(columns::ENV_STEP, FeatureSpec::new(DType::Int64, [1]))
        .with_feature(columns::EXECUTED_STEPS, FeatureSpec::new(DType::Int64, [1]))
        .with_feature(columns::NEXT_REWARD, FeatureSpec::new(DType::Float32, [1]))
        .with_feature(
            columns::NEXT_COVERAGE,
            FeatureSpec::new(DType::Float32, [1]),
        )
        .with_feature(columns::NEXT_SUCCESS, FeatureSpec::new(DType::Bool, [1]));
    if opts.samples > 0 {
        spec = spec.with_feature(
            columns::ACTION_SAMPLES,
            FeatureSpec::new(DType::Float32, [opts.samples, pc.horizon, pc.action_dim]),
        );
    }
    if opts.frames {
        spec = spec.with_feature(columns::OBSERVATION_IMAGE, image_feature());
    }
    spec
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn demonstration_spec_has_the_image_only_when_observed() {
        let plain = pusht_spec(&PushTConfig::default());
        assert_eq!(plain.fps, 10, "PushT's 10 Hz control");
        assert!(!plain.features.contains_key(columns::OBSERVATION_IMAGE));
        assert_eq!(plain.features[columns::OBSERVATION_KEYPOINTS].shape, [20]);
        assert_eq!(plain.features[columns::ACTION].shape, [2]);
        let with_images = pusht_spec(&PushTConfig {
            observe_image: true,
            ..PushTConfig::default()
        });
        assert_eq!(
            with_images.features[columns::OBSERVATION_IMAGE].shape,
            [96, 96, 3]
        );
    }
}
