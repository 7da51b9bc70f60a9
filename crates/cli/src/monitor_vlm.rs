//! The VLM monitor in `vigil monitor calibrate|eval`: flags, frames re-rendered from recorded PushT
//! states, and the offline run of the monitor over recorded episodes.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, bail};
use vigil_envs::pusht::{Pose2, Scene, Variation, render};
use vigil_models::{VisionLanguageModel, VlmBackend, VlmConfig, VlmImage};
use vigil_monitor::vlm::first_failure;
use vigil_monitor::{
    Frame, PromptTemplate, RolloutEpisode, VlmMonitor, VlmMonitorConfig, VlmSchedule, VlmVerdict,
};

/// PushT's control period: 10 Hz.
const CONTROL_DT_SECS: f64 = 0.1;

/// The VLM monitor's options (no `--vlm`: no VLM).
#[derive(Debug, Clone, clap::Args)]
pub struct VlmArgs {
    /// VLM backend: `openai` (OpenAI-compatible chat completions: OpenAI, vLLM, Ollama, llama.cpp
    /// server, Gemini's compatible endpoint) or `anthropic` (Messages API). The API key comes from
    /// VIGIL_VLM_API_KEY, else OPENAI_API_KEY / ANTHROPIC_API_KEY; it is never logged or recorded.
    #[arg(long)]
    pub vlm: Option<String>,
    /// Base URL up to the API version (default: the vendor's, e.g. `https://api.openai.com/v1`).
    #[arg(long)]
    pub vlm_base_url: Option<String>,
    /// Model name (default: gpt-4o / the backend's default).
    #[arg(long)]
    pub vlm_model: Option<String>,
    /// A TOML file with `[backend]` (a `VlmConfig`) and `[monitor]` (a `VlmMonitorConfig`) tables;
    /// the flags above override its backend, base URL and model.
    #[arg(long)]
    pub vlm_config: Option<PathBuf>,
    /// Prompt ensemble, comma-separated: video-qa, image-qa, video-qa-success-video,
    /// video-qa-goal-images (majority vote).
    #[arg(long, value_delimiter = ',')]
    pub vlm_templates: Option<Vec<String>>,
    /// Query every N inference steps (default: at half the time limit and at the end of the episode).
    #[arg(long)]
    pub vlm_every: Option<usize>,
    /// Fractions of the time limit at which to query, comma-separated (default 0.5).
    #[arg(long, value_delimiter = ',')]
    pub vlm_at: Option<Vec<f64>>,
    /// Do not query again at the end of the episode.
    #[arg(long)]
    pub vlm_no_end: bool,
    /// nu: keep every nu-th inference step's frame in the video.
    #[arg(long)]
    pub vlm_frame_stride: Option<usize>,
    /// Frame size sent to the VLM, pixels (square renders of the recorded states).
    #[arg(long, default_value_t = 256)]
    pub vlm_frame_px: u32,
    /// Request budget for the whole run (HTTP attempts, retries included).
    #[arg(long)]
    pub vlm_max_requests: Option<u64>,
    /// Per-request timeout, seconds.
    #[arg(long)]
    pub vlm_timeout_secs: Option<f64>,
    /// Count answers without a parseable `Overall assessment` as failure votes.
    #[arg(long)]
    pub vlm_unparseable_as_failure: bool,
    /// A rollout dataset whose successful episodes give the example success video and goal images of
    /// the ensemble variants.
    #[arg(long)]
    pub vlm_examples: Option<PathBuf>,
    /// Write every query (prompts, frame lists, responses, errors) as JSON lines into this directory,
    /// one `<split>.jsonl` per dataset.
    #[arg(long)]
    pub vlm_record: Option<PathBuf>,
}

#[derive(Debug, Default, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct VlmFile {
    #[serde(default)]
    backend: Option<VlmConfig>,
    #[serde(default)]
    monitor: Option<VlmMonitorConfig>,
}

/// A configured VLM: the backend and the monitor settings.
pub struct Vlm {
    pub model: Arc<dyn VisionLanguageModel>,
    pub backend: VlmConfig,
    pub monitor: VlmMonitorConfig,
    examples: (Vec<VlmImage>, Vec<VlmImage>),
    record: Option<PathBuf>,
    frame_px: u32,
}

