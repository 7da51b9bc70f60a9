//! The one error type of this crate.
//!
//! Every variant names the file it is about (`path`), the field inside it (a column of a parquet file, a key of
//! a JSON file) and the offending value, so that a message such as
//! `data/chunk-000/episode_000003.parquet: column `action` row 17 element 1 is NaN` can be printed as is.
//! [`crate::validate`] collects these errors as the problems of a dataset instead of stopping at the first one.

use std::path::{Path, PathBuf};

/// Result alias with [`DataError`] as the default error.
pub type Result<T, E = DataError> = std::result::Result<T, E>;

/// Everything that can go wrong while writing, reading or validating a dataset.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DataError {
    /// An I/O operation on `path` failed.
    #[error("{}", path.display())]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },

    /// A file that the layout requires does not exist.
    #[error("{}: required file is missing", path.display())]
    MissingFile {
        /// The missing file.
        path: PathBuf,
    },

    /// `path` is not a finished dataset, but an unfinished one is staged next to it.
    #[error(
        "{}: dataset was never finished (its writer stopped early); staging directory {} exists: resume or delete it",
        path.display(),
        staging.display()
    )]
    NotFinished {
        /// The final dataset directory that does not exist.
        path: PathBuf,
        /// The staging directory `<path>.partial`.
        staging: PathBuf,
    },

    /// A JSON or JSON-lines file could not be parsed.
    #[error("{}: line {line}: invalid JSON", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// 1-based line (always 1 for a plain JSON file).
        line: usize,
        /// The parser's error.
        #[source]
        source: serde_json::Error,
    },

    /// A data file is not a readable parquet file (truncated, or not parquet at all).
    #[error("{}: not a readable parquet file ({size} bytes)", path.display())]
    Parquet {
        /// The file.
        path: PathBuf,
        /// Its size in bytes.
        size: u64,
        /// The parquet reader's error.
        #[source]
        source: parquet::errors::ParquetError,
    },

    /// Writing a parquet file failed.
    #[error("{}: could not write parquet", path.display())]
    ParquetWrite {
        /// The file being written.
        path: PathBuf,
        /// The parquet writer's error.
        #[source]
        source: parquet::errors::ParquetError,
    },

    /// Building an arrow array failed.
    #[error("{}: column `{column}`", path.display())]
    Arrow {
        /// The file the column belongs to.
        path: PathBuf,
        /// The column.
        column: String,
        /// The arrow error.
        #[source]
        source: arrow_schema::ArrowError,
    },

    /// A feature declared in `meta/info.json` has no column in a data file.
    #[error("{}: column `{column}` declared in meta/info.json is missing", path.display())]
    MissingColumn {
        /// The data file.
        path: PathBuf,
        /// The missing column.
        column: String,
    },

    /// A column's arrow type does not match the dtype/shape declared in `meta/info.json`.
    #[error(
        "{}: column `{column}` has arrow type {found} but meta/info.json declares {expected}",
        path.display()
    )]
    ColumnType {
        /// The data file.
        path: PathBuf,
        /// The column.
        column: String,
        /// What `meta/info.json` declares, e.g. `dtype float32 shape [2]`.
        expected: String,
        /// The arrow type found in the file.
        found: String,
    },

    /// A row of a list column has a length that differs from the declared shape.
    #[error(
        "{}: column `{column}` row {row} has lists of length {found} but meta/info.json features.{column}.shape is {declared:?}",
        path.display()
    )]
    ShapeMismatch {
        /// The data file.
        path: PathBuf,
        /// The column.
        column: String,
        /// The row (frame) that differs first.
        row: usize,
        /// The declared shape.
        declared: Vec<usize>,
        /// The list length found at the level that differs.
        found: usize,
    },

    /// A data file's number of rows differs from the episode's `length`.
    #[error(
        "{}: file has {found} rows but meta/episodes.jsonl gives episode {episode} length {expected}",
        path.display()
    )]
    RowCount {
        /// The data file.
        path: PathBuf,
        /// The episode.
        episode: usize,
        /// `length` in `meta/episodes.jsonl`.
        expected: usize,
        /// The rows in the file.
        found: usize,
    },

    /// A v3.0 episode's rows (from `dataset_from_index` / `length` in the episode table) reach past the end of
    /// its data file.
    #[error(
        "{}: episode {episode} needs rows {}..{} of this file but it has {file_rows} rows",
        path.display(),
        rows.start,
        rows.end
    )]
    PastEnd {
        /// The data file.
        path: PathBuf,
        /// The episode.
        episode: usize,
        /// The rows of the file the episode table gives it.
        rows: std::ops::Range<usize>,
        /// The rows in the file.
        file_rows: usize,
    },

    /// A float value is NaN or infinite.
    #[error("{}: column `{column}` row {row}{element} is {value} ({count} non-finite value(s) in this column)", path.display())]
    NonFinite {
        /// The data file.
        path: PathBuf,
        /// The column.
        column: String,
        /// The first offending row (frame).
        row: usize,
        /// The element within the row, formatted as ` element 1` or ` element [0, 2, 1]` (empty for scalars).
        element: String,
        /// The offending value.
        value: f64,
        /// How many non-finite values the column has in total.
        count: usize,
    },

    /// A value is null where the format has no nulls.
    #[error("{}: column `{column}` row {row} is null", path.display())]
    NullValue {
        /// The data file.
        path: PathBuf,
        /// The column.
        column: String,
        /// The first null row (frame).
        row: usize,
    },

    /// A value disagrees with what the rest of the dataset implies (index gaps, totals, timestamps).
    #[error("{}: {field} is {found}, expected {expected}", path.display())]
    Inconsistent {
        /// The file.
        path: PathBuf,
        /// The field with its position, e.g. ``line 2 key `episode_index` `` or ``column `frame_index` row 4``.
        field: String,
        /// The value found.
        found: String,
        /// The value expected.
        expected: String,
    },

    /// A value is not acceptable for another reason.
    #[error("{}: {field} = {value}: {reason}", path.display())]
    Invalid {
        /// The file (or directory).
        path: PathBuf,
        /// The field, e.g. ``key `codebase_version` ``.
        field: String,
        /// The offending value.
        value: String,
        /// Why it is not acceptable.
        reason: String,
    },

    /// The final dataset directory already exists and overwriting was not asked for.
    #[error("{}: dataset already exists (use WriteOptions {{ overwrite: true }} to replace it)", path.display())]
    AlreadyExists {
        /// The existing directory.
        path: PathBuf,
    },

    /// `create` found the staging directory of an unfinished dataset.
    #[error("{}: an unfinished dataset is staged here; resume it or delete it", path.display())]
    StagingExists {
        /// The staging directory.
        path: PathBuf,
    },

    /// `resume` found no staging directory.
    #[error("{}: no staged dataset to resume", path.display())]
    NotStaged {
        /// The staging directory that does not exist.
        path: PathBuf,
    },

    /// A [`crate::DatasetSpec`] is not acceptable.
    #[error("dataset spec: feature `{feature}`: {reason}")]
    Spec {
        /// The feature.
        feature: String,
        /// Why.
        reason: String,
    },

    /// An [`crate::EpisodeBuffer`] does not fit the dataset's spec.
    #[error("episode buffer: `{field}`: {reason}")]
    Episode {
        /// The column or metadata key.
        field: String,
        /// Why, with the offending value.
        reason: String,
    },

    /// A column was requested with the wrong accessor or does not exist.
    #[error("{}: column `{column}`: {reason}", path.display())]
    Column {
        /// The data file.
        path: PathBuf,
        /// The column.
        column: String,
        /// Why, e.g. `holds float64 values, not float32`.
        reason: String,
    },

    /// An episode index beyond the dataset.
    #[error("{}: episode {index} does not exist (the dataset has {count} episodes)", path.display())]
    UnknownEpisode {
        /// The dataset directory.
        path: PathBuf,
        /// The requested episode.
        index: usize,
        /// The number of episodes.
        count: usize,
    },
}

