//! Which model a run trains: the `[model]` section ([`ModelSpec`], its `kind` and that kind's
//! configuration) and the network it builds ([`Network`]), MTS3 or one of the paper's baselines,
//! each an [`mts3_train::Forecaster`] trained, scored, saved and plotted the same way.
//!
//! ```toml
//! [model]
//! kind = "mts3"      # the default; or "lstm", "gru", "rkn", "hip-rssm", "ar-transformer",
//! latent = 30        #   "multi-transformer": the rest of the section is that kind's config
//! strides = [30]
//! ```

use mts3_baselines::recurrent::Cell;
use mts3_baselines::{
    ArTransformer, ArTransformerConfig, HipRssm, HipRssmConfig, MultiTransformer,
    MultiTransformerConfig, RecurrentConfig, RecurrentForecaster, Rkn, RknConfig,
};
use mts3_ssm::{ModelConfig, Mts3};
use mts3_train::{Forecaster, Preset};
use serde::{Deserialize, Serialize};

use crate::error::Result;

/// The `[model]` section: the kind of model and its configuration. A section without `kind` is
/// MTS3's (`mts3_ssm::ModelConfig`), as before there were other kinds.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
// Not `#[non_exhaustive]`: the program's crates match every kind (a new kind must be handled by
// each, which the compiler then checks).
pub enum ModelSpec {
    /// MTS3 (one level with `strides = []`: MTS3 without the slow scale).
    Mts3(ModelConfig),
    /// The LSTM baseline ([`RecurrentConfig`], cell LSTM).
    Lstm(RecurrentConfig),
    /// The GRU baseline ([`RecurrentConfig`], cell GRU).
    Gru(RecurrentConfig),
    /// The RKN baseline (Becker et al. 2019), locally linear transition.
    Rkn(RknConfig),
    /// The HiP-RSSM baseline (Shaj et al. 2022): the RKN conditioned on an inferred task.
    HipRssm(HipRssmConfig),
    /// The GPT-like autoregressive Transformer baseline.
    ArTransformer(ArTransformerConfig),
    /// The multi-step Transformer baseline (the paper's Algorithm 1).
    MultiTransformer(MultiTransformerConfig),
}

/// MTS3 as a run gets it where its config does not say otherwise: `config` with
/// `stable_transitions = true`. The paper's model (`ModelConfig::default()`, `stable_transitions
/// = false`) is one key away; its initial transition has spectral radius √1.04 > 1, so until it
/// has converged its long open loops grow without bound (docs/configs.md, "stable_transitions").
pub fn user_mts3(config: ModelConfig) -> ModelConfig {
    ModelConfig {
        stable_transitions: true,
        ..config
    }
}

/// The user-facing default: MTS3 with stable transitions ([`user_mts3`]).
impl Default for ModelSpec {
    fn default() -> Self {
        Self::Mts3(user_mts3(ModelConfig::default()))
    }
}

/// Every `kind` the `[model]` section accepts, in the order of the paper's tables.
pub const KINDS: &[&str] = &[
    "mts3",
    "multi-transformer",
    "ar-transformer",
    "lstm",
    "gru",
    "rkn",
    "hip-rssm",
];

/// The one name of the one-level MTS3 (`strides = []`) in plots, tables and docs. It is not the
/// RKN of Becker et al. (a locally linear transition, the `rkn` kind): a single linear
/// transition, MTS3's fast scale alone.
pub const ONE_LEVEL_NAME: &str = "MTS3 without the slow scale";

/// The name of kind `kind` in tables and legends, as the paper writes it ("MTS3", "LSTM", …);
/// an unknown kind as it is.
pub fn display_name(kind: &str) -> &str {
    match kind {
        "mts3" => "MTS3",
        "lstm" => "LSTM",
        "gru" => "GRU",
        "rkn" => "RKN",
        "hip-rssm" => "HiP-RSSM",
        "ar-transformer" => "AR-Transformer",
        "multi-transformer" => "Multi-Transformer",
        other => other,
    }
}

