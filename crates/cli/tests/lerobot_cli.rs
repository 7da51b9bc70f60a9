//! `vigil export lerobot`, `vigil export predictions`, `vigil import lerobot`: a policy made by
//! LeRobot (the committed fixture of `vigil-policy`) imported and rolled out; the shipped policy
//! exported and imported back; exit codes and messages on bad input.

mod common;

use std::path::{Path, PathBuf};

use common::{stderr, stdout, vigil, write};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn tiny() -> String {
    repo()
        .join("crates/policy/tests/fixtures/lerobot-0.4.4/tiny-diffusion")
        .to_string_lossy()
        .into_owned()
}

fn json(o: &std::process::Output) -> serde_json::Value {
    assert!(o.status.success(), "{}", stderr(o));
    serde_json::from_str(&stdout(o)).unwrap()
}

#[test]
fn a_lerobot_policy_imports_and_runs_in_eval_and_rollout() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("imported");
    let out_s = out.to_string_lossy().into_owned();
    let s = json(&vigil(&["import", "lerobot", &tiny(), "--out", &out_s]));
    assert_eq!(s["obs_key"], "observation.keypoints");
    assert_eq!(s["sampler"], "ddim-10");
    // A second import into the same directory is refused without --overwrite.
    let o = vigil(&["import", "lerobot", &tiny(), "--out", &out_s]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("--overwrite"), "{}", stderr(&o));
    let e = json(&vigil(&[
        "eval",
        "pusht",
        "--policy",
        &out_s,
        "--episodes",
        "1",
        "--seed",
        "0",
        "--json",
    ]));
    assert_eq!(e["episodes"], 1);
    let rec = tmp.path().join("rollouts");
    let o = vigil(&[
        "rollout",
        "pusht",
        "--policy",
        &out_s,
        "--episodes",
        "1",
        "--seed",
        "0",
        "--batch",
        "2",
        "--out",
        &rec.to_string_lossy(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(rec.join("meta/info.json").exists());
}

#[test]
fn export_then_import_then_predict_agree() {
    let tmp = tempfile::tempdir().unwrap();
    let policy = repo().join("models/pusht-dp");
    let policy = policy.to_string_lossy();
    let lr = tmp.path().join("lr");
    let lr_s = lr.to_string_lossy().into_owned();
    let s = json(&vigil(&[
        "export", "lerobot", "--policy", &policy, "--out", &lr_s,
    ]));
    assert_eq!(s["tensors"], 148);
    let back = tmp.path().join("back").to_string_lossy().into_owned();
    json(&vigil(&["import", "lerobot", &lr_s, "--out", &back]));
    let noise: Vec<f32> = (0..2 * 16 * 2)
        .map(|i| ((i * 37 % 11) as f32 - 5.0) / 4.0)
        .collect();
    let window: Vec<f32> = (0..40).map(|i| 120.0 + 7.0 * i as f32).collect();
    let req = write(
        tmp.path(),
        "req.json",
        &serde_json::json!({"obs_window": window, "batch": 2, "noise": noise, "timesteps": [50]})
            .to_string(),
    );
    let a = json(&vigil(&[
        "export",
        "predictions",
        "--policy",
        &policy,
        "--input",
        &req,
    ]));
    let b = json(&vigil(&[
        "export",
        "predictions",
        "--policy",
        &back,
        "--input",
        &req,
    ]));
    let f = |v: &serde_json::Value| -> Vec<f64> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect()
    };
    let (ca, cb) = (f(&a["chunk_normalized"]), f(&b["chunk_normalized"]));
    assert_eq!(ca.len(), 64);
    let d = ca
        .iter()
        .zip(&cb)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    assert!(d < 1e-4, "{d}");
    assert_eq!(a["eps"][0]["t"], 50);
}

#[test]
fn bad_lerobot_inputs_name_the_file_field_and_value() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("lr");
    std::fs::create_dir(&dir).unwrap();
    for e in std::fs::read_dir(tiny()).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), dir.join(e.file_name())).unwrap();
    }
    let cfg = dir.join("config.json");
    let text = std::fs::read_to_string(&cfg)
        .unwrap()
        .replace("\"diffusion\"", "\"act\"");
    std::fs::write(&cfg, text).unwrap();
    let out = tmp.path().join("o").to_string_lossy().into_owned();
    let o = vigil(&["import", "lerobot", &dir.to_string_lossy(), "--out", &out]);
    assert_eq!(o.status.code(), Some(1));
    let e = stderr(&o);
    assert!(
        e.contains("config.json: type = \"act\"") && e.contains("diffusion"),
        "{e}"
    );
    assert!(!Path::new(&out).join("policy.json").exists());
    let o = vigil(&[
        "export",
        "lerobot",
        "--policy",
        &repo().join("models/pusht-dp").to_string_lossy(),
        "--out",
        &out,
        "--state-dims",
        "18,30",
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("[18, 30]"), "{}", stderr(&o));
}
