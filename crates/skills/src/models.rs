//! One skill's learned models: the Q-ensemble, the actor and the dynamics, and how they are used.
//!
//! All three read the 96-D policy state of [`vigil_envs::table::policy_state`] (each feature already
//! normalised to `[-0.5, 0.5]`, the skill's arguments in the first rows) and the 4-D action in
//! `[-1, 1]`:
//! - **Q** ([`SkillModel::q_heads`]): an ensemble of [`Q_HEADS`] MLPs `[s, a] (100) -> logit`, each
//!   trained by binary cross-entropy on the simulator's single-step reward; `Q = sigmoid(logit)` is the
//!   probability of success. The planner uses the mean over heads, or the min / mean - k * std for
//!   uncertainty-aware planning; the spread (variance over heads) is the OOD signal.
//! - **Actor** ([`SkillModel::act`]): a Gaussian `s (96) -> (mean [4], raw log-std [4])`, log-std
//!   squashed into `[LOG_STD_MIN, LOG_STD_MAX]` by `tanh`, actions `tanh(mean + std * eps)`; the
//!   deterministic action is `tanh(mean)`.
//! - **Dynamics** ([`SkillModel::predict`]): an MLP `[s, a] (100) -> delta` of the dynamic features
//!   (position and axis-angle, the first [`DYNAMIC_FEATURES`] of each of the 8 rows, in units of the
//!   training deltas' standard deviation); static features are copied, rows of absent objects stay 0,
//!   and the next state is clamped to `[-0.5, 0.5]`.
//!
//! On disk (`<dir>/<skill>/`): `q.safetensors`, `actor.safetensors`, `dynamics.safetensors` (PyTorch
//! names, [`vigil_nn::mlp::Mlp::save`]) and `model.json` ([`ModelCard`]: shapes, the recipe, the data
//! hash, the dynamics scale and the OOD threshold).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use vigil_envs::table::{POLICY_FEATURES, POLICY_MAX_OBJECTS, POLICY_STATE_DIM};
use vigil_nn::mlp::{Mlp, MlpConfig};

use crate::{Result, Skill, SkillError};

/// Action dimension.
pub const ACTION_DIM: usize = 4;
/// Q and dynamics input: state and action.
pub const SA_DIM: usize = POLICY_STATE_DIM + ACTION_DIM;
/// Heads of the Q-ensemble (thesis: 8).
pub const Q_HEADS: usize = 8;
/// Dynamic features per row (x, y, z, axis-angle).
pub const DYNAMIC_FEATURES: usize = 6;
/// Dynamics output: the dynamic features of every row.
pub const DYNAMICS_DIM: usize = POLICY_MAX_OBJECTS * DYNAMIC_FEATURES;
/// Lower bound of the actor's log-std.
pub const LOG_STD_MIN: f32 = -5.0;
/// Upper bound of the actor's log-std.
pub const LOG_STD_MAX: f32 = 2.0;
/// The model card's format name.
pub const MODEL_FORMAT: &str = "vigil-skill-model/1";

/// Index in the 96-D state of row `r`'s dynamic feature `j`.
pub fn dynamic_index(row: usize, j: usize) -> usize {
    row * POLICY_FEATURES + j
}

/// Whether row `r` of a state holds an object (its static features are not all 0).
pub fn row_present(state: &[f32], row: usize) -> bool {
    state[row * POLICY_FEATURES + DYNAMIC_FEATURES..(row + 1) * POLICY_FEATURES]
        .iter()
        .any(|v| *v != 0.0)
        || state[row * POLICY_FEATURES..row * POLICY_FEATURES + DYNAMIC_FEATURES]
            .iter()
            .any(|v| *v != 0.0)
}

/// The shapes of a skill's networks.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Shapes {
    /// Q-ensemble: `[100] -> hidden -> [1]`, [`Q_HEADS`] heads.
    pub q: MlpConfig,
    /// Actor: `[96] -> hidden -> [8]`.
    pub actor: MlpConfig,
    /// Dynamics: `[100] -> hidden -> [48]`.
    pub dynamics: MlpConfig,
}

impl Shapes {
    /// The networks with hidden widths `hidden` (thesis: `[256, 256]`).
    pub fn new(hidden: &[usize]) -> Self {
        let mk = |input_dim, output_dim, heads| MlpConfig {
            input_dim,
            hidden: hidden.to_vec(),
            output_dim,
            heads,
        };
        Self {
            q: mk(SA_DIM, 1, Q_HEADS),
            actor: mk(POLICY_STATE_DIM, 2 * ACTION_DIM, 1),
            dynamics: mk(SA_DIM, DYNAMICS_DIM, 1),
        }
    }
}

