//! Calibration files: round trip, atomic save, errors that name the file and the field.

use vigil_monitor::{Calibration, MonitorError, QuantileRule, StacConfig};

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
    assert!(text.contains("\"format_version\": 1") && text.contains("\"rule\": \"conformal\""));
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