impl<'de> Deserialize<'de> for ModelSpec {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        use serde::de::Error as _;
        // Through a TOML table, whose deserializer names the key of a value that does not fit.
        let mut table = toml::Table::deserialize(d)?;
        let kind = match table.remove("kind") {
            None => "mts3".to_string(),
            Some(toml::Value::String(s)) => s,
            Some(other) => {
                return Err(D::Error::custom(format!(
                    "`kind` must be a string (one of {}), not {other}",
                    KINDS.join(", ")
                )));
            }
        };
        Self::from_fields(&kind, toml::Value::Table(table)).map_err(D::Error::custom)
    }
}

/// Applies `$body` to the configuration of any variant, bound as `$c`.
macro_rules! each {
    ($spec:expr, $c:ident => $body:expr) => {
        match $spec {
            ModelSpec::Mts3($c) => $body,
            ModelSpec::Lstm($c) | ModelSpec::Gru($c) => $body,
            ModelSpec::Rkn($c) => $body,
            ModelSpec::HipRssm($c) => $body,
            ModelSpec::ArTransformer($c) => $body,
            ModelSpec::MultiTransformer($c) => $body,
        }
    };
}

/// Learning rates chosen by a sweep, `(kind, dataset, lr)`, for the baselines and datasets
/// where the paper's appendix E gives none (before it, every such run used MTS3's 3e-3).
///
/// Each is the rate whose trial reached the best validation NLL in a Ray Tune sweep with ASHA
/// over 3e-4, 1e-3, 3e-3 and 1e-2: the reproduce plan's paper-size configuration of that kind
/// and dataset (the paper's transitions, seed 0), at most 30 epochs, ASHA's first rung at 5, on
/// 2026-12-24 (`examples/python/sweep_baseline_lr.py`; the sweep's tables are in
/// docs/cluster.md, "The learning rates appendix E does not give"). The Transformers were not
/// swept (17–120 s an epoch on this machine), nor the datasets whose epochs cost more.
pub const SWEPT_LR: &[(&str, &str, f64)] = &[
    ("lstm", "schunk", 3e-4),
    ("gru", "schunk", 3e-4),
    ("rkn", "schunk", 3e-4),
    ("hip-rssm", "schunk", 3e-4),
    ("lstm", "switching-lds", 3e-3),
    ("gru", "switching-lds", 3e-3),
    ("rkn", "switching-lds", 3e-3),
    ("hip-rssm", "switching-lds", 3e-3),
    ("rkn", "payload-arm", 1e-2),
    ("hip-rssm", "payload-arm", 3e-3),
];

impl ModelSpec {
    /// The `stable_transitions` switch of the kinds that have one (MTS3, RKN, HiP-RSSM).
    pub fn stable_transitions_mut(&mut self) -> Option<&mut bool> {
        match self {
            Self::Mts3(c) => Some(&mut c.stable_transitions),
            Self::Rkn(c) => Some(&mut c.stable_transitions),
            Self::HipRssm(c) => Some(&mut c.stable_transitions),
            _ => None,
        }
    }

    /// The configuration of kind `kind` from its JSON fields (a checkpoint's `model_config`),
    /// without `kind`.
    ///
    /// # Errors
    /// A message naming an unknown kind (with the known ones) or the field that does not fit.
    pub fn from_json(kind: &str, fields: serde_json::Value) -> std::result::Result<Self, String> {
        Self::from_fields(kind, fields)
    }

    /// The configuration of kind `kind` from the fields of any self-describing format.
    pub(crate) fn from_fields<'de, D>(kind: &str, fields: D) -> std::result::Result<Self, String>
    where
        D: serde::Deserializer<'de>,
        D::Error: std::fmt::Display,
    {
        let parse = |e: D::Error| format!("[model] kind = \"{kind}\": {e}");
        Ok(match kind {
            "mts3" => Self::Mts3(ModelConfig::deserialize(fields).map_err(parse)?),
            "lstm" => Self::Lstm(
                RecurrentConfig::deserialize(fields)
                    .map_err(parse)?
                    .with_cell(Cell::Lstm),
            ),
            "gru" => Self::Gru(
                RecurrentConfig::deserialize(fields)
                    .map_err(parse)?
                    .with_cell(Cell::Gru),
            ),
            "rkn" => Self::Rkn(RknConfig::deserialize(fields).map_err(parse)?),
            "hip-rssm" => Self::HipRssm(HipRssmConfig::deserialize(fields).map_err(parse)?),
            "ar-transformer" => {
                Self::ArTransformer(ArTransformerConfig::deserialize(fields).map_err(parse)?)
            }
            "multi-transformer" => {
                Self::MultiTransformer(MultiTransformerConfig::deserialize(fields).map_err(parse)?)
            }
            other => {
                return Err(format!(
                    "[model] kind = \"{other}\": unknown; known kinds: {}",
                    KINDS.join(", ")
                ));
            }
        })
    }

