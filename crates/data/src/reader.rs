//! [`Dataset`]: opens a finished dataset (vigil's or `LeRobot`'s) and reads its episodes as typed columns.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

use arrow_array::RecordBatch;
use arrow_schema::{DataType, Field};
use serde::de::DeserializeOwned;
use serde_json::Value;

use crate::arrow_io::{DecodeError, Decoded, decode_column, read_parquet_rows};
use crate::buffer::ColumnData;
use crate::error::{DataError, Result};
use crate::fsutil;
use crate::spec::{
    DType, EpisodeMeta, EpisodeStats, FeatureSpec, FeatureStats, Info, TaskMeta, Version,
};
use crate::v30::{self, Location};
use crate::writer::staging_dir;
use crate::{EPISODES_PATH, INFO_PATH, STATS_PATH, TASKS_PATH};

/// A finished dataset: its metadata, and its episodes on demand.
///
/// ```
/// # fn main() -> Result<(), vigil_data::DataError> {
/// # let tmp = tempfile::tempdir().unwrap();
/// # let dir = tmp.path().join("ds");
/// # let spec = vigil_data::DatasetSpec::new(10, "r")
/// #     .with_feature("action", vigil_data::FeatureSpec::new(vigil_data::DType::Float32, [2]));
/// # let mut writer = vigil_data::DatasetWriter::create(&dir, spec)?;
/// # let mut ep = vigil_data::EpisodeBuffer::new("t");
/// # ep.set("action", vec![1.0_f32, 2.0]);
/// # writer.add_episode(&ep)?;
/// # writer.finish()?;
/// let dataset = vigil_data::Dataset::open(&dir)?;
/// for meta in dataset.episodes() {
///     let episode = dataset.read_episode(meta.episode_index)?;
///     let action = episode.f32_column("action")?; // flat, `episode.shape("action")` per frame
///     assert_eq!(action.len(), episode.len() * 2);
/// }
/// # Ok(())
/// # }
/// ```
#[derive(Debug, Clone)]
pub struct Dataset {
    root: PathBuf,
    info: Info,
    version: Version,
    episodes: Vec<EpisodeMeta>,
    locations: Vec<Location>,
    tasks: Vec<TaskMeta>,
    stats: Vec<EpisodeStats>,
    overall_stats: Option<BTreeMap<String, FeatureStats>>,
}

impl Dataset {
    /// Opens a dataset of either layout ([`Version`], from `codebase_version`):
    ///
    /// * v2.1: reads `meta/info.json`, `meta/episodes.jsonl`, `meta/tasks.jsonl` and, if present,
    ///   `meta/episodes_stats.jsonl`;
    /// * v3.0: reads `meta/info.json`, `meta/episodes/*/*.parquet`, `meta/tasks.parquet` and, if present,
    ///   `meta/stats.json`.
    ///
    /// Data files are read by [`Dataset::read_episode`].
    ///
    /// # Errors
    /// [`DataError::NotFinished`] if `dir` does not exist but its staging directory does;
    /// [`DataError::MissingFile`], [`DataError::Json`], [`DataError::Parquet`], [`DataError::Io`];
    /// [`DataError::Invalid`] for an unknown `codebase_version` or an ill-typed metadata value;
    /// [`DataError::Inconsistent`] if the episodes are not `0..N-1` in order.
    pub fn open(dir: impl AsRef<Path>) -> Result<Self> {
        let root = dir.as_ref().to_owned();
        check_root(&root)?;
        let info_path = root.join(INFO_PATH);
        let info: Info = read_json(&info_path)?;
        let version = info.version(&info_path)?;
        if version == Version::V3_0 {
            let table = v30::read_episode_table(&root, &info, &info_path)?;
            let tasks = v30::read_tasks(&root.join(v30::TASKS_PARQUET_PATH))?;
            let dataset_stats = v30::read_dataset_stats(&root.join(v30::STATS_JSON_PATH))?;
            return Ok(Self {
                root,
                info,
                version,
                episodes: table.episodes,
                locations: table.locations,
                tasks,
                stats: table.stats,
                overall_stats: dataset_stats,
            });
        }
        let episodes_path = root.join(EPISODES_PATH);
        let episodes: Vec<EpisodeMeta> = read_jsonl(&episodes_path)?;
        for (i, episode) in episodes.iter().enumerate() {
            if episode.episode_index != i {
                return Err(DataError::Inconsistent {
                    path: episodes_path,
                    field: format!("line {} key `episode_index`", i + 1),
                    found: episode.episode_index.to_string(),
                    expected: i.to_string(),
                });
            }
        }
        let tasks = read_jsonl(&root.join(TASKS_PATH))?;
        let stats_path = root.join(STATS_PATH);
        let stats = if stats_path.exists() {
            read_stats(&stats_path)?
        } else {
            Vec::new()
        };
        let locations = v21_locations(&info, &info_path, episodes.len())?;
        Ok(Self {
            root,
            info,
            version,
            episodes,
            locations,
            tasks,
            stats,
            overall_stats: None,
        })
    }

