//! End-to-end tests of `vigil table` and `vigil bench table`.

mod common;

use common::{stdout, vigil};

#[test]
fn table_tasks_lists_nine_stap_and_seven_text2motion_tasks() {
    let o = vigil(&["table", "tasks", "--json"]);
    assert!(o.status.success());
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let tasks = v["tasks"].as_array().unwrap();
    let count = |s: &str| tasks.iter().filter(|t| t["suite"] == s).count();
    assert_eq!((count("stap"), count("text2motion")), (9, 7));
}

#[test]
fn table_sample_is_deterministic_and_lists_predicates() {
    let args = ["table", "sample", "hook_reach_0", "--seed", "3", "--json"];
    let a = vigil(&args);
    assert!(a.status.success(), "{}", String::from_utf8_lossy(&a.stderr));
    assert_eq!(stdout(&a), stdout(&vigil(&args)));
    let v: serde_json::Value = serde_json::from_str(&stdout(&a)).unwrap();
    let preds: Vec<&str> = v["predicates"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p.as_str().unwrap())
        .collect();
    assert!(preds.contains(&"on(blue_box, table)"), "{preds:?}");
    let o = vigil(&["table", "sample", "no_such_task"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("unknown task"));
}

#[test]
fn table_execute_prints_one_line_per_step_and_writes_a_gif() {
    let dir = tempfile::tempdir().unwrap();
    let actions = dir.path().join("actions.json");
    std::fs::write(
        &actions,
        r#"{"actions": [[-0.5, 0.15, 0.0, -0.5], [-1.0, 0.0, -1.0, 0.0]]}"#,
    )
    .unwrap();
    let gif = dir.path().join("run.gif");
    let actions_arg = actions.to_string_lossy().into_owned();
    let gif_arg = gif.to_string_lossy().into_owned();
    let args = [
        "table",
        "execute",
        "hook_reach_0",
        "--seed",
        "3",
        "--plan",
        "pick(hook) pull(blue_box, hook)",
        "--actions",
        &actions_arg,
        "--gif",
        &gif_arg,
    ];
    let o = vigil(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let lines: Vec<serde_json::Value> = stdout(&o)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2);
    assert_eq!(lines[0]["success"], true, "{}", lines[0]);
    assert!(
        lines[0]["predicates"]
            .as_array()
            .unwrap()
            .contains(&"inhand(hook)".into())
    );
    assert!(std::fs::metadata(&gif).unwrap().len() > 100);
    assert_eq!(stdout(&o), stdout(&vigil(&args)));
    // A plan/action count mismatch is an error naming the file.
    let bad = [
        "table",
        "execute",
        "hook_reach_0",
        "--plan",
        "pick(hook)",
        "--actions",
        &actions_arg,
    ];
    let o = vigil(&bad);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("actions.json"));
    // An action outside [-1, 1] is an error naming the file, the field and the value; nothing runs.
    std::fs::write(&actions, r#"{"actions": [[0.0, 0.5, 9.0, 0.0]]}"#).unwrap();
    let o = vigil(&bad);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("actions.json") && err.contains("actions[0][2]") && err.contains("= 9"),
        "{err}"
    );
    assert!(stdout(&o).is_empty());
}

#[test]
fn table_oracle_reports_solved_instances_per_task() {
    let args = [
        "table",
        "oracle",
        "--scenes",
        "2",
        "--seed",
        "4",
        "--tasks",
        "constrained_packing_0,hook_reach_0",
        "--json",
    ];
    let o = vigil(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let tasks = v["tasks"].as_array().unwrap();
    assert_eq!(tasks.len(), 2);
    assert_eq!(tasks[0]["task"], "constrained_packing_0");
    for t in tasks {
        let solved = t["solved"].as_u64().unwrap();
        assert!(solved <= 2 && t["scenes"] == 2, "{t}");
        assert!(t["plan"].as_array().unwrap().len() >= 4);
    }
    // Deterministic in the seed (the elapsed time aside).
    let again: serde_json::Value = serde_json::from_str(&stdout(&vigil(&args))).unwrap();
    assert_eq!(again["tasks"], v["tasks"]);
    let o = vigil(&["table", "oracle", "--tasks", "no_such_task"]);
    assert_eq!(o.status.code(), Some(1));
}

#[test]
fn bench_table_reports_executions_per_second() {
    let o = vigil(&[
        "bench",
        "table",
        "--executions",
        "50",
        "--repeats",
        "1",
        "--json",
    ]);
    assert!(o.status.success());
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert!(
        v["single_thread_executions_per_sec"]["median"]
            .as_f64()
            .unwrap()
            > 0.0
    );
}
