//! Checks on the numpy arrays callers pass in: dtype, number of dimensions, shape, C-contiguity and
//! finiteness, each failure a [`BindingError::Argument`] naming the argument and what was found.
//!
//! Arrays are borrowed, never copied: a float32 C-contiguous array is read in place (zero-copy), and
//! anything else is refused rather than silently converted, so the caller sees the cost.

use numpy::{Element, PyArrayDescrMethods, PyArrayDyn, PyReadonlyArrayDyn, PyUntypedArray};
use numpy::{PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;

use crate::error::BindingError;

/// The shape as numpy prints it, e.g. `(4, 16, 2)`.
pub fn shape_str(shape: &[usize]) -> String {
    match shape {
        [one] => format!("({one},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(ToString::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// A dimension of an expected shape: a fixed size or any size (shown by its name).
#[derive(Debug, Clone, Copy)]
pub enum Dim {
    /// Any size, e.g. `B`.
    Any(&'static str),
    /// Exactly this size, shown with its name, e.g. `h = 16`.
    Is(&'static str, usize),
}

fn expected_str(dims: &[Dim]) -> String {
    let parts: Vec<String> = dims
        .iter()
        .map(|d| match d {
            Dim::Any(name) => (*name).to_owned(),
            Dim::Is(name, n) => format!("{name}={n}"),
        })
        .collect();
    format!("[{}]", parts.join(", "))
}

/// Borrows `obj` as a read-only C-contiguous numpy array of `T` whose shape matches `dims`.
///
/// # Errors
/// [`BindingError::Argument`] naming `argument` when `obj` is not a numpy array, or its dtype, number of
/// dimensions, shape or layout differ from what is asked.
pub fn borrow<'py, T: Element>(
    obj: &Bound<'py, PyAny>,
    argument: &str,
    dtype_name: &str,
    dims: &[Dim],
) -> Result<PyReadonlyArrayDyn<'py, T>, BindingError> {
    let expected = || format!("a {dtype_name} numpy array of shape {}", expected_str(dims));
    let Ok(untyped) = obj.cast::<PyUntypedArray>() else {
        let type_name = obj
            .get_type()
            .name()
            .map_or_else(|_| "?".to_owned(), |n| n.to_string());
        return Err(BindingError::argument(
            argument,
            format!("expected {}, got a {type_name}", expected()),
        ));
    };
    let shape = untyped.shape().to_vec();
    let dtype = untyped.dtype();
    let found = || format!("a {} array of shape {}", dtype, shape_str(&shape));
    if !dtype.is_equiv_to(&numpy::dtype::<T>(obj.py())) {
        return Err(BindingError::argument(
            argument,
            format!("expected {}, got {}", expected(), found()),
        ));
    }
    let matches = shape.len() == dims.len()
        && shape.iter().zip(dims).all(|(&n, d)| match d {
            Dim::Any(_) => true,
            Dim::Is(_, want) => n == *want,
        });
    if !matches {
        return Err(BindingError::argument(
            argument,
            format!("expected {}, got {}", expected(), found()),
        ));
    }
    if !untyped.is_c_contiguous() {
        return Err(BindingError::argument(
            argument,
            format!(
                "expected a C-contiguous array, got {} with strides {:?} (pass np.ascontiguousarray(...))",
                found(),
                untyped.strides()
            ),
        ));
    }
    let typed = obj
        .cast::<PyArrayDyn<T>>()
        .map_err(|e| BindingError::argument(argument, e))?;
    typed
        .try_readonly()
        .map_err(|e| BindingError::argument(argument, e))
}

/// The values of a C-contiguous array borrowed by [`borrow`].
///
/// # Errors
/// [`BindingError::Argument`] if the array is not contiguous after all (it was checked).
pub fn slice<'a, T: Element>(
    array: &'a PyReadonlyArrayDyn<'_, T>,
    argument: &str,
) -> Result<&'a [T], BindingError> {
    array
        .as_slice()
        .map_err(|e| BindingError::argument(argument, e))
}

/// The multi-index of flat position `flat` in a C-order array of `shape`.
fn unravel(mut flat: usize, shape: &[usize]) -> Vec<usize> {
    let mut index = vec![0; shape.len()];
    for (i, &n) in shape.iter().enumerate().rev() {
        if n > 0 {
            index[i] = flat % n;
            flat /= n;
        }
    }
    index
}

/// Refuses NaN and infinite values, naming the first one's index and value.
///
/// # Errors
/// [`BindingError::Argument`] naming `argument`, the index and the value.
pub fn check_finite(values: &[f32], shape: &[usize], argument: &str) -> Result<(), BindingError> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(flat) => {
            let index: Vec<String> = unravel(flat, shape)
                .iter()
                .map(ToString::to_string)
                .collect();
            Err(BindingError::argument(
                format!("{argument}[{}]", index.join(", ")),
                format!("value {} is not finite", values[flat]),
            ))
        }
    }
}
