//! The push-model streaming STAC detector for a robot control loop, and its offline counterpart.
//!
//! At every policy inference step the control loop hands the detector the batch of sampled chunks
//! ([`StacDetector::observe`]). The detector scores it against the previous step's batch, adds the distance
//! to the episode's running sum `eta_t` (the thesis's cumulative score), and raises an alarm once
//! `eta_t > threshold`. The first inference step of an episode has no previous batch, hence no score
//! (`eta_0 = 0`). [`StacDetector::reset`] starts a new episode.
//!
//! [`cumulative_scores`] and [`first_exceedance`] compute the same series offline from per-step distances.

use serde::{Deserialize, Serialize};

use crate::{Calibration, MonitorError, Result, StacConfig, StacScorer, TimeVarying};

/// What the detector concluded at one inference step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Verdict {
    /// The inference step within the episode, from 0.
    pub step: usize,
    /// The STAC distance to the previous step's batch; `None` at step 0.
    pub score: Option<f64>,
    /// The running sum of the episode's distances so far, `eta_t` (0 at step 0).
    pub cumulative: f64,
    /// Whether the detector is in alarm: `cumulative > threshold` (at this step's threshold, for a
    /// time-varying one) at this or any earlier step of the episode (the alarm latches until
    /// [`StacDetector::reset`]).
    pub alarm: bool,
    /// The first step at which the cumulative score exceeded the threshold, if any.
    pub first_alarm_step: Option<usize>,
}

/// A streaming STAC failure detector (push model: the control loop calls [`StacDetector::observe`]).
///
/// The previous batch is copied into a buffer kept across steps and the scorer reuses its scratch space,
/// so in steady state (same batch size every step) `observe` allocates nothing.
#[derive(Debug, Clone)]
pub struct StacDetector {
    scorer: StacScorer,
    threshold: f64,
    time_varying: Option<TimeVarying>,
    prev: Vec<f32>,
    prev_batch: usize,
    has_prev: bool,
    step: usize,
    cumulative: f64,
    first_alarm_step: Option<usize>,
}

impl StacDetector {
    /// A detector with the config and threshold of a STAC calibration, constant or time-varying
    /// ([`crate::threshold`](mod@crate::threshold): the alarm is then `eta_t > tau_t`). A calibration's cut-off is an offline
    /// evaluation device and is not applied here: the detector keeps scoring after it.
    ///
    /// # Errors
    /// [`MonitorError::ConfigMismatch`] when the calibration's config is not a [`StacConfig`], or
    /// [`MonitorError::InvalidConfig`] when it does not validate.
    pub fn new(calibration: &Calibration) -> Result<Self> {
        let mut detector = Self::from_config(calibration.stac_config()?, calibration.threshold)?;
        detector.time_varying.clone_from(&calibration.time_varying);
        Ok(detector)
    }

    /// A detector for `config` that alarms when the cumulative score exceeds `threshold`.
    ///
    /// # Errors
    /// [`MonitorError::InvalidConfig`] when the config does not validate or `threshold` is NaN.
    pub fn from_config(config: StacConfig, threshold: f64) -> Result<Self> {
        if threshold.is_nan() {
            return Err(MonitorError::InvalidConfig {
                field: "threshold",
                value: threshold.to_string(),
                reason: "must not be NaN".to_owned(),
            });
        }
        Ok(Self {
            scorer: StacScorer::new(config)?,
            threshold,
            time_varying: None,
            prev: Vec::new(),
            prev_batch: 0,
            has_prev: false,
            step: 0,
            cumulative: 0.0,
            first_alarm_step: None,
        })
    }

    /// The alarm threshold: on the cumulative score for a constant calibration, on its margin for a
    /// time-varying one ([`StacDetector::threshold_at`] gives the threshold on the cumulative score).
    pub fn threshold(&self) -> f64 {
        self.threshold
    }

    /// The threshold on the cumulative score at inference step `t`.
    pub fn threshold_at(&self, t: usize) -> f64 {
        self.time_varying
            .as_ref()
            .map_or(self.threshold, |tv| tv.threshold_at(t))
    }

    /// The config.
    pub fn config(&self) -> &StacConfig {
        self.scorer.config()
    }

    /// The cumulative score of the current episode.
    pub fn cumulative(&self) -> f64 {
        self.cumulative
    }

