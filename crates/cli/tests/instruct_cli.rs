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
