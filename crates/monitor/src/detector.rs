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