impl DataError {
    /// The file or directory the error is about, where there is one.
    pub fn path(&self) -> Option<&Path> {
        match self {
            Self::Io { path, .. }
            | Self::MissingFile { path }
            | Self::NotFinished { path, .. }
            | Self::Json { path, .. }
            | Self::Parquet { path, .. }
            | Self::ParquetWrite { path, .. }
            | Self::Arrow { path, .. }
            | Self::MissingColumn { path, .. }
            | Self::ColumnType { path, .. }
            | Self::ShapeMismatch { path, .. }
            | Self::RowCount { path, .. }
            | Self::PastEnd { path, .. }
            | Self::NonFinite { path, .. }
            | Self::NullValue { path, .. }
            | Self::Inconsistent { path, .. }
            | Self::Invalid { path, .. }
            | Self::AlreadyExists { path }
            | Self::StagingExists { path }
            | Self::NotStaged { path }
            | Self::Column { path, .. }
            | Self::UnknownEpisode { path, .. } => Some(path),
            Self::Spec { .. } | Self::Episode { .. } => None,
        }
    }

    /// Wraps an I/O error with the path it happened on.
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }
}

/// ` element 1` for a 1-D feature, ` element [0, 2, 1]` for a multi-dimensional one, nothing for a scalar:
/// the position of flat element `index` within one row of per-frame `shape`.
pub(crate) fn element_label(index: usize, shape: &[usize]) -> String {
    match shape {
        [] | [1] => String::new(),
        [_] => format!(" element {index}"),
        _ => {
            let mut rest = index;
            let mut position = vec![0; shape.len()];
            for (slot, &dim) in position.iter_mut().zip(shape).rev() {
                let dim = dim.max(1);
                *slot = rest % dim;
                rest /= dim;
            }
            format!(" element {position:?}")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn element_labels_name_the_position_in_the_row() {
        assert_eq!(element_label(0, &[1]), "");
        assert_eq!(element_label(1, &[2]), " element 1");
        assert_eq!(element_label(5, &[2, 3, 2]), " element [0, 2, 1]");
    }
}
