//! The one container of the workspace for named 2-D tensors with string metadata: a
//! [safetensors](https://github.com/huggingface/safetensors) file. The parameter store
//! ([`crate::ParamStore::save`]), the importer of the public code's weights (`mts3-ssm`'s
//! `interop`) and the checkpoints of `mts3` all write and read through it, so that the checks
//! (dtype, shape, finite values, no tensor twice) and the error messages are written once.
//!
//! - [`TensorFileWriter`] collects `f32`/`f64` tensors of shape `[rows, cols]` and metadata, and
//!   gives the file's bytes. With metadata, the header's keys are sorted: the safetensors writer
//!   emits the metadata in hash-map order, which changes from run to run, and the same content
//!   should be the same bytes. Without metadata its output is already deterministic and is kept
//!   as it is.
//! - [`TensorFile`] parses a file (the safetensors reader checks the header and that every
//!   tensor's data lies inside the file, so nothing is allocated from a size the file claims) and
//!   reads a tensor into a caller's buffer after its dtype and shape are checked.
//! - [`TensorFileWriter::checksum`] / [`TensorFile::checksum`]: FNV-1a over the tensors, which
//!   the format itself does not carry; a file format built on the container may store it.
//!   [`TensorFileWriter::content_checksum`] / [`TensorFile::content_checksum`]: the same over
//!   everything the file says, its metadata (but the entry that stores the sum) and every
//!   tensor's name, dtype, shape and data, so that a flipped digit in the metadata is seen too.
//!   Both catch accidental corruption; neither is a signature (anyone can recompute them).
//!
//! ```
//! use mts3_nn::{TensorFile, TensorFileWriter};
//!
//! let mut w = TensorFileWriter::new();
//! w.push("a", [2, 2], &[1.0f32, 2.0, 3.0, 4.0])?;
//! w.push_metadata("format", "example");
//! let bytes = w.to_bytes()?;
//! let file = TensorFile::parse(&bytes)?;
//! let mut a = [0.0f64; 4];
//! file.read_converted_into("a", [2, 2], &mut a)?;
//! assert_eq!(a, [1.0, 2.0, 3.0, 4.0]);
//! assert_eq!(file.metadata_value("format"), Some("example"));
//! assert_eq!(file.checksum(), w.checksum());
//! # Ok::<(), mts3_nn::TensorFileError>(())
//! ```

use std::collections::{BTreeMap, HashMap};

use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};

use mts3_kernels::Real;

/// What can be wrong with a tensor file or with a tensor read from or written to one. The
/// messages name the tensor and say what was expected and what was found.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum TensorFileError {
    /// The bytes are not a safetensors file: truncated, garbled, or something else.
    #[error("not a readable safetensors file (truncated or corrupt?): {0}")]
    Unreadable(String),
    /// A tensor that should be in the file is not.
    #[error("tensor `{name}`{} missing", expected_suffix(*.dtype, .shape))]
    Missing {
        /// Name of the tensor.
        name: String,
        /// The dtype it was to be read as, when one is required.
        dtype: Option<&'static str>,
        /// The shape it was to have, when one is required.
        shape: Option<[usize; 2]>,
    },
    /// A tensor of another dtype than the reader accepts.
    #[error("tensor `{name}`: dtype {found}, expected {expected}")]
    Dtype {
        /// Name of the tensor.
        name: String,
        /// Its dtype in the file.
        found: String,
        /// What the reader accepts, e.g. `F32` or `F32 or F64`.
        expected: &'static str,
    },
    /// A tensor of another shape than expected (a `[1, n]` tensor may be stored as `[n]`).
    #[error("tensor `{name}`: shape {found:?}, expected {expected:?}")]
    Shape {
        /// Name of the tensor.
        name: String,
        /// Its shape in the file.
        found: Vec<usize>,
        /// The shape expected.
        expected: [usize; 2],
    },
    /// A NaN or infinity in a tensor read.
    #[error("tensor `{name}`: value {index} is {value}, expected finite values")]
    NonFinite {
        /// Name of the tensor.
        name: String,
        /// Position of the first non-finite value (row-major).
        index: usize,
        /// The value.
        value: f64,
    },
    /// A NaN or infinity in a tensor to write: a file that no reader accepts is not written.
    #[error("refusing to write tensor `{name}`: value {index} is {value}")]
    NonFiniteWrite {
        /// Name of the tensor.
        name: String,
        /// Position of the first non-finite value (row-major).
        index: usize,
        /// The value.
        value: f64,
    },
    /// A buffer whose length is not `rows · cols` of the shape given with it.
    #[error("tensor `{name}`: {len} values for shape {shape:?}")]
    Length {
        /// Name of the tensor.
        name: String,
        /// Length of the buffer.
        len: usize,
        /// The shape given.
        shape: [usize; 2],
    },
    /// The same name pushed twice onto a writer.
    #[error("tensor `{name}` written twice")]
    Duplicate {
        /// Name of the tensor.
        name: String,
    },
    /// The safetensors writer refused the tensors.
    #[error("safetensors writer: {0}")]
    Write(String),
}

