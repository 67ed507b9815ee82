//! NumPy arrays in and out: `float32` C-contiguous arrays are read in place; any other array
//! of numbers (`float64`, integers, another order, a nested list) is converted once by
//! `numpy.ascontiguousarray`. Complex numbers, strings and dates are refused, not cast, and so is
//! a value beyond float32's range.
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
    let not_numbers = |e: PyErr| {
        value_error(format!(
            "{name}: not an array of numbers ({})",
            crate::error::one_line(&e.to_string())
        ))
    };
    // NumPy's cast would take the real part of complex numbers, parse strings ("1.5") and count
    // dates: a value the caller did not mean, used silently. Only numbers are read (booleans,
    // integers, floats, and objects NumPy turns into floats).
    let source = if obj.cast::<numpy::PyUntypedArray>().is_ok() {
        obj.clone()
    } else {
        np.getattr("asarray")?.call1((obj,)).map_err(not_numbers)?
    };
    let dtype = source.getattr("dtype")?;
    let kind: String = dtype.getattr("kind")?.extract()?;
    if !matches!(kind.as_str(), "b" | "i" | "u" | "f" | "O") {
        return Err(value_error(format!(
            "{name}: an array of {}: expected real numbers (float32, float64, integers)",
            dtype.str()?
        )));
    }
    let kwargs = PyDict::new(py);
    kwargs.set_item("dtype", np.getattr("float32")?)?;
    // A float64 beyond float32's range would become ±inf with only a RuntimeWarning, and then
    // be refused as "non-finite", a value the caller never gave: refused as out of range.
    let errstate = PyDict::new(py);
    errstate.set_item("over", "raise")?;
    let guard = np.getattr("errstate")?.call((), Some(&errstate))?;
    guard.call_method0("__enter__")?;
    let converted = np
        .getattr("ascontiguousarray")?
        .call((&source,), Some(&kwargs));
    let none = py.None();
    guard.call_method1("__exit__", (&none, &none, &none))?;
    let converted = converted.map_err(|e| {
        if e.is_instance_of::<pyo3::exceptions::PyFloatingPointError>(py) {
            value_error(format!(
                "{name}: a value beyond the range of float32 (±{:e}), which the model computes in",
                f32::MAX
            ))
        } else {
            not_numbers(e)
        }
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
    // No axis may be empty: a model has at least one channel of each kind.
    if channels.is_some_and(|c| c != s[2]) || s.contains(&0) {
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

/// A count argument (`trajectories`, `epochs`, `context_steps`): a Python int from 0 to
/// `usize::MAX`. PyO3's own conversion raises `OverflowError` without the argument's name for a
/// negative or too large int; here that is a `ValueError` naming it. A non-int stays a
/// `TypeError`.
pub fn count(v: &Bound<'_, PyAny>, name: &str) -> PyResult<usize> {
    let n = whole(v, name)?;
    n.extract::<usize>().map_err(|_| {
        value_error(format!(
            "{name} = {n}: must be a whole number from 0 to {}",
            usize::MAX
        ))
    })
}

/// A `u64` argument (a seed), as [`count`].
pub fn count_u64(v: &Bound<'_, PyAny>, name: &str) -> PyResult<u64> {
    let n = whole(v, name)?;
    n.extract::<u64>().map_err(|_| {
        value_error(format!(
            "{name} = {n}: must be a whole number from 0 to {}",
            u64::MAX
        ))
    })
}

/// `v` as a Python int (`operator.index`), or the `TypeError` naming `name`.
fn whole<'py>(v: &Bound<'py, PyAny>, name: &str) -> PyResult<Bound<'py, PyAny>> {
    let py = v.py();
    py.import("operator")?
        .getattr("index")?
        .call1((v,))
        .map_err(|_| {
            let ty = v
                .get_type()
                .name()
                .map_or_else(|_| "?".to_string(), |n| n.to_string());
            pyo3::exceptions::PyTypeError::new_err(format!(
                "argument '{name}': expected an int, got {ty}"
            ))
        })
}

/// The index `[b, t, c]` (or `[t, c]`, `[c]`) of position `pos` of an array of `shape`.
fn index_words(pos: usize, shape: &[usize]) -> String {
    let mut index = vec![0usize; shape.len()];
    let mut rest = pos;
    for (k, dim) in shape.iter().enumerate().rev() {
        index[k] = rest % dim.max(&1);
        rest /= dim.max(&1);
    }
    let at: Vec<String> = index.iter().map(usize::to_string).collect();
    format!("[{}]", at.join(", "))
}

/// Refuses NaN and infinity, naming the first one's index `[b, t, c]` (or `[t, c]`, `[c]`).
pub fn check_finite(values: &[f32], shape: &[usize], name: &str) -> PyResult<()> {
    let Some(pos) = values.iter().position(|v| !v.is_finite()) else {
        return Ok(());
    };
    Err(value_error(format!(
        "{name}: non-finite value {} at index {}",
        values[pos],
        index_words(pos, shape)
    )))
}

/// Refuses a value (the last axis: channels of `stats`) beyond the plausible range of the
/// model's training data, as `mts3 predict` refuses it: more than
/// [`ROLLOUT_MEAN_BOUND`](mts3::train::rollout::ROLLOUT_MEAN_BOUND) training standard deviations
/// from its channel's mean. Such a value is a unit mistake; `predict` would only "diverge at step
/// 0" on it, and the filter would answer it with means of 1e28 and carry them on, silently.
pub fn check_plausible(
    values: &[f32],
    stats: &mts3::data::ChannelStats,
    shape: &[usize],
    name: &str,
) -> PyResult<()> {
    let d = stats.mean.len().max(1);
    let bound = mts3::train::rollout::ROLLOUT_MEAN_BOUND;
    for (pos, &x) in values.iter().enumerate() {
        let ch = pos % d;
        let (mean, std) = (f64::from(stats.mean[ch]), f64::from(stats.std[ch]));
        let z = (f64::from(x) - mean) / std;
        if !(z.is_finite() && z.abs() <= bound) {
            return Err(value_error(format!(
                "{name}: value {x:e} at index {} is {z:.3e} training standard deviations from \
                 the channel's mean (mean {}, std {}); beyond ±{bound:e} is no plausible input: \
                 check the units",
                index_words(pos, shape),
                stats.mean[ch],
                stats.std[ch]
            )));
        }
    }
    Ok(())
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
