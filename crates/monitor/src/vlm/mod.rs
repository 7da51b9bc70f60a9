//! The VLM task-progress monitor (thesis ch. 2, "Detecting Task Progression Failures with VLMs"; app.
//! A.1.2): chain-of-thought video QA over the frames so far, on its own schedule, never blocking the
//! control loop.
//!
//! # How it runs
//! [`VlmMonitor`] is push-model like [`crate::StacDetector`]: the control loop hands it every inference
//! step's frame ([`VlmMonitor::observe`]). When the [`VlmSchedule`] says a query is due, the monitor
//! renders one prompt per ensemble member ([`VlmMonitorConfig::templates`]), attaches the frames
//! `I_0, I_(nu k), I_(2 nu k), ..., I_t` (`nu` = [`VlmMonitorConfig::frame_stride`] inference steps;
//! Image QA gets `I_t` only), and hands the requests to worker threads. `observe` returns at once with
//! whatever verdicts have completed since the last call: a verdict arrives when it arrives, typically
//! several inference steps after its query. [`VlmMonitor::finish`] issues the end-of-episode query,
//! [`VlmMonitor::wait`] waits (bounded) for what is still in flight, for offline evaluation.
//!
//! # Verdicts
//! Each answer is parsed ([`prompt::parse_assessment`]) into [`Outcome::Ok`], [`Outcome::Failure`],
//! [`Outcome::Unparseable`] or, when the request itself failed (timeout, HTTP error, malformed JSON,
//! exhausted budget), [`Outcome::Error`] with the message. A query's verdict is a failure when
//! **more than half** of its prompts say failure (majority vote; one prompt = its own answer).
//! Unparseable answers count as failures only with [`VlmMonitorConfig::unparseable_as_failure`]
//! (default: they do not); errors never do. Every fault is in the verdict and counted in
//! [`VlmMonitor::faults`].
//!
//! # Never stalling the loop
//! `observe` does not wait on the network: requests go through a channel to
//! [`VlmMonitorConfig::workers`] threads. At most [`VlmMonitorConfig::max_in_flight`] queries are
//! outstanding; a query that falls due beyond that is skipped and counted
//! ([`VlmMonitor::skipped_queries`]) rather than queued without bound. A panicking backend is caught
//! and reported as an error outcome. Dropping the monitor does not wait for hung requests (the worker
//! threads end when their current request returns or times out).
//!
//! # Records
//! Every verdict carries each prompt's text, the frame list (environment steps), the raw response or
//! error, the latency and the attempts ([`VlmVerdict`]); [`write_records`] saves them as JSON lines
//! beside a rollout. Images are not repeated in the records (they are the rollout's frames). API keys
//! never reach this crate: the backends in `vigil-models` hold them and redact them from their errors.

pub mod prompt;

use std::collections::HashMap;
use std::panic::AssertUnwindSafe;
use std::path::Path;
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use vigil_models::{VisionLanguageModel, VlmImage, VlmPart, VlmRequest};

pub use prompt::{Assessment, PromptTemplate, TaskSpec, format_secs, parse_assessment};

use crate::{MonitorError, Result};

/// When the monitor queries the VLM.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VlmSchedule {
    /// Query every this many inference steps (at steps `n, 2n, ...`). Default none.
    pub every_inference_steps: Option<usize>,
    /// Query each time the robot's elapsed time first reaches a multiple of this many seconds
    /// (`s, 2s, ...`), whatever the time limit. With `at_fractions` empty and `at_end` on, neither the
    /// schedule nor the prompt tells the VLM how much time is left (the last query is on the final
    /// frame after the episode ends, success or limit). Default none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub every_secs: Option<f64>,
    /// Query once when the elapsed time first reaches each of these fractions of the time limit.
    /// Default `[0.5]`.
    pub at_fractions: Vec<f64>,
    /// Query once more on the last frame when the episode ends ([`VlmMonitor::finish`]). Default true:
    /// with `at_fractions = [0.5]` that is the thesis's "twice per episode".
    pub at_end: bool,
}