fn expected_suffix(dtype: Option<&'static str>, shape: &Option<[usize; 2]>) -> String {
    match (dtype, shape) {
        (Some(d), Some(s)) => format!(" ({d} {s:?})"),
        (Some(d), None) => format!(" ({d})"),
        (None, Some(s)) => format!(" ({s:?})"),
        (None, None) => String::new(),
    }
}

/// `Result` with [`TensorFileError`].
pub type TensorFileResult<T> = std::result::Result<T, TensorFileError>;

/// FNV-1a, 64 bit, over the tensors in name order (name, a zero byte, data), as
/// `"fnv1a64:"` and 16 hex digits; in name order so that it does not depend on the file layout.
fn checksum<'a>(tensors: impl Iterator<Item = (&'a str, &'a [u8])>) -> String {
    let mut sorted: Vec<_> = tensors.collect();
    sorted.sort_by(|a, b| a.0.cmp(b.0));
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for (name, data) in sorted {
        for &b in name.as_bytes().iter().chain(&[0u8]).chain(data) {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    format!("fnv1a64:{h:016x}")
}

/// FNV-1a, 64 bit, fed piece by piece; each piece is preceded by its length, so that no two
/// different sequences of pieces hash the same bytes.
struct Fnv(u64);

impl Fnv {
    fn new() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
    fn piece(&mut self, bytes: &[u8]) {
        let len = (bytes.len() as u64).to_le_bytes();
        for &b in len.iter().chain(bytes) {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    fn finish(&self) -> String {
        format!("fnv1a64:{:016x}", self.0)
    }
}

/// One tensor as the content checksum sees it: name, dtype, shape, little-endian data.
type TensorParts<'a> = (&'a str, Dtype, &'a [usize], &'a [u8]);

/// FNV-1a (64 bit, length-prefixed pieces) over the metadata entries but `skip`, in key order,
/// then the tensors in name order, each as name, dtype, shape and data: every byte the file's
/// content depends on, independent of the layout the writer chose.
fn content_checksum<'a>(
    metadata: impl Iterator<Item = (&'a str, &'a str)>,
    skip: &str,
    tensors: impl Iterator<Item = TensorParts<'a>>,
) -> String {
    let mut h = Fnv::new();
    let mut meta: Vec<_> = metadata.filter(|(k, _)| *k != skip).collect();
    meta.sort_unstable();
    h.piece(b"metadata");
    for (k, v) in meta {
        h.piece(k.as_bytes());
        h.piece(v.as_bytes());
    }
    let mut tensors: Vec<_> = tensors.collect();
    tensors.sort_by(|a, b| a.0.cmp(b.0));
    h.piece(b"tensors");
    for (name, dtype, shape, data) in tensors {
        h.piece(name.as_bytes());
        h.piece(dtype.to_string().as_bytes());
        let dims: Vec<u8> = shape
            .iter()
            .flat_map(|&d| (d as u64).to_le_bytes())
            .collect();
        h.piece(&dims);
        h.piece(data);
    }
    h.finish()
}

/// The safetensors dtype of a float type of this crate.
fn dtype_of<T: Real>() -> Dtype {
    if T::DTYPE == "F32" {
        Dtype::F32
    } else {
        Dtype::F64
    }
}

/// One tensor to write: name, dtype, shape, little-endian bytes.
#[derive(Debug)]
struct Entry {
    name: String,
    dtype: Dtype,
    shape: [usize; 2],
    bytes: Vec<u8>,
}

/// Collects named 2-D tensors and string metadata and writes them as one safetensors file (see
/// the module docs).
#[derive(Debug, Default)]
pub struct TensorFileWriter {
    tensors: Vec<Entry>,
    metadata: HashMap<String, String>,
}

impl TensorFileWriter {
    /// An empty file.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds tensor `name` of `shape` with `values` in row-major order, stored in `T`'s dtype.
    ///
    /// # Errors
    /// [`TensorFileError::Length`] when `values` does not fill `shape`,
    /// [`TensorFileError::NonFiniteWrite`] for a NaN or infinity, [`TensorFileError::Duplicate`]
    /// for a name already added.
    pub fn push<T: Real>(
        &mut self,
        name: impl Into<String>,
        shape: [usize; 2],
        values: &[T],
    ) -> TensorFileResult<()> {
        let name = name.into();
        if shape[0].checked_mul(shape[1]) != Some(values.len()) {
            return Err(TensorFileError::Length {
                name,
                len: values.len(),
                shape,
            });
        }
        if let Some(index) = values.iter().position(|v| !v.to_f64().is_finite()) {
            return Err(TensorFileError::NonFiniteWrite {
                name,
                index,
                value: values[index].to_f64(),
            });
        }
        if self.tensors.iter().any(|t| t.name == name) {
            return Err(TensorFileError::Duplicate { name });
        }
        let dtype = dtype_of::<T>();
        let mut bytes = Vec::with_capacity(std::mem::size_of_val(values));
        for v in values {
            // `Real` converts only through f64; for f32 the round trip is exact.
            match dtype {
                Dtype::F32 => bytes.extend_from_slice(&(v.to_f64() as f32).to_le_bytes()),
                _ => bytes.extend_from_slice(&v.to_f64().to_le_bytes()),
            }
        }
        self.tensors.push(Entry {
            name,
            dtype,
            shape,
            bytes,
        });
        Ok(())
    }

    /// Sets metadata entry `key` (replacing an earlier value).
    pub fn push_metadata(&mut self, key: impl Into<String>, value: impl Into<String>) {
        self.metadata.insert(key.into(), value.into());
    }

    /// Number of tensors added.
    pub fn len(&self) -> usize {
        self.tensors.len()
    }

    /// `true` when no tensor was added.
    pub fn is_empty(&self) -> bool {
        self.tensors.is_empty()
    }

    /// The checksum of the tensors added so far (the same as [`TensorFile::checksum`] of the
    /// file written).
    pub fn checksum(&self) -> String {
        checksum(
            self.tensors
                .iter()
                .map(|t| (t.name.as_str(), t.bytes.as_slice())),
        )
    }

    /// The content checksum (see the module docs) of the metadata but entry `skip` and of the
    /// tensors added so far: the same as [`TensorFile::content_checksum`] of the file written.
    pub fn content_checksum(&self, skip: &str) -> String {
        content_checksum(
            self.metadata.iter().map(|(k, v)| (k.as_str(), v.as_str())),
            skip,
            self.tensors.iter().map(|t| {
                (
                    t.name.as_str(),
                    t.dtype,
                    t.shape.as_slice(),
                    t.bytes.as_slice(),
                )
            }),
        )
    }

    /// The file's bytes.
    ///
    /// # Errors
    /// [`TensorFileError::Write`] when the safetensors writer refuses (e.g. a header over its
    /// size limit).
    pub fn to_bytes(&self) -> TensorFileResult<Vec<u8>> {
        let mut views = Vec::with_capacity(self.tensors.len());
        for t in &self.tensors {
            let view = TensorView::new(t.dtype, t.shape.to_vec(), &t.bytes)
                .map_err(|e| TensorFileError::Write(format!("tensor `{}`: {e}", t.name)))?;
            views.push((t.name.as_str(), view));
        }
        if self.metadata.is_empty() {
            return safetensors::serialize(views, None)
                .map_err(|e| TensorFileError::Write(e.to_string()));
        }
        let bytes = safetensors::serialize(views, Some(self.metadata.clone()))
            .map_err(|e| TensorFileError::Write(e.to_string()))?;
        canonical_header(&bytes)
            .ok_or_else(|| TensorFileError::Write("safetensors wrote an unreadable header".into()))
    }
}

/// The same file with its header's keys sorted (see the module docs).
fn canonical_header(bytes: &[u8]) -> Option<Vec<u8>> {
    use serde_json::Value;
    let n = usize::try_from(u64::from_le_bytes(bytes.get(..8)?.try_into().ok()?)).ok()?;
    let header = bytes.get(8..8 + n)?;
    let top: BTreeMap<String, Value> = serde_json::from_slice(header).ok()?;
    let top: BTreeMap<String, Value> = top
        .into_iter()
        .map(|(k, v)| {
            let v = match (k.as_str(), v) {
                ("__metadata__", Value::Object(m)) => {
                    let sorted: BTreeMap<String, Value> = m.into_iter().collect();
                    serde_json::to_value(sorted).ok()?
                }
                (_, v) => v,
            };
            Some((k, v))
        })
        .collect::<Option<_>>()?;
    // serde_json writes a BTreeMap in key order whatever its features; tensor entries keep the
    // field order of their struct.
    let mut text = serde_json::to_string(&top).ok()?.into_bytes();
    // Padded with spaces to a multiple of 8, as the safetensors writer does, so that the data
    // after the header stays aligned.
    text.resize(text.len().div_ceil(8) * 8, b' ');
    let mut out = Vec::with_capacity(8 + text.len() + bytes.len() - 8 - n);
    out.extend_from_slice(&(text.len() as u64).to_le_bytes());
    out.extend_from_slice(&text);
    out.extend_from_slice(&bytes[8 + n..]);
    Some(out)
}

/// A parsed safetensors file, borrowing its bytes (see the module docs).
#[derive(Debug)]
pub struct TensorFile<'a> {
    st: SafeTensors<'a>,
    metadata: Option<HashMap<String, String>>,
}

