//! The hold-last baseline: it holds the context's last observation and is scored like a model
//! (moved here from `mts3-metrics` with the baseline).

use mts3_baselines::hold_last_observation;
use mts3_metrics::{Layout, MetricsConfig, MetricsError, MetricsParams, Scored, evaluate_point};

fn paper() -> MetricsConfig {
    MetricsParams::paper().check().unwrap()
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
