//! NumPy `.npy` arrays (through the `npyz` crate), and `.npz` archives of them ([`npz`]).
//!
//! Reading accepts `float32`, `float64` and integer arrays, in C or Fortran order (converted to
//! `f32`, C order); anything else is a [`DataError::Npy`] naming the file and key. Before `npyz`
//! parses a header, the sizes it claims are checked against the bytes that are there (a header of
//! more bytes than the member, a shape of more values than its data, a shape whose product
//! overflows), and every large buffer is reserved fallibly, so that a damaged or made-up file is
//! an error naming it, never an abort on an absurd allocation or an overflow panic.

use std::fs::File;
use std::io::{BufWriter, Read};
use std::path::Path;

use npyz::WriterBuilder;

use crate::error::{DataError, Result};

/// An n-dimensional `f32` array in C (row-major) order.
#[derive(Clone, Debug, PartialEq)]
pub struct Array {
    /// Extent of each axis.
    pub shape: Vec<usize>,
    /// `shape.iter().product()` values, last axis fastest.
    pub data: Vec<f32>,
}

fn npy_err(path: &Path, key: &str, reason: impl std::fmt::Display) -> DataError {
    DataError::Npy {
        path: path.to_owned(),
        key: key.to_owned(),
        reason: reason.to_string(),
    }
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> DataError + '_ {
    move |source| DataError::Io {
        path: path.to_owned(),
        source,
    }
}

/// A buffer of `n` elements reserved fallibly: a size a file claims becomes an error naming the
/// file and key, not an abort, when the machine cannot give it.
fn reserve<T>(n: usize, path: &Path, key: &str) -> Result<Vec<T>> {
    let mut v = Vec::new();
    v.try_reserve_exact(n).map_err(|_| {
        npy_err(
            path,
            key,
            format!(
                "needs {} bytes of memory for {n} values, more than can be allocated",
                n.saturating_mul(std::mem::size_of::<T>())
            ),
        )
    })?;
    Ok(v)
}

