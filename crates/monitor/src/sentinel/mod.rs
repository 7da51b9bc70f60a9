//! Sentinel: STAC OR the VLM monitor, each at its own rate, and their joint calibration.
//!
//! # The combination (thesis ch. 2)
//! An episode is flagged when either detector flags it; its detection time is the earlier alarm.
//! [`Sentinel`] runs both in a control loop (STAC every inference step, the VLM on its schedule without
//! blocking); [`combine_alarms`] and [`alarm_series`] evaluate recorded alarms with the same
//! [`crate::evaluate`] metrics as STAC (an alarm series is 0 before the alarm and 1 from it, evaluated
//! at threshold 0.5).
//!
//! # Joint calibration (beyond the thesis: its limitation "combining detectors")
//! Calibrating STAC at `delta` and then OR-ing the VLM bounds the false-positive rate only by
//! `delta + P(VLM false alarm)`. [`JointCalibration`] instead calibrates the *combination* with one
//! conformal quantile. For each of the `M` successful calibration episodes let `s_i` be STAC's
//! maximum cumulative score (the final one, as distances are nonnegative) and
//! `c_i = +infinity` if the VLM flagged episode `i`, `c_i = s_i` otherwise. The combined detector flags a
//! test episode exactly when its `c > tau`, so with `tau` = the `r = ceil((M + 1)(1 - delta))`-th smallest
//! `c_i` the conformal argument gives
//!
//! `P(false positive) <= delta`
//!
//! for a test success exchangeable with the calibration successes. `tau` is then the `r`-th smallest
//! STAC score among the episodes the VLM did *not* flag: the VLM's false alarms on the calibration
//! rollouts are charged to the budget exactly, with no union-bound slack, and STAC gets what is left
//! (the split `delta_STAC + delta_VLM = delta` done by the data). When the VLM alone flags more than
//! `M - r` calibration successes no finite `tau` exists and calibration fails
//! ([`crate::MonitorError::VlmExceedsBudget`]).
//!
//! Assumptions: the calibration and test successes are exchangeable (same policy, same distribution
//! of initial states); the VLM's verdicts are a fixed, possibly random, function of the episode, the
//! same at calibration and at test time (same model version, prompts, schedule and temperature, and
//! the same rule for counting unparseable answers and errors); the schedule is the same. A VLM whose
//! behaviour drifts (a model update behind an API) breaks the guarantee, as does calibrating on
//! episodes the VLM was not run on. The test `joint_calibration_bounds_the_combined_fpr` checks the
//! bound over random splits, and that the naive OR exceeds `delta`.
//!
//! # Around a control loop, and over recordings
//! [`LiveSentinel`] and [`EpisodeMonitor`] ([`live`]) run Sentinel beside any environment's control
//! loop: the caller hands over each step's sampled chunks and a closure that renders the frame (called
//! only when a VLM runs), and the control period from its config. [`VlmSetup::replay`] runs the VLM
//! over recorded episodes as it would have run live.

pub mod live;

use serde::{Deserialize, Serialize};

pub use live::{
    AlarmNotice, EpisodeMonitor, EpisodeRecord, FinishedEpisode, LiveConfig, LiveSentinel,
    MonitorStep, StacRecord, VlmExamples, VlmFileConfig, VlmOverrides, VlmReplay, VlmSetup,
};

use crate::vlm::{Frame, VlmMonitor, VlmVerdict};
use crate::{
    Calibration, EpisodeScores, MonitorError, QuantileRule, Result, StacDetector, Verdict,
    calibration::{conformal_rank, threshold},
};

/// Which detector raised an alarm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Detector {
    /// The temporal-consistency detector.
    Stac,
    /// The VLM task-progress monitor.
    Vlm,
}

/// The first alarm of an episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Alarm {
    /// Who raised it.
    pub detector: Detector,
    /// The inference step at which it was raised (for the VLM, the step its verdict arrived at, which
    /// is at or after the step its query was issued at).
    pub inference_step: usize,
}

/// What [`Sentinel::observe`] concluded at one inference step.
#[derive(Debug, Clone, PartialEq)]
pub struct SentinelVerdict {
    /// STAC's verdict.
    pub stac: Verdict,
    /// VLM verdicts that arrived at this step (from earlier queries).
    pub vlm: Vec<VlmVerdict>,
    /// The episode's first alarm so far, latched.
    pub alarm: Option<Alarm>,
}

/// STAC and the VLM monitor in one control loop (module docs).
#[derive(Debug)]
pub struct Sentinel {
    stac: StacDetector,
    vlm: Option<VlmMonitor>,
    alarm: Option<Alarm>,
    step: usize,
}

