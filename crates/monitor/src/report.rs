//! An evaluation as markdown tables and plots: what `vigil monitor eval` prints and writes with
//! `--report DIR`.
//!
//! [`write_report`] writes `metrics.json` (the [`EvalReport`]), `report.md` ([`summary_table`] and
//! [`markdown_table`]), per calibration the cumulative scores of successes and failures
//! (`cumulative-<score>.png`: median and 5-95 % band per inference step, [`bands`]), the ROC curves
//! of the episodes' highest cumulative scores (`roc.png`) and the balanced accuracies over pools as bar
//! charts: all rows, STAC against the baselines, STAC against the temporal variants and the control
//! (the thesis's PushT figure; each row's colour and panels from its [`crate::ScoreGroup`]).

use std::fmt::Write as _;
use std::path::Path;

use crate::eval::{EvalReport, Evaluation, PoolSummary, ResultRow};
use crate::scores::ScoreRegistry;
use crate::{EpisodeScores, MonitorError, Result};

/// A number with `digits` decimals, `-` when undefined.
fn fmt_opt(v: Option<f64>, digits: usize) -> String {
    v.filter(|x| x.is_finite())
        .map_or_else(|| "-".to_owned(), |x| format!("{x:.digits$}"))
}

/// Mean ± std over pools of the headline metrics, one row per score.
pub fn summary_table(summary: &[PoolSummary]) -> String {
    let mut s = String::from(
        "| score | pools | balanced acc. | TPR | TNR | AUROC | detection step |\n| --- | --- | --- | --- | --- | --- | --- |\n",
    );
    let cell = |m: &crate::eval::MetricSummary, digits: usize| match (m.mean, m.std) {
        (Some(mean), Some(std)) => format!("{mean:.digits$} ± {std:.digits$}"),
        _ => "-".to_owned(),
    };
    for m in summary {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} |",
            m.score,
            m.pools,
            cell(&m.balanced_accuracy, 3),
            cell(&m.tpr, 2),
            cell(&m.tnr, 2),
            cell(&m.auroc, 3),
            cell(&m.detection_time_mean, 1),
        );
    }
    s
}

/// One line per result row: episodes, failures, rates, AUROC, mean detection step.
pub fn markdown_table(rows: &[ResultRow]) -> String {
    let mut s = String::from(
        "| score | split | episodes | failed | TPR | TNR | balanced acc. | F1 | AUROC | detection step (mean) |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n",
    );
    for r in rows {
        let m = &r.metrics;
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            r.score,
            r.split,
            m.n_episodes,
            m.tp + m.fn_,
            fmt_opt(m.tpr, 2),
            fmt_opt(m.tnr, 2),
            fmt_opt(m.balanced_accuracy, 3),
            fmt_opt(m.f1, 2),
            fmt_opt(m.auroc, 3),
            fmt_opt(m.detection_time_mean, 1),
        );
    }
    s
}

/// The cumulative-score band of a group of episodes at one inference step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Band {
    /// The inference step.
    pub step: usize,
    /// The median cumulative score.
    pub median: f64,
    /// The 5 % quantile.
    pub low: f64,
    /// The 95 % quantile.
    pub high: f64,
}

/// Per inference step across `episodes`: the median and the 5 % and 95 % quantiles (nearest rank) of
/// the cumulative score of the episodes still running at that step, while at least 3 are.
pub fn bands(episodes: &[&EpisodeScores]) -> Vec<Band> {
    let longest = episodes
        .iter()
        .map(|e| e.cumulative.len())
        .max()
        .unwrap_or(0);
    let mut out = Vec::new();
    for t in 0..longest {
        let mut v: Vec<f64> = episodes
            .iter()
            .filter_map(|e| e.cumulative.get(t).copied())
            .collect();
        if v.len() < 3 {
            break;
        }
        v.sort_by(f64::total_cmp);
        let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
        out.push(Band {
            step: t,
            median: q(0.5),
            low: q(0.05),
            high: q(0.95),
        });
    }
    out
}

fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    vigil_core::fs::write_atomic(path, bytes).map_err(|source| MonitorError::Io {
        path: path.to_owned(),
        source,
    })
}

