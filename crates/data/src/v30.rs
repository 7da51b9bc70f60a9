//! The `LeRobot` v3.0 layout: many episodes per size-capped data file, episode metadata in parquet.
//!
//! ```text
//! my-dataset/
//! ├── meta/
//! │   ├── info.json                         # codebase_version "v3.0", path templates, features
//! │   ├── stats.json                        # statistics over the whole dataset, per feature
//! │   ├── tasks.parquet                     # task_index, the task text as the (pandas) index
//! │   └── episodes/chunk-000/file-000.parquet  # one row per episode: where its rows are, its stats
//! └── data/chunk-000/file-000.parquet       # the frames of episodes 0..k, one row group per episode
//! ```
//!
//! Facts from `LeRobot` 0.4 (`lerobot/datasets/utils.py`, `lerobot_dataset.py`): the data file of an episode is
//! `data_path` filled with its `data/chunk_index` and `data/file_index`; its frames are the rows
//! `dataset_from_index..dataset_to_index` of the dataset, and a file holds consecutive episodes. A new data file
//! is started when the current one would pass `data_files_size_in_mb`; a chunk directory holds `chunks_size`
//! files.

use std::collections::BTreeMap;
use std::fs;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::builder::{ListBuilder, StringBuilder};
use arrow_array::{
    Array, ArrayRef, BooleanArray, FixedSizeListArray, Float64Array, Int64Array, RecordBatch,
    StringArray,
};
use arrow_schema::{Field, Schema};
use serde_json::{Map, Value, json};

use crate::arrow_io::{ParquetFileWriter, json_value, read_parquet};
use crate::error::{DataError, Result};
use crate::fsutil::{self, write_atomic};
use crate::reader::as_index;
use crate::spec::{
    EpisodeMeta, EpisodeStats, FeatureSpec, FeatureStats, Info, TaskMeta, format_path_template,
};
use crate::stats;

/// `LeRobot` v3.0's `data_path` template.
pub const DATA_PATH_V30: &str = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";
/// `LeRobot` v3.0's `video_path` template (vigil writes no videos: `video_path` is null).
pub const VIDEO_PATH_V30: &str =
    "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4";
/// The directory of the episode metadata files, relative to the dataset.
pub const EPISODES_DIR: &str = "meta/episodes";
/// The episode metadata file template.
const EPISODES_FILE: &str = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";
/// `meta/tasks.parquet`, relative to the dataset directory.
pub const TASKS_PARQUET_PATH: &str = "meta/tasks.parquet";
/// `meta/stats.json`, relative to the dataset directory.
pub const STATS_JSON_PATH: &str = "meta/stats.json";
/// `LeRobot`'s default cap on a data file (`data_files_size_in_mb`).
pub const DEFAULT_DATA_FILE_SIZE_IN_MB: f64 = 100.0;
/// `LeRobot`'s default cap on a video file (`video_files_size_in_mb`; vigil writes no videos).
pub const DEFAULT_VIDEO_FILE_SIZE_IN_MB: f64 = 200.0;

/// The episode columns that say where its frames are.
const CHUNK_COLUMN: &str = "data/chunk_index";
const FILE_COLUMN: &str = "data/file_index";
const FROM_COLUMN: &str = "dataset_from_index";
const TO_COLUMN: &str = "dataset_to_index";
/// Schema metadata key listing the extra episode columns that hold JSON text (objects, arrays, mixed types).
const VIGIL_METADATA_KEY: &str = "vigil";
/// The pandas index column of `meta/tasks.parquet` as pandas writes an unnamed index.
const PANDAS_INDEX_COLUMN: &str = "__index_level_0__";

/// Where an episode's frames are: a data file relative to the dataset, and the rows of that file (`None`:
/// the whole file, as in v2.1).
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Location {
    /// The data file, relative to the dataset directory.
    pub rel_path: String,
    /// The episode's rows within that file.
    pub rows: Option<Range<usize>>,
}