    /// The layout of the dataset.
    pub fn version(&self) -> Version {
        self.version
    }

    /// v3.0: `meta/stats.json`, the statistics over the whole dataset by feature (`None` in v2.1 datasets, or
    /// when the file is absent).
    pub fn dataset_stats(&self) -> Option<&BTreeMap<String, FeatureStats>> {
        self.overall_stats.as_ref()
    }

    /// The dataset directory.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// `meta/info.json`.
    pub fn info(&self) -> &Info {
        &self.info
    }

    /// The episodes' metadata (`meta/episodes.jsonl` in v2.1, `meta/episodes/*/*.parquet` in v3.0), indexed
    /// by episode.
    pub fn episodes(&self) -> &[EpisodeMeta] {
        &self.episodes
    }

    /// The tasks (`meta/tasks.jsonl` in v2.1, `meta/tasks.parquet` in v3.0).
    pub fn tasks(&self) -> &[TaskMeta] {
        &self.tasks
    }

    /// Each episode's statistics (`meta/episodes_stats.jsonl` in v2.1, empty if the file is absent as in
    /// `LeRobot` v2.0 datasets; the `stats/*` columns of the episode table in v3.0).
    pub fn stats(&self) -> &[EpisodeStats] {
        &self.stats
    }

    /// Number of episodes.
    pub fn num_episodes(&self) -> usize {
        self.episodes.len()
    }

    /// The path of the parquet file that holds episode `index` (in v3.0 shared with other episodes).
    ///
    /// # Errors
    /// [`DataError::UnknownEpisode`].
    pub fn episode_path(&self, index: usize) -> Result<PathBuf> {
        self.episode_meta(index)?;
        Ok(self.root.join(&self.locations[index].rel_path))
    }

    /// Reads episode `index`, checking each column against `meta/info.json`.
    ///
    /// # Errors
    /// [`DataError::UnknownEpisode`]; for the data file: [`DataError::MissingFile`], [`DataError::Parquet`],
    /// [`DataError::RowCount`], [`DataError::MissingColumn`], [`DataError::ColumnType`],
    /// [`DataError::ShapeMismatch`], [`DataError::NullValue`]. Values (NaN, index sequences) are not checked
    /// here; see [`crate::validate`].
    pub fn read_episode(&self, index: usize) -> Result<Episode> {
        let meta = self.episode_meta(index)?;
        let mut problems = Vec::new();
        let episode = load_episode(
            &self.root,
            &self.info,
            meta,
            &self.locations[index],
            &mut problems,
        );
        match (problems.into_iter().next(), episode) {
            (Some(problem), _) => Err(problem),
            (None, Some(episode)) => Ok(episode),
            (None, None) => Err(DataError::MissingFile {
                path: self.episode_path(index)?,
            }),
        }
    }

    fn episode_meta(&self, index: usize) -> Result<&EpisodeMeta> {
        self.episodes
            .get(index)
            .ok_or_else(|| DataError::UnknownEpisode {
                path: self.root.clone(),
                index,
                count: self.episodes.len(),
            })
    }
}

/// One column of an episode: flat row-major values and the per-frame shape.
#[derive(Debug, Clone, PartialEq)]
pub struct Column {
    shape: Vec<usize>,
    data: ColumnData,
}

impl Column {
    /// The per-frame shape (`[1]` for scalars). For images it is the declared `[h, w, c]`, while the data
    /// holds one PNG per frame; for strings the data holds one string per frame.
    pub fn shape(&self) -> &[usize] {
        &self.shape
    }

    /// The values.
    pub fn data(&self) -> &ColumnData {
        &self.data
    }
}

/// One episode read from its parquet file.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    index: usize,
    len: usize,
    first_row: usize,
    path: PathBuf,
    columns: BTreeMap<String, Column>,
    skipped: BTreeMap<String, String>,
}

