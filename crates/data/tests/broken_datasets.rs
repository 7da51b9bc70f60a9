//! Broken datasets, built from a valid one: every problem names the file, the field and the offending value,
//! both in `validate`'s report and in the error of `Dataset::open` / `read_episode`.

mod common;

use std::fs;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::builder::{FixedSizeListBuilder, Float32Builder, Float64Builder, ListBuilder};
use arrow_array::cast::AsArray as _;
use arrow_array::types::Float32Type;
use arrow_array::{ArrayRef, Int64Array};
use common::{
    assert_problem, column, drop_column, edit_json, edit_jsonl, episode_file, problems,
    replace_column, rewrite_parquet, write_sample,
};
use tempfile::TempDir;
use vigil_data::{Dataset, validate};

const LENGTHS: [usize; 3] = [10, 10, 10];

/// A fresh valid dataset of three 10-frame episodes.
fn valid() -> (TempDir, PathBuf) {
    let tmp = tempfile::tempdir().unwrap();
    let root = write_sample(&tmp.path().join("ds"), &LENGTHS);
    let report = validate(&root).unwrap();
    assert!(
        report.is_valid(),
        "the fixture itself must be valid: {report}"
    );
    (tmp, root)
}

/// `action` of a batch as flat f32 values.
fn action_values(batch: &arrow_array::RecordBatch) -> Vec<f32> {
    let list = column(batch, "action").as_fixed_size_list();
    list.values()
        .as_primitive::<Float32Type>()
        .values()
        .to_vec()
}

fn fixed_f32_lists(values: &[f32], size: i32) -> ArrayRef {
    let mut builder = FixedSizeListBuilder::new(Float32Builder::new(), size);
    for row in values.chunks(size as usize) {
        builder.values().append_slice(row);
        builder.append(true);
    }
    Arc::new(builder.finish())
}

fn read_err(root: &Path, episode: usize) -> String {
    Dataset::open(root)
        .unwrap()
        .read_episode(episode)
        .unwrap_err()
        .to_string()
}

#[test]
fn missing_meta_files_are_named() {
    for file in [
        "info.json",
        "episodes.jsonl",
        "tasks.jsonl",
        "episodes_stats.jsonl",
    ] {
        let (_tmp, root) = valid();
        fs::remove_file(root.join("meta").join(file)).unwrap();
        let found = assert_problem(
            &problems(&root),
            &[&format!("meta/{file}"), "required file is missing"],
        );
        assert!(found.contains(&root.display().to_string()), "{found}");
        if file == "episodes_stats.jsonl" {
            // Optional for reading (LeRobot v2.0 had none), required for a valid v2.1 dataset.
            assert!(Dataset::open(&root).unwrap().stats().is_empty());
        } else {
            let err = Dataset::open(&root).unwrap_err().to_string();
            assert!(
                err.contains(&format!("meta/{file}")) && err.contains("missing"),
                "{err}"
            );
        }
    }
}

#[test]
fn invalid_json_names_the_file_and_line() {
    let (_tmp, root) = valid();
    let path = root.join("meta/episodes.jsonl");
    let mut text = fs::read_to_string(&path).unwrap();
    text = text.replacen("\"length\":10", "\"length\":ten", 2);
    fs::write(&path, text).unwrap();
    assert_problem(
        &problems(&root),
        &["meta/episodes.jsonl", "line 1", "invalid JSON"],
    );
    let err = Dataset::open(&root).unwrap_err().to_string();
    assert!(
        err.contains("meta/episodes.jsonl: line 1: invalid JSON"),
        "{err}"
    );
}

#[test]
fn truncated_parquet_file_is_reported_with_its_size() {
    let (_tmp, root) = valid();
    let path = episode_file(&root, 1);
    let bytes = fs::read(&path).unwrap();
    let half = bytes.len() / 2;
    fs::write(&path, &bytes[..half]).unwrap();
    let size = format!("({half} bytes)");
    assert_problem(
        &problems(&root),
        &[
            "episode_000001.parquet",
            "not a readable parquet file",
            &size,
        ],
    );
    let err = read_err(&root, 1);
    assert!(
        err.contains("episode_000001.parquet") && err.contains(&size),
        "{err}"
    );
    // The other episodes still read.
    assert_eq!(
        Dataset::open(&root).unwrap().read_episode(2).unwrap().len(),
        10
    );
}

