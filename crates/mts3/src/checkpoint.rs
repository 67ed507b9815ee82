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
//! | metadata | `format_version` | `"1"` |
//! | metadata | `crate_version` | version of the `mts3` that wrote it, e.g. `"0.1.0"` |
//! | metadata | `model_config` | JSON of [`mts3_ssm::ModelConfig`] (rebuilds the architecture) |
//! | metadata | `normalizer` | JSON of [`mts3_data::Normalizer`] (raw units ↔ the model's) |
//! | metadata | `data` | JSON of [`DataDescription`] (source, channels, rate, split sizes) |
//! | metadata | `train_config` | JSON of [`mts3_ssm::TrainConfig`]; absent when unknown |
//! | metadata | `tensor_checksum` | `"fnv1a64:"` + 16 hex digits, see below; optional when reading |
//!
//! # The training state (`train-state.safetensors`): [`save_train_state`], [`load_train_state`]
//!
//! | part | key | content |
//! |---|---|---|
//! | tensor | `params/<name>` | the parameters when the state was taken |
//! | tensor | `best/<name>` | the parameters of the best epoch so far |
//! | tensor | `adam_m/<name>`, `adam_v/<name>` | Adam's moments (absent before the first step) |
//! | metadata | `format` | `"mts3-train-state"` |
//! | metadata | `format_version`, `crate_version`, `tensor_checksum` | as above |
//! | metadata | `train_progress` | JSON of [`mts3_ssm::train::TrainProgress`]: both configs, counters, epoch logs, the random streams; its floats are strings of their exact shortest decimal form |
//!
//! `tensor_checksum` is FNV-1a (64 bit) over the tensors in name order, each as its name, a zero
//! byte and its little-endian data: it catches corrupted tensor data, which the safetensors
//! format itself does not. A file rewritten by another tool without it still loads.
//!
//! # Loading checks everything
//! A truncated or garbled file, a missing or unparsable metadata key, another `format`, a
//! `format_version` newer than this build reads, a missing or extra tensor, a tensor of another
//! dtype or shape than the stored `model_config` gives, a non-finite value, a normalizer or data
//! description of other channel counts: each is an [`Error::Checkpoint`] naming the file and the
//! key or tensor, with what was expected and what was found. A file of another crate version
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
//! use mts3::checkpoint::{Checkpoint, DataDescription};
//! use mts3::data::Normalizer;
//! use mts3::ssm::{ModelConfig, Mts3};
//!
//! # fn main() -> mts3::Result<()> {
//! let data = mts3::sim::preset("switching-lds")?.simulator.simulate(4, 30, 0)?.to_dataset()?;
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
//! Checkpoint::new(model, normalizer, description, None).save(&path)?;
//! let back = Checkpoint::load(&path)?;
//! assert_eq!(back.model.config().latent, 3);
//! assert_eq!(back.data.seq_len, 30);
//! # std::fs::remove_file(&path).ok();
//! # Ok(())
//! # }
//! ```

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use mts3_data::{Channel, ChannelStats, Dataset, Normalizer};
use mts3_ssm::train::{TrainProgress, TrainState};
use mts3_ssm::{ModelConfig, Mts3, TrainConfig};
use safetensors::{Dtype, SafeTensors, tensor::TensorView};
use serde::{Deserialize, Serialize, de::DeserializeOwned};

use crate::atomic::write_atomic;
use crate::error::{Error, Result};

/// `format` of a checkpoint.
pub const CHECKPOINT_FORMAT: &str = "mts3-checkpoint";
/// `format` of a training state.
pub const TRAIN_STATE_FORMAT: &str = "mts3-train-state";
/// The format version this build writes, and the newest it reads.
pub const FORMAT_VERSION: u32 = 1;

/// What a model was trained on (for the record and for using it on new data).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataDescription {
    /// Where the data came from: a path, a simulator with its seed, … Free text.
    pub source: String,
    /// Observation channels (their count is the model's `obs_dim`).
    pub obs_channels: Vec<Channel>,
    /// Action channels (their count is the model's `act_dim`).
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
    pub model: Mts3<f32>,
    /// Raw units ↔ the model's.
    pub normalizer: Normalizer,
    /// What the model was trained on.
    pub data: DataDescription,
    /// How it was trained, when known.
    pub train: Option<TrainConfig>,
    /// The `mts3` version that wrote the file (this build's for a new checkpoint).
    pub crate_version: String,
}