/// `model.json`: what a trained skill is, how it was made and how to use it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelCard {
    /// [`MODEL_FORMAT`].
    pub format: String,
    /// The skill.
    pub skill: Skill,
    /// Network shapes.
    pub shapes: Shapes,
    /// Standard deviation of each dynamic feature's delta on the training successes (the dynamics
    /// output's unit), `[48]`.
    pub dynamics_scale: Vec<f32>,
    /// The actor's entropy weight it was trained with.
    pub alpha: f64,
    /// OOD threshold on the variance of `Q` over the heads (`None` until calibrated).
    pub ood_threshold: Option<f32>,
    /// The training recipe (the resolved [`crate::train::TrainConfig`]).
    pub recipe: serde_json::Value,
    /// The training data's `data_sha256`.
    pub data_sha256: String,
    /// Training tuples used.
    pub train_tuples: u64,
}

/// A skill's three trained networks and their card.
#[derive(Debug, Clone)]
pub struct SkillModel {
    /// The card.
    pub card: ModelCard,
    /// Q-ensemble.
    pub q: Mlp,
    /// Actor.
    pub actor: Mlp,
    /// Dynamics.
    pub dynamics: Mlp,
}

/// `Q` statistics of one candidate over the ensemble.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QStats {
    /// Mean over heads of `sigmoid(logit)`.
    pub mean: f32,
    /// Min over heads.
    pub min: f32,
    /// Variance over heads (population).
    pub var: f32,
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

impl SkillModel {
    /// The files of skill `skill` under `dir`.
    pub fn skill_dir(dir: &Path, skill: Skill) -> PathBuf {
        dir.join(skill.name())
    }

    /// Loads skill `skill` from `dir/<skill>/`.
    ///
    /// # Errors
    /// [`SkillError::Io`] / [`SkillError::BadFile`] naming the file for a missing, unreadable or
    /// foreign model, or one whose weights do not match its card.
    pub fn load(dir: &Path, skill: Skill) -> Result<Self> {
        let d = Self::skill_dir(dir, skill);
        let card_path = d.join("model.json");
        let text =
            std::fs::read_to_string(&card_path).map_err(|e| SkillError::io(&card_path, e))?;
        let card: ModelCard = serde_json::from_str(&text)
            .map_err(|e| SkillError::bad_file(&card_path, "model.json", e.to_string()))?;
        if card.format != MODEL_FORMAT {
            return Err(SkillError::bad_file(
                &card_path,
                "format",
                format!("`{}`, expected `{MODEL_FORMAT}`", card.format),
            ));
        }
        if card.skill != skill {
            return Err(SkillError::bad_file(
                &card_path,
                "skill",
                format!("`{}`, expected `{skill}`", card.skill),
            ));
        }
        if card.dynamics_scale.len() != DYNAMICS_DIM {
            return Err(SkillError::bad_file(
                &card_path,
                "dynamics_scale",
                format!(
                    "{} values, expected {DYNAMICS_DIM}",
                    card.dynamics_scale.len()
                ),
            ));
        }
        let expect = Shapes::new(&card.shapes.q.hidden);
        for (name, got, want) in [
            ("shapes.q", &card.shapes.q, &expect.q),
            ("shapes.actor", &card.shapes.actor, &expect.actor),
            ("shapes.dynamics", &card.shapes.dynamics, &expect.dynamics),
        ] {
            if got.input_dim != want.input_dim
                || got.output_dim != want.output_dim
                || (name == "shapes.q" && got.heads != Q_HEADS)
            {
                return Err(SkillError::bad_file(
                    &card_path,
                    name,
                    format!("{got:?} does not fit the table domain's {want:?}"),
                ));
            }
        }
        let q = Mlp::load(card.shapes.q.clone(), &d.join("q.safetensors"))?;
        let actor = Mlp::load(card.shapes.actor.clone(), &d.join("actor.safetensors"))?;
        let dynamics = Mlp::load(
            card.shapes.dynamics.clone(),
            &d.join("dynamics.safetensors"),
        )?;
        Ok(Self {
            card,
            q,
            actor,
            dynamics,
        })
    }

