//! Criterion benchmarks of the tape and layers.
//!
//! Quick run: `cargo bench -p mts3-bench --features bench --bench nn -- --warm-up-time 1 --measurement-time 2`.
//! Numbers and their interpretation: docs/PERFORMANCE.md, section `mts3-nn`.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use mts3_nn::{Gru, Linear, Lstm, ParamStore, Tape, Tensor, Trans, gemm};
use rand::{Rng, SeedableRng};

const B: usize = 64;
const W: usize = 64;
const STEPS: usize = 1000;

/// Sequence length of the recurrent benchmarks; `MTS3_NN_BENCH_STEPS` overrides it (profiling).
fn steps() -> usize {
    std::env::var("MTS3_NN_BENCH_STEPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(STEPS)
}

fn rng() -> rand_chacha::ChaCha8Rng {
    rand_chacha::ChaCha8Rng::seed_from_u64(42)
}

fn rand_t(g: &mut impl Rng, r: usize, c: usize) -> Tensor<f32> {
    Tensor::from_fn(r, c, |_, _| g.random_range(-1.0..1.0))
}

/// Cost per recorded operation: a chain of 100 tanh, forward + backward, at size 1 and 4096.
fn op_overhead(c: &mut Criterion) {
    let mut g = c.benchmark_group("op_overhead_100_tanh_fwd_bwd");
    for n in [1usize, 4096] {
        let x = Tensor::from_fn(1, n, |_, j| (j as f32 * 0.001).sin());
        let mut tape = Tape::<f32>::new();
        g.bench_function(format!("n={n}"), |b| {
            b.iter(|| {
                tape.reset();
                let mut v = tape.leaf(&x, true).unwrap();
                for _ in 0..100 {
                    v = tape.tanh(v).unwrap();
                }
                let s = tape.sum(v).unwrap();
                tape.backward(s).unwrap();
                black_box(tape.grad(s).is_none());
            })
        });
    }
    g.finish();
}

/// Linear 64 → 64 on 64·450 rows (a whole batch of sequences at once), forward + backward.
fn linear(c: &mut Criterion) {
    let mut g = rng();
    let mut store = ParamStore::<f32>::new();
    let lin = Linear::new(&mut store, "lin", W, W, true, &mut g).unwrap();
    let x = rand_t(&mut g, B * 450, W);
    let mut tape = Tape::new();
    c.bench_function("linear_64x450_rows_64_to_64_fwd_bwd", |b| {
        b.iter(|| {
            tape.reset();
            let xv = tape.input(&x).unwrap();
            let y = lin.forward(&mut tape, &store, xv).unwrap();
            let s = tape.sum(y).unwrap();
            tape.backward(s).unwrap();
            store.zero_grad();
            tape.accumulate_param_grads(&mut store).unwrap();
        })
    });
}

/// GRU and LSTM, batch 64, width 64, 1000 steps, forward + backward; the loss is the sum of all
/// hidden states, so every step receives an O(1) gradient (a loss on the last state only lets the
/// gradient decay into subnormal floats, which are ~100× slower on x86).
fn recurrent(c: &mut Criterion) {
    // `MTS3_NN_FTZ=1` flushes subnormals to zero (see `mts3_nn::flush_denormals`).
    if std::env::var("MTS3_NN_FTZ").is_ok_and(|v| v == "1") {
        mts3_nn::flush_denormals();
    }
    let mut g = rng();
    let xs: Vec<Tensor<f32>> = (0..steps()).map(|_| rand_t(&mut g, B, W)).collect();
    let h0 = Tensor::<f32>::zeros(B, W);
    let mut group = c.benchmark_group("recurrent_b64_w64_1000_steps_fwd_bwd");
    group.sample_size(10);
    {
        let mut store = ParamStore::<f32>::new();
        let gru = Gru::new(&mut store, "gru", W, W, &mut g).unwrap();
        let mut tape = Tape::new();
        let (mut xv, mut hs) = (Vec::with_capacity(xs.len()), Vec::with_capacity(xs.len()));
        group.bench_function("gru", |b| {
            b.iter(|| {
                tape.reset();
                xv.clear();
                for x in &xs {
                    xv.push(tape.input(x).unwrap());
                }
                let h = tape.input(&h0).unwrap();
                gru.forward_seq(&mut tape, &store, &xv, h, &mut hs).unwrap();
                let all = tape.concat(&hs).unwrap();
                let s = tape.sum(all).unwrap();
                tape.backward(s).unwrap();
                store.zero_grad();
                tape.accumulate_param_grads(&mut store).unwrap();
            })
        });
    }
    {
        // The same GRU as one fused sequence operation (GruSeqOp).
        let mut store = ParamStore::<f32>::new();
        let gru = Gru::new(&mut store, "gru", W, W, &mut g).unwrap();
        let t_len = xs.len();
        let mut flat = Vec::with_capacity(t_len * B * W);
        for x in &xs {
            flat.extend_from_slice(x.as_slice());
        }
        let x_seq = Tensor::new(t_len * B, W, flat).unwrap();
        let mut tape = Tape::new();
        group.bench_function("gru_fused_sequence", |b| {
            b.iter(|| {
                tape.reset();
                let xv = tape.input(&x_seq).unwrap();
                let h = tape.input(&h0).unwrap();
                let hs = gru.cell.forward_fused(&mut tape, &store, xv, h).unwrap();
                let s = tape.sum(hs).unwrap();
                tape.backward(s).unwrap();
                store.zero_grad();
                tape.accumulate_param_grads(&mut store).unwrap();
            })
        });
    }
    {
        let mut store = ParamStore::<f32>::new();
        let lstm = Lstm::new(&mut store, "lstm", W, W, &mut g).unwrap();
        let mut tape = Tape::new();
        let (mut xv, mut hs) = (Vec::with_capacity(xs.len()), Vec::with_capacity(xs.len()));
        group.bench_function("lstm", |b| {
            b.iter(|| {
                tape.reset();
                xv.clear();
                for x in &xs {
                    xv.push(tape.input(x).unwrap());
                }
                let h = tape.input(&h0).unwrap();
                let c0 = tape.input(&h0).unwrap();
                lstm.forward_seq(&mut tape, &store, &xv, h, c0, &mut hs)
                    .unwrap();
                let s = tape.sum(*hs.last().unwrap()).unwrap();
                tape.backward(s).unwrap();
                store.zero_grad();
                tape.accumulate_param_grads(&mut store).unwrap();
            })
        });
    }
    group.finish();
}

/// faer's sequential f32 product at the GRU's shape and at a large square shape: the peak the
/// GFLOP/s above are compared with.
fn matmul_peak(c: &mut Criterion) {
    let mut g = rng();
    let mut group = c.benchmark_group("faer_matmul_f32_seq");
    // (m, n, k, op(A), op(B)): the GRU's forward gates, its two backward products, and a large
    // square product for the machine's peak.
    let shapes = [
        (
            64usize,
            192usize,
            64usize,
            Trans::No,
            Trans::Yes,
            "gates_x_Wt",
        ),
        (64, 64, 192, Trans::No, Trans::No, "dx_dG_W"),
        (192, 64, 64, Trans::Yes, Trans::No, "dW_dGt_x"),
        (512, 512, 512, Trans::No, Trans::Yes, "square_512"),
        (64_000, 192, 64, Trans::No, Trans::Yes, "seq_gates_X_Wt"),
        (64_000, 64, 192, Trans::No, Trans::No, "seq_dX_dG_W"),
        (192, 64, 64_000, Trans::Yes, Trans::No, "seq_dW_dGt_X"),
    ];
    for (m, n, k, ta, tb, name) in shapes {
        let a = rand_t(&mut g, m, k);
        let (ar, ac) = if ta == Trans::Yes { (k, m) } else { (m, k) };
        let bm = rand_t(&mut g, n, k);
        let (br, bc) = if tb == Trans::Yes { (n, k) } else { (k, n) };
        let mut d = vec![0.0f32; m * n];
        for acc in [false, true] {
            group.bench_function(format!("{name}_{m}x{n}x{k}_acc={acc}"), |b| {
                b.iter(|| {
                    gemm(
                        &mut d,
                        m,
                        n,
                        acc,
                        a.as_slice(),
                        ar,
                        ac,
                        ta,
                        bm.as_slice(),
                        br,
                        bc,
                        tb,
                        1.0,
                    );
                    black_box(&d);
                })
            });
        }
    }
    group.finish();
}

criterion_group!(benches, op_overhead, linear, recurrent, matmul_peak);
criterion_main!(benches);
