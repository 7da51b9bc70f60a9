//! The streaming detector agrees with the offline computation, latches its alarm and resets.

use rand::Rng as _;
use vigil_monitor::{
    Calibration, QuantileRule, StacConfig, StacDetector, StacScorer, cumulative_scores,
    first_exceedance,
};

const H: usize = 16;
const A: usize = 2;

/// An episode of `steps` batches, `B` chunks each, that turns erratic after `calm_steps`.
fn episode(seed: u64, steps: usize, batch: usize, calm_steps: usize) -> Vec<Vec<f32>> {
    let mut rng = vigil_core::rng::seeded(seed);
    (0..steps)
        .map(|s| {
            let jump = if s >= calm_steps {
                40.0 * rng.random::<f32>()
            } else {
                0.0
            };
            (0..batch * H * A)
                .map(|i| {
                    let t = ((i / A) % H + s * 8) as f32;
                    200.0 + t * 2.0 + jump + 3.0 * rng.random::<f32>()
                })
                .collect()
        })
        .collect()
}

#[test]
fn streaming_equals_offline_and_the_alarm_latches() {
    let config = StacConfig::default();
    let batch = 12;
    let batches = episode(3, 10, batch, 5);
    let mut scorer = StacScorer::new(config.clone()).unwrap();
    let distances: Vec<f64> = batches
        .windows(2)
        .map(|w| scorer.distance(&w[0], batch, &w[1], batch).unwrap())
        .collect();
    let cumulative = cumulative_scores(&distances);
    // A threshold crossed mid-episode.
    let threshold = f64::midpoint(cumulative[4], cumulative[9]);
    let first = first_exceedance(&cumulative, threshold).unwrap();
    assert!(first > 4 && first <= 9);

    let mut det = StacDetector::from_config(config, threshold).unwrap();
    for round in 0..2 {
        for (t, b) in batches.iter().enumerate() {
            let v = det.observe(b, batch).unwrap();
            assert_eq!(v.step, t);
            assert_eq!(
                v.score,
                t.checked_sub(1).map(|i| distances[i]),
                "round {round} step {t}"
            );
            assert!((v.cumulative - cumulative[t]).abs() <= 1e-12 * cumulative[t].max(1.0));
            assert_eq!(v.alarm, t >= first);
            assert_eq!(v.first_alarm_step, (t >= first).then_some(first));
        }
        det.reset();
        assert_eq!(det.cumulative(), 0.0);
    }

    // With MMD the cumulative score never decreases; with the in-sample KL it can (a negative estimate),
    // and the alarm must stay on. The fixture's A = 3 case has a negative reverse KL (about -0.0079).
    let (config, prev, curr) = negative_rkl_case();
    let mut scorer = StacScorer::new(config.clone()).unwrap();
    let up = scorer.distance(&curr, 40, &prev, 32).unwrap();
    let down = scorer.distance(&prev, 32, &curr, 40).unwrap();
    assert!(up > 0.01 && down < -0.005, "{up} {down}");
    let mut det = StacDetector::from_config(config, up + down / 2.0).unwrap();
    assert!(!det.observe(&curr, 40).unwrap().alarm);
    assert!(det.observe(&prev, 32).unwrap().alarm);
    let v = det.observe(&curr, 40).unwrap();
    assert!(v.cumulative < det.threshold(), "{v:?}");
    assert!(v.alarm && v.first_alarm_step == Some(1), "{v:?}");
    det.reset();
    assert!(!det.observe(&curr, 40).unwrap().alarm);
}