macro_rules! accessor {
    ($(#[$doc:meta])* $name:ident, $variant:ident, $t:ty, $dtype:literal) => {
        $(#[$doc])*
        ///
        /// # Errors
        /// [`DataError::Column`] if there is no such column or it holds another kind of values.
        pub fn $name(&self, name: &str) -> Result<&[$t]> {
            match self.columns.get(name).map(|c| &c.data) {
                Some(ColumnData::$variant(values)) => Ok(values),
                Some(other) => Err(self.column_error(name, format!("holds {} values, not {}", other.dtype_name(), $dtype))),
                None => Err(self.column_error(name, "no such column".to_owned())),
            }
        }
    };
}

impl Episode {
    /// The episode index.
    pub fn index(&self) -> usize {
        self.index
    }

    /// Number of frames (rows).
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the episode has no frames.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The parquet file it was read from.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The row of that file that holds the episode's first frame (0 in v2.1, where each episode has its
    /// own file). Row numbers in error messages are rows of the file.
    pub fn first_row(&self) -> usize {
        self.first_row
    }

    /// The column `name`.
    pub fn column(&self, name: &str) -> Option<&Column> {
        self.columns.get(name)
    }

    /// All decoded columns by name.
    pub fn columns(&self) -> &BTreeMap<String, Column> {
        &self.columns
    }

    /// The per-frame shape of column `name`.
    pub fn shape(&self, name: &str) -> Option<&[usize]> {
        self.columns.get(name).map(Column::shape)
    }

    /// Columns not declared in `meta/info.json` (or of an unknown dtype) whose arrow type vigil cannot
    /// decode, with that type; they are skipped rather than failing the read.
    pub fn skipped_columns(&self) -> &BTreeMap<String, String> {
        &self.skipped
    }

    accessor!(
        /// The `float32` column `name`, flat row-major (`len() * shape product` values).
        f32_column, F32, f32, "float32"
    );
    accessor!(
        /// The `float64` column `name`, flat row-major.
        f64_column, F64, f64, "float64"
    );
    accessor!(
        /// The `int64` column `name`, flat row-major.
        i64_column, I64, i64, "int64"
    );
    accessor!(
        /// The `bool` column `name`, flat row-major.
        bool_column, Bool, bool, "bool"
    );
    accessor!(
        /// The `string` column `name`, one string per frame.
        string_column, String, String, "string"
    );
    accessor!(
        /// The `image` column `name`: PNG bytes, one per frame.
        image_column, Image, Vec<u8>, "image"
    );

    fn column_error(&self, column: &str, reason: String) -> DataError {
        DataError::Column {
            path: self.path.clone(),
            column: column.to_owned(),
            reason,
        }
    }
}

/// Fails unless `root` is a directory; names the staging directory if only that exists.
pub(crate) fn check_root(root: &Path) -> Result<()> {
    match fs::metadata(root) {
        Ok(meta) if meta.is_dir() => Ok(()),
        Ok(_) => Err(DataError::Invalid {
            path: root.to_owned(),
            field: "dataset directory".to_owned(),
            value: format!("{:?}", root.display().to_string()),
            reason: "is not a directory".to_owned(),
        }),
        Err(e) => match staging_dir(root) {
            Ok(staging) if fsutil::exists(&staging) => Err(DataError::NotFinished {
                path: root.to_owned(),
                staging,
            }),
            _ => Err(DataError::io(root, e)),
        },
    }
}

/// Reads a JSON file.
pub(crate) fn read_json<T: DeserializeOwned>(path: &Path) -> Result<T> {
    let text = read_text(path)?;
    serde_json::from_str(&text).map_err(|source| DataError::Json {
        path: path.to_owned(),
        line: source.line(),
        source,
    })
}

/// Reads a JSON-lines file (blank lines are skipped).
pub(crate) fn read_jsonl<T: DeserializeOwned>(path: &Path) -> Result<Vec<T>> {
    let text = read_text(path)?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        out.push(
            serde_json::from_str(line).map_err(|source| DataError::Json {
                path: path.to_owned(),
                line: i + 1,
                source,
            })?,
        );
    }
    Ok(out)
}

fn read_text(path: &Path) -> Result<String> {
    fs::read_to_string(path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => DataError::MissingFile {
            path: path.to_owned(),
        },
        _ => DataError::io(path, e),
    })
}

/// A JSON value as an index (a non-negative integer that fits `usize`), or `None`.
pub(crate) fn as_index(value: Option<&Value>) -> Option<usize> {
    value
        .and_then(Value::as_u64)
        .and_then(|v| usize::try_from(v).ok())
}

