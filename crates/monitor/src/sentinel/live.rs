//! Sentinel around a control loop and over recorded episodes, independent of the environment: the
//! caller supplies the frames (a closure), the control period comes from the caller's config.
//!
//! - [`VlmSetup`]: a configured VLM (backend, monitor settings, example images, frame size) that
//!   starts [`VlmMonitor`]s and names its rows.
//! - [`VlmSetup::replay`]: the VLM monitor over recorded episodes as it would have run live, for
//!   `vigil monitor eval|calibrate --vlm`; [`VlmSetup::calibrate_joint`] turns the replay of the
//!   calibration successes into a [`JointCalibration`].
//! - [`LiveSentinel`] (STAC calibration, optional VLM, stop-on-alarm, control period) starts one
//!   [`EpisodeMonitor`] per episode: [`EpisodeMonitor::observe`] each inference step,
//!   [`EpisodeMonitor::finish`] at the end for the episode's [`EpisodeRecord`].

use std::sync::Arc;
use std::time::Duration;

use serde::{Deserialize, Serialize};
use vigil_core::BoxError;
use vigil_models::{VisionLanguageModel, VlmBackend, VlmConfig, VlmImage};

use super::{Alarm, JointCalibration, Sentinel, SentinelVerdict};
use crate::vlm::{
    Frame, PromptTemplate, VlmMonitor, VlmMonitorConfig, VlmSchedule, VlmVerdict, first_failure,
};
use crate::{Calibration, MonitorError, Result, RolloutEpisode, StacDetector};

/// The example images of the ensemble variants: a success video and goal images.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct VlmExamples {
    /// The frames of one successful episode.
    pub success_video: Vec<VlmImage>,
    /// The last frame of a few successful episodes.
    pub goal_images: Vec<VlmImage>,
}

impl VlmExamples {
    /// The first successful episode's frames (the success video) and the last frame of the first three
    /// successes (the goal images); `frames` renders an episode.
    ///
    /// # Errors
    /// [`MonitorError::Empty`] without a successful episode; [`MonitorError::EpisodeFrames`] when
    /// `frames` fails.
    pub fn from_episodes<F, E>(episodes: &[RolloutEpisode], mut frames: F) -> Result<Self>
    where
        F: FnMut(&RolloutEpisode) -> std::result::Result<Vec<Frame>, E>,
        E: Into<BoxError>,
    {
        let successes: Vec<&RolloutEpisode> =
            episodes.iter().filter(|e| e.success).take(3).collect();
        let mut render = |ep: &RolloutEpisode| {
            frames(ep).map_err(|e| MonitorError::EpisodeFrames {
                split: "examples".to_owned(),
                episode: ep.index,
                source: e.into(),
            })
        };
        let first = successes.first().ok_or(MonitorError::Empty {
            what: "successful episodes of the VLM's examples",
        })?;
        let success_video = render(first)?.into_iter().map(|f| f.image).collect();
        let mut goal_images = Vec::new();
        for ep in &successes {
            goal_images.extend(render(ep)?.pop().map(|f| f.image));
        }
        Ok(Self {
            success_video,
            goal_images,
        })
    }
}

/// A VLM configuration file (TOML or JSON): a `[backend]` table ([`VlmConfig`]) and a `[monitor]`
/// table ([`VlmMonitorConfig`]), each optional.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VlmFileConfig {
    /// The backend (default [`VlmConfig::default`]).
    #[serde(default)]
    pub backend: Option<VlmConfig>,
    /// The monitor (default [`VlmMonitorConfig::default`]).
    #[serde(default)]
    pub monitor: Option<VlmMonitorConfig>,
}

