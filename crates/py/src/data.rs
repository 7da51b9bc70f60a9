//! `vigil._vigil.DatasetReader`: a vigil / LeRobot dataset (v2.1 or v3.0 layout) read into numpy
//! arrays, under the pure-Python map-style `vigil.data.Dataset`.

use std::path::PathBuf;

use numpy::IntoPyArray;
use numpy::ndarray::{ArrayD, IxDyn};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyList};
use rayon::prelude::*;
use vigil_data::{ColumnData, Dataset, Episode};

use crate::error::{self, BindingError};

/// An opened dataset: its metadata, and its episodes read on request.
#[pyclass(name = "DatasetReader", module = "vigil._vigil", frozen)]
pub struct PyDatasetReader {
    inner: Dataset,
}

/// `[frames, *shape]`: numpy's shape for a column of `frames` rows.
fn full_shape(frames: usize, shape: &[usize]) -> Vec<usize> {
    std::iter::once(frames)
        .chain(shape.iter().copied())
        .collect()
}

/// One column as a numpy array `[frames, *shape]` (numeric and bool columns), a list of `str`
/// (strings) or a list of PNG `bytes` (images).
fn column_object<'py>(
    py: Python<'py>,
    name: &str,
    frames: usize,
    shape: &[usize],
    data: ColumnData,
) -> PyResult<Bound<'py, PyAny>> {
    let dims = IxDyn(&full_shape(frames, shape));
    let shape_err = |e: numpy::ndarray::ShapeError| {
        BindingError::argument(
            format!("column {name:?}"),
            format!("{frames} frames of shape {shape:?}: {e}"),
        )
    };
    Ok(match data {
        ColumnData::F32(v) => ArrayD::from_shape_vec(dims, v)
            .map_err(shape_err)?
            .into_pyarray(py)
            .into_any(),
        ColumnData::F64(v) => ArrayD::from_shape_vec(dims, v)
            .map_err(shape_err)?
            .into_pyarray(py)
            .into_any(),
        ColumnData::I64(v) => ArrayD::from_shape_vec(dims, v)
            .map_err(shape_err)?
            .into_pyarray(py)
            .into_any(),
        ColumnData::Bool(v) => ArrayD::from_shape_vec(dims, v)
            .map_err(shape_err)?
            .into_pyarray(py)
            .into_any(),
        ColumnData::String(v) => PyList::new(py, v)?.into_any(),
        ColumnData::Image(v) => {
            PyList::new(py, v.iter().map(|png| PyBytes::new(py, png)))?.into_any()
        }
    })
}

/// Appends `more` to `into` when both hold the same kind of values.
fn append(into: &mut ColumnData, more: &ColumnData) -> bool {
    match (into, more) {
        (ColumnData::F32(a), ColumnData::F32(b)) => a.extend_from_slice(b),
        (ColumnData::F64(a), ColumnData::F64(b)) => a.extend_from_slice(b),
        (ColumnData::I64(a), ColumnData::I64(b)) => a.extend_from_slice(b),
        (ColumnData::Bool(a), ColumnData::Bool(b)) => a.extend_from_slice(b),
        (ColumnData::String(a), ColumnData::String(b)) => a.extend_from_slice(b),
        (ColumnData::Image(a), ColumnData::Image(b)) => a.extend_from_slice(b),
        _ => return false,
    }
    true
}

impl PyDatasetReader {
    fn check_index(&self, index: usize) -> Result<(), BindingError> {
        let len = self.inner.num_episodes();
        if index < len {
            Ok(())
        } else {
            Err(BindingError::Index {
                what: "episode",
                index,
                len,
            })
        }
    }
}

#[pymethods]
impl PyDatasetReader {
    /// Opens the dataset at `path` (its metadata; episodes are read by `read_episode`).
    ///
    /// Raises `FileNotFoundError` / `OSError` when a file cannot be read, `ValueError` naming the file,
    /// field and value when the metadata is invalid.
    #[new]
    #[allow(clippy::needless_pass_by_value)] // PyO3 extracts arguments as owned values
    fn new(py: Python<'_>, path: PathBuf) -> PyResult<Self> {
        let inner = py
            .detach(|| Dataset::open(&path))
            .map_err(|e| error::data(&e))?;
        Ok(Self { inner })
    }

