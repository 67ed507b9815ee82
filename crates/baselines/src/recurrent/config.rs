//! The LSTM / GRU baselines' configuration (paper §5 "RNNs", appendix E): unchecked
//! [`RecurrentConfig`] → [`RecurrentConfig::check`] → [`CheckedRecurrentConfig`], with the
//! per-dataset values of the appendix's tables ([`RecurrentConfig::for_dataset`],
//! [`RecurrentConfig::paper_lr`]).

use serde::{Deserialize, Serialize};

use mts3_train::{ModelError, Result};

use crate::window::Window;

/// Largest accepted width or window: anything above is a typo, not a model.
const MAX_SIZE: usize = 1_000_000;

/// Largest accepted number of parameters (2²⁸ scalars, 1 GiB in f32): widths that pass one by
/// one can still multiply into a store no machine holds.
const MAX_PARAMS: usize = 1 << 28;

/// The recurrent cell of the baseline: the paper compares both (§5, baselines (a)).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Cell {
    /// Long short-term memory (Hochreiter & Schmidhuber, 1997), PyTorch's formulation.
    #[default]
    Lstm,
    /// Gated recurrent unit (Cho et al., 2014), PyTorch's formulation.
    Gru,
}

impl Cell {
    /// The model's kind as the program's config writes it: `"lstm"` or `"gru"`.
    pub fn kind(self) -> &'static str {
        match self {
            Self::Lstm => "lstm",
            Self::Gru => "gru",
        }
    }

    /// The cell of a kind (`"lstm"`, `"gru"`), `None` for any other name.
    pub fn from_kind(kind: &str) -> Option<Self> {
        match kind {
            "lstm" => Some(Self::Lstm),
            "gru" => Some(Self::Gru),
            _ => None,
        }
    }
}

/// The shape of an LSTM or GRU baseline (appendix E): an observation encoder (one fully
/// connected layer of `encoder_hidden` with ReLU, then a linear output of `latent_obs`, the
/// tables' "latent observation dimension"), the recurrent cell with `latent_state` units (the
/// tables' "latent state dimension"), and an observation decoder (one fully connected layer of
/// `decoder_hidden` with ReLU, then linear mean and softplus variance heads of `obs_dim`).
///
/// `Default` is the appendix's: encoder and decoder 120 wide, latent observation 15, latent
/// state 45 (HalfCheetah, Panda, hydraulic excavator), window 30; `obs_dim` and `act_dim` come
/// from the data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecurrentConfig {
    /// LSTM or GRU. Not a key of the config: the program's `[model] kind` (`"lstm"`, `"gru"`)
    /// says which, and a saved model records its kind beside this config.
    #[serde(skip)]
    pub cell: Cell,
    /// Observation channels `D`.
    pub obs_dim: usize,
    /// Action channels `A`.
    pub act_dim: usize,
    /// The window `H` of the imputation masks and of the evaluation context (docs/math.md (M45),
    /// (M49)); the model itself has no time scale.
    pub window: usize,
    /// Hidden width of the observation encoder (paper 120).
    pub encoder_hidden: usize,
    /// Latent observation dimension, the encoder's output (paper 15 or 30).
    pub latent_obs: usize,
    /// Latent state dimension, the cell's hidden units (paper 45 or 90).
    pub latent_state: usize,
    /// Hidden width of the observation decoder (paper 120).
    pub decoder_hidden: usize,
}

impl Default for RecurrentConfig {
    fn default() -> Self {
        Self {
            cell: Cell::Lstm,
            obs_dim: 0,
            act_dim: 0,
            window: 30,
            encoder_hidden: 120,
            latent_obs: 15,
            latent_state: 45,
            decoder_hidden: 120,
        }
    }
}

/// One row of the per-dataset table: name (as `mts3_train::preset` spells it), latent
/// observation and latent state dimension, and the paper's learning rate where it gives one.
struct Row {
    name: &'static str,
    latent_obs: usize,
    latent_state: usize,
    lr: Option<f64>,
}

const fn row(name: &'static str, latent_obs: usize, latent_state: usize, lr: Option<f64>) -> Row {
    Row {
        name,
        latent_obs,
        latent_state,
        lr,
    }
}

/// Appendix E's LSTM and GRU columns (both cells share their values in every table). The
/// simulators of `mts3-sim` take the values of the robot they stand in for (`payload-arm`:
/// Panda with loads, `hydraulic-arm`: the excavator, `wheeled-terrain`: the mobile robot). The
/// paper has no Schunk arm nor switching linear system: their sizes follow the MTS3 preset's
/// latent `m` (latent observation `m`, state `3m`, the tables' ratio), with no learning rate.
const TABLE: &[Row] = &[
    row("half-cheetah", 15, 45, Some(1e-3)),
    row("franka-kitchen", 30, 90, Some(1e-3)),
    row("maze2d", 30, 90, Some(1e-3)),
    row("panda", 15, 45, Some(3e-3)),
    row("hydraulic", 15, 45, Some(1e-3)),
    row("mobile-robot", 30, 90, Some(1e-3)),
    row("schunk", 30, 90, None),
    row("switching-lds", 15, 45, None),
    row("wheeled-terrain", 30, 90, Some(1e-3)),
    row("hydraulic-arm", 15, 45, Some(1e-3)),
    row("payload-arm", 15, 45, Some(3e-3)),
];