    /// The configuration of kind `kind` for the dataset of `preset` (docs/math.md §16): MTS3's
    /// preset, or the baseline's appendix-E values for that dataset where the paper gives them,
    /// else its defaults with the preset's latent size; always with the preset's window `H`, so
    /// that every kind is trained and scored on the same masks and contexts.
    ///
    /// # Errors
    /// A message naming an unknown kind.
    pub fn for_preset(kind: &str, preset: &Preset) -> std::result::Result<Self, String> {
        let (name, h, m) = (preset.name, preset.window, preset.latent);
        let mut spec: Self = match kind {
            "mts3" => Self::Mts3(mts3_ssm::ModelConfig::from_preset(preset, 0, 0)),
            "lstm" | "gru" => {
                let c = RecurrentConfig::for_dataset(name).unwrap_or_else(|| RecurrentConfig {
                    latent_obs: m,
                    latent_state: 3 * m,
                    ..RecurrentConfig::default()
                });
                let cell = Cell::from_kind(kind).unwrap_or_default();
                match cell {
                    Cell::Lstm => Self::Lstm(c.with_cell(cell)),
                    Cell::Gru => Self::Gru(c.with_cell(cell)),
                }
            }
            "rkn" => Self::Rkn(RknConfig::for_dataset(name).unwrap_or_else(|| RknConfig {
                latent: m,
                ..RknConfig::default()
            })),
            "hip-rssm" => {
                Self::HipRssm(
                    HipRssmConfig::for_dataset(name).unwrap_or_else(|| HipRssmConfig {
                        latent: m,
                        ..HipRssmConfig::default()
                    }),
                )
            }
            "ar-transformer" => {
                Self::ArTransformer(ArTransformerConfig::for_dataset(name).unwrap_or_default())
            }
            "multi-transformer" => Self::MultiTransformer(
                MultiTransformerConfig::for_dataset(name).unwrap_or_default(),
            ),
            other => Self::from_fields(other, toml::Value::Table(toml::Table::new()))?,
        };
        spec.set_window(h);
        spec.set_dims(0, 0);
        // A run's default: stable transitions where the kind has them ([`user_mts3`]).
        if let Some(stable) = spec.stable_transitions_mut() {
            *stable = true;
        }
        Ok(spec)
    }

    /// The learning rate a sweep chose for this kind on dataset `name` where appendix E gives
    /// none ([`SWEPT_LR`]), if any.
    pub fn swept_lr(&self, name: &str) -> Option<f64> {
        let kind = self.kind();
        SWEPT_LR
            .iter()
            .find(|r| r.0 == kind && r.1 == name)
            .map(|r| r.2)
    }

    /// The learning rate the paper's appendix E gives this kind on dataset `name`, if any.
    pub fn paper_lr(&self, name: &str) -> Option<f64> {
        match self {
            Self::Mts3(_) => None,
            Self::Lstm(_) | Self::Gru(_) => RecurrentConfig::paper_lr(name),
            Self::Rkn(_) | Self::HipRssm(_) => mts3_baselines::rkn::paper_lr(name),
            Self::ArTransformer(_) => ArTransformerConfig::paper_lr(name),
            Self::MultiTransformer(_) => MultiTransformerConfig::paper_lr(name),
        }
    }

    /// The configuration's fields as JSON, without `kind`.
    ///
    /// # Errors
    /// [`ModelError::Config`](mts3_train::ModelError::Config) if they cannot be written as JSON.
    pub fn fields_json(&self) -> mts3_train::Result<serde_json::Value> {
        each!(self, c => serde_json::to_value(c)).map_err(mts3_train::ModelError::config_json)
    }

