//! `.npz` archives: opening and reading members whole (CRC-checked), our dataset layout and the
//! original MTS3 one, and writing.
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
//! # Integrity
//! Every member is read whole, to its end, before it is parsed: the zip reader checks a member's
//! CRC-32 only when it reaches the end of the member, and the `.npy` reader stops after the last
//! value it needs, so reading value by value never checked it (a flipped byte inside a member
//! loaded silently; Python's `zipfile` refuses the same file). A member whose CRC-32 does not
//! match is refused naming the file and the member. A member's buffer grows with the bytes that
//! arrive, never to the size its entry declares.

use std::fs::File;
use std::io::{BufReader, BufWriter, Cursor, Read, Seek, Write};
use std::path::{Path, PathBuf};

use npyz::WriterBuilder;
use zip::write::FileOptions;
use zip::{ZipArchive, ZipWriter};

use super::{Array, check_len, check_npy_claims, io_err, npy_err, parse_npy, reserve};
use crate::dataset::{Channel, Dataset, Metadata};
use crate::error::{DataError, Result};
use crate::split::Split;

/// An open `.npz` archive.
pub struct Npz<R: Read + Seek> {
    path: PathBuf,
    /// The archive's length in bytes: no member's compressed data is longer.
    len: u64,
    archive: ZipArchive<R>,
}

/// Why [`read_growing`] stopped.
enum Grow {
    /// The buffer could not grow to this many bytes.
    Alloc(usize),
    /// The reader failed (for a zip member: also a CRC-32 that does not match at its end).
    Io(std::io::Error),
}

/// Everything `r` yields, in a buffer that starts at `initial` bytes and then doubles, each
/// step reserved fallibly: the memory follows the bytes that arrive, and a size the machine
/// cannot give is an error.
fn read_growing(r: &mut impl Read, initial: u64) -> std::result::Result<Vec<u8>, Grow> {
    let mut buf: Vec<u8> = Vec::new();
    let mut len = 0;
    let mut grow = usize::try_from(initial).unwrap_or(usize::MAX).max(1);
    loop {
        if len == buf.len() {
            let want = len.saturating_add(grow);
            buf.try_reserve_exact(grow).map_err(|_| Grow::Alloc(want))?;
            buf.resize(want, 0);
            grow = want;
        }
        match r.read(&mut buf[len..]) {
            Ok(0) => break,
            Ok(n) => len += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(Grow::Io(e)),
        }
    }
    buf.truncate(len);
    Ok(buf)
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
        let len = std::fs::metadata(path).map_err(io_err(path))?.len();
        let archive = File::open(path)
            .map_err(io_err(path))
            .and_then(|f| ZipArchive::new(BufReader::new(f)).map_err(|e| npy_err(path, "", e)))?;
        Ok(Self {
            path: path.to_owned(),
            len,
            archive,
        })
    }
}

impl Npz<Cursor<Vec<u8>>> {
    /// An `.npz` archive from its bytes; `path` only names it in errors.
    ///
    /// # Errors
    /// [`DataError::Npy`] if it is not a zip archive.
    pub fn from_bytes(bytes: Vec<u8>, path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let len = bytes.len() as u64;
        let archive = ZipArchive::new(Cursor::new(bytes)).map_err(|e| npy_err(path, "", e))?;
        Ok(Self {
            path: path.to_owned(),
            len,
            archive,
        })
    }
}

/// The arrays of a zip archive: its members named `<array>.npy`.
fn array_names<R: Read + Seek>(zip: &ZipArchive<R>) -> impl Iterator<Item = &str> {
    zip.file_names()
        .filter_map(npyz::npz::array_name_from_file_name)
}

impl<R: Read + Seek> Npz<R> {
    /// Names of the arrays in the archive.
    pub fn names(&self) -> Vec<String> {
        array_names(&self.archive).map(str::to_owned).collect()
    }