/// The episode-level data of a v3.0 dataset as read from `meta/episodes/*/*.parquet`.
#[derive(Debug, Clone, Default)]
pub(crate) struct EpisodeTable {
    /// The episodes, in file order.
    pub episodes: Vec<EpisodeMeta>,
    /// Where each episode's rows are.
    pub locations: Vec<Location>,
    /// `dataset_from_index..dataset_to_index` of each episode, as stored.
    pub global_rows: Vec<Range<usize>>,
    /// Each episode's statistics (`stats/<feature>/<stat>` columns).
    pub stats: Vec<EpisodeStats>,
    /// The metadata file and row each episode was read from, for messages.
    pub sources: Vec<(PathBuf, usize)>,
}

/// The metadata files of `meta/episodes/`, sorted (as `LeRobot`'s `glob("*/*.parquet")`).
fn episode_files(root: &Path) -> Result<Vec<PathBuf>> {
    let dir = root.join(EPISODES_DIR);
    let mut files = Vec::new();
    let chunks = fs::read_dir(&dir).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => DataError::MissingFile { path: dir.clone() },
        _ => DataError::io(&dir, e),
    })?;
    for chunk in chunks {
        let chunk = chunk.map_err(|e| DataError::io(&dir, e))?.path();
        if !chunk.is_dir() {
            continue;
        }
        for file in fs::read_dir(&chunk).map_err(|e| DataError::io(&chunk, e))? {
            let path = file.map_err(|e| DataError::io(&chunk, e))?.path();
            if path.extension().is_some_and(|ext| ext == "parquet") {
                files.push(path);
            }
        }
    }
    files.sort();
    if files.is_empty() {
        return Err(DataError::MissingFile {
            path: dir.join("chunk-000/file-000.parquet"),
        });
    }
    Ok(files)
}

/// Reads a metadata table as JSON rows (one map per row, every column present, nulls as `Value::Null`);
/// columns listed as JSON text in the `vigil` schema metadata are parsed back.
fn read_rows(path: &Path) -> Result<Vec<Map<String, Value>>> {
    let (schema, batches) = read_parquet(path)?;
    let json_columns: Vec<String> = schema
        .metadata()
        .get(VIGIL_METADATA_KEY)
        .and_then(|text| serde_json::from_str::<Value>(text).ok())
        .and_then(|v| serde_json::from_value(v["json_columns"].clone()).ok())
        .unwrap_or_default();
    let mut rows = Vec::new();
    for batch in &batches {
        for row in 0..batch.num_rows() {
            let mut map = Map::new();
            for (field, column) in schema.fields().iter().zip(batch.columns()) {
                let mut value =
                    json_value(column.as_ref(), row).map_err(|found| DataError::ColumnType {
                        path: path.to_owned(),
                        column: field.name().clone(),
                        expected: "a boolean, number, string, list or struct column".to_owned(),
                        found,
                    })?;
                if json_columns.contains(field.name())
                    && let Some(text) = value.as_str()
                {
                    value = serde_json::from_str(text).map_err(|e| DataError::Invalid {
                        path: path.to_owned(),
                        field: format!("row {} column `{}`", rows.len(), field.name()),
                        value: format!("{text:?}"),
                        reason: format!("declared JSON text in the `vigil` metadata: {e}"),
                    })?;
                }
                map.insert(field.name().clone(), value);
            }
            rows.push(map);
        }
    }
    Ok(rows)
}