    /// The kind, as the config writes it.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Mts3(_) => "mts3",
            Self::Lstm(_) => "lstm",
            Self::Gru(_) => "gru",
            Self::Rkn(_) => "rkn",
            Self::HipRssm(_) => "hip-rssm",
            Self::ArTransformer(_) => "ar-transformer",
            Self::MultiTransformer(_) => "multi-transformer",
        }
    }

    /// Observation and action channels (0 where they are still to come from the data).
    pub fn dims(&self) -> (usize, usize) {
        each!(self, c => (c.obs_dim, c.act_dim))
    }

    /// Sets the observation and action channels (from the data).
    pub fn set_dims(&mut self, obs_dim: usize, act_dim: usize) {
        each!(self, c => (c.obs_dim, c.act_dim) = (obs_dim, act_dim))
    }

    /// The window `H` of the masks and the evaluation context: MTS3's first stride (or its
    /// `tbptt` for one level), a baseline's `window`.
    pub fn window(&self) -> usize {
        match self {
            Self::Mts3(c) => c.strides.first().copied().unwrap_or(c.tbptt),
            Self::Lstm(c) | Self::Gru(c) => c.window,
            Self::Rkn(c) => c.window,
            Self::HipRssm(c) => c.window,
            Self::ArTransformer(c) => c.window,
            Self::MultiTransformer(c) => c.window,
        }
    }

    /// The window `H` the model will use on sequences of `steps` steps (what its
    /// [`Forecaster::window`] says once built): MTS3's [`ModelConfig::window`], a baseline's
    /// `window` capped at `steps`.
    pub fn window_for(&self, steps: usize) -> usize {
        match self {
            Self::Mts3(c) => c.window(steps),
            other => other.window().min(steps).max(1),
        }
    }

    /// Sets a baseline's window `H` (MTS3's is its strides and is left as it is).
    pub fn set_window(&mut self, h: usize) {
        match self {
            Self::Mts3(_) => {}
            Self::Lstm(c) | Self::Gru(c) => c.window = h,
            Self::Rkn(c) => c.window = h,
            Self::HipRssm(c) => c.window = h,
            Self::ArTransformer(c) => c.window = h,
            Self::MultiTransformer(c) => c.window = h,
        }
    }

    /// MTS3's configuration, for a run of kind `mts3`.
    pub fn as_mts3(&self) -> Option<&ModelConfig> {
        match self {
            Self::Mts3(c) => Some(c),
            _ => None,
        }
    }

    /// MTS3's configuration, to change, for a run of kind `mts3`.
    pub fn as_mts3_mut(&mut self) -> Option<&mut ModelConfig> {
        match self {
            Self::Mts3(c) => Some(c),
            _ => None,
        }
    }

    /// The length every sequence must be a multiple of (MTS3's top stride), if any.
    pub fn top_window(&self) -> Option<usize> {
        match self {
            Self::Mts3(c) => c.strides.last().copied(),
            _ => None,
        }
    }

    /// Checks the configuration's own ranges, with placeholder channel counts where they are
    /// still to come from the data.
    ///
    /// # Errors
    /// The model's typed error naming the field.
    pub fn check(&self) -> Result<()> {
        let mut spec = self.clone();
        let (d, a) = spec.dims();
        spec.set_dims(d.max(1), a.max(1));
        each!(spec, c => { c.check()?; });
        Ok(())
    }

    /// A network of this configuration with parameters drawn from `seed`.
    ///
    /// # Errors
    /// The model's typed error for a configuration out of range.
    pub fn build(&self, seed: u64) -> Result<Network> {
        fn boxed<F: Forecaster + 'static>(f: F) -> Network {
            Network::Baseline(Box::new(f))
        }
        Ok(match self {
            Self::Mts3(c) => Network::Mts3(Mts3::new(c.clone().check()?, seed)?),
            Self::Lstm(c) | Self::Gru(c) => {
                boxed(RecurrentForecaster::<f32>::new(c.clone().check()?, seed)?)
            }
            Self::Rkn(c) => boxed(Rkn::<f32>::new(c.clone().check()?, seed)?),
            Self::HipRssm(c) => boxed(HipRssm::<f32>::new(c.clone().check()?, seed)?),
            Self::ArTransformer(c) => boxed(ArTransformer::<f32>::new(c.clone().check()?, seed)?),
            Self::MultiTransformer(c) => {
                boxed(MultiTransformer::<f32>::new(c.clone().check()?, seed)?)
            }
        })
    }

    /// A short description for titles: `"MTS3, 2 levels"` (with the ablations in effect,
    /// `"MTS3, 2 levels, no action abstraction"`), `"LSTM, H = 30"`.
    pub fn describe(&self) -> String {
        match self {
            Self::Mts3(c) => format!("MTS3, {}", c.describe()),
            other => format!("{}, H = {}", display_name(other.kind()), other.window()),
        }
    }
}

