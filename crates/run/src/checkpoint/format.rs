//! What the checkpoint and the training state share on top of the safetensors container
//! ([`mts3_nn::TensorFile`]): the header keys `format`, `format_version`, `crate_version` and
//! `checksum` (format version 1: `tensor_checksum`), their checks when reading, JSON metadata,
//! the sizes a model configuration claims against the tensors the file holds, and the checks of
//! a model configuration, a normalizer and a data description against each other.

use std::path::Path;

use mts3_data::{ChannelStats, Normalizer};
use mts3_nn::{TensorFile, TensorFileWriter};
use serde::{Serialize, de::DeserializeOwned};

use super::{
    CHECKPOINT_FORMAT, DataDescription, FORMAT_VERSION, OLDEST_FORMAT_VERSION, TRAIN_STATE_FORMAT,
};
use crate::error::{Error, Result};

pub(super) fn bad(path: &Path, reason: impl Into<String>) -> Error {
    Error::Checkpoint {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// Metadata key of the checksum over the whole content (format version 2 on): every other
/// metadata entry and every tensor's name, dtype, shape and data.
pub(super) const CHECKSUM_KEY: &str = "checksum";

/// Metadata key of format version 1's checksum, over the tensors alone.
const TENSOR_CHECKSUM_KEY: &str = "tensor_checksum";

fn to_json<T: Serialize>(path: &Path, v: &T) -> Result<String> {
    serde_json::to_string(v).map_err(|e| bad(path, format!("cannot serialise metadata: {e}")))
}

/// A file being written: `f32` tensors and metadata, with the header keys of the format.
pub(super) struct Writer<'a> {
    path: &'a Path,
    file: TensorFileWriter,
}

impl<'a> Writer<'a> {
    /// A file of `format` stamped with this build's versions; `path` only names it in errors.
    pub(super) fn new(path: &'a Path, format: &str) -> Self {
        let mut file = TensorFileWriter::new();
        file.push_metadata("format", format);
        file.push_metadata("format_version", FORMAT_VERSION.to_string());
        file.push_metadata("crate_version", env!("CARGO_PKG_VERSION"));
        Self { path, file }
    }

    /// Adds an `f32` tensor (refused when it does not fill `shape` or is not finite).
    pub(super) fn push(&mut self, name: &str, shape: [usize; 2], values: &[f32]) -> Result<()> {
        self.file
            .push(name, shape, values)
            .map_err(|e| bad(self.path, e.to_string()))
    }

    /// Adds metadata entry `key` as the JSON of `v`.
    pub(super) fn json<T: Serialize>(&mut self, key: &str, v: &T) -> Result<()> {
        let text = to_json(self.path, v)?;
        self.file.push_metadata(key, text);
        Ok(())
    }

    /// Adds metadata entry `key` as plain text.
    pub(super) fn text(&mut self, key: &str, v: &str) {
        self.file.push_metadata(key, v);
    }

    /// The file's bytes, with the `checksum` of everything else added (the last entry set).
    pub(super) fn finish(mut self) -> Result<Vec<u8>> {
        let sum = self.file.content_checksum(CHECKSUM_KEY);
        self.file.push_metadata(CHECKSUM_KEY, sum);
        self.file
            .to_bytes()
            .map_err(|e| bad(self.path, e.to_string()))
    }
}

/// A parsed file whose format and version have been checked.
pub(super) struct Reader<'a> {
    path: &'a Path,
    file: TensorFile<'a>,
}