impl Vlm {
    /// From the flags; `None` without `--vlm` and `--vlm-config`.
    pub fn from_args(args: &VlmArgs) -> anyhow::Result<Option<Self>> {
        if args.vlm.is_none() && args.vlm_config.is_none() {
            return Ok(None);
        }
        let file: VlmFile = match &args.vlm_config {
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("reading {}", path.display()))?;
                toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?
            }
            None => VlmFile::default(),
        };
        let mut backend = file.backend.unwrap_or_default();
        if let Some(name) = &args.vlm {
            let kind: VlmBackend = name.parse().with_context(|| format!("--vlm {name}"))?;
            if kind != backend.backend {
                backend = VlmConfig {
                    api_key: None,
                    ..VlmConfig::new(kind)
                };
            }
        }
        if let Some(url) = &args.vlm_base_url {
            backend.base_url = Some(url.clone());
        }
        if let Some(model) = &args.vlm_model {
            backend.model.clone_from(model);
        }
        if let Some(n) = args.vlm_max_requests {
            backend.max_requests = Some(n);
        }
        if let Some(t) = args.vlm_timeout_secs {
            backend.timeout_secs = t;
        }
        let mut monitor = file.monitor.unwrap_or_default();
        if let Some(names) = &args.vlm_templates {
            monitor.templates = names
                .iter()
                .map(|n| {
                    PromptTemplate::from_name(n).with_context(|| format!("--vlm-templates {n}"))
                })
                .collect::<anyhow::Result<_>>()?;
        }
        if args.vlm_every.is_some() || args.vlm_at.is_some() || args.vlm_no_end {
            monitor.schedule = VlmSchedule {
                every_inference_steps: args.vlm_every,
                at_fractions: args.vlm_at.clone().unwrap_or_else(|| {
                    if args.vlm_every.is_some() {
                        Vec::new()
                    } else {
                        vec![0.5]
                    }
                }),
                at_end: !args.vlm_no_end,
            };
        }
        if let Some(nu) = args.vlm_frame_stride {
            monitor.frame_stride = nu;
        }
        monitor.unparseable_as_failure |= args.vlm_unparseable_as_failure;
        monitor.max_tokens = backend.max_tokens;
        monitor.temperature = backend.temperature;
        monitor.validate().context("VLM monitor settings")?;
        let model: Arc<dyn VisionLanguageModel> =
            Arc::from(vigil_models::connect(&backend).context("VLM backend settings")?);
        let examples = match &args.vlm_examples {
            Some(dir) => examples(dir, args.vlm_frame_px)?,
            None => (Vec::new(), Vec::new()),
        };
        Ok(Some(Self {
            model,
            backend,
            monitor,
            examples,
            record: args.vlm_record.clone(),
            frame_px: args.vlm_frame_px,
        }))
    }

    /// What the verdicts depend on (stored with a joint calibration; no key).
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

    /// How long to wait for one query's answers: every attempt's timeout and backoff, plus slack.
    pub fn patience(&self) -> Duration {
        Duration::from_secs_f64(
            self.backend.timeout_secs * f64::from(self.backend.max_retries + 1)
                + self.backend.max_backoff_secs * f64::from(self.backend.max_retries)
                + 5.0,
        )
    }

    /// The frame size sent to the VLM, pixels.
    pub fn frame_px(&self) -> u32 {
        self.frame_px
    }

    /// A fresh monitor with this configuration.
    pub fn new_monitor(&self) -> anyhow::Result<VlmMonitor> {
        Ok(VlmMonitor::with_examples(
            Arc::clone(&self.model),
            self.monitor.clone(),
            self.examples.0.clone(),
            self.examples.1.clone(),
        )?)
    }

    /// Runs the monitor over recorded episodes as it would have run live (the episode's frames in
    /// order, then the end of episode), waiting for each episode's answers. Returns, per episode, the
    /// inference step of the first failure verdict's query, and writes the records when asked.
    pub fn run(
        &self,
        split: &str,
        episodes: &[&RolloutEpisode],
    ) -> anyhow::Result<(Vec<Option<usize>>, Vec<VlmVerdict>)> {
        let mut monitor = self.new_monitor()?;
        let patience = self.patience();
        let bar = crate::util::progress(episodes.len() as u64, &format!("VLM on {split}"));
        let mut alarms = Vec::with_capacity(episodes.len());
        let mut records = Vec::new();
        for ep in episodes {
            monitor.start_episode(ep.index as u64);
            let mut verdicts = Vec::new();
            for frame in frames(ep, self.frame_px)? {
                verdicts.extend(monitor.observe(frame));
            }
            verdicts.extend(monitor.finish());
            verdicts.extend(monitor.wait(patience));
            if monitor.in_flight() > 0 {
                bail!(
                    "{split} episode {}: the VLM did not answer within {:.0} s",
                    ep.index,
                    patience.as_secs_f64()
                );
            }
            verdicts.sort_by_key(|v| v.query);
            alarms.push(first_failure(&verdicts).map(|v| v.inference_step));
            records.extend(verdicts);
            bar.inc(1);
        }
        bar.finish_and_clear();
        let faults: usize = records.iter().map(VlmVerdict::faults).sum();
        if faults > 0 || monitor.skipped_queries() > 0 {
            eprintln!(
                "warning: VLM on {split}: {faults} faulty answers (unparseable or errors), {} skipped \
                 queries; see the records for each",
                monitor.skipped_queries()
            );
        }
        if let Some(dir) = &self.record {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            let path = dir.join(format!("{split}.jsonl"));
            vigil_monitor::vlm::write_records(&path, &records)?;
        }
        Ok((alarms, records))
    }
}

