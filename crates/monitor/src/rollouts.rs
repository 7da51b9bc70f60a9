//! Recorded rollouts, as the offline detectors read them.
//!
//! A rollout dataset (written by `vigil rollout pusht`, layout in `docs/dataset-format.md`) has one row
//! per policy inference step. The detectors use only what a deployed robot would have: the
//! observation window the policy conditioned on, the executed chunk, the extra batch of sampled
//! chunks, and the environment step; the episode's `success` is the label.

use std::path::{Path, PathBuf};

use vigil_data::columns::{
    ACTION_CHUNK, ACTION_SAMPLES, ENV_STEP, NEXT_COVERAGE, OBSERVATION_STATE, OBSERVATION_WINDOW,
};

use crate::{MonitorError, Result};

/// One recorded episode: `T` inference steps.
#[derive(Debug, Clone, PartialEq)]
pub struct RolloutEpisode {
    /// The dataset it came from.
    pub dataset: PathBuf,
    /// Episode index in the dataset.
    pub index: usize,
    /// Seconds per environment step of the recording: `1 / fps` of the dataset (the environment's
    /// control period; `env_step * control_period_secs` is the time of an inference step).
    pub control_period_secs: f64,
    /// Reset seed (episode metadata `seed`), when recorded.
    pub seed: Option<u64>,
    /// Variation name (episode metadata `variation`).
    pub variation: String,
    /// Whether the policy succeeded (the label: a failed episode is a positive).
    pub success: bool,
    /// Prediction horizon `h`.
    pub horizon: usize,
    /// Action dimension `A`.
    pub action_dim: usize,
    /// Sampled chunks per step `B`.
    pub batch: usize,
    /// Length of one flattened observation window.
    pub window_len: usize,
    /// Actions executed per inference step `k` (consecutive chunks overlap in `h - k` actions).
    pub execution_horizon: usize,
    /// Environment step of each inference step, `[T]`.
    pub env_steps: Vec<usize>,
    /// Observation windows, `[T, window_len]`.
    pub obs_windows: Vec<f32>,
    /// Executed chunks, `[T, h, A]`.
    pub chunks: Vec<f32>,
    /// Sampled chunks, `[T, B, h, A]`.
    pub samples: Vec<f32>,
    /// Length of one `observation.state` row (0 when the dataset has no such column).
    pub state_dim: usize,
    /// Environment states at each inference step, `[T, state_dim]` (empty without the column): what the
    /// CLI re-renders the VLM monitor's frames from.
    pub states: Vec<f32>,
    /// Task progress after each inference step's executed actions, `[T]` (PushT's coverage; empty
    /// without the `next.coverage` column). Not a detector input: it dates a failure
    /// ([`RolloutEpisode::last_progress_step`]).
    pub coverage: Vec<f32>,
    /// The first environment step at which the episode met its success criterion (episode metadata
    /// `success_env_step`; `None` for failures and older recordings).
    pub success_env_step: Option<usize>,
    /// Whether the episode ran to the step limit whatever happened (`vigil rollout pusht
    /// --fixed-length`; metadata `fixed_length`).
    pub fixed_length: bool,
}

/// Coverage must rise by more than this over its best so far to count as progress.
pub const PROGRESS_EPSILON: f32 = 1e-3;

impl RolloutEpisode {
    /// Inference steps `T`.
    pub fn steps(&self) -> usize {
        self.env_steps.len()
    }

    /// The observation window of step `t`.
    pub fn window(&self, t: usize) -> &[f32] {
        &self.obs_windows[t * self.window_len..(t + 1) * self.window_len]
    }

    /// The executed chunk of step `t`, `[h, A]`.
    pub fn chunk(&self, t: usize) -> &[f32] {
        let per = self.horizon * self.action_dim;
        &self.chunks[t * per..(t + 1) * per]
    }

    /// The environment state at step `t`, `[state_dim]` (empty without `observation.state`).
    pub fn state(&self, t: usize) -> &[f32] {
        self.states
            .get(t * self.state_dim..(t + 1) * self.state_dim)
            .unwrap_or(&[])
    }

    /// The sampled chunks of step `t`, `[B, h, A]`.
    pub fn samples(&self, t: usize) -> &[f32] {
        let per = self.batch * self.horizon * self.action_dim;
        &self.samples[t * per..(t + 1) * per]
    }