#[test]
fn non_parquet_file_is_reported() {
    let (_tmp, root) = valid();
    fs::write(episode_file(&root, 0), "frame,action\n0,0.5\n").unwrap();
    assert_problem(
        &problems(&root),
        &[
            "episode_000000.parquet",
            "not a readable parquet file",
            "(19 bytes)",
        ],
    );
    fs::write(episode_file(&root, 2), "").unwrap();
    assert_problem(
        &problems(&root),
        &[
            "episode_000002.parquet",
            "not a readable parquet file",
            "(0 bytes)",
        ],
    );
    fs::remove_file(episode_file(&root, 1)).unwrap();
    assert_problem(
        &problems(&root),
        &["episode_000001.parquet", "required file is missing"],
    );
}

#[test]
fn wrong_column_type_is_reported() {
    let (_tmp, root) = valid();
    let path = episode_file(&root, 2);
    rewrite_parquet(&path, |batch| {
        let values = action_values(&batch);
        let mut builder = FixedSizeListBuilder::new(Float64Builder::new(), 2);
        for row in values.chunks(2) {
            builder
                .values()
                .append_slice(&[f64::from(row[0]), f64::from(row[1])]);
            builder.append(true);
        }
        replace_column(&batch, "action", Arc::new(builder.finish()))
    });
    let found = assert_problem(
        &problems(&root),
        &[
            "episode_000002.parquet",
            "`action`",
            "Float64",
            "dtype float32 shape [2]",
        ],
    );
    assert!(found.contains("meta/info.json"), "{found}");
    let err = read_err(&root, 2);
    assert!(err.contains("`action`") && err.contains("Float64"), "{err}");

    // A scalar where a vector is declared, and an int where a bool is declared.
    rewrite_parquet(&path, |batch| {
        let batch = replace_column(
            &batch,
            "action",
            Arc::new(arrow_array::Float32Array::from(vec![0.5; 10])),
        );
        replace_column(&batch, "next.done", Arc::new(Int64Array::from(vec![0; 10])))
    });
    let problems = problems(&root);
    assert_problem(
        &problems,
        &[
            "episode_000002.parquet",
            "`action`",
            "has arrow type Float32",
            "shape [2]",
        ],
    );
    assert_problem(
        &problems,
        &[
            "episode_000002.parquet",
            "`next.done`",
            "Int64",
            "dtype bool",
        ],
    );
}

#[test]
fn wrong_row_count_is_reported() {
    let (_tmp, root) = valid();
    rewrite_parquet(&episode_file(&root, 1), |batch| batch.slice(0, 7));
    let found = assert_problem(
        &problems(&root),
        &["episode_000001.parquet", "7 rows", "episode 1 length 10"],
    );
    assert!(found.contains("meta/episodes.jsonl"), "{found}");
    let err = read_err(&root, 1);
    assert!(err.contains("has 7 rows"), "{err}");
}

#[test]
fn missing_column_is_reported() {
    let (_tmp, root) = valid();
    rewrite_parquet(&episode_file(&root, 0), |batch| {
        drop_column(&batch, "next.done")
    });
    assert_problem(
        &problems(&root),
        &["episode_000000.parquet", "column `next.done`", "missing"],
    );
    assert!(read_err(&root, 0).contains("`next.done`"));
}

#[test]
fn episode_index_gap_in_episodes_jsonl_is_reported() {
    let (_tmp, root) = valid();
    edit_jsonl(&root.join("meta/episodes.jsonl"), |lines| {
        lines.remove(1);
    });
    let problems = problems(&root);
    assert_problem(
        &problems,
        &[
            "meta/episodes.jsonl",
            "line 2 key `episode_index`",
            "is 2",
            "expected 1",
        ],
    );
    assert_problem(
        &problems,
        &[
            "meta/info.json",
            "key `total_episodes`",
            "is 3",
            "expected 2",
        ],
    );
    assert_problem(
        &problems,
        &["meta/episodes_stats.jsonl", "number of lines", "is 3"],
    );
    let err = Dataset::open(&root).unwrap_err().to_string();
    assert!(
        err.contains("meta/episodes.jsonl")
            && err.contains("line 2 key `episode_index` is 2, expected 1"),
        "{err}"
    );
}

