//! The hold-last baseline and the summaries over seeds.

mod common;

use common::{LN_2PI, gauss, paper};
use mts3_metrics::{
    Bin, Layout, MeanStd, MetricsError, MetricsParams, Report, Scored, evaluate, evaluate_point,
    hold_last_observation, summarize_seeds,
};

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
    let r = evaluate_point(layout, &held, &target, &scored, None, &paper()).unwrap();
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
            evaluate(&gauss(layout, &mean, &var), &target, &scored, None, &cfg).unwrap()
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
    let point = evaluate_point(layout, &target, &target, &scored, None, &cfg).unwrap();
    let mixed = summarize_seeds(&[reports[0].clone(), point]).unwrap();
    assert!(mixed.rows[3].rmse.is_some() && mixed.rows[3].nll.is_none());
    let other = MetricsParams::paper().check().unwrap();
    let unbinned = evaluate_point(layout, &target, &target, &scored, None, &other).unwrap();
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
