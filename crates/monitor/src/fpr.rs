//! The false-positive guarantee tested on fresh episodes: disjoint calibration sets, each from its own
//! rollouts, each tested on a large held-out set of successes from other rollouts.
//!
//! [`crate::split_check`] re-draws calibration/test splits of one fixed pool of successes, which tests
//! the quantile code rather than the guarantee: every split shares the same episodes. Here each
//! calibration set is a separate recording (its own reset and sampling seeds), so the spread of the
//! per-set FPR is the one a user deploying a calibration would see.
//!
//! What the theory says, for continuous exchangeable scores: with `m` calibration scores and the
//! conformal rank `r = ceil((m + 1)(1 - delta))`, the FPR of a calibrated threshold (conditional on its
//! calibration set) follows `Beta(m + 1 - r, r)`; its mean `1 - r / (m + 1)` is at most `delta`
//! ([`FprCheck::theory`]). A test set of `n` successes adds binomial noise of standard deviation
//! `sqrt(p (1 - p) / n)` around a set's FPR `p`. The band's `m` is the half of the calibration
//! episodes that sets its quantile; the per-step rule carries no episode-level guarantee, so it has no
//! theoretical line.

use serde::{Deserialize, Serialize};

use crate::calibration::conformal_rank;
use crate::{Calibration, QuantileRule, Result, ThresholdRule};

/// One calibration set on the shared test set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SetFpr {
    /// The calibration set's name (its rollout dataset's).
    pub name: String,
    /// Its calibration episodes.
    pub calibration_episodes: usize,
    /// The threshold (on margins for a time-varying rule).
    pub threshold: f64,
    /// Test successes that alarmed.
    pub false_alarms: usize,
    /// Test successes.
    pub tests: usize,
    /// `false_alarms / tests`.
    pub fpr: f64,
}

/// The distribution split conformal prediction gives a calibrated threshold's FPR.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FprTheory {
    /// The scores the quantile is taken over, `m`.
    pub scores: usize,
    /// The conformal rank `r`.
    pub rank: usize,
    /// `1 - r / (m + 1)`, the mean FPR over calibration sets (`<= delta`).
    pub mean: f64,
    /// The 5 % quantile of `Beta(m + 1 - r, r)`.
    pub q05: f64,
    /// The 95 % quantile.
    pub q95: f64,
    /// The binomial standard deviation `sqrt(delta (1 - delta) / n)` a test set of `n` adds at `delta`.
    pub binomial_sd_at_delta: f64,
}

/// The result of [`fresh_fpr`] for one score and rule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FprCheck {
    /// The score's name.
    pub score: String,
    /// The threshold rule.
    pub rule: ThresholdRule,
    /// The miscoverage level.
    pub delta: f64,
    /// One entry per calibration set.
    pub sets: Vec<SetFpr>,
    /// Mean FPR over the sets.
    pub mean_fpr: f64,
    /// Sample standard deviation of the FPR over the sets.
    pub fpr_std: f64,
    /// The largest FPR.
    pub max_fpr: f64,
    /// Sets whose FPR exceeds `delta`.
    pub above_delta: usize,
    /// The theory's distribution (constant and band rules with the conformal quantile).
    pub theory: Option<FprTheory>,
}

impl std::fmt::Display for FprCheck {
    /// One line: the mean, spread and worst FPR over the sets against delta and the theory.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} ({}): FPR mean {:.4} ± {:.4} (std over {} sets), max {:.4}, {} of {} above delta {}",
            self.score,
            self.rule,
            self.mean_fpr,
            self.fpr_std,
            self.sets.len(),
            self.max_fpr,
            self.above_delta,
            self.sets.len(),
            self.delta
        )?;
        if let Some(t) = &self.theory {
            write!(
                f,
                "; theory mean {:.4}, 90 % of sets in [{:.4}, {:.4}] (m = {}, rank {})",
                t.mean, t.q05, t.q95, t.scores, t.rank
            )?;
        }
        Ok(())
    }
}

/// `P(X <= x)` for `X ~ Beta(a, b)` with integer `a, b >= 1`: `P(Binomial(a + b - 1, x) >= a)`.
fn beta_cdf(a: usize, b: usize, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let n = a + b - 1;
    // Sum the binomial pmf for k = a..=n in log space.
    let ln_choose = |k: usize| -> f64 {
        (1..=k)
            .map(|i| ((n + 1 - i) as f64).ln() - (i as f64).ln())
            .sum()
    };
    (a..=n)
        .map(|k| (ln_choose(k) + k as f64 * x.ln() + (n - k) as f64 * (-x).ln_1p()).exp())
        .sum::<f64>()
        .min(1.0)
}