#[test]
fn episode_and_frame_index_columns_must_match_the_file() {
    let (_tmp, root) = valid();
    rewrite_parquet(&episode_file(&root, 1), |batch| {
        replace_column(
            &batch,
            "episode_index",
            Arc::new(Int64Array::from(vec![2; 10])),
        )
    });
    rewrite_parquet(&episode_file(&root, 2), |batch| {
        let frames: Vec<i64> = vec![0, 1, 2, 3, 5, 6, 7, 8, 9, 10];
        let batch = replace_column(&batch, "frame_index", Arc::new(Int64Array::from(frames)));
        replace_column(
            &batch,
            "index",
            Arc::new(Int64Array::from((0..10).collect::<Vec<i64>>())),
        )
    });
    let problems = problems(&root);
    assert_problem(
        &problems,
        &[
            "episode_000001.parquet",
            "column `episode_index` row 0",
            "is 2",
            "expected 1",
        ],
    );
    assert_problem(
        &problems,
        &[
            "episode_000002.parquet",
            "column `frame_index` row 4",
            "is 5",
            "expected 4",
        ],
    );
    assert_problem(
        &problems,
        &[
            "episode_000002.parquet",
            "column `index` row 0",
            "is 0",
            "expected 20",
        ],
    );
}

#[test]
fn nan_and_inf_in_float_features_are_reported() {
    let (_tmp, root) = valid();
    rewrite_parquet(&episode_file(&root, 0), |batch| {
        let mut values = action_values(&batch);
        values[2 * 3 + 1] = f32::NAN;
        values[2 * 8] = f32::NAN;
        replace_column(&batch, "action", fixed_f32_lists(&values, 2))
    });
    rewrite_parquet(&episode_file(&root, 1), |batch| {
        replace_column(
            &batch,
            "next.reward",
            Arc::new(arrow_array::Float32Array::from({
                let mut v = vec![0.0_f32; 10];
                v[6] = f32::NEG_INFINITY;
                v
            })),
        )
    });
    let problems = problems(&root);
    assert_problem(
        &problems,
        &[
            "episode_000000.parquet",
            "column `action` row 3 element 1 is NaN",
            "2 non-finite value(s)",
        ],
    );
    assert_problem(
        &problems,
        &[
            "episode_000001.parquet",
            "column `next.reward` row 6 is -inf",
        ],
    );
    // Reading is about structure: the values come back as they are.
    let read = Dataset::open(&root).unwrap().read_episode(0).unwrap();
    assert!(read.f32_column("action").unwrap()[7].is_nan());
}

#[test]
fn list_lengths_that_differ_from_info_json_are_reported() {
    // info.json says 3, the file has lists of 2.
    let (_tmp, root) = valid();
    edit_json(&root.join("meta/info.json"), |info| {
        info["features"]["action"]["shape"] = serde_json::json!([3]);
    });
    let found = assert_problem(
        &problems(&root),
        &[
            "episode_000000.parquet",
            "column `action`",
            "lists of length 2",
            "features.action.shape is [3]",
        ],
    );
    assert!(found.contains("meta/info.json"), "{found}");
    assert!(read_err(&root, 1).contains("features.action.shape is [3]"));

    // The file has lists of 3 where info.json says 2.
    let (_tmp, root) = valid();
    rewrite_parquet(&episode_file(&root, 1), |batch| {
        replace_column(&batch, "action", fixed_f32_lists(&[0.5; 30], 3))
    });
    assert_problem(
        &problems(&root),
        &[
            "episode_000001.parquet",
            "column `action` row 0",
            "lists of length 3",
            "features.action.shape is [2]",
        ],
    );

    // Variable-length lists (as older `datasets` write) are fine when every row fits, reported by row if not.
    let (_tmp, root) = valid();
    rewrite_parquet(&episode_file(&root, 2), |batch| {
        let mut builder = ListBuilder::new(Float32Builder::new());
        for row in 0..10 {
            let len = if row == 7 { 3 } else { 2 };
            builder.values().append_slice(&vec![0.25; len]);
            builder.append(true);
        }
        replace_column(&batch, "action", Arc::new(builder.finish()))
    });
    assert_problem(
        &problems(&root),
        &[
            "episode_000002.parquet",
            "column `action` row 7",
            "lists of length 3",
            "shape is [2]",
        ],
    );

    // A nested (B, h, A) feature with a wrong inner size.
    let (_tmp, root) = valid();
    edit_json(&root.join("meta/info.json"), |info| {
        info["features"]["action.samples"]["shape"] = serde_json::json!([3, 5, 2]);
    });
    assert_problem(
        &problems(&root),
        &[
            "column `action.samples`",
            "lists of length 4",
            "features.action.samples.shape is [3, 5, 2]",
        ],
    );
}

