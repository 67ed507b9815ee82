//! Speed of `mts3_metrics` on a HalfCheetah-sized evaluation (docs/math.md §16: T = 360 steps,
//! context 60, horizon 300) of 64 sequences × 17 channels, scored in bins of 50 horizon steps.
//!
//! Quick run: `cargo bench -p mts3-bench --features bench --bench metrics -- --warm-up-time 1 --measurement-time 2`.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use mts3_metrics::{Bin, Forecast, Layout, MetricsParams, Scored, evaluate, evaluate_point};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn bench_metrics(c: &mut Criterion) {
    let (t_len, n_len, d_len, context) = (360, 64, 17, 60);
    let layout = Layout::new(t_len, n_len, d_len).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut draw = |lo: f32, hi: f32| -> Vec<f32> {
        (0..layout.len())
            .map(|_| rng.random_range(lo..hi))
            .collect()
    };
    let (mean, var, target) = (draw(-2.0, 2.0), draw(0.05, 2.0), draw(-2.0, 2.0));
    let forecast = Forecast::new(layout, context, mean.clone(), var).unwrap();
    let scored = Scored::after_context(layout, context).unwrap();
    let config = MetricsParams::paper()
        .with_bins(Bin::consecutive(50, t_len - context).unwrap())
        .check()
        .unwrap();
    let mut observed = vec![true; t_len * n_len];
    observed[context * n_len..].fill(false);

    let mut group = c.benchmark_group("metrics_360x64x17");
    group.bench_function("evaluate_gaussian", |b| {
        b.iter(|| {
            evaluate(
                black_box(&forecast),
                black_box(&target),
                &scored,
                None,
                &config,
            )
            .unwrap()
        })
    });
    group.bench_function("evaluate_point", |b| {
        b.iter(|| {
            evaluate_point(
                layout,
                black_box(&mean),
                black_box(&target),
                &scored,
                None,
                &config,
            )
            .unwrap()
        })
    });
    group.finish();
}

criterion_group!(benches, bench_metrics);
criterion_main!(benches);
