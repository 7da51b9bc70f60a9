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

/// `vigil rollout --variation goal-shift` -> `vigil monitor calibrate` -> `vigil monitor eval --vlm ..`
/// against a local server playing the VLM (no real VLM is reachable from these machines): the VLM and
/// Sentinel rows appear beside STAC's, and every query is recorded without the API key.
#[test]
fn eval_with_a_scripted_vlm_adds_vlm_and_sentinel_rows() {
    use vigil_models::testing::{Reply, TestServer};
    let tmp = tempfile::tempdir().unwrap();
    let record_split = |name: &str, variation: &str, episodes: &str| {
        let dir = tmp.path().join(name);
        let o = vigil(&[
            "rollout",
            "pusht",
            "--policy",
            &policy_dir(),
            "--variation",
            variation,
            "--episodes",
            episodes,
            "--seed",
            "100000",
            "--batch",
            "8",
            "--out",
            dir.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        dir.to_string_lossy().into_owned()
    };
    let id = record_split("default", "default", "2");
    let r = &record_split("goal-shift", "goal-shift", "1");
    let cal = tmp.path().join("stac-mmd.json");
    let o = vigil(&[
        "monitor",
        "calibrate",
        "--rollouts",
        &id,
        "--score",
        "stac-mmd",
        "--rule",
        "plain",
        "--episodes",
        "2",
        "--out",
        cal.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let answer = serde_json::json!({
        "choices": [{"index": 0, "finish_reason": "stop", "message": {"role": "assistant",
            "content": "Analysis: the block is far from the green target.\nOverall assessment: failure"}}],
    });
    let server = TestServer::start(vec![Reply::json(&answer)]);
    let record = tmp.path().join("vlm-records");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_vigil"))
        .args([
            "monitor",
            "eval",
            "--calibration",
            cal.to_str().unwrap(),
            "--rollouts",
            r,
            "--vlm",
            "openai",
            "--vlm-base-url",
            &server.base_url,
            "--vlm-model",
            "test-vlm",
            "--vlm-record",
            record.to_str().unwrap(),
            "--json",
        ])
        .env("VIGIL_VLM_API_KEY", "sk-cli-secret-42")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let names: Vec<&str> = v["results"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["score"].as_str().unwrap())
        .collect();
    for name in [
        "vlm:openai:test-vlm:video-qa",
        "stac-mmd",
        "sentinel:stac-mmd",
    ] {
        assert!(names.contains(&name), "{name} in {names:?}");
    }
    // The scripted VLM says failure every time: it flags the episode, and so does Sentinel.
    for row in v["results"].as_array().unwrap() {
        if row["score"] != "stac-mmd" {
            let m = &row["metrics"];
            assert_eq!(
                (m["tp"].as_u64(), m["fp"].as_u64()),
                (Some(1), Some(0)),
                "{row}"
            );
        }
    }
    // Twice per episode (half-way and at the end; the failure runs the whole 30 s), each a 256 px PNG
    // video of the recorded states, the key in the header only.
    let requests = server.requests();
    assert_eq!(requests.len(), 2);
    assert!(requests.iter().all(|q| q.headers.contains(&(
        "authorization".to_owned(),
        "Bearer sk-cli-secret-42".to_owned()
    ))));
    let content = &requests[0].body["messages"][0]["content"];
    let text = content[0]["text"].as_str().unwrap();
    assert!(text.contains("The robot's current task is to push the gray T-shaped block"));
    assert!(
        content[1]["image_url"]["url"]
            .as_str()
            .unwrap()
            .starts_with("data:image/png;base64,")
    );
    let records = std::fs::read_to_string(record.join("goal-shift.jsonl")).unwrap();
    assert_eq!(records.lines().count(), 2);
    assert!(records.contains("Overall assessment: failure"));
    assert!(!records.contains("sk-cli-secret-42") && !stdout(&o).contains("sk-cli-secret-42"));

    // Live: Sentinel in the rollout loop, every score and verdict recorded with the rollout.
    let live = tmp.path().join("live");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_vigil"))
        .args([
            "rollout",
            "pusht",
            "--policy",
            &policy_dir(),
            "--variation",
            "goal-shift",
            "--episodes",
            "1",
            "--seed",
            "100000",
            "--batch",
            "8",
            "--stac",
            cal.to_str().unwrap(),
            "--vlm",
            "openai",
            "--vlm-base-url",
            &server.base_url,
            "--vlm-model",
            "test-vlm",
            "--vlm-every",
            "10",
            "--out",
            live.to_str().unwrap(),
        ])
        .env("VIGIL_VLM_API_KEY", "sk-cli-secret-42")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("ALARM at inference step"),
        "{}",
        stderr(&o)
    );
    let text = std::fs::read_to_string(live.join("meta/sentinel.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2, "a header and one episode");
    assert_eq!(lines[0]["sentinel"]["stac"]["score"], "stac-mmd");
    let episode = &lines[1];
    // Queries every 10 inference steps (10, 20, 30) and at the end: all answered "failure".
    let vlm = episode["vlm"].as_array().unwrap();
    assert_eq!(vlm.len(), 4, "{episode}");
    assert!(vlm.iter().all(|v| v["failure"] == true));
    assert!(episode["alarm"]["detector"].is_string());
    assert_eq!(episode["stac"]["scores"].as_array().unwrap().len(), 38);
    assert!(!text.contains("sk-cli-secret-42"));
}
