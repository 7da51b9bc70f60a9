//! Thresholds that vary with the inference step, calibrated from the cumulative-score series of
//! successful calibration episodes.
//!
//! The constant threshold ([`ThresholdRule::Constant`], [`crate::calibration`]) compares the running
//! sum `eta_t` with one number `tau` at every step. Calibrated on each episode's maximum `max_t eta_t`
//! it bounds the probability that a new successful episode ever alarms: `P(exists t: eta_t > tau) <=
//! delta` (split conformal prediction over exchangeable episodes). A constant threshold is loose early
//! in an episode, where successes' sums are still small, and tight late; the two rules here follow the
//! successes' sums over time instead.
//!
//! - [`ThresholdRule::PerStep`]: `tau_t` is the conformal quantile (at `delta`) of `{eta^i_t}` over the
//!   calibration episodes still running at step `t`. **Guarantee: per step only.** For each fixed `t`,
//!   `P(eta_t > tau_t) <= delta` for a new success running at `t`. The episode-level false-positive
//!   rate, `P(exists t: eta_t > tau_t)`, is not bounded by `delta`: it can approach `T * delta` over `T`
//!   steps. This is the reference code's time-varying variant; it is here to be measured against the
//!   band, not as a default.
//! - [`ThresholdRule::Band`]: a simultaneous band by split functional conformal prediction (as the
//!   time-varying bands of FAIL-Detect). The first `floor(M / 2)` calibration episodes fit a centre
//!   `mu_t` (mean of `eta_t`) and a scale `sigma_t` (population standard deviation, floored at
//!   a fraction of its mean over steps, [`SCALE_FLOOR`] unless the calibration says otherwise
//!   (`CalibrationOptions::band_floor`), and at `1e-9`); the other episodes give the scores
//!   `s_i = max_t (eta^i_t - mu_t) / sigma_t`, and `q` is their conformal quantile at `delta`. The band
//!   is `tau_t = mu_t + q sigma_t`. **Guarantee: per episode.** `mu` and `sigma` are fixed functions of
//!   `t` once the first half is drawn, so for a new success exchangeable with the second half,
//!   `P(exists t: eta_t > tau_t) <= delta`, as for the constant threshold, while the band's shape follows
//!   the successes' growth. It costs half the calibration episodes for the quantile (`M = 50` leaves 25:
//!   the largest of them at `delta = 0.05`).
//!
//! Past the last step that the calibration episodes reach (`mu`, `sigma` need two fitting episodes,
//! the per-step quantile enough episodes for its rank), the last defined value is carried forward; the
//! guarantees above hold for any fixed function of `t`, so they are unaffected.
//!
//! A [`TimeVarying`] threshold is applied as a **margin**: [`TimeVarying::margins`] maps the cumulative
//! series to `eta_t - tau_t` (per step) or `(eta_t - mu_t) / sigma_t` (band), and the episode alarms when
//! the margin exceeds the calibration's `threshold` (0 for per step, `q` for the band) -- exactly when
//! `eta_t > tau_t`. The offline metrics ([`crate::evaluate`]) then run unchanged on margins, and AUROC
//! ranks episodes by their largest margin.

use serde::{Deserialize, Serialize};

use crate::calibration::{check_scores, conformal_rank, threshold};
use crate::{MonitorError, QuantileRule, Result};

/// The default floor of the band's scale, relative to its mean over steps: keeps the first steps
/// (where every success's sum is near 0) from dividing by almost nothing. A larger floor flattens
/// the band's early part towards `mu_t + q * floor`; a floor far above 1 makes the band the centre
/// `mu_t` shifted by a constant. Any floor keeps the band's guarantee (the scale stays a fixed
/// function of `t` once the fitting half is drawn).
pub const SCALE_FLOOR: f64 = 0.1;

/// How the alarm threshold depends on the inference step (see the [module docs](self)).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ThresholdRule {
    /// One threshold for every step (the thesis's; the default).
    #[default]
    Constant,
    /// The conformal quantile of the calibration sums at each step (a per-step guarantee only).
    PerStep,
    /// A split-conformal band `mu_t + q sigma_t` (an episode-level guarantee).
    Band,
}

impl ThresholdRule {
    /// Its name: `constant`, `per-step` or `band`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Constant => "constant",
            Self::PerStep => "per-step",
            Self::Band => "band",
        }
    }

    /// The rule named `name`.
    ///
    /// # Errors
    /// [`MonitorError::InvalidConfig`] naming the value and the choices.
    pub fn from_name(name: &str) -> Result<Self> {
        match name {
            "constant" => Ok(Self::Constant),
            "per-step" => Ok(Self::PerStep),
            "band" => Ok(Self::Band),
            other => Err(MonitorError::InvalidConfig {
                field: "threshold rule",
                value: other.to_owned(),
                reason: "expected constant, per-step or band".to_owned(),
            }),
        }
    }
}