impl Sentinel {
    /// Sentinel from a STAC detector and, optionally, a VLM monitor (without one it is STAC alone).
    pub fn new(stac: StacDetector, vlm: Option<VlmMonitor>) -> Self {
        Self {
            stac,
            vlm,
            alarm: None,
            step: 0,
        }
    }

    /// The STAC detector.
    pub fn stac(&self) -> &StacDetector {
        &self.stac
    }

    /// The VLM monitor, when there is one.
    pub fn vlm(&self) -> Option<&VlmMonitor> {
        self.vlm.as_ref()
    }

    /// Feeds one inference step: the batch of sampled chunks (`[batch, h, A]`) to STAC and the frame to
    /// the VLM monitor (which may issue a query and return earlier queries' verdicts; it never waits).
    ///
    /// # Errors
    /// STAC's shape errors ([`StacDetector::observe`]); the VLM's faults are in its verdicts, never
    /// errors here.
    pub fn observe(
        &mut self,
        samples: &[f32],
        batch: usize,
        frame: Option<Frame>,
    ) -> Result<SentinelVerdict> {
        let stac = self.stac.observe(samples, batch)?;
        let vlm = match (&mut self.vlm, frame) {
            (Some(monitor), Some(frame)) => monitor.observe(frame),
            (Some(monitor), None) => monitor.poll(),
            (None, _) => Vec::new(),
        };
        self.note(&stac, &vlm);
        self.step += 1;
        Ok(SentinelVerdict {
            stac,
            vlm,
            alarm: self.alarm,
        })
    }

    fn note(&mut self, stac: &Verdict, vlm: &[VlmVerdict]) {
        if self.alarm.is_some() {
            return;
        }
        if stac.alarm {
            self.alarm = Some(Alarm {
                detector: Detector::Stac,
                inference_step: self.step,
            });
        } else {
            self.note_vlm(vlm);
        }
    }

    /// Ends the episode: the VLM's end-of-episode query is issued and whatever has completed returned
    /// (a failure among them raises the alarm at the step after the last one).
    pub fn finish(&mut self) -> Vec<VlmVerdict> {
        let verdicts = self
            .vlm
            .as_mut()
            .map(VlmMonitor::finish)
            .unwrap_or_default();
        self.note_vlm(&verdicts);
        verdicts
    }

    /// Waits up to `timeout` for the VLM's outstanding queries (after [`Sentinel::finish`], to complete
    /// an episode's record; never in the control loop). A failure among them raises the alarm as in
    /// [`Sentinel::finish`].
    pub fn wait(&mut self, timeout: std::time::Duration) -> Vec<VlmVerdict> {
        let verdicts = self
            .vlm
            .as_mut()
            .map(|v| v.wait(timeout))
            .unwrap_or_default();
        self.note_vlm(&verdicts);
        verdicts
    }

    /// The episode's first alarm so far.
    pub fn alarm(&self) -> Option<Alarm> {
        self.alarm
    }

    fn note_vlm(&mut self, verdicts: &[VlmVerdict]) {
        if self.alarm.is_none() && verdicts.iter().any(|v| v.failure) {
            self.alarm = Some(Alarm {
                detector: Detector::Vlm,
                inference_step: self.step,
            });
        }
    }

    /// Starts a new episode for both detectors.
    pub fn reset(&mut self) {
        self.stac.reset();
        if let Some(vlm) = &mut self.vlm {
            vlm.reset();
        }
        self.alarm = None;
        self.step = 0;
    }
}

/// The earlier of two optional alarm steps.
pub fn combine_alarms(a: Option<usize>, b: Option<usize>) -> Option<usize> {
    match (a, b) {
        (Some(a), Some(b)) => Some(a.min(b)),
        (a, b) => a.or(b),
    }
}

/// An alarm as a score series over `steps` inference steps: 0 before `alarm`, 1 from it (evaluate at
/// threshold 0.5). An alarm past the last step is moved to the last step.
pub fn alarm_series(steps: usize, alarm: Option<usize>) -> Vec<f64> {
    let steps = steps.max(1);
    let at = alarm.map_or(usize::MAX, |a| a.min(steps - 1));
    (0..steps)
        .map(|t| if t >= at { 1.0 } else { 0.0 })
        .collect()
}

/// An alarm-based episode for [`crate::evaluate`] (threshold 0.5).
pub fn alarm_episode(
    failed: bool,
    alarm: Option<usize>,
    env_steps: Option<Vec<usize>>,
) -> EpisodeScores {
    let steps = env_steps
        .as_ref()
        .map_or(alarm.map_or(1, |a| a + 1), Vec::len);
    EpisodeScores {
        failed,
        cumulative: alarm_series(steps, alarm),
        env_steps,
        steps: None,
        last_progress: None,
    }
}

