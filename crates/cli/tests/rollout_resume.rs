//! `vigil rollout pusht --stop-after / --resume`: a recording interrupted and continued comes out
//! byte-identical to one run whole; a staged recording is neither overwritten by accident nor
//! continued with other settings.

mod common;

use std::collections::BTreeMap;
use std::path::Path;

use common::{stderr, vigil};

fn policy_dir() -> String {
    concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/pusht-dp").to_owned()
}

/// Every file under `dir` by relative path (the run file aside: it holds the command line).
fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(&d).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                stack.push(path);
            } else {
                let rel = path
                    .strip_prefix(dir)
                    .unwrap()
                    .to_string_lossy()
                    .into_owned();
                if rel != "meta/vigil_run.json" {
                    out.insert(rel, std::fs::read(&path).unwrap());
                }
            }
        }
    }
    out
}

#[test]
fn an_interrupted_recording_resumes_into_the_same_dataset() {
    let tmp = tempfile::tempdir().unwrap();
    let p = |name: &str| tmp.path().join(name).to_string_lossy().into_owned();
    let policy = policy_dir();
    let rollout = |out: &str, seed: &str, extra: &[&str]| {
        let mut args = vec![
            "rollout",
            "pusht",
            "--policy",
            &policy,
            "--episodes",
            "5",
            "--seed",
            seed,
            "--batch",
            "2",
            "--threads",
            "1",
            "--out",
            out,
        ];
        args.extend_from_slice(extra);
        vigil(&args)
    };
    let o = rollout(&p("whole"), "100000", &[]);
    assert!(o.status.success(), "{}", stderr(&o));

    let o = rollout(&p("pieces"), "100000", &["--stop-after", "2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("stopped after 2 of 5 episodes"),
        "{}",
        stderr(&o)
    );
    assert!(!tmp.path().join("pieces").exists());
    assert!(tmp.path().join("pieces.partial").exists());
    // Without --resume the staged recording is refused, not replaced.
    let o = rollout(&p("pieces"), "100000", &[]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("unfinished recording: continue it with --resume"),
        "{}",
        stderr(&o)
    );
    // Another seed is another recording.
    let o = rollout(&p("pieces"), "100001", &["--resume"]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("`seed` was 100000 and is now 100001"),
        "{}",
        stderr(&o)
    );
    // Resumed in two more pieces.
    let o = rollout(&p("pieces"), "100000", &["--resume", "--stop-after", "1"]);
    assert!(
        stderr(&o).contains("stopped after 3 of 5 episodes"),
        "{}",
        stderr(&o)
    );
    let o = rollout(&p("pieces"), "100000", &["--resume"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("5 episodes (3 from an earlier run"),
        "{}",
        stderr(&o)
    );

    let (whole, pieces) = (
        files(&tmp.path().join("whole")),
        files(&tmp.path().join("pieces")),
    );
    assert_eq!(
        whole.keys().collect::<Vec<_>>(),
        pieces.keys().collect::<Vec<_>>()
    );
    for (name, bytes) in &whole {
        assert!(bytes == &pieces[name], "{name} differs");
    }
    assert!(whole.keys().any(|k| k.ends_with(".parquet")));
    // A recording that writes records at the end (a live monitor, GIFs) is not split.
    let gifs = p("gifs");
    let o = rollout(
        &p("with-gifs"),
        "100000",
        &["--stop-after", "1", "--gif-dir", &gifs],
    );
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("--resume and --stop-after are for recordings without a live monitor"),
        "{}",
        stderr(&o)
    );
}
