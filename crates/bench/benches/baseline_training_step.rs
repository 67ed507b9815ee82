//! One training step of every model at the Schunk shape (docs/math.md §16): `B = 64` sequences of
//! `T = 450` steps, `D = A = 6`, window `H = 75`, each model at the paper's appendix-E sizes
//! (the Schunk arm has no table of its own: each baseline's defaults, with latent sizes from
//! MTS3's Schunk preset `m = 30` where a baseline takes one), split across 2 worker threads —
//! [`TrainStep::run`]: forward, backward, gradient clip and Adam — with the imputation masks of
//! mid-curriculum, MTS3 beside the baselines in the same run.
//!
//! `cargo bench -p mts3-bench --features bench --bench baseline_training_step -- --warm-up-time 1 --measurement-time 2
//! --sample-size 10`. Numbers: `docs/PERFORMANCE.md`, section `mts3-baselines`.

use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use mts3_baselines::recurrent::Cell;
use mts3_baselines::{
    ArTransformer, ArTransformerConfig, HipRssm, HipRssmConfig, MultiTransformer,
    MultiTransformerConfig, RecurrentConfig, RecurrentForecaster, Rkn, RknConfig,
};
use mts3_data::{Channel, Dataset, Metadata};
use mts3_ssm::{ModelConfig, Mts3};
use mts3_train::{Forecaster, TrainConfig, TrainStep};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const B: usize = 64;
const T: usize = 450;
const D: usize = 6;
const A: usize = 6;
const M: usize = 30;
const H: usize = 75;
const P_TASK: f64 = 0.35;

/// `B` sequences of seeded sinusoids at 250 Hz (a step's cost depends on shapes and masks only).
fn dataset() -> Dataset {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut wave = |dim: usize| -> Vec<f32> {
        let mut out = vec![0.0f32; B * (T + 1) * dim];
        for i in 0..B {
            for d in 0..dim {
                let f = rng.random_range(0.2f64..2.0);
                let p = rng.random_range(0.0f64..std::f64::consts::TAU);
                for t in 0..=T {
                    let x = (std::f64::consts::TAU * f * t as f64 / 250.0 + p).sin();
                    out[(i * (T + 1) + t) * dim + d] = x as f32;
                }
            }
        }
        out
    };
    let (s, a) = (wave(D), wave(A));
    let (mut obs, mut targets, mut act) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..B {
        let si = &s[i * (T + 1) * D..(i + 1) * (T + 1) * D];
        obs.extend_from_slice(&si[..T * D]);
        targets.extend_from_slice(&si[D..]);
        act.extend_from_slice(&a[i * (T + 1) * A..(i * (T + 1) + T) * A]);
    }
    let meta = Metadata::new(
        Channel::numbered("joint", D, ""),
        Channel::numbered("torque", A, ""),
        250.0,
        "benches/baseline_training_step.rs: seeded sinusoids",
    );
    Dataset::new(B, T, obs, act, targets, meta).expect("benchmark dataset")
}

fn models() -> Vec<(&'static str, Box<dyn Forecaster>)> {
    let mts3 = ModelConfig {
        obs_dim: D,
        act_dim: A,
        latent: M,
        strides: vec![H],
        encoder_hidden: 120,
        control_hidden: 120,
        abstract_hidden: 240,
        decoder_hidden: 240,
        ..ModelConfig::default()
    };
    let rnn = |cell| {
        RecurrentConfig {
            obs_dim: D,
            act_dim: A,
            window: H,
            latent_obs: M,
            latent_state: 3 * M,
            ..RecurrentConfig::default()
        }
        .with_cell(cell)
    };
    let rkn = RknConfig {
        obs_dim: D,
        act_dim: A,
        window: H,
        latent: M,
        ..RknConfig::default()
    };
    let hip = HipRssmConfig {
        obs_dim: D,
        act_dim: A,
        window: H,
        latent: M,
        ..HipRssmConfig::default()
    };
    let ar = ArTransformerConfig {
        obs_dim: D,
        act_dim: A,
        window: H,
        ..ArTransformerConfig::default()
    };
    let multi = MultiTransformerConfig {
        obs_dim: D,
        act_dim: A,
        window: H,
        ..MultiTransformerConfig::default()
    };
    vec![
        (
            "mts3",
            Box::new(Mts3::<f32>::new(mts3.check().unwrap(), 0).unwrap()),
        ),
        (
            "lstm",
            Box::new(RecurrentForecaster::<f32>::new(rnn(Cell::Lstm).check().unwrap(), 0).unwrap()),
        ),
        (
            "gru",
            Box::new(RecurrentForecaster::<f32>::new(rnn(Cell::Gru).check().unwrap(), 0).unwrap()),
        ),
        (
            "rkn",
            Box::new(Rkn::<f32>::new(rkn.check().unwrap(), 0).unwrap()),
        ),
        (
            "hip-rssm",
            Box::new(HipRssm::<f32>::new(hip.check().unwrap(), 0).unwrap()),
        ),
        (
            "ar-transformer",
            Box::new(ArTransformer::<f32>::new(ar.check().unwrap(), 0).unwrap()),
        ),
        (
            "multi-transformer",
            Box::new(MultiTransformer::<f32>::new(multi.check().unwrap(), 0).unwrap()),
        ),
    ]
}

fn bench_steps(c: &mut Criterion) {
    let data = dataset();
    let indices: Vec<usize> = (0..B).collect();
    let cfg = TrainConfig {
        batch_size: B,
        threads: 2,
        ..TrainConfig::default()
    };
    let mut group = c.benchmark_group("train_step_b64_t450_threads2");
    group.sample_size(10);
    group.measurement_time(Duration::from_secs(2));
    for (name, mut model) in models() {
        let params: usize = model
            .store()
            .ids()
            .map(|id| model.store().value(id).unwrap().as_slice().len())
            .sum();
        eprintln!("{name}: {params} parameters");
        let mut step = TrainStep::new(model.as_ref(), &cfg).unwrap();
        group.bench_function(name, |b| {
            b.iter(|| step.run(model.as_mut(), &data, &indices, P_TASK).unwrap())
        });
    }
    group.finish();
}

criterion_group!(benches, bench_steps);
criterion_main!(benches);