/// Reads `meta/episodes_stats.jsonl`; feature entries that are not numeric arrays are left out.
pub(crate) fn read_stats(path: &Path) -> Result<Vec<EpisodeStats>> {
    let lines: Vec<Value> = read_jsonl(path)?;
    let mut out = Vec::with_capacity(lines.len());
    for (i, line) in lines.iter().enumerate() {
        let invalid = |field: &str, reason: &str| DataError::Invalid {
            path: path.to_owned(),
            field: format!("line {} key `{field}`", i + 1),
            value: line
                .get(field)
                .map_or_else(|| "missing".to_owned(), Value::to_string),
            reason: reason.to_owned(),
        };
        let episode_index = as_index(line.get("episode_index"))
            .ok_or_else(|| invalid("episode_index", "must be a non-negative integer"))?;
        let stats = line
            .get("stats")
            .and_then(Value::as_object)
            .ok_or_else(|| invalid("stats", "must be an object"))?
            .iter()
            .filter_map(|(name, value)| FeatureStats::from_json(value).map(|s| (name.clone(), s)))
            .collect();
        out.push(EpisodeStats {
            episode_index,
            stats,
        });
    }
    Ok(out)
}

/// A human description of what `meta/info.json` declares, for type-mismatch messages.
fn describe(feature: &FeatureSpec) -> String {
    format!("dtype {} shape {:?}", feature.dtype, feature.shape)
}

/// Whether a decoded leaf type fits the declared dtype.
fn dtype_accepts(dtype: &DType, leaf: &DataType, data: &ColumnData) -> bool {
    match dtype {
        DType::Float32 => *leaf == DataType::Float32,
        DType::Float64 => *leaf == DataType::Float64,
        DType::Int64 => *leaf == DataType::Int64,
        DType::Bool => *leaf == DataType::Boolean,
        DType::String => matches!(
            leaf,
            DataType::Utf8 | DataType::LargeUtf8 | DataType::Utf8View
        ),
        DType::Image => matches!(data, ColumnData::Image(_)),
        DType::Video | DType::Other(_) => true,
    }
}

/// The list dimensions a declared feature must have in arrow (`None`: anything uniform).
fn expected_dims(feature: &FeatureSpec) -> Option<Vec<usize>> {
    match feature.dtype {
        DType::Image => Some(Vec::new()),
        DType::String => Some(vec![1]),
        DType::Other(_) | DType::Video => None,
        _ => Some(feature.normalized_shape()),
    }
}

/// The v2.1 location of each episode: its own file, all of it.
pub(crate) fn v21_locations(
    info: &Info,
    info_path: &Path,
    episodes: usize,
) -> Result<Vec<Location>> {
    (0..episodes)
        .map(|i| {
            Ok(Location {
                rel_path: info.episode_data_path(info_path, i)?,
                rows: None,
            })
        })
        .collect()
}

/// Reads and checks one episode's rows of its data file, pushing every structural problem to `problems`.
/// Returns the episode (with the columns that decoded) unless the file itself could not be read.
pub(crate) fn load_episode(
    root: &Path,
    info: &Info,
    meta: &EpisodeMeta,
    location: &Location,
    problems: &mut Vec<DataError>,
) -> Option<Episode> {
    let path = root.join(&location.rel_path);
    let (schema, batches, file_rows) = match read_parquet_rows(&path, location.rows.clone()) {
        Ok(read) => read,
        Err(e) => {
            problems.push(e);
            return None;
        }
    };
    let rows: usize = batches.iter().map(RecordBatch::num_rows).sum();
    let first_row = location.rows.as_ref().map_or(0, |r| r.start);
    match &location.rows {
        Some(range) if range.end > file_rows => problems.push(DataError::PastEnd {
            path: path.clone(),
            episode: meta.episode_index,
            rows: range.clone(),
            file_rows,
        }),
        _ if rows != meta.length => problems.push(DataError::RowCount {
            path: path.clone(),
            episode: meta.episode_index,
            expected: meta.length,
            found: rows,
        }),
        _ => {}
    }
    let mut columns = BTreeMap::new();
    let mut skipped = BTreeMap::new();
    for (index, field) in schema.fields().iter().enumerate() {
        let declared = info.features.get(field.name());
        match load_column(&path, field, index, &batches, declared, first_row) {
            Loaded::Column(column) => {
                columns.insert(field.name().clone(), column);
            }
            Loaded::Skipped(why) => {
                skipped.insert(field.name().clone(), why);
            }
            Loaded::Problem(problem) => problems.push(problem),
            Loaded::Ignored => {}
        }
    }
    for (name, feature) in &info.features {
        if feature.dtype != DType::Video && schema.field_with_name(name).is_err() {
            problems.push(DataError::MissingColumn {
                path: path.clone(),
                column: name.clone(),
            });
        }
    }
    Some(Episode {
        index: meta.episode_index,
        len: rows,
        first_row,
        path,
        columns,
        skipped,
    })
}

