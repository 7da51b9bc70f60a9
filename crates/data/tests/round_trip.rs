//! Writing a dataset and reading it back: values, metadata, statistics, layout, determinism, input checks.

mod common;

use std::fs;

use common::{
    SAMPLES_SHAPE, action, sample_episode, sample_png, sample_spec, samples, state, write_sample,
};
use vigil_data::{
    ColumnData, DType, Dataset, DatasetSpec, DatasetWriter, EpisodeBuffer, FeatureSpec,
    WriteOptions, validate,
};

#[test]
fn round_trip_preserves_values_metadata_and_stats() {
    let tmp = tempfile::tempdir().unwrap();
    let lengths = [6, 9];
    let root = write_sample(&tmp.path().join("ds"), &lengths);
    let report = validate(&root).unwrap();
    assert!(report.is_valid(), "{report}");
    assert_eq!(
        (report.episodes_checked(), report.frames_checked()),
        (2, 15)
    );

    let dataset = Dataset::open(&root).unwrap();
    assert_eq!(dataset.num_episodes(), 2);
    let tasks: Vec<&str> = dataset.tasks().iter().map(|t| t.task.as_str()).collect();
    assert_eq!(tasks, ["push the T onto the target", "hold the T still"]);

    let mut first_frame = 0_i64;
    for (episode, &frames) in lengths.iter().enumerate() {
        let written = sample_episode(episode, frames);
        let meta = &dataset.episodes()[episode];
        assert_eq!(meta.episode_index, episode);
        assert_eq!(meta.length, frames);
        assert_eq!(meta.tasks, vec![written.task.clone()]);
        assert_eq!(meta.success, Some(episode % 2 == 0));
        assert_eq!(
            meta.extra, written.extra,
            "vigil's per-episode fields come back as written"
        );

        let read = dataset.read_episode(episode).unwrap();
        assert_eq!(read.len(), frames);
        assert!(read.skipped_columns().is_empty());
        for (name, data) in written.columns() {
            assert_eq!(read.column(name).unwrap().data(), data, "column {name}");
        }
        assert_eq!(read.shape("action.samples"), Some(&SAMPLES_SHAPE[..]));
        assert_eq!(read.shape("next.reward"), Some(&[1][..]));
        assert_eq!(read.shape("observation.image"), Some(&[4, 4, 3][..]));
        let frame = frames - 1;
        let flat = read.f32_column("action.samples").unwrap();
        assert_eq!(
            &flat[frame * 24..(frame + 1) * 24],
            samples(episode, frame).as_slice()
        );
        assert_eq!(
            &read.f32_column("observation.state").unwrap()[2 * frame..2 * frame + 2],
            &state(episode, frame)
        );
        assert_eq!(
            read.image_column("observation.image").unwrap()[frame],
            sample_png(episode, frame)
        );
        assert_eq!(
            read.bool_column("next.done")
                .unwrap()
                .iter()
                .filter(|d| **d)
                .count(),
            1
        );
        assert_eq!(
            read.string_column("annotation").unwrap()[0],
            format!("ep{episode} frame0")
        );

        // Default columns.
        let timestamps = read.f32_column("timestamp").unwrap();
        let expected_ts: Vec<f32> = (0..frames).map(|j| (j as f64 / 10.0) as f32).collect();
        assert_eq!(timestamps, expected_ts.as_slice());
        assert_eq!(
            read.i64_column("frame_index").unwrap(),
            (0..frames as i64).collect::<Vec<_>>().as_slice()
        );
        assert_eq!(
            read.i64_column("episode_index").unwrap(),
            vec![episode as i64; frames].as_slice()
        );
        let index: Vec<i64> = (first_frame..first_frame + frames as i64).collect();
        assert_eq!(read.i64_column("index").unwrap(), index.as_slice());
        assert_eq!(
            read.i64_column("task_index").unwrap(),
            vec![episode as i64 % 2; frames].as_slice()
        );
        first_frame += frames as i64;

        // Wrong accessors are errors naming the file and the column.
        let err = read.f64_column("action").unwrap_err().to_string();
        assert!(
            err.contains(&format!("episode_{episode:06}.parquet")) && err.contains("`action`"),
            "{err}"
        );
        assert!(err.contains("float32"), "{err}");
        assert!(
            read.f32_column("no.such.column")
                .unwrap_err()
                .to_string()
                .contains("no such column")
        );

        // Statistics: per element over the episode's frames (population std).
        let stats = &dataset.stats()[episode];
        assert_eq!(stats.episode_index, episode);
        let action_stats = &stats.stats["action"];
        let xs: Vec<f64> = (0..frames)
            .map(|f| f64::from(action(episode, f)[0]))
            .collect();
        let mean = xs.iter().sum::<f64>() / frames as f64;
        let std = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / frames as f64).sqrt();
        assert_eq!(action_stats.min, vec![0.0, -(episode as f64)]);
        assert_eq!(
            action_stats.max,
            vec![(frames - 1) as f64 * 0.25, -(episode as f64)]
        );
        assert!((action_stats.mean[0] - mean).abs() < 1e-12);
        assert!((action_stats.std[0] - std).abs() < 1e-12);
        assert_eq!(action_stats.std[1], 0.0);
        assert_eq!(action_stats.count, frames as u64);
        assert_eq!(
            stats.stats["action.samples"].min.len(),
            24,
            "per element of (B, h, A)"
        );
        assert_eq!(stats.stats["next.done"].max, vec![1.0]);
        assert_eq!(stats.stats["next.done"].mean, vec![1.0 / frames as f64]);
        assert_eq!(
            stats.stats["index"].min,
            vec![(first_frame - frames as i64) as f64]
        );
        assert!(
            !stats.stats.contains_key("observation.image"),
            "vigil does not decode PNG for stats"
        );
        assert!(!stats.stats.contains_key("annotation"));
    }
}

