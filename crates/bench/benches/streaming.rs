//! Latency of the streaming `StreamingFilter` at batch 1, the Schunk arm's shape (D = A = 6), m = 30,
//! the paper's hidden sizes (120 / 240), two levels with H = 75 and the one-level model.
//!
//! For every copy of the step this CPU runs (AVX-512, AVX2, portable), setup times every `step`
//! and every one-action `push_actions` individually over 100 000 steps (`STREAM_STEPS`
//! overrides), observed (p = 0.85) and missing steps mixed, every tenth top window wholly
//! missing, and prints p50 / p99 / p99.9 / max in µs; then criterion measures the mean of one
//! step plus one push.
//!
//! `cargo bench -p mts3-bench --features bench --bench streaming -- --warm-up-time 1 --measurement-time 2`

use std::hint::black_box;
use std::time::Instant;

use criterion::{Criterion, criterion_group, criterion_main};
use mts3_ssm::{ModelConfig, Mts3, StreamingFilter};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const D: usize = 6;
const A: usize = 6;
const H: usize = 75;

fn model(strides: Vec<usize>) -> Mts3<f32> {
    let cfg = ModelConfig {
        obs_dim: D,
        act_dim: A,
        strides,
        ..ModelConfig::default()
    }
    .check()
    .unwrap();
    let mut model = Mts3::<f32>::new(cfg, 0).unwrap();
    // The initial transition [[I, .2I], [−.2I, I]] grows the state by √1.04 per step; over
    // 100 000 steps with missing windows that overflows. A trained model is stable: shrink the
    // transitions, and give the couplings (zero at init) values, so every product is exercised
    // with non-trivial numbers (the cost does not depend on the values).
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let ids: Vec<_> = model.store.ids().collect();
    for id in ids {
        let name = model.store.name(id).unwrap().to_string();
        let v = model.store.value_mut(id).unwrap().as_mut_slice();
        if name.ends_with(".A") || name.ends_with(".X") {
            v.iter_mut().for_each(|x| *x *= 0.95);
        } else if name.ends_with(".C") || name.ends_with(".Y") {
            v.iter_mut()
                .for_each(|x| *x = rng.random_range(-0.02..0.02));
        }
    }
    model
}

struct Inputs {
    obs: Vec<f32>,
    act: Vec<f32>,
    observed: Vec<bool>,
}

const CYCLE: usize = 10 * H;

fn inputs() -> Inputs {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let obs = (0..CYCLE * D)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let act = (0..CYCLE * A)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    // Every tenth window wholly missing, otherwise each step observed with p = 0.85.
    let observed = (0..CYCLE)
        .map(|t| t / H != 9 && rng.random_range(0.0..1.0) < 0.85)
        .collect();
    Inputs { obs, act, observed }
}

fn percentiles(name: &str, ns: &mut [u64]) {
    ns.sort_unstable();
    let q = |p: f64| ns[((ns.len() as f64 * p) as usize).min(ns.len() - 1)] as f64 / 1e3;
    let mean = ns.iter().sum::<u64>() as f64 / ns.len() as f64 / 1e3;
    println!(
        "  {name:<28} p50 {:6.2} µs  p99 {:6.2} µs  p99.9 {:6.2} µs  max {:7.2} µs  mean {:6.2} µs",
        q(0.5),
        q(0.99),
        q(0.999),
        ns[ns.len() - 1] as f64 / 1e3,
        mean
    );
}

