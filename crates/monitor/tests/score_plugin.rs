//! A score registered from outside the crate (`examples/endpoint_spread.rs`) is scored, calibrated,
//! saved, reloaded and evaluated like the built-in ones.

#[allow(dead_code)] // the example's `main`
#[path = "../examples/endpoint_spread.rs"]
mod example;

use std::path::Path;

use vigil_monitor::{
    Calibration, EpisodeScores, MonitorError, QuantileRule, ScoreGroup, ScoreKind, ScoreRegistry,
    read_rollouts,
};

fn fixture(name: &str) -> std::path::PathBuf {
    Path::new("tests/fixtures/rollouts").join(name)
}

/// The spread of the final actions, computed directly from the recorded `[T, B, h, A]` samples.
fn by_hand(ep: &vigil_monitor::RolloutEpisode, t: usize) -> f64 {
    let (b_count, h, a) = (ep.batch, ep.horizon, ep.action_dim);
    let ends: Vec<Vec<f64>> = (0..b_count)
        .map(|b| {
            let at = ((t * b_count + b) * h + h - 1) * a;
            ep.samples[at..at + a]
                .iter()
                .map(|v| f64::from(*v))
                .collect()
        })
        .collect();
    let mean: Vec<f64> = (0..a)
        .map(|d| ends.iter().map(|e| e[d]).sum::<f64>() / b_count as f64)
        .collect();
    let sq: f64 = ends
        .iter()
        .map(|e| (0..a).map(|d| (e[d] - mean[d]).powi(2)).sum::<f64>())
        .sum();
    (sq / b_count as f64).sqrt()
}

#[test]
fn the_endpoint_spread_scores_each_step_by_hand() {
    let registry = example::registry().unwrap();
    let scorer = registry
        .scorer(registry.config("endpoint-spread").unwrap(), None)
        .unwrap();
    assert_eq!(
        (scorer.kind(), scorer.name()),
        (ScoreKind::Custom, "endpoint-spread")
    );
    let episodes = read_rollouts(&fixture("ood")).unwrap();
    let ep = &episodes[0];
    let steps = scorer.step_scores(ep).unwrap();
    assert_eq!(steps.len(), ep.steps());
    for (t, s) in steps.iter().enumerate() {
        let want = by_hand(ep, t);
        assert!(
            (s.unwrap() - want).abs() <= 1e-9 * want.max(1.0),
            "step {t}"
        );
    }
    assert!(
        steps.iter().all(|s| s.unwrap() > 0.0),
        "B = 8 samples disagree"
    );
    let cumulative = scorer.cumulative(ep).unwrap();
    let sum: f64 = steps.iter().flatten().sum();
    assert!((cumulative.last().unwrap() - sum).abs() <= 1e-9 * sum);
    assert_eq!(registry.group("endpoint-spread"), ScoreGroup::Baseline);
    // Only the first two chunks of each step: another value.
    let two = vigil_monitor::ScoreConfig {
        batch_limit: Some(2),
        ..registry.config("endpoint-spread").unwrap()
    };
    let two = registry.scorer(two, None).unwrap().step_scores(ep).unwrap();
    assert_ne!(two, steps);
}

#[test]
fn the_example_calibrates_saves_reloads_and_evaluates_it() {
    let out = tempfile::tempdir().unwrap();
    let evaluation = example::run(&fixture("id"), &fixture("ood"), out.path()).unwrap();

    // The calibration file names the registered score; the built-in registry alone cannot load it.
    let file = out.path().join("endpoint-spread.json");
    let calibration = Calibration::load(&file).unwrap();
    assert_eq!(calibration.score_name, "endpoint-spread");
    assert_eq!(calibration.config["score"]["kind"], "custom");
    assert_eq!(calibration.config["score"]["name"], "endpoint-spread");
    assert_eq!(calibration.config["batch"], 8);
    let err = ScoreRegistry::builtin()
        .from_calibration(&calibration, None)
        .map(|_| ())
        .unwrap_err();
    assert!(matches!(err, MonitorError::UnknownScore { .. }), "{err}");

    // Its threshold is the conformal quantile of the final cumulative scores of the id successes.
    let registry = example::registry().unwrap();
    let scorer = registry.from_calibration(&calibration, None).unwrap();
    let id = read_rollouts(&fixture("id")).unwrap();
    let successes: Vec<_> = id.iter().filter(|e| e.success).collect();
    let finals: Vec<f64> = successes
        .iter()
        .map(|e| *scorer.cumulative(e).unwrap().last().unwrap())
        .collect();
    assert_eq!(calibration.scores, finals);
    assert_eq!(
        calibration.threshold,
        vigil_monitor::threshold(&finals, 0.25, QuantileRule::Conformal).unwrap()
    );
    let mut sorted = finals.clone();
    sorted.sort_by(f64::total_cmp);
    assert_eq!(
        calibration.threshold, sorted[2],
        "rank ceil(4 * 0.75) = 3 of 3"
    );

    // Rows: stac-mmd first (registry order), then the plug-in; per split and the pool.
    let rows: Vec<(&str, &str)> = evaluation
        .report
        .results
        .iter()
        .map(|r| (r.score.as_str(), r.split.as_str()))
        .collect();
    assert_eq!(
        rows,
        [
            ("stac-mmd", "id"),
            ("stac-mmd", "ood"),
            ("stac-mmd", "pooled"),
            ("endpoint-spread", "id"),
            ("endpoint-spread", "ood"),
            ("endpoint-spread", "pooled"),
        ]
    );
    // The pooled row is `evaluate` of every episode's cumulative spread at the threshold.
    let ood = read_rollouts(&fixture("ood")).unwrap();
    let episodes: Vec<EpisodeScores> = id
        .iter()
        .chain(&ood)
        .map(|e| EpisodeScores {
            failed: !e.success,
            cumulative: scorer.cumulative(e).unwrap(),
            env_steps: Some(e.env_steps.clone()),
            steps: Some(e.steps()),
            last_progress: e.last_progress_step(),
        })
        .collect();
    let want = vigil_monitor::evaluate(&episodes, calibration.threshold).unwrap();
    assert_eq!(evaluation.report.results[5].metrics, want);
    assert_eq!((want.n_episodes, want.tp + want.fn_), (6, 3));
    assert!(
        out.path()
            .join("report/cumulative-endpoint-spread.png")
            .exists()
    );
}
