//! 2-D float32 arrays as `.npy` files (what numpy's `np.load` / `np.save` read and write), written
//! atomically (a temporary file, then a rename).

use std::path::Path;

use npyz::WriterBuilder as _;

use crate::error::{CurateError, Result};

/// A row-major `[rows, cols]` float32 matrix.
#[derive(Debug, Clone, PartialEq)]
pub struct Matrix {
    /// Rows.
    pub rows: usize,
    /// Columns.
    pub cols: usize,
    /// `rows * cols` values, row-major.
    pub data: Vec<f32>,
}

impl Matrix {
    /// A zero matrix.
    pub fn zeros(rows: usize, cols: usize) -> Self {
        Self {
            rows,
            cols,
            data: vec![0.0; rows * cols],
        }
    }

    /// Row `i`.
    pub fn row(&self, i: usize) -> &[f32] {
        &self.data[i * self.cols..(i + 1) * self.cols]
    }
}

/// Writes `m` to `path` as a C-order `<f4` `.npy` file, atomically.
///
/// # Errors
/// [`CurateError::Io`] naming the file.
pub fn write(path: &Path, m: &Matrix) -> Result<()> {
    write_shaped(path, &[m.rows, m.cols], &m.data)
}

/// Writes `data` (row-major) as a C-order `<f4` `.npy` array of `shape`, atomically.
///
/// # Errors
/// [`CurateError::Io`] naming the file.
///
/// # Panics
/// If `data` does not hold `shape`'s product of values (a programming error).
pub fn write_shaped(path: &Path, shape: &[usize], data: &[f32]) -> Result<()> {
    assert_eq!(shape.iter().product::<usize>(), data.len(), "npy shape");
    let shape: Vec<u64> = shape.iter().map(|&s| s as u64).collect();
    let mut bytes = Vec::with_capacity(128 + data.len() * 4);
    {
        let mut w = npyz::WriteOptions::new()
            .default_dtype()
            .shape(&shape)
            .writer(&mut bytes)
            .begin_nd()
            .map_err(|e| CurateError::io(path, e))?;
        w.extend(data.iter().copied())
            .map_err(|e| CurateError::io(path, e))?;
        w.finish().map_err(|e| CurateError::io(path, e))?;
    }
    vigil_core::fs::write_atomic(path, &bytes).map_err(|e| CurateError::io(path, e))
}

/// Writes a `[rows, cols]` int64 matrix (`values` row-major) as a C-order `<i8` `.npy` file,
/// atomically.
///
/// # Errors
/// [`CurateError::Io`] naming the file.
pub fn write_i64(path: &Path, rows: usize, cols: usize, values: &[i64]) -> Result<()> {
    let mut bytes = Vec::with_capacity(128 + values.len() * 8);
    {
        let mut w = npyz::WriteOptions::new()
            .default_dtype()
            .shape(&[rows as u64, cols as u64])
            .writer(&mut bytes)
            .begin_nd()
            .map_err(|e| CurateError::io(path, e))?;
        w.extend(values.iter().copied())
            .map_err(|e| CurateError::io(path, e))?;
        w.finish().map_err(|e| CurateError::io(path, e))?;
    }
    vigil_core::fs::write_atomic(path, &bytes).map_err(|e| CurateError::io(path, e))
}

/// Reads a 2-D float32 `.npy` file (a 1-D one as a single column). Float64 files are
/// converted; any other dtype, a Fortran-order file or another rank is an error naming the file.
///
/// # Errors
/// [`CurateError::Io`] or [`CurateError::Invalid`] naming the file and what is wrong.
pub fn read(path: &Path) -> Result<Matrix> {
    let bytes = std::fs::read(path).map_err(|e| CurateError::io(path, e))?;
    let file = npyz::NpyFile::new(&bytes[..]).map_err(|e| CurateError::Invalid {
        path: path.to_owned(),
        field: "header".into(),
        value: format!("{} bytes", bytes.len()),
        reason: format!("not a .npy file: {e}"),
    })?;
    let invalid = |field: &str, value: String, reason: &str| CurateError::Invalid {
        path: path.to_owned(),
        field: field.into(),
        value,
        reason: reason.into(),
    };
    if file.order() != npyz::Order::C {
        return Err(invalid(
            "fortran_order",
            "True".into(),
            "vigil reads C-order arrays (np.ascontiguousarray)",
        ));
    }
    let shape: Vec<u64> = file.shape().to_vec();
    let (rows, cols) = match shape.as_slice() {
        [r, c] => (*r, *c),
        [r] => (*r, 1),
        _ => {
            return Err(invalid(
                "shape",
                format!("{shape:?}"),
                "expected a 2-D array [rows, cols]",
            ));
        }
    };
    let dtype = file.dtype();
    let descr = dtype.descr().trim_matches('\'').to_owned();
    let data: Vec<f32> = match descr.as_str() {
        "<f4" => file.into_vec::<f32>(),
        #[allow(clippy::cast_possible_truncation)]
        "<f8" => file
            .into_vec::<f64>()
            .map(|v| v.into_iter().map(|x| x as f32).collect()),
        other => {
            return Err(invalid(
                "descr",
                other.to_owned(),
                "expected little-endian float32 ('<f4') or float64 ('<f8')",
            ));
        }
    }
    .map_err(|e| CurateError::io(path, e))?;
    let (rows, cols) = (
        usize::try_from(rows).unwrap_or(usize::MAX),
        usize::try_from(cols).unwrap_or(usize::MAX),
    );
    if data.len() != rows * cols {
        return Err(invalid(
            "data",
            format!("{} values", data.len()),
            &format!("the shape says {rows} x {cols}"),
        ));
    }
    Ok(Matrix { rows, cols, data })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_and_names_the_file_on_bad_input() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.npy");
        let m = Matrix {
            rows: 2,
            cols: 3,
            data: vec![1.0, 2.0, 3.0, 4.0, 5.0, f32::MIN_POSITIVE],
        };
        write(&path, &m).unwrap();
        assert_eq!(read(&path).unwrap(), m);
        let bad = dir.path().join("b.npy");
        std::fs::write(&bad, b"not numpy").unwrap();
        let err = read(&bad).unwrap_err().to_string();
        assert!(err.contains("b.npy") && err.contains("header"), "{err}");
    }
}
