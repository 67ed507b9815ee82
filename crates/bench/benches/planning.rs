//! Latency of planning one control step with the world model: `K = 500` candidate plans of 30
//! steps branched off an MTS3 filter (`Filter::rollout`) at the Schunk arm's shape (D = A = 6),
//! m = 30, the paper's hidden sizes (120 / 240), two levels with a window of H = 15 (the plan
//! is two windows), on 1 and 2 threads; one CEM iteration on it (rollout, costs, refit); and,
//! for the ratio, the same 500 forecasts as 500 single `Model::predict` calls of the context
//! (30 observed steps) and the plan.
//!
//! `cargo bench -p mts3-bench --features bench --bench planning -- --warm-up-time 1 --measurement-time 5`

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use mts3_data::{ChannelStats, Normalizer};
use mts3_plan::{Bounds, Budget, Cem, CemConfig, StepView};
use mts3_run::{DataDescription, FilterRollout, Model, Network, Rollouts};
use mts3_ssm::{ModelConfig, Mts3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const D: usize = 6;
const A: usize = 6;
const H: usize = 15;
const K: usize = 500;
const HORIZON: usize = 30;
const CONTEXT: usize = 30;

fn channels(prefix: &str, n: usize) -> Vec<mts3_data::Channel> {
    (0..n)
        .map(|i| mts3_data::Channel {
            name: format!("{prefix}{i}"),
            unit: String::new(),
        })
        .collect()
}

fn model() -> Model {
    let cfg = ModelConfig {
        obs_dim: D,
        act_dim: A,
        strides: vec![H],
        ..ModelConfig::default()
    }
    .check()
    .unwrap();
    let mut m = Mts3::<f32>::new(cfg, 0).unwrap();
    // Stable transitions and non-zero couplings, as a trained model has (the cost does not
    // depend on the values).
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let ids: Vec<_> = m.store.ids().collect();
    for id in ids {
        let name = m.store.name(id).unwrap().to_string();
        let v = m.store.value_mut(id).unwrap().as_mut_slice();
        if name.ends_with(".A") || name.ends_with(".X") {
            v.iter_mut().for_each(|x| *x *= 0.95);
        } else if name.ends_with(".C") || name.ends_with(".Y") {
            v.iter_mut()
                .for_each(|x| *x = rng.random_range(-0.02..0.02));
        }
    }
    let normalizer = Normalizer {
        obs: ChannelStats::identity(D),
        act: ChannelStats::identity(A),
        targets: ChannelStats::identity(D),
    };
    let data = DataDescription {
        source: "bench".into(),
        obs_channels: channels("o", D),
        act_channels: channels("a", A),
        rate_hz: 100.0,
        seq_len: CONTEXT + HORIZON,
        n_train: 0,
        n_val: 0,
    };
    Model::new(Network::from(m), normalizer, data, None)
}

fn bench_planning(c: &mut Criterion) {
    let model = model();
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let obs: Vec<f32> = (0..CONTEXT * D)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let act: Vec<f32> = (0..CONTEXT * A)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let plans: Vec<f32> = (0..K * HORIZON * A)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    // The filter after the observed context, at a window boundary with nothing queued.
    let mut filter = model.filter().unwrap();
    filter.push_actions(&act).unwrap();
    for t in 0..CONTEXT {
        filter.step(Some(&obs[t * D..(t + 1) * D])).unwrap();
    }
    println!(
        "planning: K = {K} candidates × {HORIZON} steps, D = A = {D}, m = 30, two levels (H = {H}), {} instruction set",
        filter.inner().instruction_set()
    );

    let mut group = c.benchmark_group("plan_one_control_step");
    group.sample_size(20);
    for threads in [1, 2] {
        let mut out = Rollouts::new(&filter, threads).unwrap();
        filter.rollout(None, &plans, HORIZON, &mut out).unwrap();
        group.bench_function(format!("rollout 500x30, {threads} thread(s)"), |b| {
            b.iter(|| {
                filter
                    .rollout(None, black_box(&plans), HORIZON, &mut out)
                    .unwrap();
                black_box(out.means()[0])
            })
        });
        let bounds = Bounds::symmetric(&[1.0; A]).unwrap();
        let cfg = CemConfig {
            horizon: HORIZON,
            candidates: K,
            elites: 50,
            ..CemConfig::default()
        };
        let mut cem = Cem::new(cfg, bounds).unwrap();
        let cost = |s: &StepView<'_>| s.mean.iter().map(|m| m * m).sum::<f32>();
        group.bench_function(format!("one CEM iteration, {threads} thread(s)"), |b| {
            b.iter(|| {
                let mut m = FilterRollout {
                    filter: &filter,
                    rollouts: &mut out,
                    observed: None,
                };
                black_box(cem.plan(&mut m, &cost, Budget::iterations(1)).unwrap().cost)
            })
        });
    }
    // The same forecasts without branching: each candidate one `Model::predict` of the context
    // and its plan (context 30 observed, 30 predicted).
    let mut full = act.clone();
    full.extend_from_slice(&plans[..HORIZON * A]);
    group.sample_size(10);
    group.bench_function("500 single Model::predict calls", |b| {
        b.iter(|| {
            for _ in 0..K {
                black_box(model.predict(black_box(&obs), &full, 1).unwrap());
            }
        })
    });
    group.finish();
}

criterion_group!(benches, bench_planning);
criterion_main!(benches);
