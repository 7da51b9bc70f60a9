//! [`DatasetWriter`]: writes episodes into a staging directory and publishes the dataset atomically.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::{self, File, OpenOptions};
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::{ArrayRef, RecordBatch};
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};

use crate::arrow_io::{encode_column, schema_for, write_parquet_atomic};
use crate::buffer::{ColumnData, EpisodeBuffer};
use crate::error::{DataError, Result, element_label};
use crate::fsutil::{self, write_atomic};
use crate::spec::{
    DEFAULT_DATA_PATH, DEFAULT_FEATURES, DType, DatasetSpec, EpisodeMeta, FeatureSpec, Info,
    RESERVED_EPISODE_KEYS, TaskMeta, Version,
};
use crate::stats;
use crate::v30::{self, DEFAULT_DATA_FILE_SIZE_IN_MB};
use crate::{EPISODES_PATH, INFO_PATH, STATS_PATH, TASKS_PATH};

/// Suffix of the staging directory.
const STAGING_SUFFIX: &str = ".partial";
/// Suffix an overwritten dataset is moved to until the new one is in place.
const REPLACED_SUFFIX: &str = ".replaced";
/// The writer's own files inside the staging directory.
const VIGIL_DIR: &str = ".vigil";
const MANIFEST: &str = ".vigil/manifest.json";
const JOURNAL: &str = ".vigil/journal.jsonl";
/// Version of the staging manifest and journal format.
const STAGING_FORMAT: u32 = 1;

/// Options of [`DatasetWriter::create_with`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WriteOptions {
    /// Replace an existing dataset at the final directory (atomically, at `finish`), and discard a stale
    /// staging directory at `create`. Default `false`: both are errors.
    pub overwrite: bool,
    /// The layout to write. Default [`Version::V3_0`], what `LeRobot` 0.4 and later read.
    pub version: Version,
    /// v3.0: a new data file is started when the current one would pass this size (MiB; `LeRobot`'s
    /// `data_files_size_in_mb`, default [`DEFAULT_DATA_FILE_SIZE_IN_MB`] = 100).
    pub data_files_size_in_mb: f64,
}

impl Default for WriteOptions {
    fn default() -> Self {
        Self {
            overwrite: false,
            version: Version::default(),
            data_files_size_in_mb: DEFAULT_DATA_FILE_SIZE_IN_MB,
        }
    }
}

#[derive(Debug, Serialize, Deserialize)]
struct Manifest {
    format: u32,
    spec: DatasetSpec,
    overwrite: bool,
    /// Absent in manifests of writers from before v3.0 support, which wrote v2.1.
    #[serde(default = "legacy_version")]
    version: Version,
    #[serde(default = "default_file_size")]
    data_files_size_in_mb: f64,
}

fn legacy_version() -> Version {
    Version::V2_1
}

fn default_file_size() -> f64 {
    DEFAULT_DATA_FILE_SIZE_IN_MB
}

/// Where a v3.0 writer stages its episodes (one file each, v2.1-style) until `finish` packs them.
const STAGED_DIR: &str = ".vigil/staged";

#[derive(Debug, Serialize, Deserialize)]
struct JournalEntry {
    episode: EpisodeMeta,
    stats: Map<String, Value>,
}