    /// Scores the batch sampled at this inference step.
    ///
    /// # Shapes
    /// `samples`: `[batch, h, A]` row-major; `batch` may change between steps.
    ///
    /// # Errors
    /// [`MonitorError::ShapeMismatch`] when `samples.len() != batch * h * A` or `batch == 0`; the detector's
    /// state is then unchanged.
    pub fn observe(&mut self, samples: &[f32], batch: usize) -> Result<Verdict> {
        let c = self.scorer.config();
        let (h, a) = (c.horizon, c.action_dim);
        if batch == 0 || samples.len() != batch * h * a {
            return Err(MonitorError::ShapeMismatch {
                what: "observed batch",
                shape: vec![batch, h, a],
                expected: batch * h * a,
                actual: samples.len(),
            });
        }
        let score = if self.has_prev {
            let s = self
                .scorer
                .distance(&self.prev, self.prev_batch, samples, batch)?;
            self.cumulative += s;
            Some(s)
        } else {
            None
        };
        let margin = self
            .time_varying
            .as_ref()
            .map_or(self.cumulative, |tv| tv.margin(self.step, self.cumulative));
        if self.first_alarm_step.is_none() && margin > self.threshold {
            self.first_alarm_step = Some(self.step);
        }
        self.prev.clear();
        self.prev.extend_from_slice(samples);
        self.prev_batch = batch;
        self.has_prev = true;
        let verdict = Verdict {
            step: self.step,
            score,
            cumulative: self.cumulative,
            alarm: self.first_alarm_step.is_some(),
            first_alarm_step: self.first_alarm_step,
        };
        self.step += 1;
        Ok(verdict)
    }

    /// Starts a new episode: forgets the previous batch, the step counter, the score and the alarm (the
    /// buffers keep their capacity).
    pub fn reset(&mut self) {
        self.prev.clear();
        self.prev_batch = 0;
        self.has_prev = false;
        self.step = 0;
        self.cumulative = 0.0;
        self.first_alarm_step = None;
    }
}

/// The chunk shapes a [`ScoreDetector`] scores: prediction horizon `h`, execution horizon `k` (actions
/// executed per inference step) and action dimension `A`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ChunkShape {
    /// Prediction horizon `h`.
    pub horizon: usize,
    /// Actions executed per inference step `k`.
    pub execution_horizon: usize,
    /// Action dimension `A`.
    pub action_dim: usize,
}

/// One inference step's inputs to a [`ScoreDetector`]: what the policy sampled, executed and saw.
#[derive(Debug, Clone, Copy)]
pub struct StepInput<'s> {
    /// The sampled chunks, `[batch, h, A]` row-major.
    pub samples: &'s [f32],
    /// `B`, constant within an episode.
    pub batch: usize,
    /// The executed chunk, `[h, A]`: needed by the scores that read `action.chunk` (temporal-min, rnd,
    /// the temporal model scores).
    pub executed: Option<&'s [f32]>,
    /// The observation window the policy conditioned on (flattened, same length every step): needed by
    /// the scores that read `observation.window` (rnd, the model scores, the embedding baseline).
    pub obs_window: Option<&'s [f32]>,
    /// The environment step of this inference step (default: `step * k`).
    pub env_step: Option<usize>,
}

impl<'s> StepInput<'s> {
    /// Sampled chunks alone (what the STAC and output-variance scores read).
    pub fn samples(samples: &'s [f32], batch: usize) -> Self {
        Self {
            samples,
            batch,
            executed: None,
            obs_window: None,
            env_step: None,
        }
    }
}

/// A streaming detector for any score of the registry: the push-model counterpart of
/// [`crate::Scorer`] over recorded episodes, as [`StacDetector`] is STAC's.
///
/// Each [`ScoreDetector::observe`] appends the step to the episode so far and asks the score for that
/// step's value ([`crate::StepScore::step_score`]), so the verdicts equal the offline
/// [`crate::Scorer::step_scores`] and running sum of the same episode, step for step (tested for
/// every built-in score). It keeps the episode's inputs until [`ScoreDetector::reset`]
/// (`B * h * A + h * A + window` floats per step); a score without its own `step_score` rescores
/// the whole episode at every step. The alarm is `cumulative > threshold` (at this step's threshold,
/// for a time-varying calibration), latched.
pub struct ScoreDetector<'a> {
    scorer: crate::Scorer<'a>,
    shape: ChunkShape,
    threshold: f64,
    time_varying: Option<TimeVarying>,
    episode: crate::RolloutEpisode,
    episodes: u64,
    has_window: bool,
    has_executed: bool,
    cumulative: f64,
    first_alarm_step: Option<usize>,
}

