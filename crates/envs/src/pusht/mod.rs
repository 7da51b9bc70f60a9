//! PushT on rapier2d, faithful to gym-pusht 0.1.8.
//!
//! # Brief overview
//! - [`PushTEnv`] implements [`vigil_core::Env`]: `reset(seed)` draws the agent and block exactly as
//!   gym-pusht 0.1.8 does for that seed (`np_random.integers(50, 450)` twice, `integers(100, 400)` twice,
//!   `uniform(-pi, pi)`, placed with gym-pusht's legacy position-then-angle order), `step(&[x, y])` runs
//!   10 physics substeps at 100 Hz towards the target (10 Hz control).
//! - [`PushTObs`]: `state` (5: agent xy, block xy, block angle mod 2pi), `keypoints` (20: 9 block keypoints
//!   then the agent), and an optional 96 x 96 RGB `image`. [`PushTEnv::render`] draws any size (512 for GIFs
//!   and the VLM monitor).
//! - [`PushTInfo`]: coverage, success, block pose, agent velocity.
//! - Reward `clip(coverage / 0.95, 0, 1)`; the episode terminates on success, `coverage > 0.95` by default
//!   ([`PushTConfig::success_coverage`]); Sentinel's criterion is `reward >= 0.90`, i.e. coverage
//!   `>= 0.855` ([`SENTINEL_SUCCESS_COVERAGE`]). Episodes are truncated after 300 steps.
//! - [`Variation`]s: named, seeded physical changes for out-of-distribution tests.
//! - [`expert`]: the scripted expert that writes demonstrations.

pub mod bench;
pub mod expert;
pub mod geometry;
mod physics;
pub mod render;
pub mod variation;

use serde::{Deserialize, Serialize};
use vigil_core::rng::NumpyGenerator;
use vigil_core::{Env, Step};

pub use geometry::{GOAL_POSE, Pose2, TShape};
pub use physics::{AGENT_RADIUS, PhysicsConfig};
pub use render::{RgbImage, Scene, render, write_gif};
pub use variation::{Variation, VariationParams};

use crate::{EnvError, Result};

/// Coverage above which gym-pusht calls an episode a success (and the reward saturates).
pub const GYM_SUCCESS_COVERAGE: f64 = 0.95;
/// Sentinel's success criterion, `reward >= 0.90`, as a coverage: `0.90 * 0.95`.
pub const SENTINEL_SUCCESS_COVERAGE: f64 = 0.855;
/// Side of the square world, pixels.
pub const WORLD_SIZE: f64 = 512.0;

/// PushT settings (serde, TOML/JSON on disk). Defaults are gym-pusht 0.1.8's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PushTConfig {
    /// Step limit of an episode (300).
    pub max_episode_steps: usize,
    /// Physics substeps per control step (10: 100 Hz physics, 10 Hz control).
    pub substeps_per_action: usize,
    /// Success: `coverage > success_coverage` (0.95, gym-pusht; Sentinel uses 0.855, i.e. reward >= 0.90).
    pub success_coverage: f64,
    /// Coverage at which the reward saturates at 1 (0.95): `reward = clip(coverage / this, 0, 1)`.
    pub reward_full_coverage: f64,
    /// End the episode (`terminated`) on success, as gym-pusht does (true).
    pub terminate_on_success: bool,
    /// Render the 96 x 96 observation image at every step (false; costs a rasterisation per step).
    pub observe_image: bool,
    /// Side of the observation image, pixels (96).
    pub image_size: u32,
    /// The named variation episodes are drawn from (`default`).
    pub variation: Variation,
    /// Rigid-body settings.
    pub physics: PhysicsConfig,
}

impl Default for PushTConfig {
    fn default() -> Self {
        Self {
            max_episode_steps: 300,
            substeps_per_action: 10,
            success_coverage: GYM_SUCCESS_COVERAGE,
            reward_full_coverage: GYM_SUCCESS_COVERAGE,
            terminate_on_success: true,
            observe_image: false,
            image_size: 96,
            variation: Variation::Default,
            physics: PhysicsConfig::default(),
        }
    }
}