/// Settings that override a [`VlmFileConfig`] (the CLI's `--vlm-*` flags); `None` keeps the file's.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct VlmOverrides {
    /// The backend API; a different one than the file's starts from that backend's defaults.
    pub backend: Option<VlmBackend>,
    /// The base URL.
    pub base_url: Option<String>,
    /// The model name.
    pub model: Option<String>,
    /// The request budget.
    pub max_requests: Option<u64>,
    /// The per-request timeout, seconds.
    pub timeout_secs: Option<f64>,
    /// The prompt ensemble.
    pub templates: Option<Vec<PromptTemplate>>,
    /// Query every this many inference steps. Any of the schedule fields replaces the file's
    /// schedule: fractions default to none with this or `every_secs`, `[0.5]` without; the end query
    /// defaults to on.
    pub every_inference_steps: Option<usize>,
    /// Query every this many seconds of robot time (independent of the time limit).
    pub every_secs: Option<f64>,
    /// Query at these fractions of the time limit.
    pub at_fractions: Option<Vec<f64>>,
    /// Query at the end of the episode.
    pub end_query: Option<bool>,
    /// Keep every this many inference steps' frames.
    pub frame_stride: Option<usize>,
    /// Count unparseable answers as failures (true sets it; false keeps the file's).
    pub unparseable_as_failure: bool,
}

impl VlmOverrides {
    /// The backend and monitor settings of `file` with these overrides; the monitor's `max_tokens` and
    /// `temperature` are the backend's. The result is not validated ([`VlmMonitorConfig::validate`]).
    pub fn apply(&self, file: VlmFileConfig) -> (VlmConfig, VlmMonitorConfig) {
        let mut backend = file.backend.unwrap_or_default();
        if let Some(kind) = self.backend
            && kind != backend.backend
        {
            backend = VlmConfig {
                api_key: None,
                ..VlmConfig::new(kind)
            };
        }
        if let Some(url) = &self.base_url {
            backend.base_url = Some(url.clone());
        }
        if let Some(model) = &self.model {
            backend.model.clone_from(model);
        }
        if let Some(n) = self.max_requests {
            backend.max_requests = Some(n);
        }
        if let Some(t) = self.timeout_secs {
            backend.timeout_secs = t;
        }
        let mut monitor = file.monitor.unwrap_or_default();
        if let Some(templates) = &self.templates {
            monitor.templates.clone_from(templates);
        }
        let every = self.every_inference_steps;
        let periodic = every.is_some() || self.every_secs.is_some();
        if periodic || self.at_fractions.is_some() || self.end_query.is_some() {
            let default_at = if periodic { vec![] } else { vec![0.5] };
            monitor.schedule = VlmSchedule {
                every_inference_steps: every,
                every_secs: self.every_secs,
                at_fractions: self.at_fractions.clone().unwrap_or(default_at),
                at_end: self.end_query.unwrap_or(true),
            };
        }
        if let Some(nu) = self.frame_stride {
            monitor.frame_stride = nu;
        }
        monitor.unparseable_as_failure |= self.unparseable_as_failure;
        monitor.max_tokens = backend.max_tokens;
        monitor.temperature = backend.temperature;
        (backend, monitor)
    }
}

/// A configured VLM: the backend, the monitor settings, the examples and the frame size.
#[derive(Clone)]
pub struct VlmSetup {
    /// The backend.
    pub model: Arc<dyn VisionLanguageModel>,
    /// The backend's settings (what [`VlmSetup::describe`] records; no key).
    pub backend: VlmConfig,
    /// The monitor's settings.
    pub monitor: VlmMonitorConfig,
    /// The ensemble variants' examples.
    pub examples: VlmExamples,
    /// The side of the frames sent to the VLM, pixels.
    pub frame_px: u32,
}

impl std::fmt::Debug for VlmSetup {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VlmSetup")
            .field("model", &self.model.name())
            .field("backend", &self.backend)
            .field("monitor", &self.monitor)
            .field("frame_px", &self.frame_px)
            .finish_non_exhaustive()
    }
}

/// The VLM monitor over a split of recorded episodes.
#[derive(Debug, Clone, PartialEq)]
pub struct VlmReplay {
    /// Per episode, the inference step of the first failure verdict's query.
    pub alarms: Vec<Option<usize>>,
    /// Every verdict, per episode in query order.
    pub verdicts: Vec<VlmVerdict>,
    /// Faulty answers (unparseable or errors) among them.
    pub faults: usize,
    /// Queries skipped for the in-flight limit.
    pub skipped_queries: usize,
}

impl VlmSetup {
    /// What the verdicts depend on (stored with a joint calibration and a live record; no key).
    pub fn describe(&self) -> serde_json::Value {
        serde_json::json!({
            "model": self.model.name(),
            "backend": self.backend,
            "monitor": self.monitor,
            "frame_px": self.frame_px,
        })
    }