fn bad(field: &'static str, reason: impl Into<String>) -> ModelError {
    ModelError::Config {
        field,
        reason: reason.into(),
    }
}

impl RecurrentConfig {
    /// The same shape with another cell.
    pub fn with_cell(self, cell: Cell) -> Self {
        Self { cell, ..self }
    }

    /// The appendix's sizes for the dataset `name` (a name of `mts3_train::PRESETS`), with that
    /// preset's window `H` so that the baseline is trained and scored on MTS3's masks and
    /// contexts; `obs_dim` and `act_dim` stay 0 (they come from the data), the cell is LSTM
    /// (both cells share the tables' values: [`with_cell`](Self::with_cell)). `None` for a
    /// name the table does not know.
    pub fn for_dataset(name: &str) -> Option<Self> {
        let row = TABLE.iter().find(|r| r.name == name)?;
        let window = mts3_train::preset(name).ok()?.window;
        Some(Self {
            window,
            latent_obs: row.latent_obs,
            latent_state: row.latent_state,
            ..Self::default()
        })
    }

    /// The learning rate appendix E gives the LSTM and GRU on dataset `name` (1e-3, Panda 3e-3;
    /// the simulators take the rate of the robot they stand in for); `None` where the paper
    /// gives none (Schunk, the switching linear system, unknown names). The trainer's rate is
    /// `TrainConfig::lr`.
    pub fn paper_lr(name: &str) -> Option<f64> {
        TABLE.iter().find(|r| r.name == name)?.lr
    }

    /// The names [`for_dataset`](Self::for_dataset) knows.
    pub fn datasets() -> impl Iterator<Item = &'static str> {
        TABLE.iter().map(|r| r.name)
    }

    /// Validates every field once.
    ///
    /// # Errors
    /// [`ModelError::Config`] naming the field: a size or window of 0 or above 1 000 000, or
    /// widths whose parameters would exceed 2²⁸ scalars.
    pub fn check(self) -> Result<CheckedRecurrentConfig> {
        for (field, v) in [
            ("obs_dim", self.obs_dim),
            ("act_dim", self.act_dim),
            ("window", self.window),
            ("encoder_hidden", self.encoder_hidden),
            ("latent_obs", self.latent_obs),
            ("latent_state", self.latent_state),
            ("decoder_hidden", self.decoder_hidden),
        ] {
            if v == 0 {
                return Err(bad(field, "must be positive"));
            }
            if v > MAX_SIZE {
                return Err(bad(field, format!("{v} exceeds {MAX_SIZE}")));
            }
        }
        let window = Window::new(self.window, "window")?;
        // Sizes are ≤ 10⁶ each, so no product of two overflows a u64-sized usize; saturate
        // anyway so that a 32-bit target cannot wrap.
        let lin = |i: usize, o: usize| i.saturating_mul(o).saturating_add(o);
        let gates = match self.cell {
            Cell::Lstm => 4,
            Cell::Gru => 3,
        };
        let cell_in = self.latent_obs + 1 + self.act_dim;
        let h = self.latent_state;
        let parts = [
            (
                "encoder_hidden",
                lin(self.obs_dim + 1, self.encoder_hidden)
                    .saturating_add(lin(self.encoder_hidden, self.latent_obs)),
            ),
            (
                "latent_state",
                (gates * h).saturating_mul(cell_in.saturating_add(h).saturating_add(2)),
            ),
            (
                "decoder_hidden",
                lin(h, self.decoder_hidden)
                    .saturating_add(lin(self.decoder_hidden, self.obs_dim).saturating_mul(2)),
            ),
        ];
        let total = parts.iter().fold(0usize, |s, p| s.saturating_add(p.1));
        if total > MAX_PARAMS {
            let (field, _) = parts
                .iter()
                .max_by_key(|p| p.1)
                .copied()
                .unwrap_or(parts[1]);
            return Err(bad(
                field,
                format!("the model would hold {total} parameters, more than {MAX_PARAMS}"),
            ));
        }
        Ok(CheckedRecurrentConfig {
            config: self,
            window,
        })
    }
}

/// A [`RecurrentConfig`] whose values have been checked.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckedRecurrentConfig {
    config: RecurrentConfig,
    window: Window,
}

impl std::ops::Deref for CheckedRecurrentConfig {
    type Target = RecurrentConfig;
    fn deref(&self) -> &RecurrentConfig {
        &self.config
    }
}

impl CheckedRecurrentConfig {
    /// The unchecked config (e.g. to save it).
    pub fn as_config(&self) -> &RecurrentConfig {
        &self.config
    }

    /// The window `H`.
    pub fn window(&self) -> Window {
        self.window
    }
}
