//! Offline evaluation of a thresholded detector (thesis appendix A.3.5).
//!
//! A **positive** is an episode in which the policy FAILED, a negative one in which it succeeded. An
//! episode is **flagged** when its cumulative score exceeds the threshold (strictly) at any inference
//! step; its **detection time** is the first such step. TP = flagged failure, FN = unflagged failure,
//! FP = flagged success, TN = unflagged success.
//!
//! Rates whose denominator is zero are `None` (serialised as `null`): TPR and FNR without failures, TNR
//! and FPR without successes, balanced accuracy without either class, F1 when `2 TP + FP + FN = 0`, and
//! the detection-time statistics without true positives. AUROC ranks episodes by their maximum cumulative
//! score and is the Mann-Whitney statistic `P(score_failed > score_success) + P(tie) / 2`; it is `None`
//! when one class is empty. The detection-time standard deviation is the population one (`ddof = 0`).

use serde::{Deserialize, Serialize};

use crate::{MonitorError, Result, first_exceedance};

/// One evaluated episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeScores {
    /// Whether the policy failed (a positive).
    pub failed: bool,
    /// The cumulative score at each inference step (nonempty; [`crate::cumulative_scores`] builds it).
    pub cumulative: Vec<f64>,
    /// Optionally, the environment step of each inference step (same length as `cumulative`), to report
    /// detection times in environment steps too.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub env_steps: Option<Vec<usize>>,
    /// Optionally, the episode's whole length in inference steps (at least `cumulative.len()`, more
    /// when a cut-off shortened the series), to report how long before the episode's end a failure
    /// was flagged.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub steps: Option<usize>,
    /// Optionally, the last inference step at which the task still progressed
    /// ([`crate::RolloutEpisode::last_progress_step`]), to report a failure's detection relative to it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub last_progress: Option<usize>,
}

impl EpisodeScores {
    /// An episode without environment-step indices.
    pub fn new(failed: bool, cumulative: Vec<f64>) -> Self {
        Self {
            failed,
            cumulative,
            env_steps: None,
            steps: None,
            last_progress: None,
        }
    }

    /// The maximum cumulative score (the ranking score of AUROC).
    pub fn max_score(&self) -> f64 {
        self.cumulative
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max)
    }
}

/// Detection metrics at one threshold.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// The threshold evaluated.
    pub threshold: f64,
    /// Number of episodes.
    pub n_episodes: usize,
    /// Flagged failures.
    pub tp: usize,
    /// Unflagged successes.
    pub tn: usize,
    /// Flagged successes (false alarms).
    pub fp: usize,
    /// Unflagged failures (missed).
    #[serde(rename = "fn")]
    pub fn_: usize,
    /// TP / (TP + FN).
    pub tpr: Option<f64>,
    /// TN / (TN + FP).
    pub tnr: Option<f64>,
    /// FP / (FP + TN).
    pub fpr: Option<f64>,
    /// FN / (FN + TP).
    pub fnr: Option<f64>,
    /// (TP + TN) / n.
    pub accuracy: f64,
    /// (TPR + TNR) / 2.
    pub balanced_accuracy: Option<f64>,
    /// 2 TP / (2 TP + FP + FN).
    pub f1: Option<f64>,
    /// Mann-Whitney AUROC of the per-episode maximum cumulative score (ties count 1/2).
    pub auroc: Option<f64>,
    /// Mean detection time over true positives, in inference steps.
    pub detection_time_mean: Option<f64>,
    /// Population standard deviation of the detection time over true positives, in inference steps.
    pub detection_time_std: Option<f64>,
    /// Mean detection time in environment steps (when every true positive has `env_steps`).
    pub detection_time_env_mean: Option<f64>,
    /// Population standard deviation of the detection time in environment steps.
    pub detection_time_env_std: Option<f64>,
    /// Mean over true positives of the inference steps from the detection to the episode's last step
    /// (`steps - 1 - detection`; when every true positive has [`EpisodeScores::steps`]).
    #[serde(default)]
    pub detection_before_end_mean: Option<f64>,
    /// Mean over true positives of `detection - last_progress`, in inference steps: positive when the
    /// alarm came after the task had stopped progressing (when every true positive has
    /// [`EpisodeScores::last_progress`]).
    #[serde(default)]
    pub detection_after_progress_mean: Option<f64>,
}

