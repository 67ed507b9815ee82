//! One training batch of the Transformer baselines at the paper's widths: 4 sequences × 450
//! steps, forward and backward of the Gaussian NLL, for the AR-Transformer with every step
//! observed and with half the steps masked (its rollout), and for the Multi-Transformer.
//!
//! ```text
//! cargo bench -p mts3-bench --features bench --bench transformer_batch -- --warm-up-time 1 --measurement-time 5
//! ```

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use mts3_baselines::{
    ArTransformer, ArTransformerConfig, MultiTransformer, MultiTransformerConfig,
};
use mts3_nn::{Tape, Tensor};
use mts3_train::{Forecaster, SeqBatch, gaussian_nll_loss};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const STEPS: usize = 450;
const BATCH: usize = 4;

/// A seeded batch for `model` with each step observed with probability `p_obs`.
fn batch(model: &impl Forecaster, p_obs: f64) -> SeqBatch<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let (d, a, n) = (model.obs_dim(), model.act_dim(), STEPS * BATCH);
    let obs = Tensor::from_fn(n, d, |_, _| rng.random_range(-1.0..1.0));
    let act = Tensor::from_fn(n, a, |_, _| rng.random_range(-1.0..1.0));
    let observed = (0..n).map(|_| rng.random_bool(p_obs)).collect();
    SeqBatch {
        batch: BATCH,
        steps: STEPS,
        obs,
        act,
        observed,
    }
}

/// Forward and backward of one batch.
fn step(model: &impl Forecaster, batch: &SeqBatch<f32>, y: &Tensor<f32>) {
    let mut tape = Tape::new();
    let (m, v) = model.forward_with(model.store(), &mut tape, batch).unwrap();
    let l = gaussian_nll_loss(&mut tape, m, v, y, 0.0).unwrap();
    tape.backward(l).unwrap();
    black_box(tape);
}

fn transformers(c: &mut Criterion) {
    let (obs_dim, act_dim) = (4, 2);
    let ar = ArTransformerConfig {
        obs_dim,
        act_dim,
        ..ArTransformerConfig::default()
    };
    let ar = ArTransformer::<f32>::new(ar.check().unwrap(), 0).unwrap();
    let mt = MultiTransformerConfig {
        obs_dim,
        act_dim,
        ..MultiTransformerConfig::default()
    };
    let mt = MultiTransformer::<f32>::new(mt.check().unwrap(), 0).unwrap();
    let y = Tensor::zeros(STEPS * BATCH, obs_dim);
    let mut g = c.benchmark_group("transformer_batch");
    let all = batch(&ar, 1.0);
    g.bench_function("ar-transformer, all observed", |b| {
        b.iter(|| step(&ar, &all, &y))
    });
    let half = batch(&ar, 0.5);
    g.bench_function("ar-transformer, half masked (rollout)", |b| {
        b.iter(|| step(&ar, &half, &y))
    });
    let half = batch(&mt, 0.5);
    g.bench_function("multi-transformer", |b| b.iter(|| step(&mt, &half, &y)));
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(5))
        .sample_size(10);
    targets = transformers
}
criterion_main!(benches);
