//! The LeRobot v3.0 layout: written by default, read back, converted to and from v2.1, validated, and read
//! when LeRobot 0.4.4 itself wrote it (`tests/fixtures/lerobot_v30_tiny/`, from
//! `scripts/interop/make_lerobot_v30_fixture.py`).

mod common;

use std::fs;
use std::path::{Path, PathBuf};

use common::{
    SAMPLES_SHAPE, action, assert_problem, copy_dir, edit_json, problems, sample_episode,
    sample_png, sample_spec, samples, state, write_sample, write_sample_with,
};
use tempfile::TempDir;
use vigil_data::{
    ConvertOptions, DType, Dataset, DatasetWriter, Version, WriteOptions, convert, validate,
};

const LENGTHS: [usize; 4] = [5, 3, 7, 4];

fn v30() -> WriteOptions {
    WriteOptions::default()
}

/// Every file under `root`, relative, sorted.
fn files(root: &Path) -> Vec<String> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_owned()];
    while let Some(dir) = stack.pop() {
        for entry in fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                stack.push(path);
            } else {
                out.push(path.strip_prefix(root).unwrap().display().to_string());
            }
        }
    }
    out.sort();
    out
}

/// Checks every value of the sample episodes as read back from `root`.
fn check_sample_values(root: &Path, lengths: &[usize]) {
    let dataset = Dataset::open(root).unwrap();
    assert_eq!(dataset.num_episodes(), lengths.len());
    let mut first = 0_i64;
    for (ep, &len) in lengths.iter().enumerate() {
        let read = dataset.read_episode(ep).unwrap();
        assert_eq!(read.len(), len, "episode {ep}");
        let expect_f32 = |f: &dyn Fn(usize) -> Vec<f32>| (0..len).flat_map(f).collect::<Vec<_>>();
        assert_eq!(
            read.f32_column("observation.state").unwrap(),
            expect_f32(&|j| state(ep, j).to_vec())
        );
        assert_eq!(
            read.f32_column("action").unwrap(),
            expect_f32(&|j| action(ep, j).to_vec())
        );
        assert_eq!(
            read.f32_column("action.samples").unwrap(),
            expect_f32(&|j| samples(ep, j))
        );
        assert_eq!(read.shape("action.samples"), Some(&SAMPLES_SHAPE[..]));
        let images = read.image_column("observation.image").unwrap();
        assert_eq!(images.len(), len);
        assert_eq!(images[len - 1], sample_png(ep, len - 1));
        assert_eq!(
            read.string_column("annotation").unwrap()[0],
            format!("ep{ep} frame0")
        );
        let index: Vec<i64> = (0..len as i64).map(|j| first + j).collect();
        assert_eq!(read.i64_column("index").unwrap(), index);
        assert_eq!(
            read.i64_column("episode_index").unwrap(),
            vec![ep as i64; len]
        );
        first += len as i64;
        let meta = &dataset.episodes()[ep];
        let written = sample_episode(ep, len);
        assert_eq!(meta.success, written.success);
        assert_eq!(meta.extra, written.extra, "episode {ep}'s fields");
        assert_eq!(meta.tasks, vec![written.task.clone()]);
    }
}