/// Reads `meta/episodes/*/*.parquet`: the episodes (which must be `0..N-1` in order), where their rows are
/// (from `data_path` of `info` and their `data/chunk_index`, `data/file_index`, `dataset_from_index`) and their
/// statistics.
///
/// # Errors
/// [`DataError::MissingFile`] without episode files; [`DataError::Parquet`]; [`DataError::Invalid`] naming
/// the file, row and column of a missing or ill-typed value or a bad `data_path` template;
/// [`DataError::Inconsistent`] for episodes out of order.
pub(crate) fn read_episode_table(
    root: &Path,
    info: &Info,
    info_path: &Path,
) -> Result<EpisodeTable> {
    let mut table = EpisodeTable::default();
    // (chunk, file) of each episode, and the first global row of each data file.
    let mut files: Vec<(usize, usize)> = Vec::new();
    let mut file_start: BTreeMap<(usize, usize), usize> = BTreeMap::new();
    for path in episode_files(root)? {
        for (row, map) in read_rows(&path)?.into_iter().enumerate() {
            let invalid = |column: &str, value: Option<&Value>, reason: &str| DataError::Invalid {
                path: path.clone(),
                field: format!("row {row} column `{column}`"),
                value: value.map_or_else(|| "missing".to_owned(), Value::to_string),
                reason: reason.to_owned(),
            };
            let index = |column: &str| -> Result<usize> {
                as_index(map.get(column)).ok_or_else(|| {
                    invalid(column, map.get(column), "must be a non-negative integer")
                })
            };
            let episode_index = index("episode_index")?;
            let expected = table.episodes.len();
            if episode_index != expected {
                return Err(DataError::Inconsistent {
                    path: path.clone(),
                    field: format!("row {row} column `episode_index`"),
                    found: episode_index.to_string(),
                    expected: format!("{expected} (episodes 0..N-1 in order)"),
                });
            }
            let length = index("length")?;
            let chunk = index(CHUNK_COLUMN)?;
            let file = index(FILE_COLUMN)?;
            let from = index(FROM_COLUMN)?;
            let to = index(TO_COLUMN)?;
            let tasks = match map.get("tasks") {
                Some(Value::Array(items)) => items
                    .iter()
                    .map(|t| t.as_str().map(str::to_owned))
                    .collect::<Option<Vec<_>>>(),
                Some(Value::String(task)) => Some(vec![task.clone()]),
                _ => None,
            }
            .ok_or_else(|| invalid("tasks", map.get("tasks"), "must be a list of strings"))?;
            let success = match map.get("success") {
                None | Some(Value::Null) => None,
                Some(Value::Bool(b)) => Some(*b),
                Some(other) => {
                    return Err(invalid("success", Some(other), "must be a boolean or null"));
                }
            };
            let mut extra = Map::new();
            let mut stats: BTreeMap<String, Map<String, Value>> = BTreeMap::new();
            for (key, value) in map {
                if let Some(rest) = key.strip_prefix("stats/") {
                    if let Some((feature, stat)) = rest.rsplit_once('/') {
                        stats
                            .entry(feature.to_owned())
                            .or_default()
                            .insert(stat.to_owned(), value);
                    }
                    continue;
                }
                let located = matches!(
                    key.as_str(),
                    "episode_index"
                        | "tasks"
                        | "length"
                        | "success"
                        | CHUNK_COLUMN
                        | FILE_COLUMN
                        | FROM_COLUMN
                        | TO_COLUMN
                );
                // `LeRobot`'s own bookkeeping (where this row and the episode's videos are) is not the episode's.
                if located || key.starts_with("meta/episodes/") || key.starts_with("videos/") {
                    continue;
                }
                if !value.is_null() {
                    extra.insert(key, value);
                }
            }
            let stats = stats
                .into_iter()
                .filter_map(|(feature, s)| {
                    FeatureStats::from_json(&Value::Object(s)).map(|s| (feature, s))
                })
                .collect();
            file_start
                .entry((chunk, file))
                .and_modify(|start| *start = (*start).min(from))
                .or_insert(from);
            files.push((chunk, file));
            table.episodes.push(EpisodeMeta {
                episode_index,
                tasks,
                length,
                success,
                extra,
            });
            table.global_rows.push(from..to);
            table.stats.push(EpisodeStats {
                episode_index,
                stats,
            });
            table.sources.push((path.clone(), row));
        }
    }
    for (i, &(chunk, file)) in files.iter().enumerate() {
        let rel_path = format_path_template(
            &info.data_path,
            &[("chunk_index", chunk), ("file_index", file)],
        )
        .map_err(|reason| DataError::Invalid {
            path: info_path.to_owned(),
            field: "key `data_path`".to_owned(),
            value: format!("{:?}", info.data_path),
            reason: format!("{reason} (v3.0 templates use {{chunk_index}} and {{file_index}})"),
        })?;
        let start = table.global_rows[i].start - file_start[&(chunk, file)];
        let rows = Some(start..start + table.episodes[i].length);
        table.locations.push(Location { rel_path, rows });
    }
    Ok(table)
}

