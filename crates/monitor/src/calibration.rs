//! Conformal calibration of the detection threshold from successful calibration episodes.
//!
//! Given the final cumulative scores `eta^1..eta^M` of `M` successful calibration episodes and a
//! miscoverage level `delta`:
//!
//! - [`QuantileRule::Conformal`] (the default) takes the `r`-th smallest score (1-indexed) with
//!   `r = ceil((M + 1)(1 - delta))`. For a test episode exchangeable with the calibration episodes this
//!   gives `P(eta_test > threshold) <= delta` (split conformal prediction; the thesis's Proposition on
//!   STAC's FPR). When `r > M` the threshold is `+infinity` (never alarm): rather than storing an infinite
//!   threshold (which JSON cannot hold) this is reported as
//!   [`MonitorError::TooFewCalibrationEpisodes`], naming the smallest `M` that works. `r` is computed with
//!   a relative tolerance of `1e-12` so that an exact integer such as `20 * 0.95` is not rounded up by
//!   floating-point error.
//! - [`QuantileRule::Plain`] is `numpy.quantile(scores, 1 - delta)` with linear interpolation, the
//!   reference code's rule. It lacks the finite-sample correction, so its FPR exceeds `delta` on average
//!   (for `M = 50`, `delta = 0.05` the expected FPR is about 0.068).
//!
//! Which per-episode number is thresholded is an [`EpisodeStatistic`]: by default the maximum of the
//! cumulative score over the episode (`max_t eta_t`). An episode alarms when `eta_t` exceeds the
//! threshold at any step, so the maximum is the statistic the guarantee is about; for a score that can
//! be negative (the KDE-KL statistics' in-sample estimates) the final value is not the maximum and
//! calibrating on it would break the proof. The final value stays available
//! ([`EpisodeStatistic::FinalCumulative`], the reference code's rule).
//!
//! The threshold may also vary with the inference step ([`ThresholdRule`], [`crate::threshold`](mod@crate::threshold)):
//! per step (a per-step guarantee only) or a split-conformal band (an episode-level guarantee).
//! [`Calibration::from_series`] takes every calibration episode's cumulative series and a
//! [`CalibrationOptions`]; the file keeps the series, so it can be re-derived (at a cut-off, under
//! another rule) without rescoring.
//!
//! A [`Calibration`] stores the result with everything needed to reproduce it, as JSON.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::scores::EpisodeStatistic;
use crate::threshold::{ThresholdRule, TimeVarying};
use crate::{MonitorError, Result, StacConfig};

/// How a calibration turns the calibration episodes' cumulative series into a threshold.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CalibrationOptions {
    /// The miscoverage level `delta` (default 0.05).
    pub delta: f64,
    /// The quantile rule (default conformal).
    pub quantile: QuantileRule,
    /// Constant, per-step or band threshold (default constant).
    pub threshold: ThresholdRule,
    /// The per-episode statistic a constant threshold is the quantile of (default the maximum of the
    /// cumulative score).
    pub statistic: EpisodeStatistic,
    /// Only the first this many inference steps of each episode count (default: all).
    pub cutoff: Option<usize>,
    /// The band's scale floor as a fraction of its mean scale (default
    /// [`SCALE_FLOOR`](crate::threshold::SCALE_FLOOR), 0.1); used by the band only.
    pub band_floor: f64,
}

impl Default for CalibrationOptions {
    fn default() -> Self {
        Self {
            delta: 0.05,
            quantile: QuantileRule::Conformal,
            threshold: ThresholdRule::Constant,
            statistic: EpisodeStatistic::MaxCumulative,
            cutoff: None,
            band_floor: crate::threshold::SCALE_FLOOR,
        }
    }
}

impl CalibrationOptions {
    /// The options at level `delta` with quantile rule `rule`, the rest default.
    pub fn new(delta: f64, rule: QuantileRule) -> Self {
        Self {
            delta,
            quantile: rule,
            ..Self::default()
        }
    }
}

/// The first `cutoff` entries of `series` (all for `None`).
pub fn cut(series: &[f64], cutoff: Option<usize>) -> &[f64] {
    &series[..cutoff.map_or(series.len(), |c| c.min(series.len()))]
}

/// How the threshold is taken from the calibration scores.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum QuantileRule {
    /// The `ceil((M + 1)(1 - delta))`-th smallest score: FPR `<= delta` (the default).
    #[default]
    Conformal,
    /// `numpy.quantile(scores, 1 - delta)`, linear interpolation (the reference code's rule).
    Plain,
}