impl Checkpoint {
    /// A checkpoint of `model`, stamped with this build's version.
    pub fn new(
        model: Mts3<f32>,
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
        let cfg = self.model.config().as_config();
        check_parts(path, cfg, &self.normalizer, &self.data)?;
        let store = &self.model.store;
        let mut tensors = Vec::with_capacity(store.len());
        for id in store.ids() {
            let (name, t) = (store.name(id)?, store.value(id)?);
            tensors.push(Tensor::of(path, name, [t.rows(), t.cols()], t.as_slice())?);
        }
        let mut meta = header(CHECKPOINT_FORMAT);
        meta.insert("model_config".into(), to_json(path, cfg)?);
        meta.insert("normalizer".into(), to_json(path, &self.normalizer)?);
        meta.insert("data".into(), to_json(path, &self.data)?);
        if let Some(t) = &self.train {
            meta.insert("train_config".into(), to_json(path, t)?);
        }
        serialize(path, &tensors, meta)
    }

    /// Reads and checks the checkpoint at `path` (see the module docs for every check).
    pub fn load(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        Self::from_bytes(&bytes, path)
    }

    /// Like [`load`](Self::load) from the file's bytes; `path` only names the file in errors.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self> {
        let file = Reader::open(bytes, path, CHECKPOINT_FORMAT)?;
        let cfg: ModelConfig = file.json("model_config", "a model configuration")?;
        let cfg = cfg
            .check()
            .map_err(|e| bad(path, format!("metadata `model_config`: {e}")))?;
        let normalizer: Normalizer = file.json("normalizer", "a normalizer")?;
        let data: DataDescription = file.json("data", "a data description")?;
        let train: Option<TrainConfig> =
            file.json_opt("train_config", "a training configuration")?;
        check_parts(path, &cfg, &normalizer, &data)?;
        // The parameters' initial values are overwritten below; the seed does not matter.
        let mut model = Mts3::<f32>::new(cfg, 0)?;
        let ids: Vec<_> = model.store.ids().collect();
        let mut names = Vec::with_capacity(ids.len());
        for id in ids {
            let name = model.store.name(id)?.to_string();
            let t = model.store.value_mut(id)?;
            let shape = [t.rows(), t.cols()];
            file.read_into(&name, shape, t.as_mut_slice())?;
            names.push(name);
        }
        file.no_other_tensors(&names, "parameters of the stored `model_config`")?;
        file.verify_checksum()?;
        Ok(Self {
            model,
            normalizer,
            data,
            train,
            crate_version: file.crate_version(),
        })
    }
}

/// Writes a training state (see [`mts3_ssm::train::Training::state`]) to `path` atomically.
///
/// # Errors
/// [`Error::Checkpoint`] when the state's tensors do not fit its names and shapes or hold a
/// non-finite value; [`Error::Io`] when the file cannot be written.
pub fn save_train_state(path: &Path, state: &TrainState) -> Result<()> {
    let n = state.param_names.len();
    if state.param_shapes.len() != n {
        return Err(bad(
            path,
            format!(
                "{n} parameter names but {} shapes",
                state.param_shapes.len()
            ),
        ));
    }
    let mut tensors = Vec::with_capacity(4 * n);
    for (prefix, set) in state_sets(state) {
        if set.is_empty() && prefix.starts_with("adam") {
            continue;
        }
        if set.len() != n {
            return Err(bad(
                path,
                format!("{prefix}: {} tensors for {n} parameters", set.len()),
            ));
        }
        for ((name, shape), values) in state.param_names.iter().zip(&state.param_shapes).zip(set) {
            tensors.push(Tensor::of(
                path,
                &format!("{prefix}/{name}"),
                *shape,
                values,
            )?);
        }
    }
    let mut meta = header(TRAIN_STATE_FORMAT);
    meta.insert("train_progress".into(), to_json(path, &state.progress)?);
    write_atomic(path, &serialize(path, &tensors, meta)?)
}