/// Evaluates `episodes` at `threshold`.
///
/// # Errors
/// [`MonitorError::Empty`] when there are no episodes or an episode has no steps,
/// [`MonitorError::NonFinite`] for a NaN score, [`MonitorError::LengthMismatch`] when an episode's
/// `env_steps` and `cumulative` differ in length.
pub fn evaluate(episodes: &[EpisodeScores], threshold: f64) -> Result<Metrics> {
    if episodes.is_empty() {
        return Err(MonitorError::Empty { what: "episodes" });
    }
    let (mut tp, mut tn, mut fp, mut fn_) = (0, 0, 0, 0);
    let mut times = Vec::new();
    let mut env_times = Vec::new();
    let mut env_complete = true;
    let (mut before_end, mut after_progress) = (Some(Vec::new()), Some(Vec::new()));
    for ep in episodes {
        if ep.cumulative.is_empty() {
            return Err(MonitorError::Empty {
                what: "episode cumulative scores",
            });
        }
        if let Some((index, &value)) = ep.cumulative.iter().enumerate().find(|(_, v)| v.is_nan()) {
            return Err(MonitorError::NonFinite {
                what: "cumulative",
                index,
                value,
            });
        }
        if let Some(env) = &ep.env_steps
            && env.len() != ep.cumulative.len()
        {
            return Err(MonitorError::LengthMismatch {
                what: "env_steps vs cumulative",
                left: env.len(),
                right: ep.cumulative.len(),
            });
        }
        let first = first_exceedance(&ep.cumulative, threshold);
        match (ep.failed, first) {
            (true, Some(t)) => {
                tp += 1;
                times.push(t as f64);
                push_or_clear(&mut before_end, ep.steps.map(|n| n as f64 - 1.0 - t as f64));
                push_or_clear(
                    &mut after_progress,
                    ep.last_progress.map(|p| t as f64 - p as f64),
                );
                match &ep.env_steps {
                    Some(env) => env_times.push(env[t] as f64),
                    None => env_complete = false,
                }
            }
            (true, None) => fn_ += 1,
            (false, Some(_)) => fp += 1,
            (false, None) => tn += 1,
        }
    }
    let ratio = |a: usize, b: usize| (b > 0).then(|| a as f64 / b as f64);
    let tpr = ratio(tp, tp + fn_);
    let tnr = ratio(tn, tn + fp);
    let (dt_mean, dt_std) = mean_std(&times);
    let (env_mean, env_std) = if env_complete {
        mean_std(&env_times)
    } else {
        (None, None)
    };
    let scores: Vec<f64> = episodes.iter().map(EpisodeScores::max_score).collect();
    let labels: Vec<bool> = episodes.iter().map(|e| e.failed).collect();
    Ok(Metrics {
        threshold,
        n_episodes: episodes.len(),
        tp,
        tn,
        fp,
        fn_,
        tpr,
        tnr,
        fpr: ratio(fp, fp + tn),
        fnr: ratio(fn_, fn_ + tp),
        accuracy: (tp + tn) as f64 / episodes.len() as f64,
        balanced_accuracy: tpr.zip(tnr).map(|(a, b)| f64::midpoint(a, b)),
        f1: ratio(2 * tp, 2 * tp + fp + fn_),
        auroc: auroc(&scores, &labels)?,
        detection_time_mean: dt_mean,
        detection_time_std: dt_std,
        detection_time_env_mean: env_mean,
        detection_time_env_std: env_std,
        detection_before_end_mean: before_end.and_then(|v| mean_std(&v).0),
        detection_after_progress_mean: after_progress.and_then(|v| mean_std(&v).0),
    })
}

/// Pushes `value` onto `acc`, or drops `acc` for good once a value is missing.
fn push_or_clear(acc: &mut Option<Vec<f64>>, value: Option<f64>) {
    match (acc.as_mut(), value) {
        (Some(v), Some(x)) => v.push(x),
        _ => *acc = None,
    }
}

fn mean_std(v: &[f64]) -> (Option<f64>, Option<f64>) {
    if v.is_empty() {
        return (None, None);
    }
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n;
    (Some(mean), Some(var.sqrt()))
}