/// Writes a dataset episode by episode, atomically.
///
/// # Protocol
///
/// * `create(dir)` claims the sibling staging directory `<dir>.partial/` (an atomic `mkdir`) and writes
///   `.vigil/manifest.json` (the spec) and an empty `.vigil/journal.jsonl` in it.
/// * `add_episode` writes `data/chunk-XXX/episode_XXXXXX.parquet` as `<file>.tmp`, fsyncs it, renames it into
///   place, then appends one line (the episode's `episodes.jsonl` entry and its statistics) to the journal
///   and fsyncs the journal. An episode is complete exactly when its journal line is.
/// * In v3.0 (the default) each episode is staged the same way under `.vigil/staged/`, and `finish` first packs
///   them into size-capped `data/chunk-XXX/file-XXX.parquet` files (one row group per episode), then writes the
///   episode table, `meta/tasks.parquet`, `meta/stats.json` and `meta/info.json` (see `docs/dataset-format.md`).
/// * In v2.1 `finish` writes `meta/info.json`, `meta/tasks.jsonl`, `meta/episodes.jsonl` and
///   `meta/episodes_stats.jsonl`. Either way it then renames the staging directory to `dir` and removes
///   `dir/.vigil`.
///   With `overwrite`, an existing `dir` is first renamed to `<dir>.replaced`, and deleted after the new one
///   is in place.
/// * `resume(dir)` reopens `<dir>.partial/`: it keeps the journaled episodes, drops a torn last journal line,
///   deletes parquet files that were renamed but never journaled and leftover `.tmp` files, and continues.
///
/// A writer that is dropped (or killed) before `finish` therefore never leaves anything at `dir`:
/// [`crate::Dataset::open`] on it fails with [`DataError::NotFinished`].
///
/// # Example
///
/// ```
/// use vigil_data::{DType, DatasetSpec, DatasetWriter, EpisodeBuffer, FeatureSpec};
///
/// let tmp = tempfile::tempdir().unwrap();
/// let dir = tmp.path().join("demos");
/// let spec = DatasetSpec::new(10, "pusht").with_feature("action", FeatureSpec::new(DType::Float32, [2]));
/// let mut writer = DatasetWriter::create(&dir, spec).unwrap();
/// let mut episode = EpisodeBuffer::new("push the T");
/// episode.set("action", vec![0.0_f32, 1.0, 2.0, 3.0]);
/// writer.add_episode(&episode).unwrap();
/// drop(writer); // killed before finish: nothing at `dir`, the staging dir remains
/// assert!(!dir.exists());
/// let mut writer = DatasetWriter::resume(&dir).unwrap();
/// assert_eq!(writer.num_episodes(), 1);
/// writer.add_episode(&episode).unwrap();
/// writer.finish().unwrap();
/// assert!(vigil_data::validate(&dir).unwrap().is_valid());
/// ```
#[derive(Debug)]
pub struct DatasetWriter {
    final_dir: PathBuf,
    staging: PathBuf,
    spec: DatasetSpec,
    features: BTreeMap<String, FeatureSpec>,
    overwrite: bool,
    version: Version,
    data_files_size_in_mb: f64,
    entries: Vec<JournalEntry>,
    tasks: Vec<String>,
    total_frames: usize,
    journal: File,
    journal_len: u64,
}

/// `<dir>.partial`, the staging directory of the dataset at `dir`.
///
/// # Errors
/// [`DataError::Invalid`] if `dir` has no final path component (e.g. `/` or `..`).
pub fn staging_dir(dir: &Path) -> Result<PathBuf> {
    sibling(dir, STAGING_SUFFIX)
}

fn sibling(dir: &Path, suffix: &str) -> Result<PathBuf> {
    let name = dir.file_name().ok_or_else(|| DataError::Invalid {
        path: dir.to_owned(),
        field: "dataset directory".to_owned(),
        value: format!("{:?}", dir.display().to_string()),
        reason: "needs a final path component to put the staging directory next to it".to_owned(),
    })?;
    let mut name = name.to_os_string();
    name.push(suffix);
    Ok(dir.with_file_name(name))
}

impl DatasetWriter {
    /// Starts a new dataset at `dir` (which must not exist yet).
    ///
    /// # Errors
    /// [`DataError::Spec`] for an invalid spec, [`DataError::AlreadyExists`] if `dir` exists,
    /// [`DataError::StagingExists`] if an unfinished dataset is staged for `dir`, [`DataError::Io`].
    pub fn create(dir: impl AsRef<Path>, spec: DatasetSpec) -> Result<Self> {
        Self::create_with(dir, spec, WriteOptions::default())
    }

