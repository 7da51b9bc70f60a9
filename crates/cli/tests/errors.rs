//! The CLI's error paths: every error names what is wrong, and each cause is printed once (each layer
//! adds context or passes its source on, never both).

mod common;

use common::{stderr, vigil, write};

/// The `error: ...` line, split into its `: `-separated parts, must not repeat a part: a repeated part
/// is a cause printed twice.
/// A path may appear twice at most: in the context that names the input and in the cause that names
/// the file that failed (the same path when the input itself is missing).
fn assert_each_cause_once(args: &[&str], expect: &[&str]) {
    let o = vigil(args);
    assert!(!o.status.success(), "vigil {args:?} succeeded");
    let err = stderr(&o);
    let line = err
        .lines()
        .find(|l| l.starts_with("error: "))
        .unwrap_or_else(|| panic!("no error line for vigil {args:?}: {err}"));
    for e in expect {
        assert!(line.contains(e), "vigil {args:?}: {line:?} lacks {e:?}");
    }
    let parts: Vec<&str> = line["error: ".len()..].split(": ").map(str::trim).collect();
    for (i, p) in parts.iter().enumerate() {
        assert!(
            !parts[..i].contains(p),
            "vigil {args:?}: {p:?} printed twice in {line:?}"
        );
    }
    assert!(line.matches("(os error").count() <= 1, "{line}");
    for a in args.iter().filter(|a| a.starts_with('/')) {
        assert!(
            line.matches(a).count() <= 2,
            "vigil {args:?}: {a} named more than twice in {line:?}"
        );
    }
}

#[test]
fn missing_inputs_name_the_path_once() {
    let tmp = tempfile::tempdir().unwrap();
    let missing = tmp.path().join("missing");
    let missing = missing.to_str().unwrap();
    let out = tmp.path().join("out");
    let out = out.to_str().unwrap();
    assert_each_cause_once(
        &[
            "monitor",
            "eval",
            "--rollouts",
            missing,
            "--calibration",
            missing,
        ],
        &["missing", "No such file"],
    );
    assert_each_cause_once(
        &["monitor", "calibrate", "--rollouts", missing, "--out", out],
        &["missing", "No such file"],
    );
    assert_each_cause_once(&["dataset", "info", missing], &["missing", "No such file"]);
    assert_each_cause_once(
        &[
            "rollout",
            "pusht",
            "--policy",
            missing,
            "--episodes",
            "1",
            "--out",
            out,
        ],
        &["missing", "No such file"],
    );
    assert_each_cause_once(
        &["eval", "pusht", "--policy", missing, "--episodes", "1"],
        &["missing", "No such file"],
    );
    // The skill library: STAP, TAMP and the skills' evaluation.
    assert_each_cause_once(
        &["plan", "hook_reach_0", "--models", missing],
        &["missing", "model.json", "No such file"],
    );
    assert_each_cause_once(
        &["tamp", "--task", "hook_reach_0", "--models", missing],
        &["missing", "model.json", "No such file"],
    );
    let task_file = tmp.path().join("missing.toml");
    assert_each_cause_once(
        &["plan", task_file.to_str().unwrap()],
        &["missing.toml", "No such file"],
    );
    let o = vigil(&["plan", task_file.to_str().unwrap()]);
    assert!(!stderr(&o).contains("writing"), "a read is not a write");
}

#[test]
fn malformed_inputs_name_the_file_and_the_problem_once() {
    let tmp = tempfile::tempdir().unwrap();
    let policy = tmp.path().join("policy");
    std::fs::create_dir_all(&policy).unwrap();
    write(&policy, "policy.json", "{ not json");
    assert_each_cause_once(
        &[
            "eval",
            "pusht",
            "--policy",
            policy.to_str().unwrap(),
            "--episodes",
            "1",
        ],
        &["policy.json"],
    );
    let cal = write(tmp.path(), "cal.json", "[1, 2");
    let rollouts = tmp.path().join("rollouts");
    std::fs::create_dir_all(rollouts.join("meta")).unwrap();
    write(&rollouts.join("meta"), "info.json", "{}");
    assert_each_cause_once(
        &[
            "monitor",
            "eval",
            "--rollouts",
            rollouts.to_str().unwrap(),
            "--calibration",
            &cal,
        ],
        &["rollouts"],
    );
}
