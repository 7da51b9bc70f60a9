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
    // Curation without the features directory (another machine): the scores file's own layout, or
    // for an older file without one, --policy's; the same episodes either way, and a clear error
    // when neither is there.
    let mut moved: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&scores).unwrap()).unwrap();
    assert!(moved["layout"].is_object(), "{moved}");
    moved["features"] = serde_json::Value::String(p("features-elsewhere"));
    let with_layout = p("scores-moved.json");
    std::fs::write(&with_layout, moved.to_string()).unwrap();
    moved.as_object_mut().unwrap().remove("layout");
    let without = p("scores-old.json");
    std::fs::write(&without, moved.to_string()).unwrap();
    for (file, extra, out) in [
        (&with_layout, None, "f-moved"),
        (&without, Some(policy.as_str()), "f-old"),
    ] {
        let mut args = vec!["curate", "filter", "--scores", file, "--k", "1", "--json"];
        let out = p(out);
        args.extend(["--out", &out]);
        if let Some(policy) = extra {
            args.extend(["--policy", policy]);
        }
        let o = vigil(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        let r2: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
        assert_eq!(r2["removed"], r["removed"]);
        assert_eq!(r2["episodes"], 2);
    }
    let o = vigil(&[
        "curate",
        "filter",
        "--scores",
        &without,
        "--k",
        "1",
        "--out",
        &p("f-none"),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("--policy"), "{}", stderr(&o));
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

    // The LDS: three tiny policies retrained on pairs of the three demonstrations (any architecture
    // with the same sample layout), their outputs on the rollout samples, and the score.
    let mut outputs = Vec::new();
    for (s, episodes) in ["0,1", "1,2", "0,2"].iter().enumerate() {
        let (sub, model, file) = (
            p(&format!("sub{s}")),
            p(&format!("m{s}")),
            p(&format!("o{s}.json")),
        );
        let o = vigil(&[
            "dataset",
            "merge",
            &format!("{}:{episodes}", p("demos")),
            "--out",
            &sub,
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let o = vigil(&[
            "train",
            "pusht-dp",
            "--data",
            &sub,
            "--out",
            &model,
            "--steps",
            "2",
            "--batch-size",
            "4",
            "--down-dims",
            "8,16",
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let o = vigil(&[
            "curate",
            "outputs",
            "--features",
            &p("features"),
            "--policy",
            &model,
            "--trained-on",
            &sub,
            "--out",
            &file,
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&file).unwrap()).unwrap();
        let subset: Vec<u64> = v["subset"]
            .as_array()
            .unwrap()
            .iter()
            .map(|j| j.as_u64().unwrap())
            .collect();
        let want: Vec<u64> = episodes.split(',').map(|j| j.parse().unwrap()).collect();
        assert_eq!(
            subset, want,
            "the subset's episodes are found in the featurised set"
        );
        outputs.push(file);
    }
    let features = p("features");
    let mut args = vec![
        "curate",
        "lds",
        "--features",
        &features,
        "--lambda",
        "1e-3",
        "--json",
    ];
    args.extend(outputs.iter().map(String::as_str));
    let o = vigil(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let r: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(r["subsets"], 3);
    assert_eq!(r["demonstrations"], 3);
    let rollout = &r["per_rollout"]["neg_loss"];
    assert!(rollout["units"].as_u64().unwrap() <= 3);
    if rollout["units"].as_u64().unwrap() > 0 {
        let mean = rollout["mean"].as_f64().unwrap();
        assert!((-1.0..=1.0).contains(&mean), "{mean}");
    }
    // Holdout demonstrations were not featurised as training data, and one subset is not enough.
    let o = vigil(&[
        "curate",
        "outputs",
        "--features",
        &p("features"),
        "--policy",
        &p("m0"),
        "--trained-on",
        &p("holdout"),
        "--out",
        &p("bad.json"),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr(&o).contains("featurised training demonstrations"),
        "{}",
        stderr(&o)
    );
    assert!(!tmp.path().join("bad.json").exists());
    let o = vigil(&["curate", "lds", "--features", &p("features"), &outputs[0]]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("at least 3"), "{}", stderr(&o));
}
