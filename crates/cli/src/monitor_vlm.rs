//! The VLM monitor and Sentinel in the CLI: flags, PushT frames (re-rendered from recorded states, or
//! the live environment), and thin wrappers over `vigil_monitor`'s [`vigil_monitor::LiveSentinel`] for
//! `vigil rollout pusht --stac` and `vigil quickstart`.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, bail};
use vigil_envs::pusht::{Pose2, PushTConfig, PushTEnv, Scene, Variation, render};
use vigil_models::{VisionLanguageModel, VlmImage};
use vigil_monitor::{
    Alarm, Detector, EpisodeRecord, FinishedEpisode, Frame, LiveConfig, MonitorStep,
    PromptTemplate, RolloutEpisode, VlmExamples, VlmFileConfig, VlmOverrides, VlmReplay, VlmSetup,
};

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
    /// Query every S seconds of robot time, independent of the time limit (then no fractions unless
    /// --vlm-at is given), and on the final frame: neither the schedule nor the prompt tells the VLM
    /// how much time is left.
    #[arg(long, value_name = "S")]
    pub vlm_every_secs: Option<f64>,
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

/// A configured VLM ([`VlmSetup`]) and where to record its queries.
pub struct Vlm {
    /// The backend, monitor settings, examples and frame size.
    pub setup: VlmSetup,
    record: Option<PathBuf>,
}

impl Vlm {
    /// From the flags; `None` without `--vlm` and `--vlm-config`.
    pub fn from_args(args: &VlmArgs) -> anyhow::Result<Option<Self>> {
        if args.vlm.is_none() && args.vlm_config.is_none() {
            return Ok(None);
        }
        let file: VlmFileConfig = match &args.vlm_config {
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("reading {}", path.display()))?;
                toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?
            }
            None => VlmFileConfig::default(),
        };
        let (backend, monitor) = overrides(args)?.apply(file);
        monitor.validate().context("VLM monitor settings")?;
        let model: Arc<dyn VisionLanguageModel> =
            Arc::from(vigil_models::connect(&backend).context("VLM backend settings")?);
        let examples = match &args.vlm_examples {
            Some(dir) => examples(dir, args.vlm_frame_px)
                .with_context(|| format!("--vlm-examples {}", dir.display()))?,
            None => VlmExamples::default(),
        };
        let (frame_px, record) = (args.vlm_frame_px, args.vlm_record.clone());
        let setup = VlmSetup {
            model,
            backend,
            monitor,
            examples,
            frame_px,
        };
        Ok(Some(Self { setup, record }))
    }

    /// The VLM over the recorded episodes of `split` ([`VlmSetup::replay`]), with a progress bar; warns
    /// about faults and writes the records when asked.
    pub fn run(&self, split: &str, episodes: &[&RolloutEpisode]) -> anyhow::Result<VlmReplay> {
        let px = self.setup.frame_px;
        let bar = crate::util::progress(episodes.len() as u64, &format!("VLM on {split}"));
        let replay = (self.setup).replay(split, episodes, |ep| frames(ep, px), || bar.inc(1))?;
        bar.finish_and_clear();
        if replay.faults > 0 || replay.skipped_queries > 0 {
            eprintln!(
                "warning: VLM on {split}: {} faulty answers (unparseable or errors), {} skipped \
                 queries; see the records for each",
                replay.faults, replay.skipped_queries
            );
        }
        if let Some(dir) = &self.record {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            vigil_monitor::vlm::write_records(
                &dir.join(format!("{split}.jsonl")),
                &replay.verdicts,
            )?;
        }
        Ok(replay)
    }
}

/// What the flags change in the configuration file's settings.
fn overrides(args: &VlmArgs) -> anyhow::Result<VlmOverrides> {
    let backend = args
        .vlm
        .as_ref()
        .map(|name| name.parse().with_context(|| format!("--vlm {name}")));
    let template =
        |n: &String| PromptTemplate::from_name(n).with_context(|| format!("--vlm-templates {n}"));
    Ok(VlmOverrides {
        backend: backend.transpose()?,
        base_url: args.vlm_base_url.clone(),
        model: args.vlm_model.clone(),
        max_requests: args.vlm_max_requests,
        timeout_secs: args.vlm_timeout_secs,
        templates: args
            .vlm_templates
            .as_ref()
            .map(|t| t.iter().map(template).collect())
            .transpose()?,
        every_inference_steps: args.vlm_every,
        every_secs: args.vlm_every_secs,
        at_fractions: args.vlm_at.clone(),
        end_query: args.vlm_no_end.then_some(false),
        frame_stride: args.vlm_frame_stride,
        unparseable_as_failure: args.vlm_unparseable_as_failure,
    })
}

/// Re-renders an episode's frames from its recorded `observation.state` (agent x, y, block x, y,
/// angle) with the T's shape and goal of its variation and seed; the recording's control period
/// times the environment step is the frame's time.
pub fn frames(ep: &RolloutEpisode, px: u32) -> anyhow::Result<Vec<Frame>> {
    let what = || format!("{} episode {}", ep.dataset.display(), ep.index);
    if ep.state_dim != 5 {
        bail!(
            "{}: the VLM monitor needs `observation.state` [5] (PushT rollouts), found {} values",
            what(),
            ep.state_dim
        );
    }
    let Some(seed) = ep.seed else {
        bail!(
            "{}: no `seed` in the episode metadata (needed for the variation's shape and goal)",
            what()
        );
    };
    let params = Variation::from_name(&ep.variation)
        .with_context(what)?
        .sample(seed);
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
            Ok(Frame {
                inference_step: t,
                env_step: ep.env_steps[t],
                elapsed_secs: ep.env_steps[t] as f64 * ep.control_period_secs,
                image: VlmImage::png(render(&scene, px).to_png()?),
            })
        })
        .collect()
}