/// A built network of any kind: MTS3 (which the streaming filter and the public code's weights
/// also know) or a baseline.
// One per loaded model, never in a collection: the variants' size difference costs nothing.
#[allow(clippy::large_enum_variant)]
pub enum Network {
    /// MTS3.
    Mts3(Mts3<f32>),
    /// One of the paper's baselines (`mts3-baselines`).
    Baseline(Box<dyn Forecaster>),
}

impl std::fmt::Debug for Network {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Mts3(m) => f.debug_tuple("Mts3").field(m).finish(),
            Self::Baseline(b) => f
                .debug_struct("Baseline")
                .field("kind", &b.kind())
                .field("parameters", &b.store().len())
                .finish(),
        }
    }
}

impl From<Mts3<f32>> for Network {
    fn from(m: Mts3<f32>) -> Self {
        Self::Mts3(m)
    }
}

impl Network {
    /// The network as the trainer and the prediction protocol see it.
    pub fn forecaster(&self) -> &dyn Forecaster {
        match self {
            Self::Mts3(m) => m,
            Self::Baseline(b) => b.as_ref(),
        }
    }

    /// The network to train.
    pub fn forecaster_mut(&mut self) -> &mut dyn Forecaster {
        match self {
            Self::Mts3(m) => m,
            Self::Baseline(b) => b.as_mut(),
        }
    }

    /// The MTS3 network, when it is one.
    pub fn as_mts3(&self) -> Option<&Mts3<f32>> {
        match self {
            Self::Mts3(m) => Some(m),
            Self::Baseline(_) => None,
        }
    }
}

/// A network is a forecaster of its kind: every method is the one of the network it holds.
impl Forecaster for Network {
    fn kind(&self) -> &'static str {
        self.forecaster().kind()
    }

    fn obs_dim(&self) -> usize {
        self.forecaster().obs_dim()
    }

    fn act_dim(&self) -> usize {
        self.forecaster().act_dim()
    }

    fn store(&self) -> &mts3_nn::ParamStore<f32> {
        self.forecaster().store()
    }

    fn store_mut(&mut self) -> &mut mts3_nn::ParamStore<f32> {
        self.forecaster_mut().store_mut()
    }

    fn window(&self, steps: usize) -> usize {
        self.forecaster().window(steps)
    }

    fn check_steps(&self, steps: usize) -> mts3_train::Result<()> {
        self.forecaster().check_steps(steps)
    }

    fn forward_with(
        &self,
        store: &mts3_nn::ParamStore<f32>,
        tape: &mut mts3_nn::Tape<f32>,
        batch: &mts3_train::SeqBatch<f32>,
    ) -> mts3_train::Result<(mts3_nn::Var, mts3_nn::Var)> {
        self.forecaster().forward_with(store, tape, batch)
    }

    fn predict_with(
        &self,
        store: &mts3_nn::ParamStore<f32>,
        tape: &mut mts3_nn::Tape<f32>,
        batch: &mts3_train::SeqBatch<f32>,
    ) -> mts3_train::Result<(mts3_nn::Var, mts3_nn::Var)> {
        self.forecaster().predict_with(store, tape, batch)
    }

    fn config_value(&self) -> mts3_train::Result<serde_json::Value> {
        self.forecaster().config_value()
    }

    fn attention_bytes(&self, steps: usize) -> Option<u64> {
        self.forecaster().attention_bytes(steps)
    }

    fn constrain(&mut self) -> mts3_train::Result<()> {
        self.forecaster_mut().constrain()
    }

    fn train_nll_eps(&self) -> f64 {
        self.forecaster().train_nll_eps()
    }

    fn eval_nll_eps(&self) -> f64 {
        self.forecaster().eval_nll_eps()
    }
}