impl Default for VlmSchedule {
    fn default() -> Self {
        Self {
            every_inference_steps: None,
            every_secs: None,
            at_fractions: vec![0.5],
            at_end: true,
        }
    }
}

impl VlmSchedule {
    /// Every `secs` seconds of robot time and once more on the final frame: a schedule independent of
    /// the time limit.
    pub fn every_secs(secs: f64) -> Self {
        Self {
            every_inference_steps: None,
            every_secs: Some(secs),
            at_fractions: Vec::new(),
            at_end: true,
        }
    }
}

/// Configuration of a [`VlmMonitor`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VlmMonitorConfig {
    /// The task as the prompts describe it. Default [`TaskSpec::pusht`].
    pub task: TaskSpec,
    /// The ensemble: one prompt per template, majority vote. Default `[video-qa]`.
    pub templates: Vec<PromptTemplate>,
    /// `nu`: keep every `nu`-th inference step's frame in the video (the latest frame always). Default 1.
    pub frame_stride: usize,
    /// At most this many frames per video; longer videos are subsampled evenly, keeping the first and
    /// the last. Default 32.
    pub max_frames: usize,
    /// When to query. Default: half-way through the time limit and at the end.
    pub schedule: VlmSchedule,
    /// Count unparseable answers as failure votes. Default false.
    pub unparseable_as_failure: bool,
    /// Queries outstanding at once; more are skipped. Default 2.
    pub max_in_flight: usize,
    /// Worker threads sending requests. Default 4.
    pub workers: usize,
    /// `max_tokens` of each request. Default 1000 (the thesis).
    pub max_tokens: usize,
    /// Sampling temperature. Default 0 (the thesis).
    pub temperature: f64,
}

impl Default for VlmMonitorConfig {
    fn default() -> Self {
        Self {
            task: TaskSpec::pusht(),
            templates: vec![PromptTemplate::VideoQa],
            frame_stride: 1,
            max_frames: 32,
            schedule: VlmSchedule::default(),
            unparseable_as_failure: false,
            max_in_flight: 2,
            workers: 4,
            max_tokens: 1000,
            temperature: 0.0,
        }
    }
}

fn invalid(field: &'static str, value: &dyn std::fmt::Display, reason: &str) -> MonitorError {
    MonitorError::InvalidConfig {
        field,
        value: value.to_string(),
        reason: reason.to_owned(),
    }
}

impl VlmMonitorConfig {
    /// Checks every field.
    ///
    /// # Errors
    /// [`MonitorError::InvalidConfig`] naming the field and value.
    pub fn validate(&self) -> Result<()> {
        self.task.validate()?;
        if self.templates.is_empty() {
            return Err(invalid("templates", &"[]", "at least one prompt template"));
        }
        if self.frame_stride == 0 {
            return Err(invalid("frame_stride", &0, "at least 1"));
        }
        if self.max_frames < 2 {
            return Err(invalid("max_frames", &self.max_frames, "at least 2"));
        }
        if self.schedule.every_inference_steps == Some(0) {
            return Err(invalid("schedule.every_inference_steps", &0, "at least 1"));
        }
        if let Some(secs) = self.schedule.every_secs
            && !(secs.is_finite() && secs > 0.0)
        {
            return Err(invalid("schedule.every_secs", &secs, "positive and finite"));
        }
        if let Some(f) = self
            .schedule
            .at_fractions
            .iter()
            .find(|f| !(f.is_finite() && **f >= 0.0))
        {
            return Err(invalid(
                "schedule.at_fractions",
                &f,
                "fractions must be >= 0",
            ));
        }
        if self.max_in_flight == 0 {
            return Err(invalid("max_in_flight", &0, "at least 1"));
        }
        if self.workers == 0 {
            return Err(invalid("workers", &0, "at least 1"));
        }
        if self.max_tokens == 0 {
            return Err(invalid("max_tokens", &0, "at least 1"));
        }
        if !(self.temperature.is_finite() && self.temperature >= 0.0) {
            return Err(invalid("temperature", &self.temperature, "must be >= 0"));
        }
        Ok(())
    }
}