impl<'a> Reader<'a> {
    pub(super) fn open(bytes: &'a [u8], path: &'a Path, format: &str) -> Result<Self> {
        let file = TensorFile::parse(bytes).map_err(|e| bad(path, e.to_string()))?;
        if file.metadata().is_none() {
            return Err(bad(
                path,
                format!("no `__metadata__` in the header: not an {format} file"),
            ));
        }
        let file = Self { path, file };
        let found = file.text("format")?;
        if found != format {
            let hint = match found {
                CHECKPOINT_FORMAT => " (a model checkpoint: load it with `Checkpoint::load`)",
                TRAIN_STATE_FORMAT => " (a training state: load it with `load_train_state`)",
                _ => "",
            };
            return Err(bad(
                path,
                format!("metadata `format` is \"{found}\", expected \"{format}\"{hint}"),
            ));
        }
        let version = file.text("format_version")?;
        let v: u32 = version.parse().map_err(|_| {
            bad(
                path,
                format!("metadata `format_version` is \"{version}\", expected a number"),
            )
        })?;
        // The content checksum first, so that a damaged file is called damaged before any of
        // its (possibly damaged) metadata is believed.
        let content = file.verify_content_checksum();
        if !(OLDEST_FORMAT_VERSION..=FORMAT_VERSION).contains(&v) {
            // A newer format may sum its content otherwise: only when the sum fails too can
            // the file as well be a damaged one of ours.
            let damaged = if content.is_err() {
                format!(
                    " (or, if an mts3 of format versions {OLDEST_FORMAT_VERSION} to \
                     {FORMAT_VERSION} wrote it, the file is damaged: its `{CHECKSUM_KEY}` does \
                     not match its content)"
                )
            } else {
                String::new()
            };
            return Err(bad(
                path,
                format!(
                    "format_version {v} (written by mts3 {}), this mts3 {} reads versions \
                     {OLDEST_FORMAT_VERSION} to {FORMAT_VERSION}: upgrade mts3 to read it{damaged}",
                    file.crate_version(),
                    env!("CARGO_PKG_VERSION")
                ),
            ));
        }
        content?;
        if v >= 2 && file.file.metadata_value(CHECKSUM_KEY).is_none() {
            return Err(bad(
                path,
                format!(
                    "metadata key `{CHECKSUM_KEY}` missing: every file of format_version {v} \
                     has one, so this one was damaged or rewritten by another tool (only \
                     format_version 1 files, written before there was one, load without it)"
                ),
            ));
        }
        Ok(file)
    }

