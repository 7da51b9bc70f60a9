//! [`convert`]: rewrites a dataset in another layout version ([`Version`]), offline and atomically.

use std::fs;
use std::path::{Path, PathBuf};

use crate::buffer::EpisodeBuffer;
use crate::error::{DataError, Result};
use crate::fsutil;
use crate::reader::Dataset;
use crate::spec::{DEFAULT_CHUNKS_SIZE, DEFAULT_FEATURES, DType, DatasetSpec, Version};
use crate::writer::{DatasetWriter, WriteOptions, staging_dir};
use crate::{EPISODES_PATH, INFO_PATH, STATS_PATH, TASKS_PATH, v30};

/// Options of [`convert`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConvertOptions {
    /// The layout to write.
    pub version: Version,
    /// Replace an existing dataset at the output directory.
    pub overwrite: bool,
    /// Continue an interrupted conversion (its staging directory `<output>.partial/`) after its last complete
    /// episode, instead of refusing to start.
    pub resume: bool,
    /// v3.0: the data file cap in MiB (`data_files_size_in_mb`).
    pub data_files_size_in_mb: f64,
}

impl Default for ConvertOptions {
    fn default() -> Self {
        let write = WriteOptions::default();
        Self {
            version: write.version,
            overwrite: false,
            resume: false,
            data_files_size_in_mb: write.data_files_size_in_mb,
        }
    }
}

/// What [`convert`] did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConvertReport {
    /// The converted dataset.
    pub output: PathBuf,
    /// The layout read.
    pub from: Version,
    /// The layout written.
    pub to: Version,
    /// Episodes in the output.
    pub episodes: usize,
    /// Episodes a resumed conversion found already written.
    pub resumed_episodes: usize,
    /// Frames in the output.
    pub frames: usize,
    /// Columns of the data files that `meta/info.json` does not declare, left out (by name).
    pub dropped_columns: Vec<String>,
}

/// The layout's own files in `meta/`; any other file there (e.g. `vigil_run.json`) is copied as is.
fn is_layout_file(rel: &str) -> bool {
    [
        INFO_PATH,
        EPISODES_PATH,
        TASKS_PATH,
        STATS_PATH,
        v30::TASKS_PARQUET_PATH,
        v30::STATS_JSON_PATH,
    ]
    .contains(&rel)
}

/// Reads the dataset at `input` (either layout) and writes it at `output` in `options.version`, episode by
/// episode through [`DatasetWriter`]: nothing appears at `output` until the whole dataset is written, and an
/// interrupted conversion is continued with `resume`. Values, tasks, per-episode fields, feature names and
/// other files of `meta/` (such as `vigil_run.json`) are kept; statistics are recomputed.
///
/// # Errors
/// Any error of [`Dataset::open`] / [`Dataset::read_episode`] on the input; [`DataError::Invalid`] for a
/// video feature or one of a dtype vigil cannot write, or an episode with more than one task;
/// [`DataError::Inconsistent`] when resuming a conversion of another dataset; the writer's errors.
pub fn convert(
    input: impl AsRef<Path>,
    output: impl AsRef<Path>,
    options: ConvertOptions,
) -> Result<ConvertReport> {
    let input = input.as_ref();
    let output = output.as_ref();
    let dataset = Dataset::open(input)?;
    let spec = spec_of(&dataset, &input.join(INFO_PATH))?;

    let mut writer = if options.resume && staging_dir(output)?.is_dir() {
        let writer = DatasetWriter::resume(output)?;
        if writer.spec() != &spec || writer.version() != options.version {
            return Err(DataError::Inconsistent {
                path: writer.staging_dir().to_owned(),
                field: "staged spec and version".to_owned(),
                found: format!("{} {:?}", writer.version(), writer.spec()),
                expected: format!("{} {spec:?} (from {})", options.version, input.display()),
            });
        }
        writer
    } else {
        DatasetWriter::create_with(
            output,
            spec,
            WriteOptions {
                overwrite: options.overwrite,
                version: options.version,
                data_files_size_in_mb: options.data_files_size_in_mb,
            },
        )?
    };
    let resumed_episodes = writer.num_episodes();
    let mut dropped_columns = Vec::new();
    for meta in &dataset.episodes()[resumed_episodes.min(dataset.num_episodes())..] {
        copy_episode(
            &dataset,
            meta.episode_index,
            &mut writer,
            &mut dropped_columns,
        )?;
    }
    copy_other_meta_files(input, writer.staging_dir())?;
    let (episodes, frames) = (writer.num_episodes(), writer.total_frames());
    let output = writer.finish()?;
    Ok(ConvertReport {
        output,
        from: dataset.version(),
        to: options.version,
        episodes,
        resumed_episodes,
        frames,
        dropped_columns,
    })
}

/// The spec a copy of `dataset` is written with: its fps, robot type and features (the default columns
/// left to the writer), in vigil's chunking.
///
/// # Errors
/// [`DataError::Invalid`] (naming `info_path`) for a video feature or one of a dtype vigil cannot write.
fn spec_of(dataset: &Dataset, info_path: &Path) -> Result<DatasetSpec> {
    let info = dataset.info();
    let mut spec = DatasetSpec::new(
        info.fps,
        info.robot_type
            .clone()
            .unwrap_or_else(|| "unknown".to_owned()),
    );
    spec.chunks_size = DEFAULT_CHUNKS_SIZE;
    for (name, feature) in &info.features {
        if DEFAULT_FEATURES.contains(&name.as_str()) {
            continue;
        }
        if matches!(feature.dtype, DType::Video | DType::Other(_)) {
            return Err(DataError::Invalid {
                path: info_path.to_owned(),
                field: format!("key `features.{name}.dtype`"),
                value: feature.dtype.to_string(),
                reason: "vigil converts float32/float64/int64/bool/string/image features only (it reads no videos)".to_owned(),
            });
        }
        spec.features.insert(name.clone(), feature.clone());
    }
    Ok(spec)
}

