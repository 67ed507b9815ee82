//! Checkpoints: one self-describing file per trained model, and one per stopped training run.
//!
//! Both are [safetensors](https://github.com/huggingface/safetensors) files: the tensors in
//! `f32`, everything else as string entries of the header's `__metadata__`, JSON where it is
//! structured. They are written atomically ([`write_atomic`]: temporary file in the same folder,
//! then rename), so a crash leaves the old file or the new one, never half of one.
//!
//! # The checkpoint (`checkpoint.safetensors`): [`Checkpoint`]
//!
//! | part | key | content |
//! |---|---|---|
//! | tensor | every parameter name of the model's `ParamStore`, e.g. `fast.A`, `fast.obs_encoder.hidden.weight` | `F32`, shape `[rows, cols]` as stored (biases `[1, n]`) |
//! | metadata | `format` | `"mts3-checkpoint"` |
//! | metadata | `format_version` | `"2"` (see [Format versions](#format-versions)) |
//! | metadata | `crate_version` | version of the `mts3` that wrote it, e.g. `"0.1.0"` |
//! | metadata | `model_kind` | the `[model] kind`, e.g. `"lstm"` ([`crate::network::KINDS`]); absent: `"mts3"` (files written before there were other kinds) |
//! | metadata | `model_config` | JSON of that kind's configuration, e.g. [`mts3_ssm::ModelConfig`] (rebuilds the architecture) |
//! | metadata | `normalizer` | JSON of [`mts3_data::Normalizer`] (raw units ↔ the model's) |
//! | metadata | `data` | JSON of [`DataDescription`] (source, channels, rate, split sizes) |
//! | metadata | `train_config` | JSON of [`mts3_train::TrainConfig`]; absent when unknown |
//! | metadata | `checksum` | `"fnv1a64:"` + 16 hex digits over everything else in the file, see below |
//!
//! # The training state (`train-state.safetensors`): [`save_train_state`], [`load_train_state`]
//!
//! | part | key | content |
//! |---|---|---|
//! | tensor | `params/<name>` | the parameters when the state was taken |
//! | tensor | `best/<name>` | the parameters of the best epoch so far |
//! | tensor | `adam_m/<name>`, `adam_v/<name>` | Adam's moments (absent before the first step) |
//! | metadata | `format` | `"mts3-train-state"` |
//! | metadata | `format_version`, `crate_version`, `checksum` | as above |
//! | metadata | `train_progress` | JSON of [`mts3_train::TrainProgress`]: both configs, counters, epoch logs, the random streams; its floats are strings of their exact shortest decimal form |
//!
//! `checksum` is FNV-1a (64 bit, [`mts3_nn::TensorFile::content_checksum`]) over every other
//! metadata entry in key order, then every tensor in name order with its name, dtype, shape and
//! little-endian data, each piece preceded by its length. It catches a flipped byte anywhere: in
//! a tensor, which the safetensors format itself does not check, and in the metadata, where a
//! changed digit of the stored normalizer would otherwise load and change every prediction. It
//! is checked first, before any metadata is believed; a file of format version 2 without it is
//! refused. It guards against accident, not against someone who edits the file on purpose and
//! recomputes it.
//!
//! # Format versions
//! | `format_version` | written by | what differs |
//! |---|---|---|
//! | 1 | mts3 before the content checksum | `tensor_checksum` instead of `checksum`: FNV-1a over the tensors alone (name, a zero byte, data, in name order), optional; the metadata was not covered. Still read: `tensor_checksum` is checked when present, a file without it loads (a file with a `checksum` has it checked too) |
//! | 2 | this build | `checksum` over metadata and tensors, required |
//!
//! A file that claims a newer version is refused with a request to upgrade mts3 (and, when its
//! checksum does not match either, the note that it may be a damaged file of ours).
//!
//! # Loading checks everything
//! A truncated or garbled file, a missing or unparsable metadata key, another `format`, a
//! `format_version` newer than this build reads, a missing or extra tensor, a tensor of another
//! dtype or shape than the stored `model_config` gives, a non-finite value, a normalizer or data
//! description of other channel counts: each is an [`Error::Checkpoint`] naming the file and the
//! key or tensor, with what was expected and what was found. Before a model is built, every size
//! that `model_config` claims is checked against the tensors the file holds (a width at most
//! the largest extent of a tensor, a number of layers at most the number of tensors, MTS3's
//! `latent` as its stored `fast.A` says), so that a damaged or made-up size is refused with its
//! key instead of allocating a model of absurd size. A file of another crate version
//! with the same `format_version` loads (the format version, not the crate version, says what
//! the file holds).
//!
//! # Reading a checkpoint from Python
//! ```python
//! import json
//! from safetensors import safe_open                       # pip install safetensors numpy
//! with safe_open("checkpoint.safetensors", framework="np") as f:
//!     config = json.loads(f.metadata()["model_config"])   # also "normalizer", "data", ...
//!     A = f.get_tensor("fast.A")                          # float32, shape (2m, 2m)
//! ```
//!
//! # Example
//! ```
//! use mts3_run::checkpoint::{Checkpoint, DataDescription};
//! use mts3_data::Normalizer;
//! use mts3_ssm::{ModelConfig, Mts3};
//!
//! # fn main() -> mts3_run::Result<()> {
//! let data = mts3_sim::preset("switching-lds")?.simulator.simulate(4, 30, 0)?.to_dataset()?;
//! let cfg = ModelConfig {
//!     obs_dim: data.obs_dim(),
//!     act_dim: data.act_dim(),
//!     latent: 3,
//!     strides: vec![10],
//!     encoder_hidden: 8, control_hidden: 8, abstract_hidden: 8, decoder_hidden: 8,
//!     ..ModelConfig::default()
//! };
//! let model = Mts3::<f32>::new(cfg.check()?, 0)?;
//! let normalizer = Normalizer::fit(&data)?;
//! let description = DataDescription::of("switching-lds, seed 0", &data, &data);
//! let path = std::env::temp_dir().join(format!("mts3-doc-{}.safetensors", std::process::id()));
//! Checkpoint::new(model.into(), normalizer, description, None).save(&path)?;
//! let back = Checkpoint::load(&path)?;
//! assert_eq!(back.model.as_mts3().unwrap().config().latent, 3);
//! assert_eq!(back.data.seq_len, 30);
//! # std::fs::remove_file(&path).ok();
//! # Ok(())
//! # }
//! ```
//!
//! # The rooms
//! This file: the checkpoint and what it describes. [`train_state`]: the training state.
//! `format`: what both share on top of the workspace's one safetensors container
//! ([`mts3_nn::TensorFile`]): the header keys, the format and version checks, the checksum key,
//! the checks of the parts against each other.