/// `ceil((M + 1)(1 - delta))`, the 1-indexed rank of the conformal threshold (may exceed `M`).
///
/// # Errors
/// [`MonitorError::InvalidDelta`] unless `0 < delta < 1`.
pub fn conformal_rank(episodes: usize, delta: f64) -> Result<usize> {
    check_delta(delta)?;
    let x = (episodes + 1) as f64 * (1.0 - delta);
    Ok((x - 1e-12 * x).ceil() as usize)
}

/// The threshold of `scores` (any order) at level `delta` under `rule` (see the [module docs](crate::calibration)).
///
/// # Errors
/// [`MonitorError::InvalidDelta`], [`MonitorError::Empty`], [`MonitorError::NonFinite`], and for the
/// conformal rule [`MonitorError::TooFewCalibrationEpisodes`] when the threshold would be `+infinity`.
pub fn threshold(scores: &[f64], delta: f64, rule: QuantileRule) -> Result<f64> {
    check_delta(delta)?;
    check_scores("calibration scores", scores)?;
    let mut sorted = scores.to_vec();
    sorted.sort_by(f64::total_cmp);
    let m = sorted.len();
    match rule {
        QuantileRule::Conformal => {
            let rank = conformal_rank(m, delta)?;
            if rank > m {
                // Smallest M with ceil((M + 1)(1 - delta)) <= M, i.e. M >= (1 - delta) / delta; the
                // estimate is checked against `conformal_rank` itself (same rounding) around it.
                let estimate = ((1.0 - delta) / delta).ceil() as usize;
                let min_episodes = (estimate.saturating_sub(2).max(1)..=estimate + 2)
                    .find(|&mm| conformal_rank(mm, delta).is_ok_and(|r| r <= mm))
                    .unwrap_or(estimate);
                return Err(MonitorError::TooFewCalibrationEpisodes {
                    episodes: m,
                    delta,
                    rank,
                    min_episodes,
                });
            }
            Ok(sorted[rank.max(1) - 1])
        }
        QuantileRule::Plain => Ok(numpy_quantile_sorted(&sorted, 1.0 - delta)),
    }
}

/// `numpy.quantile(sorted, q)` with the default linear method, for sorted nonempty input.
pub(crate) fn numpy_quantile_sorted(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = (lo + 1).min(sorted.len() - 1);
    let t = pos - lo as f64;
    let (a, b) = (sorted[lo], sorted[hi]);
    // numpy's _lerp: a + t (b - a), evaluated from the nearer end.
    if t >= 0.5 {
        b - (b - a) * (1.0 - t)
    } else {
        a + (b - a) * t
    }
}

fn check_delta(delta: f64) -> Result<()> {
    if delta > 0.0 && delta < 1.0 {
        Ok(())
    } else {
        Err(MonitorError::InvalidDelta { delta })
    }
}

pub(crate) fn check_scores(what: &'static str, scores: &[f64]) -> Result<()> {
    if scores.is_empty() {
        return Err(MonitorError::Empty { what });
    }
    if let Some((index, &value)) = scores.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(MonitorError::NonFinite { what, index, value });
    }
    Ok(())
}

/// Reads a JSON file into `T`.
///
/// # Errors
/// [`MonitorError::Io`] or [`MonitorError::Json`] naming the file.
pub(crate) fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|source| MonitorError::Io {
        path: path.to_owned(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|source| MonitorError::Json {
        path: path.to_owned(),
        source,
    })
}

