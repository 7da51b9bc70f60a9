//! Column-oriented values: [`ColumnData`] and the [`EpisodeBuffer`] that a writer turns into one parquet file.

use std::collections::BTreeMap;

use serde_json::{Map, Value};

use crate::error::{DataError, Result};

/// The values of one column, flat in row-major order: `frames * values_per_frame` values (one PNG blob or one
/// string per frame for images and strings).
#[derive(Debug, Clone, PartialEq)]
pub enum ColumnData {
    /// `float32` values.
    F32(Vec<f32>),
    /// `float64` values.
    F64(Vec<f64>),
    /// `int64` values (narrower integer columns of foreign datasets are widened on read).
    I64(Vec<i64>),
    /// `bool` values.
    Bool(Vec<bool>),
    /// `string` values, one per frame.
    String(Vec<String>),
    /// `image` values: PNG bytes, one per frame.
    Image(Vec<Vec<u8>>),
}

impl ColumnData {
    /// Number of values (not frames).
    pub fn len(&self) -> usize {
        match self {
            Self::F32(v) => v.len(),
            Self::F64(v) => v.len(),
            Self::I64(v) => v.len(),
            Self::Bool(v) => v.len(),
            Self::String(v) => v.len(),
            Self::Image(v) => v.len(),
        }
    }

    /// Whether there are no values.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The dtype name of `meta/info.json` that these values belong to.
    pub fn dtype_name(&self) -> &'static str {
        match self {
            Self::F32(_) => "float32",
            Self::F64(_) => "float64",
            Self::I64(_) => "int64",
            Self::Bool(_) => "bool",
            Self::String(_) => "string",
            Self::Image(_) => "image",
        }
    }

    /// Appends `other`, which must hold the same kind of values; gives `other` back otherwise.
    pub(crate) fn extend(&mut self, other: Self) -> std::result::Result<(), Self> {
        match (self, other) {
            (Self::F32(a), Self::F32(b)) => a.extend(b),
            (Self::F64(a), Self::F64(b)) => a.extend(b),
            (Self::I64(a), Self::I64(b)) => a.extend(b),
            (Self::Bool(a), Self::Bool(b)) => a.extend(b),
            (Self::String(a), Self::String(b)) => a.extend(b),
            (Self::Image(a), Self::Image(b)) => a.extend(b),
            (_, other) => return Err(other),
        }
        Ok(())
    }
}

impl From<Vec<f32>> for ColumnData {
    fn from(values: Vec<f32>) -> Self {
        Self::F32(values)
    }
}

impl From<Vec<f64>> for ColumnData {
    fn from(values: Vec<f64>) -> Self {
        Self::F64(values)
    }
}

impl From<Vec<i64>> for ColumnData {
    fn from(values: Vec<i64>) -> Self {
        Self::I64(values)
    }
}

impl From<Vec<bool>> for ColumnData {
    fn from(values: Vec<bool>) -> Self {
        Self::Bool(values)
    }
}

impl From<Vec<String>> for ColumnData {
    fn from(values: Vec<String>) -> Self {
        Self::String(values)
    }
}

/// One episode waiting to be written: a value column per user feature, the task, and per-episode metadata.
///
/// Columns are flat and row-major: a feature of shape `[2]` over 10 frames holds 20 values. The default
/// features are filled by the writer (`timestamp` = `frame_index / fps` unless a `timestamp` column is set).
///
/// ```
/// use vigil_data::{ColumnData, EpisodeBuffer};
///
/// let mut episode = EpisodeBuffer::new("push the T onto the target");
/// episode.success = Some(true);
/// episode.extra.insert("seed".into(), 7.into());
/// for frame in 0..3 {
///     episode.append("action", vec![frame as f32, 0.5]).unwrap();
/// }
/// assert_eq!(episode.column("action"), Some(&ColumnData::F32(vec![0.0, 0.5, 1.0, 0.5, 2.0, 0.5])));
/// ```
#[derive(Debug, Clone, PartialEq, Default)]
pub struct EpisodeBuffer {
    /// The task text; written to `meta/tasks.jsonl` once per distinct text.
    pub task: String,
    /// Whether the episode succeeded; written as `"success"` in `meta/episodes.jsonl` when known.
    pub success: Option<bool>,
    /// Other per-episode fields for `meta/episodes.jsonl` (e.g. `variation`, `quality`, `seed`,
    /// `max_coverage`). Must not use the keys `episode_index`, `tasks`, `length`, `success`.
    pub extra: Map<String, Value>,
    columns: BTreeMap<String, ColumnData>,
}

impl EpisodeBuffer {
    /// An empty episode of `task`.
    pub fn new(task: impl Into<String>) -> Self {
        Self {
            task: task.into(),
            ..Self::default()
        }
    }

    /// Sets (replaces) the whole column `name`.
    pub fn set(&mut self, name: impl Into<String>, values: impl Into<ColumnData>) -> &mut Self {
        self.columns.insert(name.into(), values.into());
        self
    }

    /// Appends values (typically one frame's) to column `name`, creating it if needed.
    ///
    /// # Errors
    /// [`DataError::Episode`] if the column already holds another kind of values.
    pub fn append(&mut self, name: &str, values: impl Into<ColumnData>) -> Result<()> {
        let values = values.into();
        match self.columns.get_mut(name) {
            None => {
                self.columns.insert(name.to_owned(), values);
                Ok(())
            }
            Some(column) => {
                let held = column.dtype_name();
                column.extend(values).map_err(|given| DataError::Episode {
                    field: name.to_owned(),
                    reason: format!(
                        "column holds {held} values, cannot append {} values",
                        given.dtype_name()
                    ),
                })
            }
        }
    }

    /// The column `name`, if set.
    pub fn column(&self, name: &str) -> Option<&ColumnData> {
        self.columns.get(name)
    }

    /// All columns by name.
    pub fn columns(&self) -> &BTreeMap<String, ColumnData> {
        &self.columns
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn append_refuses_mixed_types_and_keeps_the_column() {
        let mut episode = EpisodeBuffer::new("t");
        episode.append("x", vec![1.0_f32]).unwrap();
        let err = episode.append("x", vec![1_i64]).unwrap_err().to_string();
        assert!(
            err.contains("`x`") && err.contains("float32") && err.contains("int64"),
            "{err}"
        );
        assert_eq!(episode.column("x"), Some(&ColumnData::F32(vec![1.0])));
        episode.set("x", vec![true, false]);
        assert_eq!(episode.column("x").map(ColumnData::len), Some(2));
    }
}