#[test]
fn datasets_are_written_in_the_v30_layout_by_default_and_read_back_exactly() {
    let tmp = TempDir::new().unwrap();
    let root = write_sample_with(&tmp.path().join("ds"), &LENGTHS, v30());
    assert_eq!(
        files(&root),
        [
            "data/chunk-000/file-000.parquet",
            "meta/episodes/chunk-000/file-000.parquet",
            "meta/info.json",
            "meta/stats.json",
            "meta/tasks.parquet",
        ]
    );
    let info: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(root.join("meta/info.json")).unwrap()).unwrap();
    assert_eq!(info["codebase_version"], "v3.0");
    assert_eq!(
        info["data_path"],
        "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    );
    assert_eq!(info["video_path"], serde_json::Value::Null);
    assert_eq!(info["data_files_size_in_mb"], 100);
    assert_eq!(info["chunks_size"], 1000);
    assert!(info.get("total_chunks").is_none() && info.get("total_videos").is_none());
    assert_eq!(info["total_frames"], LENGTHS.iter().sum::<usize>());

    let dataset = Dataset::open(&root).unwrap();
    assert_eq!(dataset.version(), Version::V3_0);
    assert_eq!(dataset.tasks().len(), 2);
    assert_eq!(dataset.tasks()[1].task, "hold the T still");
    check_sample_values(&root, &LENGTHS);
    // All episodes share one data file, one row group each.
    assert!(
        (0..LENGTHS.len())
            .all(|i| dataset.episode_path(i).unwrap()
                == root.join("data/chunk-000/file-000.parquet"))
    );
    assert_eq!(dataset.read_episode(2).unwrap().first_row(), 8);

    // Statistics: per episode (with LeRobot's quantiles) and over the dataset.
    let ep0 = &dataset.stats()[0].stats["observation.state"];
    assert_eq!(ep0.min, vec![0.0, 0.0]);
    assert_eq!(ep0.max, vec![4.0, 2.0]);
    assert_eq!(ep0.quantiles["q50"], vec![2.0, 1.0]);
    let all = &dataset.dataset_stats().unwrap()["observation.state"];
    assert_eq!(all.count, LENGTHS.iter().sum::<usize>() as u64);
    assert_eq!(all.max, vec![33.0, 3.0]);
    // (B, h, A) statistics are per action dimension, as LeRobot's; image statistics per channel in [0, 1].
    assert_eq!(dataset.stats()[0].stats["action.samples"].mean.len(), 2);
    let image = &dataset.stats()[0].stats["observation.image"];
    assert_eq!((image.mean.len(), image.count), (3, 5));
    assert!(image.max.iter().all(|v| (0.0..=1.0).contains(v)));

    let report = validate(&root).unwrap();
    assert!(report.is_valid(), "{report}");
    assert_eq!(report.frames_checked(), LENGTHS.iter().sum::<usize>());
}

#[test]
fn data_files_are_size_capped_and_chunked_like_lerobot() {
    let tmp = TempDir::new().unwrap();
    let dir = tmp.path().join("ds");
    let mut spec = sample_spec();
    spec.chunks_size = 2; // files per chunk directory
    let options = WriteOptions {
        data_files_size_in_mb: 0.004, // ~4 KB: about one episode per file
        ..v30()
    };
    let mut writer = DatasetWriter::create_with(&dir, spec, options).unwrap();
    let lengths = [3, 4, 2, 5, 3];
    for (ep, &len) in lengths.iter().enumerate() {
        writer.add_episode(&sample_episode(ep, len)).unwrap();
    }
    let root = writer.finish().unwrap();
    let data: Vec<String> = files(&root)
        .into_iter()
        .filter(|f| f.starts_with("data/"))
        .collect();
    assert!(data.len() >= 3, "{data:?}");
    assert!(
        data.contains(&"data/chunk-001/file-000.parquet".to_owned()),
        "{data:?}"
    );
    assert!(
        !data.iter().any(|f| f.contains("file-002")),
        "2 files per chunk: {data:?}"
    );
    check_sample_values(&root, &lengths);
    let report = validate(&root).unwrap();
    assert!(report.is_valid(), "{report}");
}

#[test]
fn conversion_round_trips_and_gives_back_the_v21_bytes() {
    let tmp = TempDir::new().unwrap();
    let original = write_sample(&tmp.path().join("v21"), &LENGTHS);
    let v3 = tmp.path().join("v30");
    let report = convert(&original, &v3, ConvertOptions::default()).unwrap();
    assert_eq!(
        (report.from, report.to, report.episodes, report.frames),
        (Version::V2_1, Version::V3_0, 4, 19)
    );
    assert!(validate(&v3).unwrap().is_valid());
    check_sample_values(&v3, &LENGTHS);

    let back = tmp.path().join("back");
    let options = ConvertOptions {
        version: Version::V2_1,
        ..ConvertOptions::default()
    };
    convert(&v3, &back, options).unwrap();
    // Every file of the v2.1 dataset comes back byte for byte.
    assert_eq!(files(&back), files(&original));
    for file in files(&original) {
        assert_eq!(
            fs::read(back.join(&file)).unwrap(),
            fs::read(original.join(&file)).unwrap(),
            "{file} differs after v2.1 -> v3.0 -> v2.1"
        );
    }
}