use std::path::Path;

use mts3_data::{Channel, Dataset, Normalizer};
use mts3_train::TrainConfig;
use serde::{Deserialize, Serialize};

use crate::atomic::write_atomic;
use crate::error::{Error, Result};
use crate::network::{ModelSpec, Network};

mod format;
pub mod train_state;

use format::{Reader, Writer, bad, check_parts};
pub use train_state::{load_train_state, save_train_state, train_state_from_bytes};

/// `format` of a checkpoint.
pub const CHECKPOINT_FORMAT: &str = "mts3-checkpoint";
/// `format` of a training state.
pub const TRAIN_STATE_FORMAT: &str = "mts3-train-state";
/// The format version this build writes, and the newest it reads (see "Format versions" in the
/// module docs).
pub const FORMAT_VERSION: u32 = 2;
/// The oldest format version this build reads.
pub const OLDEST_FORMAT_VERSION: u32 = 1;

/// What a model was trained on (for the record and for using it on new data).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataDescription {
    /// Where the data came from: a path, a simulator with its seed, … Free text.
    pub source: String,
    /// Observation channels (their count is the model's `obs_dim`), with their names and units
    /// as the data or `[data] channels` gave them; the names of every table and plot of the
    /// model. A file without them loads with `state_0`, … (see [`Checkpoint::from_bytes`]).
    #[serde(default)]
    pub obs_channels: Vec<Channel>,
    /// Action channels (their count is the model's `act_dim`); `action_0`, … when a file has
    /// none.
    #[serde(default)]
    pub act_channels: Vec<Channel>,
    /// Sampling rate of a step, Hz.
    pub rate_hz: f64,
    /// Steps per training sequence `T`.
    pub seq_len: usize,
    /// Training sequences.
    pub n_train: usize,
    /// Validation sequences.
    pub n_val: usize,
}