impl<'a> TensorFile<'a> {
    /// Parses `bytes`; every tensor's data is checked to lie inside them.
    ///
    /// # Errors
    /// [`TensorFileError::Unreadable`] for a truncated, garbled or foreign file.
    pub fn parse(bytes: &'a [u8]) -> TensorFileResult<Self> {
        let unreadable =
            |e: safetensors::SafeTensorError| TensorFileError::Unreadable(e.to_string());
        let (_, header) = SafeTensors::read_metadata(bytes).map_err(unreadable)?;
        let st = SafeTensors::deserialize(bytes).map_err(unreadable)?;
        Ok(Self {
            st,
            metadata: header.metadata().clone(),
        })
    }

    /// The header's `__metadata__`, `None` when the file has none.
    pub fn metadata(&self) -> Option<&HashMap<String, String>> {
        self.metadata.as_ref()
    }

    /// The metadata entry `key`, if any.
    pub fn metadata_value(&self, key: &str) -> Option<&str> {
        self.metadata.as_ref()?.get(key).map(String::as_str)
    }

    /// Number of tensors.
    pub fn len(&self) -> usize {
        self.st.len()
    }

    /// `true` when the file holds no tensor.
    pub fn is_empty(&self) -> bool {
        self.st.len() == 0
    }

    /// Whether the file holds tensor `name`.
    pub fn contains(&self, name: &str) -> bool {
        self.st.tensor(name).is_ok()
    }