    /// The stored `checksum`, if any, must be that of the content (every other metadata entry
    /// and every tensor).
    fn verify_content_checksum(&self) -> Result<()> {
        if let Some(stored) = self.file.metadata_value(CHECKSUM_KEY) {
            let found = self.file.content_checksum(CHECKSUM_KEY);
            if stored != found {
                return Err(bad(
                    self.path,
                    format!(
                        "file damaged: metadata `{CHECKSUM_KEY}` is {stored}, its metadata and \
                         tensors give {found} (a byte changed after it was written; nothing in \
                         it can be trusted)"
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Format version 1's check, after the tensors' names and shapes are checked (so that a
    /// missing tensor is reported as such): the data must give the stored `tensor_checksum`, if
    /// there is one. (Version 2's `checksum` was checked when the file was opened.)
    pub(super) fn verify_checksum(&self) -> Result<()> {
        if let Some(stored) = self.file.metadata_value(TENSOR_CHECKSUM_KEY) {
            let found = self.file.checksum();
            if stored != found {
                return Err(bad(
                    self.path,
                    format!(
                        "tensor data corrupt: metadata `{TENSOR_CHECKSUM_KEY}` is {stored}, \
                         the tensors give {found}"
                    ),
                ));
            }
        }
        Ok(())
    }

    fn text(&self, key: &str) -> Result<&str> {
        self.file
            .metadata_value(key)
            .ok_or_else(|| bad(self.path, format!("metadata key `{key}` missing")))
    }

    /// Metadata entry `key` as text, if present.
    pub(super) fn text_opt(&self, key: &str) -> Option<String> {
        self.file.metadata_value(key).map(str::to_string)
    }

    pub(super) fn crate_version(&self) -> String {
        self.file
            .metadata_value("crate_version")
            .unwrap_or("(unknown)")
            .to_string()
    }

    pub(super) fn json<T: DeserializeOwned>(&self, key: &str, what: &str) -> Result<T> {
        let text = self.text(key)?;
        serde_json::from_str(text).map_err(|e| {
            bad(
                self.path,
                format!("metadata `{key}` is not {what} in JSON: {e}"),
            )
        })
    }

    pub(super) fn json_opt<T: DeserializeOwned>(&self, key: &str, what: &str) -> Result<Option<T>> {
        match self.file.metadata_value(key) {
            Some(_) => self.json(key, what).map(Some),
            None => Ok(None),
        }
    }

    /// Reads tensor `name`, which must be `F32` of `shape` (a `[1, n]` one may be stored as
    /// `[n]`) and finite, into `out`.
    pub(super) fn read_into(&self, name: &str, shape: [usize; 2], out: &mut [f32]) -> Result<()> {
        self.file
            .read_into(name, shape, out)
            .map_err(|e| bad(self.path, e.to_string()))
    }

    /// Before a model is built from `fields` (a `model_config` without `kind`): every size it
    /// claims must fit the tensors the file holds, so that a damaged or made-up configuration
    /// is refused with its key instead of building a model of absurd size (an abort, or a
    /// capacity-overflow panic for sizes near `usize::MAX`).
    ///
    /// The rule holds for every kind because every size of a layer is the extent of at least
    /// one of its tensors: a size must be at most the largest extent in the file, a count of
    /// layers at most the number of tensors. Numbers of time steps (strides, windows, the
    /// truncation length) size no tensor and are left to the configuration's own check. For
    /// MTS3, whose largest tensors are the `2m × 2m` transitions, `latent` must be what the
    /// stored `fast.A` says.
    pub(super) fn check_claimed_sizes(&self, kind: &str, fields: &serde_json::Value) -> Result<()> {
        const STEP_FIELDS: &[&str] = &["strides", "window", "tbptt"];
        let largest = self.file.largest_extent();
        let tensors = self.file.len();
        let Some(fields) = fields.as_object() else {
            // Not an object: the configuration's parser says so.
            return Ok(());
        };
        for (key, value) in fields {
            let Some(v) = value.as_u64() else { continue };
            if STEP_FIELDS.contains(&key.as_str()) {
                continue;
            }
            let (bound, of) = if key.ends_with("layers") {
                (tensors, "tensors")
            } else {
                (largest, "the largest extent of a tensor")
            };
            if v > bound as u64 {
                return Err(bad(
                    self.path,
                    format!(
                        "metadata `model_config`: `{key}` is {v}, but the file holds {bound} as \
                         {of}: the configuration does not describe this file's tensors (damaged \
                         or edited), and a model of that size is not built"
                    ),
                ));
            }
        }
        if kind == "mts3"
            && let Some(m) = fields.get("latent").and_then(serde_json::Value::as_u64)
        {
            let want = [2 * m as usize, 2 * m as usize];
            // Only a claim beyond the stored tensor is refused here: a missing `fast.A`, or one
            // of another dtype or shape within it, is reported as such when the tensors are read.
            if let Some(found) = self.file.shape("fast.A")
                && found.iter().all(|&e| e < want[0])
            {
                return Err(bad(
                    self.path,
                    format!(
                        "metadata `model_config`: `latent` is {m}, so tensor `fast.A` must be \
                         {want:?} ({} bytes), but the file holds {found:?}: the configuration \
                         does not describe this file's tensors",
                        (2 * u128::from(m)).pow(2) * 4
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Every tensor of the file must be one of `expected`.
    pub(super) fn no_other_tensors(&self, expected: &[String], what: &str) -> Result<()> {
        let extra = self.file.names_not_in(expected);
        if let Some(first) = extra.first() {
            return Err(bad(
                self.path,
                format!(
                    "{} unexpected tensor(s), e.g. `{first}`: the file holds {} tensors, the \
                     {what} are {}",
                    extra.len(),
                    self.file.len(),
                    expected.len()
                ),
            ));
        }
        Ok(())
    }
}

/// The normalizer and the data description must have the model's channel counts, and the
/// normalizer finite statistics with positive scales.
pub(super) fn check_parts(
    path: &Path,
    (d, a): (usize, usize),
    normalizer: &Normalizer,
    data: &DataDescription,
) -> Result<()> {
    for (key, stats, want) in [
        ("normalizer.obs", &normalizer.obs, d),
        ("normalizer.act", &normalizer.act, a),
        ("normalizer.targets", &normalizer.targets, d),
    ] {
        check_stats(path, key, stats, want)?;
    }
    for (key, found, want) in [
        ("data.obs_channels", data.obs_channels.len(), d),
        ("data.act_channels", data.act_channels.len(), a),
    ] {
        if found != want {
            return Err(bad(
                path,
                format!("{key}: {found} channels, the model (model_config) has {want}"),
            ));
        }
    }
    if !(data.rate_hz.is_finite() && data.rate_hz > 0.0) {
        return Err(bad(
            path,
            format!("data.rate_hz: {}, expected a positive rate", data.rate_hz),
        ));
    }
    Ok(())
}

fn check_stats(path: &Path, key: &str, stats: &ChannelStats, want: usize) -> Result<()> {
    if stats.mean.len() != want || stats.std.len() != want {
        return Err(bad(
            path,
            format!(
                "{key}: {} means and {} scales, the model (model_config) has {want} channels",
                stats.mean.len(),
                stats.std.len()
            ),
        ));
    }
    if let Some(i) = stats.mean.iter().position(|m| !m.is_finite()) {
        return Err(bad(path, format!("{key}.mean[{i}] is {}", stats.mean[i])));
    }
    if let Some(i) = stats.std.iter().position(|s| !(s.is_finite() && *s > 0.0)) {
        return Err(bad(
            path,
            format!(
                "{key}.std[{i}] is {}, expected a positive finite scale",
                stats.std[i]
            ),
        ));
    }
    Ok(())
}