/// Reads `meta/tasks.parquet`: `task_index` and the task text (the pandas index `__index_level_0__`, or a
/// column `task`), in file order (`LeRobot` looks tasks up by position).
///
/// # Errors
/// [`DataError::MissingFile`], [`DataError::Parquet`]; [`DataError::Invalid`] naming the row and column of a
/// missing or ill-typed value.
pub(crate) fn read_tasks(path: &Path) -> Result<Vec<TaskMeta>> {
    let rows = read_rows(path)?;
    let mut tasks = Vec::with_capacity(rows.len());
    for (row, map) in rows.iter().enumerate() {
        let invalid = |column: &str, reason: &str| DataError::Invalid {
            path: path.to_owned(),
            field: format!("row {row} column `{column}`"),
            value: map
                .get(column)
                .map_or_else(|| "missing".to_owned(), Value::to_string),
            reason: reason.to_owned(),
        };
        let task_index = as_index(map.get("task_index"))
            .ok_or_else(|| invalid("task_index", "must be a non-negative integer"))?;
        let column = ["task", PANDAS_INDEX_COLUMN]
            .into_iter()
            .find(|c| map.contains_key(*c))
            .unwrap_or(PANDAS_INDEX_COLUMN);
        let task = map
            .get(column)
            .and_then(Value::as_str)
            .ok_or_else(|| invalid(column, "must be the task text"))?
            .to_owned();
        tasks.push(TaskMeta { task_index, task });
    }
    Ok(tasks)
}

/// Reads `meta/stats.json` (`None` if absent): statistics over the dataset by feature; entries that are not
/// numeric statistics (e.g. an image's, if unreadable) are left out.
///
/// # Errors
/// [`DataError::Json`], [`DataError::Io`]; [`DataError::Invalid`] if the file is not a JSON object.
pub(crate) fn read_dataset_stats(path: &Path) -> Result<Option<BTreeMap<String, FeatureStats>>> {
    if !path.exists() {
        return Ok(None);
    }
    let value: Value = crate::reader::read_json(path)?;
    let object = value.as_object().ok_or_else(|| DataError::Invalid {
        path: path.to_owned(),
        field: "top level".to_owned(),
        value: value.to_string().chars().take(40).collect(),
        reason: "must be an object of feature statistics".to_owned(),
    })?;
    Ok(Some(
        object
            .iter()
            .filter_map(|(name, s)| FeatureStats::from_json(s).map(|s| (name.clone(), s)))
            .collect(),
    ))
}

/// What [`write`] needs of the writer.
pub(crate) struct WriteInput<'a> {
    /// The staging directory (the dataset-to-be).
    pub staging: &'a Path,
    /// Each episode's staged parquet file (one per episode, v2.1-style), in order.
    pub staged: Vec<PathBuf>,
    /// Each episode's metadata and statistics (JSON, as journaled).
    pub episodes: Vec<(&'a EpisodeMeta, &'a Map<String, Value>)>,
    /// The tasks, in order of `task_index`.
    pub tasks: &'a [String],
    /// All features, defaults included.
    pub features: &'a BTreeMap<String, FeatureSpec>,
    /// `meta/info.json` as the writer fills it (totals, fps, features); the v3.0 keys are set here.
    pub info: Info,
    /// Data files per chunk directory.
    pub chunks_size: usize,
    /// The cap of a data file, in MiB.
    pub data_files_size_in_mb: f64,
}

