//! `vigil curate` end to end on the shipped policy: expert demonstrations and policy rollouts are
//! featurised (small projection, two draws), scored, filtered and selected; the featurisation is
//! deterministic and a bad `k` is refused.

mod common;

use common::{stderr, stdout, vigil};

fn policy_dir() -> String {
    concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/pusht-dp").to_owned()
}

#[test]
fn featurize_score_filter_and_select_end_to_end() {
    let tmp = tempfile::tempdir().unwrap();
    let p = |name: &str| tmp.path().join(name).to_string_lossy().into_owned();
    for (name, episodes, seed) in [("demos", "3", "1"), ("holdout", "2", "50")] {
        let o = vigil(&[
            "collect",
            "pusht",
            "--episodes",
            episodes,
            "--seed",
            seed,
            "--out",
            &p(name),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
    }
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
        "2",
        "--out",
        &p("rollouts"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let featurize = |out: &str| {
        let o = vigil(&[
            "curate",
            "featurize",
            "--policy",
            &policy,
            "--demos",
            &p("demos"),
            "--holdout",
            &p("holdout"),
            "--rollouts",
            &p("rollouts"),
            "--out",
            out,
            "--proj-dim",
            "64",
            "--draws",
            "2",
            "--chunk-rows",
            "96",
            "--json",
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        serde_json::from_str::<serde_json::Value>(&stdout(&o)).unwrap()
    };
    let meta = featurize(&p("features"));
    assert_eq!(meta["dim"], 64);
    assert_eq!(meta["sets"].as_array().unwrap().len(), 3);
    // The same run again into another directory gives the same bytes.
    featurize(&p("features2"));
    for set in ["train", "holdout", "rollouts"] {
        let a = std::fs::read(
            tmp.path()
                .join("features")
                .join(set)
                .join("chunk-00000.npy"),
        )
        .unwrap();
        let b = std::fs::read(
            tmp.path()
                .join("features2")
                .join(set)
                .join("chunk-00000.npy"),
        )
        .unwrap();
        assert_eq!(a, b, "{set}");
    }

    let scores = p("scores.json");
    let o = vigil(&[
        "curate",
        "score",
        "--features",
        &p("features"),
        "--method",
        "cupid-quality",
        "--lambda",
        "1e-3",
        "--out",
        &scores,
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let s: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let demos = s["demos"].as_array().unwrap();
    assert_eq!(demos.len(), 5);
    assert_eq!(s["rollouts"], 3);
    for d in demos {
        let score = d["score"].as_f64().unwrap();
        assert!(
            (0.0..=1.0).contains(&score),
            "CUPID-Quality is a convex mix of [0, 1] terms: {score}"
        );
    }

    let o = vigil(&[
        "curate",
        "filter",
        "--scores",
        &scores,
        "--k",
        "1",
        "--out",
        &p("filtered"),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(r["episodes"], 2);
    let o = vigil(&[
        "curate",
        "select",
        "--scores",
        &scores,
        "--k",
        "1",
        "--out",
        &p("selected"),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(r["episodes"], 4);
    let o = vigil(&["dataset", "validate", &p("selected")]);
    assert!(o.status.success(), "{}{}", stdout(&o), stderr(&o));

    let o = vigil(&[
        "curate",
        "filter",
        "--scores",
        &scores,
        "--k",
        "3",
        "--out",
        &p("none"),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("k = 3"), "{}", stderr(&o));
    assert!(!tmp.path().join("none").exists());
}
