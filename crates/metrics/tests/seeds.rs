//! The summaries over seeds (the hold-last baseline's tests moved with it to `mts3-baselines`).

use crate::common::{LN_2PI, gauss};
use mts3_metrics::{
    Bin, Layout, MeanStd, MetricsError, MetricsParams, Report, Scored, evaluate, evaluate_point,
    summarize_seeds,
};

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
