//! The conformal rule's marginal FPR guarantee, checked by simulation.
//!
//! Setup: 1,000 seeded splits; each draws M = 50 calibration and T = 200 test episode scores iid
//! Uniform(0, 1) (exchangeable; the rules are rank-based, so the distribution does not matter for the
//! conformal rule, and with uniform scores the plain rule's expectation is exact too). delta = 0.05.
//!
//! Expected values: with continuous iid scores, `F(X_(r)) ~ Beta(r, M + 1 - r)`, so the conformal rule
//! (r = ceil(51 * 0.95) = 49) has `E[FPR] = 1 - 49/51 = 2/51 = 0.0392 <= delta`. The plain rule
//! (numpy.quantile: position 0.95 * 49 = 46.55 between the 47th and 48th smallest) has
//! `E[FPR] = 1 - (0.45 * 47 + 0.55 * 48) / 51 = 3.45/51 = 0.0676 > delta`.
//!
//! Slack: the per-split FPR has variance `Var(F(X_(r))) + E[p(1 - p)] / T` ~ 7.3e-4 + 1.9e-4 (Beta(49, 2)
//! variance plus the binomial term), i.e. a standard deviation ~ 0.030 per split and a standard error of
//! the mean ~ 0.00096 over 1,000 splits. We estimate the standard error from the splits themselves and
//! allow 3 of them: the conformal mean FPR must be <= delta + 3 SE, and each rule's mean must be within
//! 4 SE of its exact expectation.

use rand::Rng as _;
use vigil_monitor::{QuantileRule, threshold};

#[test]
fn conformal_rule_controls_the_fpr_and_plain_does_not() {
    const SPLITS: usize = 1_000;
    const M: usize = 50;
    const T: usize = 200;
    const DELTA: f64 = 0.05;
    let mut rng = vigil_core::rng::seeded(0x5eed_c0f0);
    let mut fpr = [Vec::with_capacity(SPLITS), Vec::with_capacity(SPLITS)];
    let rules = [QuantileRule::Conformal, QuantileRule::Plain];
    for _ in 0..SPLITS {
        let cal: Vec<f64> = (0..M).map(|_| rng.random::<f64>()).collect();
        let test: Vec<f64> = (0..T).map(|_| rng.random::<f64>()).collect();
        for (rule, out) in rules.iter().zip(fpr.iter_mut()) {
            let thr = threshold(&cal, DELTA, *rule).unwrap();
            let alarms = test.iter().filter(|&&s| s > thr).count();
            out.push(alarms as f64 / T as f64);
        }
    }
    let mean_se = |v: &[f64]| {
        let n = v.len() as f64;
        let mean = v.iter().sum::<f64>() / n;
        let var = v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (n - 1.0);
        (mean, (var / n).sqrt())
    };
    let (conf, conf_se) = mean_se(&fpr[0]);
    let (plain, plain_se) = mean_se(&fpr[1]);
    assert!(
        conf_se < 0.0015 && plain_se < 0.0015,
        "{conf_se} {plain_se}"
    );
    assert!(
        conf <= DELTA + 3.0 * conf_se,
        "conformal mean FPR {conf} > {DELTA} + 3 SE"
    );
    assert!(
        (conf - 2.0 / 51.0).abs() < 4.0 * conf_se,
        "conformal mean FPR {conf} vs 2/51"
    );
    assert!(
        (plain - 3.45 / 51.0).abs() < 4.0 * plain_se,
        "plain mean FPR {plain} vs 3.45/51"
    );
    assert!(plain > conf, "plain {plain} <= conformal {conf}");
}

#[test]
fn split_check_agrees_with_the_simulation_and_rejects_bad_sizes() {
    let mut rng = vigil_core::rng::seeded(7);
    let scores: Vec<f64> = (0..150).map(|_| rng.random::<f64>()).collect();
    let c =
        vigil_monitor::split_check(&scores, 50, 0.05, QuantileRule::Conformal, 1_000, 1).unwrap();
    assert!(c.within_bound, "{c:?}");
    assert!((c.conformal_expectation - 2.0 / 51.0).abs() < 1e-12);
    let p = vigil_monitor::split_check(&scores, 50, 0.05, QuantileRule::Plain, 1_000, 1).unwrap();
    assert!(p.mean_fpr > c.mean_fpr, "{p:?} vs {c:?}");
    let again =
        vigil_monitor::split_check(&scores, 50, 0.05, QuantileRule::Conformal, 1_000, 1).unwrap();
    assert_eq!(again, c, "seeded");
    assert!(
        vigil_monitor::split_check(&scores, 150, 0.05, QuantileRule::Conformal, 10, 1).is_err()
    );
}