/// Writes the v3.0 files into the staging directory: packs the staged episodes into size-capped data files
/// (one row group per episode), then `meta/episodes/chunk-000/file-000.parquet`, `meta/tasks.parquet`,
/// `meta/stats.json` and `meta/info.json`. Leftovers of an interrupted earlier call are replaced.
///
/// # Errors
/// [`DataError::Io`], [`DataError::Parquet`] / [`DataError::ParquetWrite`], [`DataError::Arrow`].
pub(crate) fn write(input: WriteInput<'_>) -> Result<()> {
    let staging = input.staging;
    // Leftovers of an interrupted earlier `finish`; other files in meta/ (e.g. a run's `vigil_run.json`) stay.
    for dir in ["data", EPISODES_DIR] {
        let path = staging.join(dir);
        if path.exists() {
            fs::remove_dir_all(&path).map_err(|e| DataError::io(&path, e))?;
        }
    }
    fsutil::create_dir_all(&staging.join("meta"))?;
    let cap_bytes = (input.data_files_size_in_mb * 1024.0 * 1024.0).max(1.0) as u64;
    let files_per_chunk = input.chunks_size.max(1);

    // Pack the episodes into data files.
    let mut current: Option<ParquetFileWriter> = None;
    let (mut chunk, mut file) = (0_usize, 0_usize);
    let mut locations: Vec<(usize, usize, usize, usize)> = Vec::with_capacity(input.staged.len());
    let mut global = 0_usize;
    for (staged, (meta, _)) in input.staged.iter().zip(&input.episodes) {
        let (schema, batches) = read_parquet(staged)?;
        let staged_bytes = fs::metadata(staged)
            .map_err(|e| DataError::io(staged, e))?
            .len();
        if let Some(writer) = &current
            && writer.bytes_written() as u64 + staged_bytes >= cap_bytes
        {
            current.take().map(ParquetFileWriter::finish).transpose()?;
            if file + 1 == files_per_chunk {
                chunk += 1;
                file = 0;
            } else {
                file += 1;
            }
        }
        if current.is_none() {
            let rel = format_path_template(
                DATA_PATH_V30,
                &[("chunk_index", chunk), ("file_index", file)],
            )
            .map_err(|reason| DataError::Spec {
                feature: "data_path".to_owned(),
                reason,
            })?;
            let path = staging.join(rel);
            if let Some(parent) = path.parent() {
                fsutil::create_dir_all(parent)?;
            }
            current = Some(ParquetFileWriter::create(&path, schema)?);
        }
        if let Some(writer) = &mut current {
            writer.write_row_group(&batches)?;
        }
        locations.push((chunk, file, global, global + meta.length));
        global += meta.length;
    }
    if let Some(writer) = current {
        writer.finish()?;
    }

    let feature_stats = episode_feature_stats(&input);
    write_episode_table(staging, &input, &locations, &feature_stats)?;
    write_tasks(&staging.join(TASKS_PARQUET_PATH), input.tasks)?;
    write_atomic(
        &staging.join(STATS_JSON_PATH),
        &crate::writer::to_pretty_json_bytes(&dataset_stats_json(&feature_stats)),
    )?;
    let mut info = input.info;
    crate::spec::Version::V3_0
        .as_str()
        .clone_into(&mut info.codebase_version);
    info.total_videos = None;
    info.total_chunks = None;
    info.chunks_size = files_per_chunk;
    DATA_PATH_V30.clone_into(&mut info.data_path);
    info.video_path = None;
    info.extra.insert(
        "data_files_size_in_mb".to_owned(),
        number(input.data_files_size_in_mb),
    );
    info.extra.insert(
        "video_files_size_in_mb".to_owned(),
        number(DEFAULT_VIDEO_FILE_SIZE_IN_MB),
    );
    write_atomic(
        &staging.join(crate::INFO_PATH),
        &crate::writer::to_pretty_json_bytes(&info),
    )
}

/// A JSON number, integral when the value is (`100`, not `100.0`, as `LeRobot` writes).
fn number(v: f64) -> Value {
    if v.fract() == 0.0 && v.abs() < 9.0e15 {
        Value::from(v as i64)
    } else {
        serde_json::Number::from_f64(v).map_or(Value::Null, Value::Number)
    }
}

/// The statistics of one feature in every episode, parsed once from the journaled JSON.
struct FeatureColumnStats<'a> {
    name: &'a str,
    /// The shape of each statistic ([`stats::stats_shape_v30`]).
    shape: Vec<usize>,
    /// One entry per episode.
    parts: Vec<FeatureStats>,
}

/// The features that every episode has statistics of (of the v3.0 shape), with those statistics.
fn episode_feature_stats<'a>(input: &WriteInput<'a>) -> Vec<FeatureColumnStats<'a>> {
    let mut out = Vec::new();
    for (name, feature) in input.features {
        let shape = stats::stats_shape_v30(feature);
        let per_row = shape.iter().product::<usize>();
        let parts: Vec<FeatureStats> = input
            .episodes
            .iter()
            .filter_map(|(_, s)| s.get(name).and_then(FeatureStats::from_json))
            .filter(|p| p.mean.len() == per_row)
            .collect();
        if parts.len() == input.episodes.len() && !parts.is_empty() {
            out.push(FeatureColumnStats { name, shape, parts });
        }
    }
    out
}

