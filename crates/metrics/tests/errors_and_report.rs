//! Every refused input of the metrics is a typed error; the report serializes and renders.

use crate::common::{Stats, calibration_case, gauss, paper};
use mts3_metrics::{
    Bin, Layout, MetricsError, MetricsParams, Report, Scored, evaluate, evaluate_point,
};

#[test]
fn bad_inputs_are_typed_errors() {
    let layout = Layout::new(3, 2, 2).unwrap();
    let ok = vec![0.5f32; 12];
    let scored = Scored::horizon(layout, 1..3).unwrap();
    let cfg = paper();
    let eval = |mean: &[f32], var: &[f32], target: &[f32]| {
        evaluate(&gauss(layout, mean, var), target, &scored, None, &cfg)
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
        evaluate_point(layout, &ok, &ok, &other, None, &cfg),
        Err(MetricsError::Shape { .. })
    ));
    // Statistics of the wrong size or with a zero std.
    for stats in [
        Stats {
            mean: vec![0.0],
            std: vec![1.0],
        },
        Stats {
            mean: vec![0.0, 0.0],
            std: vec![1.0, 0.0],
        },
        Stats {
            mean: vec![f32::NAN, 0.0],
            std: vec![1.0, 1.0],
        },
    ] {
        assert!(evaluate_point(layout, &ok, &ok, &scored, Some(stats.units()), &cfg).is_err());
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
    let r: Report = evaluate(&gauss(layout, &mean, &var), &target, &scored, None, &cfg).unwrap();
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
    let p = evaluate_point(layout, &mean, &target, &scored, None, &cfg).unwrap();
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