/// What became of one column of a data file.
enum Loaded {
    /// Decoded and consistent with `meta/info.json`.
    Column(Column),
    /// Not declared (or of an unknown dtype) and not decodable: the reason, kept for the caller.
    Skipped(String),
    /// Declared and not consistent with `meta/info.json`.
    Problem(DataError),
    /// A video feature's column (vigil does not read videos).
    Ignored,
}

/// Decodes column `index` (schema field `field`) over all batches and checks it against its declaration.
fn load_column(
    path: &Path,
    field: &Field,
    index: usize,
    batches: &[RecordBatch],
    declared: Option<&FeatureSpec>,
    first_row: usize,
) -> Loaded {
    let name = field.name();
    if declared.is_some_and(|f| f.dtype == DType::Video) {
        return Loaded::Ignored;
    }
    // Declared with a dtype vigil knows: mismatches are problems. Otherwise: read what can be read.
    let known = declared.filter(|f| !matches!(f.dtype, DType::Other(_)));
    let type_error = |feature: &FeatureSpec| {
        Loaded::Problem(DataError::ColumnType {
            path: path.to_owned(),
            column: name.clone(),
            expected: describe(feature),
            found: field.data_type().to_string(),
        })
    };
    let mut expected = declared.and_then(expected_dims);
    let mut decoded: Option<Decoded> = None;
    let mut row_offset = first_row;
    for batch in batches {
        let Some(array) = batch.columns().get(index) else {
            return Loaded::Skipped(format!(
                "{} (missing from a record batch)",
                field.data_type()
            ));
        };
        let part = match decode_column(array.as_ref(), expected.as_deref()) {
            Ok(part) => part,
            Err(e) => {
                return match (e, known) {
                    (DecodeError::Unsupported(_), Some(feature)) => type_error(feature),
                    (DecodeError::Unsupported(found), None) => Loaded::Skipped(found),
                    (DecodeError::Shape { row, found, .. }, Some(feature)) => {
                        Loaded::Problem(DataError::ShapeMismatch {
                            path: path.to_owned(),
                            column: name.clone(),
                            row: row + row_offset,
                            declared: feature.shape.clone(),
                            found,
                        })
                    }
                    (DecodeError::Shape { row, found, level }, None) => Loaded::Skipped(format!(
                        "{} (row {} has lists of length {found} at level {level}, unlike the rows before)",
                        field.data_type(),
                        row + row_offset
                    )),
                    (DecodeError::Null { row }, _) => Loaded::Problem(DataError::NullValue {
                        path: path.to_owned(),
                        column: name.clone(),
                        row: row + row_offset,
                    }),
                    (DecodeError::Corrupt(value), _) => Loaded::Problem(DataError::Invalid {
                        path: path.to_owned(),
                        field: format!("column `{name}`"),
                        value,
                        reason: "corrupt column".to_owned(),
                    }),
                };
            }
        };
        row_offset += batch.num_rows();
        match &mut decoded {
            None => {
                // Later batches must have the dimensions of the first.
                expected.get_or_insert_with(|| part.dims.clone());
                decoded = Some(part);
            }
            Some(so_far) => {
                if so_far.data.extend(part.data).is_err() {
                    return Loaded::Skipped(format!(
                        "{} (batches of different types)",
                        field.data_type()
                    ));
                }
            }
        }
    }
    // No batches (0 rows): decode an empty column of the schema's type.
    let decoded = decoded.or_else(|| {
        let empty = arrow_array::new_empty_array(field.data_type());
        decode_column(empty.as_ref(), expected.as_deref()).ok()
    });
    let Some(Decoded { data, dims, leaf }) = decoded else {
        return known.map_or_else(
            || Loaded::Skipped(field.data_type().to_string()),
            type_error,
        );
    };
    if let Some(feature) = known
        && !dtype_accepts(&feature.dtype, &leaf, &data)
    {
        return type_error(feature);
    }
    let shape = match known {
        Some(feature) if feature.dtype == DType::Image => feature.shape.clone(),
        Some(feature) => feature.normalized_shape(),
        None if dims.is_empty() => vec![1],
        None => dims,
    };
    Loaded::Column(Column { shape, data })
}
