//! The variance calibration (docs/math.md (M55a)): on a deliberately over-confident forecast
//! (variances a ninth of the true ones) the fitted scale is the missing factor, and applying it
//! lowers the NLL and brings the 90 % coverage to 0.90; on a calibrated forecast the scale stays
//! within a tolerance of 1 and the NLL does not rise.

use mts3_metrics::{
    Forecast, Layout, MetricsConfig, MetricsParams, SCALE_RANGE, evaluate, fit_variance_scale,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const T: usize = 200;
const N: usize = 20;
const D: usize = 3;

/// Targets `y = μ + σ_d ε` with standard normal `ε` (Box–Muller), and a forecast of means `μ`
/// and variances `σ_d² · factor`.
fn forecast(factor: f64, seed: u64) -> (Forecast, Vec<f32>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let layout = Layout::new(T, N, D).unwrap();
    let sigma = [0.5f64, 1.0, 2.0];
    let (mut mean, mut var, mut y) = (vec![], vec![], vec![]);
    for i in 0..layout.len() {
        let d = i % D;
        let mu: f64 = rng.random_range(-1.0..1.0);
        let (u1, u2): (f64, f64) = (rng.random_range(1e-12..1.0), rng.random_range(0.0..1.0));
        let eps = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
        mean.push(mu as f32);
        var.push((sigma[d] * sigma[d] * factor) as f32);
        y.push((mu + sigma[d] * eps) as f32);
    }
    (Forecast::new(layout, 40, mean, var).unwrap(), y)
}

fn scores(f: &Forecast, y: &[f32]) -> (f64, f64) {
    let metrics: MetricsConfig = MetricsParams::paper().check().unwrap();
    let r = evaluate(f, y, &f.horizon().unwrap(), None, &metrics).unwrap();
    let coverage_90 = r.pooled.coverage.as_ref().unwrap()[1];
    (r.pooled.nll.unwrap(), coverage_90)
}

#[test]
fn an_over_confident_forecast_is_widened_and_its_nll_falls() {
    let (mut f, y) = forecast(1.0 / 9.0, 1);
    let scale = fit_variance_scale(&f, &y, &f.horizon().unwrap()).unwrap();
    for s in &scale {
        assert!((s - 9.0).abs() < 0.5, "{scale:?}");
    }
    let (nll_before, cov_before) = scores(&f, &y);
    f.scale_variances(&scale).unwrap();
    let (nll_after, cov_after) = scores(&f, &y);
    assert!(
        nll_after < nll_before - 1.0,
        "NLL {nll_before} → {nll_after}"
    );
    assert!(cov_before < 0.6, "{cov_before}");
    assert!(
        (cov_after - 0.9).abs() < 0.02,
        "90 % coverage {cov_before} → {cov_after}"
    );
}

#[test]
fn a_calibrated_forecast_keeps_a_scale_near_one() {
    let (mut f, y) = forecast(1.0, 2);
    let scale = fit_variance_scale(&f, &y, &f.horizon().unwrap()).unwrap();
    for s in &scale {
        assert!((s - 1.0).abs() < 0.05, "{scale:?}");
    }
    let (nll_before, _) = scores(&f, &y);
    f.scale_variances(&scale).unwrap();
    let (nll_after, cov_after) = scores(&f, &y);
    // The maximum-likelihood scale cannot raise the NLL of the data it was fitted on.
    assert!(
        nll_after <= nll_before + 1e-9,
        "NLL {nll_before} → {nll_after}"
    );
    assert!((cov_after - 0.9).abs() < 0.02, "{cov_after}");
}

#[test]
fn scales_stay_within_their_range_and_refuse_bad_input() {
    let (f, y) = forecast(1e-9, 3);
    let scale = fit_variance_scale(&f, &y, &f.horizon().unwrap()).unwrap();
    assert!(scale.iter().all(|&s| s == SCALE_RANGE.1), "{scale:?}");
    let mut bad = f.clone();
    bad.var[40 * N * D] = 0.0;
    assert!(fit_variance_scale(&bad, &y, &bad.horizon().unwrap()).is_err());
    let mut g = f.clone();
    assert!(g.scale_variances(&[1.0, 2.0]).is_err());
}