    /// Starts a new dataset at `dir` with `options`.
    ///
    /// # Errors
    /// As [`DatasetWriter::create`]; with `overwrite` an existing `dir` or staging directory is not an error.
    pub fn create_with(
        dir: impl AsRef<Path>,
        spec: DatasetSpec,
        options: WriteOptions,
    ) -> Result<Self> {
        let final_dir = dir.as_ref().to_owned();
        let features = spec.resolved_features()?;
        let staging = staging_dir(&final_dir)?;
        if fsutil::exists(&final_dir) && !options.overwrite {
            return Err(DataError::AlreadyExists { path: final_dir });
        }
        if let Some(parent) = staging.parent()
            && !parent.as_os_str().is_empty()
        {
            fsutil::create_dir_all(parent)?;
        }
        if fsutil::exists(&staging) {
            if !options.overwrite {
                return Err(DataError::StagingExists { path: staging });
            }
            fs::remove_dir_all(&staging).map_err(|e| DataError::io(&staging, e))?;
        }
        // `create_dir` (not `_all`) fails if another writer claimed the directory meanwhile.
        fs::create_dir(&staging).map_err(|e| match e.kind() {
            std::io::ErrorKind::AlreadyExists => DataError::StagingExists {
                path: staging.clone(),
            },
            _ => DataError::io(&staging, e),
        })?;
        fsutil::create_dir_all(&staging.join(VIGIL_DIR))?;
        if !(options.data_files_size_in_mb.is_finite() && options.data_files_size_in_mb > 0.0) {
            return Err(DataError::Spec {
                feature: "data_files_size_in_mb".to_owned(),
                reason: format!(
                    "{} is not a positive size in MiB",
                    options.data_files_size_in_mb
                ),
            });
        }
        let manifest = Manifest {
            format: STAGING_FORMAT,
            spec: spec.clone(),
            overwrite: options.overwrite,
            version: options.version,
            data_files_size_in_mb: options.data_files_size_in_mb,
        };
        write_atomic(&staging.join(MANIFEST), &to_json_bytes(&manifest))?;
        let journal_path = staging.join(JOURNAL);
        let journal = File::create(&journal_path).map_err(|e| DataError::io(&journal_path, e))?;
        fsutil::sync_dir(&staging.join(VIGIL_DIR))?;
        Ok(Self {
            final_dir,
            staging,
            spec,
            features,
            overwrite: options.overwrite,
            version: options.version,
            data_files_size_in_mb: options.data_files_size_in_mb,
            entries: Vec::new(),
            tasks: Vec::new(),
            total_frames: 0,
            journal,
            journal_len: 0,
        })
    }