/// A conformal calibration of STAC OR VLM (module docs), saved as JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointCalibration {
    /// The STAC calibration on the same episodes at the same `delta`, as it would be alone (its
    /// threshold is the STAC-alone one; the joint one is [`JointCalibration::stac_threshold`]).
    pub stac: Calibration,
    /// The joint miscoverage level.
    pub delta: f64,
    /// Whether the VLM flagged each calibration episode (same order as `stac.scores`).
    pub vlm_flagged: Vec<bool>,
    /// Calibration successes the VLM flagged.
    pub vlm_false_alarms: usize,
    /// The rank `r = ceil((M + 1)(1 - delta))`.
    pub rank: usize,
    /// STAC's threshold in the combination: the `r`-th smallest score among unflagged episodes.
    pub stac_threshold: f64,
    /// A description of the VLM configuration the verdicts came from (model, prompts, schedule): the
    /// guarantee holds only for the same one.
    pub vlm: serde_json::Value,
}

impl JointCalibration {
    /// Calibrates the combination from STAC's per-episode maximum cumulative scores and the VLM's
    /// per-episode verdicts on the same successful calibration episodes.
    ///
    /// # Errors
    /// [`MonitorError::LengthMismatch`] when the lists differ in length, the errors of
    /// [`Calibration::from_scores`] (too few episodes, NaN scores, delta),
    /// [`MonitorError::VlmExceedsBudget`] when the VLM alone uses up `delta`, and
    /// [`MonitorError::InvalidConfig`] for a time-varying STAC calibration.
    pub fn new(
        stac: Calibration,
        vlm_flagged: Vec<bool>,
        delta: f64,
        vlm: serde_json::Value,
    ) -> Result<Self> {
        if stac.time_varying.is_some() {
            return Err(MonitorError::InvalidConfig {
                field: "threshold_rule",
                value: stac.threshold_rule.to_string(),
                reason: "a joint STAC + VLM calibration takes a constant STAC threshold".to_owned(),
            });
        }
        if vlm_flagged.len() != stac.scores.len() {
            return Err(MonitorError::LengthMismatch {
                what: "VLM verdicts vs STAC calibration scores",
                left: vlm_flagged.len(),
                right: stac.scores.len(),
            });
        }
        // Checks delta, the scores and M (a finite conformal threshold needs rank <= M).
        threshold(&stac.scores, delta, QuantileRule::Conformal)?;
        let m = stac.scores.len();
        let rank = conformal_rank(m, delta)?;
        let mut unflagged: Vec<f64> = stac
            .scores
            .iter()
            .zip(&vlm_flagged)
            .filter(|(_, f)| !**f)
            .map(|(s, _)| *s)
            .collect();
        unflagged.sort_by(f64::total_cmp);
        let false_alarms = m - unflagged.len();
        if rank > unflagged.len() {
            return Err(MonitorError::VlmExceedsBudget {
                false_alarms,
                episodes: m,
                allowed: m - rank,
                delta,
            });
        }
        Ok(Self {
            stac_threshold: unflagged[rank - 1],
            stac,
            delta,
            vlm_flagged,
            vlm_false_alarms: false_alarms,
            rank,
            vlm,
        })
    }

    /// The STAC detector of the combination (its config, the joint threshold).
    ///
    /// # Errors
    /// As [`StacDetector::from_config`].
    pub fn stac_detector(&self) -> Result<StacDetector> {
        StacDetector::from_config(self.stac.stac_config()?, self.stac_threshold)
    }

    /// Writes the calibration as pretty JSON, atomically.
    ///
    /// # Errors
    /// [`MonitorError::Io`] naming the file.
    pub fn save(&self, path: &std::path::Path) -> Result<()> {
        let mut bytes = serde_json::to_vec_pretty(self).expect("JointCalibration serialises");
        bytes.push(b'\n');
        vigil_core::fs::write_atomic(path, &bytes).map_err(|source| MonitorError::Io {
            path: path.to_owned(),
            source,
        })
    }

