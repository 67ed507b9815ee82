//! NumPy `.npy` / `.npz` reading and writing (through the `npyz` crate).
//!
//! # Layouts
//! - **Ours** ([`write_dataset_npz`] / [`read_dataset_npz`]): `obs` `(N, T, D_obs)`, `act`
//!   `(N, T, D_act)`, `targets` `(N, T, D_obs)`, all `float32`, and `metadata_json`, the
//!   [`Metadata`] as UTF-8 JSON in a `uint8` vector (in Python:
//!   `json.loads(f["metadata_json"].tobytes())`).
//! - **Original MTS3** ([`read_mts3_npz`] / [`write_mts3_npz`]): `train_obs`, `train_act`,
//!   `train_targets`, `test_obs`, `test_act`, `test_targets`, each `(N, T, D)`; no names or rate,
//!   so the caller gives those.
//!
//! Reading accepts `float32`, `float64` and integer arrays, in C or Fortran order (converted to
//! `f32`, C order); anything else is a [`DataError::Npy`] naming the file and key.

use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Seek, Write};
use std::path::{Path, PathBuf};

use npyz::WriterBuilder;
use npyz::npz::{NpzArchive, NpzWriter};

use crate::dataset::{Channel, Dataset, Metadata};
use crate::error::{DataError, Result};
use crate::split::Split;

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