impl PushTConfig {
    /// Seconds of one control step: `substeps_per_action` physics substeps of `physics.dt_secs` (0.1 s).
    pub fn control_period_secs(&self) -> f64 {
        self.substeps_per_action as f64 * self.physics.dt_secs
    }

    /// Control steps per second, the inverse of [`PushTConfig::control_period_secs`] (10 Hz).
    pub fn control_hz(&self) -> f64 {
        1.0 / self.control_period_secs()
    }

    /// Checks ranges.
    ///
    /// # Errors
    /// [`EnvError::InvalidConfig`] naming the field and value.
    pub fn validate(&self) -> Result<()> {
        let bad = |field, value: String, reason| {
            Err(EnvError::InvalidConfig {
                field,
                value,
                reason,
            })
        };
        if self.max_episode_steps == 0 {
            return bad("max_episode_steps", "0".into(), "must be >= 1");
        }
        if self.substeps_per_action == 0 {
            return bad("substeps_per_action", "0".into(), "must be >= 1");
        }
        if !(self.success_coverage > 0.0 && self.success_coverage <= 1.0) {
            return bad(
                "success_coverage",
                self.success_coverage.to_string(),
                "must be in (0, 1]",
            );
        }
        if !(self.reward_full_coverage > 0.0 && self.reward_full_coverage <= 1.0) {
            return bad(
                "reward_full_coverage",
                self.reward_full_coverage.to_string(),
                "must be in (0, 1]",
            );
        }
        if !(self.physics.dt_secs > 0.0 && self.physics.dt_secs.is_finite()) {
            return bad(
                "physics.dt_secs",
                self.physics.dt_secs.to_string(),
                "must be finite and > 0",
            );
        }
        if !(0.0..1.0).contains(&self.physics.block_damping) {
            return bad(
                "physics.block_damping",
                self.physics.block_damping.to_string(),
                "must be in [0, 1)",
            );
        }
        if self.image_size == 0 || self.image_size > 4096 {
            return bad(
                "image_size",
                self.image_size.to_string(),
                "must be in 1..=4096",
            );
        }
        Ok(())
    }
}

/// What the policy sees.
#[derive(Debug, Clone, PartialEq)]
pub struct PushTObs {
    /// `[agent_x, agent_y, block_x, block_y, block_angle]`, angle in `[0, 2pi)` (gym-pusht's `state`).
    pub state: [f64; 5],
    /// 9 block keypoints `(x, y)` in the world, then the agent `(x, y)`: 20 values.
    pub keypoints: [f64; 20],
    /// The `image_size`² RGB image, when [`PushTConfig::observe_image`] is on.
    pub image: Option<RgbImage>,
}

/// Per-step diagnostics.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PushTInfo {
    /// `area(goal T intersect block T) / area(goal T)`.
    pub coverage: f64,
    /// `coverage > success_coverage`.
    pub success: bool,
    /// The block's body-origin pose (angle unwrapped to `(-pi, pi]`).
    pub block_pose: Pose2,
    /// The agent's velocity, pixels per second.
    pub agent_velocity: [f64; 2],
}

/// A full simulator state, enough to restart an episode from it (used by the expert's planner).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PushTState {
    /// Agent position, pixels.
    pub agent_xy: [f64; 2],
    /// Agent velocity, pixels per second.
    pub agent_velocity: [f64; 2],
    /// Block body-origin pose.
    pub block: Pose2,
}

/// The PushT environment. `Clone` copies the whole simulator state (planners simulate from copies).
#[derive(Clone)]
pub struct PushTEnv {
    config: PushTConfig,
    params: VariationParams,
    physics: physics::Physics,
    elapsed: usize,
    ready: bool,
    last_action: Option<[f64; 2]>,
    seed: Option<u64>,
}

impl std::fmt::Debug for PushTEnv {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PushTEnv")
            .field("config", &self.config)
            .field("params", &self.params)
            .field("elapsed", &self.elapsed)
            .field("seed", &self.seed)
            .finish_non_exhaustive()
    }
}

