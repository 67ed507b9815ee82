//! Tests of `mts3_ssm::metrics`: special functions against mpmath values, every metric against a
//! brute-force reference and known values, calibration against seeded samples, the baseline, and
//! every error.

use mts3_data::ChannelStats;
use mts3_ssm::metrics::gaussian::{
    central_interval_z, erf, erfc, gaussian_crps, gaussian_nll, normal_cdf, normal_pdf,
    normal_quantile,
};
use mts3_ssm::metrics::{
    Bin, Layout, MeanStd, MetricsError, MetricsParams, Prediction, Report, Scored, Scores,
    evaluate, hold_last_observation, summarize_seeds,
};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const LN_2PI: f64 = 1.8378770664093456;

/// `(x, erf(x), erfc(x))`: mpmath at 40 digits, at the exact `f64` value of `x`, correctly rounded
/// to `f64` (python: `float(mp.erf(mp.mpf(float(x))))`).
const ERF_TABLE: [(f64, f64, f64); 40] = [
    (-27.0, -1.0, 2.0),
    (-6.0, -1.0, 2.0),
    (-5.0, -0.9999999999984626, 1.9999999999984626),
    (-3.0, -0.9999779095030014, 1.9999779095030015),
    (-2.5, -0.999593047982555, 1.999593047982555),
    (-1.3, -0.9340079449406524, 1.9340079449406524),
    (-1.0, -0.8427007929497149, 1.8427007929497148),
    (-0.84375, -0.7672256612323416, 1.7672256612323416),
    (-0.5, -0.5204998778130465, 1.5204998778130465),
    (-0.2, -0.22270258921047847, 1.2227025892104784),
    (-1e-20, -1.1283791670955125e-20, 1.0),
    (0.0, 0.0, 1.0),
    (1e-300, 1.1283791670955126e-300, 1.0),
    (1e-09, 1.1283791670955127e-09, 0.9999999988716208),
    (0.05, 0.05637197779701663, 0.9436280222029834),
    (0.2, 0.22270258921047847, 0.7772974107895215),
    (0.25, 0.27632639016823696, 0.7236736098317631),
    (0.3, 0.3286267594591274, 0.6713732405408726),
    (0.6, 0.6038560908479259, 0.3961439091520741),
    (0.84, 0.7651427114549945, 0.23485728854500548),
    (0.84375, 0.7672256612323416, 0.23277433876765838),
    (0.9, 0.7969082124228322, 0.20309178757716786),
    (1.0, 0.8427007929497149, 0.15729920705028513),
    (1.2, 0.9103139782296353, 0.08968602177036464),
    (1.25, 0.9229001282564583, 0.07709987174354177),
    (1.3, 0.9340079449406524, 0.06599205505934755),
    (2.0, 0.9953222650189527, 0.004677734981047266),
    (2.5, 0.999593047982555, 0.0004069520174449589),
    (
        2.857142857142857,
        0.9999466876886117,
        5.3312311388322795e-05,
    ),
    (2.86, 0.9999475988269556, 5.24011730443978e-05),
    (3.5, 0.9999992569016276, 7.430983723414128e-07),
    (4.0, 0.9999999845827421, 1.541725790028002e-08),
    (5.0, 0.9999999999984626, 1.537459794428035e-12),
    (5.9, 0.9999999999999999, 7.190409783550478e-17),
    (6.0, 1.0, 2.1519736712498913e-17),
    (7.0, 1.0, 4.183825607779414e-23),
    (10.0, 1.0, 2.088487583762545e-45),
    (15.0, 1.0, 7.212994172451207e-100),
    (20.0, 1.0, 5.395865611607901e-176),
    (26.0, 1.0, 5.663192408856143e-296),
];

#[test]
fn erf_and_erfc_match_mpmath() {
    let (mut max_abs, mut max_rel) = (0.0f64, 0.0f64);
    for &(x, e, c) in &ERF_TABLE {
        let (ge, gc) = (erf(x), erfc(x));
        let abs = (ge - e).abs();
        let rel = if c == 0.0 {
            gc.abs()
        } else {
            ((gc - c) / c).abs()
        };
        assert!(abs <= 1e-15, "erf({x}) = {ge:e}, want {e:e}");
        assert!(rel <= 4e-15, "erfc({x}) = {gc:e}, want {c:e} (rel {rel:e})");
        max_abs = max_abs.max(abs);
        max_rel = max_rel.max(rel);
        // erf is odd and erf + erfc = 1 (to rounding).
        assert_eq!(erf(-x), -ge);
        assert!((ge + gc - 1.0).abs() <= 2e-16);
    }
    println!("max |erf - mpmath| = {max_abs:e}, max rel err of erfc = {max_rel:e}");
    assert!(erf(f64::INFINITY) == 1.0 && erf(f64::NEG_INFINITY) == -1.0);
    assert!(erfc(f64::INFINITY) == 0.0 && erfc(f64::NEG_INFINITY) == 2.0);
    assert!(erf(f64::NAN).is_nan() && erfc(f64::NAN).is_nan());
}

