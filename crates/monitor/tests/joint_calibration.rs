//! The joint STAC OR VLM calibration keeps the combined false-positive rate below delta over random
//! calibration / test splits, where calibrating STAC alone at delta and OR-ing the VLM does not.

use rand::seq::SliceRandom as _;
use rand::{Rng as _, SeedableRng as _};
use vigil_monitor::{Calibration, JointCalibration, QuantileRule, StacConfig};

#[test]
fn joint_calibration_bounds_the_combined_fpr() {
    let delta = 0.2;
    let (pool_size, m, splits): (usize, u32, u32) = (400, 50, 1000);
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    // Successful episodes: a STAC score and whether the VLM (falsely) flags the episode, 5 % of the time,
    // more often when the STAC score is high (the detectors are correlated).
    let pool: Vec<(f64, bool)> = (0..pool_size)
        .map(|_| {
            let score: f64 = rng.random_range(0.0..10.0);
            let flagged = rng.random_bool(0.02 + 0.006 * score);
            (score, flagged)
        })
        .collect();
    let (mut joint_fpr, mut naive_fpr, mut skipped) = (0.0, 0.0, 0u32);
    let mut order: Vec<usize> = (0..pool_size).collect();
    for _ in 0..splits {
        order.shuffle(&mut rng);
        let (cal, test) = order.split_at(m as usize);
        let scores: Vec<f64> = cal.iter().map(|&i| pool[i].0).collect();
        let flags: Vec<bool> = cal.iter().map(|&i| pool[i].1).collect();
        let alone = Calibration::stac(
            &StacConfig::default(),
            scores,
            delta,
            QuantileRule::Conformal,
        )
        .unwrap();
        let naive_tau = alone.threshold;
        let fpr = |tau: f64| {
            test.iter()
                .filter(|&&i| pool[i].1 || pool[i].0 > tau)
                .count() as f64
                / test.len() as f64
        };
        naive_fpr += fpr(naive_tau);
        let Ok(joint) = JointCalibration::new(alone, flags, delta, serde_json::json!({})) else {
            // The VLM alone used up delta on this calibration set: the conformal threshold is
            // +infinity and the combination refuses to run, so it raises no alarm (FPR 0 on this split,
            // which is what keeps the guarantee unconditional).
            skipped += 1;
            continue;
        };
        joint_fpr += fpr(joint.stac_threshold);
    }
    let n = f64::from(splits);
    let (joint_fpr, naive_fpr) = (joint_fpr / n, naive_fpr / n);
    // Monte Carlo slack on the mean over splits: given its calibration set a split's FPR has a standard
    // deviation of about sqrt(delta (1 - delta) / (M + 2)) (the conformal coverage is Beta distributed).
    let slack = 3.0 * (delta * (1.0 - delta) / (f64::from(m + 2) * n)).sqrt();
    assert!(skipped < splits / 10, "{skipped} splits refused");
    assert!(
        joint_fpr <= delta + slack,
        "joint FPR {joint_fpr} > {delta} + {slack}"
    );
    assert!(
        naive_fpr > delta + slack,
        "naive FPR {naive_fpr} should exceed delta"
    );
}