impl PushTEnv {
    /// Builds the environment. Invalid configs are clamped to something that runs; call
    /// [`PushTConfig::validate`] first to reject them instead.
    pub fn new(config: PushTConfig) -> Self {
        let params = VariationParams::default();
        let physics = physics::Physics::new(config.physics, &params);
        Self {
            config,
            params,
            physics,
            elapsed: 0,
            ready: false,
            last_action: None,
            seed: None,
        }
    }

    /// Builds the environment after validating the config.
    ///
    /// # Errors
    /// [`EnvError::InvalidConfig`].
    pub fn try_new(config: PushTConfig) -> Result<Self> {
        config.validate()?;
        Ok(Self::new(config))
    }

    /// The config.
    pub fn config(&self) -> &PushTConfig {
        &self.config
    }

    /// The current episode's physical parameters.
    pub fn variation_params(&self) -> &VariationParams {
        &self.params
    }

    /// The seed of the current episode (None before the first reset or after `reset_to_state`).
    pub fn seed(&self) -> Option<u64> {
        self.seed
    }

    /// gym-pusht's reset draw for `seed`: `[agent_x, agent_y, block_x, block_y, block_angle]` before placement.
    pub fn sample_reset_state(seed: u64) -> [f64; 5] {
        let mut g = NumpyGenerator::from_seed(seed);
        let ax = g.integers(50, 450) as f64;
        let ay = g.integers(50, 450) as f64;
        let bx = g.integers(100, 400) as f64;
        let by = g.integers(100, 400) as f64;
        let angle = g.uniform(-std::f64::consts::PI, std::f64::consts::PI);
        [ax, ay, bx, by, angle]
    }

    /// Starts an episode from an explicit state.
    ///
    /// With `legacy = true` the state is placed as gym-pusht's `reset(options={"reset_to_state": state})`
    /// places it (block position set before its angle, so it rotates about its centre of gravity and its
    /// origin ends up elsewhere); with `legacy = false` the block's origin lands exactly at `state[2..4]`.
    /// Either way one 0.01 s physics substep follows, as in gym-pusht. The variation's parameters are those of
    /// `variation_seed`.
    ///
    /// # Errors
    /// [`EnvError::InvalidState`] for non-finite values.
    pub fn reset_to_state(
        &mut self,
        state: [f64; 5],
        legacy: bool,
        variation_seed: u64,
    ) -> Result<PushTObs> {
        if state.iter().any(|v| !v.is_finite()) {
            return Err(EnvError::InvalidState {
                field: "initial_state",
                value: state.to_vec(),
                reason: "all five values must be finite",
            });
        }
        self.begin_episode(variation_seed);
        self.place(state, legacy);
        self.seed = None;
        Ok(self.observe())
    }

    fn begin_episode(&mut self, variation_seed: u64) {
        self.params = self.config.variation.sample(variation_seed);
        self.physics = physics::Physics::new(self.config.physics, &self.params);
        self.elapsed = 0;
        self.ready = true;
        self.last_action = None;
    }

    fn place(&mut self, state: [f64; 5], legacy: bool) {
        let block = if legacy {
            self.physics.legacy_block_pose(state[2], state[3], state[4])
        } else {
            Pose2::new(state[2], state[3], state[4])
        };
        self.physics.place([state[0], state[1]], block);
        self.physics.settle();
    }

    /// The full simulator state (for planners that restart from it).
    pub fn sim_state(&self) -> PushTState {
        PushTState {
            agent_xy: self.physics.agent_position(),
            agent_velocity: self.physics.agent_velocity(),
            block: self.physics.block_pose(),
        }
    }

    /// Coverage of the current block pose.
    pub fn coverage(&self) -> f64 {
        self.params
            .shape
            .coverage(&self.physics.block_pose(), &self.params.goal)
    }