/// One inference step's frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Inference step `j` of the episode (0-based).
    pub inference_step: usize,
    /// Environment step `t` of the frame.
    pub env_step: usize,
    /// Elapsed time at the frame, seconds.
    pub elapsed_secs: f64,
    /// The image (PNG).
    pub image: VlmImage,
}

/// The parsed outcome of one prompt.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Outcome {
    /// The VLM said `ok`.
    Ok,
    /// The VLM said `failure`.
    Failure,
    /// The VLM answered without a parseable assessment.
    Unparseable,
    /// The request failed (the verdict's `error` says how).
    Error,
}

/// One prompt's answer within a query.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PromptAnswer {
    /// The template.
    pub template: PromptTemplate,
    /// The rendered text prompt (the images follow it).
    pub prompt: String,
    /// The outcome.
    pub outcome: Outcome,
    /// The answer text, when there was one.
    pub response: Option<String>,
    /// The error, when the request failed.
    pub error: Option<String>,
    /// Seconds from sending to the answer (or the error).
    pub latency_secs: f64,
    /// HTTP attempts, when the backend said.
    pub attempts: Option<u32>,
}

/// A completed query: every prompt's answer and the vote.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VlmVerdict {
    /// The monitor's episode counter (incremented by [`VlmMonitor::reset`]).
    pub episode: u64,
    /// Query index within the episode.
    pub query: usize,
    /// Why it was issued: `every`, `fraction`, or `end`.
    pub trigger: String,
    /// Inference step of the latest frame shown.
    pub inference_step: usize,
    /// Environment step of the latest frame shown.
    pub env_step: usize,
    /// Elapsed seconds the prompt stated.
    pub elapsed_secs: f64,
    /// Environment steps of the frames shown, in order.
    pub frame_env_steps: Vec<usize>,
    /// One answer per template, in the configured order.
    pub answers: Vec<PromptAnswer>,
    /// Failure votes (unparseable ones included when so configured).
    pub failure_votes: usize,
    /// The verdict: more than half of the prompts voted failure.
    pub failure: bool,
    /// Seconds from issuing the query to its last answer.
    pub wall_secs: f64,
}

impl VlmVerdict {
    /// Answers that were faults (unparseable or errors).
    pub fn faults(&self) -> usize {
        self.answers
            .iter()
            .filter(|a| matches!(a.outcome, Outcome::Unparseable | Outcome::Error))
            .count()
    }
}

struct Job {
    key: (u64, usize),
    slot: usize,
    request: VlmRequest,
}

struct JobResult {
    key: (u64, usize),
    slot: usize,
    response: std::result::Result<vigil_models::VlmResponse, String>,
    latency_secs: f64,
}

struct Pending {
    verdict: VlmVerdict,
    remaining: usize,
    started: Instant,
}

/// The push-model VLM monitor (module docs).
pub struct VlmMonitor {
    config: VlmMonitorConfig,
    model: Arc<dyn VisionLanguageModel>,
    model_name: String,
    success_video: Vec<VlmImage>,
    goal_images: Vec<VlmImage>,
    jobs: Option<Sender<Job>>,
    results: Receiver<JobResult>,
    pending: HashMap<(u64, usize), Pending>,
    episode: u64,
    frames: Vec<Frame>,
    next_query: usize,
    fired_fractions: Vec<bool>,
    /// The elapsed time of the next `every_secs` query (0 before the first frame).
    next_time_query_secs: f64,
    last_query_step: Option<usize>,
    skipped: usize,
    faults: usize,
}

impl std::fmt::Debug for VlmMonitor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VlmMonitor")
            .field("model", &self.model_name)
            .field("config", &self.config)
            .field("episode", &self.episode)
            .field("frames", &self.frames.len())
            .field("in_flight", &self.pending.len())
            .finish_non_exhaustive()
    }
}