impl DataDescription {
    /// The description of a training and a validation split from `source`.
    pub fn of(source: impl Into<String>, train: &Dataset, val: &Dataset) -> Self {
        Self {
            source: source.into(),
            obs_channels: train.obs_channels().to_vec(),
            act_channels: train.act_channels().to_vec(),
            rate_hz: train.rate_hz(),
            seq_len: train.seq_len(),
            n_train: train.n_sequences(),
            n_val: val.n_sequences(),
        }
    }
}

/// A trained model with everything needed to use it: the network, its normalizer, what the data
/// was, how it was trained, and the crate version that wrote it. See the module docs for the
/// file layout.
#[derive(Debug)]
pub struct Checkpoint {
    /// The network (it works in normalized units).
    pub model: Network,
    /// Raw units ↔ the model's.
    pub normalizer: Normalizer,
    /// What the model was trained on.
    pub data: DataDescription,
    /// How it was trained, when known.
    pub train: Option<TrainConfig>,
    /// The `mts3` version that wrote the file (this build's for a new checkpoint).
    pub crate_version: String,
    /// The variance calibration fitted after training, applied wherever the model predicts
    /// (metadata `calibration`; none in a checkpoint of before, or with `[eval] calibrate =
    /// false`).
    pub calibration: Option<mts3_metrics::VarianceCalibration>,
}

impl Checkpoint {
    /// A checkpoint of `model`, stamped with this build's version.
    pub fn new(
        model: Network,
        normalizer: Normalizer,
        data: DataDescription,
        train: Option<TrainConfig>,
    ) -> Self {
        Self {
            model,
            normalizer,
            data,
            train,
            crate_version: env!("CARGO_PKG_VERSION").to_string(),
            calibration: None,
        }
    }

    /// Writes the checkpoint to `path` atomically. The file records this build's version as
    /// `crate_version` (the writer's), whatever `self.crate_version` says.
    ///
    /// # Errors
    /// [`Error::Checkpoint`] when the parts do not fit together (normalizer or channel counts
    /// other than the model's) or a parameter is not finite; [`Error::Io`] when the file cannot
    /// be written (the old file, if any, is then left as it was).
    pub fn save(&self, path: &Path) -> Result<()> {
        let bytes = self.to_bytes(path)?;
        write_atomic(path, &bytes)
    }

    /// The file's bytes; `path` only names the file in errors.
    pub fn to_bytes(&self, path: &Path) -> Result<Vec<u8>> {
        let net = self.model.forecaster();
        check_parts(
            path,
            (net.obs_dim(), net.act_dim()),
            &self.normalizer,
            &self.data,
        )?;
        let store = net.store();
        let mut file = Writer::new(path, CHECKPOINT_FORMAT);
        for id in store.ids() {
            let (name, t) = (store.name(id)?, store.value(id)?);
            file.push(name, [t.rows(), t.cols()], t.as_slice())?;
        }
        // MTS3's files stay as they were before there were other kinds (no `model_kind`), so
        // that older readers still read them.
        if net.kind() != "mts3" {
            file.text("model_kind", net.kind());
        }
        match self.model.as_mts3() {
            Some(m) => file.json("model_config", m.config().as_config())?,
            None => file.json("model_config", &net.config_value()?)?,
        }
        file.json("normalizer", &self.normalizer)?;
        file.json("data", &self.data)?;
        if let Some(t) = &self.train {
            file.json("train_config", t)?;
        }
        if let Some(c) = &self.calibration {
            file.json("calibration", c)?;
        }
        file.finish()
    }

    /// Reads and checks the checkpoint at `path` (see the module docs for every check).
    pub fn load(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        Self::from_bytes(&bytes, path)
    }

