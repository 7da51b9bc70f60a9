//! Reading a `LeRobot` v2.1 dataset written by Python (pyarrow), committed under `tests/fixtures/lerobot_v21_tiny/`
//! by `scripts/fixtures/make_lerobot_fixture.py`.

mod common;

use std::path::PathBuf;
use std::sync::Arc;

use common::{add_column, copy_dir, edit_json, edit_jsonl, png_rgb, rewrite_parquet};
use vigil_data::{DType, Dataset, validate};

const LENGTHS: [usize; 3] = [10, 8, 12];
const SUCCESS: [bool; 3] = [true, false, true];

fn fixture() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/lerobot_v21_tiny")
}

/// The fixture's image of a frame (same pixels and encoding as the Python script).
fn fixture_png(episode: usize, frame: usize) -> Vec<u8> {
    png_rgb(4, 4, |x, y| {
        [
            ((40 * episode + 10 * frame) % 256) as u8,
            ((60 * x as usize + 10 * y as usize) % 256) as u8,
            ((255 - 20 * frame as i64).rem_euclid(256)) as u8,
        ]
    })
}

#[test]
fn python_written_lerobot_dataset_reads_with_the_expected_values() {
    let dataset = Dataset::open(fixture()).unwrap();
    let info = dataset.info();
    assert_eq!(info.codebase_version, "v2.1");
    assert_eq!(info.robot_type.as_deref(), Some("vigil-fixture"));
    assert_eq!(
        (info.total_episodes, info.total_frames, info.fps),
        (3, 30, 10)
    );
    assert_eq!(info.features["observation.image"].dtype, DType::Image);
    assert_eq!(
        info.features["observation.state"].names,
        Some(serde_json::json!({"motors": ["motor_0", "motor_1"]}))
    );
    assert_eq!(dataset.tasks()[1].task, "Leave the block where it is.");
    assert_eq!(
        dataset.episodes()[1].tasks,
        vec!["Leave the block where it is.".to_owned()]
    );
    assert_eq!(
        dataset.episodes()[2].success,
        None,
        "LeRobot writes no success field"
    );

    let mut first = 0_i64;
    for (ep, &len) in LENGTHS.iter().enumerate() {
        let read = dataset.read_episode(ep).unwrap();
        assert_eq!(read.len(), len);
        let state: Vec<f32> = (0..len)
            .flat_map(|f| [10.0 * ep as f32 + f as f32, 0.5 * f as f32])
            .collect();
        assert_eq!(
            read.f32_column("observation.state").unwrap(),
            state.as_slice(),
            "fixed_size_list column"
        );
        let action: Vec<f32> = (0..len)
            .flat_map(|f| [0.25 * f as f32, -(ep as f32)])
            .collect();
        assert_eq!(
            read.f32_column("action").unwrap(),
            action.as_slice(),
            "variable-length list column"
        );
        assert_eq!(read.shape("action"), Some(&[2][..]));
        let last = len - 1;
        let reward: Vec<f32> = (0..len)
            .map(|f| if SUCCESS[ep] && f == last { 1.0 } else { 0.0 })
            .collect();
        assert_eq!(read.f32_column("next.reward").unwrap(), reward.as_slice());
        let done: Vec<bool> = (0..len).map(|f| f == last).collect();
        assert_eq!(read.bool_column("next.done").unwrap(), done.as_slice());
        let success: Vec<bool> = (0..len).map(|f| SUCCESS[ep] && f == last).collect();
        assert_eq!(
            read.bool_column("next.success").unwrap(),
            success.as_slice()
        );
        let ts: Vec<f32> = (0..len).map(|f| (f as f64 / 10.0) as f32).collect();
        assert_eq!(read.f32_column("timestamp").unwrap(), ts.as_slice());
        assert_eq!(
            read.i64_column("index").unwrap(),
            (first..first + len as i64).collect::<Vec<_>>().as_slice()
        );
        assert_eq!(
            read.i64_column("task_index").unwrap(),
            vec![[0, 1, 0][ep]; len].as_slice()
        );
        let images = read.image_column("observation.image").unwrap();
        for (frame, png) in images.iter().enumerate() {
            assert_eq!(
                *png,
                fixture_png(ep, frame),
                "episode {ep} frame {frame}: PNG bytes"
            );
        }
        first += len as i64;
    }

    // LeRobot's stats: bools as numpy writes them, images per channel with shape (3, 1, 1).
    let stats = &dataset.stats()[1].stats;
    assert_eq!(stats["next.done"].min, vec![0.0]);
    assert_eq!(stats["next.done"].max, vec![1.0]);
    assert_eq!(stats["next.done"].count, 8);
    assert_eq!(stats["observation.state"].max, vec![17.0, 3.5]);
    assert_eq!(stats["observation.image"].min.len(), 3);
    assert_eq!(stats["observation.image"].max[2], 1.0);
}

#[test]
fn python_written_lerobot_dataset_validates() {
    let report = validate(fixture()).unwrap();
    assert!(report.is_valid(), "{report}");
    assert_eq!(
        (report.episodes_checked(), report.frames_checked()),
        (3, 30)
    );
}

#[test]
fn unknown_and_video_features_and_extra_keys_are_tolerated() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("ds");
    copy_dir(&fixture(), &root);
    edit_json(&root.join("meta/info.json"), |info| {
        // A camera stored as mp4 (not in the parquet files), as LeRobot writes video features.
        info["features"]["observation.images.top"] = serde_json::json!({
            "dtype": "video",
            "shape": [96, 96, 3],
            "names": ["height", "width", "channels"],
            "info": {"video.fps": 10.0, "video.codec": "av1", "has_audio": false}
        });
        info["total_videos"] = 3.into();
        info["video_path"] =
            "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4".into();
        // `next.success` stays in the files but is no longer declared: it is kept as an unknown column.
        info["features"]
            .as_object_mut()
            .unwrap()
            .remove("next.success");
        info["some_future_key"] = serde_json::json!({"x": 1});
    });
    edit_jsonl(&root.join("meta/episodes.jsonl"), |lines| {
        lines[0]["annotator"] = "alice".into();
    });
    // An undeclared column of a type vigil does not decode is skipped, not an error.
    rewrite_parquet(
        &root.join("data/chunk-000/episode_000000.parquet"),
        |batch| {
            let dates = Arc::new(arrow_array::Date32Array::from(vec![19_000; 10]));
            add_column(&batch, "recorded.on", dates)
        },
    );

    let dataset = Dataset::open(&root).unwrap();
    assert_eq!(
        dataset.info().features["observation.images.top"].dtype,
        DType::Video
    );
    assert_eq!(
        dataset.info().features["observation.images.top"].extra["info"]["video.codec"],
        "av1"
    );
    assert_eq!(dataset.info().extra["some_future_key"]["x"], 1);
    assert_eq!(dataset.episodes()[0].extra["annotator"], "alice");
    let read = dataset.read_episode(0).unwrap();
    assert!(read.column("observation.images.top").is_none());
    assert_eq!(read.bool_column("next.success").unwrap().len(), 10);
    assert_eq!(read.shape("next.success"), Some(&[1][..]));
    assert_eq!(
        read.skipped_columns()
            .get("recorded.on")
            .map(String::as_str),
        Some("Date32")
    );
    assert!(read.column("recorded.on").is_none());
    let report = validate(&root).unwrap();
    assert!(report.is_valid(), "{report}");
}
