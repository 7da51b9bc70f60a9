//! Calibration files: round trip, atomic save, errors that name the file and the field.

use vigil_monitor::{
    Calibration, CalibrationOptions, MonitorError, QuantileRule, StacConfig, ThresholdRule,
};

fn calibration() -> Calibration {
    let scores: Vec<f64> = (0..50)
        .map(|i| 1.0 + f64::from(i * 7 % 50) * 0.25)
        .collect();
    Calibration::stac(
        &StacConfig::default(),
        scores,
        0.05,
        QuantileRule::Conformal,
    )
    .unwrap()
}

#[test]
fn round_trip() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("sub/cal.json");
    let cal = calibration();
    // 49th smallest of 1.0 + 0.25 * {0..49}.
    assert_eq!(cal.threshold, 1.0 + 48.0 * 0.25);
    assert_eq!((cal.episodes, cal.score_name.as_str()), (50, "stac-mmd"));
    cal.save(&path)?;
    cal.save(&path)?; // overwrite
    assert_eq!(
        std::fs::read_dir(path.parent().unwrap())?.count(),
        1,
        "no temporary left"
    );
    let back = Calibration::load(&path)?;
    assert_eq!(back, cal);
    assert_eq!(back.stac_config()?, StacConfig::default());
    let text = std::fs::read_to_string(&path)?;
    assert!(text.contains("\"format_version\": 2") && text.contains("\"rule\": \"conformal\""));
    // A version-1 file (no statistic, rule or series fields) still loads.
    let mut v: serde_json::Value = serde_json::from_str(&text)?;
    v["format_version"] = 1.into();
    std::fs::write(&path, serde_json::to_string(&v)?)?;
    let old = Calibration::load(&path)?;
    assert_eq!((old.format_version, old.threshold), (1, cal.threshold));
    Ok(())
}

/// Successes whose cumulative score grows at rates 1.0 .. 1.49 for 8 steps.
fn series() -> Vec<Vec<f64>> {
    (0..50)
        .map(|i| {
            let rate = 1.0 + 0.01 * f64::from(i);
            (0..8).map(|t| rate * f64::from(t)).collect()
        })
        .collect()
}

#[test]
fn series_calibrations_round_trip_and_are_rederived_at_load() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    for rule in [
        ThresholdRule::Constant,
        ThresholdRule::PerStep,
        ThresholdRule::Band,
    ] {
        let options = CalibrationOptions {
            threshold: rule,
            ..CalibrationOptions::default()
        };
        let cal = Calibration::from_series("toy", serde_json::Value::Null, series(), &options)?;
        let path = dir.path().join(format!("{rule}.json"));
        cal.save(&path)?;
        assert_eq!(Calibration::load(&path)?, cal, "{rule}");
        assert_eq!(cal.options(), options);
        // The threshold on the cumulative score grows with the step for the time-varying rules.
        let (early, late) = (cal.threshold_at(1), cal.threshold_at(7));
        match rule {
            ThresholdRule::Constant => assert_eq!(early, late),
            _ => assert!(early < late, "{rule}: {early} vs {late}"),
        }
        // A tampered series no longer gives the stored threshold: the load names the field.
        let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path)?)?;
        v["series"][49][7] = 100.0.into();
        v["series"][48][7] = 100.0.into();
        v["series"][47][7] = 100.0.into();
        std::fs::write(&path, serde_json::to_string(&v)?)?;
        let msg = Calibration::load(&path).unwrap_err().to_string();
        assert!(
            msg.contains("`threshold`") || msg.contains("`time_varying`"),
            "{rule}: {msg}"
        );
    }
    // The constant rule on the maximum: the 49th smallest of 7 * rate.
    let cal = Calibration::from_series(
        "toy",
        serde_json::Value::Null,
        series(),
        &CalibrationOptions::default(),
    )?;
    assert!((cal.threshold - 7.0 * 1.48).abs() < 1e-12);
    // At a cut-off of 4 steps: 3 * 1.48.
    let cut = cal.recalibrate(&CalibrationOptions {
        cutoff: Some(4),
        ..cal.options()
    })?;
    assert!((cut.threshold - 3.0 * 1.48).abs() < 1e-12);
    assert_eq!(cut.first_alarm(&[0.0, 1.0, 2.0, 4.0, 100.0]), None);
    assert_eq!(cut.first_alarm(&[0.0, 1.0, 5.0]), Some(2));
    Ok(())
}