/// `meta/stats.json`: each feature's statistics aggregated over the episodes, as `LeRobot` aggregates them.
fn dataset_stats_json(features: &[FeatureColumnStats<'_>]) -> Value {
    let mut out = Map::new();
    for f in features {
        let refs: Vec<&FeatureStats> = f.parts.iter().collect();
        if let Some(all) = stats::aggregate(&refs) {
            out.insert(f.name.to_owned(), all.to_json(&f.shape));
        }
    }
    Value::Object(out)
}

/// A list column of `per_row` values per row (nested to `shape` if it has 2 or more dimensions).
fn list_column(leaf: ArrayRef, shape: &[usize]) -> Result<ArrayRef> {
    let mut array = leaf;
    let dims: Vec<usize> = if shape.is_empty() {
        vec![1]
    } else {
        shape.to_vec()
    };
    for &dim in dims.iter().rev() {
        let size = i32::try_from(dim).map_err(|_| DataError::Spec {
            feature: "stats".to_owned(),
            reason: format!("list size {dim} exceeds i32"),
        })?;
        let item = Arc::new(Field::new("item", array.data_type().clone(), true));
        array = Arc::new(
            FixedSizeListArray::try_new(item, size, array, None).map_err(|source| {
                DataError::Arrow {
                    path: PathBuf::from(EPISODES_FILE),
                    column: "stats".to_owned(),
                    source,
                }
            })?,
        );
    }
    Ok(array)
}

/// The type of an extra episode field over all episodes.
enum ExtraKind {
    Bool,
    Int,
    Float,
    Text,
    /// Objects, arrays or mixed types: stored as JSON text, listed in the `vigil` schema metadata.
    Json,
}

fn extra_kind<'a>(values: impl Iterator<Item = &'a Value>) -> ExtraKind {
    let (mut bools, mut ints, mut floats, mut texts, mut others) = (0, 0, 0, 0, 0);
    for value in values {
        match value {
            Value::Null => {}
            Value::Bool(_) => bools += 1,
            Value::Number(n) if n.is_i64() => ints += 1,
            Value::Number(_) => floats += 1,
            Value::String(_) => texts += 1,
            Value::Array(_) | Value::Object(_) => others += 1,
        }
    }
    match (bools, ints, floats, texts, others) {
        (_, 0, 0, 0, 0) => ExtraKind::Bool,
        (0, _, 0, 0, 0) => ExtraKind::Int,
        (0, _, _, 0, 0) => ExtraKind::Float,
        (0, 0, 0, _, 0) => ExtraKind::Text,
        _ => ExtraKind::Json,
    }
}