/// Reads the training state at `path` for `model`, which must be built from the configuration
/// of the run (its parameter values do not matter: [`mts3_ssm::train::Training::resume`] sets
/// them from the state). Every tensor is checked against `model`'s names and shapes, and the
/// state's parts against each other.
pub fn load_train_state(path: &Path, model: &Mts3<f32>) -> Result<TrainState> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let file = Reader::open(&bytes, path, TRAIN_STATE_FORMAT)?;
    let progress: TrainProgress = file.json("train_progress", "a training progress record")?;
    let store = &model.store;
    let mut param_names = Vec::with_capacity(store.len());
    let mut param_shapes = Vec::with_capacity(store.len());
    for id in store.ids() {
        let t = store.value(id)?;
        param_names.push(store.name(id)?.to_string());
        param_shapes.push([t.rows(), t.cols()]);
    }
    let with_adam = progress.adam_steps > 0;
    let mut sets: [Vec<Vec<f32>>; 4] = Default::default();
    let mut expected = Vec::with_capacity(4 * store.len());
    for (k, prefix) in ["params", "best", "adam_m", "adam_v"]
        .into_iter()
        .enumerate()
    {
        if prefix.starts_with("adam") && !with_adam {
            continue;
        }
        for (name, shape) in param_names.iter().zip(&param_shapes) {
            let key = format!("{prefix}/{name}");
            let mut buf = vec![0.0f32; shape[0] * shape[1]];
            file.read_into(&key, *shape, &mut buf)?;
            sets[k].push(buf);
            expected.push(key);
        }
    }
    file.no_other_tensors(
        &expected,
        if with_adam {
            "tensors of a training state of this model"
        } else {
            "tensors of a training state of this model before its first step"
        },
    )?;
    file.verify_checksum()?;
    let [params, best, adam_m, adam_v] = sets;
    let state = TrainState {
        progress,
        param_names,
        param_shapes,
        params,
        best,
        adam_m,
        adam_v,
    };
    state.check(model).map_err(|e| bad(path, e.to_string()))?;
    Ok(state)
}