    /// Reopens the unfinished dataset staged for `dir` and continues after its last complete episode.
    ///
    /// # Errors
    /// [`DataError::NotStaged`] if there is no staging directory; [`DataError::Json`] or
    /// [`DataError::Inconsistent`] for a damaged journal (other than a torn last line, which is dropped);
    /// [`DataError::MissingFile`] if a journaled episode's parquet file is gone; [`DataError::Io`].
    pub fn resume(dir: impl AsRef<Path>) -> Result<Self> {
        let final_dir = dir.as_ref().to_owned();
        let staging = staging_dir(&final_dir)?;
        if !staging.is_dir() {
            return Err(DataError::NotStaged { path: staging });
        }
        let manifest_path = staging.join(MANIFEST);
        let manifest: Manifest = crate::reader::read_json(&manifest_path)?;
        if manifest.format != STAGING_FORMAT {
            return Err(DataError::Invalid {
                path: manifest_path,
                field: "key `format`".to_owned(),
                value: manifest.format.to_string(),
                reason: format!("this vigil reads staging format {STAGING_FORMAT}"),
            });
        }
        let features = manifest.spec.resolved_features()?;
        let journal_path = staging.join(JOURNAL);
        let text =
            fs::read_to_string(&journal_path).map_err(|e| DataError::io(&journal_path, e))?;
        let mut writer = Self {
            final_dir,
            staging,
            spec: manifest.spec,
            features,
            overwrite: manifest.overwrite,
            version: manifest.version,
            data_files_size_in_mb: manifest.data_files_size_in_mb,
            entries: Vec::new(),
            tasks: Vec::new(),
            total_frames: 0,
            journal: OpenOptions::new()
                .append(true)
                .open(&journal_path)
                .map_err(|e| DataError::io(&journal_path, e))?,
            journal_len: 0,
        };
        let lines: Vec<&str> = text.split_inclusive('\n').collect();
        let mut valid_len = 0_usize;
        for (i, line) in lines.iter().enumerate() {
            let is_last = i + 1 == lines.len();
            // A last line without its newline, or an unparsable last line, is an append torn by a crash.
            if is_last && !line.ends_with('\n') {
                break;
            }
            let entry = match serde_json::from_str::<JournalEntry>(line) {
                Ok(entry) => entry,
                Err(_) if is_last => break,
                Err(source) => {
                    return Err(DataError::Json {
                        path: journal_path,
                        line: i + 1,
                        source,
                    });
                }
            };
            let expected = writer.entries.len();
            if entry.episode.episode_index != expected {
                return Err(DataError::Inconsistent {
                    path: journal_path,
                    field: format!("line {} key `episode.episode_index`", i + 1),
                    found: entry.episode.episode_index.to_string(),
                    expected: expected.to_string(),
                });
            }
            let data = writer.staging.join(writer.data_path(expected)?);
            if !data.is_file() {
                return Err(DataError::MissingFile { path: data });
            }
            writer.record(entry);
            valid_len += line.len();
        }
        if valid_len < text.len() {
            writer
                .journal
                .set_len(valid_len as u64)
                .and_then(|()| writer.journal.sync_all())
                .map_err(|e| DataError::io(&journal_path, e))?;
        }
        writer.journal_len = valid_len as u64;
        writer.remove_orphans()?;
        Ok(writer)
    }

    /// The directory the dataset will have once finished.
    pub fn final_dir(&self) -> &Path {
        &self.final_dir
    }

    /// The staging directory being written.
    pub fn staging_dir(&self) -> &Path {
        &self.staging
    }

    /// The spec being written.
    pub fn spec(&self) -> &DatasetSpec {
        &self.spec
    }

    /// The layout being written.
    pub fn version(&self) -> Version {
        self.version
    }

    /// Complete episodes so far.
    pub fn num_episodes(&self) -> usize {
        self.entries.len()
    }

    /// Frames of the complete episodes so far.
    pub fn total_frames(&self) -> usize {
        self.total_frames
    }