fn write_episode_table(
    staging: &Path,
    input: &WriteInput<'_>,
    locations: &[(usize, usize, usize, usize)],
    feature_stats: &[FeatureColumnStats<'_>],
) -> Result<()> {
    let path = staging.join(
        format_path_template(EPISODES_FILE, &[("chunk_index", 0), ("file_index", 0)]).map_err(
            |reason| DataError::Spec {
                feature: "episodes path".to_owned(),
                reason,
            },
        )?,
    );
    let episodes = &input.episodes;
    let ints = |f: &dyn Fn(usize) -> usize| -> ArrayRef {
        Arc::new(Int64Array::from_iter_values(
            (0..episodes.len()).map(|i| i64::try_from(f(i)).unwrap_or(i64::MAX)),
        ))
    };
    let mut columns: Vec<(String, ArrayRef)> = Vec::new();
    columns.push((
        "episode_index".into(),
        ints(&|i| episodes[i].0.episode_index),
    ));
    let mut tasks = ListBuilder::new(StringBuilder::new());
    for (meta, _) in episodes {
        for task in &meta.tasks {
            tasks.values().append_value(task);
        }
        tasks.append(true);
    }
    columns.push(("tasks".into(), Arc::new(tasks.finish())));
    columns.push(("length".into(), ints(&|i| episodes[i].0.length)));
    columns.push((CHUNK_COLUMN.into(), ints(&|i| locations[i].0)));
    columns.push((FILE_COLUMN.into(), ints(&|i| locations[i].1)));
    columns.push((FROM_COLUMN.into(), ints(&|i| locations[i].2)));
    columns.push((TO_COLUMN.into(), ints(&|i| locations[i].3)));
    if episodes.iter().any(|(m, _)| m.success.is_some()) {
        columns.push((
            "success".into(),
            Arc::new(BooleanArray::from(
                episodes.iter().map(|(m, _)| m.success).collect::<Vec<_>>(),
            )),
        ));
    }

    // vigil's per-episode fields, one column each.
    let mut keys: Vec<&String> = Vec::new();
    for (meta, _) in episodes {
        for key in meta.extra.keys() {
            if !keys.contains(&key) {
                keys.push(key);
            }
        }
    }
    keys.sort();
    let mut json_columns = Vec::new();
    for key in keys {
        let values: Vec<Option<&Value>> = episodes
            .iter()
            .map(|(m, _)| m.extra.get(key).filter(|v| !v.is_null()))
            .collect();
        let array: ArrayRef = match extra_kind(values.iter().flatten().copied()) {
            ExtraKind::Bool => Arc::new(BooleanArray::from(
                values
                    .iter()
                    .map(|v| v.and_then(Value::as_bool))
                    .collect::<Vec<_>>(),
            )),
            ExtraKind::Int => Arc::new(Int64Array::from(
                values
                    .iter()
                    .map(|v| v.and_then(Value::as_i64))
                    .collect::<Vec<_>>(),
            )),
            ExtraKind::Float => Arc::new(Float64Array::from(
                values
                    .iter()
                    .map(|v| v.and_then(Value::as_f64))
                    .collect::<Vec<_>>(),
            )),
            ExtraKind::Text => Arc::new(StringArray::from(
                values
                    .iter()
                    .map(|v| v.and_then(Value::as_str))
                    .collect::<Vec<_>>(),
            )),
            ExtraKind::Json => {
                json_columns.push(key.clone());
                Arc::new(StringArray::from(
                    values
                        .iter()
                        .map(|v| v.map(Value::to_string))
                        .collect::<Vec<_>>(),
                ))
            }
        };
        columns.push((key.clone(), array));
    }

    // stats/<feature>/<stat>, for every feature all episodes have statistics of.
    for FeatureColumnStats { name, shape, parts } in feature_stats {
        let per_row = shape.iter().product::<usize>();
        let stat = |key: &str,
                    pick: &dyn Fn(&FeatureStats) -> Option<&Vec<f64>>|
         -> Result<Option<(String, ArrayRef)>> {
            let values: Option<Vec<f64>> = parts
                .iter()
                .map(|p| pick(p).filter(|v| v.len() == per_row).cloned())
                .collect::<Option<Vec<_>>>()
                .map(|v| v.concat());
            values
                .map(|values| {
                    let leaf: ArrayRef = Arc::new(Float64Array::from(values));
                    Ok((format!("stats/{name}/{key}"), list_column(leaf, shape)?))
                })
                .transpose()
        };
        columns.extend(stat("min", &|p| Some(&p.min))?);
        columns.extend(stat("max", &|p| Some(&p.max))?);
        columns.extend(stat("mean", &|p| Some(&p.mean))?);
        columns.extend(stat("std", &|p| Some(&p.std))?);
        let counts: ArrayRef = Arc::new(Int64Array::from_iter_values(
            parts
                .iter()
                .map(|p| i64::try_from(p.count).unwrap_or(i64::MAX)),
        ));
        columns.push((format!("stats/{name}/count"), list_column(counts, &[1])?));
        for (key, _) in stats::QUANTILES {
            columns.extend(stat(key, &|p| p.quantiles.get(key))?);
        }
    }
    columns.push(("meta/episodes/chunk_index".into(), ints(&|_| 0)));
    columns.push(("meta/episodes/file_index".into(), ints(&|_| 0)));

    let mut metadata = std::collections::HashMap::new();
    if !json_columns.is_empty() {
        metadata.insert(
            VIGIL_METADATA_KEY.to_owned(),
            json!({ "json_columns": json_columns }).to_string(),
        );
    }
    write_table(&path, columns, metadata)
}

/// `meta/tasks.parquet` as pandas writes `DataFrame({"task_index": ...}, index=tasks)`: the text is the index
/// column `__index_level_0__`, described by the `pandas` schema metadata so that `pd.read_parquet` restores it.
fn write_tasks(path: &Path, tasks: &[String]) -> Result<()> {
    let task_index: ArrayRef = Arc::new(Int64Array::from_iter_values(
        (0..tasks.len()).map(|i| i64::try_from(i).unwrap_or(i64::MAX)),
    ));
    let text: ArrayRef = Arc::new(StringArray::from_iter_values(tasks));
    let pandas = json!({
        "index_columns": [PANDAS_INDEX_COLUMN],
        "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode",
                            "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
             "numpy_type": "int64", "metadata": null},
            {"name": null, "field_name": PANDAS_INDEX_COLUMN, "pandas_type": "unicode",
             "numpy_type": "object", "metadata": null}
        ],
        "creator": {"library": "vigil", "version": env!("CARGO_PKG_VERSION")},
        "pandas_version": "2.2.3"
    });
    let metadata = [("pandas".to_owned(), pandas.to_string())]
        .into_iter()
        .collect();
    write_table(
        path,
        vec![
            ("task_index".to_owned(), task_index),
            (PANDAS_INDEX_COLUMN.to_owned(), text),
        ],
        metadata,
    )
}