/// Adds episode `index` of `dataset` to `writer`: its values, task, success and other per-episode
/// fields; columns `meta/info.json` does not declare are left out and named in `dropped`.
fn copy_episode(
    dataset: &Dataset,
    index: usize,
    writer: &mut DatasetWriter,
    dropped: &mut Vec<String>,
) -> Result<()> {
    let info = dataset.info();
    let meta = &dataset.episodes()[index];
    let episode = dataset.read_episode(index)?;
    let [task] = meta.tasks.as_slice() else {
        return Err(DataError::Invalid {
            path: dataset.episode_path(index)?,
            field: format!("episode {index} tasks"),
            value: format!("{:?}", meta.tasks),
            reason: "vigil writes exactly one task per episode".to_owned(),
        });
    };
    let mut buffer = EpisodeBuffer::new(task.clone());
    buffer.success = meta.success;
    buffer.extra.clone_from(&meta.extra);
    for (name, column) in episode.columns() {
        if name != "timestamp" && DEFAULT_FEATURES.contains(&name.as_str()) {
            continue;
        }
        if !info.features.contains_key(name) {
            if !dropped.contains(name) {
                dropped.push(name.clone());
            }
            continue;
        }
        buffer.set(name.clone(), column.data().clone());
    }
    writer.add_episode(&buffer)?;
    Ok(())
}

/// Writes a new dataset at `output` from chosen episodes of one or more datasets of the same
/// features (`parts`: each dataset with the episode indices to take, in that order), atomically, in
/// `options.version`. Per-episode fields (success, quality, seed, ...) and the first part's other
/// `meta/` files are kept; `meta/vigil_subset.json` records where every episode came from.
///
/// # Errors
/// [`DataError::Invalid`] for an episode index out of range or parts whose features differ; the
/// reader's and writer's errors.
pub fn subset(
    parts: &[(&Path, &[usize])],
    output: impl AsRef<Path>,
    options: ConvertOptions,
) -> Result<ConvertReport> {
    let output = output.as_ref();
    let Some(&(first_dir, _)) = parts.first() else {
        return Err(DataError::Invalid {
            path: output.to_owned(),
            field: "parts".to_owned(),
            value: "none".to_owned(),
            reason: "a subset needs at least one source dataset".to_owned(),
        });
    };
    let datasets: Vec<Dataset> = parts
        .iter()
        .map(|(dir, _)| Dataset::open(dir))
        .collect::<Result<_>>()?;
    let info = datasets[0].info();
    let spec = spec_of(&datasets[0], &first_dir.join(INFO_PATH))?;
    let mut sources = Vec::new();
    for ((dir, indices), ds) in parts.iter().zip(&datasets) {
        if ds.info().features != info.features {
            return Err(DataError::Invalid {
                path: dir.join(INFO_PATH),
                field: "features".to_owned(),
                value: format!("{:?}", ds.info().features.keys().collect::<Vec<_>>()),
                reason: format!("differ from {}'s", first_dir.display()),
            });
        }
        for &i in *indices {
            if i >= ds.num_episodes() {
                return Err(DataError::Invalid {
                    path: dir.to_path_buf(),
                    field: "episode index".to_owned(),
                    value: i.to_string(),
                    reason: format!("the dataset has {} episodes", ds.num_episodes()),
                });
            }
            sources.push(
                serde_json::json!({"dataset": dir.display().to_string(), "episode_index": i}),
            );
        }
    }
    let mut writer = DatasetWriter::create_with(
        output,
        spec,
        WriteOptions {
            overwrite: options.overwrite,
            version: options.version,
            data_files_size_in_mb: options.data_files_size_in_mb,
        },
    )?;
    let mut dropped_columns = Vec::new();
    for ((_, indices), ds) in parts.iter().zip(&datasets) {
        for &i in *indices {
            copy_episode(ds, i, &mut writer, &mut dropped_columns)?;
        }
    }
    copy_other_meta_files(first_dir, writer.staging_dir())?;
    let record = serde_json::to_vec_pretty(&serde_json::json!({ "episodes": sources }))
        .expect("json serialises");
    fsutil::write_atomic(
        &writer.staging_dir().join("meta/vigil_subset.json"),
        &record,
    )?;
    let (episodes, frames) = (writer.num_episodes(), writer.total_frames());
    let output = writer.finish()?;
    Ok(ConvertReport {
        output,
        from: datasets[0].version(),
        to: options.version,
        episodes,
        resumed_episodes: 0,
        frames,
        dropped_columns,
    })
}

/// Copies the files of `input/meta/` that are not the layout's own (each atomically) into `staging/meta/`.
fn copy_other_meta_files(input: &Path, staging: &Path) -> Result<()> {
    let meta = input.join("meta");
    let Ok(entries) = fs::read_dir(&meta) else {
        return Ok(());
    };
    for entry in entries {
        let path = entry.map_err(|e| DataError::io(&meta, e))?.path();
        let Some(name) = path.file_name().and_then(|n| n.to_str()) else {
            continue;
        };
        if !path.is_file() || is_layout_file(&format!("meta/{name}")) {
            continue;
        }
        let bytes = fs::read(&path).map_err(|e| DataError::io(&path, e))?;
        fsutil::create_dir_all(&staging.join("meta"))?;
        fsutil::write_atomic(&staging.join("meta").join(name), &bytes)?;
    }
    Ok(())
}