fn state_sets(state: &TrainState) -> [(&'static str, &Vec<Vec<f32>>); 4] {
    [
        ("params", &state.params),
        ("best", &state.best),
        ("adam_m", &state.adam_m),
        ("adam_v", &state.adam_v),
    ]
}

fn bad(path: &Path, reason: impl Into<String>) -> Error {
    Error::Checkpoint {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

fn to_json<T: Serialize>(path: &Path, v: &T) -> Result<String> {
    serde_json::to_string(v).map_err(|e| bad(path, format!("cannot serialise metadata: {e}")))
}

fn header(format: &str) -> HashMap<String, String> {
    HashMap::from([
        ("format".to_string(), format.to_string()),
        ("format_version".to_string(), FORMAT_VERSION.to_string()),
        (
            "crate_version".to_string(),
            env!("CARGO_PKG_VERSION").to_string(),
        ),
    ])
}

/// The normalizer and the data description must have the model's channel counts, and the
/// normalizer finite statistics with positive scales.
fn check_parts(
    path: &Path,
    cfg: &ModelConfig,
    normalizer: &Normalizer,
    data: &DataDescription,
) -> Result<()> {
    let (d, a) = (cfg.obs_dim, cfg.act_dim);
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

/// A tensor to write: name, shape, little-endian `f32` bytes.
struct Tensor {
    name: String,
    shape: [usize; 2],
    bytes: Vec<u8>,
}

impl Tensor {
    fn of(path: &Path, name: &str, shape: [usize; 2], values: &[f32]) -> Result<Self> {
        if values.len() != shape[0] * shape[1] {
            return Err(bad(
                path,
                format!(
                    "tensor `{name}`: {} values for shape {shape:?}",
                    values.len()
                ),
            ));
        }
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(bad(
                path,
                format!(
                    "refusing to write tensor `{name}`: value {i} is {}",
                    values[i]
                ),
            ));
        }
        Ok(Self {
            name: name.to_string(),
            shape,
            bytes: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        })
    }
}

/// FNV-1a, 64 bit, over the tensors in name order (name, a zero byte, data), so that it does not
/// depend on the layout of the file.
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

fn serialize(
    path: &Path,
    tensors: &[Tensor],
    mut meta: HashMap<String, String>,
) -> Result<Vec<u8>> {
    meta.insert(
        "tensor_checksum".into(),
        checksum(
            tensors
                .iter()
                .map(|t| (t.name.as_str(), t.bytes.as_slice())),
        ),
    );
    let mut views = Vec::with_capacity(tensors.len());
    for t in tensors {
        let view = TensorView::new(Dtype::F32, t.shape.to_vec(), &t.bytes)
            .map_err(|e| bad(path, format!("tensor `{}`: {e}", t.name)))?;
        views.push((t.name.as_str(), view));
    }
    let bytes = safetensors::serialize(views, Some(meta))
        .map_err(|e| bad(path, format!("safetensors: {e}")))?;
    canonical_header(&bytes).ok_or_else(|| bad(path, "safetensors wrote an unreadable header"))
}

/// The same file with its header's keys sorted: the safetensors writer emits them in hash-map
/// order, which changes from run to run, and the same checkpoint should be the same bytes.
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

/// A parsed file whose format and version have been checked.
struct Reader<'a> {
    path: &'a Path,
    st: SafeTensors<'a>,
    meta: HashMap<String, String>,
}

impl<'a> Reader<'a> {
    fn open(bytes: &'a [u8], path: &'a Path, format: &str) -> Result<Self> {
        let corrupt = |e: safetensors::SafeTensorError| {
            bad(
                path,
                format!("not a readable safetensors file (truncated or corrupt?): {e}"),
            )
        };
        let (_, header) = SafeTensors::read_metadata(bytes).map_err(corrupt)?;
        let st = SafeTensors::deserialize(bytes).map_err(corrupt)?;
        let meta = header.metadata().clone().ok_or_else(|| {
            bad(
                path,
                format!("no `__metadata__` in the header: not an {format} file"),
            )
        })?;
        let file = Self { path, st, meta };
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
        if v == 0 || v > FORMAT_VERSION {
            return Err(bad(
                path,
                format!(
                    "format_version {v} (written by mts3 {}), this mts3 {} reads versions 1 to \
                     {FORMAT_VERSION}: upgrade mts3 to read it",
                    file.crate_version(),
                    env!("CARGO_PKG_VERSION")
                ),
            ));
        }
        Ok(file)
    }

    /// After the tensors' names and shapes are checked (so that a missing tensor is reported
    /// as such): the data must give the stored checksum, if there is one.
    fn verify_checksum(&self) -> Result<()> {
        if let Some(stored) = self.meta.get("tensor_checksum") {
            let found = checksum(self.st.iter().map(|(n, t)| (n, t.data())));
            if *stored != found {
                return Err(bad(
                    self.path,
                    format!(
                        "tensor data corrupt: metadata `tensor_checksum` is {stored}, the \
                         tensors give {found}"
                    ),
                ));
            }
        }
        Ok(())
    }

    fn text(&self, key: &str) -> Result<&str> {
        self.meta
            .get(key)
            .map(String::as_str)
            .ok_or_else(|| bad(self.path, format!("metadata key `{key}` missing")))
    }

    fn crate_version(&self) -> String {
        self.meta
            .get("crate_version")
            .cloned()
            .unwrap_or_else(|| "(unknown)".into())
    }

    fn json<T: DeserializeOwned>(&self, key: &str, what: &str) -> Result<T> {
        let text = self.text(key)?;
        serde_json::from_str(text).map_err(|e| {
            bad(
                self.path,
                format!("metadata `{key}` is not {what} in JSON: {e}"),
            )
        })
    }

    fn json_opt<T: DeserializeOwned>(&self, key: &str, what: &str) -> Result<Option<T>> {
        match self.meta.contains_key(key) {
            true => self.json(key, what).map(Some),
            false => Ok(None),
        }
    }

    /// Reads tensor `name`, which must be `F32` of `shape` (a `[1, n]` one may be stored as
    /// `[n]`) and finite, into `out`.
    fn read_into(&self, name: &str, shape: [usize; 2], out: &mut [f32]) -> Result<()> {
        let view = self.st.tensor(name).map_err(|_| {
            bad(
                self.path,
                format!("tensor `{name}` (F32 {shape:?}) missing"),
            )
        })?;
        if view.dtype() != Dtype::F32 {
            return Err(bad(
                self.path,
                format!("tensor `{name}`: dtype {}, expected F32", view.dtype()),
            ));
        }
        let found = view.shape();
        let fits = found == shape || (shape[0] == 1 && found == [shape[1]]);
        if !fits {
            return Err(bad(
                self.path,
                format!("tensor `{name}`: shape {found:?}, expected {shape:?}"),
            ));
        }
        for (i, (o, c)) in out.iter_mut().zip(view.data().chunks_exact(4)).enumerate() {
            *o = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
            if !o.is_finite() {
                return Err(bad(
                    self.path,
                    format!("tensor `{name}`: value {i} is {o}, expected finite values"),
                ));
            }
        }
        Ok(())
    }

    /// Every tensor of the file must be one of `expected`.
    fn no_other_tensors(&self, expected: &[String], what: &str) -> Result<()> {
        let expected: BTreeMap<&str, ()> = expected.iter().map(|n| (n.as_str(), ())).collect();
        let mut extra: Vec<&str> = self
            .st
            .names()
            .into_iter()
            .filter(|n| !expected.contains_key(n))
            .collect();
        extra.sort_unstable();
        if let Some(first) = extra.first() {
            return Err(bad(
                self.path,
                format!(
                    "{} unexpected tensor(s), e.g. `{first}`: the file holds {} tensors, the \
                     {what} are {}",
                    extra.len(),
                    self.st.len(),
                    expected.len()
                ),
            ));
        }
        Ok(())
    }
}