impl std::fmt::Debug for ScoreDetector<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ScoreDetector")
            .field("score", &self.scorer.name())
            .field("shape", &self.shape)
            .field("threshold", &self.threshold)
            .field("step", &self.episode.steps())
            .field("cumulative", &self.cumulative)
            .finish_non_exhaustive()
    }
}

fn shape_error(
    field: &'static str,
    value: &dyn std::fmt::Display,
    reason: impl Into<String>,
) -> MonitorError {
    MonitorError::InvalidConfig {
        field,
        value: value.to_string(),
        reason: reason.into(),
    }
}

impl<'a> ScoreDetector<'a> {
    /// A detector with the score, fitted state and threshold of `calibration` (a file of
    /// `vigil monitor calibrate`, [`crate::Scorer::calibrate`] or [`Calibration::stac`]), built-in
    /// scores only ([`ScoreDetector::with_registry`] for registered ones). `execution_horizon` is
    /// needed unless the calibration is a STAC one, which records it (a different one is refused);
    /// `h` and `A` are read from the first step's batch when the calibration does not record them,
    /// so [`ScoreDetector::observe`] takes them from `shape` when given.
    ///
    /// # Errors
    /// As [`ScoreDetector::with_registry`].
    pub fn new(
        calibration: &Calibration,
        policy: Option<&'a dyn vigil_core::DiffusionScoring>,
        shape: Option<ChunkShape>,
    ) -> Result<Self> {
        Self::with_registry(&crate::ScoreRegistry::builtin(), calibration, policy, shape)
    }

    /// [`ScoreDetector::new`] with the scores of `registry`.
    ///
    /// # Errors
    /// [`MonitorError::ConfigMismatch`] when the calibration's config is neither a STAC config nor a
    /// fitted score; [`MonitorError::UnknownScore`]; [`MonitorError::NeedsPolicy`];
    /// [`MonitorError::InvalidConfig`] when no shape is given for a calibration that does not record
    /// one, or a given one contradicts it.
    pub fn with_registry(
        registry: &crate::ScoreRegistry,
        calibration: &Calibration,
        policy: Option<&'a dyn vigil_core::DiffusionScoring>,
        shape: Option<ChunkShape>,
    ) -> Result<Self> {
        let (scorer, recorded) =
            if let Ok(stac) = serde_json::from_value::<StacConfig>(calibration.config.clone()) {
                // `vigil.calibrate` / `Calibration::stac`: the config is the STAC config itself.
                let config = crate::ScoreConfig {
                    statistic: Some(stac.statistic),
                    dims: stac.dims.clone(),
                    ..crate::ScoreConfig::of(crate::ScoreKind::from_name(stac.statistic.name())?)
                };
                (registry.scorer(config, policy)?, Some(stac))
            } else {
                let scorer = registry.from_calibration(calibration, policy)?;
                let recorded = scorer.fitted().stac.clone();
                (scorer, recorded)
            };
        let shape = match (recorded, shape) {
            (Some(stac), given) => {
                let recorded = ChunkShape {
                    horizon: stac.horizon,
                    execution_horizon: stac.execution_horizon,
                    action_dim: stac.action_dim,
                };
                if let Some(given) = given
                    && given != recorded
                {
                    return Err(shape_error(
                        "shape",
                        &format!("{given:?}"),
                        format!("the calibration was made for {recorded:?}"),
                    ));
                }
                recorded
            }
            (None, Some(given)) => given,
            (None, None) => {
                return Err(shape_error(
                    "shape",
                    &"none",
                    format!(
                        "score {} does not record its chunk shape: give h, k and A",
                        scorer.name()
                    ),
                ));
            }
        };
        let mut detector = Self::from_scorer(scorer, shape, calibration.threshold)?;
        detector.time_varying.clone_from(&calibration.time_varying);
        Ok(detector)
    }