impl std::fmt::Display for ThresholdRule {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A fitted time-varying threshold (see the [module docs](self)).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimeVarying {
    /// [`ThresholdRule::PerStep`] or [`ThresholdRule::Band`].
    pub rule: ThresholdRule,
    /// The threshold `tau_t` on the cumulative score at each inference step `t` (the last one holds for
    /// every later step).
    pub thresholds: Vec<f64>,
    /// The band's centre `mu_t` (empty for per step).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub center: Vec<f64>,
    /// The band's floored scale `sigma_t` (empty for per step).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub scale: Vec<f64>,
    /// The band's quantile `q` of the normalised maxima (0 for per step).
    pub quantile: f64,
    /// How many of the first calibration episodes fitted `mu` and `sigma` (0 for per step).
    pub fit_episodes: usize,
}

/// What fitting a time-varying rule gives: the threshold, the threshold on margins, and the scores the
/// margin threshold is the quantile of.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Fitted {
    pub time_varying: TimeVarying,
    /// The threshold on margins (0 for per step, `q` for the band).
    pub margin_threshold: f64,
    /// Per step: every episode's largest margin; band: the second half's normalised maxima.
    pub scores: Vec<f64>,
}

fn at(v: &[f64], t: usize) -> f64 {
    v[t.min(v.len() - 1)]
}

impl TimeVarying {
    /// The threshold on the cumulative score at inference step `t`.
    pub fn threshold_at(&self, t: usize) -> f64 {
        at(&self.thresholds, t)
    }

    /// The margin of cumulative score `cumulative` at step `t`: `eta_t - tau_t` (per step) or
    /// `(eta_t - mu_t) / sigma_t` (band). The episode alarms when it exceeds the calibration's threshold.
    pub fn margin(&self, t: usize, cumulative: f64) -> f64 {
        match self.rule {
            ThresholdRule::Band => (cumulative - at(&self.center, t)) / at(&self.scale, t),
            ThresholdRule::PerStep | ThresholdRule::Constant => cumulative - self.threshold_at(t),
        }
    }

    /// [`TimeVarying::margin`] at every step of a cumulative series.
    pub fn margins(&self, cumulative: &[f64]) -> Vec<f64> {
        cumulative
            .iter()
            .enumerate()
            .map(|(t, &c)| self.margin(t, c))
            .collect()
    }

    /// Fits `rule` (per step or band) on the cumulative series of successful calibration episodes.
    ///
    /// # Errors
    /// [`MonitorError::Empty`] without episodes or with an empty series; [`MonitorError::NonFinite`];
    /// [`MonitorError::TooFewCalibrationEpisodes`] when even the first step (per step) or the second half
    /// (band) is too small for the conformal rank; [`MonitorError::InvalidConfig`] for
    /// [`ThresholdRule::Constant`], which has no time-varying fit, and for a band floor (relative to
    /// the mean scale) that is negative or not finite.
    pub(crate) fn fit(
        rule: ThresholdRule,
        series: &[Vec<f64>],
        delta: f64,
        quantile: QuantileRule,
        band_floor: f64,
    ) -> Result<Fitted> {
        if series.is_empty() {
            return Err(MonitorError::Empty {
                what: "calibration series",
            });
        }
        for s in series {
            check_scores("calibration cumulative series", s)?;
        }
        match rule {
            ThresholdRule::PerStep => per_step(series, delta, quantile),
            ThresholdRule::Band => {
                check_band_floor(band_floor)?;
                band(series, delta, quantile, band_floor)
            }
            ThresholdRule::Constant => Err(MonitorError::InvalidConfig {
                field: "threshold rule",
                value: "constant".to_owned(),
                reason: "a constant threshold is not time-varying".to_owned(),
            }),
        }
    }
}

