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
    for v in vlm {
        // PushT's 10 Hz control period: the prompt's time is the frame's environment step / 10.
        let env_step = v["env_step"].as_u64().unwrap() as f64;
        assert_eq!(v["elapsed_secs"].as_f64(), Some(env_step * 0.1), "{v}");
    }
    assert!(episode["alarm"]["detector"].is_string());
    assert_eq!(episode["stac"]["scores"].as_array().unwrap().len(), 38);
    assert!(!text.contains("sk-cli-secret-42"));
}

/// `crates/monitor`, where the golden files' relative paths start.
fn monitor_dir() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../monitor")
}

const GOLDEN: &str = "tests/fixtures/golden";
const GOLDEN_VLM_URL: &str = "http://127.0.0.1:18765/v1";

/// Runs `vigil` in `crates/monitor` with `VIGIL_VLM_API_KEY` set; asserts success, returns stdout.
fn vigil_in_monitor(args: &[&str]) -> String {
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_vigil"))
        .current_dir(monitor_dir())
        .args(args)
        .env("VIGIL_VLM_API_KEY", "sk-golden")
        .output()
        .unwrap();
    assert!(o.status.success(), "{args:?}: {}", stderr(&o));
    stdout(&o)
}

fn golden(name: &str) -> String {
    std::fs::read_to_string(monitor_dir().join(GOLDEN).join(name)).unwrap()
}

/// Compares an output with its golden file: JSON numbers to a relative 1e-6 (the policy's sums go through
/// `gemm`, whose kernels depend on the CPU: the goldens were recorded with AVX-512), everything else exactly.
fn assert_golden(got: &str, name: &str) {
    let want = golden(name);
    if let (Ok(g), Ok(w)) = (
        serde_json::from_str::<serde_json::Value>(got),
        serde_json::from_str::<serde_json::Value>(&want),
    ) {
        assert!(
            close(&g, &w),
            "{name}: {got}\n differs from the golden file:\n{want}"
        );
    } else {
        assert_eq!(got, want, "{name}");
    }
}

fn close(a: &serde_json::Value, b: &serde_json::Value) -> bool {
    close_within(a, b, 1e-6, 0.0)
}

/// JSON values equal up to `|x - y| <= rel * max(|x|, |y|) + abs` for numbers.
fn close_within(a: &serde_json::Value, b: &serde_json::Value, rel: f64, abs: f64) -> bool {
    use serde_json::Value;
    let each = |x: &Value, y: &Value| close_within(x, y, rel, abs);
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            (x - y).abs() <= rel * x.abs().max(y.abs()).max(1e-12) + abs
        }
        (Value::Array(x), Value::Array(y)) => {
            x.len() == y.len() && x.iter().zip(y).all(|(x, y)| each(x, y))
        }
        (Value::Object(x), Value::Object(y)) => {
            x.len() == y.len() && x.iter().all(|(k, v)| y.get(k).is_some_and(|w| each(v, w)))
        }
        _ => a == b,
    }
}

/// `scripted_vlm.py` in the test: an OpenAI-compatible endpoint that answers `failure` when the
/// prompt's elapsed time is at least 15 s and `ok` otherwise. Returns its base URL.
fn scripted_vlm() -> String {
    use std::io::{BufRead as _, BufReader, Read as _, Write as _};
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!("http://{}/v1", listener.local_addr().unwrap());
    std::thread::spawn(move || {
        for stream in listener.incoming().flatten() {
            std::thread::spawn(move || {
                let mut reader = BufReader::new(stream);
                let mut len = 0;
                loop {
                    let mut line = String::new();
                    reader.read_line(&mut line).unwrap();
                    if line.trim().is_empty() {
                        break;
                    }
                    if let Some((k, v)) = line.split_once(':')
                        && k.eq_ignore_ascii_case("content-length")
                    {
                        len = v.trim().parse().unwrap();
                    }
                }
                let mut body = vec![0; len];
                reader.read_exact(&mut body).unwrap();
                let request: serde_json::Value = serde_json::from_slice(&body).unwrap();
                let text = request["messages"][0]["content"][0]["text"]
                    .as_str()
                    .unwrap();
                let marker = "The current elapsed time is ";
                let at = text.find(marker).unwrap() + marker.len();
                let secs: f64 = text[at..].split(' ').next().unwrap().parse().unwrap();
                let verdict = if secs >= 15.0 { "failure" } else { "ok" };
                let reply = serde_json::json!({"choices": [{"index": 0, "finish_reason": "stop",
                    "message": {"role": "assistant",
                        "content": format!("Analysis: scripted.\nOverall assessment: {verdict}")}}]})
                .to_string();
                let mut stream = reader.into_inner();
                write!(
                    stream,
                    "HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\
                     Connection: close\r\n\r\n{reply}",
                    reply.len()
                )
                .unwrap();
            });
        }
    });
    url
}