    /// A detector for `scorer` (fitted where its score needs it) that alarms when the cumulative score
    /// exceeds `threshold`.
    ///
    /// # Errors
    /// [`MonitorError::InvalidConfig`] for a NaN threshold or an empty or inconsistent shape
    /// (`k > h`).
    pub fn from_scorer(
        scorer: crate::Scorer<'a>,
        shape: ChunkShape,
        threshold: f64,
    ) -> Result<Self> {
        if threshold.is_nan() {
            return Err(shape_error("threshold", &threshold, "must not be NaN"));
        }
        if shape.horizon == 0 || shape.action_dim == 0 || shape.execution_horizon == 0 {
            return Err(shape_error(
                "shape",
                &format!("{shape:?}"),
                "every size at least 1",
            ));
        }
        if shape.execution_horizon > shape.horizon {
            return Err(shape_error(
                "shape.execution_horizon",
                &shape.execution_horizon,
                format!("at most the horizon {}", shape.horizon),
            ));
        }
        let episode = crate::RolloutEpisode {
            dataset: "<live>".into(),
            index: 0,
            control_period_secs: 0.0,
            seed: None,
            variation: String::new(),
            success: false,
            horizon: shape.horizon,
            action_dim: shape.action_dim,
            batch: 0,
            window_len: 0,
            execution_horizon: shape.execution_horizon,
            env_steps: Vec::new(),
            obs_windows: Vec::new(),
            chunks: Vec::new(),
            samples: Vec::new(),
            state_dim: 0,
            states: Vec::new(),
            coverage: Vec::new(),
            success_env_step: None,
            fixed_length: false,
        };
        Ok(Self {
            scorer,
            shape,
            threshold,
            time_varying: None,
            episode,
            episodes: 0,
            has_window: false,
            has_executed: false,
            cumulative: 0.0,
            first_alarm_step: None,
        })
    }

    /// The scorer.
    pub fn scorer(&self) -> &crate::Scorer<'a> {
        &self.scorer
    }

    /// The chunk shape.
    pub fn shape(&self) -> ChunkShape {
        self.shape
    }

    /// The alarm threshold (on the margin for a time-varying calibration, as [`StacDetector::threshold`]).
    pub fn threshold(&self) -> f64 {
        self.threshold
    }

    /// The threshold on the cumulative score at inference step `t`.
    pub fn threshold_at(&self, t: usize) -> f64 {
        self.time_varying
            .as_ref()
            .map_or(self.threshold, |tv| tv.threshold_at(t))
    }

    /// The cumulative score of the current episode.
    pub fn cumulative(&self) -> f64 {
        self.cumulative
    }

    /// The episode so far, as a recorded episode (what the score sees).
    pub fn episode(&self) -> &crate::RolloutEpisode {
        &self.episode
    }

    /// Scores this inference step.
    ///
    /// # Errors
    /// [`MonitorError::ShapeMismatch`] for a batch, chunk or window of the wrong size (the batch and
    /// window sizes are fixed by the episode's first step), [`MonitorError::InvalidRollouts`] when
    /// the score reads an input this step lacks (or that the first step lacked), and the score's own
    /// errors. The detector's state is then unchanged.
    pub fn observe(&mut self, input: StepInput<'_>) -> Result<Verdict> {
        use vigil_data::columns::{ACTION_CHUNK, OBSERVATION_WINDOW};
        let ChunkShape {
            horizon: h,
            execution_horizon: k,
            action_dim: a,
        } = self.shape;
        let t = self.episode.steps();
        let mismatch = |what: &'static str, shape: Vec<usize>, expected: usize, actual: usize| {
            MonitorError::ShapeMismatch {
                what,
                shape,
                expected,
                actual,
            }
        };
        let batch = if t == 0 {
            input.batch
        } else {
            self.episode.batch
        };
        if input.batch == 0 || input.batch != batch || input.samples.len() != batch * h * a {
            return Err(mismatch(
                "observed batch",
                vec![input.batch, h, a],
                batch.max(1) * h * a,
                input.samples.len(),
            ));
        }
        if let Some(chunk) = input.executed
            && chunk.len() != h * a
        {
            return Err(mismatch("executed chunk", vec![h, a], h * a, chunk.len()));
        }
        let (has_window, has_executed) = if t == 0 {
            (input.obs_window.is_some(), input.executed.is_some())
        } else {
            (self.has_window, self.has_executed)
        };
        let window_len = if t == 0 {
            input.obs_window.map_or(0, <[f32]>::len)
        } else {
            self.episode.window_len
        };
        match input.obs_window {
            Some(w) if !has_window || w.len() != window_len => {
                return Err(mismatch(
                    "observation window",
                    vec![window_len],
                    window_len,
                    w.len(),
                ));
            }
            None if has_window => {
                return Err(mismatch(
                    "observation window",
                    vec![window_len],
                    window_len,
                    0,
                ));
            }
            _ => {}
        }
        if input.executed.is_none() && has_executed {
            return Err(mismatch("executed chunk", vec![h, a], h * a, 0));
        }
        for column in self.scorer.score().columns() {
            let missing = match *column {
                OBSERVATION_WINDOW => !has_window,
                ACTION_CHUNK => !has_executed,
                _ => false,
            };
            if missing {
                return Err(MonitorError::InvalidRollouts {
                    path: self.episode.dataset.clone(),
                    field: (*column).to_owned(),
                    reason: format!(
                        "score {} reads it: pass it at every step",
                        self.scorer.name()
                    ),
                });
            }
        }
        let ep = &mut self.episode;
        ep.batch = batch;
        ep.window_len = window_len;
        ep.env_steps.push(input.env_step.unwrap_or(t * k));
        ep.samples.extend_from_slice(input.samples);
        match input.executed {
            Some(chunk) => ep.chunks.extend_from_slice(chunk),
            None => ep.chunks.resize(ep.chunks.len() + h * a, 0.0),
        }
        if let Some(w) = input.obs_window {
            ep.obs_windows.extend_from_slice(w);
        }
        let score = match self
            .scorer
            .score()
            .step_score(ep, t, &self.scorer.context())
        {
            Ok(score) => score,
            Err(e) => {
                self.truncate(t);
                return Err(e);
            }
        };
        if t == 0 {
            self.has_window = has_window;
            self.has_executed = has_executed;
        }
        self.cumulative += score.unwrap_or(0.0);
        let margin = self
            .time_varying
            .as_ref()
            .map_or(self.cumulative, |tv| tv.margin(t, self.cumulative));
        if self.first_alarm_step.is_none() && margin > self.threshold {
            self.first_alarm_step = Some(t);
        }
        Ok(Verdict {
            step: t,
            score,
            cumulative: self.cumulative,
            alarm: self.first_alarm_step.is_some(),
            first_alarm_step: self.first_alarm_step,
        })
    }

    /// Drops the steps from `t` on (undoing a failed step).
    fn truncate(&mut self, t: usize) {
        let ep = &mut self.episode;
        let (h, a) = (ep.horizon, ep.action_dim);
        ep.env_steps.truncate(t);
        ep.samples.truncate(t * ep.batch * h * a);
        ep.chunks.truncate(t * h * a);
        ep.obs_windows.truncate(t * ep.window_len);
        if t == 0 {
            ep.batch = 0;
            ep.window_len = 0;
        }
    }

    /// Starts a new episode, with the reset seed the model-based scores seed their noise from (as a
    /// recorded episode's `seed`; `None`: the episode counter).
    pub fn reset(&mut self, seed: Option<u64>) {
        self.episodes += 1;
        self.truncate(0);
        self.episode.index = usize::try_from(self.episodes).unwrap_or(usize::MAX);
        self.episode.seed = seed;
        self.has_window = false;
        self.has_executed = false;
        self.cumulative = 0.0;
        self.first_alarm_step = None;
    }
}