/// The ensemble variants' examples from the successful episodes in `dir` ([`VlmExamples`]).
fn examples(dir: &Path, px: u32) -> anyhow::Result<VlmExamples> {
    let episodes = vigil_monitor::read_rollouts(dir)?;
    Ok(VlmExamples::from_episodes(&episodes, |ep| frames(ep, px))?)
}

/// `vigil rollout pusht --stac CAL [--vlm ..]`: Sentinel live in the rollout loop.
pub struct LiveSentinel {
    inner: vigil_monitor::LiveSentinel,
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
        let vlm = Vlm::from_args(vlm)?.map(|v| v.setup);
        // The variations change the scene, not the control rate.
        let config = LiveConfig {
            stop_on_alarm,
            control_period_secs: PushTConfig::default().control_period_secs(),
        };
        let inner = match (stac, joint, vlm) {
            (_, Some(joint), None) => {
                bail!(
                    "--joint {} needs the VLM it was calibrated with (--vlm)",
                    joint.display()
                )
            }
            (_, Some(joint), Some(vlm)) => vigil_monitor::LiveSentinel::joint(
                vigil_monitor::JointCalibration::load(joint)?,
                vlm,
                config,
            )?,
            (Some(stac), None, vlm) => vigil_monitor::LiveSentinel::new(
                vigil_monitor::Calibration::load(stac)?,
                vlm,
                config,
            )?,
            (None, None, Some(_)) => {
                bail!("live monitoring runs STAC OR the VLM: pass a STAC calibration with --stac")
            }
            (None, None, None) => return Ok(None),
        };
        if batch == 0 {
            bail!("live STAC needs sampled chunks: pass --batch B (e.g. 64)");
        }
        Ok(Some(Self { inner }))
    }

    /// The library's live Sentinel.
    pub fn inner(&self) -> &vigil_monitor::LiveSentinel {
        &self.inner
    }

    /// A fresh monitor for one episode.
    pub fn episode(&self, seed: u64) -> anyhow::Result<EpisodeMonitor> {
        Ok(EpisodeMonitor {
            inner: self.inner.episode(seed)?,
            frame_px: self.inner.vlm().map_or(256, |v| v.frame_px),
        })
    }

    /// What the records depend on.
    pub fn describe(&self) -> serde_json::Value {
        self.inner.describe()
    }
}

/// Sentinel over one live PushT episode, fed by the rollout's observer.
pub struct EpisodeMonitor {
    inner: vigil_monitor::EpisodeMonitor,
    frame_px: u32,
}

impl EpisodeMonitor {
    /// One inference step ([`vigil_monitor::EpisodeMonitor::observe`]), the VLM's frame rendered from
    /// `env`.
    pub fn step(
        &mut self,
        env_step: usize,
        samples: &[f32],
        batch: usize,
        env: &PushTEnv,
    ) -> MonitorStep {
        let px = self.frame_px;
        self.inner.observe(env_step, samples, batch, || {
            env.render(px, false).to_png().map(VlmImage::png)
        })
    }

    /// One inference step; prints the episode's first alarm; returns whether the episode goes on
    /// (false after an alarm with `--stop-on-alarm`, or on an error).
    pub fn observe(
        &mut self,
        env_step: usize,
        samples: &[f32],
        batch: usize,
        env: &PushTEnv,
    ) -> bool {
        let step = self.step(env_step, samples, batch, env);
        if let Some(notice) = step.new_alarm {
            report_alarm(self.inner.seed(), notice.alarm, notice.env_step);
        }
        step.keep_going
    }

    /// Ends the episode (the VLM's last query and its outstanding answers) and returns it.
    pub fn finish_record(self, index: usize, success: bool) -> anyhow::Result<FinishedEpisode> {
        let seed = self.inner.seed();
        self.inner
            .finish(index, success)
            .with_context(|| format!("Sentinel in episode {index} (seed {seed})"))
    }

    /// Ends the episode, prints an alarm its last verdicts raised, and returns its record (a line of
    /// `meta/sentinel.jsonl`).
    pub fn finish(self, index: usize, success: bool) -> anyhow::Result<EpisodeRecord> {
        let seed = self.inner.seed();
        let done = self.finish_record(index, success)?;
        if let Some(notice) = done.late_alarm {
            report_alarm(seed, notice.alarm, notice.env_step);
        }
        Ok(done.record)
    }
}

fn report_alarm(seed: u64, alarm: Alarm, env_step: usize) {
    let detector = match alarm.detector {
        Detector::Stac => "STAC",
        Detector::Vlm => "VLM",
    };
    eprintln!(
        "seed {seed}: {detector} ALARM at inference step {} (env step {env_step})",
        alarm.inference_step
    );
}