/// Every `vigil monitor` command reproduces the previous binary's outputs on the rollout fixtures
/// (`crates/monitor/tests/fixtures/golden`, made by its `capture.sh`): calibration files of every
/// score, `eval --json` and its report, the VLM / Sentinel / joint rows, `scores` and `splits`.
#[test]
fn monitor_commands_reproduce_the_golden_outputs() {
    let tmp = tempfile::tempdir().unwrap();
    let t = |name: &str| tmp.path().join(name).to_string_lossy().into_owned();
    let (id, ood) = ("tests/fixtures/rollouts/id", "tests/fixtures/rollouts/ood");
    let policy = "../../models/pusht-dp";
    let cal = format!("{GOLDEN}/cal");
    vigil_in_monitor(&[
        "monitor",
        "calibrate",
        "--rollouts",
        id,
        "--score",
        "all",
        "--policy",
        policy,
        "--model-samples",
        "2",
        "--episodes",
        "3",
        "--rule",
        "plain",
        "--out",
        &t("cal"),
    ]);
    let mut names = 0;
    for entry in std::fs::read_dir(tmp.path().join("cal")).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        let got = std::fs::read_to_string(&path).unwrap();
        if name == "rnd.json" {
            // 500 training steps amplify the last bits of a CPU's kernels: a looser comparison.
            let (g, w): (serde_json::Value, serde_json::Value) = (
                serde_json::from_str(&got).unwrap(),
                serde_json::from_str(&golden("cal/rnd.json")).unwrap(),
            );
            assert!(
                close_within(&g, &w, 1e-3, 1e-4),
                "rnd.json differs from the golden file"
            );
        } else {
            assert_golden(&got, &format!("cal/{name}"));
        }
        names += 1;
    }
    assert_eq!(names, 12, "every built-in score");
    let json = vigil_in_monitor(&[
        "monitor",
        "eval",
        "--calibration",
        &cal,
        "--rollouts",
        id,
        ood,
        "--policy",
        policy,
        "--pool",
        "both=id,ood",
        "--pool",
        "ood=ood",
        "--report",
        &t("report"),
        "--json",
    ]);
    assert_golden(&json, "eval.json");
    for file in ["metrics.json", "report.md"] {
        let got = std::fs::read_to_string(tmp.path().join("report").join(file)).unwrap();
        assert_golden(&got, &format!("report/{file}"));
    }
    assert_eq!(golden("eval.txt"), golden("report/report.md") + "\n");
    let text = vigil_in_monitor(&[
        "monitor",
        "eval",
        "--calibration",
        &format!("{cal}/stac-mmd.json"),
        "--rollouts",
        id,
        ood,
        "--pool",
        "both=id,ood",
        "--pool",
        "ood=ood",
    ]);
    let wanted = golden("eval.txt");
    let is_stac = |l: &&str| {
        !l.starts_with("| ")
            || l.starts_with("| stac-mmd ")
            || l.starts_with("| score")
            || l.starts_with("| ---")
    };
    assert_eq!(
        text.lines().filter(is_stac).collect::<Vec<_>>(),
        wanted.lines().filter(is_stac).collect::<Vec<_>>()
    );

    let url = scripted_vlm();
    let vlm = [
        "--vlm",
        "openai",
        "--vlm-base-url",
        &url,
        "--vlm-model",
        "test-vlm",
    ];
    let (joint_out, stac_out) = (t("joint.json"), t("stac-mmd.json"));
    let mut args = vec![
        "monitor",
        "calibrate",
        "--rollouts",
        id,
        "--score",
        "stac-mmd",
        "--episodes",
        "3",
        "--delta",
        "0.5",
        "--joint-out",
        &joint_out,
        "--out",
        &stac_out,
    ];
    args.extend(vlm);
    vigil_in_monitor(&args);
    for (file, want) in [
        (&stac_out, "joint/stac-mmd.json"),
        (&joint_out, "joint/joint-stac-mmd.json"),
    ] {
        let got = std::fs::read_to_string(file).unwrap();
        assert_eq!(got.replace(&url, GOLDEN_VLM_URL), golden(want), "{file}");
    }
    let joint = format!("{GOLDEN}/joint/joint-stac-mmd.json");
    let (stac, temporal) = (
        format!("{GOLDEN}/joint/stac-mmd.json"),
        format!("{cal}/temporal-min.json"),
    );
    let mut args = vec![
        "monitor",
        "eval",
        "--calibration",
        &stac,
        &temporal,
        "--joint-calibration",
        &joint,
        "--rollouts",
        id,
        ood,
        "--json",
    ];
    args.extend(vlm);
    let json = vigil_in_monitor(&args);
    assert_eq!(json.replace(&url, GOLDEN_VLM_URL), golden("eval-vlm.json"));

    let scores = vigil_in_monitor(&[
        "monitor",
        "scores",
        "--rollouts",
        id,
        "--score",
        "stac-mmd",
        "--json",
    ]);
    assert_eq!(scores, golden("scores-stac-mmd.json"));
    let scores = vigil_in_monitor(&[
        "monitor",
        "scores",
        "--rollouts",
        ood,
        "--calibration",
        &format!("{cal}/embedding-mahalanobis.json"),
        "--policy",
        policy,
        "--json",
    ]);
    assert_eq!(scores, golden("scores-embedding.json"));
    let scores = vigil_in_monitor(&[
        "monitor",
        "scores",
        "--rollouts",
        id,
        "--score",
        "temporal-min",
    ]);
    assert_eq!(scores, golden("scores-temporal-min.txt"));
    let splits = vigil_in_monitor(&[
        "monitor",
        "splits",
        "--rollouts",
        id,
        ood,
        "--score",
        "stac-mmd,elapsed-time",
        "--calibration-episodes",
        "2",
        "--splits",
        "20",
        "--delta",
        "0.5",
        "--json",
    ]);
    assert_eq!(splits, golden("splits.json"));
}

