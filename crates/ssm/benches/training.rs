//! Speed of the MTS3 model in the Schunk setting (SPEC §8; paper appendix, Schunk arm):
//! `B = 64` sequences of `T = 450` steps, `D = A = 6`, latent `m = 30`, two levels with window
//! `H = 75`, hidden widths 120 / 120 / 240 / 240.
//!
//! * `train_step/threads_{1,2}`: one [`TrainStep::run`] — forward, backward, gradient clip and
//!   Adam — with the batch split across 1 or 2 worker threads.
//! * `predict/79x450_context150_threads2`: long-horizon prediction ([`predict`]) of 300 steps
//!   after a 150-step (two-window) context, for 79 sequences, on 2 threads.
//! * `peak/matmul_f32_512`: faer's sequential f32 product 512³, the machine's matmul peak to
//!   which the step's FLOP rate is compared (same measure as `mts3-belief`'s `bench_peak`).
//!
//! The setup prints the matrix-product FLOP count of one training step (the formula is in
//! [`step_flops`]) and the process's resident memory (`VmRSS`, `VmHWM` from
//! `/proc/self/status`) before and after the first training step.
//!
//! Quick run: `cargo bench -p mts3-ssm --bench training -- --warm-up-time 1
//! --measurement-time 2 --sample-size 10`. Numbers: `docs/PERFORMANCE.md`, section `mts3-ssm`.
//!
//! The data are smooth seeded sinusoids, not the Schunk logs: the cost of a step does not depend
//! on the values (every product and elementwise kernel runs on every element), only on the
//! shapes and on the observation masks, which the trainer draws from its seed as in training.

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use faer::{Accum, Mat, Par};
use mts3_data::{Channel, Dataset, Metadata};
use mts3_ssm::{ModelConfig, Mts3, TrainConfig, TrainStep, predict};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The Schunk setting.
const B: usize = 64;
const T: usize = 450;
const D: usize = 6;
const A: usize = 6;
const M: usize = 30;
const H: usize = 75;
/// Sequences of the prediction benchmark and its context in windows (2 · 75 = 150 steps).
const N_PREDICT: usize = 79;
const CONTEXT_WINDOWS: usize = 2;
/// Window-mask rate of the benchmarked step: mid-curriculum (SPEC §6: 0.05 … 0.75).
const P_TASK: f64 = 0.35;

fn config() -> ModelConfig {
    ModelConfig {
        obs_dim: D,
        act_dim: A,
        latent: M,
        strides: vec![H],
        encoder_hidden: 120,
        control_hidden: 120,
        abstract_hidden: 240,
        decoder_hidden: 240,
        ..ModelConfig::default()
    }
}

/// `n` sequences of `T` steps: per channel a sinusoid of seeded frequency and phase plus a
/// little noise, at the arm's 250 Hz; targets are the next observations.
fn dataset(n: usize, seed: u64) -> Dataset {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut channels = |n_seq: usize, dim: usize| -> Vec<f32> {
        let mut out = vec![0.0f32; n_seq * (T + 1) * dim];
        for i in 0..n_seq {
            for d in 0..dim {
                let freq = rng.random_range(0.2f64..2.0);
                let phase = rng.random_range(0.0f64..std::f64::consts::TAU);
                for t in 0..=T {
                    let x = (std::f64::consts::TAU * freq * t as f64 / 250.0 + phase).sin()
                        + 0.01 * rng.random_range(-1.0f64..1.0);
                    out[(i * (T + 1) + t) * dim + d] = x as f32;
                }
            }
        }
        out
    };
    let states = channels(n, D);
    let act_full = channels(n, A);
    let (mut obs, mut targets, mut act) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..n {
        let s = &states[i * (T + 1) * D..(i + 1) * (T + 1) * D];
        obs.extend_from_slice(&s[..T * D]);
        targets.extend_from_slice(&s[D..]);
        act.extend_from_slice(&act_full[i * (T + 1) * A..(i * (T + 1) + T) * A]);
    }
    let meta = Metadata::new(
        Channel::numbered("joint", D, ""),
        Channel::numbered("torque", A, ""),
        250.0,
        "benches/training.rs: seeded sinusoids",
    );
    Dataset::new(n, T, obs, act, targets, meta).expect("benchmark dataset")
}