    /// The names of the tensors that are not in `expected`, sorted: a file of another model or
    /// format is caught by what it holds too much, not only by what it lacks.
    pub fn names_not_in<S: AsRef<str>>(&self, expected: &[S]) -> Vec<&str> {
        let expected: std::collections::BTreeSet<&str> =
            expected.iter().map(AsRef::as_ref).collect();
        let mut extra: Vec<&str> = self
            .st
            .names()
            .into_iter()
            .filter(|n| !expected.contains(n))
            .collect();
        extra.sort_unstable();
        extra
    }

    /// The checksum of the file's tensors (see the module docs).
    pub fn checksum(&self) -> String {
        checksum(self.st.iter().map(|(n, t)| (n, t.data())))
    }

    /// The content checksum (see the module docs) of the metadata but entry `skip` and of the
    /// tensors.
    pub fn content_checksum(&self, skip: &str) -> String {
        let tensors: Vec<(&str, TensorView<'a>)> = self.st.iter().collect();
        content_checksum(
            self.metadata
                .iter()
                .flatten()
                .map(|(k, v)| (k.as_str(), v.as_str())),
            skip,
            tensors
                .iter()
                .map(|(n, t)| (*n, t.dtype(), t.shape(), t.data())),
        )
    }

    /// The stored shape of tensor `name`, if the file holds it.
    pub fn shape(&self, name: &str) -> Option<Vec<usize>> {
        self.st.tensor(name).ok().map(|t| t.shape().to_vec())
    }

    /// The largest extent of any axis of any tensor (0 for a file without tensors): every size
    /// a model's configuration claims for these tensors is at most this, which bounds what a
    /// file can make a reader allocate before the tensors are compared with the model.
    pub fn largest_extent(&self) -> usize {
        self.st
            .iter()
            .flat_map(|(_, t)| t.shape().iter().copied().max())
            .max()
            .unwrap_or(0)
    }

    fn view(
        &self,
        name: &str,
        dtype: Option<&'static str>,
        shape: Option<[usize; 2]>,
    ) -> TensorFileResult<TensorView<'a>> {
        self.st.tensor(name).map_err(|_| TensorFileError::Missing {
            name: name.to_string(),
            dtype,
            shape,
        })
    }