/// A calibrated threshold with its provenance, saved as JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    /// The file format version, [`Calibration::FORMAT_VERSION`].
    pub format_version: u32,
    /// The score's name, e.g. `stac-mmd`.
    pub score_name: String,
    /// The config that produced the scores (a [`StacConfig`] for STAC scores).
    pub config: serde_json::Value,
    /// The miscoverage level `delta`.
    pub delta: f64,
    /// The quantile rule.
    pub rule: QuantileRule,
    /// The number of calibration episodes `M`.
    pub episodes: usize,
    /// The threshold: alarm when the cumulative score exceeds it (strictly).
    pub threshold: f64,
    /// The scores the threshold is the quantile of, in the order given: each calibration episode's
    /// statistic ([`Calibration::statistic`]) for a constant threshold, its largest margin for the
    /// per-step rule, the second half's normalised maxima for the band ([`crate::threshold`](mod@crate::threshold)).
    pub scores: Vec<f64>,
    /// The per-episode statistic of a constant threshold (absent in version-1 files, which calibrated
    /// on the final cumulative score of nonnegative scores and the maximum of others).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub statistic: Option<EpisodeStatistic>,
    /// Constant, per-step or band (absent: constant).
    #[serde(default)]
    pub threshold_rule: ThresholdRule,
    /// Only the first this many inference steps counted (absent: all).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cutoff: Option<usize>,
    /// The band's scale floor, a fraction of its mean scale (band only; absent: the default
    /// [`SCALE_FLOOR`](crate::threshold::SCALE_FLOOR), which every earlier band file used).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub band_floor: Option<f64>,
    /// The fitted time-varying threshold (per step or band); `threshold` is then the threshold on its
    /// margins.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub time_varying: Option<TimeVarying>,
    /// Every calibration episode's cumulative series, whole (absent in version-1 files): what the
    /// threshold is re-derived from at load, and what a cut-off sweep recalibrates from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub series: Option<Vec<Vec<f64>>>,
}

impl Calibration {
    /// The format version this crate writes (it reads 1 and 2).
    pub const FORMAT_VERSION: u32 = 2;

    /// Calibrates from every successful calibration episode's cumulative series under `options`.
    ///
    /// # Errors
    /// As [`threshold`] and the time-varying fits ([`crate::threshold`](mod@crate::threshold)); [`MonitorError::Empty`] for an
    /// empty series.
    pub fn from_series(
        score_name: impl Into<String>,
        config: serde_json::Value,
        series: Vec<Vec<f64>>,
        options: &CalibrationOptions,
    ) -> Result<Self> {
        let cuts: Vec<Vec<f64>> = series
            .iter()
            .map(|s| cut(s, options.cutoff).to_vec())
            .collect();
        let (threshold, scores, time_varying) = match options.threshold {
            ThresholdRule::Constant => {
                let scores: Vec<f64> = cuts.iter().map(|c| options.statistic.of(c)).collect();
                (
                    threshold(&scores, options.delta, options.quantile)?,
                    scores,
                    None,
                )
            }
            rule => {
                let f = TimeVarying::fit(
                    rule,
                    &cuts,
                    options.delta,
                    options.quantile,
                    options.band_floor,
                )?;
                (f.margin_threshold, f.scores, Some(f.time_varying))
            }
        };
        Ok(Self {
            format_version: Self::FORMAT_VERSION,
            score_name: score_name.into(),
            config,
            delta: options.delta,
            rule: options.quantile,
            episodes: series.len(),
            threshold,
            scores,
            statistic: Some(options.statistic),
            threshold_rule: options.threshold,
            cutoff: options.cutoff,
            band_floor: (options.threshold == ThresholdRule::Band).then_some(options.band_floor),
            time_varying,
            series: Some(series),
        })
    }

    /// The options this calibration was made with (version-1 files: the stored rule and delta, the
    /// final cumulative score).
    pub fn options(&self) -> CalibrationOptions {
        CalibrationOptions {
            delta: self.delta,
            quantile: self.rule,
            threshold: self.threshold_rule,
            statistic: self.statistic.unwrap_or(EpisodeStatistic::FinalCumulative),
            cutoff: self.cutoff,
            band_floor: self.band_floor.unwrap_or(crate::threshold::SCALE_FLOOR),
        }
    }

    /// The same calibration re-derived from its stored series under `options` (another cut-off, rule or
    /// statistic).
    ///
    /// # Errors
    /// [`MonitorError::InvalidCalibrationFile`] (field `series`) for a version-1 file without series; as
    /// [`Calibration::from_series`].
    pub fn recalibrate(&self, options: &CalibrationOptions) -> Result<Self> {
        let series = self
            .series
            .clone()
            .ok_or_else(|| MonitorError::InvalidCalibrationFile {
                path: PathBuf::from(&self.score_name),
                field: "series",
                reason: "a version-1 calibration keeps no series: calibrate again".to_owned(),
            })?;
        Self::from_series(
            self.score_name.clone(),
            self.config.clone(),
            series,
            options,
        )
    }

    /// The threshold on the cumulative score at inference step `t`.
    pub fn threshold_at(&self, t: usize) -> f64 {
        self.time_varying
            .as_ref()
            .map_or(self.threshold, |tv| tv.threshold_at(t))
    }