/// Writes `metrics.json`, `report.md` and the plots of `evaluation` into `dir` (module docs); `registry`
/// gives each row's colour and charts.
///
/// # Errors
/// [`MonitorError::Io`] naming the file; [`MonitorError::Report`] when a plot cannot be drawn.
pub fn write_report(dir: &Path, evaluation: &Evaluation, registry: &ScoreRegistry) -> Result<()> {
    let report = &evaluation.report;
    std::fs::create_dir_all(dir).map_err(|source| MonitorError::Io {
        path: dir.to_owned(),
        source,
    })?;
    let json = serde_json::to_vec_pretty(report).map_err(|source| MonitorError::Json {
        path: dir.join("metrics.json"),
        source,
    })?;
    write(&dir.join("metrics.json"), &json)?;
    let text = format!(
        "{}\n{}",
        summary_table(&report.summary_over_pools),
        markdown_table(&report.results)
    );
    write(&dir.join("report.md"), text.as_bytes())?;
    let mut roc_series = Vec::new();
    for scored in &evaluation.scored {
        let all: Vec<&EpisodeScores> = scored.splits.iter().flat_map(|s| &s.episodes).collect();
        let split_names: Vec<&str> = scored.splits.iter().map(|s| s.split.as_str()).collect();
        let calibration = &scored.calibration;
        cumulative_plot(
            dir,
            &calibration.score_name,
            calibration.threshold,
            &all,
            &split_names,
        )?;
        let scores: Vec<f64> = all.iter().map(|e| e.max_score()).collect();
        let labels: Vec<bool> = all.iter().map(|e| e.failed).collect();
        if let Ok(curve) = crate::roc_curve(&scores, &labels) {
            roc_series.push(vigil_report::Series {
                label: calibration.score_name.clone(),
                points: curve,
                band: Vec::new(),
            });
        }
    }
    balanced_accuracy_charts(dir, report, registry)?;
    if !roc_series.is_empty() {
        vigil_report::LinePlot {
            title: "ROC of the episode's highest cumulative score (positive = failure)".into(),
            x_label: "false-positive rate".into(),
            y_label: "true-positive rate".into(),
            log_y: false,
            series: roc_series,
        }
        .write_png(&dir.join("roc.png"), 800, 700)?;
    }
    Ok(())
}

/// `cumulative-<name>.png`: the bands of successes and failures and the threshold.
fn cumulative_plot(
    dir: &Path,
    name: &str,
    threshold: f64,
    all: &[&EpisodeScores],
    splits: &[&str],
) -> Result<()> {
    let mut series = Vec::new();
    for (label, failed) in [("successes", false), ("failures", true)] {
        let group: Vec<&EpisodeScores> =
            all.iter().copied().filter(|e| e.failed == failed).collect();
        let b = bands(&group);
        series.push(vigil_report::Series {
            label: format!("{label} ({}), median and 5-95 %", group.len()),
            points: b.iter().map(|b| (b.step as f64, b.median)).collect(),
            band: b.iter().map(|b| (b.step as f64, b.low, b.high)).collect(),
        });
    }
    let longest = all.iter().map(|e| e.cumulative.len()).max().unwrap_or(1);
    series.push(vigil_report::Series {
        label: format!("threshold {threshold:.3}"),
        points: vec![(0.0, threshold), ((longest - 1) as f64, threshold)],
        band: Vec::new(),
    });
    vigil_report::LinePlot {
        title: format!(
            "{name}: cumulative score, successes vs failures ({})",
            splits.join(", ")
        ),
        x_label: "inference step".into(),
        y_label: "cumulative score".into(),
        log_y: false,
        series,
    }
    .write_png(&dir.join(format!("cumulative-{name}.png")), 900, 500)?;
    Ok(())
}

/// Whether a chart shows a group.
type Keeps = fn(crate::ScoreGroup) -> bool;