#[test]
fn an_interrupted_conversion_leaves_nothing_and_resumes() {
    let tmp = TempDir::new().unwrap();
    let original = write_sample(&tmp.path().join("v21"), &LENGTHS);
    let out = tmp.path().join("out");
    // A conversion killed after two episodes: its writer staged them and stopped.
    let mut writer = DatasetWriter::create_with(&out, sample_spec(), v30()).unwrap();
    let dataset = Dataset::open(&original).unwrap();
    for ep in 0..2 {
        let read = dataset.read_episode(ep).unwrap();
        let mut buffer = vigil_data::EpisodeBuffer::new(dataset.episodes()[ep].tasks[0].clone());
        buffer.success = dataset.episodes()[ep].success;
        buffer.extra = dataset.episodes()[ep].extra.clone();
        for (name, column) in read.columns() {
            if !["frame_index", "episode_index", "index", "task_index"].contains(&name.as_str()) {
                buffer.set(name.clone(), column.data().clone());
            }
        }
        writer.add_episode(&buffer).unwrap();
    }
    drop(writer);
    assert!(!out.exists());
    assert!(
        Dataset::open(&out)
            .unwrap_err()
            .to_string()
            .contains("never finished")
    );
    let err = convert(&original, &out, ConvertOptions::default()).unwrap_err();
    assert!(err.to_string().contains("out.partial"), "{err}");
    let resumed = ConvertOptions {
        resume: true,
        ..ConvertOptions::default()
    };
    let report = convert(&original, &out, resumed).unwrap();
    assert_eq!((report.resumed_episodes, report.episodes), (2, 4));
    let fresh = tmp.path().join("fresh");
    convert(&original, &fresh, ConvertOptions::default()).unwrap();
    for file in files(&fresh) {
        assert_eq!(
            fs::read(out.join(&file)).unwrap(),
            fs::read(fresh.join(&file)).unwrap(),
            "{file}: resumed and fresh conversions differ"
        );
    }
}

#[test]
fn a_v30_writer_killed_during_finish_resumes_to_a_valid_dataset() {
    let tmp = TempDir::new().unwrap();
    let dir = tmp.path().join("ds");
    let mut writer = DatasetWriter::create_with(&dir, sample_spec(), v30()).unwrap();
    for (ep, &len) in LENGTHS.iter().enumerate() {
        writer.add_episode(&sample_episode(ep, len)).unwrap();
    }
    let staging = writer.staging_dir().to_owned();
    drop(writer);
    // What a finish killed half-way leaves: a partial data file and part of meta/.
    fs::create_dir_all(staging.join("data/chunk-000")).unwrap();
    fs::write(
        staging.join("data/chunk-000/file-000.parquet.tmp"),
        b"PAR1 torn",
    )
    .unwrap();
    fs::create_dir_all(staging.join("meta/episodes/chunk-000")).unwrap();
    fs::write(
        staging.join("meta/episodes/chunk-000/file-000.parquet"),
        b"torn",
    )
    .unwrap();
    let writer = DatasetWriter::resume(&dir).unwrap();
    assert_eq!(writer.num_episodes(), LENGTHS.len());
    writer.finish().unwrap();
    assert!(validate(&dir).unwrap().is_valid());
    assert!(
        !files(&dir)
            .iter()
            .any(|f| Path::new(f).extension().is_some_and(|e| e == "tmp") || f.contains(".vigil"))
    );
    check_sample_values(&dir, &LENGTHS);
}

fn valid_v30(tmp: &TempDir) -> PathBuf {
    write_sample_with(&tmp.path().join("ds"), &LENGTHS, v30())
}

/// Rewrites one column of the episode table with `edit` on its JSON-like values.
fn edit_episode_column(root: &Path, column: &str, value: impl Fn(usize) -> i64) {
    let path = root.join("meta/episodes/chunk-000/file-000.parquet");
    common::rewrite_parquet(&path, |batch| {
        let values: Vec<i64> = (0..batch.num_rows()).map(&value).collect();
        common::replace_column(
            &batch,
            column,
            std::sync::Arc::new(arrow_array::Int64Array::from(values)),
        )
    });
}