    /// The stored shape must be `shape`, or `[n]` for a `[1, n]` tensor; and `out` must hold it.
    fn check_shape(
        name: &str,
        found: &[usize],
        shape: [usize; 2],
        out: usize,
    ) -> TensorFileResult<()> {
        let fits = found == shape || (shape[0] == 1 && found == [shape[1]]);
        if !fits {
            return Err(TensorFileError::Shape {
                name: name.to_string(),
                found: found.to_vec(),
                expected: shape,
            });
        }
        if shape[0].checked_mul(shape[1]) != Some(out) {
            return Err(TensorFileError::Length {
                name: name.to_string(),
                len: out,
                shape,
            });
        }
        Ok(())
    }

    /// Reads tensor `name`, which must be stored in `T`'s own dtype, of `shape` (a `[1, n]` one
    /// may be stored as `[n]`) and finite, into `out` (`rows · cols` long).
    ///
    /// # Errors
    /// [`TensorFileError::Missing`], [`TensorFileError::Dtype`], [`TensorFileError::Shape`],
    /// [`TensorFileError::Length`] or [`TensorFileError::NonFinite`], in that order of checks.
    pub fn read_into<T: Real>(
        &self,
        name: &str,
        shape: [usize; 2],
        out: &mut [T],
    ) -> TensorFileResult<()> {
        let view = self.view(name, Some(T::DTYPE), Some(shape))?;
        if view.dtype() != dtype_of::<T>() {
            return Err(TensorFileError::Dtype {
                name: name.to_string(),
                found: view.dtype().to_string(),
                expected: T::DTYPE,
            });
        }
        Self::check_shape(name, view.shape(), shape, out.len())?;
        decode(name, view.dtype(), view.data(), out)
    }

    /// Like [`read_into`](Self::read_into), but the tensor may be stored as `F32` or `F64`
    /// whatever `T` is, converted.
    pub fn read_converted_into<T: Real>(
        &self,
        name: &str,
        shape: [usize; 2],
        out: &mut [T],
    ) -> TensorFileResult<()> {
        let view = self.view(name, None, Some(shape))?;
        Self::check_shape(name, view.shape(), shape, out.len())?;
        match view.dtype() {
            d @ (Dtype::F32 | Dtype::F64) => decode(name, d, view.data(), out),
            d => Err(TensorFileError::Dtype {
                name: name.to_string(),
                found: d.to_string(),
                expected: "F32 or F64",
            }),
        }
    }

    /// Tensor `name` of any shape as f64 values with its shape: stored as `F32`, `F64`, `U8` or
    /// `I64` (what PyTorch's `state_dict`s and test fixtures hold). Not checked for finiteness:
    /// a fixture may hold infinities on purpose.
    pub fn read_f64(&self, name: &str) -> TensorFileResult<(Vec<f64>, Vec<usize>)> {
        let view = self.view(name, None, None)?;
        let d = view.data();
        let vals: Vec<f64> = match view.dtype() {
            Dtype::F32 => d
                .chunks_exact(4)
                .map(|c| f64::from(f32::from_le_bytes([c[0], c[1], c[2], c[3]])))
                .collect(),
            Dtype::F64 => d
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().expect("chunks of 8")))
                .collect(),
            Dtype::U8 => d.iter().map(|&v| f64::from(v)).collect(),
            Dtype::I64 => d
                .chunks_exact(8)
                .map(|c| i64::from_le_bytes(c.try_into().expect("chunks of 8")) as f64)
                .collect(),
            other => {
                return Err(TensorFileError::Dtype {
                    name: name.to_string(),
                    found: other.to_string(),
                    expected: "F32, F64, U8 or I64",
                });
            }
        };
        Ok((vals, view.shape().to_vec()))
    }
}

/// Little-endian `F32` or `F64` bytes into `out`, refusing non-finite values. The shape check
/// before made `data` exactly `out.len()` values long.
fn decode<T: Real>(name: &str, dtype: Dtype, data: &[u8], out: &mut [T]) -> TensorFileResult<()> {
    let non_finite = |index: usize, value: f64| TensorFileError::NonFinite {
        name: name.to_string(),
        index,
        value,
    };
    match dtype {
        Dtype::F32 => {
            for (i, (o, c)) in out.iter_mut().zip(data.chunks_exact(4)).enumerate() {
                let v = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
                if !v.is_finite() {
                    return Err(non_finite(i, f64::from(v)));
                }
                *o = T::from_f64(f64::from(v));
            }
        }
        _ => {
            for (i, (o, c)) in out.iter_mut().zip(data.chunks_exact(8)).enumerate() {
                let v = f64::from_le_bytes(c.try_into().expect("chunks of 8"));
                if !v.is_finite() {
                    return Err(non_finite(i, v));
                }
                *o = T::from_f64(v);
            }
        }
    }
    Ok(())
}
