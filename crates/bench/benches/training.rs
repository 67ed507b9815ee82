//! Speed of the MTS3 model in the Schunk setting (docs/math.md §16; paper appendix, Schunk arm):
//! `B = 64` sequences of `T = 450` steps, `D = A = 6`, latent `m = 30`, two levels with window
//! `H = 75`, hidden widths 120 / 120 / 240 / 240.
//!
//! * `train_step/threads_{1,2}`: one [`TrainStep::run`] — forward, backward, gradient clip and
//!   Adam — with the batch split across 1 or 2 worker threads.
//! * `predict/79x450_context150_threads2`: long-horizon prediction ([`predict`]) of 300 steps
//!   after a 150-step (two-window) context, for 79 sequences, on 2 threads, every row decoded
//!   (the run folder's plots draw the context's one-step predictions); `…_horizon_only`: the
//!   same with [`predict_horizon`], which `mts3::Model::predict` runs, decoding only the rows
//!   it returns.
//! * `peak/matmul_f32_512`: faer's sequential f32 product 512³, the machine's matmul peak to
//!   which the step's FLOP rate is compared (same measure as `mts3-belief`'s `bench_peak`).
//! * `micro_batch/threads_2_sequences_{1,2,4,8}`: the 2-thread step with a fixed micro-batch
//!   (`[train] micro_batch_rows`), to check the size chosen from the detected L2 cache, which
//!   `train_step` runs and the setup prints.
//!
//! The setup prints the matrix-product FLOP count of one training step (the formula is in
//! [`step_flops`]) and the process's resident memory (`VmRSS`, `VmHWM` from
//! `/proc/self/status`) before and after the first training step.
//!
//! Quick run: `cargo bench -p mts3-bench --features bench --bench training -- --warm-up-time 1
//! --measurement-time 2 --sample-size 10`. Numbers: `docs/PERFORMANCE.md`, section `mts3-ssm`.
//!
//! The data are smooth seeded sinusoids, not the Schunk logs: the cost of a step does not depend
//! on the values (every product and elementwise kernel runs on every element), only on the
//! shapes and on the observation masks, which the trainer draws from its seed as in training.

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use faer::{Accum, Mat, Par};
use mts3_ssm::Mts3;
use mts3_train::{TrainConfig, TrainStep, predict, predict_horizon};

#[path = "common/schunk_setting.rs"]
mod schunk_setting;
use schunk_setting::*;

/// Expected fraction of observed steps in the benchmarked step's masks (`mts3_data::mask`):
/// each step kept with probability `step_observed` = 0.85, and every window after the first
/// dropped with probability `p_window`, drawn uniformly from `[0, P_TASK]` per batch (mean
/// `P_TASK / 2`).
fn observed_fraction() -> f64 {
    let windows = (T / H) as f64;
    0.85 * (1.0 + (windows - 1.0) * (1.0 - P_TASK / 2.0)) / windows
}

/// Matrix-product FLOPs (2·rows·inner·cols per product; elementwise work not counted) of one
/// training step at batch `b`, as now computed:
///
/// * networks, per row of `T·B`: forward `2·in·out` per linear layer, backward `2·in·out` for
///   `∂W` plus `2·in·out` for `∂x` unless `x` is data (first layer of each encoder and of the
///   control model); the two observation encoders only on the observed rows
///   ([`observed_fraction`] of them), the others on every row;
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
    // (in, out, x needs a gradient, on observed rows only)
    let layers = [
        // fast observation encoder: hidden, mean head, variance head
        (d, eh, false, true),
        (eh, m, true, true),
        (eh, m, true, true),
        // control model b(a)
        (a, ch, false, false),
        (ch, 2.0 * m, true, false),
        // decoder: mean MLP on μ⁻ (2m), variance MLP on Σ⁻ (3m)
        (2.0 * m, dh, true, false),
        (dh, d, true, false),
        (3.0 * m, dh, true, false),
        (dh, d, true, false),
        // abstract-observation encoder on [o, τ]
        (d + 1.0, ah, false, true),
        (ah, m, true, true),
        (ah, m, true, true),
        // abstract-action encoder on [a, τ]
        (a + 1.0, ah, false, false),
        (ah, 2.0 * m, true, false),
        (ah, 2.0 * m, true, false),
    ];
    let observed = observed_fraction();
    let per_row: f64 = layers
        .iter()
        .map(|&(i, o, dx, sparse)| {
            let share = if sparse { observed } else { 1.0 };
            2.0 * i * o * if dx { 3.0 } else { 2.0 } * share
        })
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
        "FLOP per training step (B = {B}, {:.1} % of steps observed): networks {:.3} G + fast \
         filter {:.3} G + slow filter {:.4} G = {:.3} G",
        100.0 * observed_fraction(),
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

/// The 2-thread step with 1, 2, 4 and 8 sequences per micro-batch (`[train] micro_batch_rows`),
/// against the size chosen from the detected L2 cache, which `train_step` runs.
fn bench_micro_batch(c: &mut Criterion) {
    let data = dataset(B, 1);
    let indices: Vec<usize> = (0..B).collect();
    let cache = mts3_nn::CacheSizes::detect();
    let probe = Mts3::<f32>::new(config().check().expect("config"), 0).expect("model");
    let auto = mts3_train::micro_batch_rows(&probe.store, 0, cache);
    eprintln!(
        "caches ({}): L1d {} KiB, L2 {} KiB; micro-batch from the cache: {auto} rows = {} \
         sequences of {T} steps",
        cache.source,
        cache.l1d >> 10,
        cache.l2 >> 10,
        (auto / T).max(1)
    );
    let mut group = c.benchmark_group("micro_batch");
    for sequences in [1, 2, 4, 8] {
        let mut model = Mts3::<f32>::new(config().check().expect("config"), 0).expect("model");
        let tc = TrainConfig {
            threads: 2,
            batch_size: B,
            micro_batch_rows: sequences * T,
            ..TrainConfig::default()
        };
        let mut step = TrainStep::new(&model, &tc).expect("train step");
        step.run(&mut model, &data, &indices, P_TASK).expect("step");
        group.bench_function(format!("threads_2_sequences_{sequences}"), |bch| {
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
    // What `mts3::Model::predict` runs: the decoders only on the rows it reads (the horizon
    // and the one-step prediction before it), not on the context's one-step predictions.
    group.bench_function(
        format!(
            "{N_PREDICT}x{T}_context{}_threads2_horizon_only",
            CONTEXT_WINDOWS * H
        ),
        |bch| {
            bch.iter(|| {
                black_box(
                    predict_horizon(&model, black_box(&data), CONTEXT_WINDOWS * H, 2)
                        .expect("predict"),
                )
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
    targets = bench_train_step, bench_predict, bench_peak, bench_micro_batch
}
criterion_main!(benches);
