//! `vigil instruct` end to end with the scripted (TAMP) proposer: no language model, real skills.

use std::process::{Command, Output};

/// Runs `vigil instruct ARGS` from the workspace root (where `models/table-skills` is).
fn instruct(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_vigil"))
        .arg("instruct")
        .args(args)
        .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
        .output()
        .unwrap()
}

#[test]
fn instruct_prints_the_goal_the_candidates_the_plan_and_the_outcome() {
    let out = instruct(&[
        "--task",
        "lg_po_0",
        "--seed",
        "0",
        "--proposer",
        "scripted",
        "--planner",
        "greedy",
        "--stap-samples",
        "200",
        "--stap-iterations",
        "2",
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        text.contains("predicted goal: [['on(red box, rack)']"),
        "{text}"
    );
    assert!(text.contains("greedy:"), "{text}");
    assert!(text.contains("outcome: "), "{text}");
}

#[test]
fn instruct_names_a_bad_planner_and_a_non_text2motion_task() {
    let out = instruct(&[
        "--task",
        "lg_po_0",
        "--planner",
        "beam",
        "--proposer",
        "scripted",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("beam") && err.contains("hybrid"), "{err}");
    let out = instruct(&["--task", "hook_reach_0", "--proposer", "scripted"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("hook_reach_0") && err.contains("instruction"),
        "{err}"
    );
}

/// With a server, the scoring self-test runs first: a server whose log-probabilities are shifted is
/// refused (unless told to plan anyway), a correct one is planned with.
#[test]
fn instruct_refuses_a_server_that_fails_the_scoring_check() {
    use vigil_models::testing::{ToyModel, completions_server};
    let args = |url: &str| {
        vec![
            "--task".to_string(),
            "lg_po_0".into(),
            "--planner".into(),
            "greedy".into(),
            "--max-depth".into(),
            "1".into(),
            "--backend".into(),
            "openai".into(),
            "--base-url".into(),
            url.to_string(),
            "--model".into(),
            "toy".into(),
        ]
    };
    let run = |a: &[String]| instruct(&a.iter().map(String::as_str).collect::<Vec<_>>());
    let shifted = completions_server(ToyModel::new().with_shifted_logprobs(true), false);
    let out = run(&args(&shifted.base_url));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains("failed the scoring self-test") && err.contains("--skip-llm-check"),
        "{err}"
    );
    let mut skip = args(&shifted.base_url);
    skip.push("--skip-llm-check".into());
    let out = run(&skip);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("outcome: "));
    let good = completions_server(ToyModel::new(), false);
    let out = run(&args(&good.base_url));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("outcome: "));
}

/// `vigil bench t2m` splits each instance's wall time and measures the oracle-skeleton baseline in
/// the same run.
#[test]
fn bench_t2m_splits_the_instance_time_and_measures_the_baseline() {
    let out = Command::new(env!("CARGO_BIN_EXE_vigil"))
        .args([
            "bench",
            "t2m",
            "--task",
            "lg_po_0",
            "--planner",
            "greedy",
            "--instances",
            "2",
            "--stap-samples",
            "100",
            "--stap-iterations",
            "1",
            "--json",
        ])
        .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let instances = v["instances"].as_array().unwrap();
    assert_eq!(instances.len(), 2);
    for i in instances {
        let total = i["total_s"].as_f64().unwrap();
        let parts: f64 = ["llm_s", "stap_s", "sim_s", "other_s"]
            .iter()
            .map(|k| i[k].as_f64().unwrap())
            .sum();
        assert!(
            total > 0.0 && (parts - total).abs() < 1e-6 * total.max(1.0) + 1e-9,
            "{i}"
        );
        assert!(i["oracle_plan_s"].as_f64().unwrap() > 0.0, "{i}");
        assert!(!i["oracle_skeleton"].as_array().unwrap().is_empty(), "{i}");
        assert_eq!(
            i["llm_s"].as_f64().unwrap(),
            0.0,
            "the scripted proposer: {i}"
        );
    }
    assert!(v["median_ratio"].as_f64().unwrap() > 0.0, "{v}");
    assert_eq!(v["proposer"], "scripted:tamp");
}