/// The Mann-Whitney AUROC: the probability that a random positive (`labels[i] == true`, a failure)
/// scores higher than a random negative, ties counted 1/2; `None` when either class is empty.
/// Computed from average ranks in `O(n log n)`.
///
/// # Errors
/// [`MonitorError::LengthMismatch`] when the lengths differ, [`MonitorError::NonFinite`] for a NaN score.
pub fn auroc(scores: &[f64], labels: &[bool]) -> Result<Option<f64>> {
    check_pairs(scores, labels)?;
    let pos = labels.iter().filter(|&&l| l).count();
    let neg = labels.len() - pos;
    if pos == 0 || neg == 0 {
        return Ok(None);
    }
    let mut order: Vec<usize> = (0..scores.len()).collect();
    order.sort_by(|&a, &b| scores[a].total_cmp(&scores[b]));
    let mut rank_sum_pos = 0.0;
    let mut i = 0;
    while i < order.len() {
        let mut j = i;
        while j + 1 < order.len() && scores[order[j + 1]] == scores[order[i]] {
            j += 1;
        }
        // Ranks i+1..=j+1 share their mean.
        let avg_rank = (i + j + 2) as f64 / 2.0;
        rank_sum_pos += avg_rank * order[i..=j].iter().filter(|&&k| labels[k]).count() as f64;
        i = j + 1;
    }
    let (p, n) = (pos as f64, neg as f64);
    let u = rank_sum_pos - p * (p + 1.0) / 2.0;
    Ok(Some(u / (p * n)))
}

/// The ROC curve `(fpr, tpr)` of ranking by `scores` (higher = more likely a failure), one point per
/// distinct score from `(0, 0)` to `(1, 1)`, tied scores stepping together (diagonal segments).
///
/// # Errors
/// [`MonitorError::LengthMismatch`], [`MonitorError::NonFinite`] for a NaN score, and
/// [`MonitorError::SingleClass`] when either class is empty.
pub fn roc_curve(scores: &[f64], labels: &[bool]) -> Result<Vec<(f64, f64)>> {
    check_pairs(scores, labels)?;
    let pos = labels.iter().filter(|&&l| l).count();
    let neg = labels.len() - pos;
    if pos == 0 || neg == 0 {
        return Err(MonitorError::SingleClass {
            what: "ROC curve",
            positives: pos,
            negatives: neg,
        });
    }
    let mut order: Vec<usize> = (0..scores.len()).collect();
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]));
    let mut curve = vec![(0.0, 0.0)];
    let (mut tp, mut fp) = (0usize, 0usize);
    for (idx, &k) in order.iter().enumerate() {
        if labels[k] {
            tp += 1;
        } else {
            fp += 1;
        }
        let last_of_tie = order
            .get(idx + 1)
            .is_none_or(|&next| scores[next] != scores[k]);
        if last_of_tie {
            curve.push((fp as f64 / neg as f64, tp as f64 / pos as f64));
        }
    }
    Ok(curve)
}

fn check_pairs(scores: &[f64], labels: &[bool]) -> Result<()> {
    if scores.len() != labels.len() {
        return Err(MonitorError::LengthMismatch {
            what: "scores vs labels",
            left: scores.len(),
            right: labels.len(),
        });
    }
    if let Some((index, &value)) = scores.iter().enumerate().find(|(_, v)| v.is_nan()) {
        return Err(MonitorError::NonFinite {
            what: "scores",
            index,
            value,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute_auroc(scores: &[f64], labels: &[bool]) -> f64 {
        let (mut s, mut c) = (0.0, 0.0);
        for (i, &li) in labels.iter().enumerate() {
            for (j, &lj) in labels.iter().enumerate() {
                if li && !lj {
                    c += 1.0;
                    s += match scores[i].total_cmp(&scores[j]) {
                        std::cmp::Ordering::Greater => 1.0,
                        std::cmp::Ordering::Equal => 0.5,
                        std::cmp::Ordering::Less => 0.0,
                    };
                }
            }
        }
        s / c
    }

    #[test]
    fn auroc_matches_brute_force_with_ties() {
        let scores = [0.1, 0.4, 0.4, 0.35, 0.8, 0.4, 0.1, 0.9];
        let labels = [false, true, false, true, true, false, true, false];
        let a = auroc(&scores, &labels).unwrap().unwrap();
        assert!((a - brute_auroc(&scores, &labels)).abs() < 1e-15);
        assert_eq!(auroc(&[1.0, 2.0], &[true, true]).unwrap(), None);
        assert_eq!(auroc(&[1.0, 2.0], &[false, true]).unwrap(), Some(1.0));
        assert_eq!(auroc(&[2.0, 2.0], &[false, true]).unwrap(), Some(0.5));
        assert!(auroc(&[1.0], &[true, false]).is_err());
    }

    #[test]
    fn roc_curve_steps_and_ties() {
        // Scores descending: 0.9 (P), 0.5 (N), 0.5 (P), 0.1 (N).
        let c = roc_curve(&[0.5, 0.9, 0.1, 0.5], &[true, true, false, false]).unwrap();
        assert_eq!(c, vec![(0.0, 0.0), (0.0, 0.5), (0.5, 1.0), (1.0, 1.0)]);
        assert!(matches!(
            roc_curve(&[0.5], &[true]),
            Err(MonitorError::SingleClass { .. })
        ));
    }
}
