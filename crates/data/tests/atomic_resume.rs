//! The atomic-write and resume protocol: an unfinished dataset is never taken for a complete one, a killed
//! writer can be resumed, and overwriting replaces a dataset in one step.

mod common;

use std::fs;
use std::io::Write as _;

use common::{episode_file, sample_episode, sample_spec, write_sample};
use vigil_data::{DataError, Dataset, DatasetWriter, WriteOptions, staging_dir, validate};

#[test]
fn dropped_writer_leaves_no_final_dir_and_open_fails_cleanly() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("ds");
    let mut writer = DatasetWriter::create_with(&root, sample_spec(), common::v21()).unwrap();
    writer.add_episode(&sample_episode(0, 5)).unwrap();
    writer.add_episode(&sample_episode(1, 4)).unwrap();
    assert_eq!(writer.staging_dir(), tmp.path().join("ds.partial"));
    drop(writer);

    assert!(!root.exists());
    assert!(
        staging_dir(&root)
            .unwrap()
            .join("data/chunk-000/episode_000001.parquet")
            .is_file()
    );
    assert!(!staging_dir(&root).unwrap().join("meta/info.json").exists());
    let err = Dataset::open(&root).unwrap_err();
    assert!(matches!(err, DataError::NotFinished { .. }), "{err}");
    let message = err.to_string();
    assert!(
        message.contains("never finished") && message.contains("ds.partial"),
        "{message}"
    );
    assert!(matches!(
        validate(&root),
        Err(DataError::NotFinished { .. })
    ));
    // Nothing at all: a plain I/O error naming the path.
    let nothing = tmp.path().join("nothing");
    assert!(
        Dataset::open(&nothing)
            .unwrap_err()
            .to_string()
            .contains("nothing")
    );
}

#[test]
fn resume_continues_after_the_last_complete_episode() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("ds");
    let mut writer = DatasetWriter::create_with(&root, sample_spec(), common::v21()).unwrap();
    writer.add_episode(&sample_episode(0, 5)).unwrap();
    writer.add_episode(&sample_episode(1, 4)).unwrap();
    drop(writer);

    let mut writer = DatasetWriter::resume(&root).unwrap();
    assert_eq!((writer.num_episodes(), writer.total_frames()), (2, 9));
    assert_eq!(writer.spec(), &sample_spec());
    assert_eq!(writer.add_episode(&sample_episode(2, 6)).unwrap(), 2);
    assert_eq!(writer.finish().unwrap(), root);

    let report = validate(&root).unwrap();
    assert!(report.is_valid(), "{report}");
    let dataset = Dataset::open(&root).unwrap();
    assert_eq!(dataset.info().total_episodes, 3);
    assert_eq!(dataset.info().total_frames, 15);
    assert_eq!(
        dataset.tasks().len(),
        2,
        "tasks of the first run are remembered"
    );
    assert_eq!(
        dataset
            .read_episode(2)
            .unwrap()
            .i64_column("index")
            .unwrap(),
        &[9, 10, 11, 12, 13, 14]
    );
    assert_eq!(
        dataset
            .read_episode(2)
            .unwrap()
            .i64_column("task_index")
            .unwrap(),
        &[0; 6]
    );
    assert!(!staging_dir(&root).unwrap().exists());
    assert!(!root.join(".vigil").exists());
}

#[test]
fn resume_drops_a_torn_journal_line_and_orphan_files() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("ds");
    let mut writer = DatasetWriter::create_with(&root, sample_spec(), common::v21()).unwrap();
    writer.add_episode(&sample_episode(0, 5)).unwrap();
    writer.add_episode(&sample_episode(1, 4)).unwrap();
    drop(writer);

    // Simulate a crash of episode 2: its parquet file was renamed into place, its journal line was cut short,
    // and episode 3's temporary file was left behind.
    let staging = staging_dir(&root).unwrap();
    fs::copy(
        staging.join("data/chunk-000/episode_000001.parquet"),
        staging.join("data/chunk-000/episode_000002.parquet"),
    )
    .unwrap();
    fs::write(
        staging.join("data/chunk-000/episode_000003.parquet.tmp"),
        b"partial",
    )
    .unwrap();
    let mut journal = fs::OpenOptions::new()
        .append(true)
        .open(staging.join(".vigil/journal.jsonl"))
        .unwrap();
    journal
        .write_all(br#"{"episode":{"episode_index":2,"tasks":["push"#)
        .unwrap();
    drop(journal);

    let mut writer = DatasetWriter::resume(&root).unwrap();
    assert_eq!(writer.num_episodes(), 2);
    assert!(
        !staging
            .join("data/chunk-000/episode_000002.parquet")
            .exists()
    );
    assert!(
        !staging
            .join("data/chunk-000/episode_000003.parquet.tmp")
            .exists()
    );
    writer.add_episode(&sample_episode(2, 3)).unwrap();
    writer.finish().unwrap();

    let report = validate(&root).unwrap();
    assert!(report.is_valid(), "{report}");
    let dataset = Dataset::open(&root).unwrap();
    assert_eq!(dataset.episodes()[2].length, 3);
    assert_eq!(dataset.read_episode(2).unwrap().len(), 3);
}