    /// Writes the model to `dir/<skill>/` (each file atomically; the card last, so a directory with
    /// a card is complete).
    ///
    /// # Errors
    /// [`SkillError::Nn`] / [`SkillError::Io`] naming the file.
    pub fn save(&self, dir: &Path) -> Result<()> {
        let d = Self::skill_dir(dir, self.card.skill);
        std::fs::create_dir_all(&d).map_err(|e| SkillError::io(&d, e))?;
        self.q.save(&d.join("q.safetensors"))?;
        self.actor.save(&d.join("actor.safetensors"))?;
        self.dynamics.save(&d.join("dynamics.safetensors"))?;
        let p = d.join("model.json");
        let text = serde_json::to_string_pretty(&self.card).expect("plain data") + "\n";
        vigil_core::fs::write_atomic(&p, text.as_bytes()).map_err(|e| SkillError::io(&p, e))
    }

    /// Checks `states` (`[B, 96]`) and `actions` (`[B, 4]`, in `[-1, 1]`) and returns `B`.
    ///
    /// # Errors
    /// [`SkillError::Dimension`] for wrong lengths, [`SkillError::InvalidConfig`] naming the first
    /// action value outside `[-1, 1]` or a non-finite value.
    pub fn check_inputs(states: &[f32], actions: &[f32]) -> Result<usize> {
        if !states.len().is_multiple_of(POLICY_STATE_DIM) {
            return Err(SkillError::Dimension {
                what: "states".into(),
                actual: states.len(),
                expected: POLICY_STATE_DIM,
            });
        }
        let b = states.len() / POLICY_STATE_DIM;
        if actions.len() != b * ACTION_DIM {
            return Err(SkillError::Dimension {
                what: "actions".into(),
                actual: actions.len(),
                expected: b * ACTION_DIM,
            });
        }
        if let Some((i, v)) = states.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(SkillError::InvalidConfig {
                field: "state",
                value: format!("{v} at index {i}"),
                reason: "states must be finite".into(),
            });
        }
        if let Some((i, v)) = actions
            .iter()
            .enumerate()
            .find(|(_, v)| !(-1.0..=1.0).contains(*v))
        {
            return Err(SkillError::InvalidConfig {
                field: "action",
                value: format!("{v} at index {i}"),
                reason: "actions are normalised to [-1, 1]".into(),
            });
        }
        Ok(b)
    }

    /// `[s, a]` rows, `[B, 100]`.
    pub fn concat(states: &[f32], actions: &[f32]) -> Vec<f32> {
        let b = states.len() / POLICY_STATE_DIM;
        let mut x = Vec::with_capacity(b * SA_DIM);
        for i in 0..b {
            x.extend_from_slice(&states[i * POLICY_STATE_DIM..(i + 1) * POLICY_STATE_DIM]);
            x.extend_from_slice(&actions[i * ACTION_DIM..(i + 1) * ACTION_DIM]);
        }
        x
    }

    /// `sigmoid(logit)` of every head, `[H, B]`.
    ///
    /// # Errors
    /// As [`Self::check_inputs`].
    pub fn q_heads(&self, states: &[f32], actions: &[f32]) -> Result<Vec<f32>> {
        let b = Self::check_inputs(states, actions)?;
        let mut out = self.q.forward(&Self::concat(states, actions), b)?;
        for v in &mut out {
            *v = sigmoid(*v);
        }
        Ok(out)
    }

    /// Mean, min and variance of `Q` over the heads, per candidate.
    ///
    /// # Errors
    /// As [`Self::check_inputs`].
    pub fn q_stats(&self, states: &[f32], actions: &[f32]) -> Result<Vec<QStats>> {
        let heads = self.q_heads(states, actions)?;
        let b = heads.len() / Q_HEADS;
        Ok((0..b)
            .map(|i| {
                let vals = (0..Q_HEADS).map(|h| heads[h * b + i]);
                let mean = vals.clone().sum::<f32>() / Q_HEADS as f32;
                let min = vals.clone().fold(f32::INFINITY, f32::min);
                let var = vals.map(|v| (v - mean) * (v - mean)).sum::<f32>() / Q_HEADS as f32;
                QStats { mean, min, var }
            })
            .collect())
    }

    /// The actor's deterministic actions `tanh(mean)`, `[B, 4]`.
    ///
    /// # Errors
    /// [`SkillError::Dimension`] for a wrong length.
    pub fn act(&self, states: &[f32]) -> Result<Vec<f32>> {
        let (mean, _) = self.actor_gaussian(states)?;
        Ok(mean.iter().map(|m| m.tanh()).collect())
    }

    /// The actor's Gaussian before the squashing: `(mean [B, 4], log_std [B, 4])`.
    ///
    /// # Errors
    /// [`SkillError::Dimension`] for a wrong length.
    pub fn actor_gaussian(&self, states: &[f32]) -> Result<(Vec<f32>, Vec<f32>)> {
        if !states.len().is_multiple_of(POLICY_STATE_DIM) {
            return Err(SkillError::Dimension {
                what: "states".into(),
                actual: states.len(),
                expected: POLICY_STATE_DIM,
            });
        }
        let b = states.len() / POLICY_STATE_DIM;
        let out = self.actor.forward(states, b)?;
        Ok(split_actor(&out, b))
    }

    /// Next states `[B, 96]` predicted by the dynamics.
    ///
    /// # Errors
    /// As [`Self::check_inputs`].
    pub fn predict(&self, states: &[f32], actions: &[f32]) -> Result<Vec<f32>> {
        let b = Self::check_inputs(states, actions)?;
        let delta = self.dynamics.forward(&Self::concat(states, actions), b)?;
        Ok(apply_delta(states, &delta, &self.card.dynamics_scale))
    }
}