    /// The whole member of array `key` (`key.npy`), read to its end so that the zip reader
    /// checks its CRC-32, into a buffer of the size the archive declares for it.
    fn member(&mut self, key: &str) -> Result<Vec<u8>> {
        let name = npyz::npz::file_name_from_array_name(key);
        let path = &self.path;
        if !array_names(&self.archive).any(|n| n == key) {
            return Err(npy_err(path, key, "missing from the archive"));
        }
        let mut member = self
            .archive
            .by_name(&name)
            .map_err(|e| npy_err(path, key, format!("member `{name}`: {e}")))?;
        let declared = member.size();
        // The buffer grows with the data that arrives, not with the size the archive declares
        // (which a damaged entry can put anywhere): first as much as the member's compressed
        // bytes can inflate to (deflate expands at most about 1032-fold), then doubling,
        // fallibly, up to the declared size.
        let plausible = member
            .compressed_size()
            .min(self.len)
            .saturating_mul(1100)
            .saturating_add(4096);
        // One byte more than declared: a member longer than its entry says is seen, and the
        // read that finds the end is the one at which the CRC-32 is compared.
        let limit = declared.saturating_add(1);
        let bytes = match read_growing(&mut (&mut member).take(limit), plausible.min(limit)) {
            Ok(bytes) => bytes,
            Err(Grow::Alloc(n)) => {
                return Err(npy_err(
                    path,
                    key,
                    format!("member `{name}`: needs more than {n} bytes of memory"),
                ));
            }
            Err(Grow::Io(e)) => {
                let why = if e.to_string().contains("checksum") {
                    "its data does not match its zip CRC-32: the archive is damaged".to_string()
                } else {
                    format!("cannot be read (a damaged archive?): {e}")
                };
                return Err(npy_err(path, key, format!("member `{name}`: {why}")));
            }
        };
        if bytes.len() as u64 != declared {
            return Err(npy_err(
                path,
                key,
                format!(
                    "member `{name}`: {}{} bytes where the archive declares {declared}: the \
                     archive is damaged",
                    if bytes.len() as u64 > declared {
                        "more than "
                    } else {
                        ""
                    },
                    bytes
                        .len()
                        .min(usize::try_from(declared).unwrap_or(usize::MAX))
                ),
            ));
        }
        Ok(bytes)
    }

    /// Reads array `key`.
    ///
    /// # Errors
    /// [`DataError::Npy`] if the key is missing, its member fails its CRC-32 or is malformed,
    /// or of an unsupported dtype.
    pub fn array(&mut self, key: &str) -> Result<Array> {
        let bytes = self.member(key)?;
        parse_npy(&bytes, &self.path, key)
    }

    /// Reads array `key` as raw bytes (a `uint8` / `int8` vector), e.g. `metadata_json`.
    ///
    /// # Errors
    /// As [`array`](Self::array).
    pub fn bytes(&mut self, key: &str) -> Result<Vec<u8>> {
        let bytes = self.member(key)?;
        let path = &self.path;
        check_npy_claims(&bytes).map_err(|e| npy_err(path, key, e))?;
        let npy = npyz::NpyFile::new(&bytes[..]).map_err(|e| npy_err(path, key, e))?;
        let n = usize::try_from(npy.len()).unwrap_or(usize::MAX);
        let values = npy
            .data::<u8>()
            .map_err(|e| npy_err(path, key, format!("expected a uint8 vector: {e}")))?;
        let mut out = reserve(n, path, key)?;
        for v in values {
            out.push(v.map_err(|e| npy_err(path, key, e))?);
        }
        Ok(out)
    }

    /// The archive's members that are not arrays (no `.npy` suffix), which [`names`](Self::names)
    /// leaves out: named in an error, so that an archive of such members is not reported as
    /// holding nothing.
    pub fn other_members(&self) -> Vec<String> {
        let mut v: Vec<String> = self
            .archive
            .file_names()
            .filter(|n| npyz::npz::array_name_from_file_name(n).is_none())
            .map(str::to_owned)
            .collect();
        v.sort();
        v
    }