    /// What [`Calibration::threshold`] is compared with at each step of a cumulative series: the series
    /// itself for a constant threshold, the margins of a time-varying one ([`TimeVarying::margins`]).
    /// Cut at [`Calibration::cutoff`].
    pub fn margins(&self, cumulative: &[f64]) -> Vec<f64> {
        let c = cut(cumulative, self.cutoff);
        match &self.time_varying {
            Some(tv) => tv.margins(c),
            None => c.to_vec(),
        }
    }

    /// The first inference step at which a cumulative series alarms under this calibration.
    pub fn first_alarm(&self, cumulative: &[f64]) -> Option<usize> {
        crate::first_exceedance(&self.margins(cumulative), self.threshold)
    }

    /// Calibrates a threshold from `scores` for a score of any kind.
    ///
    /// # Errors
    /// As [`threshold`].
    pub fn from_scores(
        score_name: impl Into<String>,
        config: serde_json::Value,
        scores: Vec<f64>,
        delta: f64,
        rule: QuantileRule,
    ) -> Result<Self> {
        let threshold = threshold(&scores, delta, rule)?;
        Ok(Self {
            format_version: Self::FORMAT_VERSION,
            score_name: score_name.into(),
            config,
            delta,
            rule,
            episodes: scores.len(),
            threshold,
            scores,
            statistic: None,
            threshold_rule: ThresholdRule::Constant,
            cutoff: None,
            band_floor: None,
            time_varying: None,
            series: None,
        })
    }

    /// Calibrates a STAC threshold; the score name is the statistic's name and the config is stored.
    ///
    /// # Errors
    /// [`MonitorError::InvalidConfig`] for an invalid config, otherwise as [`threshold`].
    pub fn stac(
        config: &StacConfig,
        scores: Vec<f64>,
        delta: f64,
        rule: QuantileRule,
    ) -> Result<Self> {
        config.validate()?;
        let value = serde_json::to_value(config).expect("StacConfig serialises");
        Self::from_scores(config.statistic.name(), value, scores, delta, rule)
    }

    /// The stored config as a [`StacConfig`]: either the config itself ([`Calibration::stac`]) or the
    /// resolved STAC config of a [`crate::FittedScore`] ([`crate::Scorer::calibrate`]).
    ///
    /// # Errors
    /// [`MonitorError::ConfigMismatch`] when the config is not a STAC config.
    pub fn stac_config(&self) -> Result<StacConfig> {
        if let Ok(config) = serde_json::from_value::<StacConfig>(self.config.clone()) {
            return Ok(config);
        }
        // A file from `vigil monitor calibrate` holds a `FittedScore` with the resolved STAC config.
        let fitted: crate::scores::FittedScore = serde_json::from_value(self.config.clone())
            .map_err(|source| MonitorError::ConfigMismatch {
                expected: "StacConfig",
                source,
            })?;
        fitted.stac.ok_or_else(|| MonitorError::ConfigMismatch {
            expected: "StacConfig",
            source: serde::de::Error::custom(format!(
                "score {} is not a STAC statistic",
                self.score_name
            )),
        })
    }