/// The sizes an `.npy` header claims, checked against `bytes` (the whole `.npy`) before `npyz`
/// parses it, which would otherwise allocate the claimed header length, overflow on the
/// product of the claimed shape, or reserve the claimed number of values. Returns where the
/// data begins. Anything this does not recognise is left for `npyz` to report.
fn check_npy_claims(bytes: &[u8]) -> std::result::Result<Option<usize>, String> {
    if bytes.len() < 10 || !bytes.starts_with(b"\x93NUMPY") {
        return Ok(None);
    }
    let (len, start): (usize, usize) = match bytes[6] {
        1 => (usize::from(u16::from_le_bytes([bytes[8], bytes[9]])), 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        _ => return Ok(None),
    };
    let end = start
        .checked_add(len)
        .filter(|&e| e <= bytes.len())
        .ok_or_else(|| {
            format!(
                "header claims {len} bytes, the array holds {} in all",
                bytes.len()
            )
        })?;
    let text = &bytes[start..end];
    // The header is one Python dict literal, at most a few levels deep even with record
    // dtypes; a deeper one is not an array header and would only exercise the parser's stack.
    let mut depth = 0usize;
    for &b in text {
        match b {
            b'(' | b'[' | b'{' => {
                depth += 1;
                if depth > 16 {
                    return Err("header nested more than 16 levels deep".into());
                }
            }
            b')' | b']' | b'}' => depth = depth.saturating_sub(1),
            _ => {}
        }
    }
    // numpy writes the shape as a tuple of decimal integers; refusing any other spelling keeps
    // every shape `npyz` sees one whose size was checked here.
    let shape = claimed_shape(text)
        .ok_or("header has no `'shape': (…)` of decimal integers, as numpy writes it")?;
    let data = bytes.len() - end;
    // Every prefix product the reader forms (the strides, in either order) is at most the
    // product of the non-zero extents.
    let mut values: u64 = 1;
    for &d in shape.iter().filter(|&&d| d > 0) {
        values = values
            .checked_mul(d)
            .ok_or_else(|| format!("shape {shape:?} has more values than can be counted"))?;
    }
    if shape.contains(&0) {
        values = 0;
    }
    // Every dtype read here takes at least one byte a value.
    if values > data as u64 {
        return Err(format!(
            "shape {shape:?} claims {values} values, the array holds {data} bytes of data"
        ));
    }
    Ok(Some(end))
}

/// The `'shape': (…)` tuple of an `.npy` header's text, if it is one of decimal integers.
fn claimed_shape(text: &[u8]) -> Option<Vec<u64>> {
    let text = std::str::from_utf8(text).ok()?;
    let at = text.find("'shape'").or_else(|| text.find("\"shape\""))?;
    let rest = text[at + 7..].trim_start().strip_prefix(':')?.trim_start();
    let close = match rest.as_bytes().first()? {
        b'(' => ')',
        b'[' => ']',
        _ => return None,
    };
    let inner = &rest[1..rest.find(close)?];
    inner
        .split(',')
        .map(str::trim)
        .filter(|p| !p.is_empty())
        .map(|p| {
            let p = p.trim_end_matches('L');
            // `u64::from_str` takes a leading `+`, which Python's literal would too, but keep
            // to digits only.
            p.bytes()
                .all(|b| b.is_ascii_digit())
                .then(|| p.parse::<u64>().ok())
                .flatten()
        })
        .collect()
}

/// Reads a whole `.npy` (a file's or a zip member's bytes) into `f32`, C order.
fn parse_npy(bytes: &[u8], path: &Path, key: &str) -> Result<Array> {
    let data_start = check_npy_claims(bytes).map_err(|e| npy_err(path, key, e))?;
    let npy = npyz::NpyFile::new(bytes).map_err(|e| npy_err(path, key, e))?;
    let shape: Vec<usize> = npy
        .shape()
        .iter()
        .map(|&s| usize::try_from(s))
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| npy_err(path, key, "shape too large for this machine"))?;
    if let (Some(start), Some(item)) = (data_start, npy.dtype().num_bytes()) {
        let data = bytes.len() - start;
        let need = npy.len().checked_mul(item as u64);
        if need != Some(data as u64) {
            return Err(npy_err(
                path,
                key,
                format!(
                    "shape {shape:?} of {item}-byte values needs {} bytes of data, the array \
                     holds {data} (truncated or damaged)",
                    need.map_or("more than 2^64".to_string(), |n| n.to_string())
                ),
            ));
        }
    }
    let n = npy.len() as usize;
    let fortran = npy.order() == npyz::Order::Fortran;
    let dtype = npy.dtype();
    let data = match npy.try_data::<f32>() {
        Ok(r) => collect(r, n, path, key, Ok),
        Err(npy) => match npy.try_data::<f64>() {
            Ok(r) => collect(r, n, path, key, f32_of_f64),
            Err(npy) => match npy.try_data::<i64>() {
                Ok(r) => collect(r, n, path, key, f32_of_int),
                Err(npy) => match npy.try_data::<i32>() {
                    Ok(r) => collect(r, n, path, key, |x| f32_of_int(i64::from(x))),
                    Err(_) => {
                        return Err(npy_err(
                            path,
                            key,
                            format!("unsupported dtype {dtype:?} (need float32/float64/int)"),
                        ));
                    }
                },
            },
        },
    }?;
    let data = if fortran && shape.len() > 1 {
        fortran_to_c(&data, &shape, path, key)?
    } else {
        data
    };
    Ok(Array { shape, data })
}

/// The largest integer magnitude below which every integer is exactly an `f32` (2^24).
const F32_EXACT_INT: i64 = 1 << 24;

/// An integer as `f32`, refused where `f32` cannot hold it exactly (beyond ±2^24): such a value
/// in a dataset (an int64 sentinel, a timestamp in ns) would be silently rounded, and is no
/// plausible observation or action in the units the model learns.
fn f32_of_int(x: i64) -> std::result::Result<f32, String> {
    if x.unsigned_abs() > F32_EXACT_INT as u64 {
        return Err(format!(
            "integer {x} is beyond ±2^24 = {F32_EXACT_INT}, the range float32 holds exactly: \
             store the data as floats in its physical units"
        ));
    }
    Ok(x as f32)
}