#[test]
fn erf_matches_its_taylor_series_densely() {
    // erf(x) = 2/√π Σ (−1)^k x^{2k+1} / (k! (2k+1)), summed in f64 where it converges fast.
    for i in 0..=400 {
        let x = -1.0 + i as f64 * 0.005;
        let (mut term, mut sum) = (x, x);
        for k in 1..60 {
            term *= -x * x / k as f64;
            sum += term / (2 * k + 1) as f64;
        }
        let series = sum * 2.0 / std::f64::consts::PI.sqrt();
        assert!((erf(x) - series).abs() <= 4e-16, "x = {x}");
    }
}

#[test]
fn normal_quantile_matches_mpmath() {
    // mpmath: −√2·erfinv(1 − 2p) (findroot on ln Φ for the far tail), at the f64 value of p.
    let table = [
        (1e-300, -37.0470962993612),
        (1e-20, -9.262340089798407),
        (1e-05, -4.264890793922825),
        (0.001, -3.0902323061678136),
        (0.025, -1.9599639845400543),
        (0.3, -0.5244005127080408),
        (0.5, 0.0),
        (0.75, 0.6744897501960817),
        (0.8, 0.8416212335729144),
        (0.95, 1.6448536269514722),
        (0.975, 1.9599639845400538),
        (0.9999999, 5.199337582290661),
    ];
    for (p, z) in table {
        let got = normal_quantile(p).unwrap();
        assert!(
            (got - z).abs() <= 4e-15 * z.abs().max(1.0),
            "Φ⁻¹({p}) = {got}, want {z}"
        );
    }
    for i in 1..1000 {
        let p = i as f64 / 1000.0;
        let z = normal_quantile(p).unwrap();
        assert!(
            (normal_cdf(z) - p).abs() <= 2e-16 * p.max(1e-3) * 10.0,
            "p = {p}"
        );
    }
    for bad in [0.0, 1.0, -0.1, 1.5, f64::NAN, f64::INFINITY] {
        assert!(matches!(
            normal_quantile(bad),
            Err(MetricsError::InvalidParam { .. })
        ));
    }
}

#[test]
fn central_interval_half_widths_are_the_exact_quantiles() {
    // mpmath: √2·erfinv(level).
    for (level, z) in [
        (0.5, 0.6744897501960817),
        (0.9, 1.6448536269514729),
        (0.95, 1.959963984540054),
        (0.99, 2.5758293035489004),
    ] {
        let got = central_interval_z(level).unwrap();
        assert!((got - z).abs() <= 2e-15, "level {level}: {got}, want {z}");
        // The interval holds `level` of the mass.
        assert!((normal_cdf(got) - normal_cdf(-got) - level).abs() <= 1e-15);
    }
    for bad in [0.0, 1.0, -1.0, f64::NAN] {
        assert!(central_interval_z(bad).is_err());
    }
}

#[test]
fn normal_pdf_and_cdf_known_values() {
    assert!((normal_pdf(0.0) - 1.0 / (2.0 * std::f64::consts::PI).sqrt()).abs() < 1e-17);
    assert_eq!(normal_cdf(0.0), 0.5);
    // mpmath ncdf(1) and ncdf(−8).
    assert!((normal_cdf(1.0) - 0.8413447460685429).abs() < 2e-16);
    assert!((normal_cdf(-8.0) / 6.22096057427178e-16 - 1.0).abs() < 1e-14);
}

/// Composite Simpson's rule on `[a, b]` with `m` (even) intervals.
fn simpson(f: impl Fn(f64) -> f64, a: f64, b: f64, m: usize) -> f64 {
    let h = (b - a) / m as f64;
    let mut s = f(a) + f(b);
    for i in 1..m {
        let w = if i % 2 == 1 { 4.0 } else { 2.0 };
        s += w * f(a + i as f64 * h);
    }
    s * h / 3.0
}

#[test]
fn crps_matches_numeric_integration_of_its_definition() {
    // CRPS(F, y) = ∫ (F(x) − 1{x ≥ y})² dx, integrated on both sides of the jump at y.
    for &(y, mu, sigma) in &[
        (0.0, 0.0, 1.0),
        (1.3, -0.4, 0.7),
        (-2.0, 1.0, 2.5),
        (5.0, 0.0, 1.0),
        (0.1, 0.12, 0.01),
    ] {
        let cdf = |x: f64| normal_cdf((x - mu) / sigma);
        let (lo, hi) = (mu.min(y) - 12.0 * sigma, mu.max(y) + 12.0 * sigma);
        let left = simpson(|x| cdf(x).powi(2), lo, y, 20_000);
        let right = simpson(|x| (1.0 - cdf(x)).powi(2), y, hi, 20_000);
        let numeric = left + right;
        let closed = gaussian_crps(y, mu, sigma);
        assert!(
            (closed - numeric).abs() <= 1e-10 * numeric.max(1e-3),
            "y {y}, μ {mu}, σ {sigma}: {closed} vs {numeric}"
        );
    }
    // At y = μ the CRPS is σ(2φ(0) − 1/√π) = σ(√2 − 1)/√π.
    let at_mean = (2f64.sqrt() - 1.0) / std::f64::consts::PI.sqrt();
    assert!((gaussian_crps(0.0, 0.0, 1.0) - at_mean).abs() < 1e-16);
    // A point forecast scores its absolute error.
    assert_eq!(gaussian_crps(1.5, -0.5, 0.0), 2.0);
}