/// The VLM flags over a config file, as `eval` records the settings (a zero request budget: no request
/// leaves, every answer is an error and never a failure), and errors that name the flag or the file.
#[test]
fn vlm_flags_override_a_config_file_and_errors_name_them() {
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("vlm.toml");
    std::fs::write(
        &file,
        "[backend]\nbackend = \"anthropic\"\nmodel = \"claude-x\"\nmax_requests = 7\n\n\
         [monitor]\ntemplates = [\"video-qa\", \"image-qa\", \"video-qa\"]\nframe_stride = 2\n\n\
         [monitor.schedule]\nevery_inference_steps = 5\nat_fractions = []\nat_end = false\n",
    )
    .unwrap();
    let file = file.to_str().unwrap();
    let cal = format!("{GOLDEN}/cal/stac-mmd.json");
    let json = vigil_in_monitor(&[
        "monitor",
        "eval",
        "--calibration",
        &cal,
        "--rollouts",
        "tests/fixtures/rollouts/ood",
        "--vlm-config",
        file,
        "--vlm-model",
        "claude-y",
        "--vlm-every",
        "30",
        "--vlm-max-requests",
        "0",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    let (backend, monitor) = (&v["vlm"]["backend"], &v["vlm"]["monitor"]);
    assert_eq!(backend["backend"], "anthropic");
    assert_eq!(
        (&backend["model"], &backend["max_requests"]),
        (&"claude-y".into(), &0.into())
    );
    assert_eq!(monitor["templates"].as_array().unwrap().len(), 3);
    assert_eq!(monitor["frame_stride"], 2);
    let schedule =
        serde_json::json!({"every_inference_steps": 30, "at_fractions": [], "at_end": true});
    assert_eq!(
        monitor["schedule"], schedule,
        "the flags replace the file's schedule"
    );
    assert_eq!(
        v["results"][0]["score"],
        "vlm:anthropic:claude-y:video-qa+image-qa+video-qa"
    );
    assert_eq!(
        v["results"][0]["metrics"]["tp"], 0,
        "errors are not failures"
    );

    let error = |args: &[&str]| {
        let out = tmp.path().join("c.json");
        let mut all = vec![
            "monitor",
            "calibrate",
            "--rollouts",
            "tests/fixtures/rollouts/id",
        ];
        all.extend([
            "--rule",
            "plain",
            "--episodes",
            "3",
            "--out",
            out.to_str().unwrap(),
        ]);
        all.extend(args);
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_vigil"))
            .current_dir(monitor_dir())
            .args(&all)
            .output()
            .unwrap();
        assert!(!o.status.success(), "{args:?}");
        stderr(&o)
    };
    std::fs::write(file, "[backend]\nbackend = \"anthropic\"\nmodle = \"x\"\n").unwrap();
    let err = error(&["--vlm-config", file]);
    assert!(err.contains("vlm.toml") && err.contains("modle"), "{err}");
    let err = error(&["--vlm", "gemini"]);
    assert!(
        err.contains("--vlm gemini") && err.contains("openai"),
        "{err}"
    );
    let err = error(&["--vlm", "openai", "--vlm-templates", "video"]);
    assert!(
        err.contains("--vlm-templates video") && err.contains("video-qa-goal-images"),
        "{err}"
    );
}

fn fixture_rollouts(name: &str) -> String {
    format!(
        "{}/../monitor/tests/fixtures/rollouts/{name}",
        env!("CARGO_MANIFEST_DIR")
    )
}

#[test]
fn time_varying_calibration_cutoff_sweep_and_fresh_fpr_on_the_fixtures() {
    let tmp = tempfile::tempdir().unwrap();
    let (id, ood) = (fixture_rollouts("id"), fixture_rollouts("ood"));
    let cal = tmp.path().join("cal");
    let o = vigil(&[
        "monitor",
        "calibrate",
        "--rollouts",
        &id,
        "--score",
        "stac-mmd,elapsed-time",
        "--episodes",
        "3",
        "--rule",
        "plain",
        "--threshold-rule",
        "per-step",
        "--out",
        cal.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("per-step on the margin"),
        "{}",
        stderr(&o)
    );
    let text = std::fs::read_to_string(cal.join("stac-mmd.json")).unwrap();
    let file: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(file["threshold_rule"], "per-step");
    assert_eq!(file["series"].as_array().unwrap().len(), 3);

    let report = tmp.path().join("sweep");
    let o = vigil(&[
        "monitor",
        "sweep",
        "--calibration",
        cal.to_str().unwrap(),
        "--rollouts",
        &id,
        &ood,
        "--cutoffs",
        "2:10:4",
        "--rules",
        "constant,per-step",
        "--report",
        report.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let sweep: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(sweep["cutoffs"], serde_json::json!([2, 6, 10]));
    // 2 scores x 2 rules x 3 cut-offs, one pool.
    assert_eq!(sweep["summary"].as_array().unwrap().len(), 12);
    assert_eq!(sweep["rows"].as_array().unwrap().len(), 12);
    for file in [
        "sweep.json",
        "sweep-auroc.png",
        "sweep-balanced-accuracy-constant.png",
        "sweep-balanced-accuracy-per-step.png",
    ] {
        assert!(report.join(file).exists(), "{file}");
    }
    // At T = 2 every episode's elapsed time is the same: AUROC 0.5, nothing to tell apart.
    let at_2 = sweep["summary"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["score"] == "elapsed-time" && s["rule"] == "constant" && s["cutoff"] == 2)
        .unwrap();
    assert_eq!(at_2["auroc"]["mean"], 0.5);

    let o = vigil(&[
        "monitor",
        "fpr",
        "--calibration-rollouts",
        &id,
        "--test-rollouts",
        &id,
        &ood,
        "--episodes",
        "3",
        "--delta",
        "0.5",
        "--rules",
        "constant,per-step",
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let fpr: serde_json::Value = serde_json::from_str(&stdout(&o)).unwrap();
    let results = fpr["results"].as_array().unwrap();
    assert_eq!(results.len(), 2);
    let tests = fpr["test_successes"].as_u64().unwrap();
    assert_eq!(results[0]["sets"][0]["tests"].as_u64(), Some(tests));
    assert!(
        results[1]["theory"].is_null(),
        "per step: no episode-level theory"
    );

    let cal_dir = cal.to_str().unwrap();
    let out = tmp.path().join("x.json");
    let out = out.to_str().unwrap();
    for (args, needle) in [
        (
            vec![
                "sweep",
                "--calibration",
                cal_dir,
                "--rollouts",
                &id,
                "--cutoffs",
                "0:5",
            ],
            "--cutoffs",
        ),
        (
            vec![
                "sweep",
                "--calibration",
                cal_dir,
                "--rollouts",
                &id,
                "--rules",
                "linear",
            ],
            "--rules linear",
        ),
        (
            vec![
                "calibrate",
                "--rollouts",
                &id,
                "--out",
                out,
                "--kde-bandwidth",
                "wide",
            ],
            "--kde-bandwidth",
        ),
        (
            vec![
                "calibrate",
                "--rollouts",
                &id,
                "--out",
                out,
                "--calibrate-on",
                "mean",
            ],
            "--calibrate-on",
        ),
        (
            vec![
                "calibrate",
                "--rollouts",
                &id,
                "--out",
                out,
                "--threshold-rule",
                "x",
            ],
            "--threshold-rule",
        ),
    ] {
        let mut all = vec!["monitor"];
        all.extend(args);
        let o = vigil(&all);
        assert!(!o.status.success(), "{all:?}");
        assert!(stderr(&o).contains(needle), "{needle}: {}", stderr(&o));
    }
}