    /// Writes the calibration as pretty JSON, atomically (the old file or the complete new one).
    ///
    /// # Errors
    /// [`MonitorError::Io`] naming the file.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        let mut bytes = serde_json::to_vec_pretty(self).expect("Calibration serialises");
        bytes.push(b'\n');
        vigil_core::fs::write_atomic(path, &bytes).map_err(|source| MonitorError::Io {
            path: path.to_owned(),
            source,
        })
    }

    /// Reads a calibration written by [`Calibration::save`] and checks it.
    ///
    /// # Errors
    /// [`MonitorError::Io`] or [`MonitorError::Json`] (whose message names the field, line and column)
    /// naming the file; [`MonitorError::InvalidCalibrationFile`] naming the file and the field when the
    /// version is unknown, `episodes` differs from the number of scores, a score or `delta` is invalid, or
    /// the stored threshold differs from the one the scores, delta and rule give.
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let cal: Self = read_json(path)?;
        cal.check(path)?;
        Ok(cal)
    }

    fn check(&self, path: &Path) -> Result<()> {
        let invalid = |field, reason: String| MonitorError::InvalidCalibrationFile {
            path: PathBuf::from(path),
            field,
            reason,
        };
        if !(1..=Self::FORMAT_VERSION).contains(&self.format_version) {
            return Err(invalid(
                "format_version",
                format!(
                    "version {} is not supported (this build reads 1 to {})",
                    self.format_version,
                    Self::FORMAT_VERSION
                ),
            ));
        }
        if let Some(series) = &self.series {
            if self.episodes != series.len() {
                return Err(invalid(
                    "episodes",
                    format!("{} but {} series are stored", self.episodes, series.len()),
                ));
            }
            let again = self.recalibrate(&self.options()).map_err(|e| {
                let field = match e {
                    MonitorError::InvalidDelta { .. }
                    | MonitorError::TooFewCalibrationEpisodes { .. } => "delta",
                    _ => "series",
                };
                invalid(field, e.to_string())
            })?;
            if again.threshold.to_bits() != self.threshold.to_bits() {
                return Err(invalid(
                    "threshold",
                    format!(
                        "{} but the series, delta and rules give {}",
                        self.threshold, again.threshold
                    ),
                ));
            }
            if again.time_varying != self.time_varying || again.scores != self.scores {
                return Err(invalid(
                    "time_varying",
                    "the stored scores or time-varying threshold differ from what the series give"
                        .to_owned(),
                ));
            }
            return Ok(());
        }
        if self.time_varying.is_some() || self.threshold_rule != ThresholdRule::Constant {
            return Err(invalid(
                "series",
                "a time-varying threshold needs the series it was fitted on".to_owned(),
            ));
        }
        if self.episodes != self.scores.len() {
            return Err(invalid(
                "episodes",
                format!(
                    "{} but {} scores are stored",
                    self.episodes,
                    self.scores.len()
                ),
            ));
        }
        let recomputed = threshold(&self.scores, self.delta, self.rule).map_err(|e| {
            let field = match e {
                MonitorError::InvalidDelta { .. }
                | MonitorError::TooFewCalibrationEpisodes { .. } => "delta",
                _ => "scores",
            };
            invalid(field, e.to_string())
        })?;
        if recomputed.to_bits() != self.threshold.to_bits() {
            return Err(invalid(
                "threshold",
                format!(
                    "{} but the scores, delta and rule give {recomputed}",
                    self.threshold
                ),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conformal_rank_and_threshold() {
        assert_eq!(conformal_rank(50, 0.05).unwrap(), 49); // ceil(51 * 0.95) = ceil(48.45)
        assert_eq!(conformal_rank(19, 0.05).unwrap(), 19); // 20 * 0.95 = 19 exactly, not 20
        let scores: Vec<f64> = (1..=50).rev().map(f64::from).collect();
        assert_eq!(
            threshold(&scores, 0.05, QuantileRule::Conformal).unwrap(),
            49.0
        );
    }

    #[test]
    fn conformal_threshold_is_undefined_for_small_m() {
        let scores: Vec<f64> = (1..=10).map(f64::from).collect();
        match threshold(&scores, 0.05, QuantileRule::Conformal) {
            Err(MonitorError::TooFewCalibrationEpisodes {
                episodes: 10,
                rank: 11,
                min_episodes: 19,
                ..
            }) => {}
            other => panic!("{other:?}"),
        }
        // The plain rule is defined: numpy.quantile(1..=10, 0.95) = 9.55.
        let plain = threshold(&scores, 0.05, QuantileRule::Plain).unwrap();
        assert!((plain - 9.55).abs() < 1e-12, "{plain}");
    }

    #[test]
    fn plain_rule_matches_numpy_quantile() {
        // numpy.quantile([3, 1, 4, 1.5, 9], 0.9) = 7.0; numpy.quantile(..., 0.95) = 8.0;
        // numpy.quantile([2.5], 0.95) = 2.5; numpy.quantile([0.1, 0.7, 0.2, 0.4], 0.95) = 0.655.
        let s = [3.0, 1.0, 4.0, 1.5, 9.0];
        assert!((threshold(&s, 0.1, QuantileRule::Plain).unwrap() - 7.0).abs() < 1e-12);
        assert!((threshold(&s, 0.05, QuantileRule::Plain).unwrap() - 8.0).abs() < 1e-12);
        assert_eq!(threshold(&[2.5], 0.05, QuantileRule::Plain).unwrap(), 2.5);
        let t = threshold(&[0.1, 0.7, 0.2, 0.4], 0.05, QuantileRule::Plain).unwrap();
        assert!((t - 0.655).abs() < 1e-12, "{t}");
    }

    #[test]
    fn invalid_inputs() {
        assert!(matches!(
            threshold(&[1.0], 0.0, QuantileRule::Plain),
            Err(MonitorError::InvalidDelta { .. })
        ));
        assert!(matches!(
            threshold(&[], 0.1, QuantileRule::Plain),
            Err(MonitorError::Empty { .. })
        ));
        assert!(matches!(
            threshold(&[1.0, f64::NAN], 0.1, QuantileRule::Plain),
            Err(MonitorError::NonFinite { index: 1, .. })
        ));
    }
}

/// The result of [`split_check`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SplitCheck {
    /// Episodes in the pool (all successful: every alarm on them is a false positive).
    pub episodes: usize,
    /// Calibration episodes per split `M`; the other `episodes - M` are the test set.
    pub calibration_episodes: usize,
    /// Random splits.
    pub splits: usize,
    /// Miscoverage.
    pub delta: f64,
    /// The quantile rule.
    pub rule: QuantileRule,
    /// Mean over splits of the test set's false-positive rate.
    pub mean_fpr: f64,
    /// Standard error of that mean (sample std over splits / sqrt(splits)).
    pub mean_fpr_se: f64,
    /// Standard deviation of the per-split FPR.
    pub fpr_std: f64,
    /// The bound the conformal rule guarantees on the mean: `1 - r / (M + 1)`, `r = ceil((M+1)(1-delta))`
    /// (`<= delta`), exact for continuous exchangeable scores.
    pub conformal_expectation: f64,
    /// `mean_fpr <= delta + 3 * mean_fpr_se`.
    pub within_bound: bool,
}

impl std::fmt::Display for SplitCheck {
    /// One line: the mean FPR with its standard error, the sizes, and whether it is within
    /// `delta + 3 SE`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "mean FPR {:.4} ± {:.4} (SE) over {} splits of {} successful episodes (M = {}); delta {}, \
             conformal expectation {:.4}; {} delta + 3 SE",
            self.mean_fpr,
            self.mean_fpr_se,
            self.splits,
            self.episodes,
            self.calibration_episodes,
            self.delta,
            self.conformal_expectation,
            if self.within_bound { "within" } else { "ABOVE" }
        )
    }
}