    /// Like [`load`](Self::load) from the file's bytes; `path` only names the file in errors. A
    /// data description without channel lists gets the numbered names (`state_0`, …,
    /// `action_0`, …) of the model's counts.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self> {
        let file = Reader::open(bytes, path, CHECKPOINT_FORMAT)?;
        let kind = file
            .text_opt("model_kind")
            .unwrap_or_else(|| "mts3".to_string());
        let fields: serde_json::Value = file.json("model_config", "a model configuration")?;
        file.check_claimed_sizes(&kind, &fields)?;
        let spec = ModelSpec::from_json(&kind, fields)
            .map_err(|e| bad(path, format!("metadata `model_config`: {e}")))?;
        spec.check()
            .map_err(|e| bad(path, format!("metadata `model_config`: {e}")))?;
        let normalizer: Normalizer = file.json("normalizer", "a normalizer")?;
        let mut data: DataDescription = file.json("data", "a data description")?;
        // Names are optional in the file (a description written by hand or by another tool may
        // leave them out): the numbered names of data without names.
        let (d, a) = spec.dims();
        if data.obs_channels.is_empty() {
            data.obs_channels = Channel::numbered("state", d, "");
        }
        if data.act_channels.is_empty() {
            data.act_channels = Channel::numbered("action", a, "");
        }
        let train: Option<TrainConfig> =
            file.json_opt("train_config", "a training configuration")?;
        let calibration: Option<mts3_metrics::VarianceCalibration> =
            file.json_opt("calibration", "a variance calibration")?;
        if let Some(c) = &calibration
            && (c.variance_scale.len() != spec.dims().0
                || c.variance_scale.iter().any(|s| {
                    !(mts3_metrics::SCALE_RANGE.0..=mts3_metrics::SCALE_RANGE.1).contains(s)
                }))
        {
            return Err(bad(
                path,
                format!(
                    "metadata `calibration`: {} variance scales for {} channels, each within {:?}",
                    c.variance_scale.len(),
                    spec.dims().0,
                    mts3_metrics::SCALE_RANGE
                ),
            ));
        }
        check_parts(path, spec.dims(), &normalizer, &data)?;
        // The parameters' initial values are overwritten below; the seed does not matter.
        let mut model = spec.build(0)?;
        let store = model.forecaster_mut().store_mut();
        let ids: Vec<_> = store.ids().collect();
        let mut names = Vec::with_capacity(ids.len());
        for id in ids {
            let name = store.name(id)?.to_string();
            let t = store.value_mut(id)?;
            let shape = [t.rows(), t.cols()];
            file.read_into(&name, shape, t.as_mut_slice())?;
            names.push(name);
        }
        file.no_other_tensors(&names, "parameters of the stored `model_config`")?;
        file.verify_checksum()?;
        // The constraints the config asks for (MTS3's `stable_transitions`) hold for what is
        // loaded too, whoever wrote the file.
        model.forecaster_mut().constrain()?;
        Ok(Self {
            model,
            normalizer,
            data,
            train,
            crate_version: file.crate_version(),
            calibration,
        })
    }
}

/// The fuzz target's entry point (`fuzz/fuzz_targets/checkpoint.rs`, and the stable test that
/// replays its corpus): `bytes` as a checkpoint, and as the training state of the model of
/// [`fuzz_model_config`]. Every outcome is fine except a panic or an abort.
#[doc(hidden)]
pub fn fuzz_checkpoint(bytes: &[u8]) {
    use std::sync::OnceLock;
    static MODEL: OnceLock<Option<Network>> = OnceLock::new();
    let path = Path::new("fuzz.safetensors");
    let _ = Checkpoint::from_bytes(bytes, path);
    let model = MODEL.get_or_init(|| ModelSpec::Mts3(fuzz_model_config()).build(0).ok());
    if let Some(model) = model {
        let _ = train_state_from_bytes(bytes, path, model.forecaster());
    }
}

/// The model of the fuzz corpus's seed files: the smallest MTS3 of one level on two
/// observation and two action channels, so that a seed is a few KB.
#[doc(hidden)]
pub fn fuzz_model_config() -> mts3_ssm::ModelConfig {
    mts3_ssm::ModelConfig {
        obs_dim: 2,
        act_dim: 2,
        latent: 1,
        strides: vec![],
        tbptt: 5,
        encoder_hidden: 2,
        control_hidden: 2,
        abstract_hidden: 2,
        decoder_hidden: 2,
        ..mts3_ssm::ModelConfig::default()
    }
}
