//! `mts3_metrics::evaluate`: every metric against a brute-force reference and known values,
//! calibration against seeded samples, masks and bins.

use crate::common::{LN_2PI, Stats, calibration_case, gauss, paper};
use mts3_metrics::gaussian::{central_interval_z, gaussian_crps, normal_cdf};
use mts3_metrics::{
    Bin, DataUnits, Layout, MetricsError, MetricsParams, Scored, Scores, evaluate, evaluate_point,
    mean_nll, mean_nll_and_coverage_90,
};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[test]
fn standard_normal_at_the_mean_scores_half_log_two_pi_per_channel() {
    let layout = Layout::new(5, 3, 2).unwrap();
    let zeros = vec![0.0f32; layout.len()];
    let ones = vec![1.0f32; layout.len()];
    let scored = Scored::horizon(layout, 1..5).unwrap();
    let r = evaluate(
        &gauss(layout, &zeros, &ones),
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
    let stats = Stats {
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
    let r = evaluate_point(
        layout,
        &mean,
        &target,
        &scored,
        Some(stats.units()),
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
    let run = |stats: Option<DataUnits<'_>>| {
        evaluate(
            &gauss(layout, &mean, &var),
            &target,
            &scored,
            stats,
            &paper(),
        )
        .unwrap()
    };
    let raw = run(None);
    // Same std on both channels: RMSE and CRPS scale by it; the mean shifts nothing.
    let stats = Stats {
        mean: vec![100.0, -7.0],
        std: vec![3.0, 3.0],
    };
    let den = run(Some(stats.units()));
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
    let stats = Stats {
        mean: vec![0.0],
        std: vec![1.0],
    };
    let cfg = MetricsParams::public_code().check().unwrap();
    let r = evaluate(
        &gauss(layout, &mean, &var),
        &target,
        &scored,
        Some(stats.units()),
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

#[test]
fn coverage_of_samples_from_the_prediction_is_nominal_within_binomial_bounds() {
    let (layout, mean, var, target) = calibration_case(42, 1.0);
    let scored = Scored::after_context(layout, 0).unwrap();
    let cfg = MetricsParams::paper()
        .with_bins(Bin::consecutive(10, 40).unwrap())
        .check()
        .unwrap();
    let r = evaluate(&gauss(layout, &mean, &var), &target, &scored, None, &cfg).unwrap();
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
        &gauss(layout, &mean, &var),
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
        evaluate(&gauss(layout, mean, var), target, &scored, None, &paper()).unwrap()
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
    let r = evaluate(&gauss(layout, &v, &v), &v, &scored, None, &cfg).unwrap();
    assert_eq!(r.bins[0].scores.as_ref().unwrap().steps, 3);
    assert_eq!(r.bins[1].scores.as_ref().unwrap().steps, 2); // steps 5, 6 of a 6-step horizon
    assert!(r.bins[2].scores.is_none());
    let md = r.to_markdown();
    assert!(md.contains("| 7–9 | 0 | – |"), "{md}");
}

/// Brute-force metrics of the pairs `(t, n)` for which `keep(t, n)`, straight from the formulas.
fn reference(
    layout: Layout,
    mean: &[f32],
    var: &[f32],
    target: &[f32],
    mask: &[bool],
    stats: &Stats,
    eps: f64,
    keep: impl Fn(usize) -> bool,
) -> Option<Scores> {
    let (tn, nn, dn) = (layout.steps(), layout.sequences(), layout.channels());
    let z: Vec<f64> = [0.5, 0.9, 0.95]
        .iter()
        .map(|&p| central_interval_z(p).unwrap())
        .collect();
    let (mut steps, mut sq, mut nll, mut crps) = (0usize, 0.0f64, 0.0f64, 0.0f64);
    let (mut sq_norm, mut crps_norm) = (0.0f64, 0.0f64);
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
                sq_norm += (mu - y).powi(2);
                nll += 0.5 * (v.ln() + LN_2PI + (y - mu).powi(2) / v);
                crps += s * gaussian_crps(y, mu, v.sqrt());
                crps_norm += gaussian_crps(y, mu, v.sqrt());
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
        rmse_normalized: Some((sq_norm / values as f64).sqrt()),
        nll: Some(nll / steps as f64),
        coverage: Some(hits.iter().map(|&h| h as f64 / values as f64).collect()),
        crps: Some(crps / values as f64),
        crps_normalized: Some(crps_norm / values as f64),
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
            assert!(close(
                g.rmse_normalized.unwrap(),
                w.rmse_normalized.unwrap()
            ));
            assert!(close(
                g.crps_normalized.unwrap(),
                w.crps_normalized.unwrap()
            ));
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
        let stats = Stats {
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
        let r = evaluate(
        &gauss(layout, &mean, &var), &target, &scored, Some(stats.units()), &cfg).unwrap();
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

proptest! {
    /// Validation's [`mean_nll`] is [`evaluate`]'s pooled NLL: the same formula over the same
    /// values, summed in another order.
    #[test]
    fn mean_nll_is_the_pooled_nll_of_evaluate(
        (t_len, n_len, d_len) in (1usize..8, 1usize..4, 1usize..4),
        seed in any::<u64>(),
        eps in prop::sample::select(vec![0.0, 1e-8, 0.3]),
        context in 0usize..7,
    ) {
        let layout = Layout::new(t_len, n_len, d_len).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let len = layout.len();
        let mean: Vec<f32> = (0..len).map(|_| rng.random_range(-3.0..3.0)).collect();
        let var: Vec<f32> = (0..len).map(|_| rng.random_range(0.01..4.0)).collect();
        let target: Vec<f32> = (0..len).map(|_| rng.random_range(-3.0..3.0)).collect();
        let f = gauss(layout, &mean, &var);
        let f = mts3_metrics::Forecast { context: context.min(t_len - 1), ..f };
        let scored = f.horizon().unwrap();
        let cfg = MetricsParams { var_epsilon: eps, ..MetricsParams::paper() }.check().unwrap();
        let scores = evaluate(&f, &target, &scored, None, &cfg).unwrap().pooled;
        let pooled = scores.nll.unwrap();
        let nll = mean_nll(&f, &target, &scored, eps).unwrap();
        prop_assert!((nll - pooled).abs() <= 1e-12 * pooled.abs().max(1.0), "{nll} vs {pooled}");
        // The epoch's validation pair: the same NLL to the bit, and the 90 % coverage that
        // evaluate pools (its levels are 50 / 90 / 95 %).
        let (nll2, coverage) = mean_nll_and_coverage_90(&f, &target, &scored, eps).unwrap();
        prop_assert_eq!(nll2.to_bits(), nll.to_bits());
        prop_assert_eq!(coverage, scores.coverage.unwrap()[1]);
    }
}