#[test]
fn meta_files_follow_the_lerobot_v21_layout() {
    let tmp = tempfile::tempdir().unwrap();
    let root = write_sample(&tmp.path().join("ds"), &[3, 4]);
    let info: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(root.join("meta/info.json")).unwrap()).unwrap();
    assert_eq!(info["codebase_version"], "v2.1");
    assert_eq!(info["robot_type"], "pusht");
    assert_eq!(info["total_episodes"], 2);
    assert_eq!(info["total_frames"], 7);
    assert_eq!(info["total_tasks"], 2);
    assert_eq!(info["total_videos"], 0);
    assert_eq!(info["total_chunks"], 1);
    assert_eq!(info["chunks_size"], 1000);
    assert_eq!(info["fps"], 10);
    assert_eq!(info["splits"], serde_json::json!({"train": "0:2"}));
    assert_eq!(
        info["data_path"],
        "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
    );
    assert!(info["video_path"].is_null());
    assert_eq!(
        info["features"]["timestamp"],
        serde_json::json!({"dtype": "float32", "shape": [1], "names": null})
    );
    for name in ["frame_index", "episode_index", "index", "task_index"] {
        assert_eq!(
            info["features"][name],
            serde_json::json!({"dtype": "int64", "shape": [1], "names": null})
        );
    }
    assert_eq!(
        info["features"]["action.samples"]["shape"],
        serde_json::json!([3, 4, 2])
    );
    assert_eq!(
        info["features"]["observation.state"]["names"],
        serde_json::json!({"motors": ["x", "y"]})
    );

    let episodes: Vec<serde_json::Value> = fs::read_to_string(root.join("meta/episodes.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(episodes[1]["episode_index"], 1);
    assert_eq!(
        episodes[1]["tasks"],
        serde_json::json!(["hold the T still"])
    );
    assert_eq!(episodes[1]["length"], 4);
    assert_eq!(episodes[1]["success"], false);
    assert_eq!(episodes[1]["variation"], "friction-1");
    assert_eq!(episodes[1]["seed"], 1001);
    let tasks = fs::read_to_string(root.join("meta/tasks.jsonl")).unwrap();
    assert_eq!(
        tasks,
        "{\"task_index\":0,\"task\":\"push the T onto the target\"}\n{\"task_index\":1,\"task\":\"hold the T still\"}\n"
    );
    let stats_line: serde_json::Value = serde_json::from_str(
        fs::read_to_string(root.join("meta/episodes_stats.jsonl"))
            .unwrap()
            .lines()
            .next()
            .unwrap(),
    )
    .unwrap();
    assert_eq!(stats_line["episode_index"], 0);
    assert_eq!(
        stats_line["stats"]["next.reward"]["count"],
        serde_json::json!([3])
    );
    assert_eq!(
        stats_line["stats"]["action.samples"]["min"][2][3],
        serde_json::json!([22.0, 23.0])
    );

    // Nothing but the layout is left in the final directory.
    let mut top: Vec<String> = fs::read_dir(&root)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    top.sort();
    assert_eq!(top, ["data", "meta"]);
    assert!(!tmp.path().join("ds.partial").exists());
}

#[test]
fn episodes_are_grouped_in_chunks_of_chunks_size() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("ds");
    let mut spec = sample_spec();
    spec.chunks_size = 2;
    let mut writer = DatasetWriter::create_with(&root, spec, common::v21()).unwrap();
    for episode in 0..5 {
        writer.add_episode(&sample_episode(episode, 2)).unwrap();
    }
    writer.finish().unwrap();
    for (episode, chunk) in [(0, 0), (1, 0), (2, 1), (3, 1), (4, 2)] {
        assert!(
            root.join(format!(
                "data/chunk-{chunk:03}/episode_{episode:06}.parquet"
            ))
            .is_file()
        );
    }
    let dataset = Dataset::open(&root).unwrap();
    assert_eq!(dataset.info().total_chunks, Some(3));
    assert_eq!(dataset.info().chunks_size, 2);
    assert!(
        dataset
            .episode_path(4)
            .unwrap()
            .ends_with("data/chunk-002/episode_000004.parquet")
    );
    assert_eq!(
        dataset
            .read_episode(4)
            .unwrap()
            .i64_column("index")
            .unwrap(),
        &[8, 9]
    );
    let report = validate(&root).unwrap();
    assert!(report.is_valid(), "{report}");
    assert!(
        dataset
            .read_episode(5)
            .unwrap_err()
            .to_string()
            .contains("episode 5 does not exist")
    );
}