impl VlmMonitor {
    /// A monitor querying `model` with worker threads.
    ///
    /// # Errors
    /// [`MonitorError::InvalidConfig`] for a bad config, or when a template needs examples
    /// ([`PromptTemplate::VideoQaSuccessVideo`], [`PromptTemplate::VideoQaGoalImages`]) that were not
    /// given with [`VlmMonitor::with_examples`]: use that constructor instead.
    pub fn new(model: Arc<dyn VisionLanguageModel>, config: VlmMonitorConfig) -> Result<Self> {
        Self::with_examples(model, config, Vec::new(), Vec::new())
    }

    /// A monitor with the example success video and goal images the ensemble variants show.
    ///
    /// # Errors
    /// As [`VlmMonitor::new`].
    pub fn with_examples(
        model: Arc<dyn VisionLanguageModel>,
        config: VlmMonitorConfig,
        success_video: Vec<VlmImage>,
        goal_images: Vec<VlmImage>,
    ) -> Result<Self> {
        config.validate()?;
        for t in &config.templates {
            let missing = match t {
                PromptTemplate::VideoQaSuccessVideo => success_video.is_empty(),
                PromptTemplate::VideoQaGoalImages => goal_images.is_empty(),
                _ => false,
            };
            if missing {
                return Err(invalid(
                    "templates",
                    &t,
                    "this template needs example images (success video / goal images)",
                ));
            }
        }
        let (job_tx, job_rx) = mpsc::channel::<Job>();
        let (result_tx, result_rx) = mpsc::channel::<JobResult>();
        let job_rx = Arc::new(Mutex::new(job_rx));
        for i in 0..config.workers {
            let jobs = Arc::clone(&job_rx);
            let results = result_tx.clone();
            let model = Arc::clone(&model);
            let spawned = std::thread::Builder::new()
                .name(format!("vlm-worker-{i}"))
                .spawn(move || worker(&*model, &jobs, &results));
            if let Err(e) = spawned {
                return Err(invalid(
                    "workers",
                    &config.workers,
                    &format!("cannot spawn: {e}"),
                ));
            }
        }
        let fractions = config.schedule.at_fractions.len();
        Ok(Self {
            model_name: model.name(),
            model,
            config,
            success_video,
            goal_images,
            jobs: Some(job_tx),
            results: result_rx,
            pending: HashMap::new(),
            episode: 0,
            frames: Vec::new(),
            next_query: 0,
            fired_fractions: vec![false; fractions],
            next_time_query_secs: 0.0,
            last_query_step: None,
            skipped: 0,
            faults: 0,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &VlmMonitorConfig {
        &self.config
    }

    /// The backend's name.
    pub fn model_name(&self) -> &str {
        &self.model_name
    }

    /// The backend.
    pub fn model(&self) -> &Arc<dyn VisionLanguageModel> {
        &self.model
    }

    /// Queries not issued because [`VlmMonitorConfig::max_in_flight`] were outstanding (whole run).
    pub fn skipped_queries(&self) -> usize {
        self.skipped
    }

    /// Faulty answers so far (unparseable or errors, whole run).
    pub fn faults(&self) -> usize {
        self.faults
    }

    /// Queries issued and not yet complete.
    pub fn in_flight(&self) -> usize {
        self.pending.len()
    }

    /// Starts a new episode: forgets the frames and the schedule's state. Queries of the old episode
    /// still complete and are returned with their old episode number.
    pub fn reset(&mut self) {
        self.start_episode(self.episode + 1);
    }

    /// Starts a new episode numbered `episode` (e.g. the dataset's episode index, which then tags
    /// its verdicts), as [`VlmMonitor::reset`].
    pub fn start_episode(&mut self, episode: u64) {
        self.episode = episode;
        self.frames.clear();
        self.next_query = 0;
        self.fired_fractions.fill(false);
        self.next_time_query_secs = 0.0;
        self.last_query_step = None;
    }

    /// Feeds one inference step's frame; issues the queries the schedule wants (without waiting) and
    /// returns the verdicts completed since the last call.
    pub fn observe(&mut self, frame: Frame) -> Vec<VlmVerdict> {
        let step = frame.inference_step;
        let elapsed = frame.elapsed_secs;
        self.frames.push(frame);
        let mut trigger = None;
        if let Some(n) = self.config.schedule.every_inference_steps
            && step > 0
            && step.is_multiple_of(n)
        {
            trigger = Some("every");
        }
        if let Some(secs) = self.config.schedule.every_secs {
            if self.next_time_query_secs == 0.0 {
                self.next_time_query_secs = secs;
            }
            if elapsed >= self.next_time_query_secs {
                // The next multiple of `secs` after `elapsed` (a long step may skip several).
                self.next_time_query_secs = ((elapsed / secs).floor() + 1.0) * secs;
                trigger.get_or_insert("every-secs");
            }
        }
        let limit = self.config.task.time_limit_secs;
        for (fired, fraction) in self
            .fired_fractions
            .iter_mut()
            .zip(&self.config.schedule.at_fractions)
        {
            if !*fired && elapsed >= fraction * limit {
                *fired = true;
                trigger.get_or_insert("fraction");
            }
        }
        if let Some(trigger) = trigger {
            self.issue(trigger);
        }
        self.poll()
    }

    /// Ends the episode: issues the end-of-episode query when the schedule has one (and the last frame
    /// was not just queried), and returns the verdicts completed so far.
    pub fn finish(&mut self) -> Vec<VlmVerdict> {
        if self.config.schedule.at_end
            && let Some(last) = self.frames.last()
            && self.last_query_step != Some(last.inference_step)
        {
            self.issue("end");
        }
        self.poll()
    }

    /// The verdicts completed since the last call, without waiting.
    pub fn poll(&mut self) -> Vec<VlmVerdict> {
        let mut done = Vec::new();
        while let Ok(result) = self.results.try_recv() {
            done.extend(self.absorb(result));
        }
        done
    }

    /// Waits up to `timeout` for every outstanding query (offline evaluation; never call it in a
    /// control loop). Queries still outstanding after it stay in flight.
    pub fn wait(&mut self, timeout: Duration) -> Vec<VlmVerdict> {
        let deadline = Instant::now() + timeout;
        let mut done = self.poll();
        while !self.pending.is_empty() {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            match self.results.recv_timeout(left) {
                Ok(result) => done.extend(self.absorb(result)),
                Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => break,
            }
        }
        done
    }

    /// The frames a query at the current step shows (module docs).
    fn video(&self, template: PromptTemplate) -> Vec<&Frame> {
        let Some(last) = self.frames.last() else {
            return Vec::new();
        };
        if !template.uses_video() {
            return vec![last];
        }
        let mut picked: Vec<&Frame> = self
            .frames
            .iter()
            .filter(|f| f.inference_step % self.config.frame_stride == 0)
            .collect();
        if picked
            .last()
            .is_none_or(|f| f.inference_step != last.inference_step)
        {
            picked.push(last);
        }
        subsample(&picked, self.config.max_frames)
    }

    fn request(&self, template: PromptTemplate, text: &str, frames: &[&Frame]) -> VlmRequest {
        let mut parts = vec![VlmPart::Text(text.to_owned())];
        let examples = match template {
            PromptTemplate::VideoQaSuccessVideo => Some((
                "Example video of a successful execution:",
                &self.success_video,
            )),
            PromptTemplate::VideoQaGoalImages => Some((
                "Example images of successfully completed tasks:",
                &self.goal_images,
            )),
            _ => None,
        };
        if let Some((label, images)) = examples {
            parts.push(VlmPart::Text(label.to_owned()));
            parts.extend(images.iter().cloned().map(VlmPart::Image));
            parts.push(VlmPart::Text("Current video:".to_owned()));
        }
        parts.extend(frames.iter().map(|f| VlmPart::Image(f.image.clone())));
        VlmRequest {
            parts,
            max_tokens: self.config.max_tokens,
            temperature: self.config.temperature,
        }
    }

    fn issue(&mut self, trigger: &str) {
        let Some(last) = self.frames.last() else {
            return;
        };
        let (step, env_step, elapsed) = (last.inference_step, last.env_step, last.elapsed_secs);
        self.last_query_step = Some(step);
        if self.pending.len() >= self.config.max_in_flight {
            self.skipped += 1;
            tracing::warn!(
                episode = self.episode,
                step,
                in_flight = self.pending.len(),
                "VLM query skipped: too many in flight"
            );
            return;
        }
        let query = self.next_query;
        self.next_query += 1;
        let key = (self.episode, query);
        let video_frames: Vec<usize> = self
            .video(PromptTemplate::VideoQa)
            .iter()
            .map(|f| f.env_step)
            .collect();
        let mut answers = Vec::with_capacity(self.config.templates.len());
        let mut jobs = Vec::with_capacity(self.config.templates.len());
        for (slot, &template) in self.config.templates.iter().enumerate() {
            let text = template.render(&self.config.task, elapsed);
            let frames = self.video(template);
            jobs.push(Job {
                key,
                slot,
                request: self.request(template, &text, &frames),
            });
            answers.push(PromptAnswer {
                template,
                prompt: text,
                outcome: Outcome::Error,
                response: None,
                error: Some("no answer yet".to_owned()),
                latency_secs: 0.0,
                attempts: None,
            });
        }
        let frame_env_steps = if self.config.templates.iter().any(|t| t.uses_video()) {
            video_frames
        } else {
            vec![env_step]
        };
        let remaining = jobs.len();
        self.pending.insert(
            key,
            Pending {
                verdict: VlmVerdict {
                    episode: self.episode,
                    query,
                    trigger: trigger.to_owned(),
                    inference_step: step,
                    env_step,
                    elapsed_secs: elapsed,
                    frame_env_steps,
                    answers,
                    failure_votes: 0,
                    failure: false,
                    wall_secs: 0.0,
                },
                remaining,
                started: Instant::now(),
            },
        );
        for job in jobs {
            let sent = self.jobs.as_ref().is_some_and(|tx| tx.send(job).is_ok());
            if !sent {
                // Every worker is gone (cannot happen while the monitor lives); fail the query.
                self.pending.remove(&key);
                self.faults += remaining;
                tracing::error!("VLM workers are gone; query dropped");
                return;
            }
        }
    }

    fn absorb(&mut self, result: JobResult) -> Option<VlmVerdict> {
        let pending = self.pending.get_mut(&result.key)?;
        let answer = &mut pending.verdict.answers[result.slot];
        answer.latency_secs = result.latency_secs;
        match result.response {
            Ok(response) => {
                answer.outcome = match parse_assessment(&response.text) {
                    Assessment::Ok => Outcome::Ok,
                    Assessment::Failure => Outcome::Failure,
                    Assessment::Unparseable => Outcome::Unparseable,
                };
                answer.attempts = Some(response.attempts);
                answer.response = Some(response.text);
                answer.error = None;
            }
            Err(error) => {
                answer.outcome = Outcome::Error;
                answer.error = Some(error);
            }
        }
        if matches!(answer.outcome, Outcome::Unparseable | Outcome::Error) {
            self.faults += 1;
            tracing::warn!(
                query = result.key.1,
                template = %answer.template,
                outcome = ?answer.outcome,
                error = answer.error.as_deref().unwrap_or(""),
                "VLM answer is a fault"
            );
        }
        pending.remaining -= 1;
        if pending.remaining > 0 {
            return None;
        }
        let mut done = self.pending.remove(&result.key)?;
        let votes = done
            .verdict
            .answers
            .iter()
            .filter(|a| {
                a.outcome == Outcome::Failure
                    || (self.config.unparseable_as_failure && a.outcome == Outcome::Unparseable)
            })
            .count();
        done.verdict.failure_votes = votes;
        done.verdict.failure = 2 * votes > done.verdict.answers.len();
        done.verdict.wall_secs = done.started.elapsed().as_secs_f64();
        Some(done.verdict)
    }
}

impl Drop for VlmMonitor {
    fn drop(&mut self) {
        // Closing the channel ends the workers after their current request; nothing waits here.
        self.jobs.take();
    }
}

fn worker(
    model: &dyn VisionLanguageModel,
    jobs: &Mutex<Receiver<Job>>,
    results: &Sender<JobResult>,
) {
    loop {
        let job = {
            let Ok(rx) = jobs.lock() else { return };
            match rx.recv() {
                Ok(job) => job,
                Err(_) => return,
            }
        };
        let started = Instant::now();
        let response = match std::panic::catch_unwind(AssertUnwindSafe(|| model.ask(&job.request)))
        {
            Ok(Ok(response)) => Ok(response),
            Ok(Err(e)) => Err(e.to_string()),
            Err(_) => Err(format!("the VLM backend `{}` panicked", model.name())),
        };
        let result = JobResult {
            key: job.key,
            slot: job.slot,
            response,
            latency_secs: started.elapsed().as_secs_f64(),
        };
        if results.send(result).is_err() {
            return;
        }
    }
}

/// Evenly subsamples `items` to at most `max` (>= 2), keeping the first and the last.
fn subsample<'a, T>(items: &[&'a T], max: usize) -> Vec<&'a T> {
    if items.len() <= max {
        return items.to_vec();
    }
    let n = items.len() - 1;
    (0..max)
        .map(|i| items[(i * n + (max - 1) / 2) / (max - 1)])
        .collect()
}