/// Splits an actor output `[B, 8]` into the mean and the squashed log-std.
pub fn split_actor(out: &[f32], batch: usize) -> (Vec<f32>, Vec<f32>) {
    let mut mean = Vec::with_capacity(batch * ACTION_DIM);
    let mut log_std = Vec::with_capacity(batch * ACTION_DIM);
    for i in 0..batch {
        let row = &out[i * 2 * ACTION_DIM..(i + 1) * 2 * ACTION_DIM];
        mean.extend_from_slice(&row[..ACTION_DIM]);
        log_std.extend(row[ACTION_DIM..].iter().map(|r| squash_log_std(*r)));
    }
    (mean, log_std)
}

/// `LOG_STD_MIN + (LOG_STD_MAX - LOG_STD_MIN) * (tanh(raw) + 1) / 2`.
pub fn squash_log_std(raw: f32) -> f32 {
    LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (raw.tanh() + 1.0)
}

/// The dynamics' next states from `states` `[B, 96]` and scaled deltas `[B, 48]`.
pub fn apply_delta(states: &[f32], delta: &[f32], scale: &[f32]) -> Vec<f32> {
    let b = states.len() / POLICY_STATE_DIM;
    let mut next = states.to_vec();
    for i in 0..b {
        let s = &states[i * POLICY_STATE_DIM..(i + 1) * POLICY_STATE_DIM];
        let n = &mut next[i * POLICY_STATE_DIM..(i + 1) * POLICY_STATE_DIM];
        for r in 0..POLICY_MAX_OBJECTS {
            if !row_present(s, r) {
                continue;
            }
            for j in 0..DYNAMIC_FEATURES {
                let k = r * DYNAMIC_FEATURES + j;
                let idx = dynamic_index(r, j);
                n[idx] = (s[idx] + delta[i * DYNAMICS_DIM + k] * scale[k]).clamp(-0.5, 0.5);
            }
        }
    }
    next
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_std_is_squashed_into_its_range() {
        assert!((squash_log_std(-100.0) - LOG_STD_MIN).abs() < 1e-5);
        assert!((squash_log_std(100.0) - LOG_STD_MAX).abs() < 1e-5);
        assert!((squash_log_std(0.0) - f32::midpoint(LOG_STD_MIN, LOG_STD_MAX)).abs() < 1e-6);
    }

    #[test]
    fn delta_moves_present_rows_only_and_clamps() {
        let mut s = vec![0f32; POLICY_STATE_DIM];
        s[dynamic_index(0, 0)] = 0.45;
        s[6] = 0.1; // row 0 has a size
        let delta = vec![1f32; DYNAMICS_DIM];
        let scale = vec![0.1f32; DYNAMICS_DIM];
        let n = apply_delta(&s, &delta, &scale);
        assert!((n[0] - 0.5).abs() < 1e-6, "clamped: {}", n[0]);
        assert!((n[1] - 0.1).abs() < 1e-6);
        assert!((n[6] - 0.1).abs() < 1e-6, "static copied");
        assert!(
            n[POLICY_FEATURES..].iter().all(|v| *v == 0.0),
            "absent rows stay 0"
        );
    }

    #[test]
    fn bad_inputs_are_named() {
        let s = vec![0f32; POLICY_STATE_DIM];
        let e = SkillModel::check_inputs(&s[..95], &[0.0; 4]).unwrap_err();
        assert!(e.to_string().contains("states has 95"), "{e}");
        let e = SkillModel::check_inputs(&s, &[0.0, 9.0, 0.0, 0.0]).unwrap_err();
        assert!(e.to_string().contains("9 at index 1"), "{e}");
        let e = SkillModel::check_inputs(&s, &[0.0; 3]).unwrap_err();
        assert!(e.to_string().contains("actions has 3"), "{e}");
    }
}