#[test]
fn writing_the_same_episodes_twice_gives_identical_bytes() {
    let tmp = tempfile::tempdir().unwrap();
    let a = write_sample(&tmp.path().join("a"), &[5, 7, 3]);
    let b = write_sample(&tmp.path().join("b"), &[5, 7, 3]);
    let mut files = Vec::new();
    for rel in [
        "meta/info.json",
        "meta/episodes.jsonl",
        "meta/tasks.jsonl",
        "meta/episodes_stats.jsonl",
    ] {
        files.push(rel.to_owned());
    }
    for episode in 0..3 {
        files.push(format!("data/chunk-000/episode_{episode:06}.parquet"));
    }
    for rel in files {
        assert_eq!(
            fs::read(a.join(&rel)).unwrap(),
            fs::read(b.join(&rel)).unwrap(),
            "{rel} differs between runs"
        );
    }
}

#[test]
fn explicit_timestamps_are_kept() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("ds");
    let spec =
        DatasetSpec::new(4, "r").with_feature("action", FeatureSpec::new(DType::Float32, [1]));
    let mut writer = DatasetWriter::create(&root, spec).unwrap();
    let mut episode = EpisodeBuffer::new("t");
    episode.set("action", vec![1.0_f32, 2.0, 3.0]);
    episode.set("timestamp", vec![10.0_f32, 10.25, 10.5]);
    writer.add_episode(&episode).unwrap();
    writer.finish().unwrap();
    let read = Dataset::open(&root).unwrap().read_episode(0).unwrap();
    assert_eq!(read.f32_column("timestamp").unwrap(), &[10.0, 10.25, 10.5]);
    assert_eq!(read.f32_column("action").unwrap(), &[1.0, 2.0, 3.0]);
    assert!(validate(&root).unwrap().is_valid());
}

