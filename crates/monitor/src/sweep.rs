//! The cut-off sweep: detection metrics when only the first `T` inference steps of every episode count.
//!
//! When failures run to the step limit and successes end early, episode length alone separates them
//! (the `elapsed-time` control). Cutting every episode at `T`, calibration episodes included, and
//! recalibrating at each `T` from the series a [`Calibration`] keeps ([`Calibration::recalibrate`])
//! shows what a score knows after `T` steps, whatever the episodes' lengths. [`cutoff_sweep`] gives one
//! [`SweepRow`] per score, threshold rule, cut-off and pool (the pool's episodes together) with the
//! mean and standard deviation over the pools; [`sweep_plots`] draws balanced accuracy and AUROC
//! against `T`.
//!
//! A cut-off at which a rule cannot be calibrated (too few calibration episodes still running for the
//! per-step rule's rank) gives a row with `error` set and no metrics, not a failed sweep.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::eval::{MetricSummary, Pool, ScoredSplit, calibrated};
use crate::{Calibration, CalibrationOptions, EpisodeScores, Metrics, Result, ThresholdRule};

/// One score, rule and cut-off on one pool (or, with `pool == "mean"`, summarised over the pools).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepRow {
    /// The score's name.
    pub score: String,
    /// The threshold rule.
    pub rule: ThresholdRule,
    /// Inference steps that count.
    pub cutoff: usize,
    /// The pool's name.
    pub pool: String,
    /// The threshold at this cut-off (on margins for a time-varying rule).
    pub threshold: Option<f64>,
    /// The metrics (`None` with `error`).
    pub metrics: Option<Metrics>,
    /// Why the rule could not be calibrated at this cut-off.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

/// Balanced accuracy and AUROC of one score, rule and cut-off over the pools.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepSummary {
    /// The score's name.
    pub score: String,
    /// The threshold rule.
    pub rule: ThresholdRule,
    /// Inference steps that count.
    pub cutoff: usize,
    /// Balanced accuracy over the pools.
    pub balanced_accuracy: MetricSummary,
    /// AUROC over the pools.
    pub auroc: MetricSummary,
    /// TPR over the pools.
    pub tpr: MetricSummary,
    /// TNR over the pools.
    pub tnr: MetricSummary,
}

/// What `vigil monitor sweep --json` prints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepReport {
    /// The cut-offs, in inference steps.
    pub cutoffs: Vec<usize>,
    /// The pools.
    pub pools: Vec<Pool>,
    /// Every row.
    pub rows: Vec<SweepRow>,
    /// The summaries over the pools.
    pub summary: Vec<SweepSummary>,
}

/// Sweeps `calibration`'s score over `cutoffs` under each of `rules`: at each cut-off the calibration
/// is re-derived from its series ([`Calibration::recalibrate`]) and evaluated on `scored` (whole
/// cumulative series of the test splits, as [`crate::eval::score_split`] gives them) per pool.
///
/// # Errors
/// [`crate::MonitorError::InvalidCalibrationFile`] for a version-1 calibration without series;
/// [`crate::evaluate`]'s errors (e.g. an empty pool).
pub fn cutoff_sweep(
    calibration: &Calibration,
    scored: &[ScoredSplit],
    pools: &[Pool],
    cutoffs: &[usize],
    rules: &[ThresholdRule],
) -> Result<(Vec<SweepRow>, Vec<SweepSummary>)> {
    let mut rows = Vec::new();
    let mut summary = Vec::new();
    for &rule in rules {
        for &cutoff in cutoffs {
            let options = CalibrationOptions {
                cutoff: Some(cutoff),
                threshold: rule,
                ..calibration.options()
            };
            let row = |pool: &str, threshold, metrics, error| SweepRow {
                score: calibration.score_name.clone(),
                rule,
                cutoff,
                pool: pool.to_owned(),
                threshold,
                metrics,
                error,
            };
            let cal = match calibration.recalibrate(&options) {
                Ok(c) => c,
                Err(e @ crate::MonitorError::InvalidCalibrationFile { .. }) => return Err(e),
                Err(e) => {
                    rows.extend(
                        pools
                            .iter()
                            .map(|p| row(&p.name, None, None, Some(e.to_string()))),
                    );
                    continue;
                }
            };
            let cut: Vec<ScoredSplit> =
                scored.iter().map(|s| calibrated(&cal, s.clone())).collect();
            let mut per_pool = Vec::with_capacity(pools.len());
            for pool in pools {
                let episodes: Vec<EpisodeScores> = cut
                    .iter()
                    .filter(|s| pool.splits.contains(&s.split))
                    .flat_map(|s| s.episodes.iter().cloned())
                    .collect();
                let metrics = crate::evaluate(&episodes, cal.threshold)?;
                per_pool.push(metrics.clone());
                rows.push(row(&pool.name, Some(cal.threshold), Some(metrics), None));
            }
            let of = |f: fn(&Metrics) -> Option<f64>| MetricSummary::of(per_pool.iter().map(f));
            summary.push(SweepSummary {
                score: calibration.score_name.clone(),
                rule,
                cutoff,
                balanced_accuracy: of(|m| m.balanced_accuracy),
                auroc: of(|m| m.auroc),
                tpr: of(|m| m.tpr),
                tnr: of(|m| m.tnr),
            });
        }
    }
    Ok((rows, summary))
}

