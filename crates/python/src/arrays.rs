//! NumPy arrays in and out: `float32` C-contiguous arrays are read in place; any other array
//! (`float64`, another order, a nested list) is converted once by `numpy.ascontiguousarray`.
//! Shapes are `(batch, time, channels)`; every message names the argument and the index.

use numpy::{PyArray1, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::error::value_error;

/// `obj` as a `float32` C-contiguous array, without a copy where it already is one.
pub fn f32_array<'py>(
    obj: &Bound<'py, PyAny>,
    name: &str,
) -> PyResult<PyReadonlyArrayDyn<'py, f32>> {
    if let Ok(a) = obj.cast::<PyArrayDyn<f32>>()
        && a.is_c_contiguous()
    {
        return a
            .try_readonly()
            .map_err(|e| value_error(format!("{name}: {e}")));
    }
    let py = obj.py();
    let np = py.import("numpy")?;
    let kwargs = PyDict::new(py);
    kwargs.set_item("dtype", np.getattr("float32")?)?;
    let converted = np
        .getattr("ascontiguousarray")?
        .call((obj,), Some(&kwargs))
        .map_err(|e| {
            value_error(format!(
                "{name}: not an array of numbers ({})",
                crate::error::one_line(&e.to_string())
            ))
        })?;
    let a = converted
        .cast_into::<PyArrayDyn<f32>>()
        .map_err(|e| value_error(format!("{name}: {e}")))?;
    a.try_readonly()
        .map_err(|e| value_error(format!("{name}: {e}")))
}

/// The values of a C-contiguous array.
pub fn slice<'a>(a: &'a PyReadonlyArrayDyn<'_, f32>, name: &str) -> PyResult<&'a [f32]> {
    a.as_slice()
        .map_err(|e| value_error(format!("{name}: {e}")))
}

fn shape_words(shape: &[usize]) -> String {
    let parts: Vec<String> = shape.iter().map(usize::to_string).collect();
    if parts.len() == 1 {
        format!("({},)", parts[0])
    } else {
        format!("({})", parts.join(", "))
    }
}

/// `(batch, time, channels)` of a 3-D array whose last axis has `channels` entries (`None`: any
/// positive count); `what` names the channels in the message ("observation channels").
pub fn shape3(
    a: &PyReadonlyArrayDyn<'_, f32>,
    name: &str,
    channels: Option<usize>,
    what: &str,
) -> PyResult<(usize, usize, usize)> {
    let s = a.shape();
    let want = channels.map_or_else(|| "channels".to_string(), |c| c.to_string());
    let bad = || {
        value_error(format!(
            "{name}: expected an array of shape (batch, time, {want}) ({what}), got shape {}",
            shape_words(s)
        ))
    };
    if s.len() != 3 {
        return Err(bad());
    }
    if channels.is_some_and(|c| c != s[2]) || s[0] == 0 || s[1] == 0 {
        return Err(bad());
    }
    Ok((s[0], s[1], s[2]))
}

/// `(batch, time, channels)` as [`shape3`], or `(1, time, channels)` of a 2-D array (one
/// sequence without its batch axis).
pub fn shape_seq(
    a: &PyReadonlyArrayDyn<'_, f32>,
    name: &str,
    channels: Option<usize>,
    what: &str,
) -> PyResult<(usize, usize, usize)> {
    let s = a.shape();
    if s.len() == 2 && s[0] > 0 && channels.is_none_or(|c| c == s[1]) {
        return Ok((1, s[0], s[1]));
    }
    shape3(a, name, channels, what)
}

/// Refuses NaN and infinity, naming the first one's index `[b, t, c]` (or `[t, c]`, `[c]`).
pub fn check_finite(values: &[f32], shape: &[usize], name: &str) -> PyResult<()> {
    let Some(pos) = values.iter().position(|v| !v.is_finite()) else {
        return Ok(());
    };
    let mut index = vec![0usize; shape.len()];
    let mut rest = pos;
    for (k, dim) in shape.iter().enumerate().rev() {
        index[k] = rest % dim.max(&1);
        rest /= dim.max(&1);
    }
    let at: Vec<String> = index.iter().map(usize::to_string).collect();
    Err(value_error(format!(
        "{name}: non-finite value {} at index [{}]",
        values[pos],
        at.join(", ")
    )))
}

/// Two arrays returned together: `(mean, var)`, `(obs, act)`.
pub type Pair<'py> = (Bound<'py, PyArrayDyn<f32>>, Bound<'py, PyArrayDyn<f32>>);

/// A `float32` array of `values` with `shape` (the vector becomes the array's buffer).
pub fn output<'py>(
    py: Python<'py>,
    values: Vec<f32>,
    shape: &[usize],
) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    PyArray1::from_vec(py, values).reshape(shape.to_vec())
}