#[test]
fn writer_rejects_episodes_that_do_not_fit_the_spec_and_stays_usable() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("ds");
    let mut writer = DatasetWriter::create(&root, sample_spec()).unwrap();
    let check = |writer: &mut DatasetWriter, episode: EpisodeBuffer, needles: &[&str]| {
        let err = writer.add_episode(&episode).unwrap_err().to_string();
        for needle in needles {
            assert!(err.contains(needle), "`{needle}` not in: {err}");
        }
    };

    let mut e = sample_episode(0, 4);
    e.set("action", vec![0.0_f32; 7]);
    check(&mut writer, e, &["`action`", "7 values", "[2]"]);

    let mut e = sample_episode(0, 4);
    e.set("action", vec![0.0_f32; 10]);
    check(
        &mut writer,
        e,
        &["`action.samples`", "4 frames", "`action` has 5"],
    );

    let mut e = sample_episode(0, 4);
    e.set("action", vec![0.0_f64; 8]);
    check(&mut writer, e, &["`action`", "float64", "float32"]);

    let mut e = sample_episode(0, 4);
    let mut values: Vec<f32> = (0..8).map(|v| v as f32).collect();
    values[3] = f32::NAN;
    e.set("action", values);
    check(&mut writer, e, &["`action`", "row 1 element 1 is NaN"]);

    let mut e = sample_episode(0, 4);
    let mut values = samples(0, 0);
    values.extend((1..4).flat_map(|f| samples(0, f)));
    values[24 + 5] = f32::INFINITY;
    e.set("action.samples", values);
    check(
        &mut writer,
        e,
        &["`action.samples`", "row 1 element [0, 2, 1] is inf"],
    );

    let mut e = sample_episode(0, 4);
    e.set(
        "observation.image",
        ColumnData::Image(vec![b"GIF89a".to_vec(); 4]),
    );
    check(&mut writer, e, &["`observation.image`", "row 0 is not PNG"]);

    let mut e = sample_episode(0, 4);
    e.set("unknown", vec![1.0_f32; 4]);
    check(&mut writer, e, &["`unknown`", "not a feature"]);

    let mut e = sample_episode(0, 4);
    e.set("frame_index", vec![0_i64; 4]);
    check(&mut writer, e, &["`frame_index`", "filled by the writer"]);

    let mut e = sample_episode(0, 4);
    e.extra.insert("length".into(), 3.into());
    check(&mut writer, e, &["`length`", "reserved"]);

    let mut e = EpisodeBuffer::new("t");
    e.set("action", vec![0.0_f32; 2]);
    check(&mut writer, e, &["declared feature has no column"]);

    let mut e = sample_episode(0, 4);
    for (name, _) in sample_spec().features {
        e.set(name.clone(), empty_like(&e, &name));
    }
    check(&mut writer, e, &["0 frames"]);

    assert_eq!(writer.num_episodes(), 0);
    writer.add_episode(&sample_episode(0, 4)).unwrap();
    writer.finish().unwrap();
    let report = validate(&root).unwrap();
    assert!(report.is_valid(), "{report}");
}

fn empty_like(episode: &EpisodeBuffer, name: &str) -> ColumnData {
    match episode.column(name).unwrap() {
        ColumnData::F32(_) => ColumnData::F32(Vec::new()),
        ColumnData::F64(_) => ColumnData::F64(Vec::new()),
        ColumnData::I64(_) => ColumnData::I64(Vec::new()),
        ColumnData::Bool(_) => ColumnData::Bool(Vec::new()),
        ColumnData::String(_) => ColumnData::String(Vec::new()),
        ColumnData::Image(_) => ColumnData::Image(Vec::new()),
    }
}

#[test]
fn a_dataset_without_episodes_is_valid() {
    for (options, chunks) in [(common::v21(), Some(0)), (WriteOptions::default(), None)] {
        let tmp = tempfile::tempdir().unwrap();
        let root = DatasetWriter::create_with(tmp.path().join("empty"), sample_spec(), options)
            .unwrap()
            .finish()
            .unwrap();
        let report = validate(&root).unwrap();
        assert!(report.is_valid(), "{report}");
        let dataset = Dataset::open(&root).unwrap();
        assert_eq!(
            (dataset.num_episodes(), dataset.info().total_chunks),
            (0, chunks)
        );
        assert_eq!(dataset.info().splits["train"], "0:0");
        assert!(dataset.tasks().is_empty() && dataset.stats().is_empty());
    }
}