/// The three balanced-accuracy bar charts (module docs).
fn balanced_accuracy_charts(
    dir: &Path,
    report: &EvalReport,
    registry: &ScoreRegistry,
) -> Result<()> {
    let bars: Vec<(String, f64, f64)> = report
        .summary_over_pools
        .iter()
        .map(|m| {
            (
                m.score.clone(),
                m.balanced_accuracy.mean.unwrap_or(0.0),
                m.balanced_accuracy.std.unwrap_or(0.0),
            )
        })
        .collect();
    let charts: [(&str, &str, Keeps); 3] = [
        ("balanced-accuracy.png", "all scores", |_| true),
        (
            "balanced-accuracy-baselines.png",
            "STAC vs baselines",
            crate::ScoreGroup::in_baselines_chart,
        ),
        (
            "balanced-accuracy-temporal.png",
            "STAC vs temporal variants",
            crate::ScoreGroup::in_temporal_chart,
        ),
    ];
    for (file, what, keeps) in charts {
        let chosen: Vec<(String, f64, f64)> = bars
            .iter()
            .filter(|b| keeps(registry.group(&b.0)))
            .cloned()
            .collect();
        if chosen.is_empty() {
            continue;
        }
        vigil_report::BarChart {
            title: format!("balanced accuracy, {what} ({} pools)", report.pools.len()),
            y_label: "balanced accuracy".into(),
            y_range: Some((0.0, 1.0)),
            colors: chosen
                .iter()
                .map(|b| registry.group(&b.0).colour())
                .collect(),
            bars: chosen,
        }
        .write_png(&dir.join(file), 900, 120 + 40 * bars.len() as u32)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::{ScoredCalibration, ScoredSplit, parse_pools, summarise};

    #[test]
    fn bands_take_nearest_rank_quantiles_while_three_episodes_run() {
        let e: Vec<EpisodeScores> = [
            vec![0.0, 1.0, 2.0],
            vec![0.0, 3.0, 4.0, 9.0],
            vec![0.0, 2.0, 6.0],
            vec![0.0, 5.0],
        ]
        .into_iter()
        .map(|c| EpisodeScores::new(false, c))
        .collect();
        let refs: Vec<&EpisodeScores> = e.iter().collect();
        let b = bands(&refs);
        assert_eq!(b.len(), 3, "step 3 has one episode left");
        // Step 1: sorted 1, 2, 3, 5: median index round(1.5) = 2, 5 % index 0, 95 % index round(2.85) = 3.
        assert_eq!(
            b[1],
            Band {
                step: 1,
                median: 3.0,
                low: 1.0,
                high: 5.0
            }
        );
        assert_eq!((b[2].median, b[2].low, b[2].high), (4.0, 2.0, 6.0));
        assert!(bands(&refs[..2]).is_empty());
    }

    fn metrics(failed: &[bool], cumulative: f64) -> crate::Metrics {
        let e: Vec<EpisodeScores> = failed
            .iter()
            .map(|&f| EpisodeScores::new(f, vec![if f { cumulative } else { 0.0 }]))
            .collect();
        crate::evaluate(&e, 0.5).unwrap()
    }

    #[test]
    fn tables_print_rates_and_dashes_for_undefined_values() {
        let rows = [ResultRow {
            metrics: metrics(&[true, true, false], 1.0),
            score: "stac-mmd".into(),
            split: "ood".into(),
        }];
        let t = markdown_table(&rows);
        assert_eq!(
            t.lines().nth(2).unwrap(),
            "| stac-mmd | ood | 3 | 2 | 1.00 | 1.00 | 1.000 | 1.00 | 1.000 | 0.0 |"
        );
        let only_failures = ResultRow {
            metrics: metrics(&[true], 0.0),
            ..rows[0].clone()
        };
        let t = markdown_table(&[only_failures]);
        assert_eq!(
            t.lines().nth(2).unwrap(),
            "| stac-mmd | ood | 1 | 1 | 0.00 | - | - | 0.00 | - | - |"
        );
        let s = summarise(
            "stac-mmd",
            &[metrics(&[true, false], 1.0), metrics(&[true, false], 0.0)],
        );
        let t = summary_table(&[s]);
        assert_eq!(
            t.lines().nth(2).unwrap(),
            "| stac-mmd | 2 | 0.750 ± 0.250 | 0.50 ± 0.50 | 1.00 ± 0.00 | 0.750 ± 0.250 | 0.0 ± 0.0 |"
        );
    }

    #[test]
    fn a_report_directory_has_the_tables_and_plots() {
        let episodes: Vec<EpisodeScores> = (0..8)
            .map(|i| {
                let failed = i % 2 == 0;
                let rate = if failed { 1.0 } else { 0.3 } + 0.01 * f64::from(i);
                EpisodeScores {
                    failed,
                    cumulative: (0..6).map(|t| rate * f64::from(t)).collect(),
                    env_steps: Some((0..6).map(|t| 8 * t).collect()),
                    steps: None,
                    last_progress: None,
                }
            })
            .collect();
        let scored = vec![ScoredSplit {
            split: "s".into(),
            episodes,
        }];
        let mut table = crate::eval::EvalTable::new(parse_pools(&[], &["s".into()]).unwrap());
        table.add("stac-mmd", 3.0, &scored).unwrap();
        table.add("temporal-min", 3.0, &scored).unwrap();
        let calibration = crate::Calibration::from_scores(
            "stac-mmd",
            serde_json::Value::Null,
            vec![1.0, 2.0],
            0.5,
            crate::QuantileRule::Plain,
        )
        .unwrap();
        let evaluation = Evaluation {
            report: table.into_report("criterion".into(), vec!["s".into()], None),
            scored: vec![ScoredCalibration {
                calibration,
                splits: scored,
            }],
        };
        let dir = tempfile::tempdir().unwrap();
        write_report(dir.path(), &evaluation, &ScoreRegistry::builtin()).unwrap();
        let json: EvalReport =
            serde_json::from_slice(&std::fs::read(dir.path().join("metrics.json")).unwrap())
                .unwrap();
        assert_eq!(json, evaluation.report);
        let md = std::fs::read_to_string(dir.path().join("report.md")).unwrap();
        assert!(md.contains("| temporal-min | s | 8 | 4 |"), "{md}");
        for f in [
            "cumulative-stac-mmd.png",
            "roc.png",
            "balanced-accuracy.png",
            "balanced-accuracy-baselines.png",
            "balanced-accuracy-temporal.png",
        ] {
            let bytes = std::fs::read(dir.path().join(f)).unwrap();
            assert!(bytes.starts_with(b"\x89PNG"), "{f}");
        }
    }
}
