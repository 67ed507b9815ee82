//! The Schunk setting of the speed measurements, shared by `benches/training.rs` and
//! `examples/step_instructions.rs` (each includes this file with `#[path]`; in a subfolder, so
//! that Cargo does not take it for a benchmark of its own): the sizes, the model configuration
//! and the seeded data.

#![allow(dead_code)]

use mts3_data::{Channel, Dataset, Metadata};
use mts3_ssm::ModelConfig;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The Schunk setting.
pub const B: usize = 64;
pub const T: usize = 450;
pub const D: usize = 6;
pub const A: usize = 6;
pub const M: usize = 30;
pub const H: usize = 75;
/// Sequences of the prediction benchmark and its context in windows (2 · 75 = 150 steps).
pub const N_PREDICT: usize = 79;
pub const CONTEXT_WINDOWS: usize = 2;
/// Window-mask rate of the benchmarked step: mid-curriculum (docs/math.md (M46): 0.05 … 0.75).
pub const P_TASK: f64 = 0.35;

pub fn config() -> ModelConfig {
    ModelConfig {
        obs_dim: D,
        act_dim: A,
        latent: M,
        strides: vec![H],
        encoder_hidden: 120,
        control_hidden: 120,
        abstract_hidden: 240,
        decoder_hidden: 240,
        ..ModelConfig::default()
    }
}

/// `n` sequences of `T` steps: per channel a sinusoid of seeded frequency and phase plus a
/// little noise, at the arm's 250 Hz; targets are the next observations.
pub fn dataset(n: usize, seed: u64) -> Dataset {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut channels = |n_seq: usize, dim: usize| -> Vec<f32> {
        let mut out = vec![0.0f32; n_seq * (T + 1) * dim];
        for i in 0..n_seq {
            for d in 0..dim {
                let freq = rng.random_range(0.2f64..2.0);
                let phase = rng.random_range(0.0f64..std::f64::consts::TAU);
                for t in 0..=T {
                    let x = (std::f64::consts::TAU * freq * t as f64 / 250.0 + phase).sin()
                        + 0.01 * rng.random_range(-1.0f64..1.0);
                    out[(i * (T + 1) + t) * dim + d] = x as f32;
                }
            }
        }
        out
    };
    let states = channels(n, D);
    let act_full = channels(n, A);
    let (mut obs, mut targets, mut act) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..n {
        let s = &states[i * (T + 1) * D..(i + 1) * (T + 1) * D];
        obs.extend_from_slice(&s[..T * D]);
        targets.extend_from_slice(&s[D..]);
        act.extend_from_slice(&act_full[i * (T + 1) * A..(i * (T + 1) + T) * A]);
    }
    let meta = Metadata::new(
        Channel::numbered("joint", D, ""),
        Channel::numbered("torque", A, ""),
        250.0,
        "benches/training.rs: seeded sinusoids",
    );
    Dataset::new(n, T, obs, act, targets, meta).expect("benchmark dataset")
}
