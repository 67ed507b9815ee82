//! What a run was trained on, recorded in its folder (`data.json`) so that `mts3 resume` and
//! `mts3 eval` work from any directory and refuse data that changed under them.
//!
//! A config's paths are relative to the config file ([`RunConfig::from_toml`]); the run folder's
//! `config.toml` holds them canonical ([`canonicalize_paths`]), so it means the same files
//! wherever it is read from. `data.json` holds a SHA-256 of every file the loaders read for the
//! run (each named by its path relative to the data, then its bytes, in sorted order): a CSV
//! folder's per-trajectory files, an `.npz`, a split file.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::config::{CsvConfig, RunConfig};
use crate::error::{Error, Result};

/// The file of a run folder that records its data.
pub const DATA_RECORD_FILE: &str = "data.json";

/// The data of a run: its files' checksum.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct DataRecord {
    /// Each data path of the config (`[data] path = "/abs/logs"`), canonical, with the
    /// checksum of what is read there.
    pub sources: Vec<SourceRecord>,
}

/// One path of a config's data and what was read there.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SourceRecord {
    /// The key, as the config writes it (`[data] path`).
    pub key: String,
    /// The canonical path.
    pub path: PathBuf,
    /// Files read.
    pub files: usize,
    /// Their bytes in all.
    pub bytes: u64,
    /// SHA-256 (hex) over each file's relative path and contents, in sorted order.
    pub sha256: String,
}

/// Makes every path of `cfg` ([`RunConfig::paths_mut`]) canonical: absolute, without `.`, `..`
/// or symbolic links. `[run] out` is dropped: the folder a config is found in is the run's.
///
/// # Errors
/// [`Error::Io`] for a path that does not exist.
pub fn canonicalize_paths(cfg: &mut RunConfig) -> Result<()> {
    cfg.run.out = None;
    for p in cfg.paths_mut() {
        *p = p.canonicalize().map_err(|e| Error::io(&*p, e))?;
    }
    Ok(())
}

/// The record of `cfg`'s data (paths as given; [`canonicalize_paths`] first to record canonical
/// ones). A simulator's data has no files: its config is its record.
///
/// # Errors
/// [`Error::Io`] when a file cannot be read.
pub fn record(cfg: &RunConfig) -> Result<DataRecord> {
    let d = &cfg.data;
    let mut sources = Vec::new();
    for (key, p) in [
        ("path", &d.path),
        ("schunk_split", &d.schunk_split),
        ("split", &d.split),
        ("train_path", &d.train_path),
        ("validation_path", &d.validation_path),
        ("test_path", &d.test_path),
    ] {
        if let Some(p) = p {
            sources.push(source(&format!("[data] {key}"), p, &d.csv)?);
        }
    }
    Ok(DataRecord { sources })
}

/// The SHA-256 of a data source as `data.json` records it: over length-prefixed parts (a file's
/// relative path, then its bytes; an array's values), so that no two lists of parts hash alike.
#[derive(Clone, Default)]
pub struct DataDigest(Sha256);

impl std::fmt::Debug for DataDigest {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("DataDigest(..)")
    }
}

impl DataDigest {
    /// Adds one part.
    pub fn part(&mut self, bytes: &[u8]) {
        self.0.update((bytes.len() as u64).to_le_bytes());
        self.0.update(bytes);
    }

    /// Adds one part of `f32` values, little-endian.
    pub fn part_f32(&mut self, values: &[f32]) {
        self.0.update(((values.len() * 4) as u64).to_le_bytes());
        for v in values {
            self.0.update(v.to_le_bytes());
        }
    }

    /// The digest in hex, as [`SourceRecord::sha256`].
    pub fn hex(self) -> String {
        self.0
            .finalize()
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect()
    }
}

fn source(key: &str, path: &Path, csv: &CsvConfig) -> Result<SourceRecord> {
    let files = data_files(path, csv)?;
    let mut hash = DataDigest::default();
    let mut bytes = 0u64;
    for rel in &files {
        let full = if rel.as_os_str().is_empty() {
            path.to_path_buf()
        } else {
            path.join(rel)
        };
        let content = std::fs::read(&full).map_err(|e| Error::io(&full, e))?;
        hash.part(rel.to_string_lossy().as_bytes());
        hash.part(&content);
        bytes += content.len() as u64;
    }
    Ok(SourceRecord {
        key: key.to_string(),
        path: path.to_path_buf(),
        files: files.len(),
        bytes,
        sha256: hash.hex(),
    })
}

/// The files the loaders read at `path`, relative to it, sorted: the file itself (an empty
/// path), or in each subfolder of a CSV folder those of the `[data.csv]` file names that exist.
fn data_files(path: &Path, csv: &CsvConfig) -> Result<Vec<PathBuf>> {
    if !path.is_dir() {
        return Ok(vec![PathBuf::new()]);
    }
    let names: Vec<&str> = [&csv.states_file, &csv.inputs_file, &csv.time_file]
        .into_iter()
        .map(String::as_str)
        .filter(|n| !n.is_empty())
        .collect();
    let mut files = Vec::new();
    for entry in std::fs::read_dir(path).map_err(|e| Error::io(path, e))? {
        let entry = entry.map_err(|e| Error::io(path, e))?;
        let sub = entry.path();
        if !sub.is_dir() {
            continue;
        }
        for name in &names {
            if sub.join(name).is_file() {
                files.push(PathBuf::from(entry.file_name()).join(name));
            }
        }
    }
    files.sort();
    Ok(files)
}

impl DataRecord {
    /// Reads the record of the run folder `dir`; `None` for a folder without one (a run of an
    /// older version).
    ///
    /// # Errors
    /// [`Error::RunFolder`] for a record that is not one.
    pub fn read(dir: &Path) -> Result<Option<Self>> {
        let path = dir.join(DATA_RECORD_FILE);
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(Error::io(&path, e)),
        };
        serde_json::from_str(&text)
            .map(Some)
            .map_err(|e| Error::RunFolder {
                path: dir.to_path_buf(),
                reason: format!("{DATA_RECORD_FILE} is not a data record: {e}"),
            })
    }

    /// The record as the run folder keeps it.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default() + "\n"
    }

    /// Refuses `now` (the data as it is) when it differs from this record of the run in `dir`,
    /// naming the key, the path and what changed.
    ///
    /// # Errors
    /// [`Error::RunFolder`] when a source changed, or is missing from one of the two.
    pub fn check_same(&self, now: &DataRecord, dir: &Path) -> Result<()> {
        for was in &self.sources {
            let Some(is) = now.sources.iter().find(|s| s.key == was.key) else {
                return Err(changed(dir, format!("{} is no longer set", was.key)));
            };
            if is.sha256 != was.sha256 {
                return Err(changed(
                    dir,
                    format!(
                        "{} = {} changed since the run started ({} files, {} bytes then; {} \
                         files, {} bytes now)",
                        was.key,
                        was.path.display(),
                        was.files,
                        was.bytes,
                        is.files,
                        is.bytes
                    ),
                ));
            }
        }
        Ok(())
    }
}

fn changed(dir: &Path, what: String) -> Error {
    Error::RunFolder {
        path: dir.to_path_buf(),
        reason: format!(
            "{what}: its scores would not be the run's; restore the data, or train a new run \
             (--force replaces this one)"
        ),
    }
}