    /// The observation of the current state.
    pub fn observe(&self) -> PushTObs {
        let agent = self.physics.agent_position();
        let block = self.physics.block_pose();
        let angle = block.angle_rad.rem_euclid(std::f64::consts::TAU);
        let state = [agent[0], agent[1], block.x, block.y, angle];
        let mut keypoints = [0.0; 20];
        for (i, k) in self.params.shape.local_keypoints().iter().enumerate() {
            let w = block.transform_point(*k);
            keypoints[2 * i] = w[0];
            keypoints[2 * i + 1] = w[1];
        }
        keypoints[18] = agent[0];
        keypoints[19] = agent[1];
        let image = self
            .config
            .observe_image
            .then(|| self.render(self.config.image_size, false));
        PushTObs {
            state,
            keypoints,
            image,
        }
    }

    /// Renders the current scene at `size x size` (512 for GIFs and the VLM monitor), optionally with the
    /// last action drawn as a red cross.
    pub fn render(&self, size: u32, show_action: bool) -> RgbImage {
        render(
            &Scene {
                agent_xy: self.physics.agent_position(),
                block: self.physics.block_pose(),
                shape: self.params.shape,
                goal: self.params.goal,
                action: if show_action { self.last_action } else { None },
            },
            size,
        )
    }

    /// Substeps on which the rigid-body solver ran and was skipped since the last reset (diagnostics).
    pub fn solver_counts(&self) -> (u64, u64) {
        (self.physics.solver_substeps, self.physics.skipped_substeps)
    }

    fn step_impl(&mut self, action: [f64; 2]) -> Result<Step<PushTObs, PushTInfo>> {
        if !self.ready {
            return Err(EnvError::NotReset);
        }
        if action.iter().any(|v| !v.is_finite()) {
            return Err(EnvError::InvalidAction {
                action: action.to_vec(),
                reason: "values must be finite",
            });
        }
        for _ in 0..self.config.substeps_per_action {
            self.physics.substep(action);
        }
        self.elapsed += 1;
        self.last_action = Some(action);
        let coverage = self.coverage();
        let reward = (coverage / self.config.reward_full_coverage).clamp(0.0, 1.0);
        let success = coverage > self.config.success_coverage;
        let terminated = success && self.config.terminate_on_success;
        let truncated = !terminated && self.elapsed >= self.config.max_episode_steps;
        if terminated || truncated {
            self.ready = false;
        }
        let info = PushTInfo {
            coverage,
            success,
            block_pose: self.physics.block_pose(),
            agent_velocity: self.physics.agent_velocity(),
        };
        Ok(Step {
            obs: self.observe(),
            reward,
            terminated,
            truncated,
            info,
        })
    }

    /// Restores a full simulator state mid-episode (the planner's "rewind"); the step counter is kept.
    pub fn set_sim_state(&mut self, s: &PushTState) {
        self.physics.place(s.agent_xy, s.block);
        self.physics.set_agent_velocity(s.agent_velocity);
        self.ready = true;
    }

    /// Steps without the episode bookkeeping (no step limit, no termination): for planners' rollouts.
    /// Returns the coverage after the action.
    pub fn simulate(&mut self, action: [f64; 2]) -> f64 {
        for _ in 0..self.config.substeps_per_action {
            self.physics.substep(action);
        }
        self.coverage()
    }
}

impl Env for PushTEnv {
    type Obs = PushTObs;
    type Action = [f64];
    type Info = PushTInfo;
    type Error = EnvError;

    fn reset(&mut self, seed: u64) -> PushTObs {
        self.begin_episode(seed);
        self.place(Self::sample_reset_state(seed), true);
        self.seed = Some(seed);
        self.observe()
    }

    fn step(&mut self, action: &[f64]) -> Result<Step<PushTObs, PushTInfo>> {
        let [x, y] = action else {
            return Err(EnvError::InvalidAction {
                action: action.to_vec(),
                reason: "PushT actions are [x, y]",
            });
        };
        self.step_impl([*x, *y])
    }

    fn max_episode_steps(&self) -> usize {
        self.config.max_episode_steps
    }

    fn elapsed_steps(&self) -> usize {
        self.elapsed
    }

    fn control_hz(&self) -> f64 {
        self.config.control_hz()
    }
}