    /// A short row name, e.g. `vlm:openai:gpt-4o:video-qa`.
    pub fn row_name(&self) -> String {
        let templates: Vec<&str> = self.monitor.templates.iter().map(|t| t.name()).collect();
        format!("vlm:{}:{}", self.model.name(), templates.join("+"))
    }

    /// How long to wait for one query's answers: every attempt's timeout and backoff, plus 5 s.
    pub fn patience(&self) -> Duration {
        Duration::from_secs_f64(
            self.backend.timeout_secs * f64::from(self.backend.max_retries + 1)
                + self.backend.max_backoff_secs * f64::from(self.backend.max_retries)
                + 5.0,
        )
    }

    /// A fresh monitor with this configuration.
    ///
    /// # Errors
    /// As [`VlmMonitor::with_examples`].
    pub fn new_monitor(&self) -> Result<VlmMonitor> {
        VlmMonitor::with_examples(
            Arc::clone(&self.model),
            self.monitor.clone(),
            self.examples.success_video.clone(),
            self.examples.goal_images.clone(),
        )
    }

    /// Runs the monitor over recorded episodes as it would have run live (each episode's frames in
    /// order, then the end of the episode), waiting for each episode's answers; `frames` renders an
    /// episode, `progress` is called after each one.
    ///
    /// # Errors
    /// [`MonitorError::EpisodeFrames`] when `frames` fails; [`MonitorError::VlmTimeout`] when the VLM
    /// leaves a query unanswered past [`VlmSetup::patience`].
    pub fn replay<F, E>(
        &self,
        split: &str,
        episodes: &[&RolloutEpisode],
        mut frames: F,
        mut progress: impl FnMut(),
    ) -> Result<VlmReplay>
    where
        F: FnMut(&RolloutEpisode) -> std::result::Result<Vec<Frame>, E>,
        E: Into<BoxError>,
    {
        let mut monitor = self.new_monitor()?;
        let patience = self.patience();
        let mut alarms = Vec::with_capacity(episodes.len());
        let mut records = Vec::new();
        for ep in episodes {
            monitor.start_episode(ep.index as u64);
            let mut verdicts = Vec::new();
            let episode_frames = frames(ep).map_err(|e| MonitorError::EpisodeFrames {
                split: split.to_owned(),
                episode: ep.index,
                source: e.into(),
            })?;
            for frame in episode_frames {
                verdicts.extend(monitor.observe(frame));
            }
            verdicts.extend(monitor.finish());
            verdicts.extend(monitor.wait(patience));
            if monitor.in_flight() > 0 {
                return Err(MonitorError::VlmTimeout {
                    split: split.to_owned(),
                    episode: ep.index,
                    patience_secs: patience.as_secs_f64(),
                });
            }
            verdicts.sort_by_key(|v| v.query);
            alarms.push(first_failure(&verdicts).map(|v| v.inference_step));
            records.extend(verdicts);
            progress();
        }
        Ok(VlmReplay {
            alarms,
            faults: records.iter().map(VlmVerdict::faults).sum(),
            verdicts: records,
            skipped_queries: monitor.skipped_queries(),
        })
    }

    /// The joint calibration of STAC (`calibration`) OR this VLM, from the VLM's replay over the same
    /// calibration successes.
    ///
    /// # Errors
    /// As [`JointCalibration::new`].
    pub fn calibrate_joint(
        &self,
        calibration: &Calibration,
        replay: &VlmReplay,
        delta: f64,
    ) -> Result<JointCalibration> {
        let flagged = replay.alarms.iter().map(Option::is_some).collect();
        JointCalibration::new(calibration.clone(), flagged, delta, self.describe())
    }
}

/// How a [`LiveSentinel`] runs beside the control loop.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LiveConfig {
    /// End the episode at the first alarm ([`MonitorStep::keep_going`] false).
    pub stop_on_alarm: bool,
    /// The environment's control period, seconds: a frame at environment step `t` is `t * period`
    /// seconds into the episode (what the VLM's prompt states).
    pub control_period_secs: f64,
}

/// Sentinel live in a control loop: a STAC calibration and threshold, optionally a VLM.
#[derive(Debug, Clone)]
pub struct LiveSentinel {
    calibration: Calibration,
    threshold: f64,
    vlm: Option<VlmSetup>,
    config: LiveConfig,
}