#[test]
fn nll_of_the_standard_normal() {
    assert!((gaussian_nll(0.0, 0.0, 1.0) - 0.5 * LN_2PI).abs() < 1e-16);
    assert!((gaussian_nll(3.0, 1.0, 4.0) - 0.5 * (4f64.ln() + LN_2PI + 1.0)).abs() < 1e-15);
}

fn paper() -> mts3_ssm::metrics::MetricsConfig {
    MetricsParams::paper().check().unwrap()
}

#[test]
fn standard_normal_at_the_mean_scores_half_log_two_pi_per_channel() {
    let layout = Layout::new(5, 3, 2).unwrap();
    let zeros = vec![0.0f32; layout.len()];
    let ones = vec![1.0f32; layout.len()];
    let scored = Scored::horizon(layout, 1..5).unwrap();
    let r = evaluate(
        layout,
        Prediction::gaussian(&zeros, &ones),
        &zeros,
        &scored,
        None,
        &paper(),
    )
    .unwrap();
    // NLL sums over the D = 2 channels.
    assert!((r.pooled.nll.unwrap() - LN_2PI).abs() < 1e-14);
    assert_eq!(r.pooled.rmse, 0.0);
    assert_eq!(r.pooled.coverage.as_deref(), Some(&[1.0, 1.0, 1.0][..]));
    assert_eq!(r.pooled.steps, 12);
    assert_eq!(r.pooled.values, 24);
    assert_eq!(r.origin, 1);
    assert_eq!(r.per_step.len(), 4);
}

#[test]
fn rmse_of_constant_offsets_in_data_units() {
    // Channel d is off by c_d normalized units everywhere; the normalizer's std s_d scales it.
    let layout = Layout::new(7, 4, 3).unwrap();
    let offsets = [0.5f32, -1.0, 2.0];
    let stats = ChannelStats {
        mean: vec![10.0, -3.0, 0.5],
        std: vec![2.0, 0.5, 0.25],
    };
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let target: Vec<f32> = (0..layout.len())
        .map(|_| rng.random_range(-2.0..2.0))
        .collect();
    let mean: Vec<f32> = target
        .iter()
        .enumerate()
        .map(|(i, &y)| y + offsets[i % 3])
        .collect();
    let scored = Scored::after_context(layout, 2).unwrap();
    let r = evaluate(
        layout,
        Prediction::point(&mean),
        &target,
        &scored,
        Some(&stats),
        &paper(),
    )
    .unwrap();
    let per_channel: Vec<f64> = offsets
        .iter()
        .zip(&stats.std)
        .map(|(&c, &s)| f64::from(c) * f64::from(s))
        .collect();
    let pooled = (per_channel.iter().map(|e| e * e).sum::<f64>() / 3.0).sqrt();
    assert!(
        (r.pooled.rmse - pooled).abs() < 1e-5,
        "{} vs {pooled}",
        r.pooled.rmse
    );
    for (got, want) in r.rmse_per_channel.iter().zip(&per_channel) {
        assert!((got - want.abs()).abs() < 1e-5);
    }
    for s in r.per_step.iter().flatten() {
        assert!((s.rmse - pooled).abs() < 1e-5);
    }
    // A point prediction has no probabilistic scores.
    assert!(r.pooled.nll.is_none() && r.pooled.coverage.is_none() && r.pooled.crps.is_none());
}

#[test]
fn denormalization_scales_rmse_and_crps_only() {
    let layout = Layout::new(6, 5, 2).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut draw = |lo: f32, hi: f32| -> Vec<f32> {
        (0..layout.len())
            .map(|_| rng.random_range(lo..hi))
            .collect()
    };
    let (mean, var, target) = (draw(-1.0, 1.0), draw(0.1, 2.0), draw(-1.0, 1.0));
    let scored = Scored::horizon(layout, 0..6).unwrap();
    let run = |stats: Option<&ChannelStats>| {
        evaluate(
            layout,
            Prediction::gaussian(&mean, &var),
            &target,
            &scored,
            stats,
            &paper(),
        )
        .unwrap()
    };
    let raw = run(None);
    // Same std on both channels: RMSE and CRPS scale by it; the mean shifts nothing.
    let stats = ChannelStats {
        mean: vec![100.0, -7.0],
        std: vec![3.0, 3.0],
    };
    let den = run(Some(&stats));
    assert!(den.denormalized && !raw.denormalized);
    assert!((den.pooled.rmse - 3.0 * raw.pooled.rmse).abs() < 1e-4 * den.pooled.rmse);
    let (c_raw, c_den) = (raw.pooled.crps.unwrap(), den.pooled.crps.unwrap());
    assert!((c_den - 3.0 * c_raw).abs() < 1e-12 * c_den);
    assert_eq!(den.pooled.nll, raw.pooled.nll);
    assert_eq!(den.pooled.coverage, raw.pooled.coverage);
}

#[test]
fn var_and_std_epsilons_enter_as_specified() {
    let layout = Layout::new(1, 1, 1).unwrap();
    let (mean, var, target) = ([0.0f32], [1e-8f32], [1e-4f32]);
    let scored = Scored::horizon(layout, 0..1).unwrap();
    let stats = ChannelStats {
        mean: vec![0.0],
        std: vec![1.0],
    };
    let cfg = MetricsParams::public_code().check().unwrap();
    let r = evaluate(
        layout,
        Prediction::gaussian(&mean, &var),
        &target,
        &scored,
        Some(&stats),
        &cfg,
    )
    .unwrap();
    let v = f64::from(var[0]) + 1e-8;
    let y = f64::from(target[0]);
    let want = 0.5 * (v.ln() + LN_2PI + y * y / v);
    assert!((r.pooled.nll.unwrap() - want).abs() < 1e-10 * want.abs());
    // RMSE with std + 1e-10: (1 + 1e-10)·1e-4.
    assert!((r.pooled.rmse - y * (1.0 + 1e-10)).abs() < 1e-18);
}