fn per_step(series: &[Vec<f64>], delta: f64, quantile: QuantileRule) -> Result<Fitted> {
    let longest = series.iter().map(Vec::len).max().unwrap_or(0);
    let mut thresholds = Vec::with_capacity(longest);
    let mut column = Vec::with_capacity(series.len());
    for t in 0..longest {
        column.clear();
        column.extend(series.iter().filter_map(|s| s.get(t).copied()));
        let enough = match quantile {
            QuantileRule::Conformal => conformal_rank(column.len(), delta)? <= column.len(),
            QuantileRule::Plain => !column.is_empty(),
        };
        if !enough {
            if t == 0 {
                // The conformal rank's error names the smallest M that works.
                threshold(&column, delta, quantile)?;
            }
            break;
        }
        thresholds.push(threshold(&column, delta, quantile)?);
    }
    let time_varying = TimeVarying {
        rule: ThresholdRule::PerStep,
        thresholds,
        center: Vec::new(),
        scale: Vec::new(),
        quantile: 0.0,
        fit_episodes: 0,
    };
    let scores = series
        .iter()
        .map(|s| max_of(&time_varying.margins(s)))
        .collect();
    Ok(Fitted {
        time_varying,
        margin_threshold: 0.0,
        scores,
    })
}

fn max_of(v: &[f64]) -> f64 {
    v.iter()
        .copied()
        .reduce(f64::max)
        .unwrap_or(f64::NEG_INFINITY)
}

/// A band floor must be a finite fraction `>= 0` of the mean scale.
fn check_band_floor(floor: f64) -> Result<()> {
    if floor.is_finite() && floor >= 0.0 {
        Ok(())
    } else {
        Err(MonitorError::InvalidConfig {
            field: "band_floor",
            value: floor.to_string(),
            reason: "the band's scale floor is a fraction >= 0 of its mean scale".to_owned(),
        })
    }
}