/// The `q` quantile of `Beta(a, b)` by bisection.
fn beta_quantile(a: usize, b: usize, q: f64) -> f64 {
    let (mut lo, mut hi) = (0.0, 1.0);
    for _ in 0..60 {
        let mid = f64::midpoint(lo, hi);
        if beta_cdf(a, b, mid) < q {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    f64::midpoint(lo, hi)
}

/// The theory for `m` scores at `delta` with a test set of `tests` episodes (`None` when the
/// conformal threshold is undefined).
pub fn theory(m: usize, delta: f64, tests: usize) -> Option<FprTheory> {
    let r = conformal_rank(m, delta).ok()?;
    if r > m || r == 0 {
        return None;
    }
    let (a, b) = (m + 1 - r, r);
    Some(FprTheory {
        scores: m,
        rank: r,
        mean: 1.0 - r as f64 / (m + 1) as f64,
        q05: beta_quantile(a, b, 0.05),
        q95: beta_quantile(a, b, 0.95),
        binomial_sd_at_delta: (delta * (1.0 - delta) / tests.max(1) as f64).sqrt(),
    })
}

/// One calibration set: its name, its calibration, and the cumulative series of the held-out successes
/// as its scorer gives them (the same for every set unless the score is fitted on the calibration set).
#[derive(Debug, Clone, PartialEq)]
pub struct CalibratedSet {
    /// The set's name.
    pub name: String,
    /// Its calibration.
    pub calibration: Calibration,
    /// The test successes' whole cumulative series under this calibration's scorer.
    pub tests: Vec<Vec<f64>>,
}

/// Tests each calibration set on its test series: the per-set FPR and its summary against the theory.
///
/// # Errors
/// [`crate::MonitorError::Empty`] without calibration sets or test successes.
pub fn fresh_fpr(calibrations: &[CalibratedSet]) -> Result<FprCheck> {
    let Some(first_set) = calibrations.first().filter(|s| !s.tests.is_empty()) else {
        return Err(crate::MonitorError::Empty {
            what: "fresh FPR check (needs calibration sets and test successes)",
        });
    };
    let n_tests = first_set.tests.len();
    let first = &first_set.calibration;
    let sets: Vec<SetFpr> = calibrations
        .iter()
        .map(|s| {
            let cal = &s.calibration;
            let false_alarms = s
                .tests
                .iter()
                .filter(|c| cal.first_alarm(c).is_some())
                .count();
            SetFpr {
                name: s.name.clone(),
                calibration_episodes: cal.episodes,
                threshold: cal.threshold,
                false_alarms,
                tests: s.tests.len(),
                fpr: false_alarms as f64 / s.tests.len().max(1) as f64,
            }
        })
        .collect();
    let fprs: Vec<f64> = sets.iter().map(|s| s.fpr).collect();
    let k = fprs.len() as f64;
    let mean = fprs.iter().sum::<f64>() / k;
    let std = if fprs.len() > 1 {
        (fprs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (k - 1.0)).sqrt()
    } else {
        0.0
    };
    let m = match first.threshold_rule {
        ThresholdRule::Constant => Some(first.episodes),
        ThresholdRule::Band => Some(first.scores.len()),
        ThresholdRule::PerStep => None,
    };
    let theory = m
        .filter(|_| first.rule == QuantileRule::Conformal)
        .and_then(|m| theory(m, first.delta, n_tests));
    Ok(FprCheck {
        score: first.score_name.clone(),
        rule: first.threshold_rule,
        delta: first.delta,
        above_delta: fprs.iter().filter(|&&f| f > first.delta).count(),
        max_fpr: fprs.iter().copied().fold(0.0, f64::max),
        mean_fpr: mean,
        fpr_std: std,
        sets,
        theory,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::CalibrationOptions;

    #[test]
    fn beta_quantiles_match_known_values() {
        // Beta(1, 1) is uniform; Beta(2, 49) (m = 50, delta = 0.05): mean 2 / 51.
        assert!((beta_quantile(1, 1, 0.3) - 0.3).abs() < 1e-9);
        // 200,000 draws of Python's random.betavariate(2, 49): 5 % and 95 % quantiles 0.00711, 0.09139.
        assert!((beta_quantile(2, 49, 0.05) - 0.00715).abs() < 1e-4);
        assert!((beta_quantile(2, 49, 0.95) - 0.09139).abs() < 1e-4);
        let t = theory(50, 0.05, 400).unwrap();
        assert_eq!((t.rank, t.scores), (49, 50));
        assert!((t.mean - 2.0 / 51.0).abs() < 1e-12);
        assert!(theory(10, 0.05, 400).is_none());
    }

    #[test]
    fn fresh_sets_of_exchangeable_series_stay_within_the_theory() {
        use rand::Rng as _;
        let mut rng = vigil_core::rng::seeded(3);
        let mut draw = |n: usize| -> Vec<Vec<f64>> {
            (0..n)
                .map(|_| {
                    let rate: f64 = rng.random_range(0.5..1.5);
                    (0..10).map(|t| rate * f64::from(t)).collect()
                })
                .collect()
        };
        let tests = draw(2000);
        let calibrations: Vec<CalibratedSet> = (0..40)
            .map(|i| CalibratedSet {
                name: format!("set-{i}"),
                calibration: Calibration::from_series(
                    "toy",
                    serde_json::Value::Null,
                    draw(50),
                    &CalibrationOptions::default(),
                )
                .unwrap(),
                tests: tests.clone(),
            })
            .collect();
        let check = fresh_fpr(&calibrations).unwrap();
        let t = check.theory.unwrap();
        // 40 sets: the mean FPR within 3 standard errors of the theory's mean.
        let se = check.fpr_std / (40f64).sqrt();
        assert!(
            (check.mean_fpr - t.mean).abs() < 3.0 * se + 0.005,
            "{check}"
        );
        assert!(check.max_fpr < 0.2, "{check}");
        assert_eq!(check.sets.len(), 40);
    }
}