/// Times `steps` steps and pushes one by one and prints their latency distributions.
fn latency(
    label: &str,
    filter: &mut StreamingFilter,
    x: &Inputs,
    steps: usize,
    window: Option<usize>,
) {
    filter.reset();
    filter
        .push_actions(&x.act[..filter.capacity() * A])
        .unwrap();
    let lead = filter.capacity();
    let (mut step_ns, mut push_ns, mut both_ns) = (
        Vec::with_capacity(steps),
        Vec::with_capacity(steps),
        Vec::with_capacity(steps),
    );
    let (mut boundary_ns, mut end_ns) = (Vec::new(), Vec::new());
    let (mut missing_ns, mut observed_ns) = (Vec::new(), Vec::new());
    for t in 0..steps {
        let r = t % CYCLE;
        let o = x.observed[r].then_some(&x.obs[r * D..(r + 1) * D]);
        let t0 = Instant::now();
        let p = filter.step(o).unwrap();
        let dt = t0.elapsed().as_nanos() as u64;
        black_box(p.mean[0]);
        let n = (t + lead) % CYCLE;
        let t1 = Instant::now();
        filter.push_actions(&x.act[n * A..(n + 1) * A]).unwrap();
        let dp = t1.elapsed().as_nanos() as u64;
        step_ns.push(dt);
        push_ns.push(dp);
        both_ns.push(dt + dp);
        if window.is_some_and(|h| t > 0 && t % h == 0) {
            boundary_ns.push(dt);
        } else if window.is_some_and(|h| t % h == h - 1) {
            end_ns.push(dt);
        } else if o.is_some() {
            observed_ns.push(dt);
        } else {
            missing_ns.push(dt);
        }
    }
    println!("{label}: {steps} steps, latency per call (Instant around each call)");
    percentiles("step", &mut step_ns);
    percentiles("  step, observed (no boundary)", &mut observed_ns);
    percentiles("  step, missing (no boundary)", &mut missing_ns);
    if !boundary_ns.is_empty() {
        percentiles("  step, window start", &mut boundary_ns);
        percentiles("  step, window end", &mut end_ns);
    }
    percentiles("push_actions (1 action)", &mut push_ns);
    percentiles("step + push", &mut both_ns);
}

fn bench_streaming(c: &mut Criterion) {
    let steps = std::env::var("STREAM_STEPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(100_000);
    let x = inputs();
    let mut group = c.benchmark_group("streaming_d6_m30");
    for (label, strides, window) in [
        ("two levels, H = 75", vec![H], Some(H)),
        ("one level", vec![], None),
    ] {
        let m = model(strides);
        let mut f = StreamingFilter::with_capacity(&m, 2 * H).unwrap();
        let cost = f.cost();
        println!(
            "{label}: multiply-adds: observed step {}, missing step {}, per action {}, window start {} more",
            cost.observed_step, cost.missing_step, cost.per_action, cost.boundary
        );
        // Every copy of the step this CPU runs, the widest (the default) first.
        for isa in ["avx512", "avx2", "portable"] {
            if f.set_instruction_set(isa).is_err() {
                continue;
            }
            let label = format!("{label}, {isa}");
            latency(&label, &mut f, &x, steps, window);
            f.reset();
            f.push_actions(&x.act[..f.capacity() * A]).unwrap();
            let (mut t, mut next) = (0usize, f.capacity());
            group.bench_function(format!("step+push, {label}"), |b| {
                b.iter(|| {
                    let r = t % CYCLE;
                    let o = x.observed[r].then_some(&x.obs[r * D..(r + 1) * D]);
                    black_box(f.step(black_box(o)).unwrap().mean[0]);
                    let n = next % CYCLE;
                    f.push_actions(&x.act[n * A..(n + 1) * A]).unwrap();
                    t += 1;
                    next += 1;
                })
            });
        }
    }
    group.finish();

    // Why the filter does not call faer at batch 1: one `fact(A, Σ)` product, (1 × 90)·(90 × 90).
    let n = 90;
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let w: Vec<f32> = (0..n * n).map(|_| rng.random_range(-1.0..1.0)).collect();
    let x: Vec<f32> = (0..n).map(|_| rng.random_range(0.0..1.0)).collect();
    let mut y = vec![0.0f32; n];
    let mut group = c.benchmark_group("batch1_product_90x90");
    group.bench_function("faer matmul", |b| {
        b.iter(|| {
            faer::linalg::matmul::matmul(
                faer::MatMut::from_row_major_slice_mut(&mut y, 1, n),
                faer::Accum::Replace,
                faer::MatRef::from_row_major_slice(black_box(&x), 1, n),
                faer::MatRef::from_row_major_slice(&w, n, n),
                1.0f32,
                faer::Par::Seq,
            );
            black_box(y[0])
        })
    });
    group.bench_function("row loop (baseline SSE2 build)", |b| {
        b.iter(|| {
            y.fill(0.0);
            for (xi, row) in black_box(&x).iter().zip(w.chunks_exact(n)) {
                for (yj, wj) in y.iter_mut().zip(row) {
                    *yj += xi * wj;
                }
            }
            black_box(y[0])
        })
    });
    group.finish();
}

criterion_group!(benches, bench_streaming);
criterion_main!(benches);
