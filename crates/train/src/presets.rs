//! Named per-dataset settings (docs/math.md §16): window `H`, sequence length, context and
//! latent size of the paper and the public code, as a starting [`TrainConfig`] (and, in
//! `mts3-ssm`, a starting MTS3 model: `ModelConfig::from_preset`).
//!
//! A preset fixes the time scales and the protocol; the data-dependent sizes (`obs_dim`,
//! `act_dim`) come from the dataset when the model is built.

use crate::config::TrainConfig;
use crate::error::{ModelError, Result};

/// The settings of one dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct Preset {
    /// Name, as accepted by [`preset`] (unique in [`TABLE`]).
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

/// A row of [`TABLE`]; the fields in the order of [`Preset`].
const fn row(
    name: &'static str,
    rate_hz: f64,
    window: usize,
    seq_len: usize,
    context_windows: usize,
    latent: usize,
    batch_size: usize,
    epochs: usize,
) -> Preset {
    Preset {
        name,
        rate_hz,
        window,
        seq_len,
        context_windows,
        latent,
        batch_size,
        epochs,
    }
}

/// The one table of dataset names and settings (docs/math.md §16): one row per dataset of the paper, the
/// Schunk arm, and the simulators of `mts3-sim` that stand in for the paper's robots. A row with a
/// simulator's name (`mts3_sim::SIMULATORS`) draws its data from that simulator; how much data
/// a simulator generates by default is the simulator's own setting (`mts3_sim::preset`).
pub const TABLE: &[Preset] = &[
    //  name               rate   H     T  ctx   m  batch epochs
    row("half-cheetah", 50.0, 15, 360, 4, 30, 1500, 1500),
    row("franka-kitchen", 50.0, 15, 180, 2, 30, 1000, 750),
    row("maze2d", 100.0, 30, 450, 2, 30, 1200, 1000),
    // Panda: context 60, horizon 180 (T = 240); hydraulics: context 150, horizon 1200.
    row("panda", 100.0, 30, 240, 2, 15, 64, 500),
    row("hydraulic", 100.0, 30, 1350, 5, 15, 64, 500),
    row("mobile-robot", 500.0, 75, 900, 2, 30, 1500, 2500),
    row("schunk", 250.0, 75, 450, 2, 30, 64, 500),
    // Simulators of mts3-sim, all at 100 Hz: H·Δt = 0.3 s.
    row("switching-lds", 100.0, 30, 300, 2, 15, 64, 200),
    row("wheeled-terrain", 100.0, 30, 450, 2, 30, 64, 200),
    row("hydraulic-arm", 100.0, 30, 1350, 5, 15, 32, 200),
    row("payload-arm", 100.0, 30, 240, 2, 15, 64, 200),
];

/// Every preset name, in the order of [`TABLE`] (taken from it, not kept a second time).
pub const PRESETS: &[&str] = &{
    let mut names = [""; TABLE.len()];
    let mut i = 0;
    while i < TABLE.len() {
        names[i] = TABLE[i].name;
        i += 1;
    }
    names
};

/// The preset called `name` (see [`TABLE`]).
pub fn preset(name: &str) -> Result<Preset> {
    TABLE
        .iter()
        .find(|p| p.name == name)
        .cloned()
        .ok_or_else(|| ModelError::Config {
            field: "preset",
            reason: format!("unknown preset `{name}`; known: {}", PRESETS.join(", ")),
        })
}

impl Preset {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_unique() {
        for (i, a) in PRESETS.iter().enumerate() {
            assert!(!PRESETS[..i].contains(a), "{a} twice");
        }
        assert_eq!(PRESETS.len(), TABLE.len());
    }

    /// The rows of the simulators agree with `mts3-sim` (a dev-dependency: `mts3-ssm` itself
    /// knows no simulator): every simulator has a row, at its own sampling rate, and its default
    /// trajectories are long enough for the row's training sequences.
    #[test]
    fn every_simulator_has_a_row_at_its_rate() {
        for name in mts3_sim::SIMULATORS {
            let p = preset(name).unwrap();
            let sim = mts3_sim::preset(name).unwrap();
            assert_eq!(p.rate_hz, sim.simulator.spec().rate_hz, "{name}");
            assert!(
                p.seq_len <= sim.steps,
                "{name}: T = {} > {}",
                p.seq_len,
                sim.steps
            );
        }
    }
}