/// Box–Muller standard normal from a seeded stream.
fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// Predictions with random means and variances, targets drawn from `N(μ, scale² v)`.
fn calibration_case(seed: u64, scale: f64) -> (Layout, Vec<f32>, Vec<f32>, Vec<f32>) {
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

#[test]
fn coverage_of_samples_from_the_prediction_is_nominal_within_binomial_bounds() {
    let (layout, mean, var, target) = calibration_case(42, 1.0);
    let scored = Scored::after_context(layout, 0).unwrap();
    let cfg = MetricsParams::paper()
        .with_bins(Bin::consecutive(10, 40).unwrap())
        .check()
        .unwrap();
    let r = evaluate(
        layout,
        Prediction::gaussian(&mean, &var),
        &target,
        &scored,
        None,
        &cfg,
    )
    .unwrap();
    let n = r.pooled.values as f64;
    for (&p, &c) in [0.5, 0.9, 0.95]
        .iter()
        .zip(r.pooled.coverage.as_ref().unwrap())
    {
        // 4 binomial standard deviations.
        let bound = 4.0 * (p * (1.0 - p) / n).sqrt();
        assert!(
            (c - p).abs() <= bound,
            "level {p}: coverage {c}, bound {bound}"
        );
    }
    for b in &r.bins {
        let s = b.scores.as_ref().unwrap();
        let n = s.values as f64;
        for (&p, &c) in [0.5, 0.9, 0.95].iter().zip(s.coverage.as_ref().unwrap()) {
            assert!((c - p).abs() <= 4.0 * (p * (1.0 - p) / n).sqrt());
        }
    }
    // The expected NLL of a calibrated Gaussian is ½(E ln v + ln 2π + 1) per channel.
    let mean_ln_v: f64 = var.iter().map(|&v| f64::from(v).ln()).sum::<f64>() / layout.len() as f64;
    let expected = 5.0 * 0.5 * (mean_ln_v + LN_2PI + 1.0);
    // Var of ½ z² is ½ per value; 5 channels per step, 2000 steps.
    let sd = (5.0f64 * 0.5 / 2000.0).sqrt();
    assert!((r.pooled.nll.unwrap() - expected).abs() <= 4.0 * sd);
}

#[test]
fn overconfident_predictions_undercover() {
    // Targets spread twice as wide as predicted: 50 % intervals cover ≈ 26 %, 95 % ≈ 67 %.
    let (layout, mean, var, target) = calibration_case(7, 2.0);
    let scored = Scored::after_context(layout, 0).unwrap();
    let r = evaluate(
        layout,
        Prediction::gaussian(&mean, &var),
        &target,
        &scored,
        None,
        &paper(),
    )
    .unwrap();
    let cov = r.pooled.coverage.unwrap();
    let n = r.pooled.values as f64;
    for (k, &level) in [0.5, 0.9, 0.95].iter().enumerate() {
        let z = central_interval_z(level).unwrap() / 2.0;
        let p = normal_cdf(z) - normal_cdf(-z);
        assert!((cov[k] - p).abs() <= 4.0 * (p * (1.0 - p) / n).sqrt());
        assert!(cov[k] < level - 0.2);
    }
}

#[test]
fn masks_select_what_is_scored_and_unscored_values_are_not_read() {
    let layout = Layout::new(4, 3, 2).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut mean: Vec<f32> = (0..layout.len())
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let mut var: Vec<f32> = (0..layout.len())
        .map(|_| rng.random_range(0.5..1.5))
        .collect();
    let mut target: Vec<f32> = (0..layout.len())
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    // Score (t=1, n=2), (t=3, n=0), (t=3, n=1).
    let mut mask = vec![false; 12];
    mask[3 + 2] = true;
    mask[9] = true;
    mask[10] = true;
    let scored = Scored::from_mask(layout, &mask).unwrap();
    assert_eq!(
        (scored.origin(), scored.count(), scored.horizon_len()),
        (1, 3, 3)
    );
    assert!(scored.is_scored(1, 2) && !scored.is_scored(1, 1) && !scored.is_scored(9, 0));
    let run = |mean: &[f32], var: &[f32], target: &[f32]| {
        evaluate(
            layout,
            Prediction::gaussian(mean, var),
            target,
            &scored,
            None,
            &paper(),
        )
        .unwrap()
    };
    let before = run(&mean, &var, &target);
    // Garbage at unscored pairs changes nothing.
    for t in 0..4 {
        for n in 0..3 {
            if !mask[t * 3 + n] {
                for d in 0..2 {
                    let i = layout.index(t, n, d);
                    mean[i] = f32::NAN;
                    var[i] = -1.0;
                    target[i] = f32::INFINITY;
                }
            }
        }
    }
    let after = run(&mean, &var, &target);
    assert_eq!(before, after);
    // Horizon step 2 (t = 2) has nothing scored.
    assert!(after.per_step[1].is_none());
    assert_eq!(after.per_step[0].as_ref().unwrap().steps, 1);
    assert_eq!(after.per_step[2].as_ref().unwrap().steps, 2);
    // By hand: RMSE over the 6 scored values.
    let idx: Vec<usize> = [(1, 2), (3, 0), (3, 1)]
        .iter()
        .flat_map(|&(t, n)| (0..2).map(move |d| layout.index(t, n, d)))
        .collect();
    let sq: f64 = idx
        .iter()
        .map(|&i| (f64::from(mean[i]) - f64::from(target[i])).powi(2))
        .sum();
    assert!((after.pooled.rmse - (sq / 6.0).sqrt()).abs() < 1e-12);

    // The complement of an observation mask; counting from origin 0.
    let observed: Vec<bool> = mask.iter().map(|&m| !m).collect();
    let unobserved = Scored::unobserved(layout, &observed).unwrap();
    assert_eq!(unobserved.mask(), &mask[..]);
    let absolute = unobserved.with_origin(0).unwrap();
    assert_eq!((absolute.origin(), absolute.horizon_len()), (0, 4));
    let r0 = run(&mean, &var, &target);
    assert_eq!(r0.pooled, after.pooled);
    assert!(matches!(
        Scored::from_mask(layout, &mask).unwrap().with_origin(2),
        Err(MetricsError::InvalidParam { .. })
    ));
}

#[test]
fn bins_partition_and_slide_over_the_horizon() {
    let b = Bin::consecutive(50, 135).unwrap();
    assert_eq!(
        b,
        vec![
            Bin::new(1, 50).unwrap(),
            Bin::new(51, 100).unwrap(),
            Bin::new(101, 135).unwrap()
        ]
    );
    let s = Bin::sliding(50, 25, 135).unwrap();
    assert_eq!(s.len(), 4);
    assert_eq!((s[3].first, s[3].last), (76, 125));
    assert!(Bin::new(0, 3).is_err() && Bin::new(5, 4).is_err());
    assert!(Bin::consecutive(0, 10).is_err() && Bin::sliding(5, 0, 10).is_err());
    assert!(Bin::sliding(11, 1, 10).is_err());
}

#[test]
fn bins_beyond_the_horizon_are_empty_not_errors() {
    let layout = Layout::new(10, 1, 1).unwrap();
    let v = vec![1.0f32; 10];
    let scored = Scored::after_context(layout, 4).unwrap();
    let cfg = MetricsParams::paper()
        .with_bins(vec![
            Bin::new(1, 3).unwrap(),
            Bin::new(5, 9).unwrap(),
            Bin::new(7, 9).unwrap(),
        ])
        .check()
        .unwrap();
    let r = evaluate(
        layout,
        Prediction::gaussian(&v, &v),
        &v,
        &scored,
        None,
        &cfg,
    )
    .unwrap();
    assert_eq!(r.bins[0].scores.as_ref().unwrap().steps, 3);
    assert_eq!(r.bins[1].scores.as_ref().unwrap().steps, 2); // steps 5, 6 of a 6-step horizon
    assert!(r.bins[2].scores.is_none());
    let md = r.to_markdown();
    assert!(md.contains("| 7–9 | 0 | – |"), "{md}");
}

#[test]
fn hold_last_observation_holds_the_context_and_scores_like_a_model() {
    // A ramp o_t = t on one channel, targets o_{t+1}; context of 3 steps, then masked.
    let layout = Layout::new(8, 2, 1).unwrap();
    let mut obs = vec![0.0f32; 16];
    let mut target = vec![0.0f32; 16];
    for t in 0..8 {
        for n in 0..2 {
            obs[t * 2 + n] = (t + 10 * n) as f32;
            target[t * 2 + n] = (t + 1 + 10 * n) as f32;
        }
    }
    let mut observed = vec![true; 16];
    observed[6..].fill(false);
    // Unobserved values are never read.
    for o in &mut obs[6..] {
        *o = f32::NAN;
    }
    let held = hold_last_observation(layout, &obs, &observed).unwrap();
    for t in 0..8 {
        for n in 0..2 {
            let want = (t.min(2) + 10 * n) as f32;
            assert_eq!(held[t * 2 + n], want, "t {t}, n {n}");
        }
    }
    // Horizon steps 3..8: error at step t is (t + 1) − 2, so RMSE² = mean of 2², …, 7².
    let scored = Scored::after_context(layout, 3).unwrap();
    let r = evaluate(
        layout,
        Prediction::point(&held),
        &target,
        &scored,
        None,
        &paper(),
    )
    .unwrap();
    let want = ((4 + 9 + 16 + 25 + 36) as f64 / 5.0).sqrt();
    assert!((r.pooled.rmse - want).abs() < 1e-12);
    let curve = r.curve(|s| Some(s.rmse));
    assert_eq!(
        curve,
        vec![Some(2.0), Some(3.0), Some(4.0), Some(5.0), Some(6.0)]
    );

    // Interleaved observations: each step holds the latest one.
    let observed = [
        true, true, false, true, true, false, false, false, true, false, false, false, false, true,
        false, false,
    ];
    let obs: Vec<f32> = (0..16).map(|i| i as f32).collect();
    let held = hold_last_observation(layout, &obs, &observed).unwrap();
    assert_eq!(
        held,
        vec![
            0., 1., 0., 3., 4., 3., 4., 3., 8., 3., 8., 3., 8., 13., 8., 13.
        ]
    );
}

#[test]
fn hold_last_observation_errors() {
    let layout = Layout::new(3, 2, 1).unwrap();
    let obs = [0.0f32; 6];
    let observed = [true, false, false, true, false, false];
    assert_eq!(
        hold_last_observation(layout, &obs, &observed),
        Err(MetricsError::NoObservation {
            sequence: 1,
            step: 0
        })
    );
    assert!(matches!(
        hold_last_observation(layout, &obs[..5], &[true; 6]),
        Err(MetricsError::Shape { .. })
    ));
    assert!(matches!(
        hold_last_observation(layout, &obs, &[true; 5]),
        Err(MetricsError::Shape { .. })
    ));
    let mut bad = obs;
    bad[3] = f32::NAN;
    assert!(matches!(
        hold_last_observation(layout, &bad, &[true; 6]),
        Err(MetricsError::NonFinite {
            step: 1,
            sequence: 1,
            channel: 0,
            ..
        })
    ));
}

#[test]
fn bad_inputs_are_typed_errors() {
    let layout = Layout::new(3, 2, 2).unwrap();
    let ok = vec![0.5f32; 12];
    let scored = Scored::horizon(layout, 1..3).unwrap();
    let cfg = paper();
    let eval = |mean: &[f32], var: &[f32], target: &[f32]| {
        evaluate(
            layout,
            Prediction::gaussian(mean, var),
            target,
            &scored,
            None,
            &cfg,
        )
    };
    assert!(matches!(
        eval(&ok[..11], &ok, &ok),
        Err(MetricsError::Shape { .. })
    ));
    assert!(matches!(
        eval(&ok, &ok[..11], &ok),
        Err(MetricsError::Shape { .. })
    ));
    assert!(matches!(
        eval(&ok, &ok, &ok[..11]),
        Err(MetricsError::Shape { .. })
    ));
    let mut nan = ok.clone();
    nan[layout.index(2, 1, 1)] = f32::NAN;
    assert!(matches!(
        eval(&nan, &ok, &ok),
        Err(MetricsError::NonFinite {
            what: "predicted means",
            step: 2,
            sequence: 1,
            channel: 1,
            ..
        })
    ));
    assert!(matches!(
        eval(&ok, &ok, &nan),
        Err(MetricsError::NonFinite {
            what: "targets",
            ..
        })
    ));
    assert!(matches!(
        eval(&ok, &nan, &ok),
        Err(MetricsError::NonFinite { .. })
    ));
    for v in [0.0f32, -1e-3] {
        let mut var = ok.clone();
        var[layout.index(1, 0, 0)] = v;
        assert!(matches!(
            eval(&ok, &var, &ok),
            Err(MetricsError::NonPositiveVariance {
                step: 1,
                sequence: 0,
                channel: 0,
                ..
            })
        ));
    }
    // A scored set built for another layout.
    let other = Scored::horizon(Layout::new(3, 3, 2).unwrap(), 0..3).unwrap();
    assert!(matches!(
        evaluate(layout, Prediction::point(&ok), &ok, &other, None, &cfg),
        Err(MetricsError::Shape { .. })
    ));
    // Statistics of the wrong size or with a zero std.
    for stats in [
        ChannelStats {
            mean: vec![0.0],
            std: vec![1.0],
        },
        ChannelStats {
            mean: vec![0.0, 0.0],
            std: vec![1.0, 0.0],
        },
        ChannelStats {
            mean: vec![f32::NAN, 0.0],
            std: vec![1.0, 1.0],
        },
    ] {
        assert!(
            evaluate(
                layout,
                Prediction::point(&ok),
                &ok,
                &scored,
                Some(&stats),
                &cfg
            )
            .is_err()
        );
    }
    // Empty layouts, ranges and masks.
    assert!(matches!(
        Layout::new(0, 1, 1),
        Err(MetricsError::Empty { .. })
    ));
    assert!(matches!(
        Scored::horizon(layout, 2..2),
        Err(MetricsError::Empty { .. })
    ));
    assert!(matches!(
        Scored::horizon(layout, 1..4),
        Err(MetricsError::InvalidParam { .. })
    ));
    assert!(matches!(
        Scored::from_mask(layout, &[false; 6]),
        Err(MetricsError::Empty { .. })
    ));
    assert!(matches!(
        Scored::from_mask(layout, &[true; 5]),
        Err(MetricsError::Shape { .. })
    ));
    assert!(matches!(
        Scored::unobserved(layout, &[true; 6]),
        Err(MetricsError::Empty { .. })
    ));
    // Parameters.
    for p in [
        MetricsParams {
            var_epsilon: -1.0,
            ..MetricsParams::paper()
        },
        MetricsParams {
            std_epsilon: f64::NAN,
            ..MetricsParams::paper()
        },
        MetricsParams::paper().with_coverage_levels(vec![0.5, 1.0]),
        MetricsParams::paper().with_bins(vec![Bin { first: 0, last: 2 }]),
    ] {
        assert!(matches!(p.check(), Err(MetricsError::InvalidParam { .. })));
    }
}

#[test]
fn report_serializes_and_renders_a_table() {
    let (layout, mean, var, target) = calibration_case(1, 1.0);
    let scored = Scored::after_context(layout, 10).unwrap();
    let cfg = MetricsParams::paper()
        .with_bins(vec![Bin::new(1, 10).unwrap(), Bin::new(21, 30).unwrap()])
        .check()
        .unwrap();
    let r: Report = evaluate(
        layout,
        Prediction::gaussian(&mean, &var),
        &target,
        &scored,
        None,
        &cfg,
    )
    .unwrap();
    let json = serde_json::to_value(&r).unwrap();
    assert_eq!(json["per_step"].as_array().unwrap().len(), 30);
    assert_eq!(json["bins"][1]["bin"]["first"], 21);
    assert!(json["pooled"]["nll"].is_f64());
    let md = r.to_markdown();
    let lines: Vec<&str> = md.lines().collect();
    assert_eq!(lines.len(), 5, "{md}");
    assert_eq!(
        lines[0],
        "| horizon steps | values | RMSE | NLL | cov 50 % | cov 90 % | cov 95 % | CRPS |"
    );
    assert!(lines[2].starts_with("| 1–10 | 2500 |"));
    assert!(lines[4].starts_with("| all (1–30) | 7500 |"), "{md}");
    // A point prediction renders dashes for the probabilistic columns.
    let p = evaluate(
        layout,
        Prediction::point(&mean),
        &target,
        &scored,
        None,
        &cfg,
    )
    .unwrap();
    assert!(
        p.to_markdown()
            .lines()
            .nth(4)
            .unwrap()
            .ends_with("| – | – | – | – | – |")
    );
    let json = serde_json::to_value(&p).unwrap();
    assert!(json["pooled"]["nll"].is_null());
}

/// Brute-force metrics of the pairs `(t, n)` for which `keep(t, n)`, straight from the formulas.
fn reference(
    layout: Layout,
    mean: &[f32],
    var: &[f32],
    target: &[f32],
    mask: &[bool],
    stats: &ChannelStats,
    eps: f64,
    keep: impl Fn(usize) -> bool,
) -> Option<Scores> {
    let (tn, nn, dn) = (layout.steps(), layout.sequences(), layout.channels());
    let z: Vec<f64> = [0.5, 0.9, 0.95]
        .iter()
        .map(|&p| central_interval_z(p).unwrap())
        .collect();
    let (mut steps, mut sq, mut nll, mut crps) = (0usize, 0.0f64, 0.0f64, 0.0f64);
    let mut hits = [0usize; 3];
    for t in 0..tn {
        if !keep(t) {
            continue;
        }
        for n in 0..nn {
            if !mask[t * nn + n] {
                continue;
            }
            steps += 1;
            for d in 0..dn {
                let i = (t * nn + n) * dn + d;
                let (y, mu, v) = (
                    f64::from(target[i]),
                    f64::from(mean[i]),
                    f64::from(var[i]) + eps,
                );
                let (m, s) = (f64::from(stats.mean[d]), f64::from(stats.std[d]));
                sq += ((mu * s + m) - (y * s + m)).powi(2);
                nll += 0.5 * (v.ln() + LN_2PI + (y - mu).powi(2) / v);
                crps += s * gaussian_crps(y, mu, v.sqrt());
                for k in 0..3 {
                    if (y - mu).abs() <= z[k] * v.sqrt() {
                        hits[k] += 1;
                    }
                }
            }
        }
    }
    if steps == 0 {
        return None;
    }
    let values = steps * dn;
    Some(Scores {
        steps,
        values,
        rmse: (sq / values as f64).sqrt(),
        nll: Some(nll / steps as f64),
        coverage: Some(hits.iter().map(|&h| h as f64 / values as f64).collect()),
        crps: Some(crps / values as f64),
    })
}

fn assert_close(got: &Option<Scores>, want: &Option<Scores>) {
    match (got, want) {
        (None, None) => {}
        (Some(g), Some(w)) => {
            assert_eq!((g.steps, g.values), (w.steps, w.values));
            let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * b.abs().max(1.0);
            assert!(close(g.rmse, w.rmse), "rmse {} vs {}", g.rmse, w.rmse);
            assert!(close(g.nll.unwrap(), w.nll.unwrap()));
            assert!(close(g.crps.unwrap(), w.crps.unwrap()));
            assert_eq!(g.coverage, w.coverage);
        }
        _ => panic!("scored sets differ: {got:?} vs {want:?}"),
    }
}

proptest! {
    #[test]
    fn evaluate_matches_the_brute_force_reference(
        (t_len, n_len, d_len) in (1usize..8, 1usize..4, 1usize..4),
        seed in any::<u64>(),
        eps in prop::sample::select(vec![0.0, 1e-8, 0.3]),
        (width, stride) in (1usize..4, 1usize..3),
    ) {
        let layout = Layout::new(t_len, n_len, d_len).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let len = layout.len();
        let mean: Vec<f32> = (0..len).map(|_| rng.random_range(-3.0..3.0)).collect();
        let var: Vec<f32> = (0..len).map(|_| rng.random_range(0.01..4.0)).collect();
        let target: Vec<f32> = (0..len).map(|_| rng.random_range(-3.0..3.0)).collect();
        let mask: Vec<bool> = (0..t_len * n_len).map(|_| rng.random_bool(0.6)).collect();
        let stats = ChannelStats {
            mean: (0..d_len).map(|_| rng.random_range(-5.0..5.0)).collect(),
            std: (0..d_len).map(|_| rng.random_range(0.1..3.0)).collect(),
        };
        let Ok(scored) = Scored::from_mask(layout, &mask) else {
            prop_assert!(mask.iter().all(|&m| !m));
            return Ok(());
        };
        let origin = scored.origin();
        let horizon = t_len - origin;
        let mut bins = Bin::sliding(width.min(horizon), stride, horizon).unwrap();
        bins.push(Bin::new(1, horizon + 2).unwrap());
        let cfg = MetricsParams { var_epsilon: eps, ..MetricsParams::paper() }
            .with_bins(bins.clone())
            .check()
            .unwrap();
        let r = evaluate(layout, Prediction::gaussian(&mean, &var), &target, &scored, Some(&stats), &cfg).unwrap();
        let reference = |keep: &dyn Fn(usize) -> bool| {
            reference(layout, &mean, &var, &target, &mask, &stats, eps, keep)
        };
        assert_close(&Some(r.pooled.clone()), &reference(&|_| true));
        prop_assert_eq!(r.per_step.len(), horizon);
        for (h, s) in r.per_step.iter().enumerate() {
            assert_close(s, &reference(&|t| t == origin + h));
        }
        for (b, bs) in bins.iter().zip(&r.bins) {
            prop_assert_eq!(*b, bs.bin);
            assert_close(&bs.scores, &reference(&|t| t + 1 >= origin + b.first && t < origin + b.last));
        }
        // The last bin covers everything.
        assert_close(&r.bins.last().unwrap().scores, &Some(r.pooled.clone()));
    }
}

#[test]
fn seed_summaries_are_mean_and_sample_std_over_reports() {
    // Three "seeds" off by 1, 2, 3 units everywhere: RMSE 2 ± 1 in every bin and pooled.
    let layout = Layout::new(6, 2, 1).unwrap();
    let target = vec![0.0f32; 12];
    let var = vec![1.0f32; 12];
    let scored = Scored::after_context(layout, 2).unwrap();
    let bins = vec![
        Bin::new(1, 2).unwrap(),
        Bin::new(3, 4).unwrap(),
        Bin::new(9, 9).unwrap(),
    ];
    let cfg = MetricsParams::paper()
        .with_bins(bins.clone())
        .check()
        .unwrap();
    let reports: Vec<Report> = [1.0f32, 2.0, 3.0]
        .iter()
        .map(|&c| {
            let mean = vec![c; 12];
            evaluate(
                layout,
                Prediction::gaussian(&mean, &var),
                &target,
                &scored,
                None,
                &cfg,
            )
            .unwrap()
        })
        .collect();
    let s = summarize_seeds(&reports).unwrap();
    assert_eq!(s.seeds, 3);
    assert_eq!(s.rows.len(), 4);
    for row in [&s.rows[0], &s.rows[1], &s.rows[3]] {
        assert_eq!(
            row.rmse,
            Some(MeanStd {
                mean: 2.0,
                std: 1.0
            })
        );
        // NLL per step ½(ln 2π + c²): mean ½ ln 2π + 14/6, std of c²/2 = ½·√(((1−14/3)² + …)/2).
        let nll = row.nll.unwrap();
        assert!((nll.mean - (0.5 * LN_2PI + 14.0 / 6.0)).abs() < 1e-12);
        let c2 = [1.0f64, 4.0, 9.0];
        let m = 14.0 / 3.0;
        let sd = 0.5 * (c2.iter().map(|v| (v - m).powi(2)).sum::<f64>() / 2.0).sqrt();
        assert!((nll.std - sd).abs() < 1e-12);
        assert_eq!(row.coverage.as_ref().unwrap().len(), 3);
    }
    // Bin 9–9 is beyond the 4-step horizon: nothing to summarize.
    assert_eq!(s.rows[2].rmse, None);
    let md = s.to_markdown();
    assert!(md.contains("| 1–2 | 2.000 ± 1.000 |"), "{md}");
    assert!(md.contains("| 9–9 | – | – |"), "{md}");
    assert_eq!(
        MeanStd::of(&[5.0]).unwrap(),
        MeanStd {
            mean: 5.0,
            std: 0.0
        }
    );
    assert!(MeanStd::of(&[]).is_err());

    // Point predictions summarize RMSE only; mixing settings is refused.
    let point = evaluate(
        layout,
        Prediction::point(&target),
        &target,
        &scored,
        None,
        &cfg,
    )
    .unwrap();
    let mixed = summarize_seeds(&[reports[0].clone(), point]).unwrap();
    assert!(mixed.rows[3].rmse.is_some() && mixed.rows[3].nll.is_none());
    let other = MetricsParams::paper().check().unwrap();
    let unbinned = evaluate(
        layout,
        Prediction::point(&target),
        &target,
        &scored,
        None,
        &other,
    )
    .unwrap();
    assert!(matches!(
        summarize_seeds(&[reports[0].clone(), unbinned]),
        Err(MetricsError::InvalidParam { .. })
    ));
    assert!(matches!(
        summarize_seeds(&[]),
        Err(MetricsError::Empty { .. })
    ));
    assert!(serde_json::to_string(&s).unwrap().contains("\"seeds\":3"));
}