    /// The last inference step whose executed actions raised the episode's best coverage so far by more
    /// than [`PROGRESS_EPSILON`] (step 0 always counts); `None` without a coverage column. For a failure
    /// this dates when the task stopped progressing, which a detector's alarm can be measured against.
    pub fn last_progress_step(&self) -> Option<usize> {
        let mut best = f32::NEG_INFINITY;
        let mut last = None;
        for (t, &c) in self.coverage.iter().enumerate() {
            if c > best + PROGRESS_EPSILON {
                last = Some(t);
            }
            best = best.max(c);
        }
        last
    }

    /// Whether the episode holds recorded column `name` ([`vigil_data::columns`]): the observation
    /// window, executed chunk and environment step always; the sampled chunks when `B > 0`;
    /// `observation.state` when it was recorded; nothing else.
    pub fn has_column(&self, name: &str) -> bool {
        match name {
            OBSERVATION_WINDOW | ACTION_CHUNK | ENV_STEP => true,
            ACTION_SAMPLES => self.batch > 0,
            OBSERVATION_STATE => self.state_dim > 0,
            _ => false,
        }
    }
}

fn invalid(dataset: &Path, field: &str, reason: impl Into<String>) -> MonitorError {
    MonitorError::InvalidRollouts {
        path: dataset.to_owned(),
        field: field.to_owned(),
        reason: reason.into(),
    }
}

/// Reads every episode of a rollout dataset.
///
/// # Errors
/// [`MonitorError::Data`] when the dataset cannot be read; [`MonitorError::InvalidRollouts`] naming
/// the dataset and the column or field when it lacks `action.samples` (record with `--batch B`),
/// shapes disagree, or an episode has no `success` label.
pub fn read_rollouts(dir: &Path) -> Result<Vec<RolloutEpisode>> {
    let dataset = vigil_data::Dataset::open(dir).map_err(|e| MonitorError::Data {
        path: dir.to_owned(),
        source: Box::new(e),
    })?;
    let control_period_secs = 1.0 / f64::from(dataset.info().fps);
    let features = &dataset.info().features;
    let shape = |name: &str| -> Result<Vec<usize>> {
        features.get(name).map(|f| f.shape.clone()).ok_or_else(|| {
            invalid(
                dir,
                name,
                "no such column (record the rollouts with --batch B)",
            )
        })
    };
    let samples_shape = shape(ACTION_SAMPLES)?;
    let chunk_shape = shape(ACTION_CHUNK)?;
    let window_shape = shape(OBSERVATION_WINDOW)?;
    let [batch, horizon, action_dim] = samples_shape[..] else {
        return Err(invalid(
            dir,
            ACTION_SAMPLES,
            format!("shape {samples_shape:?} is not [B, h, A]"),
        ));
    };
    if chunk_shape != [horizon, action_dim] {
        return Err(invalid(
            dir,
            ACTION_CHUNK,
            format!("shape {chunk_shape:?} does not match action.samples {samples_shape:?}"),
        ));
    }
    let window_len: usize = window_shape.iter().product();
    let state_dim: usize = features
        .get(OBSERVATION_STATE)
        .map_or(0, |f| f.shape.iter().product());
    let mut out = Vec::with_capacity(dataset.num_episodes());
    for meta in dataset.episodes() {
        let index = meta.episode_index;
        let ep = dataset
            .read_episode(index)
            .map_err(|e| MonitorError::Data {
                path: dir.to_owned(),
                source: Box::new(e),
            })?;
        let field = |name: &str| format!("episode {index}: {name}");
        let success = meta
            .success
            .ok_or_else(|| invalid(dir, &field("success"), "missing from the episode metadata"))?;
        let column_err = |e: vigil_data::DataError| MonitorError::Data {
            path: dir.to_owned(),
            source: Box::new(e),
        };
        let env_steps: Vec<usize> = ep
            .i64_column(ENV_STEP)
            .map_err(column_err)?
            .iter()
            .map(|v| usize::try_from(*v).unwrap_or(0))
            .collect();
        let execution_horizon = match meta
            .extra
            .get("execution_horizon")
            .and_then(serde_json::Value::as_u64)
        {
            Some(k) => k as usize,
            // Older recordings: the stride between the first two inference steps.
            None if env_steps.len() >= 2 => env_steps[1] - env_steps[0],
            None => horizon / 2,
        };
        if execution_horizon == 0 || execution_horizon >= horizon {
            return Err(invalid(
                dir,
                &field("execution_horizon"),
                format!("{execution_horizon} is not in 1..{horizon}"),
            ));
        }
        let episode = RolloutEpisode {
            dataset: dir.to_owned(),
            index,
            control_period_secs,
            seed: meta.extra.get("seed").and_then(serde_json::Value::as_u64),
            variation: meta
                .extra
                .get("variation")
                .and_then(|v| v.as_str())
                .unwrap_or("")
                .to_owned(),
            success,
            horizon,
            action_dim,
            batch,
            window_len,
            execution_horizon,
            obs_windows: ep
                .f32_column(OBSERVATION_WINDOW)
                .map_err(column_err)?
                .to_vec(),
            chunks: ep.f32_column(ACTION_CHUNK).map_err(column_err)?.to_vec(),
            samples: ep.f32_column(ACTION_SAMPLES).map_err(column_err)?.to_vec(),
            state_dim,
            states: if state_dim > 0 {
                ep.f32_column(OBSERVATION_STATE)
                    .map_err(column_err)?
                    .to_vec()
            } else {
                Vec::new()
            },
            coverage: if features.contains_key(NEXT_COVERAGE) {
                ep.f32_column(NEXT_COVERAGE).map_err(column_err)?.to_vec()
            } else {
                Vec::new()
            },
            success_env_step: meta
                .extra
                .get("success_env_step")
                .and_then(serde_json::Value::as_u64)
                .map(|v| v as usize),
            fixed_length: meta
                .extra
                .get("fixed_length")
                .and_then(serde_json::Value::as_bool)
                .unwrap_or(false),
            env_steps,
        };
        let t = episode.steps();
        if !episode.coverage.is_empty() && episode.coverage.len() != t {
            return Err(invalid(
                dir,
                &field(NEXT_COVERAGE),
                format!("{} values for {t} steps", episode.coverage.len()),
            ));
        }
        for (name, len, per) in [
            (OBSERVATION_WINDOW, episode.obs_windows.len(), window_len),
            (ACTION_CHUNK, episode.chunks.len(), horizon * action_dim),
            (
                ACTION_SAMPLES,
                episode.samples.len(),
                batch * horizon * action_dim,
            ),
            (OBSERVATION_STATE, episode.states.len(), state_dim),
        ] {
            if len != t * per {
                return Err(invalid(
                    dir,
                    &field(name),
                    format!("{len} values for {t} steps of {per}"),
                ));
            }
        }
        out.push(episode);
    }
    Ok(out)
}

