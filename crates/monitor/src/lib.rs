//! Runtime failure detection for diffusion policies: STAC, its conformal calibration, a streaming
//! detector and offline metrics.
//!
//! # Brief overview
//! - [`StacConfig`] describes the chunks (`h`, `k`, `A`, kept dims) and the [`Statistic`]: `stac-mmd`
//!   (RBF MMD, bandwidth [`MmdBandwidth`]), `stac-fkl` / `stac-rkl` (Gaussian KDE KL in either direction,
//!   bandwidth [`KdeBandwidth`]). The [`stac`] module docs define each one exactly.
//! - [`StacScorer`] computes the distance between the overlapping parts of two consecutive `[B, h, A]`
//!   batches of sampled chunks, reusing its buffers so that a control loop allocates nothing per step.
//! - [`Calibration`] turns the cumulative scores of successful calibration episodes into a threshold
//!   (by default a constant one on each episode's maximum, [`QuantileRule::Conformal`], which bounds
//!   the false-positive rate by `delta`), and saves/loads it as JSON with the series it came from.
//!   [`CalibrationOptions`] choose the statistic, the quantile rule, a cut-off and a
//!   [`ThresholdRule`]: constant, per step, or a split-conformal band over time ([`threshold`](mod@threshold)).
//! - [`fpr`] tests the false-positive guarantee on fresh episodes: disjoint calibration sets from
//!   their own rollouts, each on a large held-out set of successes, against the theory's Beta law.
//! - [`sweep`] re-derives calibrations at cut-offs `T` (only the first `T` inference steps count) and
//!   evaluates them: detection metrics against `T`, with episode length taken out.
//! - [`StacDetector`] is the push-model runtime detector: [`StacDetector::observe`] takes each step's batch
//!   and returns a [`Verdict`] (score, running sum, latched alarm). [`ScoreDetector`] does the same for
//!   any score of the registry from a [`StepInput`] (samples, executed chunk, observation window),
//!   step for step equal to the offline [`Scorer`]. [`cumulative_scores`] and
//!   [`first_exceedance`] are the offline equivalents.
//! - [`evaluate`] computes [`Metrics`] (TP/TN/FP/FN, rates, balanced accuracy, F1, AUROC, detection
//!   times) over labelled episodes ([`EpisodeScores`]); [`roc_curve`] gives the curve to plot.
//! - [`ScoreKind`] names every built-in score function of the evaluation (STAC and the baselines:
//!   output variance, temporal min, DDPM loss, reconstruction, embedding Mahalanobis, elapsed time);
//!   [`Scorer`] computes their per-step and cumulative scores over [`RolloutEpisode`]s read by
//!   [`read_rollouts`], and calibrates them ([`Scorer::calibrate`]). The model-based ones use the policy
//!   through [`vigil_core::DiffusionScoring`].
//! - A score is a plug-in: a [`StepScore`] (name, columns it reads, per-step value, sign, calibration
//!   statistic, report group) registered in a [`ScoreRegistry`]; the built-in scores register the same
//!   way ([`ScoreRegistry::builtin`]), and `examples/endpoint_spread.rs` adds one from outside the crate.
//! - [`eval`] evaluates calibrations on test [`eval::Split`]s, per split and per pool of splits, with
//!   the VLM and Sentinel rows: [`eval::Evaluator`] gives an [`eval::EvalReport`] (the
//!   `vigil monitor eval --json` output); [`report`] prints it as markdown and writes its plots.
//! - [`VlmMonitor`] ([`vlm`]) is the VLM task-progress monitor: the thesis's prompt templates
//!   ([`PromptTemplate`]), chain-of-thought answers parsed into ok / failure / unparseable
//!   ([`parse_assessment`]), prompt ensembles by majority vote, its own schedule ([`VlmSchedule`]) and
//!   worker threads, so the control loop never waits on the network. Backends are
//!   [`vigil_models::VisionLanguageModel`]s.
//! - [`Sentinel`] ([`sentinel`]) runs STAC OR the VLM in one loop; [`JointCalibration`] calibrates the
//!   combination with one conformal quantile so that its false-positive rate stays below `delta`.
//!   [`LiveSentinel`] and [`EpisodeMonitor`] run it beside any environment's control loop (frames from a
//!   caller's closure, the control period from its config) and record each episode
//!   ([`EpisodeRecord`]); [`VlmSetup::replay`] runs the VLM over recorded episodes.
//! - [`bench_stac`] times the scorer for the CLI; [`MonitorError`] is the crate's one error type.
//!
//! The modules' docs hold the exact definitions: [`stac`] (overlap, statistics, bandwidths, KL directions),
//! [`calibration`] (the quantile rules), [`detector`] (steps and the running sum) and [`metrics`].
//!
//! ```
//! use vigil_monitor::{Calibration, QuantileRule, StacConfig, StacDetector, StacScorer};
//!
//! // Two batches of B = 4 chunks, h = 16, A = 2 ([B, h, A] row-major): straight lines that `curr`
//! // continues from where `prev` is after k = 8 steps.
//! let config = StacConfig::default();
//! let line = |b: usize, t0: usize| -> Vec<f32> {
//!     (0..16).flat_map(|t| [(t0 + t) as f32 * 3.0 + b as f32, 100.0 + b as f32]).collect()
//! };
//! let prev: Vec<f32> = (0..4).flat_map(|b| line(b, 0)).collect();
//! let curr: Vec<f32> = (0..4).flat_map(|b| line(b, 8)).collect();
//! let mut scorer = StacScorer::new(config.clone())?;
//! let consistent = scorer.distance(&prev, 4, &curr, 4)?;
//! assert!(consistent < 1e-9); // the overlaps coincide
//!
//! // Calibrate on the final scores of 40 successful episodes, then monitor a new episode.
//! let scores: Vec<f64> = (0..40).map(|i| 0.5 + 0.01 * f64::from(i)).collect();
//! let calibration = Calibration::stac(&config, scores, 0.05, QuantileRule::Conformal)?;
//! assert_eq!(calibration.threshold, 0.5 + 0.01 * 38.0); // ceil(41 * 0.95) = 39th smallest
//! let mut detector = StacDetector::new(&calibration)?;
//! assert_eq!(detector.observe(&prev, 4)?.score, None); // first step: nothing to compare with
//! let verdict = detector.observe(&curr, 4)?;
//! assert!(!verdict.alarm && verdict.cumulative < 1e-9);
//! # Ok::<(), vigil_monitor::MonitorError>(())
//! ```
#![warn(missing_docs)]