    /// Writes one episode; returns its episode index.
    ///
    /// # Errors
    /// [`DataError::Episode`] if the buffer does not fit the spec (undeclared or missing column, wrong dtype,
    /// length not a multiple of the shape, columns with different frame counts, no frames, NaN/inf, bytes that
    /// are not PNG, a reserved `extra` key); [`DataError::Io`] / [`DataError::ParquetWrite`]. After an error
    /// the writer is unchanged and can go on.
    pub fn add_episode(&mut self, episode: &EpisodeBuffer) -> Result<usize> {
        let frames = self.check_episode(episode)?;
        let episode_index = self.entries.len();
        let task_index = self
            .tasks
            .iter()
            .position(|t| *t == episode.task)
            .unwrap_or(self.tasks.len());
        let generated = self.default_columns(episode, episode_index, task_index, frames)?;
        let rel = self.data_path(episode_index)?;
        let path = self.staging.join(&rel);

        let mut columns: Vec<(&str, &FeatureSpec, &ColumnData)> = Vec::new();
        for (name, feature) in &self.features {
            if !DEFAULT_FEATURES.contains(&name.as_str())
                && let Some(data) = episode.column(name)
            {
                columns.push((name, feature, data));
            }
        }
        for (name, data) in DEFAULT_FEATURES.iter().zip(&generated) {
            if let Some(feature) = self.features.get(*name) {
                columns.push((name, feature, data));
            }
        }

        let mut arrays: Vec<ArrayRef> = Vec::with_capacity(columns.len());
        let mut stats = Map::new();
        for &(name, feature, data) in &columns {
            arrays.push(
                encode_column(data, feature).map_err(|source| DataError::Arrow {
                    path: path.clone(),
                    column: name.to_owned(),
                    source,
                })?,
            );
            let per_frame = feature.values_per_frame().unwrap_or(1);
            let (computed, shape) = match self.version {
                Version::V2_1 => (stats::compute(data, per_frame), feature.normalized_shape()),
                Version::V3_0 => (
                    stats::compute_v30(data, feature),
                    stats::stats_shape_v30(feature),
                ),
            };
            if let Some(s) = computed {
                stats.insert(name.to_owned(), s.to_json(&shape));
            }
        }
        let schema = schema_for(
            columns
                .iter()
                .zip(&arrays)
                .map(|(&(name, feature, _), array)| (name, feature, array.data_type())),
        );
        let batch =
            RecordBatch::try_new(Arc::new(schema), arrays).map_err(|source| DataError::Arrow {
                path: path.clone(),
                column: "*".to_owned(),
                source,
            })?;
        if let Some(parent) = path.parent() {
            fsutil::create_dir_all(parent)?;
        }
        write_parquet_atomic(&path, &batch)?;

        let entry = JournalEntry {
            episode: EpisodeMeta {
                episode_index,
                tasks: vec![episode.task.clone()],
                length: frames,
                success: episode.success,
                extra: episode.extra.clone(),
            },
            stats,
        };
        self.append_journal(&entry)?;
        self.record(entry);
        Ok(episode_index)
    }

    /// Writes the metadata and publishes the dataset at its final directory; returns that directory.
    ///
    /// # Errors
    /// [`DataError::AlreadyExists`] if the final directory appeared meanwhile and `overwrite` is off (the
    /// staging directory is kept, so the work is not lost); [`DataError::Io`].
    pub fn finish(self) -> Result<PathBuf> {
        match self.version {
            Version::V2_1 => self.write_meta_v21()?,
            Version::V3_0 => self.write_v30()?,
        }
        fsutil::sync_dir(&self.staging)?;
        self.publish()
    }

    /// `meta/info.json` with the totals so far, in the v2.1 form.
    fn info_v21(&self) -> Info {
        let total_episodes = self.entries.len();
        Info {
            codebase_version: Version::V2_1.as_str().to_owned(),
            robot_type: Some(self.spec.robot_type.clone()),
            total_episodes,
            total_frames: self.total_frames,
            total_tasks: self.tasks.len(),
            total_videos: Some(0),
            total_chunks: Some(total_episodes.div_ceil(self.spec.chunks_size)),
            chunks_size: self.spec.chunks_size,
            fps: self.spec.fps,
            splits: [("train".to_owned(), format!("0:{total_episodes}"))]
                .into_iter()
                .collect(),
            data_path: DEFAULT_DATA_PATH.to_owned(),
            video_path: None,
            features: self.features.clone(),
            extra: Map::new(),
        }
    }

    /// Packs the staged episodes and writes the v3.0 metadata (see [`crate::v30`]).
    fn write_v30(&self) -> Result<()> {
        let staged = (0..self.entries.len())
            .map(|i| self.data_path(i).map(|p| self.staging.join(p)))
            .collect::<Result<Vec<_>>>()?;
        v30::write(v30::WriteInput {
            staging: &self.staging,
            staged,
            episodes: self
                .entries
                .iter()
                .map(|e| (&e.episode, &e.stats))
                .collect(),
            tasks: &self.tasks,
            features: &self.features,
            info: self.info_v21(),
            chunks_size: self.spec.chunks_size,
            data_files_size_in_mb: self.data_files_size_in_mb,
        })
    }