/// A synthetic episode for unit tests: `steps` inference steps two env steps apart, `h = 4`, `A = 1`,
/// `B = 1`, all values zero.
#[cfg(test)]
pub(crate) fn synthetic_episode(index: usize, success: bool, steps: usize) -> RolloutEpisode {
    RolloutEpisode {
        dataset: "synthetic".into(),
        index,
        control_period_secs: 0.1,
        seed: None,
        variation: "default".into(),
        success,
        horizon: 4,
        action_dim: 1,
        batch: 1,
        window_len: 1,
        execution_horizon: 2,
        env_steps: (0..steps).map(|t| 2 * t).collect(),
        obs_windows: vec![0.0; steps],
        chunks: vec![0.0; 4 * steps],
        samples: vec![0.0; 4 * steps],
        state_dim: 0,
        states: Vec::new(),
        coverage: Vec::new(),
        success_env_step: None,
        fixed_length: false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_last_progress_step_is_the_last_rise_of_the_best_coverage() {
        let mut ep = synthetic_episode(0, false, 6);
        assert_eq!(ep.last_progress_step(), None, "no coverage column");
        // Rises at steps 0, 1 and 3; step 4 falls, step 5 only matches the best (no progress).
        ep.coverage = vec![0.1, 0.3, 0.3, 0.5, 0.2, 0.5];
        assert_eq!(ep.last_progress_step(), Some(3));
        // A rise below the epsilon does not count.
        ep.coverage = vec![0.1, 0.3, 0.3005];
        assert_eq!(ep.last_progress_step(), Some(1));
    }
}