#[test]
fn the_band_floor_is_stored_raises_the_early_scale_and_is_checked() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let band = |floor: f64| CalibrationOptions {
        threshold: ThresholdRule::Band,
        band_floor: floor,
        ..CalibrationOptions::default()
    };
    let default = Calibration::from_series("toy", serde_json::Value::Null, series(), &band(0.1))?;
    let flat = Calibration::from_series("toy", serde_json::Value::Null, series(), &band(1.0))?;
    let (d, f) = (
        default.time_varying.as_ref().unwrap(),
        flat.time_varying.as_ref().unwrap(),
    );
    // The unfloored scale grows linearly from 0 (step 0's is 0, every later one above floor 0.1):
    // floor 1.0 lifts every early step to the mean scale and leaves the late ones alone.
    let mean = d.scale[1..].iter().sum::<f64>() / 8.0;
    assert!(f.scale[0] > d.scale[0] && f.scale[1] > d.scale[1]);
    assert!(f.scale.iter().all(|&s| s >= mean - 1e-12));
    assert_eq!(f.scale[7], d.scale[7]);
    // Stored, reloaded, and re-derived from the file's own floor.
    let path = dir.path().join("band.json");
    flat.save(&path)?;
    let text = std::fs::read_to_string(&path)?;
    assert!(text.contains("\"band_floor\": 1.0"), "{text}");
    assert_eq!(Calibration::load(&path)?, flat);
    assert_eq!(flat.options(), band(1.0));
    assert_eq!(flat.recalibrate(&band(0.1))?, default);
    // Files written before the option (no field) read the default floor.
    let mut v: serde_json::Value = serde_json::from_str(&text)?;
    v.as_object_mut().unwrap().remove("band_floor");
    std::fs::write(&path, serde_json::to_string(&v)?)?;
    let msg = Calibration::load(&path).unwrap_err().to_string();
    assert!(
        msg.contains("time_varying") || msg.contains("threshold"),
        "{msg}"
    );
    default.save(&path)?;
    let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path)?)?;
    v.as_object_mut().unwrap().remove("band_floor");
    std::fs::write(&path, serde_json::to_string(&v)?)?;
    assert_eq!(Calibration::load(&path)?.options(), band(0.1));
    // A negative or non-finite floor is named.
    for bad in [-0.5, f64::NAN] {
        let err = Calibration::from_series("toy", serde_json::Value::Null, series(), &band(bad))
            .unwrap_err();
        assert!(
            matches!(
                err,
                MonitorError::InvalidConfig {
                    field: "band_floor",
                    ..
                }
            ),
            "{err}"
        );
    }
    Ok(())
}

#[test]
fn the_maximum_and_the_final_value_differ_for_a_score_that_goes_down() -> anyhow::Result<()> {
    use vigil_monitor::EpisodeStatistic;
    // Cumulative sums that rise to 2 and fall back to 1: the final-value rule thresholds at 1 and lets
    // an identical test episode alarm at its peak; the maximum rule does not.
    let s: Vec<Vec<f64>> = (0..40).map(|_| vec![0.0, 2.0, 1.0]).collect();
    let max = Calibration::from_series(
        "kl",
        serde_json::Value::Null,
        s.clone(),
        &CalibrationOptions::default(),
    )?;
    let fin = Calibration::from_series(
        "kl",
        serde_json::Value::Null,
        s,
        &CalibrationOptions {
            statistic: EpisodeStatistic::FinalCumulative,
            ..CalibrationOptions::default()
        },
    )?;
    assert_eq!((max.threshold, fin.threshold), (2.0, 1.0));
    assert_eq!(max.first_alarm(&[0.0, 2.0, 1.0]), None);
    assert_eq!(fin.first_alarm(&[0.0, 2.0, 1.0]), Some(1));
    Ok(())
}

fn edit(field: &str, value: serde_json::Value) -> (tempfile::TempDir, std::path::PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("cal.json");
    let mut v = serde_json::to_value(calibration()).unwrap();
    if value.is_null() {
        v.as_object_mut().unwrap().remove(field);
    } else {
        v[field] = value;
    }
    std::fs::write(&path, serde_json::to_string(&v).unwrap()).unwrap();
    (dir, path)
}

#[test]
fn load_errors_name_the_file_and_field() {
    let (_d, path) = edit("threshold", serde_json::Value::Null);
    let e = Calibration::load(&path).unwrap_err();
    // The message names the file; its source says what is wrong with it.
    let msg = vigil_core::ErrorChain(&e).to_string();
    assert!(
        matches!(e, MonitorError::Json { .. }) && msg.contains("cal.json"),
        "{msg}"
    );
    assert!(msg.contains("missing field `threshold`"), "{msg}");

    let (_d, path) = edit("threshold", 3.0.into());
    let msg = Calibration::load(&path).unwrap_err().to_string();
    assert!(
        msg.contains("cal.json") && msg.contains("`threshold`") && msg.contains("give 13"),
        "{msg}"
    );

    let (_d, path) = edit("format_version", 7.into());
    let msg = Calibration::load(&path).unwrap_err().to_string();
    assert!(
        msg.contains("`format_version`") && msg.contains('7'),
        "{msg}"
    );

    let (_d, path) = edit("episodes", 49.into());
    let msg = Calibration::load(&path).unwrap_err().to_string();
    assert!(msg.contains("`episodes`") && msg.contains("49"), "{msg}");

    let (_d, path) = edit("delta", 0.001.into());
    let msg = Calibration::load(&path).unwrap_err().to_string();
    assert!(
        msg.contains("`delta`") && msg.contains("conformal threshold undefined"),
        "{msg}"
    );

    let (_d, path) = edit("surplus", 1.into());
    let msg = vigil_core::ErrorChain(&Calibration::load(&path).unwrap_err()).to_string();
    assert!(msg.contains("unknown field `surplus`"), "{msg}");

    let missing = std::env::temp_dir().join("vigil-monitor-no-such-dir/cal.json");
    let msg = Calibration::load(&missing).unwrap_err().to_string();
    assert!(msg.contains("vigil-monitor-no-such-dir"), "{msg}");
}

#[test]
fn non_stac_configs_are_allowed_but_not_as_stac() {
    let cal = Calibration::from_scores(
        "output-variance",
        serde_json::json!({"dims": 2}),
        vec![0.1; 40],
        0.05,
        QuantileRule::Plain,
    )
    .unwrap();
    assert_eq!(cal.threshold, 0.1);
    assert!(matches!(
        cal.stac_config(),
        Err(MonitorError::ConfigMismatch { .. })
    ));
}