    /// Writes the four v2.1 `meta/` files.
    fn write_meta_v21(&self) -> Result<()> {
        let info = self.info_v21();
        let meta = self.staging.join("meta");
        fsutil::create_dir_all(&meta)?;
        write_atomic(&self.staging.join(INFO_PATH), &to_pretty_json_bytes(&info))?;
        let tasks: Vec<TaskMeta> = self
            .tasks
            .iter()
            .enumerate()
            .map(|(task_index, task)| TaskMeta {
                task_index,
                task: task.clone(),
            })
            .collect();
        write_atomic(&self.staging.join(TASKS_PATH), &to_jsonl_bytes(&tasks))?;
        let episodes: Vec<&EpisodeMeta> = self.entries.iter().map(|e| &e.episode).collect();
        write_atomic(
            &self.staging.join(EPISODES_PATH),
            &to_jsonl_bytes(&episodes),
        )?;
        let stats: Vec<Value> = self
            .entries
            .iter()
            .map(
                |e| serde_json::json!({"episode_index": e.episode.episode_index, "stats": e.stats}),
            )
            .collect();
        write_atomic(&self.staging.join(STATS_PATH), &to_jsonl_bytes(&stats))
    }

    /// Renames the staging directory to the final one (replacing an old dataset with `overwrite`) and
    /// removes the writer's own files.
    fn publish(self) -> Result<PathBuf> {
        if fsutil::exists(&self.final_dir) {
            if !self.overwrite {
                return Err(DataError::AlreadyExists {
                    path: self.final_dir,
                });
            }
            let replaced = sibling(&self.final_dir, REPLACED_SUFFIX)?;
            if fsutil::exists(&replaced) {
                fs::remove_dir_all(&replaced).map_err(|e| DataError::io(&replaced, e))?;
            }
            fsutil::rename_synced(&self.final_dir, &replaced)?;
            fsutil::rename_synced(&self.staging, &self.final_dir)?;
            fs::remove_dir_all(&replaced).map_err(|e| DataError::io(&replaced, e))?;
        } else {
            fsutil::rename_synced(&self.staging, &self.final_dir)?;
        }
        let vigil = self.final_dir.join(VIGIL_DIR);
        fs::remove_dir_all(&vigil).map_err(|e| DataError::io(&vigil, e))?;
        fsutil::sync_dir(&self.final_dir)?;
        Ok(self.final_dir)
    }

    /// The relative path of an episode's own parquet file: its final place in v2.1, its staged place in v3.0.
    fn data_path(&self, episode_index: usize) -> Result<PathBuf> {
        let chunk = episode_index / self.spec.chunks_size.max(1);
        let rel = crate::spec::format_path_template(
            DEFAULT_DATA_PATH,
            &[("episode_chunk", chunk), ("episode_index", episode_index)],
        )
        .map_err(|reason| DataError::Spec {
            feature: "data_path".to_owned(),
            reason,
        })?;
        Ok(self.staged_root().join(rel))
    }

    /// The directory under which episode files are written (relative to the staging directory).
    fn staged_root(&self) -> PathBuf {
        match self.version {
            Version::V2_1 => PathBuf::new(),
            Version::V3_0 => PathBuf::from(STAGED_DIR),
        }
    }

    /// Adds a journaled episode to the in-memory state.
    fn record(&mut self, entry: JournalEntry) {
        for task in &entry.episode.tasks {
            if !self.tasks.contains(task) {
                self.tasks.push(task.clone());
            }
        }
        self.total_frames += entry.episode.length;
        self.entries.push(entry);
    }

    /// Appends one journal line and syncs it; on failure cuts the journal back to its previous length.
    fn append_journal(&mut self, entry: &JournalEntry) -> Result<()> {
        let path = self.staging.join(JOURNAL);
        let mut line = to_json_bytes(entry);
        line.push(b'\n');
        let written = self
            .journal
            .write_all(&line)
            .and_then(|()| self.journal.sync_data());
        if let Err(e) = written {
            // Best effort: a torn line would be dropped by `resume` anyway.
            let _ = self.journal.set_len(self.journal_len);
            return Err(DataError::io(path, e));
        }
        self.journal_len += line.len() as u64;
        Ok(())
    }