    /// Whether the archive has an array called `key`.
    pub fn contains(&self, key: &str) -> bool {
        array_names(&self.archive).any(|n| n == key)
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

/// Starts the member of array `key` (`key.npy`), deflate-compressed like `np.savez_compressed`.
fn start_member<W: Write + Seek>(npz: &mut ZipWriter<W>, path: &Path, key: &str) -> Result<()> {
    npz.start_file(
        npyz::npz::file_name_from_array_name(key),
        FileOptions::default(),
    )
    .map_err(|e| npy_err(path, key, e))
}

fn put<W: Write + Seek>(
    npz: &mut ZipWriter<W>,
    path: &Path,
    key: &str,
    shape: &[usize],
    data: &[f32],
) -> Result<()> {
    start_member(npz, path, key)?;
    let b = npyz::WriteOptions::<f32>::new().writer(&mut *npz);
    write_nd!(b, shape, data).map_err(io_err(path))
}

fn put_dataset<W: Write + Seek>(
    npz: &mut ZipWriter<W>,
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

fn create_npz(path: &Path) -> Result<ZipWriter<BufWriter<File>>> {
    Ok(ZipWriter::new(BufWriter::new(
        File::create(path).map_err(io_err(path))?,
    )))
}

fn finish_npz(mut npz: ZipWriter<BufWriter<File>>, path: &Path) -> Result<()> {
    let w = npz.finish().map_err(|e| npy_err(path, "", e))?;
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
    start_member(&mut npz, path, METADATA_KEY)?;
    let mut w = npyz::WriteOptions::<u8>::new()
        .writer(&mut npz)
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
    read_ours(&mut Npz::open(path)?)
}

fn read_ours<R: Read + Seek>(npz: &mut Npz<R>) -> Result<Dataset> {
    let bytes = npz.bytes(METADATA_KEY)?;
    let meta: Metadata = serde_json::from_slice(&bytes).map_err(|e| DataError::Json {
        path: npz.path.join(METADATA_KEY),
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
    read_mts3(&mut Npz::open(path)?, rate_hz)
}

fn read_mts3<R: Read + Seek>(npz: &mut Npz<R>, rate_hz: f64) -> Result<Mts3Npz> {
    let path = &npz.path.clone();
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

/// The fuzz targets' entry point (`fuzz/fuzz_targets/npz.rs`, and the stable test that replays
/// their corpus): `bytes` as an `.npz` archive read in both layouts and member by member, and as
/// a lone `.npy`. Every outcome is fine except a panic or an abort.
#[doc(hidden)]
pub fn fuzz_npz(bytes: &[u8]) {
    let path = Path::new("fuzz.npz");
    if let Ok(mut npz) = Npz::from_bytes(bytes.to_vec(), path) {
        let _ = read_ours(&mut npz);
        let _ = read_mts3(&mut npz, 1.0);
        for name in npz.names() {
            let _ = npz.array(&name);
            let _ = npz.bytes(&name);
        }
    }
    let _ = parse_npy(bytes, path, "");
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

/// The bytes of an `.npz` archive of named `float32` arrays, as [`write_npz`] writes it; `path`
/// only names the file in errors. Written by an atomic write (temporary file, rename), the archive
/// then appears whole or not at all, and no error names the temporary file.
///
/// # Errors
/// [`DataError::Shape`] if an array's data does not fill its shape.
pub fn npz_bytes(path: impl AsRef<Path>, arrays: &[(&str, &Array)]) -> Result<Vec<u8>> {
    let path = path.as_ref();
    for (key, a) in arrays {
        check_len(&format!("array `{key}`"), &a.shape, &a.data)?;
    }
    let mut npz = ZipWriter::new(std::io::Cursor::new(Vec::new()));
    for (key, a) in arrays {
        put(&mut npz, path, key, &a.shape, &a.data)?;
    }
    let cursor = npz.finish().map_err(|e| npy_err(path, "", e))?;
    Ok(cursor.into_inner())
}

/// Writes a [`Split`]'s train and test parts in the original MTS3 layout.
pub fn write_split_mts3_npz(path: impl AsRef<Path>, split: &Split<Dataset>) -> Result<()> {
    write_mts3_npz(path, &split.train, &split.test)
}