#[test]
fn bad_v30_datasets_are_rejected_with_file_field_and_value() {
    // A missing data file.
    let tmp = TempDir::new().unwrap();
    let root = valid_v30(&tmp);
    fs::remove_file(root.join("data/chunk-000/file-000.parquet")).unwrap();
    assert_problem(
        &problems(&root),
        &[
            "data/chunk-000/file-000.parquet",
            "required file is missing",
        ],
    );
    let dataset = Dataset::open(&root).unwrap();
    assert!(
        dataset
            .read_episode(0)
            .unwrap_err()
            .to_string()
            .contains("file-000.parquet")
    );

    // An episode pointing past the end of its file.
    let tmp = TempDir::new().unwrap();
    let root = valid_v30(&tmp);
    edit_episode_column(&root, "dataset_from_index", |i| [0, 5, 8, 40][i]);
    let p = problems(&root);
    assert_problem(
        &p,
        &[
            "file-000.parquet",
            "episode 3 needs rows 40..44",
            "has 19 rows",
        ],
    );
    assert_problem(
        &p,
        &[
            "meta/episodes/chunk-000/file-000.parquet",
            "row 3 column `dataset_from_index`",
            "40",
            "15",
        ],
    );

    // A data file index that names no file.
    let tmp = TempDir::new().unwrap();
    let root = valid_v30(&tmp);
    edit_episode_column(&root, "data/file_index", |i| i64::from(i == 2));
    let p = problems(&root);
    assert_problem(
        &p,
        &[
            "data/chunk-000/file-001.parquet",
            "required file is missing",
        ],
    );

    // Path templates that are not v3.0's.
    let tmp = TempDir::new().unwrap();
    let root = valid_v30(&tmp);
    edit_json(&root.join("meta/info.json"), |info| {
        info["data_path"] =
            "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet".into();
    });
    let p = problems(&root);
    let problem = assert_problem(&p, &["meta/info.json", "key `data_path`", "episode_chunk"]);
    assert!(problem.contains("chunk_index"), "{problem}");
    assert!(
        Dataset::open(&root)
            .unwrap_err()
            .to_string()
            .contains("data_path")
    );

    // An unknown codebase version.
    let tmp = TempDir::new().unwrap();
    let root = valid_v30(&tmp);
    edit_json(&root.join("meta/info.json"), |info| {
        info["codebase_version"] = "v4.2".into();
    });
    assert_problem(
        &problems(&root),
        &["meta/info.json", "codebase_version", "\"v4.2\""],
    );
    let err = Dataset::open(&root).unwrap_err().to_string();
    assert!(
        err.contains("v4.2") && err.contains("codebase_version"),
        "{err}"
    );

    // Missing meta files.
    let tmp = TempDir::new().unwrap();
    let root = valid_v30(&tmp);
    fs::remove_file(root.join("meta/tasks.parquet")).unwrap();
    fs::remove_dir_all(root.join("meta/episodes")).unwrap();
    let p = problems(&root);
    assert_problem(&p, &["meta/tasks.parquet", "required file is missing"]);
    assert_problem(&p, &["meta/episodes", "required file is missing"]);

    // Totals and extra rows.
    let tmp = TempDir::new().unwrap();
    let root = valid_v30(&tmp);
    edit_json(&root.join("meta/info.json"), |info| {
        info["total_frames"] = 20.into();
    });
    assert_problem(
        &problems(&root),
        &["key `total_frames` is 20", "expected 19"],
    );
    edit_episode_column(&root, "length", |i| [5, 3, 6, 4][i]);
    let p = problems(&root);
    assert_problem(&p, &["file-000.parquet", "number of rows", "19", "18"]);
}

#[test]
fn corrupted_v30_files_never_panic() {
    let tmp = TempDir::new().unwrap();
    let root = valid_v30(&tmp);
    for file in [
        "data/chunk-000/file-000.parquet",
        "meta/episodes/chunk-000/file-000.parquet",
        "meta/tasks.parquet",
        "meta/stats.json",
        "meta/info.json",
    ] {
        let path = root.join(file);
        let original = fs::read(&path).unwrap();
        let positions: Vec<usize> = (0..48)
            .map(|k| k * original.len() / 48)
            .chain([original.len() - 5, original.len() - 1])
            .collect();
        for position in positions {
            let mut bytes = original.clone();
            bytes[position] ^= 0x5a;
            fs::write(&path, &bytes).unwrap();
            // Either a problem is reported or the flip was harmless; reading never panics.
            let report = validate(&root).unwrap();
            if let Ok(dataset) = Dataset::open(&root) {
                for ep in 0..dataset.num_episodes() {
                    let _ = dataset.read_episode(ep);
                }
            }
            drop(report);
        }
        fs::write(&path, &original).unwrap();
        assert!(validate(&root).unwrap().is_valid(), "{file} restored");
    }
}