    /// Deletes leftovers of a crash: `.tmp` files and parquet files of episodes that were never journaled.
    fn remove_orphans(&self) -> Result<()> {
        let expected: BTreeSet<PathBuf> = (0..self.entries.len())
            .map(|i| self.data_path(i).map(|p| self.staging.join(p)))
            .collect::<Result<_>>()?;
        let data = self.staging.join(self.staged_root()).join("data");
        let Ok(chunks) = fs::read_dir(&data) else {
            return Ok(());
        };
        for chunk in chunks.flatten() {
            let Ok(files) = fs::read_dir(chunk.path()) else {
                continue;
            };
            for file in files.flatten() {
                let path = file.path();
                let name = file.file_name().to_string_lossy().into_owned();
                let orphan = Path::new(&name).extension().is_some_and(|ext| ext == "tmp")
                    || (name.starts_with("episode_")
                        && name.ends_with(".parquet")
                        && !expected.contains(&path));
                if orphan {
                    fs::remove_file(&path).map_err(|e| DataError::io(&path, e))?;
                }
            }
        }
        for file in [MANIFEST, JOURNAL] {
            let tmp = fsutil::tmp_path(&self.staging.join(file));
            if tmp.exists() {
                fs::remove_file(&tmp).map_err(|e| DataError::io(&tmp, e))?;
            }
        }
        Ok(())
    }

    /// Checks a buffer against the spec; returns its number of frames.
    fn check_episode(&self, episode: &EpisodeBuffer) -> Result<usize> {
        let err = |field: &str, reason: String| DataError::Episode {
            field: field.to_owned(),
            reason,
        };
        for key in episode.extra.keys() {
            if RESERVED_EPISODE_KEYS.contains(&key.as_str()) {
                return Err(err(
                    key,
                    format!(
                        "extra key `{key}` is reserved (the writer fills it; use the typed field)"
                    ),
                ));
            }
        }
        for name in episode.columns().keys() {
            if name != "timestamp" && DEFAULT_FEATURES.contains(&name.as_str()) {
                return Err(err(
                    name,
                    "this default column is filled by the writer".to_owned(),
                ));
            }
            if !self.features.contains_key(name) {
                return Err(err(
                    name,
                    "column is not a feature of the dataset spec".to_owned(),
                ));
            }
        }
        let mut frames: Option<(usize, &str)> = None;
        for (name, feature) in &self.features {
            let Some(data) = episode.column(name) else {
                if DEFAULT_FEATURES.contains(&name.as_str()) {
                    continue;
                }
                return Err(err(
                    name,
                    "declared feature has no column in the episode".to_owned(),
                ));
            };
            if data.dtype_name() != feature.dtype.as_str() {
                return Err(err(
                    name,
                    format!(
                        "column holds {} values but the feature is {}",
                        data.dtype_name(),
                        feature.dtype
                    ),
                ));
            }
            let per_frame = feature.values_per_frame().unwrap_or(1).max(1);
            if data.len() % per_frame != 0 {
                return Err(err(
                    name,
                    format!(
                        "{} values is not a whole number of frames of shape {:?} ({per_frame} values each)",
                        data.len(),
                        feature.shape
                    ),
                ));
            }
            let n = data.len() / per_frame;
            match frames {
                Some((m, first)) if m != n => {
                    return Err(err(
                        name,
                        format!("column has {n} frames but column `{first}` has {m}"),
                    ));
                }
                Some(_) => {}
                None => frames = Some((n, name)),
            }
            check_values(name, data, feature)?;
        }
        match frames {
            None => Err(err(
                "*",
                "the episode has no columns, hence no frames".to_owned(),
            )),
            Some((0, first)) => Err(err(first, "the episode has 0 frames".to_owned())),
            Some((n, _)) => {
                i64::try_from(self.total_frames.saturating_add(n))
                    .map_err(|_| err("index", "global frame index overflows int64".to_owned()))?;
                Ok(n)
            }
        }
    }

