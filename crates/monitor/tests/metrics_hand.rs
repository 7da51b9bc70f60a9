//! Metrics on a hand-made set of episodes (positive = failed episode).

use vigil_monitor::{EpisodeScores, evaluate, roc_curve};

fn ep(failed: bool, cumulative: &[f64]) -> EpisodeScores {
    EpisodeScores::new(failed, cumulative.to_vec())
}

fn close(a: Option<f64>, b: f64) -> bool {
    a.is_some_and(|a| (a - b).abs() < 1e-12)
}

#[test]
fn counts_rates_auroc_and_detection_times() {
    let mut e0 = ep(true, &[0.0, 0.5, 1.2, 2.0]); // TP, first flagged step 2 (env step 16)
    e0.env_steps = Some(vec![0, 8, 16, 24]);
    let mut e2 = ep(true, &[0.0, 1.5, 3.0]); // TP, step 1 (env step 8)
    e2.env_steps = Some(vec![0, 8, 16]);
    let episodes = vec![
        e0,
        ep(true, &[0.0, 0.3, 0.6]), // FN (max 0.6)
        e2,
        ep(false, &[0.0, 0.2, 0.4]), // TN
        ep(false, &[0.0, 0.9, 1.1]), // FP
        ep(false, &[0.0, 0.6]),      // TN (max 0.6, tied with the FN)
        ep(false, &[0.0, 1.0]),      // TN: exactly at the threshold is not an alarm
    ];
    let m = evaluate(&episodes, 1.0).unwrap();
    assert_eq!((m.tp, m.fn_, m.fp, m.tn, m.n_episodes), (2, 1, 1, 3, 7));
    assert!(close(m.tpr, 2.0 / 3.0) && close(m.fnr, 1.0 / 3.0));
    assert!(close(m.tnr, 0.75) && close(m.fpr, 0.25));
    assert!((m.accuracy - 5.0 / 7.0).abs() < 1e-12);
    assert!(close(m.balanced_accuracy, 17.0 / 24.0));
    assert!(close(m.f1, 4.0 / 6.0));
    // Max scores: failed {2.0, 0.6, 3.0}, successful {0.4, 1.1, 0.6, 1.0}.
    // Pairs won: 2.0 -> 4, 0.6 -> 1 + tie 0.5, 3.0 -> 4; total 9.5 of 12.
    assert!(close(m.auroc, 9.5 / 12.0), "{:?}", m.auroc);
    assert!(close(m.detection_time_mean, 1.5) && close(m.detection_time_std, 0.5));
    assert!(close(m.detection_time_env_mean, 12.0) && close(m.detection_time_env_std, 4.0));

    let json = serde_json::to_value(&m).unwrap();
    assert_eq!(json["fn"], 1);
    assert!(json.get("fn_").is_none());
    let back: vigil_monitor::Metrics = serde_json::from_value(json).unwrap();
    assert_eq!(back, m);

    let scores: Vec<f64> = episodes.iter().map(EpisodeScores::max_score).collect();
    let labels: Vec<bool> = episodes.iter().map(|e| e.failed).collect();
    let roc = roc_curve(&scores, &labels).unwrap();
    assert_eq!(roc.first(), Some(&(0.0, 0.0)));
    assert_eq!(roc.last(), Some(&(1.0, 1.0)));
    // Trapezoid area of the curve equals the Mann-Whitney AUROC (ties as diagonal segments).
    let area: f64 = roc
        .windows(2)
        .map(|w| (w[1].0 - w[0].0) * (w[1].1 + w[0].1) / 2.0)
        .sum();
    assert!(close(m.auroc, area), "{area}");
}

#[test]
fn undefined_rates_are_none() {
    let m = evaluate(&[ep(false, &[0.0, 2.0]), ep(false, &[0.0, 0.1])], 1.0).unwrap();
    assert_eq!((m.tp, m.fn_, m.fp, m.tn), (0, 0, 1, 1));
    assert_eq!(
        (m.tpr, m.fnr, m.balanced_accuracy, m.auroc),
        (None, None, None, None)
    );
    assert_eq!(m.fpr, Some(0.5));
    assert_eq!((m.detection_time_mean, m.detection_time_std), (None, None));
    // No env_steps on a true positive: no env-step detection time.
    let m = evaluate(&[ep(true, &[0.0, 2.0])], 1.0).unwrap();
    assert_eq!(
        (m.detection_time_mean, m.detection_time_env_mean),
        (Some(1.0), None)
    );
    assert!(evaluate(&[], 1.0).is_err());
    assert!(evaluate(&[ep(true, &[])], 1.0).is_err());
}