/// A float64 as `f32`, refused where it is finite but beyond float32's range (it would become
/// infinite).
fn f32_of_f64(x: f64) -> std::result::Result<f32, String> {
    let y = x as f32;
    if x.is_finite() && !y.is_finite() {
        return Err(format!(
            "float64 {x:e} is beyond float32's range (±{:e})",
            f32::MAX
        ));
    }
    Ok(y)
}

/// The `n` values of `r` converted by `f` (which names a value it cannot convert), into a
/// buffer reserved fallibly; a refused value is an error naming its flat index.
fn collect<T, R: Read>(
    r: npyz::NpyReader<T, R>,
    n: usize,
    path: &Path,
    key: &str,
    f: impl Fn(T) -> std::result::Result<f32, String>,
) -> Result<Vec<f32>>
where
    T: npyz::Deserialize,
{
    let mut out = reserve(n, path, key)?;
    for (i, v) in r.enumerate() {
        let v = f(v.map_err(|e| npy_err(path, key, e))?)
            .map_err(|why| npy_err(path, key, format!("value {i} (flat index): {why}")))?;
        out.push(v);
    }
    Ok(out)
}

/// Reorders a Fortran-order (first axis fastest) buffer into C order.
fn fortran_to_c(data: &[f32], shape: &[usize], path: &Path, key: &str) -> Result<Vec<f32>> {
    let n = data.len();
    let mut out = reserve(n, path, key)?;
    out.resize(n, 0.0);
    let mut idx = vec![0usize; shape.len()];
    for v in out.iter_mut() {
        // `idx` walks C order; its Fortran offset has stride 1 on axis 0.
        let mut off = 0;
        let mut stride = 1;
        for (a, &i) in idx.iter().enumerate() {
            off += i * stride;
            stride *= shape[a];
        }
        *v = data[off];
        for a in (0..shape.len()).rev() {
            idx[a] += 1;
            if idx[a] < shape[a] {
                break;
            }
            idx[a] = 0;
        }
    }
    Ok(out)
}

/// Reads an `.npy` file.
///
/// # Errors
/// [`DataError::Io`] if it cannot be opened, [`DataError::Npy`] if it is malformed or of an
/// unsupported dtype.
pub fn read_npy(path: impl AsRef<Path>) -> Result<Array> {
    let path = path.as_ref();
    let mut file = File::open(path).map_err(io_err(path))?;
    let len = file.metadata().map_err(io_err(path))?.len();
    let mut bytes = reserve(usize::try_from(len).unwrap_or(usize::MAX), path, "")?;
    file.read_to_end(&mut bytes).map_err(io_err(path))?;
    parse_npy(&bytes, path, "")
}

/// Writes `data` with `shape` through an `npyz` builder that already has its writer (a plain
/// file or an npz entry; their builder types differ, hence a macro).
macro_rules! write_nd {
    ($builder:expr, $shape:expr, $data:expr) => {{
        let shape: Vec<u64> = $shape.iter().map(|&s| s as u64).collect();
        (|| -> std::io::Result<()> {
            let mut w = $builder.default_dtype().shape(&shape).begin_nd()?;
            w.extend($data.iter().copied())?;
            w.finish()
        })()
    }};
}

/// Writes an `.npy` file of `float32` with `shape` (C order).
///
/// # Errors
/// [`DataError::Shape`] if `data.len()` is not the product of `shape`, [`DataError::Io`] on
/// write failure.
pub fn write_npy(path: impl AsRef<Path>, shape: &[usize], data: &[f32]) -> Result<()> {
    let path = path.as_ref();
    check_len("array", shape, data)?;
    let file = BufWriter::new(File::create(path).map_err(io_err(path))?);
    write_nd!(npyz::WriteOptions::<f32>::new().writer(file), shape, data).map_err(io_err(path))
}

fn check_len(what: &str, shape: &[usize], data: &[f32]) -> Result<()> {
    let expected: usize = shape.iter().product();
    if expected != data.len() {
        return Err(DataError::Shape {
            what: format!("{what} of shape {shape:?}"),
            expected,
            got: data.len(),
        });
    }
    Ok(())
}

pub mod npz;

pub use npz::{
    METADATA_KEY, Mts3Npz, Npz, fuzz_npz, npz_bytes, read_dataset_npz, read_mts3_npz,
    write_dataset_npz, write_mts3_npz, write_npz, write_split_mts3_npz,
};