/// Matrix-product FLOPs (2·rows·inner·cols per product; elementwise work not counted) of one
/// training step at batch `b`:
///
/// * networks, per row of `T·B`: forward `2·in·out` per linear layer, backward `2·in·out` for
///   `∂W` plus `2·in·out` for `∂x` unless `x` is data (first layer of each encoder and of the
///   control model);
/// * fast filter, per step: forward `A·μ`, `fact(A, Σ)`: `2·B·(2m)² + 2·B·(3m)² = 26·B·m²`, and
///   per window (`T/H` of them) the task term `C·μ_task`, `fact(C, Σ_task)`, another
///   `26·B·m²` (it is constant over a window); backward twice that (`∂input`, `∂M` per product);
/// * slow filter, per window transition (`K − 1 = T/H − 1` of them): `X·μ` `8Bm²`, `fact(X, Σ)`
///   `18Bm²`, `Y·μα` `8Bm²`, `fact(Y, diag σα)` `12Bm²`: `46·B·m²`, backward twice that;
/// * the observation updates, set updates and Bayesian aggregations are elementwise (no
///   products), like the loss.
///
/// Returns `(networks, fast filter, slow filter)`.
fn step_flops(b: usize) -> (f64, f64, f64) {
    let (d, a, m) = (D as f64, A as f64, M as f64);
    let (eh, ch, ah, dh) = (120.0, 120.0, 240.0, 240.0);
    // (in, out, x needs a gradient)
    let layers = [
        // fast observation encoder: hidden, mean head, variance head
        (d, eh, false),
        (eh, m, true),
        (eh, m, true),
        // control model b(a)
        (a, ch, false),
        (ch, 2.0 * m, true),
        // decoder: mean MLP on μ⁻ (2m), variance MLP on Σ⁻ (3m)
        (2.0 * m, dh, true),
        (dh, d, true),
        (3.0 * m, dh, true),
        (dh, d, true),
        // abstract-observation encoder on [o, τ]
        (d + 1.0, ah, false),
        (ah, m, true),
        (ah, m, true),
        // abstract-action encoder on [a, τ]
        (a + 1.0, ah, false),
        (ah, 2.0 * m, true),
        (ah, 2.0 * m, true),
    ];
    let per_row: f64 = layers
        .iter()
        .map(|&(i, o, dx)| 2.0 * i * o * if dx { 3.0 } else { 2.0 })
        .sum();
    let rows = (T * b) as f64;
    let bf = b as f64;
    let fast = (T + T / H) as f64 * 3.0 * 26.0 * bf * m * m;
    let slow = (T / H - 1) as f64 * 3.0 * 46.0 * bf * m * m;
    (per_row * rows, fast, slow)
}

/// `VmRSS` and `VmHWM` of this process in MiB (Linux; `None` elsewhere).
fn memory_mib() -> Option<(f64, f64)> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let field = |name: &str| -> Option<f64> {
        let line = s.lines().find(|l| l.starts_with(name))?;
        let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
        Some(kib / 1024.0)
    };
    Some((field("VmRSS:")?, field("VmHWM:")?))
}

fn print_memory(when: &str) {
    if let Some((rss, hwm)) = memory_mib() {
        eprintln!("memory {when}: VmRSS {rss:.1} MiB, VmHWM {hwm:.1} MiB");
    }
}

fn bench_train_step(c: &mut Criterion) {
    let (nets, fast, slow) = step_flops(B);
    let total = nets + fast + slow;
    eprintln!(
        "FLOP per training step (B = {B}): networks {:.3} G + fast filter {:.3} G + slow filter \
         {:.4} G = {:.3} G",
        nets * 1e-9,
        fast * 1e-9,
        slow * 1e-9,
        total * 1e-9
    );
    let data = dataset(B, 1);
    let indices: Vec<usize> = (0..B).collect();
    let mut group = c.benchmark_group("train_step");
    group.throughput(Throughput::Elements(total as u64));
    for threads in [2, 1] {
        let mut model = Mts3::<f32>::new(config().check().expect("config"), 0).expect("model");
        let tc = TrainConfig {
            threads,
            batch_size: B,
            seed: 0,
            ..TrainConfig::default()
        };
        let mut step = TrainStep::new(&model, &tc).expect("train step");
        print_memory(&format!("threads {threads}, before the first step"));
        let loss = step.run(&mut model, &data, &indices, P_TASK).expect("step");
        assert!(loss.is_finite(), "first step loss {loss}");
        print_memory(&format!("threads {threads}, after the first step"));
        group.bench_function(format!("threads_{threads}"), |bch| {
            bch.iter(|| {
                black_box(
                    step.run(&mut model, &data, black_box(&indices), P_TASK)
                        .expect("step"),
                )
            })
        });
    }
    group.finish();
}

fn bench_predict(c: &mut Criterion) {
    let data = dataset(N_PREDICT, 2);
    let model = Mts3::<f32>::new(config().check().expect("config"), 0).expect("model");
    let p = predict(&model, &data, CONTEXT_WINDOWS, 2).expect("predict");
    assert_eq!(p.context, CONTEXT_WINDOWS * H);
    let mut group = c.benchmark_group("predict");
    group.bench_function(
        format!("{N_PREDICT}x{T}_context{}_threads2", CONTEXT_WINDOWS * H),
        |bch| {
            bch.iter(|| {
                black_box(predict(&model, black_box(&data), CONTEXT_WINDOWS, 2).expect("predict"))
            })
        },
    );
    group.finish();
}

fn bench_peak(c: &mut Criterion) {
    let n = 512;
    let a = Mat::<f32>::from_fn(n, n, |i, j| ((i * 7 + j * 3) % 11) as f32 * 0.1);
    let b = Mat::<f32>::from_fn(n, n, |i, j| ((i * 5 + j) % 13) as f32 * 0.1);
    let mut out = Mat::<f32>::zeros(n, n);
    let mut g = c.benchmark_group("peak");
    g.throughput(Throughput::Elements(2 * (n * n * n) as u64));
    g.bench_function("matmul_f32_512", |bch| {
        bch.iter(|| {
            faer::linalg::matmul::matmul(&mut out, Accum::Replace, &a, &b, 1.0, Par::Seq);
        })
    });
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .warm_up_time(Duration::from_secs(2))
        .measurement_time(Duration::from_secs(10))
        .sample_size(20);
    targets = bench_train_step, bench_predict, bench_peak
}
criterion_main!(benches);