    /// The default columns (`timestamp`, `frame_index`, `episode_index`, `index`, `task_index`) in
    /// [`DEFAULT_FEATURES`] order.
    fn default_columns(
        &self,
        episode: &EpisodeBuffer,
        episode_index: usize,
        task_index: usize,
        frames: usize,
    ) -> Result<[ColumnData; 5]> {
        let to_i64 = |v: usize, field: &str| {
            i64::try_from(v).map_err(|_| DataError::Episode {
                field: field.to_owned(),
                reason: format!("{v} does not fit int64"),
            })
        };
        let timestamp = match episode.column("timestamp") {
            Some(given) => given.clone(),
            None => ColumnData::F32(
                (0..frames)
                    .map(|j| (j as f64 / f64::from(self.spec.fps)) as f32)
                    .collect(),
            ),
        };
        let first = to_i64(self.total_frames, "index")?;
        let frame_index: Vec<i64> = (0..frames).map(|j| j as i64).collect();
        Ok([
            timestamp,
            ColumnData::I64(frame_index.clone()),
            ColumnData::I64(vec![to_i64(episode_index, "episode_index")?; frames]),
            ColumnData::I64(frame_index.iter().map(|j| first + j).collect()),
            ColumnData::I64(vec![to_i64(task_index, "task_index")?; frames]),
        ])
    }
}

/// Rejects NaN/inf floats and image bytes that are not PNG.
fn check_values(name: &str, data: &ColumnData, feature: &FeatureSpec) -> Result<()> {
    let per_frame = feature.values_per_frame().unwrap_or(1).max(1);
    let bad_float = |i: usize, v: f64| DataError::Episode {
        field: name.to_owned(),
        reason: format!(
            "row {}{} is {v}; non-finite values are not allowed",
            i / per_frame,
            element_label(i % per_frame, &feature.normalized_shape())
        ),
    };
    match data {
        ColumnData::F32(values) => {
            if let Some((i, v)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
                return Err(bad_float(i, f64::from(*v)));
            }
        }
        ColumnData::F64(values) => {
            if let Some((i, v)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
                return Err(bad_float(i, *v));
            }
        }
        ColumnData::Image(pngs) if feature.dtype == DType::Image => {
            const PNG_SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1a, b'\n'];
            if let Some((row, png)) = pngs
                .iter()
                .enumerate()
                .find(|(_, png)| !png.starts_with(&PNG_SIGNATURE))
            {
                let head: Vec<u8> = png.iter().copied().take(8).collect();
                return Err(DataError::Episode {
                    field: name.to_owned(),
                    reason: format!("row {row} is not PNG data (starts with {head:02x?})"),
                });
            }
        }
        _ => {}
    }
    Ok(())
}

fn to_json_bytes<T: Serialize>(value: &T) -> Vec<u8> {
    // Serialising these plain structs and JSON values cannot fail (string keys only).
    serde_json::to_vec(value).unwrap_or_default()
}

/// JSON with 4-space indentation and a final newline, as `LeRobot` writes `info.json`.
pub(crate) fn to_pretty_json_bytes<T: Serialize>(value: &T) -> Vec<u8> {
    let mut out = Vec::new();
    let formatter = serde_json::ser::PrettyFormatter::with_indent(b"    ");
    let mut serializer = serde_json::Serializer::with_formatter(&mut out, formatter);
    if value.serialize(&mut serializer).is_err() {
        return to_json_bytes(value);
    }
    out.push(b'\n');
    out
}

fn to_jsonl_bytes<T: Serialize>(values: &[T]) -> Vec<u8> {
    let mut out = Vec::new();
    for value in values {
        out.extend(to_json_bytes(value));
        out.push(b'\n');
    }
    out
}