/// Re-renders an episode's frames from its recorded `observation.state` (agent x, y, block x, y,
/// angle) with the T's shape and goal of its variation and seed.
pub fn frames(ep: &RolloutEpisode, px: u32) -> anyhow::Result<Vec<Frame>> {
    if ep.state_dim != 5 {
        bail!(
            "{} episode {}: the VLM monitor needs `observation.state` [5] (PushT rollouts), found {} values",
            ep.dataset.display(),
            ep.index,
            ep.state_dim
        );
    }
    let Some(seed) = ep.seed else {
        bail!(
            "{} episode {}: no `seed` in the episode metadata (needed for the variation's shape and goal)",
            ep.dataset.display(),
            ep.index
        );
    };
    let variation = Variation::from_name(&ep.variation)
        .with_context(|| format!("{} episode {}", ep.dataset.display(), ep.index))?;
    let params = variation.sample(seed);
    (0..ep.steps())
        .map(|t| {
            let s = ep.state(t);
            let scene = Scene {
                agent_xy: [f64::from(s[0]), f64::from(s[1])],
                block: Pose2::new(f64::from(s[2]), f64::from(s[3]), f64::from(s[4])),
                shape: params.shape,
                goal: params.goal,
                action: None,
            };
            let png = render(&scene, px).to_png()?;
            Ok(Frame {
                inference_step: t,
                env_step: ep.env_steps[t],
                elapsed_secs: ep.env_steps[t] as f64 * CONTROL_DT_SECS,
                image: VlmImage::png(png),
            })
        })
        .collect()
}

/// The live frame of an inference step: the environment rendered at `px` (PNG).
pub fn live_frame(
    env: &vigil_envs::pusht::PushTEnv,
    inference_step: usize,
    env_step: usize,
    px: u32,
) -> anyhow::Result<Frame> {
    Ok(Frame {
        inference_step,
        env_step,
        elapsed_secs: env_step as f64 * CONTROL_DT_SECS,
        image: VlmImage::png(env.render(px, false).to_png()?),
    })
}

/// The ensemble variants' examples: the first successful episode's frames (the success video) and
/// the last frame of the first three successes (the goal images).
fn examples(dir: &Path, px: u32) -> anyhow::Result<(Vec<VlmImage>, Vec<VlmImage>)> {
    let episodes = vigil_monitor::read_rollouts(dir)
        .with_context(|| format!("reading --vlm-examples {}", dir.display()))?;
    let successes: Vec<&RolloutEpisode> = episodes.iter().filter(|e| e.success).take(3).collect();
    let Some(first) = successes.first() else {
        bail!("--vlm-examples {}: no successful episode", dir.display());
    };
    let video = frames(first, px)?.into_iter().map(|f| f.image).collect();
    let goals = successes
        .iter()
        .map(|e| Ok(frames(e, px)?.pop().map(|f| f.image)))
        .collect::<anyhow::Result<Vec<_>>>()?
        .into_iter()
        .flatten()
        .collect();
    Ok((video, goals))
}

