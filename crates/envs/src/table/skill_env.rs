//! Single-step environments for learning one skill, as STAP trains them: each episode samples a scene
//! from a symbolic specification (optionally with an object already in hand, from a real simulated pick:
//! [`super::held`]), the observation is the 96-D policy state with the primitive's arguments first, one
//! 4-D action in `[-1, 1]` executes the primitive, and the episode terminates with the binary reward.

use serde::{Deserialize, Serialize};
use vigil_core::{Env, Step};

use super::held::{HeldConfig, sample_held_state};
use super::sampler::{SamplerConfig, sample_scene};
use super::state::TableState;
use super::{
    Failure, POLICY_STATE_DIM, Primitive, TableConfig, check_action, execute, policy_state,
};
use crate::{EnvError, Result};

/// What a skill environment samples and runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SkillEnvConfig {
    /// The primitive with its arguments, e.g. `pull(blue_box, hook)`.
    pub primitive: Primitive,
    /// Objects of the scene (the table is implied; the held object included).
    pub objects: Vec<String>,
    /// Initial propositions for the sampler (about the objects not in hand).
    pub initial: Vec<String>,
    /// The object to start with in hand (`None`: empty hand), where a real pick leaves it
    /// ([`sample_held_state`]: picked in simulation from a sampled scene).
    pub held: Option<String>,
    /// How held states are generated.
    #[serde(default)]
    pub held_config: HeldConfig,
    /// Domain settings.
    #[serde(default)]
    pub table: TableConfig,
    /// Sampler settings.
    #[serde(default)]
    pub sampler: SamplerConfig,
}

/// Per-step diagnostics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SkillInfo {
    /// Whether the primitive succeeded.
    pub success: bool,
    /// Why not.
    pub failure: Option<Failure>,
    /// The scene after the step.
    pub state: TableState,
}

/// A single-step skill environment. Implements [`vigil_core::Env`] with `Obs = Vec<f64>` (96 values),
/// `Action = [f64]` (4 values in `[-1, 1]`).
#[derive(Debug, Clone)]
pub struct SkillEnv {
    config: SkillEnvConfig,
    fallback: TableState,
    state: TableState,
    elapsed: usize,
}

impl SkillEnv {
    /// Builds the environment, checking that the specification can be sampled (seed 0).
    ///
    /// # Errors
    /// [`EnvError::InvalidSpec`] / [`EnvError::Unsatisfiable`] from the sampler, or an unknown held object.
    pub fn new(config: SkillEnvConfig) -> Result<Self> {
        let state = Self::sample(&config, 0)?;
        Ok(Self {
            config,
            fallback: state.clone(),
            state,
            elapsed: 0,
        })
    }

    /// The current scene.
    pub fn state(&self) -> &TableState {
        &self.state
    }

    /// Samples a scene for `seed`.
    ///
    /// # Errors
    /// As [`SkillEnv::new`].
    pub fn sample(config: &SkillEnvConfig, seed: u64) -> Result<TableState> {
        match config.held.as_deref() {
            Some(held) => Ok(sample_held_state(
                &config.initial,
                &config.objects,
                held,
                seed,
                &config.sampler,
                &config.held_config,
                &config.table,
            )?
            .state),
            None => sample_scene(
                &config.initial,
                &config.objects,
                seed,
                &config.sampler,
                &config.table,
            ),
        }
    }

    fn observe(&self) -> Vec<f64> {
        let obs: [f64; POLICY_STATE_DIM] =
            policy_state(&self.state, &self.config.primitive.arguments());
        obs.to_vec()
    }
}

impl Env for SkillEnv {
    type Obs = Vec<f64>;
    type Action = [f64];
    type Info = SkillInfo;
    type Error = EnvError;

    /// Samples the episode's scene from `seed` (when a seed's sampling fails, the next derived seeds are
    /// tried, 16 in all, then the scene of seed 0).
    fn reset(&mut self, seed: u64) -> Vec<f64> {
        self.elapsed = 0;
        self.state = (0..16)
            .find_map(|k| {
                let s = if k == 0 {
                    seed
                } else {
                    vigil_core::rng::derive_seed(seed, 100 + k)
                };
                Self::sample(&self.config, s).ok()
            })
            .unwrap_or_else(|| self.fallback.clone());
        self.observe()
    }

    fn step(&mut self, action: &[f64]) -> Result<Step<Vec<f64>, SkillInfo>> {
        let a: [f64; 4] = action.try_into().map_err(|_| EnvError::InvalidAction {
            action: action.to_vec(),
            reason: "a primitive takes 4 values",
        })?;
        check_action(&self.config.primitive, &a, "action")?;
        let r = execute(&self.state, &self.config.primitive, &a, &self.config.table);
        self.state = r.state;
        self.elapsed += 1;
        Ok(Step {
            obs: self.observe(),
            reward: r.reward,
            terminated: true,
            truncated: false,
            info: SkillInfo {
                success: r.success,
                failure: r.failure,
                state: self.state.clone(),
            },
        })
    }

    fn max_episode_steps(&self) -> usize {
        1
    }

    fn elapsed_steps(&self) -> usize {
        self.elapsed
    }
}
