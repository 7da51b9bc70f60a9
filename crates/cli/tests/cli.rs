//! End-to-end tests of the `vigil` program: exit codes, JSON outputs, error messages on bad input.

mod common;

use common::{stderr, stdout, vigil, write};

#[test]
fn variations_lists_every_variation() {
    let o = vigil(&["pusht", "variations", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let names: Vec<&str> = v["variations"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x["name"].as_str().unwrap())
        .collect();
    assert_eq!(
        names,
        [
            "default",
            "scale-id",
            "scale-ood",
            "mass-shift",
            "friction-shift",
            "goal-shift",
            "cog-shift"
        ]
    );
}

#[test]
fn replay_prints_one_line_per_step_and_is_deterministic() {
    let tmp = tempfile::tempdir().unwrap();
    let f = write(
        tmp.path(),
        "r.json",
        r#"{"initial_state": [100, 100, 256, 300, 0.3], "actions": [[150, 150], [200, 250], [250, 300], [260, 310]]}"#,
    );
    let a = vigil(&["pusht", "replay", "--input", &f]);
    assert!(a.status.success(), "{}", stderr(&a));
    let lines: Vec<serde_json::Value> = stdout(&a)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 4);
    for (i, l) in lines.iter().enumerate() {
        assert_eq!(l["step"], i);
        assert_eq!(l["state"].as_array().unwrap().len(), 5);
        let r = l["reward"].as_f64().unwrap();
        let c = l["coverage"].as_f64().unwrap();
        assert!(
            (r - (c / 0.95).min(1.0)).abs() < 1e-12,
            "reward = clip(coverage / 0.95)"
        );
        assert!(l["done"].is_boolean());
    }
    // Not legacy: step 0's block pose is the initial one unless the agent reached it.
    let s0 = lines[0]["state"].as_array().unwrap();
    assert!((s0[2].as_f64().unwrap() - 256.0).abs() < 1e-3);
    let b = vigil(&["pusht", "replay", "--input", &f]);
    assert_eq!(stdout(&a), stdout(&b));
}

#[test]
fn replay_legacy_reset_rotates_about_the_centre_of_gravity() {
    let tmp = tempfile::tempdir().unwrap();
    // As gym-pusht's docstring example ([0, 10, 20, 30, 1.0] -> block (57.866196, 50.686398)), moved off the
    // walls (which the settling substep would push the block out of): the origin ends at
    // (x + 45 sin 1, y + 45 - 45 cos 1).
    let f = write(
        tmp.path(),
        "r.json",
        r#"{"initial_state": [100, 110, 300, 330, 1.0], "actions": [[100, 110]], "legacy_reset": true}"#,
    );
    let o = vigil(&["pusht", "replay", "--input", &f]);
    assert!(o.status.success(), "{}", stderr(&o));
    let l: serde_json::Value = serde_json::from_str(stdout(&o).lines().next().unwrap()).unwrap();
    let s = l["state"].as_array().unwrap();
    assert!((s[2].as_f64().unwrap() - 337.866_196).abs() < 1e-3, "{s:?}");
    assert!((s[3].as_f64().unwrap() - 350.686_398).abs() < 1e-3, "{s:?}");
}

/// Runs vigil, expects exit code 1 and an error message containing every needle.
fn fails_with(args: &[&str], needles: &[&str]) {
    let o = vigil(args);
    assert_eq!(o.status.code(), Some(1), "{args:?}: {}", stderr(&o));
    let e = stderr(&o);
    for n in needles {
        assert!(e.contains(n), "{args:?}: `{n}` missing from: {e}");
    }
}

#[test]
fn bad_inputs_name_the_file_and_the_value() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let short = write(
        dir,
        "short.json",
        r#"{"initial_state": [1, 2, 3], "actions": []}"#,
    );
    fails_with(
        &["pusht", "replay", "--input", &short],
        &["short.json", "initial_state", "[1.0, 2.0, 3.0]"],
    );

    let bad_action = write(
        dir,
        "act.json",
        r#"{"initial_state": [1, 2, 300, 300, 0], "actions": [[1, 2], [3]]}"#,
    );
    fails_with(
        &["pusht", "replay", "--input", &bad_action],
        &["act.json", "actions[1]", "[3.0]"],
    );

    let broken = write(dir, "broken.json", "{not json");
    fails_with(&["pusht", "coverage", "--input", &broken], &["broken.json"]);

    let poses = write(dir, "poses.json", r#"{"poses": [[1, 2]]}"#);
    fails_with(
        &["pusht", "coverage", "--input", &poses],
        &["poses.json", "poses[0]", "[1.0, 2.0]"],
    );
    fails_with(
        &[
            "pusht",
            "coverage",
            "--input",
            &poses,
            "--variation",
            "nope",
        ],
        &["nope", "scale-ood"],
    );
    fails_with(
        &["pusht", "coverage", "--input", "/nonexistent/poses.json"],
        &["/nonexistent/poses.json"],
    );
    fails_with(
        &["expert", "pusht", "--episodes", "1", "--quality", "best"],
        &["quality", "best", "high"],
    );
}

#[test]
fn coverage_of_the_goal_is_one() {
    let tmp = tempfile::tempdir().unwrap();
    let f = write(
        tmp.path(),
        "p.json",
        r#"{"poses": [[256, 256, 0.7853981633974483], [100, 100, 0]]}"#,
    );
    let o = vigil(&["pusht", "coverage", "--input", &f]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let c = v["coverage"].as_array().unwrap();
    assert!((c[0].as_f64().unwrap() - 1.0).abs() < 1e-6);
    assert_eq!(c[1].as_f64().unwrap(), 0.0);
}

#[test]
fn collect_validate_info_and_broken_dataset_exit_codes() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("demos");
    let out_s = out.to_string_lossy().into_owned();
    let o = vigil(&[
        "collect",
        "pusht",
        "--episodes",
        "2",
        "--seed",
        "1",
        "--out",
        &out_s,
        "--images",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        !tmp.path().join("demos.partial").exists(),
        "staging directory left behind"
    );

    let o = vigil(&["dataset", "validate", &out_s]);
    assert_eq!(o.status.code(), Some(0), "{}{}", stdout(&o), stderr(&o));

    let o = vigil(&["dataset", "info", &out_s, "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(v["total_episodes"], 2);
    assert_eq!(
        v["features"]["observation.state"]["shape"],
        serde_json::json!([5])
    );
    assert_eq!(v["features"]["observation.image"]["dtype"], "image");
    assert_eq!(v["qualities"]["high"], 2);

    // A second collection into the same directory is refused (no data loss) ...
    let o = vigil(&["collect", "pusht", "--episodes", "1", "--out", &out_s]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("demos"), "{}", stderr(&o));

    // ... and a broken data file makes validate exit 3 naming the file.
    let parquet = out.join("data/chunk-000/file-000.parquet");
    let bytes = std::fs::read(&parquet).unwrap();
    std::fs::write(&parquet, &bytes[..bytes.len() / 2]).unwrap();
    let o = vigil(&["dataset", "validate", &out_s]);
    assert_eq!(o.status.code(), Some(3));
    assert!(stdout(&o).contains("file-000.parquet"), "{}", stdout(&o));

    // A missing meta file: validate exits 3, info exits 1; both name the file.
    std::fs::remove_file(out.join("meta/tasks.parquet")).unwrap();
    let o = vigil(&["dataset", "validate", &out_s]);
    assert_eq!(o.status.code(), Some(3));
    assert!(stdout(&o).contains("tasks.parquet"), "{}", stdout(&o));
    let o = vigil(&["dataset", "info", &out_s]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("tasks.parquet"), "{}", stderr(&o));
}

#[test]
fn collection_is_seeded_and_deterministic() {
    let tmp = tempfile::tempdir().unwrap();
    let run = |name: &str, threads: &str| {
        let out = tmp.path().join(name);
        let o = vigil(&[
            "collect",
            "pusht",
            "--episodes",
            "2",
            "--seed",
            "5",
            "--quality",
            "medium",
            "--threads",
            threads,
            "--out",
            &out.to_string_lossy(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let ds = vigil_data::Dataset::open(&out).unwrap();
        (0..2)
            .map(|i| {
                ds.read_episode(i)
                    .unwrap()
                    .f32_column("action")
                    .unwrap()
                    .to_vec()
            })
            .collect::<Vec<_>>()
    };
    let a = run("a", "1");
    let b = run("b", "2");
    assert_eq!(
        a, b,
        "same seed, same demonstrations, whatever the thread count"
    );
}

#[test]
fn an_expert_settings_file_reaches_the_expert_is_saved_and_is_checked() {
    let tmp = tempfile::tempdir().unwrap();
    let normal = write(
        tmp.path(),
        "normal.toml",
        "direction_spread_deg = 0.0\ncorner_fraction = 0.0\ncandidates = 16\nquality = \"medium\"\n\
         strategy = \"normal-pushes\"\n",
    );
    // (16 candidates instead of 96 keep the debug build's expert quick)
    let few = write(
        tmp.path(),
        "few.toml",
        "candidates = 16\nquality = \"medium\"\n",
    );
    let collect = |name: &str, extra: &[&str]| {
        let out = tmp.path().join(name);
        let mut args = vec![
            "collect",
            "pusht",
            "--episodes",
            "1",
            "--seed",
            "3",
            "--threads",
            "1",
        ];
        args.extend_from_slice(extra);
        let out_s = out.to_string_lossy().into_owned();
        args.extend_from_slice(&["--out", &out_s]);
        let o = vigil(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        let run: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out.join("meta/vigil_run.json")).unwrap(),
        )
        .unwrap();
        let ds = vigil_data::Dataset::open(&out).unwrap();
        let actions = ds
            .read_episode(0)
            .unwrap()
            .f32_column("action")
            .unwrap()
            .to_vec();
        // (the strategy label, when the settings name one, is in every episode's metadata)
        assert_eq!(
            ds.episodes()[0].extra.get("strategy"),
            run["expert"].get("strategy"),
            "{name}"
        );
        (run, actions)
    };
    let (run, from_file) = collect("file", &["--expert-config", &normal]);
    assert_eq!(run["expert"]["direction_spread_deg"], 0.0);
    assert_eq!(run["expert"]["corner_fraction"], 0.0);
    assert_eq!(run["expert"]["quality"], "medium");
    assert_eq!(run["expert"]["strategy"], "normal-pushes");
    assert_eq!(run["expert"]["candidates"], 16);
    assert_eq!(
        run["expert"]["refine_top"], 6,
        "unset fields keep their defaults"
    );
    // --quality overrides the file's tier; the rest of the file still applies.
    let (run, _) = collect("high", &["--expert-config", &normal, "--quality", "high"]);
    assert_eq!(run["expert"]["quality"], "high");
    assert_eq!(run["expert"]["direction_spread_deg"], 0.0);
    // The settings reach the expert: the same seed, tier and candidates with oblique pushes allowed act
    // differently.
    let (run, oblique) = collect("few", &["--expert-config", &few]);
    assert_eq!(run["expert"]["direction_spread_deg"], 40.0);
    assert_ne!(from_file, oblique);

    // An out-of-range value, an unknown field and a blank strategy label: errors naming the file, the
    // field and the value.
    for (name, text, expect) in [
        (
            "wide.toml",
            "direction_spread_deg = 95.0\n",
            ["direction_spread_deg", "95"],
        ),
        (
            "typo.toml",
            "spread_deg = 1.0\n",
            ["spread_deg", "unknown field"],
        ),
        (
            "blank.toml",
            "strategy = \" \"\n",
            ["strategy", "must name"],
        ),
    ] {
        let file = write(tmp.path(), name, text);
        let out = tmp.path().join(name).with_extension("out");
        let o = vigil(&[
            "collect",
            "pusht",
            "--episodes",
            "1",
            "--expert-config",
            &file,
            "--out",
            &out.to_string_lossy(),
        ]);
        assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
        let err = stderr(&o);
        assert!(err.contains(name), "{err}");
        for e in expect {
            assert!(err.contains(e), "{e} missing from {err}");
        }
        assert!(!out.exists(), "nothing is written on a bad settings file");
    }
}

#[test]
fn an_interrupted_collection_resumes_to_the_same_dataset() {
    let tmp = tempfile::tempdir().unwrap();
    let straight = tmp.path().join("straight");
    let resumed = tmp.path().join("resumed");
    let (straight_s, resumed_s) = (
        straight.to_string_lossy().into_owned(),
        resumed.to_string_lossy().into_owned(),
    );
    let common = [
        "collect",
        "pusht",
        "--episodes",
        "3",
        "--seed",
        "11",
        "--quality",
        "low",
    ];

    let o = vigil(&[&common[..], &["--out", &straight_s]].concat());
    assert!(o.status.success(), "{}", stderr(&o));

    let o = vigil(&[&common[..], &["--out", &resumed_s, "--stop-after", "1"]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        !resumed.exists(),
        "an unfinished collection must not look complete"
    );
    assert!(tmp.path().join("resumed.partial").exists());
    assert!(vigil_data::Dataset::open(&resumed).is_err());

    // Without --resume the staged work is not touched.
    let o = vigil(&[&common[..], &["--out", &resumed_s]].concat());
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("--resume"), "{}", stderr(&o));
    // Resuming with other options is refused, naming the option and both values.
    let o = vigil(&[
        "collect",
        "pusht",
        "--episodes",
        "3",
        "--seed",
        "12",
        "--quality",
        "low",
        "--out",
        &resumed_s,
        "--resume",
    ]);
    assert_eq!(o.status.code(), Some(1));
    let e = stderr(&o);
    assert!(e.contains("seed = 11") && e.contains("seed = 12"), "{e}");

    let o = vigil(&[&common[..], &["--out", &resumed_s, "--resume"]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let a = vigil_data::Dataset::open(&straight).unwrap();
    let b = vigil_data::Dataset::open(&resumed).unwrap();
    assert_eq!(b.num_episodes(), 3);
    for i in 0..3 {
        let ea = a.read_episode(i).unwrap();
        let eb = b.read_episode(i).unwrap();
        assert_eq!(
            ea.f32_column("action").unwrap(),
            eb.f32_column("action").unwrap(),
            "episode {i}"
        );
        assert_eq!(
            ea.f32_column("observation.state").unwrap(),
            eb.f32_column("observation.state").unwrap()
        );
    }
    let o = vigil(&["dataset", "validate", &resumed_s]);
    assert_eq!(o.status.code(), Some(0), "{}", stdout(&o));
}

#[test]
fn collect_and_expert_run_the_same_episodes() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("d");
    let args = [
        "pusht",
        "--episodes",
        "3",
        "--seed",
        "20",
        "--quality",
        "medium",
    ];
    let o = vigil(&[&["collect"][..], &args, &["--out", &out.to_string_lossy()]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let o = vigil(&[&["expert"][..], &args, &["--json"]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    let report: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();

    let ds = vigil_data::Dataset::open(&out).unwrap();
    let lengths: Vec<usize> = ds.episodes().iter().map(|e| e.length).collect();
    let mean_steps = lengths.iter().sum::<usize>() as f64 / 3.0;
    assert!(
        (report["mean_steps"].as_f64().unwrap() - mean_steps).abs() < 1e-9,
        "{report} vs {lengths:?}"
    );
    let failed: Vec<u64> = ds
        .episodes()
        .iter()
        .filter(|e| e.success != Some(true))
        .map(|e| e.extra["seed"].as_u64().unwrap())
        .collect();
    assert_eq!(report["failed_seeds"], serde_json::json!(failed));
}

/// Issue 13: `rollout`, `collect`, `eval` and `expert` write what the binary before the move wrote
/// (`crates/policy/tests/fixtures`, commands in its README), byte for byte. Skipped, only in
/// `meta/vigil_run.json`: the command line, the version and (added since) the policy's fingerprint
/// `policy_id`; in the `--json` outputs: `seconds`.
#[test]
fn issue_13_outputs_are_byte_identical_to_v0() {
    use sha2::Digest as _;
    #[cfg(target_arch = "x86_64")]
    let recorded_cpu_class = std::arch::is_x86_feature_detected!("avx512f");
    #[cfg(not(target_arch = "x86_64"))]
    let recorded_cpu_class = false;
    if !recorded_cpu_class {
        eprintln!(
            "skipped: the v0 fixtures were recorded on an x86-64 CPU with AVX-512 (gemm kernels)"
        );
        return;
    }
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let fixtures = root.join("crates/policy/tests/fixtures");
    let tmp = tempfile::tempdir().unwrap();
    let t = |name: &str| tmp.path().join(name).to_string_lossy().into_owned();
    // From the repository root, so that `--policy models/pusht-dp` is recorded as in v0.
    let run = |args: &[&str]| {
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_vigil"))
            .args(args)
            .current_dir(&root)
            .output()
            .unwrap();
        assert!(o.status.success(), "{args:?}: {}", stderr(&o));
        stdout(&o)
    };
    let dp = ["--policy", "models/pusht-dp"];
    // The v0 fixtures are v2.1 datasets (recorded before v3.0 became the default).
    let rollout = [
        "rollout",
        "pusht",
        "--seed",
        "7",
        "--batch",
        "2",
        "--dataset-version",
        "v2.1",
    ];
    let (a, a_gifs) = (t("rollout-v0"), t("rollout-v0-gifs"));
    run(&[
        &rollout[..],
        &dp,
        &["--episodes", "3", "--out", &a, "--gif-dir", &a_gifs],
    ]
    .concat());
    let (b, b_gifs) = (t("rollout-v0-frames"), t("rollout-v0-frames-gifs"));
    let ood = [
        "--variation",
        "scale-ood",
        "--execution-horizon",
        "5",
        "--sampler",
        "ddim-5",
    ];
    let b_args = [
        "--episodes",
        "1",
        "--frames",
        "--threads",
        "1",
        "--out",
        &b,
        "--gif-dir",
        &b_gifs,
    ];
    run(&[&rollout[..], &dp, &ood, &b_args].concat());
    run(&[
        "collect",
        "pusht",
        "--episodes",
        "2",
        "--seed",
        "3",
        "--dataset-version",
        "v2.1",
        "--out",
        &t("collect-v0"),
    ]);
    let medium = [
        "--quality",
        "medium",
        "--images",
        "--dataset-version",
        "v2.1",
        "--out",
    ];
    run(&[
        &["collect", "pusht", "--episodes", "1", "--seed", "5"][..],
        &medium,
        &[&t("collect-v0-images")],
    ]
    .concat());
    let eval = ["eval", "pusht", "--seed", "7", "--json"];
    let eval_out = run(&[&eval[..], &dp, &["--episodes", "3"]].concat());
    let eval_ood = run(&[&eval[..], &dp, &["--episodes", "2"], &ood].concat());
    let expert = run(&[
        "expert",
        "pusht",
        "--episodes",
        "3",
        "--seed",
        "3",
        "--json",
    ]);

    let sha = |path: &std::path::Path| {
        let d = sha2::Sha256::digest(std::fs::read(path).unwrap());
        d.iter().fold(String::new(), |mut s, b| {
            let _ = std::fmt::Write::write_fmt(&mut s, format_args!("{b:02x}"));
            s
        })
    };
    let sums = std::fs::read_to_string(fixtures.join("v0.sha256")).unwrap();
    for (expected, rel) in sums.lines().filter_map(|l| l.split_once("  ")) {
        assert_eq!(
            sha(&tmp.path().join(rel)),
            expected,
            "{rel} differs from v0"
        );
    }
    for rel in [
        "data/chunk-000/episode_000000.parquet",
        "data/chunk-000/episode_000001.parquet",
        "data/chunk-000/episode_000002.parquet",
        "meta/episodes.jsonl",
        "meta/episodes_stats.jsonl",
        "meta/info.json",
        "meta/tasks.jsonl",
    ] {
        let (now, v0) = (
            tmp.path().join("rollout-v0").join(rel),
            fixtures.join("rollout-v0").join(rel),
        );
        assert!(
            std::fs::read(now).unwrap() == std::fs::read(v0).unwrap(),
            "rollout-v0/{rel} differs from v0"
        );
    }
    let without_command = |path: std::path::PathBuf| {
        let mut v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        let map = v.as_object_mut().unwrap();
        assert!(map.remove("command").is_some() && map.remove("vigil_version").is_some());
        // Added after v0 (issue 17): the policy's fingerprint in rollout runs.
        map.remove("policy_id");
        v
    };
    for (name, v0) in [
        (
            "rollout-v0",
            fixtures.join("rollout-v0/meta/vigil_run.json"),
        ),
        (
            "rollout-v0-frames",
            fixtures.join("runs/rollout-v0-frames.json"),
        ),
        ("collect-v0", fixtures.join("runs/collect-v0.json")),
        (
            "collect-v0-images",
            fixtures.join("runs/collect-v0-images.json"),
        ),
    ] {
        let now = tmp.path().join(name).join("meta/vigil_run.json");
        assert_eq!(
            without_command(now),
            without_command(v0),
            "{name}/meta/vigil_run.json"
        );
    }
    // The JSON lines byte for byte (key order included), the wall-clock `seconds` set to 0.
    let zero_seconds = |text: &str| {
        let (head, tail) = text
            .trim_end()
            .split_once("\"seconds\":")
            .expect("a seconds field");
        let rest = tail.find([',', '}']).map_or("", |i| &tail[i..]);
        format!("{head}\"seconds\":0{rest}")
    };
    for (now, name) in [
        (eval_out, "eval"),
        (eval_ood, "eval-ood"),
        (expert, "expert"),
    ] {
        let v0 = std::fs::read_to_string(fixtures.join(format!("runs/{name}.json"))).unwrap();
        assert_eq!(zero_seconds(&now), zero_seconds(&v0), "{name} --json");
    }
}