pub mod bench;
pub mod calibration;
pub mod detector;
mod error;
pub mod eval;
pub mod fpr;
mod linalg;
pub mod metrics;
pub mod report;
pub mod rollouts;
pub mod scores;
pub mod sentinel;
pub mod stac;
pub mod sweep;
pub mod threshold;
pub mod vlm;

pub use bench::{BenchReport, StatTiming, bench_stac, bench_statistics};
pub use calibration::{
    Calibration, CalibrationOptions, QuantileRule, SplitCheck, conformal_rank, split_check,
    threshold,
};
pub use detector::{
    ChunkShape, ScoreDetector, StacDetector, StepInput, Verdict, cumulative_scores,
    first_exceedance,
};
pub use error::{MonitorError, Result};
pub use metrics::{EpisodeScores, Metrics, auroc, evaluate, roc_curve};
pub use rollouts::{RolloutEpisode, read_rollouts};
pub use scores::{
    EpisodeStatistic, FittedScore, Gaussian, ScoreConfig, ScoreContext, ScoreGroup, ScoreKind,
    ScoreRegistry, Scorer, StepScore, running_sum,
};
pub use sentinel::{
    Alarm, AlarmNotice, Detector, EpisodeMonitor, EpisodeRecord, FinishedEpisode, JointCalibration,
    LiveConfig, LiveSentinel, MonitorStep, Sentinel, SentinelVerdict, VlmExamples, VlmFileConfig,
    VlmOverrides, VlmReplay, VlmSetup, alarm_episode, alarm_series, combine_alarms,
};
pub use stac::{KdeBandwidth, MmdBandwidth, StacConfig, StacScorer, Statistic, stac_distance};
pub use threshold::{ThresholdRule, TimeVarying};
pub use vlm::{
    Assessment, Frame, Outcome, PromptAnswer, PromptTemplate, TaskSpec, VlmMonitor,
    VlmMonitorConfig, VlmSchedule, VlmVerdict, parse_assessment,
};
