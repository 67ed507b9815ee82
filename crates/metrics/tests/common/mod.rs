//! Helpers shared by the metrics test files; each file uses a part of them.
#![allow(dead_code)]

use mts3_metrics::{DataUnits, Forecast, Layout, MetricsConfig, MetricsParams};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// `ln 2π`, correctly rounded.
pub const LN_2PI: f64 = 1.8378770664093456;

/// The paper's evaluation settings, checked.
pub fn paper() -> MetricsConfig {
    MetricsParams::paper().check().unwrap()
}

/// A forecast of `layout` with these buffers, built without [`Forecast::new`]'s length checks so
/// that tests can hand `evaluate` buffers of the wrong size.
pub fn gauss(layout: Layout, mean: &[f32], var: &[f32]) -> Forecast {
    Forecast {
        layout,
        context: 0,
        mean: mean.to_vec(),
        var: var.to_vec(),
        diverged: Vec::new(),
    }
}

/// Owned per-channel statistics, lent to the metrics as [`DataUnits`].
pub struct Stats {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

impl Stats {
    pub fn units(&self) -> DataUnits<'_> {
        DataUnits {
            mean: &self.mean,
            std: &self.std,
        }
    }
}

/// Box–Muller standard normal from a seeded stream.
pub fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// Predictions with random means and variances, targets drawn from `N(μ, scale² v)`.
pub fn calibration_case(seed: u64, scale: f64) -> (Layout, Vec<f32>, Vec<f32>, Vec<f32>) {
    let layout = Layout::new(40, 50, 5).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut mean = Vec::with_capacity(layout.len());
    let mut var = Vec::with_capacity(layout.len());
    let mut target = Vec::with_capacity(layout.len());
    for _ in 0..layout.len() {
        let mu: f64 = rng.random_range(-3.0..3.0);
        let v: f64 = rng.random_range(0.01..4.0);
        mean.push(mu as f32);
        var.push(v as f32);
        target.push((mu + scale * v.sqrt() * normal(&mut rng)) as f32);
    }
    (layout, mean, var, target)
}
