//! `vigil rollout pusht --batch B` -> `vigil monitor calibrate|eval|scores` end to end on the shipped
//! policy (a few short episodes), plus the errors a user meets first.

mod common;

use common::{stderr, stdout, vigil};

fn policy_dir() -> String {
    concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/pusht-dp").to_owned()
}

#[test]
fn rollouts_calibrate_and_evaluate_end_to_end() {
    let tmp = tempfile::tempdir().unwrap();
    let rollouts = tmp.path().join("rollouts");
    let r = rollouts.to_str().unwrap();
    let policy = policy_dir();
    let o = vigil(&[
        "rollout",
        "pusht",
        "--policy",
        &policy,
        "--episodes",
        "3",
        "--seed",
        "100000",
        "--batch",
        "8",
        "--execution-horizon",
        "8",
        "--out",
        r,
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    // Plain rule: the conformal one needs >= 19 episodes at delta 0.05.
    let cal = tmp.path().join("cal");
    let o = vigil(&[
        "monitor",
        "calibrate",
        "--rollouts",
        r,
        "--score",
        "stac-mmd,output-variance,temporal-min",
        "--episodes",
        "3",
        "--rule",
        "plain",
        "--out",
        cal.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    for name in ["stac-mmd", "output-variance", "temporal-min"] {
        assert!(cal.join(format!("{name}.json")).exists(), "{name}");
    }
    let report = tmp.path().join("report");
    let o = vigil(&[
        "monitor",
        "eval",
        "--calibration",
        cal.to_str().unwrap(),
        "--rollouts",
        r,
        "--report",
        report.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let results = v["results"].as_array().unwrap();
    assert_eq!(results.len(), 6, "3 scores x (1 split + the pool)");
    for r in results {
        let m = &r["metrics"];
        let n = ["tp", "tn", "fp", "fn"]
            .iter()
            .map(|k| m[k].as_u64().unwrap())
            .sum::<u64>();
        assert_eq!(n, 3, "{r}");
    }
    for f in [
        "metrics.json",
        "report.md",
        "roc.png",
        "cumulative-stac-mmd.png",
        "balanced-accuracy.png",
    ] {
        assert!(report.join(f).exists(), "{f}");
    }
    let o = vigil(&[
        "monitor",
        "scores",
        "--rollouts",
        r,
        "--score",
        "stac-mmd",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let episodes = v["episodes"].as_array().unwrap();
    assert_eq!(episodes.len(), 3);
    for e in episodes {
        let score = e["score"].as_array().unwrap();
        let cumulative = e["cumulative"].as_array().unwrap();
        assert!(
            score[0].is_null(),
            "no STAC score at the first inference step"
        );
        let sum: f64 = score.iter().filter_map(serde_json::Value::as_f64).sum();
        let last = cumulative.last().unwrap().as_f64().unwrap();
        assert!(
            (sum - last).abs() <= 1e-9 * sum.abs().max(1.0),
            "{sum} vs {last}"
        );
    }
}

#[test]
fn monitor_errors_name_what_is_wrong() {
    let tmp = tempfile::tempdir().unwrap();
    let o = vigil(&[
        "monitor",
        "calibrate",
        "--rollouts",
        tmp.path().join("none").to_str().unwrap(),
        "--score",
        "stac-foo",
        "--out",
        tmp.path().join("c.json").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("stac-foo"), "{}", stderr(&o));
    let o = vigil(&[
        "monitor",
        "calibrate",
        "--rollouts",
        tmp.path().join("none").to_str().unwrap(),
        "--score",
        "ddpm-loss",
        "--out",
        tmp.path().join("c.json").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let err = stderr(&o);
    assert!(err.contains("none") || err.contains("--policy"), "{err}");
    let o = vigil(&[
        "rollout",
        "pusht",
        "--policy",
        &policy_dir(),
        "--episodes",
        "1",
        "--execution-horizon",
        "16",
        "--out",
        tmp.path().join("r").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("execution horizon 16"),
        "{}",
        stderr(&o)
    );
}