impl LiveSentinel {
    /// STAC with `calibration`'s threshold, OR `vlm` when given.
    ///
    /// # Errors
    /// [`MonitorError::InvalidConfig`] when the control period is not positive and finite.
    pub fn new(
        calibration: Calibration,
        vlm: Option<VlmSetup>,
        config: LiveConfig,
    ) -> Result<Self> {
        let threshold = calibration.threshold;
        Self::with_threshold(calibration, threshold, vlm, config)
    }

    /// STAC OR `vlm` as jointly calibrated: STAC at the joint threshold.
    ///
    /// # Errors
    /// As [`LiveSentinel::new`].
    pub fn joint(joint: JointCalibration, vlm: VlmSetup, config: LiveConfig) -> Result<Self> {
        Self::with_threshold(joint.stac, joint.stac_threshold, Some(vlm), config)
    }

    fn with_threshold(
        calibration: Calibration,
        threshold: f64,
        vlm: Option<VlmSetup>,
        config: LiveConfig,
    ) -> Result<Self> {
        let period = config.control_period_secs;
        if !(period.is_finite() && period > 0.0) {
            return Err(MonitorError::InvalidConfig {
                field: "control_period_secs",
                value: period.to_string(),
                reason: "must be positive and finite".to_owned(),
            });
        }
        Ok(Self {
            calibration,
            threshold,
            vlm,
            config,
        })
    }

    /// The STAC calibration.
    pub fn calibration(&self) -> &Calibration {
        &self.calibration
    }

    /// STAC's threshold (the joint one for a joint calibration).
    pub fn threshold(&self) -> f64 {
        self.threshold
    }

    /// The VLM, when there is one.
    pub fn vlm(&self) -> Option<&VlmSetup> {
        self.vlm.as_ref()
    }

    /// A fresh monitor for the episode reset with `seed`.
    ///
    /// # Errors
    /// The calibration's STAC config errors ([`StacDetector::from_config`]); the VLM monitor's.
    pub fn episode(&self, seed: u64) -> Result<EpisodeMonitor> {
        // A joint calibration's threshold differs from the STAC calibration's (always constant).
        let stac = if self.threshold.to_bits() == self.calibration.threshold.to_bits() {
            StacDetector::new(&self.calibration)?
        } else {
            StacDetector::from_config(self.calibration.stac_config()?, self.threshold)?
        };
        let vlm = self.vlm.as_ref().map(VlmSetup::new_monitor).transpose()?;
        Ok(EpisodeMonitor {
            sentinel: Sentinel::new(stac, vlm),
            patience: self.vlm.as_ref().map_or(Duration::ZERO, VlmSetup::patience),
            config: self.config,
            seed,
            scores: Vec::new(),
            verdicts: Vec::new(),
            error: None,
            noticed: false,
            last_env_step: 0,
        })
    }

    /// What the records depend on.
    pub fn describe(&self) -> serde_json::Value {
        serde_json::json!({
            "stac": {"score": self.calibration.score_name, "threshold": self.threshold},
            "vlm": self.vlm.as_ref().map(VlmSetup::describe),
            "stop_on_alarm": self.config.stop_on_alarm,
        })
    }
}

/// An episode's first alarm and the environment step at which the monitor raised it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AlarmNotice {
    /// The alarm.
    pub alarm: Alarm,
    /// The environment step of the inference step it was raised at (the last one for an alarm raised
    /// by a verdict after the episode).
    pub env_step: usize,
}

/// What [`EpisodeMonitor::observe`] concluded at one inference step.
#[derive(Debug, Clone, PartialEq)]
pub struct MonitorStep {
    /// Sentinel's verdict; `None` when the step failed ([`EpisodeMonitor::finish`] returns the error).
    pub verdict: Option<SentinelVerdict>,
    /// The episode's first alarm, at the step that raised it.
    pub new_alarm: Option<AlarmNotice>,
    /// Whether the episode goes on: false after an error, or after an alarm with
    /// [`LiveConfig::stop_on_alarm`].
    pub keep_going: bool,
}

/// STAC's part of an episode's record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StacRecord {
    /// The final cumulative score.
    pub cumulative: f64,
    /// The score of each inference step (`None` at the first).
    pub scores: Vec<Option<f64>>,
}