#[test]
fn steady_state_reuses_buffers_and_batch_size_may_change() {
    let mut scorer = StacScorer::new(StacConfig::default()).unwrap();
    let a = episode(5, 3, 64, 1);
    scorer.distance(&a[0], 64, &a[1], 64).unwrap();
    let cap = scorer.scratch_capacity();
    assert!(cap > 0);
    for _ in 0..3 {
        scorer.distance(&a[1], 64, &a[2], 64).unwrap();
        assert_eq!(scorer.scratch_capacity(), cap);
    }
    // A smaller second batch fits in the same buffers.
    let small = episode(6, 1, 16, 1);
    scorer.distance(&a[0], 64, &small[0], 16).unwrap();
    assert_eq!(scorer.scratch_capacity(), cap);

    let mut det = StacDetector::from_config(StacConfig::default(), 10.0).unwrap();
    det.observe(&a[0], 64).unwrap();
    let v = det.observe(&small[0], 16).unwrap();
    assert!(v.score.is_some());
    assert!(det.observe(&small[0][..10], 16).is_err());
}

#[test]
fn a_time_varying_calibration_alarms_live_where_it_alarms_offline() -> anyhow::Result<()> {
    use vigil_monitor::{CalibrationOptions, ThresholdRule};
    let config = StacConfig::default();
    let batch = 8;
    let mut scorer = StacScorer::new(config.clone())?;
    let mut series = |seed: u64, calm: usize| -> anyhow::Result<(Vec<Vec<f32>>, Vec<f64>)> {
        let batches = episode(seed, 12, batch, calm);
        let d = batches
            .windows(2)
            .map(|w| scorer.distance(&w[0], batch, &w[1], batch))
            .collect::<Result<Vec<_>, _>>()?;
        Ok((batches, cumulative_scores(&d)))
    };
    // 40 calm calibration episodes; the STAC config is stored as the calibration's config.
    let cal_series = (0..40)
        .map(|i| Ok(series(100 + i, 12)?.1))
        .collect::<anyhow::Result<Vec<_>>>()?;
    for rule in [ThresholdRule::Band, ThresholdRule::PerStep] {
        let cal = Calibration::from_series(
            "stac-mmd",
            serde_json::to_value(&config)?,
            cal_series.clone(),
            &CalibrationOptions {
                threshold: rule,
                ..CalibrationOptions::default()
            },
        )?;
        for (seed, calm) in [(7, 12), (8, 4), (9, 2)] {
            let (batches, cumulative) = series(seed, calm)?;
            let want = cal.first_alarm(&cumulative);
            let mut det = StacDetector::new(&cal)?;
            let mut got = None;
            for b in &batches {
                got = det.observe(b, batch)?.first_alarm_step;
            }
            assert_eq!(got, want, "{rule} seed {seed}");
            if calm < 12 {
                assert!(want.is_some(), "{rule}: the erratic episode {seed} alarms");
            }
        }
        assert!(det_threshold_grows(&cal), "{rule}");
    }
    Ok(())
}

fn det_threshold_grows(cal: &Calibration) -> bool {
    let det = StacDetector::new(cal).unwrap();
    det.threshold_at(1) < det.threshold_at(10)
}

#[test]
fn detector_from_a_saved_calibration() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("cal.json");
    let scores: Vec<f64> = (0..30).map(|i| f64::from(i) * 0.1).collect();
    Calibration::stac(&StacConfig::default(), scores, 0.1, QuantileRule::Conformal)?.save(&path)?;
    let cal = Calibration::load(&path)?;
    let det = StacDetector::new(&cal)?;
    assert_eq!(det.threshold(), cal.threshold);
    assert_eq!(det.config(), &StacConfig::default());
    Ok(())
}

fn negative_rkl_case() -> (StacConfig, Vec<f32>, Vec<f32>) {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/stac_reference.json"
    ))
    .unwrap();
    let doc: serde_json::Value = serde_json::from_str(&text).unwrap();
    let case = &doc["cases"][1];
    assert_eq!(case["name"], "gripper_a3_dims01");
    let f32s = |k: &str| -> Vec<f32> {
        case[k]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap() as f32)
            .collect()
    };
    let config = StacConfig {
        horizon: 16,
        execution_horizon: 8,
        action_dim: 3,
        dims: Some(vec![0, 1]),
        statistic: vigil_monitor::Statistic::ReverseKl {
            bandwidth: vigil_monitor::KdeBandwidth::MaxEig,
        },
    };
    (config, f32s("prev"), f32s("curr"))
}