fn write_table(
    path: &Path,
    columns: Vec<(String, ArrayRef)>,
    metadata: std::collections::HashMap<String, String>,
) -> Result<()> {
    let fields: Vec<Field> = columns
        .iter()
        .map(|(name, array)| Field::new(name, array.data_type().clone(), true))
        .collect();
    let schema = Arc::new(Schema::new(fields).with_metadata(metadata));
    let arrays = columns.into_iter().map(|(_, a)| a).collect();
    let batch =
        RecordBatch::try_new(schema.clone(), arrays).map_err(|source| DataError::Arrow {
            path: path.to_owned(),
            column: "*".to_owned(),
            source,
        })?;
    if let Some(parent) = path.parent() {
        fsutil::create_dir_all(parent)?;
    }
    let mut writer = ParquetFileWriter::create(path, schema)?;
    writer.write_row_group(&[batch])?;
    writer.finish()
}

/// The row count of every data file of the dataset, for validation: `(relative path, rows)` of the files that
/// episodes point to and that could be read (unreadable ones are reported when their episodes are read).
pub(crate) fn data_file_rows(root: &Path, locations: &[Location]) -> Vec<(String, usize)> {
    let mut seen: Vec<String> = Vec::new();
    let mut out = Vec::new();
    for location in locations {
        if seen.contains(&location.rel_path) {
            continue;
        }
        seen.push(location.rel_path.clone());
        if let Ok((_, _, rows)) =
            crate::arrow_io::read_parquet_rows(&root.join(&location.rel_path), Some(0..0))
        {
            out.push((location.rel_path.clone(), rows));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn extra_kinds_are_inferred_over_all_episodes() {
        let kind = |values: &[Value]| extra_kind(values.iter());
        assert!(matches!(kind(&[json!(true), json!(null)]), ExtraKind::Bool));
        assert!(matches!(kind(&[json!(1), json!(2)]), ExtraKind::Int));
        assert!(matches!(kind(&[json!(1), json!(2.5)]), ExtraKind::Float));
        assert!(matches!(kind(&[json!("a")]), ExtraKind::Text));
        assert!(matches!(kind(&[json!({"a": 1})]), ExtraKind::Json));
        assert!(matches!(kind(&[json!("a"), json!(1)]), ExtraKind::Json));
    }

    #[test]
    fn tasks_table_reads_back_in_order() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("tasks.parquet");
        write_tasks(&path, &["push".to_owned(), "pull".to_owned()]).unwrap();
        let tasks = read_tasks(&path).unwrap();
        assert_eq!(
            tasks,
            vec![
                TaskMeta {
                    task_index: 0,
                    task: "push".into()
                },
                TaskMeta {
                    task_index: 1,
                    task: "pull".into()
                },
            ]
        );
        let (schema, _) = read_parquet(&path).unwrap();
        assert!(schema.field_with_name(PANDAS_INDEX_COLUMN).is_ok());
        assert!(schema.metadata()["pandas"].contains(PANDAS_INDEX_COLUMN));
    }

    #[test]
    fn numbers_are_integral_when_whole() {
        assert_eq!(number(100.0), json!(100));
        assert_eq!(number(0.5), json!(0.5));
    }
}