    /// Reads a joint calibration and checks that its threshold follows from its scores and verdicts.
    ///
    /// # Errors
    /// [`MonitorError::Io`], [`MonitorError::Json`], or [`MonitorError::InvalidCalibrationFile`] naming
    /// the field that is inconsistent.
    pub fn load(path: &std::path::Path) -> Result<Self> {
        let cal: Self = crate::calibration::read_json(path)?;
        let again = Self::new(
            cal.stac.clone(),
            cal.vlm_flagged.clone(),
            cal.delta,
            cal.vlm.clone(),
        )
        .map_err(|e| MonitorError::InvalidCalibrationFile {
            path: path.to_owned(),
            field: "vlm_flagged",
            reason: e.to_string(),
        })?;
        if again.stac_threshold.to_bits() != cal.stac_threshold.to_bits() {
            return Err(MonitorError::InvalidCalibrationFile {
                path: path.to_owned(),
                field: "stac_threshold",
                reason: format!(
                    "{} does not follow from the scores and verdicts (expected {})",
                    cal.stac_threshold, again.stac_threshold
                ),
            });
        }
        Ok(cal)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alarm_series_and_combination() {
        assert_eq!(alarm_series(4, Some(2)), vec![0.0, 0.0, 1.0, 1.0]);
        assert_eq!(alarm_series(3, None), vec![0.0; 3]);
        assert_eq!(alarm_series(3, Some(9)), vec![0.0, 0.0, 1.0]);
        assert_eq!(combine_alarms(Some(5), Some(3)), Some(3));
        assert_eq!(combine_alarms(None, Some(3)), Some(3));
        assert_eq!(combine_alarms(None, None), None);
        let m = crate::evaluate(
            &[
                alarm_episode(true, Some(3), Some(vec![0, 8, 16, 24, 32])),
                alarm_episode(true, None, Some(vec![0, 8])),
                alarm_episode(false, Some(0), Some(vec![0, 8])),
                alarm_episode(false, None, Some(vec![0, 8, 16])),
            ],
            0.5,
        )
        .unwrap();
        assert_eq!((m.tp, m.fn_, m.fp, m.tn), (1, 1, 1, 1));
        assert_eq!(m.detection_time_mean, Some(3.0));
        assert_eq!(m.detection_time_env_mean, Some(24.0));
    }

    fn stac_calibration(scores: Vec<f64>) -> Calibration {
        Calibration::stac(
            &crate::StacConfig::default(),
            scores,
            0.1,
            QuantileRule::Conformal,
        )
        .unwrap()
    }

    #[test]
    fn joint_threshold_charges_the_vlm_false_alarms_to_stac() {
        // M = 19, delta = 0.1: r = ceil(20 * 0.9) = 18, so 1 false alarm is allowed in all.
        let scores: Vec<f64> = (1..=19).map(f64::from).collect();
        let alone = stac_calibration(scores.clone());
        assert_eq!(alone.threshold, 18.0);
        let none =
            JointCalibration::new(alone.clone(), vec![false; 19], 0.1, serde_json::json!({}))
                .unwrap();
        assert_eq!(none.stac_threshold, 18.0);
        // The VLM flags the episode with STAC score 3: STAC's threshold moves up to the 18th smallest of
        // the other 18 scores, i.e. 19.
        let mut flagged = vec![false; 19];
        flagged[2] = true;
        let one = JointCalibration::new(alone.clone(), flagged.clone(), 0.1, serde_json::json!({}))
            .unwrap();
        assert_eq!((one.stac_threshold, one.vlm_false_alarms), (19.0, 1));
        flagged[5] = true;
        let err = JointCalibration::new(alone, flagged, 0.1, serde_json::json!({})).unwrap_err();
        assert!(
            matches!(
                err,
                MonitorError::VlmExceedsBudget {
                    false_alarms: 2,
                    episodes: 19,
                    allowed: 1,
                    ..
                }
            ),
            "{err}"
        );
    }

    #[test]
    fn joint_calibration_files_round_trip_and_tampering_is_caught() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("joint.json");
        let scores: Vec<f64> = (1..=19).map(f64::from).collect();
        let mut flagged = vec![false; 19];
        flagged[0] = true;
        let cal = JointCalibration::new(
            stac_calibration(scores),
            flagged,
            0.1,
            serde_json::json!({"model": "m"}),
        )
        .unwrap();
        cal.save(&path).unwrap();
        assert_eq!(JointCalibration::load(&path).unwrap(), cal);
        let text = std::fs::read_to_string(&path).unwrap();
        let tampered = text.replace("\"stac_threshold\": 19.0", "\"stac_threshold\": 12.0");
        assert_ne!(text, tampered);
        std::fs::write(&path, tampered).unwrap();
        let err = JointCalibration::load(&path).unwrap_err().to_string();
        assert!(
            err.contains("stac_threshold") && err.contains("joint.json"),
            "{err}"
        );
    }
}
