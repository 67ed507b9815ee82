//! Per-channel scores: the RMSE of each channel per horizon bin, in its own unit and normalized,
//! and the pooled numbers of a table in normalized units (never a pool of mixed units).

use crate::common::{Stats, gauss};
use mts3_metrics::{Bin, Layout, MetricsParams, Scored, evaluate, evaluate_point};

/// Channel 0 is off by 1 normalized unit in horizon steps 1–2 and 3 units in steps 3–4; channel
/// 1 by 2 units everywhere. Channel 0's std is 10 (say degrees), channel 1's 0.01 (newtons).
fn offsets_case() -> (Layout, Vec<f32>, Vec<f32>, Stats) {
    let layout = Layout::new(5, 2, 2).unwrap();
    let target = vec![0.0f32; layout.len()];
    let mut mean = target.clone();
    for t in 1..5 {
        for n in 0..2 {
            let i = (t * 2 + n) * 2;
            mean[i] = if t <= 2 { 1.0 } else { 3.0 };
            mean[i + 1] = 2.0;
        }
    }
    let stats = Stats {
        mean: vec![5.0, -1.0],
        std: vec![10.0, 0.01],
    };
    (layout, mean, target, stats)
}

#[test]
fn each_bin_has_each_channels_rmse_in_its_unit_and_normalized() {
    let (layout, mean, target, stats) = offsets_case();
    let scored = Scored::after_context(layout, 1).unwrap();
    let cfg = MetricsParams::paper()
        .with_bins(Bin::consecutive(2, 4).unwrap())
        .check()
        .unwrap();
    let r = evaluate_point(layout, &mean, &target, &scored, Some(stats.units()), &cfg).unwrap();
    let close = |a: &[f64], b: &[f64]| {
        a.len() == b.len()
            && a.iter()
                .zip(b)
                .all(|(x, y)| (x - y).abs() < 1e-4 * y.max(1.0))
    };
    assert!(close(&r.bins[0].rmse_per_channel_normalized, &[1.0, 2.0]));
    assert!(close(&r.bins[1].rmse_per_channel_normalized, &[3.0, 2.0]));
    assert!(
        close(&r.bins[0].rmse_per_channel, &[10.0, 0.02]),
        "{:?}",
        r.bins[0]
    );
    assert!(close(&r.bins[1].rmse_per_channel, &[30.0, 0.02]));
    let ch0 = (5.0f64).sqrt(); // √((1 + 9) / 2)
    assert!(close(&r.rmse_per_channel_normalized, &[ch0, 2.0]));
    assert!(close(&r.rmse_per_channel, &[10.0 * ch0, 0.02]));
    // The pooled normalized RMSE is unit-free: √(mean of the squared normalized errors).
    let pooled = ((1.0 + 9.0 + 4.0 + 4.0) / 4.0f64).sqrt();
    assert!((r.pooled.rmse_normalized.unwrap() - pooled).abs() < 1e-5);
}

#[test]
fn a_denormalized_table_pools_normalized_numbers_and_says_so() {
    let (layout, mean, target, stats) = offsets_case();
    let var = vec![1.0f32; layout.len()];
    let scored = Scored::after_context(layout, 1).unwrap();
    let cfg = MetricsParams::paper()
        .with_bins(Bin::consecutive(2, 4).unwrap())
        .check()
        .unwrap();
    let r = evaluate(
        &gauss(layout, &mean, &var),
        &target,
        &scored,
        Some(stats.units()),
        &cfg,
    )
    .unwrap();
    let md = r.to_markdown();
    let head = md.lines().next().unwrap();
    assert!(head.contains("RMSE (normalized)"), "{md}");
    assert!(head.contains("CRPS (normalized)"), "{md}");
    // The pooled data-unit RMSE (√((100 + 900 + 0.0004 · 2) / 4) ≈ 15.8) is not in the table;
    // the normalized one (√4.5 ≈ 2.121) is.
    let all = md.lines().last().unwrap();
    assert!(all.contains("| 2.121 |"), "{md}");
    assert!(!md.contains("15.81"), "{md}");
    assert!(r.pooled.crps_normalized.unwrap() < r.pooled.crps.unwrap());
}

#[test]
fn bins_are_labelled_in_steps_and_seconds() {
    use mts3_metrics::fmt_plain;
    assert_eq!(Bin::new(1, 50).unwrap().label(None), "1–50");
    assert_eq!(Bin::new(1, 50).unwrap().label(Some(0.01)), "1–50 (0–0.5 s)");
    assert_eq!(
        Bin::new(51, 75).unwrap().label(Some(0.1)),
        "51–75 (5–7.5 s)"
    );
    assert_eq!(fmt_plain(1.0 / 30.0), "0.03333");
    assert_eq!(fmt_plain(12.0), "12");
    let (layout, mean, target, stats) = offsets_case();
    let scored = Scored::after_context(layout, 1).unwrap();
    let cfg = MetricsParams::paper()
        .with_bins(Bin::consecutive(2, 4).unwrap())
        .check()
        .unwrap();
    let r = evaluate_point(layout, &mean, &target, &scored, Some(stats.units()), &cfg).unwrap();
    let md = r.to_markdown_at(0.1);
    assert!(md.contains("| 1–2 (0–0.2 s) |"), "{md}");
    assert!(md.contains("| 3–4 (0.2–0.4 s) |"), "{md}");
    assert!(md.contains("| all, 1–4 (0–0.4 s) |"), "{md}");
}