/// One monitored episode, as `meta/sentinel.jsonl` records it (fields in alphabetical order, the JSON
/// object's).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    /// The first alarm.
    pub alarm: Option<Alarm>,
    /// The episode's index.
    pub episode_index: usize,
    /// Its reset seed.
    pub seed: u64,
    /// STAC's scores.
    pub stac: StacRecord,
    /// Whether the policy succeeded.
    pub success: bool,
    /// Every VLM verdict, in query order (serialised with sorted keys).
    #[serde(serialize_with = "crate::eval::sorted")]
    pub vlm: Vec<VlmVerdict>,
    /// Queries still unanswered when the record was made.
    pub vlm_outstanding: usize,
}

/// A finished episode: its record and an alarm raised by the verdicts that arrived after it.
#[derive(Debug, Clone, PartialEq)]
pub struct FinishedEpisode {
    /// The record.
    pub record: EpisodeRecord,
    /// The episode's first alarm when the end of the episode raised it.
    pub late_alarm: Option<AlarmNotice>,
}

/// Sentinel over one live episode, fed by the control loop (push model).
#[derive(Debug)]
pub struct EpisodeMonitor {
    sentinel: Sentinel,
    patience: Duration,
    config: LiveConfig,
    seed: u64,
    scores: Vec<Option<f64>>,
    verdicts: Vec<VlmVerdict>,
    error: Option<MonitorError>,
    noticed: bool,
    last_env_step: usize,
}

impl EpisodeMonitor {
    /// One inference step at environment step `env_step`: STAC scores the batch of sampled chunks
    /// (`[batch, h, A]`), the VLM (when there is one) gets the frame that `frame` renders. An error ends
    /// the episode (`keep_going` false) and is returned by [`EpisodeMonitor::finish`].
    pub fn observe<F, E>(
        &mut self,
        env_step: usize,
        samples: &[f32],
        batch: usize,
        frame: F,
    ) -> MonitorStep
    where
        F: FnOnce() -> std::result::Result<VlmImage, E>,
        E: Into<BoxError>,
    {
        let failed = MonitorStep {
            verdict: None,
            new_alarm: None,
            keep_going: false,
        };
        if self.error.is_some() {
            return failed;
        }
        self.last_env_step = env_step;
        let inference_step = self.scores.len();
        let frame = match self.sentinel.vlm().map(|_| frame()) {
            None => None,
            Some(Ok(image)) => Some(Frame {
                inference_step,
                env_step,
                elapsed_secs: env_step as f64 * self.config.control_period_secs,
                image,
            }),
            Some(Err(e)) => {
                self.error = Some(MonitorError::Frame {
                    inference_step,
                    source: e.into(),
                });
                return failed;
            }
        };
        match self.sentinel.observe(samples, batch, frame) {
            Ok(verdict) => {
                self.scores.push(verdict.stac.score);
                self.verdicts.extend(verdict.vlm.iter().cloned());
                MonitorStep {
                    keep_going: !(self.config.stop_on_alarm && verdict.alarm.is_some()),
                    new_alarm: self.notice(env_step),
                    verdict: Some(verdict),
                }
            }
            Err(e) => {
                self.error = Some(e);
                failed
            }
        }
    }

    fn notice(&mut self, env_step: usize) -> Option<AlarmNotice> {
        let alarm = self.sentinel.alarm().filter(|_| !self.noticed)?;
        self.noticed = true;
        Some(AlarmNotice { alarm, env_step })
    }

    /// The reset seed.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Sentinel.
    pub fn sentinel(&self) -> &Sentinel {
        &self.sentinel
    }

    /// Ends the episode: the VLM's last query and its outstanding answers (waiting up to
    /// [`VlmSetup::patience`]), then the record.
    ///
    /// # Errors
    /// The first error of [`EpisodeMonitor::observe`].
    pub fn finish(mut self, episode_index: usize, success: bool) -> Result<FinishedEpisode> {
        if let Some(e) = self.error.take() {
            return Err(e);
        }
        self.verdicts.extend(self.sentinel.finish());
        self.verdicts.extend(self.sentinel.wait(self.patience));
        // A verdict that arrives after the episode: noticed at its last inference step.
        let late_alarm = self.notice(self.last_env_step);
        self.verdicts.sort_by_key(|v| v.query);
        Ok(FinishedEpisode {
            record: EpisodeRecord {
                alarm: self.sentinel.alarm(),
                episode_index,
                seed: self.seed,
                stac: StacRecord {
                    cumulative: self.sentinel.stac().cumulative(),
                    scores: self.scores,
                },
                success,
                vlm: self.verdicts,
                vlm_outstanding: self.sentinel.vlm().map_or(0, VlmMonitor::in_flight),
            },
            late_alarm,
        })
    }
}