#[test]
fn totals_and_versions_that_do_not_match_are_reported() {
    let (_tmp, root) = valid();
    edit_json(&root.join("meta/info.json"), |info| {
        info["total_frames"] = 31.into();
        info["total_tasks"] = 5.into();
        info["total_chunks"] = 2.into();
        info["codebase_version"] = "v2.0".into();
    });
    let problems = problems(&root);
    assert_problem(
        &problems,
        &["meta/info.json", "key `total_frames` is 31", "expected 30"],
    );
    assert_problem(
        &problems,
        &["meta/info.json", "key `total_tasks` is 5", "expected 2"],
    );
    assert_problem(
        &problems,
        &["meta/info.json", "key `total_chunks` is 2", "expected 1"],
    );
    assert_problem(
        &problems,
        &["meta/info.json", "key `codebase_version`", "\"v2.0\""],
    );
}

#[test]
fn task_and_timestamp_problems_are_reported() {
    let (_tmp, root) = valid();
    rewrite_parquet(&episode_file(&root, 0), |batch| {
        let batch = replace_column(
            &batch,
            "task_index",
            Arc::new(Int64Array::from(vec![1; 10])),
        );
        let ts: Vec<f32> = (0..10)
            .map(|j| {
                if j < 5 {
                    j as f32 / 10.0
                } else {
                    j as f32 / 5.0
                }
            })
            .collect();
        replace_column(
            &batch,
            "timestamp",
            Arc::new(arrow_array::Float32Array::from(ts)),
        )
    });
    edit_jsonl(&root.join("meta/tasks.jsonl"), |lines| {
        lines[1]["task_index"] = 7.into();
    });
    let problems = problems(&root);
    assert_problem(
        &problems,
        &[
            "episode_000000.parquet",
            "column `task_index` row 0",
            "is 1",
        ],
    );
    assert_problem(
        &problems,
        &[
            "episode_000000.parquet",
            "column `timestamp` row 5",
            "1/fps = 0.1",
        ],
    );
    assert_problem(
        &problems,
        &[
            "meta/tasks.jsonl",
            "line 2 key `task_index`",
            "is 7",
            "expected 1",
        ],
    );
}

#[test]
fn corrupted_bytes_never_panic() {
    let (_tmp, root) = valid();
    let path = episode_file(&root, 1);
    let original = fs::read(&path).unwrap();
    let mut reported = 0;
    // Deterministic corruptions: flip one byte at 64 positions spread over the file, plus the footer length.
    let positions: Vec<usize> = (0..64)
        .map(|k| k * original.len() / 64)
        .chain([original.len() - 8])
        .collect();
    for position in positions {
        let mut bytes = original.clone();
        bytes[position] ^= 0x5a;
        fs::write(&path, &bytes).unwrap();
        let report = validate(&root).unwrap();
        // Reading may succeed (a flipped value) or fail, but must not panic.
        let _ = Dataset::open(&root).unwrap().read_episode(1);
        if !report.is_valid() {
            reported += 1;
            for problem in report.problems() {
                assert!(
                    problem.to_string().contains("episode_000001.parquet"),
                    "{problem}"
                );
            }
        }
    }
    assert!(reported > 0, "some corruption must be detected");
}