#[test]
fn resume_refuses_a_journal_damaged_before_its_last_line() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("ds");
    let mut writer = DatasetWriter::create_with(&root, sample_spec(), common::v21()).unwrap();
    for episode in 0..3 {
        writer.add_episode(&sample_episode(episode, 2)).unwrap();
    }
    drop(writer);
    let journal = staging_dir(&root).unwrap().join(".vigil/journal.jsonl");
    let text = fs::read_to_string(&journal).unwrap();
    let mut lines: Vec<&str> = text.lines().collect();
    lines[1] = "{not json";
    fs::write(&journal, lines.join("\n") + "\n").unwrap();
    let err = DatasetWriter::resume(&root).unwrap_err().to_string();
    assert!(
        err.contains("journal.jsonl") && err.contains("line 2"),
        "{err}"
    );

    // A journaled episode whose data file is gone.
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("ds");
    let mut writer = DatasetWriter::create_with(&root, sample_spec(), common::v21()).unwrap();
    writer.add_episode(&sample_episode(0, 2)).unwrap();
    drop(writer);
    fs::remove_file(episode_file(&staging_dir(&root).unwrap(), 0)).unwrap();
    let err = DatasetWriter::resume(&root).unwrap_err().to_string();
    assert!(
        err.contains("episode_000000.parquet") && err.contains("missing"),
        "{err}"
    );
}

#[test]
fn create_refuses_existing_datasets_and_staging_dirs() {
    let tmp = tempfile::tempdir().unwrap();
    let root = write_sample(&tmp.path().join("ds"), &[2]);
    let err = DatasetWriter::create_with(&root, sample_spec(), common::v21()).unwrap_err();
    assert!(matches!(err, DataError::AlreadyExists { .. }), "{err}");
    assert!(err.to_string().contains("overwrite"));

    let other = tmp.path().join("other");
    let writer = DatasetWriter::create_with(&other, sample_spec(), common::v21()).unwrap();
    drop(writer);
    let err = DatasetWriter::create_with(&other, sample_spec(), common::v21()).unwrap_err();
    assert!(matches!(err, DataError::StagingExists { .. }), "{err}");
    assert!(err.to_string().contains("other.partial"));

    let err = DatasetWriter::resume(tmp.path().join("never")).unwrap_err();
    assert!(matches!(err, DataError::NotStaged { .. }), "{err}");
    assert!(err.to_string().contains("never.partial"));

    // Overwrite discards a stale staging directory.
    let mut writer = DatasetWriter::create_with(
        &other,
        sample_spec(),
        WriteOptions {
            overwrite: true,
            ..common::v21()
        },
    )
    .unwrap();
    assert_eq!(writer.num_episodes(), 0);
    writer.add_episode(&sample_episode(0, 2)).unwrap();
    writer.finish().unwrap();
    assert!(validate(&other).unwrap().is_valid());
}

#[test]
fn overwrite_replaces_the_old_dataset_only_at_finish() {
    let tmp = tempfile::tempdir().unwrap();
    let root = write_sample(&tmp.path().join("ds"), &[4, 4]);
    let mut writer = DatasetWriter::create_with(
        &root,
        sample_spec(),
        WriteOptions {
            overwrite: true,
            ..common::v21()
        },
    )
    .unwrap();
    writer.add_episode(&sample_episode(0, 7)).unwrap();
    // Until finish, readers see the complete old dataset.
    let old = Dataset::open(&root).unwrap();
    assert_eq!(old.num_episodes(), 2);
    assert!(validate(&root).unwrap().is_valid());
    drop(old);

    writer.finish().unwrap();
    let new = Dataset::open(&root).unwrap();
    assert_eq!(new.num_episodes(), 1);
    assert_eq!(new.info().total_frames, 7);
    assert!(
        !episode_file(&root, 1).exists(),
        "no file of the old dataset is left"
    );
    assert!(validate(&root).unwrap().is_valid());
    let mut siblings: Vec<String> = fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    siblings.sort();
    assert_eq!(siblings, ["ds"], "no staging or replaced directory is left");

    // Without overwrite, a dataset that appeared meanwhile is not clobbered, and the staged work is kept.
    let late = tmp.path().join("late");
    let mut writer = DatasetWriter::create_with(&late, sample_spec(), common::v21()).unwrap();
    writer.add_episode(&sample_episode(0, 2)).unwrap();
    write_sample_at(&late);
    let err = writer.finish().unwrap_err();
    assert!(matches!(err, DataError::AlreadyExists { .. }), "{err}");
    assert!(staging_dir(&late).unwrap().join("meta/info.json").is_file());
    assert_eq!(Dataset::open(&late).unwrap().num_episodes(), 1);
}

fn write_sample_at(dir: &std::path::Path) {
    // A different dataset under the same name, written by someone else through a different staging path.
    let tmp_other = dir.with_file_name("late-elsewhere");
    write_sample(&tmp_other, &[3]);
    fs::rename(&tmp_other, dir).unwrap();
}
