//! Named per-dataset settings (SPEC §8): window `H`, sequence length, context and latent size
//! of the paper and the public code, as a starting [`ModelConfig`] and [`TrainConfig`].
//!
//! A preset fixes the time scales and the protocol; the data-dependent sizes (`obs_dim`,
//! `act_dim`) come from the dataset with [`Preset::model_config`].

use crate::config::ModelConfig;
use crate::error::{Result, SsmError};
use crate::train::TrainConfig;

/// The settings of one dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct Preset {
    /// Name, as accepted by [`preset`].
    pub name: &'static str,
    /// Sampling rate of the data in Hz.
    pub rate_hz: f64,
    /// Slow-scale window `H` (paper rule: `H·Δt ≈ 0.3 s`).
    pub window: usize,
    /// Sequence length `T` used for training windows (a multiple of `window`).
    pub seq_len: usize,
    /// Observed context in windows for the long-horizon protocol.
    pub context_windows: usize,
    /// Latent size `m`.
    pub latent: usize,
    /// Batch size.
    pub batch_size: usize,
    /// Epochs of the public code (or our choice where none is given).
    pub epochs: usize,
}

/// Every preset name, one per dataset of SPEC §8, the Schunk arm, and the simulators that stand
/// in for the paper's robots (`mts3-sim`).
pub const PRESETS: &[&str] = &[
    "half-cheetah",
    "franka-kitchen",
    "maze2d",
    "panda",
    "hydraulic",
    "mobile-robot",
    "schunk",
    "switching-lds",
    "wheeled-terrain",
    "hydraulic-arm",
    "payload-arm",
];

/// The preset called `name` (see [`PRESETS`]).
pub fn preset(name: &str) -> Result<Preset> {
    // (rate, H, T, context windows, m, batch, epochs)
    let (rate_hz, window, seq_len, context_windows, latent, batch_size, epochs) = match name {
        "half-cheetah" => (50.0, 15, 360, 4, 30, 1500, 1500),
        "franka-kitchen" => (50.0, 15, 180, 2, 30, 1000, 750),
        "maze2d" => (100.0, 30, 450, 2, 30, 1200, 1000),
        // Panda: context 60, horizon 180 (T = 240); hydraulics: context 150, horizon 1200.
        "panda" => (100.0, 30, 240, 2, 15, 64, 500),
        "hydraulic" => (100.0, 30, 1350, 5, 15, 64, 500),
        "mobile-robot" => (500.0, 75, 900, 2, 30, 1500, 2500),
        "schunk" => (250.0, 75, 450, 2, 30, 64, 500),
        // Simulators of mts3-sim, all at 100 Hz: H·Δt = 0.3 s.
        "switching-lds" => (100.0, 30, 300, 2, 15, 64, 200),
        "wheeled-terrain" => (100.0, 30, 450, 2, 30, 64, 200),
        "hydraulic-arm" => (100.0, 30, 1350, 5, 15, 32, 200),
        "payload-arm" => (100.0, 30, 240, 2, 15, 64, 200),
        _ => {
            return Err(SsmError::Config {
                field: "preset",
                reason: format!("unknown preset `{name}`; known: {}", PRESETS.join(", ")),
            });
        }
    };
    let name = PRESETS.iter().copied().find(|p| *p == name).unwrap_or("");
    Ok(Preset {
        name,
        rate_hz,
        window,
        seq_len,
        context_windows,
        latent,
        batch_size,
        epochs,
    })
}

impl Preset {
    /// The two-level model of this preset for data with `obs_dim` observation and `act_dim`
    /// action channels (paper hidden sizes and compat defaults).
    pub fn model_config(&self, obs_dim: usize, act_dim: usize) -> ModelConfig {
        ModelConfig {
            obs_dim,
            act_dim,
            latent: self.latent,
            strides: vec![self.window],
            tbptt: self.window,
            ..ModelConfig::default()
        }
    }

    /// The one-level model (action-conditional RKN) with the same window for masks and truncation.
    pub fn one_level_config(&self, obs_dim: usize, act_dim: usize) -> ModelConfig {
        ModelConfig {
            strides: vec![],
            ..self.model_config(obs_dim, act_dim)
        }
    }

    /// Training settings: paper optimiser and curriculum, this preset's batch size and epochs.
    pub fn train_config(&self) -> TrainConfig {
        TrainConfig {
            epochs: self.epochs,
            batch_size: self.batch_size,
            context_windows: self.context_windows,
            ..TrainConfig::default()
        }
    }
}