/// Re-draws calibration/test splits of the final scores of successful episodes: each split calibrates
/// on `m` random episodes and counts alarms on the others. With exchangeable episodes the conformal
/// rule's mean false-positive rate is at most `delta`; this checks it on real rollouts.
///
/// # Errors
/// [`MonitorError::Empty`] when `m` leaves no test episode; the quantile's errors.
pub fn split_check(
    final_scores: &[f64],
    m: usize,
    delta: f64,
    rule: QuantileRule,
    splits: usize,
    seed: u64,
) -> Result<SplitCheck> {
    use rand::seq::SliceRandom as _;
    let n = final_scores.len();
    if m == 0 || m >= n || splits == 0 {
        return Err(MonitorError::Empty {
            what: "split check (needs 0 < M < episodes and at least one split)",
        });
    }
    let mut rng = vigil_core::rng::seeded(seed);
    let mut order: Vec<usize> = (0..n).collect();
    let mut fpr = Vec::with_capacity(splits);
    let mut cal = Vec::with_capacity(m);
    for _ in 0..splits {
        order.shuffle(&mut rng);
        cal.clear();
        cal.extend(order[..m].iter().map(|&i| final_scores[i]));
        let thr = threshold(&cal, delta, rule)?;
        let alarms = order[m..]
            .iter()
            .filter(|&&i| final_scores[i] > thr)
            .count();
        fpr.push(alarms as f64 / (n - m) as f64);
    }
    let k = splits as f64;
    let mean = fpr.iter().sum::<f64>() / k;
    let var = if splits > 1 {
        fpr.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (k - 1.0)
    } else {
        0.0
    };
    let se = (var / k).sqrt();
    let r = conformal_rank(m, delta).unwrap_or(m + 1);
    Ok(SplitCheck {
        episodes: n,
        calibration_episodes: m,
        splits,
        delta,
        rule,
        mean_fpr: mean,
        mean_fpr_se: se,
        fpr_std: var.sqrt(),
        conformal_expectation: 1.0 - r as f64 / (m + 1) as f64,
        within_bound: mean <= delta + 3.0 * se,
    })
}