#[cfg(test)]
mod tests {
    use vigil_models::{FinishReason, VlmBackend, VlmResponse};

    use super::*;
    use crate::{Detector, QuantileRule, StacConfig};

    /// A VLM that always gives the same assessment.
    struct Says(&'static str);

    impl VisionLanguageModel for Says {
        fn name(&self) -> String {
            "says".to_owned()
        }
        fn ask(&self, _: &vigil_models::VlmRequest) -> vigil_models::Result<VlmResponse> {
            Ok(VlmResponse {
                text: format!("Analysis: -.\nOverall assessment: {}", self.0),
                finish_reason: FinishReason::Stop,
                output_tokens: None,
                attempts: 1,
                latency_secs: 0.0,
            })
        }
    }

    fn setup(answer: &'static str, every: Option<usize>) -> VlmSetup {
        let mut monitor = VlmMonitorConfig::default();
        monitor.schedule.every_inference_steps = every;
        VlmSetup {
            model: Arc::new(Says(answer)),
            backend: VlmConfig::new(VlmBackend::OpenAi),
            monitor,
            examples: VlmExamples::default(),
            frame_px: 64,
        }
    }

    /// STAC at threshold 0.38 on `[4, 16, 2]` batches.
    fn calibration() -> Calibration {
        let scores: Vec<f64> = (0..40).map(|i| 0.01 * f64::from(i)).collect();
        Calibration::stac(
            &StacConfig::default(),
            scores,
            0.05,
            QuantileRule::Conformal,
        )
        .unwrap()
    }

    /// Step `t`'s batch: 4 straight lines that continue the previous step's (STAC distance 0), moved
    /// far away from step `jump_at` on (one inconsistent step).
    fn batch(t: usize, jump_at: usize) -> Vec<f32> {
        let offset = if t >= jump_at { 500.0 } else { 0.0 };
        (0..4)
            .flat_map(|b| {
                (0..16).flat_map(move |i| {
                    let x = (8 * t + i) as f32 * 3.0 + b as f32 + offset;
                    [x, 100.0 + b as f32]
                })
            })
            .collect()
    }

    fn config(stop_on_alarm: bool) -> LiveConfig {
        LiveConfig {
            stop_on_alarm,
            control_period_secs: 0.1,
        }
    }

    #[test]
    fn stac_alone_renders_no_frame_and_notices_its_alarm_once() {
        let live = LiveSentinel::new(calibration(), None, config(false)).unwrap();
        let mut m = live.episode(7).unwrap();
        let mut rendered = 0;
        let mut steps = Vec::new();
        for t in 0..5 {
            steps.push(m.observe(8 * t, &batch(t, 3), 4, || {
                rendered += 1;
                Ok::<_, std::io::Error>(VlmImage::png(vec![]))
            }));
        }
        assert_eq!(rendered, 0, "no VLM, no frame");
        assert!(steps.iter().all(|s| s.keep_going));
        let noticed: Vec<Option<AlarmNotice>> = steps.iter().map(|s| s.new_alarm).collect();
        let alarm = Alarm {
            detector: Detector::Stac,
            inference_step: 3,
        };
        assert_eq!(
            noticed,
            [
                None,
                None,
                None,
                Some(AlarmNotice {
                    alarm,
                    env_step: 24
                }),
                None
            ]
        );
        let done = m.finish(2, false).unwrap();
        assert_eq!(done.late_alarm, None);
        let r = &done.record;
        assert_eq!((r.episode_index, r.seed, r.success), (2, 7, false));
        assert_eq!(r.alarm, Some(alarm));
        assert_eq!(r.stac.scores[0], None);
        assert!(r.stac.scores[1].unwrap() < 1e-9 && r.stac.scores[2].unwrap() < 1e-9);
        let sum: f64 = r.stac.scores.iter().flatten().sum();
        assert!(r.stac.scores[3].unwrap() > 0.38 && r.stac.scores[4].unwrap() < 1e-9);
        assert!((sum - r.stac.cumulative).abs() < 1e-12);
        assert!(r.vlm.is_empty() && r.vlm_outstanding == 0);
        let json = serde_json::to_value(r).unwrap();
        assert_eq!(json["alarm"]["detector"], "stac");
        assert_eq!(live.describe()["stac"]["score"], "stac-mmd");
    }

    #[test]
    fn stop_on_alarm_ends_the_episode_at_the_alarm() {
        let live = LiveSentinel::new(calibration(), None, config(true)).unwrap();
        let mut m = live.episode(0).unwrap();
        let keep: Vec<bool> = (0..4)
            .map(|t| {
                m.observe(8 * t, &batch(t, 2), 4, || {
                    Ok::<_, std::io::Error>(VlmImage::png(vec![]))
                })
                .keep_going
            })
            .collect();
        assert_eq!(keep, [true, true, false, false]);
    }

    #[test]
    fn the_vlm_gets_timed_frames_and_its_failure_raises_the_alarm() {
        let live = LiveSentinel::new(
            calibration(),
            Some(setup("failure", Some(2))),
            config(false),
        )
        .unwrap();
        let mut m = live.episode(0).unwrap();
        let mut rendered = 0;
        let mut noticed = Vec::new();
        for t in 0..4 {
            let step = m.observe(8 * t, &batch(t, 99), 4, || {
                rendered += 1;
                Ok::<_, std::io::Error>(VlmImage::png(vec![0x89]))
            });
            assert!(step.verdict.is_some_and(|v| !v.stac.alarm));
            noticed.extend(step.new_alarm);
        }
        assert_eq!(rendered, 4);
        let done = m.finish(0, false).unwrap();
        noticed.extend(done.late_alarm);
        assert_eq!(noticed.len(), 1, "one notice, during or after the episode");
        assert_eq!(noticed[0].alarm.detector, Detector::Vlm);
        let vlm = &done.record.vlm;
        assert!(vlm.len() >= 2 && vlm.iter().all(|v| v.failure));
        for v in vlm {
            assert_eq!(v.elapsed_secs, v.env_step as f64 * 0.1, "{v:?}");
        }
        assert_eq!(done.record.vlm_outstanding, 0);
    }

    #[test]
    fn a_frame_error_ends_the_episode_and_is_returned_at_the_end() {
        let live =
            LiveSentinel::new(calibration(), Some(setup("ok", None)), config(false)).unwrap();
        let mut m = live.episode(0).unwrap();
        let step = m.observe(0, &batch(0, 9), 4, || {
            Err(std::io::Error::other("no display"))
        });
        assert!(!step.keep_going && step.verdict.is_none());
        let err = m.finish(0, true).unwrap_err();
        assert!(
            matches!(
                err,
                MonitorError::Frame {
                    inference_step: 0,
                    ..
                }
            ),
            "{err}"
        );
        let bad = LiveConfig {
            control_period_secs: 0.0,
            ..config(false)
        };
        assert!(LiveSentinel::new(calibration(), None, bad).is_err());
    }

    fn episode(index: usize, success: bool, steps: usize) -> RolloutEpisode {
        crate::rollouts::synthetic_episode(index, success, steps)
    }

    #[allow(clippy::unnecessary_wraps)] // the shape of a frame source
    fn frames(ep: &RolloutEpisode) -> std::result::Result<Vec<Frame>, std::io::Error> {
        Ok((0..ep.steps())
            .map(|t| Frame {
                inference_step: t,
                env_step: ep.env_steps[t],
                elapsed_secs: ep.env_steps[t] as f64 * 0.1,
                image: VlmImage::png(vec![t as u8]),
            })
            .collect())
    }

    #[test]
    fn replays_flag_at_the_end_query_and_feed_the_joint_calibration() {
        let episodes = [episode(0, true, 3), episode(1, false, 5)];
        let refs: Vec<&RolloutEpisode> = episodes.iter().collect();
        let mut done = 0;
        let says_failure = setup("failure", None);
        let replay = says_failure
            .replay("s", &refs, frames, || done += 1)
            .unwrap();
        assert_eq!(done, 2);
        // Short episodes never reach half the 30 s limit: one query at the end, on the last frame.
        assert_eq!(replay.alarms, [Some(2), Some(4)]);
        assert_eq!((replay.verdicts.len(), replay.faults), (2, 0));
        let replay = setup("ok", None).replay("s", &refs, frames, || {}).unwrap();
        assert_eq!(replay.alarms, [None, None]);
        let cal = calibration();
        let flagged = VlmReplay {
            alarms: (0..40).map(|i| (i == 0).then_some(3)).collect(),
            ..replay
        };
        let joint = says_failure.calibrate_joint(&cal, &flagged, 0.1).unwrap();
        assert_eq!(joint.vlm_false_alarms, 1);
        assert_eq!(joint.vlm, says_failure.describe());
        let err = says_failure
            .replay("s", &refs, |_| Err(std::io::Error::other("gone")), || {})
            .unwrap_err();
        assert!(
            matches!(&err, MonitorError::EpisodeFrames { episode: 0, .. }),
            "{err}"
        );
    }

    #[test]
    fn a_config_file_sets_backend_and_monitor_and_overrides_replace_parts_of_it() {
        let file: VlmFileConfig = serde_json::from_value(serde_json::json!({
            "backend": {"backend": "anthropic", "model": "claude-x", "max_requests": 7},
            "monitor": {"templates": ["video-qa", "image-qa", "video-qa"], "frame_stride": 2,
                "schedule": {"every_inference_steps": 5, "at_fractions": [], "at_end": false}},
        }))
        .unwrap();
        let (backend, monitor) = VlmOverrides::default().apply(file.clone());
        assert_eq!(backend.backend, VlmBackend::Anthropic);
        assert_eq!(
            (backend.model.as_str(), backend.max_requests),
            ("claude-x", Some(7))
        );
        assert_eq!((monitor.templates.len(), monitor.frame_stride), (3, 2));
        assert_eq!(monitor.schedule.every_inference_steps, Some(5));
        assert!(!monitor.schedule.at_end);
        assert_eq!(monitor.max_tokens, backend.max_tokens);
        let overrides = VlmOverrides {
            model: Some("claude-y".into()),
            every_inference_steps: Some(3),
            ..VlmOverrides::default()
        };
        let (backend, monitor) = overrides.apply(file.clone());
        assert_eq!(
            (backend.model.as_str(), backend.max_requests),
            ("claude-y", Some(7))
        );
        let every_3 = VlmSchedule {
            every_inference_steps: Some(3),
            every_secs: None,
            at_fractions: vec![],
            at_end: true,
        };
        assert_eq!(
            monitor.schedule, every_3,
            "the flags replace the whole schedule"
        );
        // Another backend starts from its defaults; the same one keeps the file's settings.
        let openai = VlmOverrides {
            backend: Some(VlmBackend::OpenAi),
            ..VlmOverrides::default()
        };
        let (backend, _) = openai.apply(file.clone());
        assert_eq!(backend, VlmConfig::new(VlmBackend::OpenAi));
        let anthropic = VlmOverrides {
            backend: Some(VlmBackend::Anthropic),
            end_query: Some(false),
            ..VlmOverrides::default()
        };
        let (backend, monitor) = anthropic.apply(file);
        assert_eq!(backend.max_requests, Some(7));
        assert_eq!(monitor.schedule.at_fractions, [0.5]);
        assert!(!monitor.schedule.at_end);
        let err = serde_json::from_value::<VlmFileConfig>(serde_json::json!({"backnd": {}}));
        assert!(err.unwrap_err().to_string().contains("backnd"));
    }

    #[test]
    fn examples_are_the_first_success_and_the_last_frames_of_three() {
        let episodes = [
            episode(0, false, 2),
            episode(1, true, 3),
            episode(2, true, 4),
            episode(3, true, 2),
            episode(4, true, 6),
        ];
        let ex = VlmExamples::from_episodes(&episodes, frames).unwrap();
        assert_eq!(ex.success_video.len(), 3);
        let last: Vec<VlmImage> = [2u8, 3, 1].map(|t| VlmImage::png(vec![t])).to_vec();
        assert_eq!(ex.goal_images, last);
        assert!(VlmExamples::from_episodes(&episodes[..1], frames).is_err());
    }
}