    /// The layout: `"v2.1"` or `"v3.0"`.
    #[getter]
    fn version(&self) -> &'static str {
        self.inner.version().as_str()
    }

    /// The number of episodes.
    #[getter]
    fn num_episodes(&self) -> usize {
        self.inner.num_episodes()
    }

    /// The dataset's root directory.
    #[getter]
    fn root(&self) -> PathBuf {
        self.inner.root().to_owned()
    }

    /// `meta/info.json` as JSON text (fps, features with dtype / shape / names, totals).
    fn info_json(&self) -> PyResult<String> {
        serde_json::to_string(self.inner.info())
            .map_err(|e| BindingError::argument("info", e).into())
    }

    /// The episodes' metadata (index, tasks, length, success and vigil's extra fields) as JSON text.
    fn episodes_json(&self) -> PyResult<String> {
        serde_json::to_string(self.inner.episodes())
            .map_err(|e| BindingError::argument("episodes", e).into())
    }

    /// The tasks as `(task_index, task)` pairs.
    fn tasks(&self) -> Vec<(usize, String)> {
        self.inner
            .tasks()
            .iter()
            .map(|t| (t.task_index, t.task.clone()))
            .collect()
    }

    /// Episode `index` as a dict from column name to a numpy array `[frames, *shape]` (numeric and
    /// bool columns; one copy of the decoded parquet column), a list of `str` or a list of PNG
    /// `bytes`.
    /// The GIL is released while the file is read.
    fn read_episode<'py>(&self, py: Python<'py>, index: usize) -> PyResult<Bound<'py, PyDict>> {
        self.check_index(index)?;
        let episode: Episode = py
            .detach(|| self.inner.read_episode(index))
            .map_err(|e| error::data(&e))?;
        let dict = PyDict::new(py);
        for (name, column) in episode.columns() {
            let object = column_object(
                py,
                name,
                episode.len(),
                column.shape(),
                column.data().clone(),
            )?;
            dict.set_item(name, object)?;
        }
        Ok(dict)
    }

    /// The columns `names` (all, when None) of every episode, concatenated in episode order: a dict as
    /// `read_episode`'s over all frames. Episodes are read in parallel with the GIL released.
    #[pyo3(signature = (names = None))]
    fn read_columns<'py>(
        &self,
        py: Python<'py>,
        names: Option<Vec<String>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let dataset = &self.inner;
        let episodes: Vec<Episode> = py
            .detach(|| {
                (0..dataset.num_episodes())
                    .into_par_iter()
                    .map(|i| dataset.read_episode(i))
                    .collect::<Result<_, _>>()
            })
            .map_err(|e| error::data(&e))?;
        let wanted: Vec<String> = match names {
            Some(names) => names,
            None => episodes
                .first()
                .map(|e| e.columns().keys().cloned().collect())
                .unwrap_or_default(),
        };
        let frames: usize = episodes.iter().map(Episode::len).sum();
        let dict = PyDict::new(py);
        for name in &wanted {
            let mut joined: Option<(ColumnData, Vec<usize>)> = None;
            for episode in &episodes {
                let column = episode.column(name).ok_or_else(|| {
                    BindingError::argument(
                        "names",
                        format!(
                            "episode {} has no column {name:?} (it has {:?})",
                            episode.index(),
                            episode.columns().keys().collect::<Vec<_>>()
                        ),
                    )
                })?;
                match &mut joined {
                    None => joined = Some((column.data().clone(), column.shape().to_vec())),
                    Some((data, shape)) => {
                        if shape.as_slice() != column.shape() || !append(data, column.data()) {
                            return Err(BindingError::argument(
                                "names",
                                format!(
                                    "column {name:?} of episode {} holds {} values of shape {:?}, \
                                     earlier episodes {} values of shape {shape:?}",
                                    episode.index(),
                                    column.data().dtype_name(),
                                    column.shape(),
                                    data.dtype_name()
                                ),
                            )
                            .into());
                        }
                    }
                }
            }
            if let Some((data, shape)) = joined {
                dict.set_item(name, column_object(py, name, frames, &shape, data)?)?;
            }
        }
        Ok(dict)
    }
}