fn fixture() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/lerobot_v30_tiny")
}

#[test]
fn a_dataset_lerobot_wrote_reads_validates_and_converts() {
    const FIXTURE_LENGTHS: [usize; 3] = [6, 4, 5];
    let dataset = Dataset::open(fixture()).unwrap();
    assert_eq!(dataset.version(), Version::V3_0);
    let info = dataset.info();
    assert_eq!(
        (info.total_episodes, info.total_frames, info.fps),
        (3, 15, 10)
    );
    assert_eq!(info.features["observation.image"].dtype, DType::Image);
    assert_eq!(
        dataset
            .tasks()
            .iter()
            .map(|t| t.task.as_str())
            .collect::<Vec<_>>(),
        ["Push the block.", "Leave the block where it is."]
    );
    assert_eq!(
        dataset.episodes()[1].tasks,
        ["Leave the block where it is."]
    );
    let mut first = 0_i64;
    for (ep, &len) in FIXTURE_LENGTHS.iter().enumerate() {
        let read = dataset.read_episode(ep).unwrap();
        assert_eq!(read.len(), len);
        let state: Vec<f32> = (0..len)
            .flat_map(|j| [(10 * ep + j) as f32, 0.5 * j as f32])
            .collect();
        assert_eq!(read.f32_column("observation.state").unwrap(), state);
        let act: Vec<f32> = (0..len)
            .flat_map(|j| [0.25 * j as f32, -(ep as f32)])
            .collect();
        assert_eq!(read.f32_column("action").unwrap(), act);
        let batch: Vec<f32> = (0..len)
            .flat_map(|j| (0..24).map(move |k| (1000 * ep + 100 * j + k) as f32))
            .collect();
        assert_eq!(read.f32_column("action.samples").unwrap(), batch);
        let done: Vec<bool> = (0..len).map(|j| j + 1 == len).collect();
        assert_eq!(read.bool_column("next.done").unwrap(), done);
        let index: Vec<i64> = (0..len as i64).map(|j| first + j).collect();
        assert_eq!(read.i64_column("index").unwrap(), index);
        first += len as i64;
        // The PNG LeRobot encoded decodes to the fixture's pixels.
        let png = &read.image_column("observation.image").unwrap()[1];
        let mut reader = png::Decoder::new(std::io::Cursor::new(png))
            .read_info()
            .unwrap();
        let mut pixels = vec![0; reader.output_buffer_size()];
        reader.next_frame(&mut pixels).unwrap();
        let (x, y) = (2, 3);
        let at = (y * 4 + x) * 3;
        assert_eq!(
            &pixels[at..at + 3],
            &[((40 * ep + 10) % 256) as u8, (60 * x + 10 * y) as u8, 235]
        );
    }
    let stats = &dataset.dataset_stats().unwrap()["observation.state"];
    assert_eq!(
        (stats.min.clone(), stats.max.clone()),
        (vec![0.0, 0.0], vec![24.0, 2.5])
    );
    assert!(stats.quantiles.contains_key("q99"));
    let report = validate(fixture()).unwrap();
    assert!(report.is_valid(), "{report}");

    // LeRobot's dataset converts to v2.1 and back with the same values.
    let tmp = TempDir::new().unwrap();
    let old = tmp.path().join("v21");
    convert(
        fixture(),
        &old,
        ConvertOptions {
            version: Version::V2_1,
            ..ConvertOptions::default()
        },
    )
    .unwrap();
    assert!(validate(&old).unwrap().is_valid());
    let copy = tmp.path().join("copy");
    copy_dir(&fixture(), &copy);
    let again = tmp.path().join("v30");
    convert(&old, &again, ConvertOptions::default()).unwrap();
    let (a, b) = (
        Dataset::open(&copy).unwrap(),
        Dataset::open(&again).unwrap(),
    );
    for ep in 0..3 {
        let (x, y) = (a.read_episode(ep).unwrap(), b.read_episode(ep).unwrap());
        for name in ["observation.state", "action", "action.samples", "timestamp"] {
            assert_eq!(
                x.f32_column(name).unwrap(),
                y.f32_column(name).unwrap(),
                "{name}"
            );
        }
        assert_eq!(
            x.image_column("observation.image").unwrap(),
            y.image_column("observation.image").unwrap()
        );
    }
}
