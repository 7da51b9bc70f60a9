//! What vigil writes, read by an independent reader: pyarrow. These tests fail (they do not skip) when
//! `python3` or pyarrow is missing; install it with `python3 -m pip install pyarrow`.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use common::{action, edit_jsonl, write_sample, write_sample_with};

fn check_script() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../scripts/fixtures/check_with_pyarrow.py")
}

fn python(args: &[&str]) -> Output {
    Command::new("python3").args(args).output().unwrap_or_else(|e| {
        panic!("cannot run python3 ({e}); these tests need python3 with pyarrow (python3 -m pip install pyarrow)")
    })
}

fn check_with_pyarrow(root: &Path) -> Output {
    python(&[check_script().to_str().unwrap(), root.to_str().unwrap()])
}

fn describe(output: &Output) -> String {
    format!(
        "status {:?}\nstdout:\n{}\nstderr:\n{}",
        output.status,
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    )
}

#[test]
fn pyarrow_reads_every_file_vigil_writes() {
    let tmp = tempfile::tempdir().unwrap();
    let root = write_sample(&tmp.path().join("ds"), &[5, 7, 3]);
    let output = check_with_pyarrow(&root);
    assert!(
        output.status.success(),
        "pyarrow check failed: {}",
        describe(&output)
    );
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(stdout.contains("ok: 3 episodes, 15 frames"), "{stdout}");
    assert!(
        stdout.contains("'action.samples'") && stdout.contains("'observation.image'"),
        "{stdout}"
    );

    // Values through pyarrow: episode 1's `action` and the nested (B, h, A) batch of its last frame.
    let file = root.join("data/chunk-000/episode_000001.parquet");
    let code = "import json, sys, pyarrow.parquet as pq\n\
                t = pq.read_table(sys.argv[1])\n\
                print(json.dumps({'action': t.column('action').to_pylist(),\n\
                                  'samples_last': t.column('action.samples').to_pylist()[-1],\n\
                                  'types': {n: str(t.schema.field(n).type) for n in t.column_names}}))";
    let output = python(&["-c", code, file.to_str().unwrap()]);
    assert!(output.status.success(), "{}", describe(&output));
    let read: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    let expected: Vec<Vec<f64>> = (0..7)
        .map(|f| action(1, f).iter().map(|&v| f64::from(v)).collect())
        .collect();
    assert_eq!(read["action"], serde_json::json!(expected));
    assert_eq!(
        read["samples_last"][2][3],
        serde_json::json!([1622.0, 1623.0])
    );
    assert_eq!(read["types"]["action"], "fixed_size_list<item: float>[2]");
    assert_eq!(
        read["types"]["observation.image"],
        "struct<bytes: binary, path: string>"
    );
    assert_eq!(read["types"]["next.done"], "bool");
    assert_eq!(read["types"]["index"], "int64");
}

#[test]
fn pyarrow_check_rejects_a_dataset_whose_meta_disagrees_with_the_files() {
    // The independent checker is not vacuous: a wrong episode length makes it fail.
    let tmp = tempfile::tempdir().unwrap();
    let root = write_sample(&tmp.path().join("ds"), &[4, 4]);
    edit_jsonl(&root.join("meta/episodes.jsonl"), |lines| {
        lines[1]["length"] = 5.into();
    });
    let output = check_with_pyarrow(&root);
    assert!(!output.status.success(), "{}", describe(&output));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("episode_000001.parquet: 4 rows, episodes.jsonl says 5"),
        "{stderr}"
    );
}

#[test]
fn pyarrow_reads_every_v30_file_vigil_writes() {
    let tmp = tempfile::tempdir().unwrap();
    // A small data file cap: the episodes spread over several data files.
    let options = vigil_data::WriteOptions {
        data_files_size_in_mb: 0.004,
        ..vigil_data::WriteOptions::default()
    };
    let root = write_sample_with(&tmp.path().join("ds"), &[5, 7, 3, 4], options);
    let output = check_with_pyarrow(&root);
    assert!(
        output.status.success(),
        "pyarrow check failed: {}",
        describe(&output)
    );
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(stdout.contains("ok: 4 episodes, 19 frames in "), "{stdout}");
    assert!(!stdout.contains("in 1 data file(s)"), "{stdout}");

    // An episode table that disagrees with the files is caught by the independent reader too.
    common::rewrite_parquet(
        &root.join("meta/episodes/chunk-000/file-000.parquet"),
        |batch| {
            common::replace_column(
                &batch,
                "length",
                std::sync::Arc::new(arrow_array::Int64Array::from(vec![5, 6, 3, 4])),
            )
        },
    );
    let output = check_with_pyarrow(&root);
    assert!(!output.status.success());
    assert!(
        String::from_utf8_lossy(&output.stderr).contains("row 1 covers 5..12, expected 5..11"),
        "{}",
        describe(&output)
    );
}