/// `vigil rollout pusht --stac CAL [--vlm ..]`: Sentinel live in the rollout loop.
pub struct LiveSentinel {
    calibration: vigil_monitor::Calibration,
    threshold: f64,
    vlm: Option<Vlm>,
    stop_on_alarm: bool,
}

impl LiveSentinel {
    /// From the rollout's flags; `None` without `--stac`.
    pub fn from_args(
        stac: Option<&Path>,
        joint: Option<&Path>,
        vlm: &VlmArgs,
        stop_on_alarm: bool,
        batch: usize,
    ) -> anyhow::Result<Option<Self>> {
        let vlm = Vlm::from_args(vlm)?;
        let (calibration, threshold) = match (stac, joint) {
            (_, Some(joint)) => {
                if vlm.is_none() {
                    bail!(
                        "--joint {} needs the VLM it was calibrated with (--vlm)",
                        joint.display()
                    );
                }
                let j = vigil_monitor::JointCalibration::load(joint)?;
                let t = j.stac_threshold;
                (j.stac, t)
            }
            (Some(stac), None) => {
                let c = vigil_monitor::Calibration::load(stac)?;
                let t = c.threshold;
                (c, t)
            }
            (None, None) => {
                if vlm.is_some() {
                    bail!(
                        "live monitoring runs STAC OR the VLM: pass a STAC calibration with --stac"
                    );
                }
                return Ok(None);
            }
        };
        if batch == 0 {
            bail!("live STAC needs sampled chunks: pass --batch B (e.g. 64)");
        }
        Ok(Some(Self {
            calibration,
            threshold,
            vlm,
            stop_on_alarm,
        }))
    }

    /// A fresh monitor for one episode.
    pub fn episode(&self, seed: u64) -> anyhow::Result<EpisodeMonitor> {
        let stac = vigil_monitor::StacDetector::from_config(
            self.calibration.stac_config()?,
            self.threshold,
        )?;
        let vlm = self.vlm.as_ref().map(Vlm::new_monitor).transpose()?;
        Ok(EpisodeMonitor {
            sentinel: vigil_monitor::Sentinel::new(stac, vlm),
            frame_px: self.vlm.as_ref().map_or(256, |v| v.frame_px),
            patience: self.vlm.as_ref().map_or(Duration::ZERO, Vlm::patience),
            stop_on_alarm: self.stop_on_alarm,
            seed,
            scores: Vec::new(),
            verdicts: Vec::new(),
            error: None,
            printed: false,
            last_env_step: 0,
        })
    }

    /// What the records depend on.
    pub fn describe(&self) -> serde_json::Value {
        serde_json::json!({
            "stac": {"score": self.calibration.score_name, "threshold": self.threshold},
            "vlm": self.vlm.as_ref().map(Vlm::describe),
            "stop_on_alarm": self.stop_on_alarm,
        })
    }
}

/// Sentinel over one live episode, fed by the rollout's observer.
pub struct EpisodeMonitor {
    sentinel: vigil_monitor::Sentinel,
    frame_px: u32,
    patience: Duration,
    stop_on_alarm: bool,
    seed: u64,
    scores: Vec<Option<f64>>,
    verdicts: Vec<VlmVerdict>,
    error: Option<anyhow::Error>,
    printed: bool,
    last_env_step: usize,
}

impl EpisodeMonitor {
    /// One inference step: STAC scores the batch, the VLM gets the frame; returns whether the episode
    /// goes on (false after an alarm with `--stop-on-alarm`, or on an error).
    pub fn observe(
        &mut self,
        env_step: usize,
        samples: &[f32],
        batch: usize,
        env: &vigil_envs::pusht::PushTEnv,
    ) -> bool {
        self.last_env_step = env_step;
        let frame = match live_frame(env, self.scores.len(), env_step, self.frame_px) {
            Ok(frame) => frame,
            Err(e) => {
                self.error = Some(e);
                return false;
            }
        };
        match self.sentinel.observe(samples, batch, Some(frame)) {
            Ok(v) => {
                self.scores.push(v.stac.score);
                self.verdicts.extend(v.vlm);
                self.report_alarm(env_step);
                !(self.stop_on_alarm && v.alarm.is_some())
            }
            Err(e) => {
                self.error = Some(e.into());
                false
            }
        }
    }