/// The cumulative score per inference step from an episode's per-step distances: `distances[i]` is the
/// distance computed at inference step `i + 1`, and the result has `distances.len() + 1` entries, with
/// `0.0` at step 0 (no score) and `sum(distances[..t])` at step `t`, as [`Verdict::cumulative`].
pub fn cumulative_scores(distances: &[f64]) -> Vec<f64> {
    let mut out = Vec::with_capacity(distances.len() + 1);
    let mut sum = 0.0;
    out.push(sum);
    for &d in distances {
        sum += d;
        out.push(sum);
    }
    out
}

/// The first index at which `cumulative[t] > threshold` (strictly), if any.
pub fn first_exceedance(cumulative: &[f64], threshold: f64) -> Option<usize> {
    cumulative.iter().position(|&c| c > threshold)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offline_helpers() {
        let c = cumulative_scores(&[0.5, 1.0, 0.25]);
        assert_eq!(c, vec![0.0, 0.5, 1.5, 1.75]);
        assert_eq!(first_exceedance(&c, 1.0), Some(2));
        assert_eq!(first_exceedance(&c, 1.5), Some(3));
        assert_eq!(first_exceedance(&c, 1.75), None);
        assert_eq!(cumulative_scores(&[]), vec![0.0]);
    }

    #[test]
    fn rejects_bad_shapes_without_changing_state() {
        let mut d = StacDetector::from_config(StacConfig::default(), 1.0).unwrap();
        assert!(d.observe(&[0.0; 33], 1).is_err());
        let v = d.observe(&[0.0; 32], 1).unwrap();
        assert_eq!((v.step, v.score), (0, None));
        assert!(StacDetector::from_config(StacConfig::default(), f64::NAN).is_err());
    }
}
