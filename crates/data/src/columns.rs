//! Column names of vigil's datasets, one constant each, so that writers and readers never disagree on a
//! string typed by hand.
//!
//! The first group is `LeRobot`'s standard columns (present in every dataset); the second is PushT's
//! demonstration columns; the third is what a recorded policy rollout adds (one row per inference step).

/// Seconds since the episode started (`LeRobot` default column).
pub const TIMESTAMP: &str = "timestamp";
/// Row index within the episode (`LeRobot` default column).
pub const FRAME_INDEX: &str = "frame_index";
/// Episode index (`LeRobot` default column).
pub const EPISODE_INDEX: &str = "episode_index";
/// Global row index across the dataset (`LeRobot` default column).
pub const INDEX: &str = "index";
/// Index into `meta/tasks` (`LeRobot` default column).
pub const TASK_INDEX: &str = "task_index";

/// The proprioceptive / low-dimensional state (PushT: `[agent x, agent y, block x, block y, block angle]`).
pub const OBSERVATION_STATE: &str = "observation.state";
/// PushT's keypoint observation (the block's keypoints, `[20]`).
pub const OBSERVATION_KEYPOINTS: &str = "observation.keypoints";
/// The rendered camera image (`[96, 96, 3]` for PushT).
pub const OBSERVATION_IMAGE: &str = "observation.image";
/// The action executed at this row.
pub const ACTION: &str = "action";
/// Reward after the row's action.
pub const NEXT_REWARD: &str = "next.reward";
/// PushT coverage after the row's action.
pub const NEXT_COVERAGE: &str = "next.coverage";
/// The episode ended after the row's action.
pub const NEXT_DONE: &str = "next.done";
/// Success reached after the row's action.
pub const NEXT_SUCCESS: &str = "next.success";

/// Rollouts: the observation window the policy conditioned on (`[n_obs, obs_dim]`).
pub const OBSERVATION_WINDOW: &str = "observation.window";
/// Rollouts: the predicted chunk that was executed (`[h, A]`).
pub const ACTION_CHUNK: &str = "action.chunk";
/// Rollouts: the extra batch of sampled chunks kept for the failure detectors (`[B, h, A]`).
pub const ACTION_SAMPLES: &str = "action.samples";
/// Rollouts: the environment step at which the policy was queried.
pub const ENV_STEP: &str = "env_step";
/// Rollouts: how many actions of the chunk were executed.
pub const EXECUTED_STEPS: &str = "executed_steps";
