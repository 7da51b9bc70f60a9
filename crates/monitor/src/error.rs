//! The error type of `vigil-monitor`.

use std::path::PathBuf;

/// Errors of `vigil-monitor`. Every variant carries the values that caused it.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum MonitorError {
    /// A flat buffer does not have the length its declared shape needs.
    #[error("{what}: expected {expected} values for shape {shape:?}, got {actual}")]
    ShapeMismatch {
        /// What was being read, e.g. "previous batch".
        what: &'static str,
        /// The declared shape, e.g. `[B, h, A]`.
        shape: Vec<usize>,
        /// The number of values the shape needs.
        expected: usize,
        /// The number of values given.
        actual: usize,
    },
    /// A configuration field holds a value it does not allow.
    #[error("invalid config: {field} = {value} ({reason})")]
    InvalidConfig {
        /// The field, e.g. `execution_horizon`.
        field: &'static str,
        /// The offending value, formatted.
        value: String,
        /// What is allowed.
        reason: String,
    },
    /// The miscoverage level `delta` is not in the open interval (0, 1).
    #[error("delta = {delta} must lie in (0, 1)")]
    InvalidDelta {
        /// The offending delta.
        delta: f64,
    },
    /// The conformal threshold is undefined (+infinity): `ceil((M + 1)(1 - delta)) > M`.
    #[error(
        "conformal threshold undefined: {episodes} calibration episodes at delta = {delta} need rank \
         {rank} > {episodes}; use at least {min_episodes} episodes, a larger delta, or the plain rule"
    )]
    TooFewCalibrationEpisodes {
        /// The number of calibration scores `M`.
        episodes: usize,
        /// The miscoverage level.
        delta: f64,
        /// `ceil((M + 1)(1 - delta))`.
        rank: usize,
        /// The smallest `M` for which the threshold is finite at this delta.
        min_episodes: usize,
    },
    /// A list that must not be empty is empty.
    #[error("{what} is empty")]
    Empty {
        /// What is empty, e.g. "calibration scores".
        what: &'static str,
    },
    /// A score is NaN or infinite.
    #[error("{what}[{index}] = {value} is not finite")]
    NonFinite {
        /// Which list holds the value.
        what: &'static str,
        /// Its index.
        index: usize,
        /// The value.
        value: f64,
    },
    /// Two lists that must have the same length do not.
    #[error("{what}: lengths differ ({left} vs {right})")]
    LengthMismatch {
        /// What was compared, e.g. "scores vs labels".
        what: &'static str,
        /// The first length.
        left: usize,
        /// The second length.
        right: usize,
    },
    /// A computation needs both positive (failed) and negative (successful) episodes.
    #[error("{what} needs both classes, got {positives} positives and {negatives} negatives")]
    SingleClass {
        /// The computation, e.g. "ROC curve".
        what: &'static str,
        /// Number of positives (failed episodes).
        positives: usize,
        /// Number of negatives (successful episodes).
        negatives: usize,
    },
    /// Reading or writing a file failed.
    #[error("{}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A JSON file does not parse into the expected structure (serde names the field, line and column).
    #[error("{}", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// The parse error.
        source: serde_json::Error,
    },
    /// A line of a JSON-lines file does not parse.
    #[error("{}:{line}", path.display())]
    JsonLine {
        /// The file.
        path: PathBuf,
        /// The line (1-based).
        line: usize,
        /// The parse error.
        source: serde_json::Error,
    },
    /// The VLM's false alarms on the calibration episodes alone use up the joint budget `delta`.
    #[error(
        "the VLM flags {false_alarms} of {episodes} successful calibration episodes: more than the \
         {allowed} that delta = {delta} allows the combined detector; raise delta, use more \
         calibration episodes, or fix the VLM prompt"
    )]
    VlmExceedsBudget {
        /// Calibration successes the VLM flagged.
        false_alarms: usize,
        /// Calibration episodes.
        episodes: usize,
        /// The most false alarms the rank allows: `M - ceil((M + 1)(1 - delta))`.
        allowed: usize,
        /// The joint delta.
        delta: f64,
    },
    /// A calibration file parses but one of its fields is inconsistent.
    #[error("{}: field `{field}`: {reason}", path.display())]
    InvalidCalibrationFile {
        /// The file.
        path: PathBuf,
        /// The offending field.
        field: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// A calibration's embedded config does not parse as the config the caller asked for.
    #[error("calibration config is not a {expected}")]
    ConfigMismatch {
        /// The expected config type, e.g. "StacConfig".
        expected: &'static str,
        /// The parse error.
        source: serde_json::Error,
    },
    /// A rollout dataset cannot be read.
    #[error("reading the rollout dataset {}", path.display())]
    Data {
        /// The dataset directory.
        path: PathBuf,
        /// The reader's error (it names the file and column).
        source: Box<vigil_data::DataError>,
    },
    /// A rollout dataset lacks what the detectors need, or its shapes disagree.
    #[error("rollout dataset {}: {field}: {reason}", path.display())]
    InvalidRollouts {
        /// The dataset directory.
        path: PathBuf,
        /// The column or metadata field, with the episode where it applies.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// An unknown score-function name.
    #[error("unknown score function {name:?}; known: {known}")]
    UnknownScore {
        /// The name given.
        name: String,
        /// The known names, comma-separated.
        known: String,
    },
    /// A model-based score needs the policy and none was given.
    #[error("score {score} needs the policy (pass --policy DIR)")]
    NeedsPolicy {
        /// The score function.
        score: String,
    },
    /// The policy failed while scoring.
    #[error("score {score}, episode {episode}, step {step}")]
    Model {
        /// The score function.
        score: String,
        /// The episode index.
        episode: usize,
        /// The inference step.
        step: usize,
        /// The policy's error.
        source: vigil_core::BoxError,
    },
    /// A score is registered twice under one name.
    #[error("a score named {name:?} is registered already")]
    DuplicateScore {
        /// The name.
        name: String,
    },
    /// A pool specification `NAME=SPLIT,SPLIT` does not parse or names an unknown split.
    #[error("pool {spec:?}: {reason}")]
    InvalidPool {
        /// The specification given.
        spec: String,
        /// What is wrong with it.
        reason: String,
    },
    /// Scoring one split of an evaluation failed.
    #[error("scoring {split} with {score}")]
    Scoring {
        /// The split.
        split: String,
        /// The score function.
        score: String,
        /// The scorer's error.
        #[source]
        source: Box<MonitorError>,
    },
    /// A joint STAC + VLM calibration is evaluated without the STAC calibration it was made from.
    #[error(
        "the joint calibration of {score} needs the STAC calibration of the same score and config \
         in the evaluation too"
    )]
    JointWithoutStac {
        /// The STAC score of the joint calibration.
        score: String,
    },
    /// Something needs the VLM's verdicts and none were given.
    #[error("{what} needs the VLM it was calibrated with")]
    NeedsVlm {
        /// What needs them, e.g. "a joint calibration".
        what: &'static str,
    },
    /// The caller's frame source failed.
    #[error("rendering the frame of inference step {inference_step}")]
    Frame {
        /// The inference step whose frame was asked for.
        inference_step: usize,
        /// The frame source's error.
        #[source]
        source: vigil_core::BoxError,
    },
    /// The caller's frame source failed for a recorded episode.
    #[error("rendering the frames of {split} episode {episode}")]
    EpisodeFrames {
        /// The split.
        split: String,
        /// The episode index.
        episode: usize,
        /// The frame source's error.
        #[source]
        source: vigil_core::BoxError,
    },
    /// The VLM left queries of a recorded episode unanswered past the patience.
    #[error("{split} episode {episode}: the VLM did not answer within {patience_secs:.0} s")]
    VlmTimeout {
        /// The split.
        split: String,
        /// The episode index.
        episode: usize,
        /// How long it waited, seconds.
        patience_secs: f64,
    },
    /// Writing a plot failed.
    #[error(transparent)]
    Report(#[from] vigil_report::ReportError),
    /// A core error (e.g. a benchmark's baseline script failed).
    #[error(transparent)]
    Core(#[from] vigil_core::Error),
}

/// `Result` with [`MonitorError`].
pub type Result<T, E = MonitorError> = std::result::Result<T, E>;
