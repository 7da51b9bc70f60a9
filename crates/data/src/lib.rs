//! The vigil dataset format: the `LeRobot` layouts v3.0 (the default: many episodes per size-capped parquet
//! file, episode metadata and tasks in parquet) and v2.1 (`meta/*.json[l]` plus one parquet file per episode),
//! written atomically, read back as typed columns, converted into each other, and validated with messages that
//! name file, field and value.
//!
//! # Brief overview
//!
//! * [`DatasetSpec`] says what a dataset holds: `fps`, `robot_type` and the user features, each a
//!   [`FeatureSpec`] (`dtype` [`DType`], per-frame `shape`, optional `names`). The default features
//!   `timestamp`, `frame_index`, `episode_index`, `index`, `task_index` are added automatically.
//! * [`EpisodeBuffer`] holds one episode column by column ([`ColumnData`]: flat row-major values), its `task`
//!   and per-episode metadata (`success`, plus free `extra` fields such as `variation`, `quality`, `seed`,
//!   `max_coverage`) that go into that episode's line of `meta/episodes.jsonl`.
//! * [`DatasetWriter`] writes episodes into the staging directory `<dir>.partial/` (each parquet file
//!   atomically, each episode journaled) and publishes the dataset at `dir` in [`DatasetWriter::finish`]
//!   with one rename; [`DatasetWriter::resume`] continues a writer that was killed.
//! * [`Dataset`] opens a finished dataset (vigil's or one written by `LeRobot`/pyarrow): [`Info`] (`meta/info.json`),
//!   [`EpisodeMeta`] lines, [`TaskMeta`] lines and [`EpisodeStats`]; [`Dataset::read_episode`] gives an
//!   [`Episode`] whose columns are typed ([`Episode::f32_column`], [`Episode::image_column`], ...).
//! * [`columns`] names every column vigil writes (one constant each).
//! * [`validate`] checks everything and returns a [`ValidationReport`] listing each problem as a
//!   [`DataError`], the crate's one error type.
//! * [`Version`] names the layout ([`WriteOptions::version`] picks the one written; [`Dataset::version`] says
//!   which was read); [`convert`] rewrites a dataset in the other one, atomically and resumably.
//!
//! The format is described in `docs/dataset-format.md` at the root of the repository.
//!
//! # Example
//!
//! ```
//! use vigil_data::{DType, Dataset, DatasetSpec, DatasetWriter, EpisodeBuffer, FeatureSpec, validate};
//!
//! # fn main() -> Result<(), vigil_data::DataError> {
//! let tmp = tempfile::tempdir().unwrap();
//! let dir = tmp.path().join("pusht-demos");
//! let spec = DatasetSpec::new(10, "pusht")
//!     .with_feature("observation.state", FeatureSpec::new(DType::Float32, [2]))
//!     .with_feature("action", FeatureSpec::new(DType::Float32, [2]))
//!     .with_feature("next.done", FeatureSpec::new(DType::Bool, [1]));
//!
//! let mut writer = DatasetWriter::create(&dir, spec)?;
//! let mut episode = EpisodeBuffer::new("push the T onto the target");
//! episode.success = Some(true);
//! episode.extra.insert("seed".into(), 42.into());
//! episode.set("observation.state", vec![0.0_f32, 0.0, 0.5, 0.5, 1.0, 1.0]);
//! episode.set("action", vec![0.5_f32, 0.5, 1.0, 1.0, 1.0, 1.0]);
//! episode.set("next.done", vec![false, false, true]);
//! writer.add_episode(&episode)?;
//! writer.finish()?;
//!
//! assert!(validate(&dir)?.is_valid());
//! let dataset = Dataset::open(&dir)?;
//! assert_eq!(dataset.info().total_frames, 3);
//! assert_eq!(dataset.episodes()[0].success, Some(true));
//! assert_eq!(dataset.episodes()[0].extra["seed"], 42);
//! let read = dataset.read_episode(0)?;
//! assert_eq!(read.f32_column("action")?, &[0.5, 0.5, 1.0, 1.0, 1.0, 1.0]);
//! assert_eq!(read.shape("action"), Some(&[2][..]));
//! assert_eq!(read.bool_column("next.done")?, &[false, false, true]);
//! assert_eq!(read.i64_column("index")?, &[0, 1, 2]);
//! assert_eq!(dataset.stats()[0].stats["action"].max, vec![1.0, 1.0]);
//! # Ok(())
//! # }
//! ```

#![warn(missing_docs)]

mod arrow_io;
mod buffer;
pub mod columns;
mod convert;
mod error;
mod fsutil;
mod reader;
mod spec;
mod stats;
mod v30;
mod validate;
mod writer;

pub use buffer::{ColumnData, EpisodeBuffer};
pub use convert::{ConvertOptions, ConvertReport, convert, subset};
pub use error::{DataError, Result};
pub use reader::{Column, Dataset, Episode};
pub use spec::{
    CODEBASE_VERSION, DEFAULT_CHUNKS_SIZE, DEFAULT_DATA_PATH, DEFAULT_FEATURES, DType, DatasetSpec,
    EpisodeMeta, EpisodeStats, FeatureSpec, FeatureStats, Info, TaskMeta, Version,
    default_features,
};
pub use v30::{
    DATA_PATH_V30, DEFAULT_DATA_FILE_SIZE_IN_MB, DEFAULT_VIDEO_FILE_SIZE_IN_MB, EPISODES_DIR,
    STATS_JSON_PATH, TASKS_PARQUET_PATH, VIDEO_PATH_V30,
};
pub use validate::{ValidationReport, validate};
pub use writer::{DatasetWriter, WriteOptions, staging_dir};

/// `meta/info.json`, relative to the dataset directory.
pub const INFO_PATH: &str = "meta/info.json";
/// `meta/episodes.jsonl` (v2.1), relative to the dataset directory.
pub const EPISODES_PATH: &str = "meta/episodes.jsonl";
/// `meta/tasks.jsonl` (v2.1), relative to the dataset directory.
pub const TASKS_PATH: &str = "meta/tasks.jsonl";
/// `meta/episodes_stats.jsonl` (v2.1), relative to the dataset directory.
pub const STATS_PATH: &str = "meta/episodes_stats.jsonl";