    fn report_alarm(&mut self, env_step: usize) {
        if let Some(alarm) = self.sentinel.alarm()
            && !self.printed
        {
            self.printed = true;
            eprintln!(
                "seed {}: {} ALARM at inference step {} (env step {env_step})",
                self.seed,
                match alarm.detector {
                    vigil_monitor::Detector::Stac => "STAC",
                    vigil_monitor::Detector::Vlm => "VLM",
                },
                alarm.inference_step
            );
        }
    }

    /// Ends the episode (the VLM's last query and its outstanding answers) and returns its record.
    pub fn finish(mut self, index: usize, success: bool) -> anyhow::Result<serde_json::Value> {
        if let Some(e) = self.error.take() {
            return Err(e.context(format!("Sentinel in episode {index} (seed {})", self.seed)));
        }
        self.verdicts.extend(self.sentinel.finish());
        self.verdicts.extend(self.sentinel.wait(self.patience));
        // A verdict that arrives after the episode: reported at its last inference step.
        self.report_alarm(self.last_env_step);
        self.verdicts.sort_by_key(|v| v.query);
        let cumulative = self.sentinel.stac().cumulative();
        Ok(serde_json::json!({
            "episode_index": index,
            "seed": self.seed,
            "success": success,
            "alarm": self.sentinel.alarm(),
            "stac": {"scores": self.scores, "cumulative": cumulative},
            "vlm": self.verdicts,
            "vlm_outstanding": self.sentinel.vlm().map_or(0, VlmMonitor::in_flight),
        }))
    }
}

#[cfg(test)]
mod tests {
    use clap::Parser as _;

    use super::*;

    #[derive(clap::Parser)]
    struct Cli {
        #[command(flatten)]
        vlm: VlmArgs,
    }

    fn vlm(args: &[&str]) -> anyhow::Result<Option<Vlm>> {
        Vlm::from_args(&Cli::try_parse_from(std::iter::once("t").chain(args.iter().copied()))?.vlm)
    }

    #[test]
    fn a_config_file_sets_backend_and_monitor_and_flags_override_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("vlm.toml");
        std::fs::write(
            &path,
            "[backend]\nbackend = \"anthropic\"\nmodel = \"claude-x\"\nmax_requests = 7\n\n\
             [monitor]\ntemplates = [\"video-qa\", \"image-qa\", \"video-qa\"]\nframe_stride = 2\n\n\
             [monitor.schedule]\nevery_inference_steps = 5\nat_fractions = []\nat_end = false\n",
        )
        .unwrap();
        let p = path.to_str().unwrap();
        let v = vlm(&["--vlm-config", p]).unwrap().unwrap();
        assert_eq!(v.backend.backend, VlmBackend::Anthropic);
        assert_eq!(
            (v.backend.model.as_str(), v.backend.max_requests),
            ("claude-x", Some(7))
        );
        assert_eq!(v.monitor.templates.len(), 3);
        assert_eq!(v.monitor.frame_stride, 2);
        assert_eq!(v.monitor.schedule.every_inference_steps, Some(5));
        assert!(
            v.row_name().starts_with("vlm:")
                && v.row_name().ends_with("video-qa+image-qa+video-qa")
        );
        let v = vlm(&[
            "--vlm-config",
            p,
            "--vlm-model",
            "claude-y",
            "--vlm-every",
            "3",
        ])
        .unwrap()
        .unwrap();
        assert_eq!(v.backend.model, "claude-y");
        assert_eq!(v.monitor.schedule.every_inference_steps, Some(3));
        assert!(vlm(&[]).unwrap().is_none());
        std::fs::write(&path, "[backend]\nbackend = \"anthropic\"\nmodle = \"x\"\n").unwrap();
        let err = format!("{:#}", vlm(&["--vlm-config", p]).err().unwrap());
        assert!(err.contains("vlm.toml") && err.contains("modle"), "{err}");
        let err = format!("{:#}", vlm(&["--vlm", "gemini"]).err().unwrap());
        assert!(err.contains("gemini") && err.contains("openai"), "{err}");
        let err = format!(
            "{:#}",
            vlm(&["--vlm", "openai", "--vlm-templates", "video"])
                .err()
                .unwrap()
        );
        assert!(err.contains("video-qa-goal-images"), "{err}");
    }
}