/// Reads one array from an `.npy` stream into `f32`, C order.
fn read_array<R: Read>(npy: npyz::NpyFile<R>, path: &Path, key: &str) -> Result<Array> {
    let shape: Vec<usize> = npy.shape().iter().map(|&s| s as usize).collect();
    let fortran = npy.order() == npyz::Order::Fortran;
    let dtype = npy.dtype();
    let data: Vec<f32> = match npy.try_data::<f32>() {
        Ok(r) => r.collect::<std::io::Result<_>>(),
        Err(npy) => match npy.try_data::<f64>() {
            Ok(r) => r.map(|v| v.map(|x| x as f32)).collect(),
            Err(npy) => match npy.try_data::<i64>() {
                Ok(r) => r.map(|v| v.map(|x| x as f32)).collect(),
                Err(npy) => match npy.try_data::<i32>() {
                    Ok(r) => r.map(|v| v.map(|x| x as f32)).collect(),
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
    }
    .map_err(|e| npy_err(path, key, e))?;
    let data = if fortran && shape.len() > 1 {
        fortran_to_c(&data, &shape)
    } else {
        data
    };
    Ok(Array { shape, data })
}

/// Reorders a Fortran-order (first axis fastest) buffer into C order.
fn fortran_to_c(data: &[f32], shape: &[usize]) -> Vec<f32> {
    let n = data.len();
    let mut out = vec![0.0; n];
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
    out
}

/// Reads an `.npy` file.
///
/// # Errors
/// [`DataError::Io`] if it cannot be opened, [`DataError::Npy`] if it is malformed or of an
/// unsupported dtype.
pub fn read_npy(path: impl AsRef<Path>) -> Result<Array> {
    let path = path.as_ref();
    let file = BufReader::new(File::open(path).map_err(io_err(path))?);
    let npy = npyz::NpyFile::new(file).map_err(|e| npy_err(path, "", e))?;
    read_array(npy, path, "")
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

/// An open `.npz` archive.
pub struct Npz<R: Read + Seek> {
    path: PathBuf,
    archive: NpzArchive<R>,
}

impl<R: Read + Seek> std::fmt::Debug for Npz<R> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Npz")
            .field("path", &self.path)
            .finish_non_exhaustive()
    }
}

impl Npz<BufReader<File>> {
    /// Opens an `.npz` file.
    ///
    /// # Errors
    /// [`DataError::Io`] if it cannot be opened, [`DataError::Npy`] if it is not a zip archive.
    pub fn open(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        if !path.exists() {
            return Err(DataError::Io {
                path: path.to_owned(),
                source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such file"),
            });
        }
        let archive = NpzArchive::open(path).map_err(|e| npy_err(path, "", e))?;
        Ok(Self {
            path: path.to_owned(),
            archive,
        })
    }
}

impl<R: Read + Seek> Npz<R> {
    /// Names of the arrays in the archive.
    pub fn names(&self) -> Vec<String> {
        self.archive.array_names().map(str::to_owned).collect()
    }

    /// Reads array `key`.
    ///
    /// # Errors
    /// [`DataError::Npy`] if the key is missing, malformed or of an unsupported dtype.
    pub fn array(&mut self, key: &str) -> Result<Array> {
        let path = self.path.clone();
        let npy = self
            .archive
            .by_name(key)
            .map_err(|e| npy_err(&path, key, e))?
            .ok_or_else(|| npy_err(&path, key, "missing from the archive"))?;
        read_array(npy, &path, key)
    }

    /// Reads array `key` as raw bytes (a `uint8` / `int8` vector), e.g. `metadata_json`.
    pub fn bytes(&mut self, key: &str) -> Result<Vec<u8>> {
        let path = self.path.clone();
        let npy = self
            .archive
            .by_name(key)
            .map_err(|e| npy_err(&path, key, e))?
            .ok_or_else(|| npy_err(&path, key, "missing from the archive"))?;
        npy.into_vec::<u8>()
            .map_err(|e| npy_err(&path, key, format!("expected a uint8 vector: {e}")))
    }

    /// Whether the archive has an array called `key`.
    pub fn contains(&self, key: &str) -> bool {
        self.archive.array_names().any(|n| n == key)
    }

    /// Reads `key` and checks it is 3-D `(N, T, d)` with `T = t` and `d = dim` where given.
    fn array3(&mut self, key: &str, t: Option<usize>, dim: Option<usize>) -> Result<Array> {
        let a = self.array(key)?;
        let ok = a.shape.len() == 3
            && t.is_none_or(|t| a.shape[1] == t)
            && dim.is_none_or(|d| a.shape[2] == d);
        if !ok {
            return Err(npy_err(
                &self.path,
                key,
                format!(
                    "shape {:?}, expected (N, T{}, {})",
                    a.shape,
                    t.map(|t| format!(" = {t}")).unwrap_or_default(),
                    dim.map(|d| d.to_string()).unwrap_or_else(|| "D".into())
                ),
            ));
        }
        Ok(a)
    }

    /// Reads `{prefix}obs`, `{prefix}act`, `{prefix}targets` into a [`Dataset`] with `meta`
    /// (whose channel counts must match; pass `None` to get numbered channels).
    fn dataset(&mut self, prefix: &str, meta: Option<Metadata>, rate_hz: f64) -> Result<Dataset> {
        let (ko, ka, kt) = (
            format!("{prefix}obs"),
            format!("{prefix}act"),
            format!("{prefix}targets"),
        );
        let obs = self.array3(&ko, None, meta.as_ref().map(Metadata::obs_dim))?;
        let (n, t, d_obs) = (obs.shape[0], obs.shape[1], obs.shape[2]);
        let act = self.array3(&ka, Some(t), meta.as_ref().map(Metadata::act_dim))?;
        let targets = self.array3(&kt, Some(t), Some(d_obs))?;
        for (k, a) in [(&ka, &act), (&kt, &targets)] {
            if a.shape[0] != n {
                return Err(npy_err(
                    &self.path,
                    k,
                    format!("{} sequences but `{ko}` has {n}", a.shape[0]),
                ));
            }
        }
        let meta = meta.unwrap_or_else(|| {
            Metadata::new(
                Channel::numbered("obs", d_obs, ""),
                Channel::numbered("act", act.shape[2], ""),
                rate_hz,
                format!(
                    "{}{}",
                    self.path.display(),
                    if prefix.is_empty() {
                        String::new()
                    } else {
                        format!(" ({prefix}*)")
                    }
                ),
            )
        });
        Dataset::new(n, t, obs.data, act.data, targets.data, meta).map_err(|e| match e {
            DataError::NonFinite {
                what,
                location,
                value,
            } => DataError::NonFinite {
                what: format!(
                    "{}: key `{}`",
                    self.path.display(),
                    match what.as_str() {
                        "observations" => &ko,
                        "actions" => &ka,
                        _ => &kt,
                    }
                ),
                location,
                value,
            },
            e => e,
        })
    }
}

/// Name of the metadata entry of our layout.
pub const METADATA_KEY: &str = "metadata_json";

fn put<W: Write + Seek>(
    npz: &mut NpzWriter<W>,
    path: &Path,
    key: &str,
    shape: &[usize],
    data: &[f32],
) -> Result<()> {
    // Default zip options: deflate-compressed entries, like `np.savez_compressed`.
    let b = npz
        .array::<f32>(key, Default::default())
        .map_err(io_err(path))?;
    write_nd!(b, shape, data).map_err(io_err(path))
}

fn put_dataset<W: Write + Seek>(
    npz: &mut NpzWriter<W>,
    path: &Path,
    prefix: &str,
    d: &Dataset,
) -> Result<()> {
    let (n, t) = (d.n_sequences(), d.seq_len());
    put(
        npz,
        path,
        &format!("{prefix}obs"),
        &[n, t, d.obs_dim()],
        d.obs(),
    )?;
    put(
        npz,
        path,
        &format!("{prefix}act"),
        &[n, t, d.act_dim()],
        d.act(),
    )?;
    put(
        npz,
        path,
        &format!("{prefix}targets"),
        &[n, t, d.obs_dim()],
        d.targets(),
    )
}

fn create_npz(path: &Path) -> Result<NpzWriter<BufWriter<File>>> {
    NpzWriter::create(path).map_err(io_err(path))
}

fn finish_npz(npz: NpzWriter<BufWriter<File>>, path: &Path) -> Result<()> {
    let mut npz = npz;
    let w = npz
        .zip_writer()
        .finish()
        .map_err(|e| npy_err(path, "", e))?;
    w.into_inner()
        .map_err(|e| io_err(path)(e.into_error()))?
        .sync_all()
        .map_err(io_err(path))
}

/// Writes `data` in our layout (module docs), metadata included.
///
/// # Errors
/// [`DataError::Io`] on write failure.
pub fn write_dataset_npz(path: impl AsRef<Path>, data: &Dataset) -> Result<()> {
    let path = path.as_ref();
    let mut npz = create_npz(path)?;
    put_dataset(&mut npz, path, "", data)?;
    let json = serde_json::to_vec(data.metadata()).map_err(|e| DataError::Json {
        path: path.to_owned(),
        reason: e.to_string(),
    })?;
    let mut w = npz
        .array::<u8>(METADATA_KEY, Default::default())
        .map_err(io_err(path))?
        .default_dtype()
        .shape(&[json.len() as u64])
        .begin_nd()
        .map_err(io_err(path))?;
    w.extend(json).map_err(io_err(path))?;
    w.finish().map_err(io_err(path))?;
    finish_npz(npz, path)
}

/// Reads a dataset in our layout (module docs).
///
/// # Errors
/// [`DataError::Io`] for a missing file; [`DataError::Npy`] naming the key for a missing key, a
/// wrong shape or dtype; [`DataError::Json`] for bad metadata; [`DataError::NonFinite`] naming
/// the key, sequence, step and channel of a NaN/inf.
pub fn read_dataset_npz(path: impl AsRef<Path>) -> Result<Dataset> {
    let path = path.as_ref();
    let mut npz = Npz::open(path)?;
    let bytes = npz.bytes(METADATA_KEY)?;
    let meta: Metadata = serde_json::from_slice(&bytes).map_err(|e| DataError::Json {
        path: path.join(METADATA_KEY),
        reason: e.to_string(),
    })?;
    npz.dataset("", Some(meta), 0.0)
}

/// Reads a dataset in the original MTS3 layout (module docs): train and test parts. Channels get
/// numbered names (`obs_0`, `act_0`, …) without units; `rate_hz` is the sampling rate.
///
/// # Errors
/// As [`read_dataset_npz`]; also [`DataError::InvalidParam`] for a bad `rate_hz`.
pub fn read_mts3_npz(path: impl AsRef<Path>, rate_hz: f64) -> Result<Mts3Npz> {
    let path = path.as_ref();
    let mut npz = Npz::open(path)?;
    let train = npz.dataset("train_", None, rate_hz)?;
    let test = npz.dataset("test_", None, rate_hz)?;
    if test.obs_dim() != train.obs_dim() || test.act_dim() != train.act_dim() {
        return Err(npy_err(
            path,
            "test_obs",
            format!(
                "test has {} / {} observation / action channels, train {} / {}",
                test.obs_dim(),
                test.act_dim(),
                train.obs_dim(),
                train.act_dim()
            ),
        ));
    }
    Ok(Mts3Npz { train, test })
}

/// The two parts of an original-layout MTS3 `.npz`.
#[derive(Clone, Debug, PartialEq)]
pub struct Mts3Npz {
    /// `train_*` arrays.
    pub train: Dataset,
    /// `test_*` arrays.
    pub test: Dataset,
}

/// Writes `train` and `test` in the original MTS3 layout (module docs); names, units and rate
/// are not stored, as in the original.
///
/// # Errors
/// [`DataError::Io`] on write failure.
pub fn write_mts3_npz(path: impl AsRef<Path>, train: &Dataset, test: &Dataset) -> Result<()> {
    let path = path.as_ref();
    let mut npz = create_npz(path)?;
    put_dataset(&mut npz, path, "train_", train)?;
    put_dataset(&mut npz, path, "test_", test)?;
    finish_npz(npz, path)
}

/// Writes arbitrary named `float32` arrays into an `.npz` archive.
///
/// # Errors
/// [`DataError::Shape`] if an array's data does not fill its shape, [`DataError::Io`] on write
/// failure.
pub fn write_npz(path: impl AsRef<Path>, arrays: &[(&str, &Array)]) -> Result<()> {
    let path = path.as_ref();
    for (key, a) in arrays {
        check_len(&format!("array `{key}`"), &a.shape, &a.data)?;
    }
    let mut npz = create_npz(path)?;
    for (key, a) in arrays {
        put(&mut npz, path, key, &a.shape, &a.data)?;
    }
    finish_npz(npz, path)
}

/// Writes a [`Split`]'s train and test parts in the original MTS3 layout.
pub fn write_split_mts3_npz(path: impl AsRef<Path>, split: &Split<Dataset>) -> Result<()> {
    write_mts3_npz(path, &split.train, &split.test)
}