fn band(series: &[Vec<f64>], delta: f64, quantile: QuantileRule, floor: f64) -> Result<Fitted> {
    let fit_episodes = series.len() / 2;
    let (fit, rest) = series.split_at(fit_episodes);
    if fit.len() < 2 {
        return Err(MonitorError::Empty {
            what: "band fit (needs at least 4 calibration episodes: two fit the centre and scale)",
        });
    }
    let longest = fit.iter().map(Vec::len).max().unwrap_or(0);
    let (mut center, mut scale) = (Vec::with_capacity(longest), Vec::with_capacity(longest));
    for t in 0..longest {
        let column: Vec<f64> = fit.iter().filter_map(|s| s.get(t).copied()).collect();
        if column.len() < 2 {
            break;
        }
        let n = column.len() as f64;
        let mean = column.iter().sum::<f64>() / n;
        let var = column.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n;
        center.push(mean);
        scale.push(var.sqrt());
    }
    let mean_scale = scale.iter().sum::<f64>() / scale.len() as f64;
    let floor = (floor * mean_scale).max(1e-9);
    for s in &mut scale {
        *s = s.max(floor);
    }
    let mut time_varying = TimeVarying {
        rule: ThresholdRule::Band,
        thresholds: Vec::new(),
        center,
        scale,
        quantile: 0.0,
        fit_episodes,
    };
    let scores: Vec<f64> = rest
        .iter()
        .map(|s| max_of(&time_varying.margins(s)))
        .collect();
    let q = threshold(&scores, delta, quantile)?;
    time_varying.quantile = q;
    time_varying.thresholds = (time_varying.center.iter())
        .zip(&time_varying.scale)
        .map(|(m, s)| m + q * s)
        .collect();
    Ok(Fitted {
        time_varying,
        margin_threshold: q,
        scores,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Episode `i` grows linearly at rate `1 + i / n`, for `len` steps.
    fn ramps(n: usize, len: usize) -> Vec<Vec<f64>> {
        (0..n)
            .map(|i| {
                let rate = 1.0 + i as f64 / n as f64;
                (0..len).map(|t| rate * t as f64).collect()
            })
            .collect()
    }

    #[test]
    fn per_step_thresholds_are_the_conformal_quantile_of_each_column() {
        let series = ramps(40, 5);
        let f = TimeVarying::fit(
            ThresholdRule::PerStep,
            &series,
            0.05,
            QuantileRule::Conformal,
            SCALE_FLOOR,
        )
        .unwrap();
        // rank ceil(41 * 0.95) = 39: the rate of episode 38 = 1.95.
        for (t, &tau) in f.time_varying.thresholds.iter().enumerate() {
            assert!((tau - 1.95 * t as f64).abs() < 1e-12, "{t}: {tau}");
        }
        assert_eq!(f.margin_threshold, 0.0);
        // Episode 39 exceeds its per-step threshold from step 1 on; episode 0 never.
        let m = f.time_varying.margins(&series[39]);
        assert!(m[1] > 0.0 && m[0] <= 0.0);
        assert!(f.time_varying.margins(&series[0]).iter().all(|&x| x <= 0.0));
    }

    #[test]
    fn per_step_stops_where_too_few_episodes_run_and_carries_the_last_value() {
        // 20 episodes of 3 steps, 5 of 6: from step 3 only 5 run (rank 6 > 5), so tau stops at step 2.
        let mut series = ramps(20, 3);
        series.extend(ramps(5, 6));
        let f = TimeVarying::fit(
            ThresholdRule::PerStep,
            &series,
            0.05,
            QuantileRule::Conformal,
            SCALE_FLOOR,
        )
        .unwrap();
        assert_eq!(f.time_varying.thresholds.len(), 3);
        assert_eq!(
            f.time_varying.threshold_at(10),
            f.time_varying.thresholds[2]
        );
        let too_few = ramps(10, 3);
        assert!(matches!(
            TimeVarying::fit(
                ThresholdRule::PerStep,
                &too_few,
                0.05,
                QuantileRule::Conformal,
                SCALE_FLOOR
            ),
            Err(MonitorError::TooFewCalibrationEpisodes { .. })
        ));
    }

    #[test]
    fn the_band_is_centre_plus_q_scales_and_alarms_exactly_above_it() {
        let series = ramps(50, 8);
        let f = TimeVarying::fit(
            ThresholdRule::Band,
            &series,
            0.05,
            QuantileRule::Conformal,
            SCALE_FLOOR,
        )
        .unwrap();
        let tv = &f.time_varying;
        assert_eq!(tv.fit_episodes, 25);
        assert_eq!(f.scores.len(), 25);
        // 25 scores: rank ceil(26 * 0.95) = 25, the largest.
        let largest = f.scores.iter().copied().fold(f64::MIN, f64::max);
        assert_eq!(f.margin_threshold, largest);
        for t in 0..8 {
            let tau = tv.center[t] + tv.quantile * tv.scale[t];
            assert!((tv.threshold_at(t) - tau).abs() < 1e-12);
            // A margin above q is a cumulative above tau_t and the reverse.
            for c in [tau - 1e-6, tau + 1e-6] {
                assert_eq!(tv.margin(t, c) > f.margin_threshold, c > tau, "{t} {c}");
            }
        }
        // Step 0: every sum is 0, the scale is floored, the centre is 0.
        assert_eq!(tv.center[0], 0.0);
        assert!(tv.scale[0] > 0.0);
    }

    #[test]
    fn the_band_bounds_the_episode_false_positive_rate_on_fresh_episodes() {
        use rand::Rng as _;
        // Random walks with positive steps of random rates: fresh calibration and test sets each split;
        // the mean episode-level FPR of the band stays <= delta (+ 3 SE), the per-step rule's exceeds it.
        let mut rng = vigil_core::rng::seeded(7);
        let walk = |rng: &mut vigil_core::rng::Pcg64| -> Vec<f64> {
            let rate: f64 = rng.random_range(0.5..1.5);
            let mut c = 0.0;
            (0..20)
                .map(|t| {
                    if t > 0 {
                        c += rate * rng.random_range(0.0..2.0);
                    }
                    c
                })
                .collect()
        };
        let (mut band_fpr, mut step_fpr) = (Vec::new(), Vec::new());
        for _ in 0..200 {
            let cal: Vec<Vec<f64>> = (0..50).map(|_| walk(&mut rng)).collect();
            let test: Vec<Vec<f64>> = (0..200).map(|_| walk(&mut rng)).collect();
            for (rule, out) in [
                (ThresholdRule::Band, &mut band_fpr),
                (ThresholdRule::PerStep, &mut step_fpr),
            ] {
                let f = TimeVarying::fit(rule, &cal, 0.05, QuantileRule::Conformal, SCALE_FLOOR)
                    .unwrap();
                let alarms = test
                    .iter()
                    .filter(|s| max_of(&f.time_varying.margins(s)) > f.margin_threshold)
                    .count();
                out.push(alarms as f64 / test.len() as f64);
            }
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let sd = |v: &[f64]| {
            let m = mean(v);
            (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
        };
        let se = sd(&band_fpr) / (band_fpr.len() as f64).sqrt();
        assert!(
            mean(&band_fpr) <= 0.05 + 3.0 * se,
            "band {}",
            mean(&band_fpr)
        );
        assert!(
            mean(&step_fpr) > 0.05 + 3.0 * se,
            "per step {}",
            mean(&step_fpr)
        );
    }

    #[test]
    fn rule_names_round_trip() {
        for rule in [
            ThresholdRule::Constant,
            ThresholdRule::PerStep,
            ThresholdRule::Band,
        ] {
            assert_eq!(ThresholdRule::from_name(rule.name()).unwrap(), rule);
        }
        assert!(ThresholdRule::from_name("linear").is_err());
    }
}