/// Writes `sweep-balanced-accuracy-<rule>.png` and `sweep-auroc.png` into `dir`: the mean over pools
/// against the cut-off, one line per score (AUROC does not depend on the threshold rule: the constant
/// rule's is drawn).
///
/// # Errors
/// [`crate::MonitorError::Report`] naming the file.
pub fn sweep_plots(dir: &Path, summary: &[SweepSummary]) -> Result<()> {
    let mut rules: Vec<ThresholdRule> = summary.iter().map(|s| s.rule).collect();
    rules.sort_by_key(|r| r.name());
    rules.dedup();
    let mut scores: Vec<&str> = Vec::new();
    for s in summary {
        if !scores.contains(&s.score.as_str()) {
            scores.push(&s.score);
        }
    }
    let lines = |rule: ThresholdRule, f: fn(&SweepSummary) -> Option<f64>| {
        scores
            .iter()
            .map(|&name| vigil_report::Series {
                label: name.to_owned(),
                points: summary
                    .iter()
                    .filter(|s| s.score == name && s.rule == rule)
                    .filter_map(|s| f(s).map(|v| (s.cutoff as f64, v)))
                    .collect(),
                band: Vec::new(),
            })
            .filter(|s| !s.points.is_empty())
            .collect::<Vec<_>>()
    };
    let draw = |file: &str, title: String, y_label: &str, series| {
        let path = dir.join(file);
        vigil_report::LinePlot {
            title,
            x_label: "cut-off T (inference steps that count)".into(),
            y_label: y_label.into(),
            log_y: false,
            series,
        }
        .write_png(&path, 900, 650)
        .map_err(crate::MonitorError::from)
    };
    for &rule in &rules {
        draw(
            &format!("sweep-balanced-accuracy-{}.png", rule.name()),
            format!("balanced accuracy vs cut-off ({} threshold)", rule.name()),
            "balanced accuracy (mean over pools)",
            lines(rule, |s| s.balanced_accuracy.mean),
        )?;
    }
    let auroc_rule = if rules.contains(&ThresholdRule::Constant) {
        ThresholdRule::Constant
    } else {
        rules.first().copied().unwrap_or_default()
    };
    draw(
        "sweep-auroc.png",
        "AUROC of the highest cumulative score (or margin) vs cut-off".to_owned(),
        "AUROC (mean over pools)",
        lines(auroc_rule, |s| s.auroc.mean),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Successes grow at rate 1 and end at `len`; failures grow at rate 2 and run to 10 steps.
    fn scored(n: usize) -> ScoredSplit {
        let episodes = (0..n)
            .map(|i| {
                let failed = i % 2 == 1;
                let (rate, len) = if failed { (2.0, 10) } else { (1.0, 4 + i % 3) };
                EpisodeScores::new(failed, (0..len).map(|t| rate * t as f64).collect())
            })
            .collect();
        ScoredSplit {
            split: "test".into(),
            episodes,
        }
    }

    fn calibration() -> Calibration {
        // 40 successes growing at rates 1.0 .. 1.39, 6 steps each.
        let series = (0..40)
            .map(|i| (0..6).map(|t| (1.0 + 0.01 * i as f64) * t as f64).collect())
            .collect();
        Calibration::from_series(
            "toy",
            serde_json::Value::Null,
            series,
            &CalibrationOptions::default(),
        )
        .unwrap()
    }

    #[test]
    fn each_cutoff_recalibrates_and_cuts_the_test_series() {
        let pools = vec![Pool {
            name: "all".into(),
            splits: vec!["test".into()],
        }];
        let (rows, summary) = cutoff_sweep(
            &calibration(),
            &[scored(20)],
            &pools,
            &[1, 3, 6],
            &[ThresholdRule::Constant],
        )
        .unwrap();
        assert_eq!(rows.len(), 3);
        assert_eq!(summary.len(), 3);
        // T = 1: every series is [0]: threshold 0, nothing alarms (strictly greater).
        let m1 = rows[0].metrics.as_ref().unwrap();
        assert_eq!((rows[0].threshold, m1.tp, m1.fp), (Some(0.0), 0, 0));
        // T = 3: the threshold is the 39th smallest of 2 * rate, 2 * 1.38; failures reach 4 > 2.76.
        let t3 = rows[1].threshold.unwrap();
        assert!((t3 - 2.0 * 1.38).abs() < 1e-12, "{t3}");
        let m3 = rows[1].metrics.as_ref().unwrap();
        assert_eq!((m3.tp, m3.fp, m3.balanced_accuracy), (10, 0, Some(1.0)));
        assert_eq!(summary[1].balanced_accuracy.mean, Some(1.0));
    }

    #[test]
    fn an_uncalibratable_cutoff_is_a_row_with_its_reason() {
        let pools = vec![Pool {
            name: "all".into(),
            splits: vec!["test".into()],
        }];
        // 40 episodes: the band's second half has 20, enough; the per-step rule at any cut-off too.
        // 10 episodes: the per-step rank (11) exceeds M.
        let small = Calibration::from_series(
            "toy",
            serde_json::Value::Null,
            (0..30).map(|_| vec![0.0, 1.0, 2.0]).collect(),
            &CalibrationOptions::default(),
        )
        .unwrap();
        let (rows, _) =
            cutoff_sweep(&small, &[scored(6)], &pools, &[2], &[ThresholdRule::Band]).unwrap();
        // 15 scores for the band: rank ceil(16 * 0.95) = 16 > 15.
        assert!(rows[0].metrics.is_none());
        assert!(rows[0].error.as_deref().unwrap().contains("15"), "{rows:?}");
    }
}