/// The first verdict of an episode that says failure: `(inference step of its query, verdict)`.
pub fn first_failure(verdicts: &[VlmVerdict]) -> Option<&VlmVerdict> {
    verdicts
        .iter()
        .filter(|v| v.failure)
        .min_by_key(|v| (v.inference_step, v.query))
}

/// Writes verdicts as JSON lines, atomically (temporary file, then rename).
///
/// # Errors
/// [`MonitorError::Io`] naming the file.
pub fn write_records(path: &Path, verdicts: &[VlmVerdict]) -> Result<()> {
    let mut text = String::new();
    for v in verdicts {
        text.push_str(&serde_json::to_string(v).expect("verdicts serialise"));
        text.push('\n');
    }
    vigil_core::fs::write_atomic(path, text.as_bytes()).map_err(|source| MonitorError::Io {
        path: path.to_owned(),
        source,
    })
}

/// Reads verdicts written by [`write_records`].
///
/// # Errors
/// [`MonitorError::Io`] when the file cannot be read, [`MonitorError::JsonLine`] naming the line that
/// does not parse.
pub fn read_records(path: &Path) -> Result<Vec<VlmVerdict>> {
    let text = std::fs::read_to_string(path).map_err(|source| MonitorError::Io {
        path: path.to_owned(),
        source,
    })?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l).map_err(|source| MonitorError::JsonLine {
                path: path.to_owned(),
                line: i + 1,
                source,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn subsampling_keeps_the_ends_and_spreads_evenly() {
        let items: Vec<usize> = (0..10).collect();
        let refs: Vec<&usize> = items.iter().collect();
        let s: Vec<usize> = subsample(&refs, 4).into_iter().copied().collect();
        assert_eq!(s.first(), Some(&0));
        assert_eq!(s.last(), Some(&9));
        assert_eq!(s.len(), 4);
        assert!(s.windows(2).all(|w| w[0] < w[1]), "{s:?}");
        let short: Vec<usize> = subsample(&refs[..3], 4).into_iter().copied().collect();
        assert_eq!(short, vec![0, 1, 2]);
    }

    #[test]
    fn config_errors_name_the_field() {
        let mut c = VlmMonitorConfig {
            frame_stride: 0,
            ..VlmMonitorConfig::default()
        };
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("frame_stride")
        );
        c.frame_stride = 1;
        c.templates.clear();
        assert!(c.validate().unwrap_err().to_string().contains("templates"));
        c.templates = vec![PromptTemplate::VideoQa];
        c.schedule.at_fractions = vec![-0.5];
        assert!(
            c.validate()
                .unwrap_err()
                .to_string()
                .contains("at_fractions")
        );
    }
}
