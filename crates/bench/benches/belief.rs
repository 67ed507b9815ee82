//! Criterion benchmarks of every belief operation, forward and backward, at B = 1, 64, 256 and
//! m = 15, 30, in f32; plus the f32 matmul peak of this machine measured with faer in the same
//! run (`peak/matmul_f32_512`), so that kernel speeds can be read as a fraction of it.
//!
//! Each benchmark's throughput is its floating-point operation count (mul, add, div each one;
//! the counts are the formulas in `flops_*` below), so criterion's `elem/s` reads as FLOP/s.
//! `cargo xtask bench --bench belief` runs them; `cargo xtask perf-table` prints the table of
//! docs/PERFORMANCE.md from the results.

use std::hint::black_box;
use std::time::Duration;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use faer::{Accum, Mat, Par};
use mts3_belief::*;

const BATCHES: [usize; 3] = [1, 64, 256];
const LATENTS: [usize; 2] = [15, 30];
/// Set size of the task update and the aggregation: one window of the paper's H = 30 datasets.
const SET: usize = 30;

struct Inputs {
    m: usize,
    mean: Vec<f32>,
    cov: Vec<f32>,
    obs: Vec<f32>,
    var: Vec<f32>,
    set_obs: Vec<f32>,
    set_var: Vec<f32>,
    elems: Vec<f32>,
    elem_var: Vec<f32>,
    control: Vec<f32>,
    noise: Vec<f32>,
    prior0_mean: Vec<f32>,
    prior0_var: Vec<f32>,
    a: FactorizedTransition<f32>,
    c: FactorizedTransition<f32>,
}

fn lcg(state: &mut u64) -> f32 {
    *state = state
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    ((*state >> 40) as f32) / ((1u64 << 24) as f32)
}

impl Inputs {
    fn new(batch: usize, m: usize) -> Self {
        let mut s = 0x5eed_u64 + (batch * 100 + m) as u64;
        let mut vals = |n: usize, lo: f32, hi: f32| -> Vec<f32> {
            (0..n).map(|_| lo + (hi - lo) * lcg(&mut s)).collect()
        };
        let mean = vals(batch * 2 * m, -1.0, 1.0);
        let mut cov = vals(batch * 3 * m, 0.5, 2.0);
        for row in cov.chunks_exact_mut(3 * m) {
            for i in 0..m {
                row[2 * m + i] = 0.3 * (row[i] * row[m + i]).sqrt();
            }
        }
        let mat_a = vals(4 * m * m, -0.2, 0.2);
        let mat_c = vals(4 * m * m, -0.2, 0.2);
        Self {
            m,
            obs: vals(batch * m, -1.0, 1.0),
            var: vals(batch * m, 0.1, 1.0),
            set_obs: vals(batch * SET * m, -1.0, 1.0),
            set_var: vals(batch * SET * m, 0.1, 1.0),
            elems: vals(batch * SET * 2 * m, -1.0, 1.0),
            elem_var: vals(batch * SET * 2 * m, 0.1, 1.0),
            control: vals(batch * 2 * m, -0.1, 0.1),
            noise: vals(2 * m, 0.05, 0.2),
            prior0_mean: vec![0.0; batch * 2 * m],
            prior0_var: vec![1.0; batch * 2 * m],
            a: FactorizedTransition::new(&mat_a, m).unwrap(),
            c: FactorizedTransition::new(&mat_c, m).unwrap(),
            mean,
            cov,
        }
    }
    fn belief(&self) -> BeliefRef<'_, f32> {
        BeliefRef::new(&self.mean, &self.cov, self.m).unwrap()
    }
}

// FLOP counts per call (B rows, latent m, set size N).
fn flops_obs(b: usize, m: usize, backward: bool) -> u64 {
    ((if backward { 40 } else { 18 }) * b * m) as u64
}
fn flops_set(b: usize, m: usize, n: usize, backward: bool) -> u64 {
    ((if backward { 10 * n + 35 } else { 4 * n + 15 }) * b * m) as u64
}
fn flops_agg(b: usize, w: usize, n: usize, backward: bool) -> u64 {
    ((if backward { 10 * n + 12 } else { 4 * n + 5 }) * b * w) as u64
}
fn flops_inv(b: usize, m: usize, backward: bool) -> u64 {
    ((if backward { 20 } else { 7 }) * b * m) as u64
}
/// `fact(M, Σ)`: one (B × 3m)·(3m × 3m) product; plus `M μ`: one (B × 2m)·(2m × 2m).
fn flops_fact(b: usize, m: usize, backward: bool) -> u64 {
    let f = 2 * b * 9 * m * m + 2 * b * 4 * m * m;
    (if backward { 2 * f } else { f }) as u64
}
/// Two mean products and two covariance products.
fn flops_fast_predict(b: usize, m: usize, backward: bool) -> u64 {
    2 * flops_fact(b, m, backward)
}
/// Two mean products, one full and one diagonal-input covariance product.
fn flops_task_predict(b: usize, m: usize, backward: bool) -> u64 {
    let f = 2 * 2 * b * 4 * m * m + 2 * b * 9 * m * m + 2 * b * 6 * m * m;
    (if backward { 2 * f } else { f }) as u64
}

/// One size's inputs and output buffers, shared by the groups of [`bench_ops`].
struct Case {
    batch: usize,
    m: usize,
    x: Inputs,
    /// The output gradients the backward passes are seeded with.
    seed_grad: Inputs,
    out: Belief<f32>,
    grad: Belief<f32>,
    g_task: Belief<f32>,
}

impl Case {
    fn new(batch: usize, m: usize) -> Self {
        let x = Inputs::new(batch, m);
        let shape = x.belief().shape();
        Self {
            batch,
            m,
            x,
            seed_grad: Inputs::new(batch, m),
            out: Belief::<f32>::zeros(shape),
            grad: Belief::<f32>::zeros(shape),
            g_task: Belief::<f32>::zeros(shape),
        }
    }
    fn id(&self, dir: &str) -> BenchmarkId {
        BenchmarkId::new(dir, format!("B{}/m{}", self.batch, self.m))
    }
}

fn bench_ops(c: &mut Criterion) {
    for &m in &LATENTS {
        for &batch in &BATCHES {
            let mut case = Case::new(batch, m);
            bench_updates(c, &mut case);
            bench_aggregation(c, &mut case);
            bench_inverse_and_fact(c, &mut case);
            bench_predicts(c, &mut case);
            black_box(&case.out);
        }
    }
}

/// The observation update and the set update, forward and backward.
fn bench_updates(c: &mut Criterion, case: &mut Case) {
    let (batch, m) = (case.batch, case.m);
    let Case {
        x,
        seed_grad,
        out,
        grad,
        ..
    } = case;
    let gseed = BeliefRef::new(&seed_grad.mean, &seed_grad.cov, m).unwrap();
    let id = |dir: &str| BenchmarkId::new(dir, format!("B{batch}/m{m}"));

    let mut g = c.benchmark_group("belief/observation_update");
    g.throughput(Throughput::Elements(flops_obs(batch, m, false)));
    g.bench_function(id("forward"), |bch| {
        bch.iter(|| observation_update(x.belief(), &x.obs, &x.var, None, out.view_mut()).unwrap())
    });
    let (mut gw, mut gr) = (vec![0.0; x.obs.len()], vec![0.0; x.var.len()]);
    g.throughput(Throughput::Elements(flops_obs(batch, m, true)));
    g.bench_function(id("backward"), |bch| {
        bch.iter(|| {
            observation_update_backward(
                x.belief(),
                &x.obs,
                &x.var,
                None,
                gseed,
                grad.view_mut(),
                &mut gw,
                &mut gr,
            )
            .unwrap()
        })
    });
    g.finish();

    let mut g = c.benchmark_group("belief/set_update");
    g.throughput(Throughput::Elements(flops_set(batch, m, SET, false)));
    g.bench_function(id("forward"), |bch| {
        bch.iter(|| set_update(x.belief(), &x.set_obs, &x.set_var, None, out.view_mut()).unwrap())
    });
    let (mut go, mut gv) = (vec![0.0; x.set_obs.len()], vec![0.0; x.set_var.len()]);
    g.throughput(Throughput::Elements(flops_set(batch, m, SET, true)));
    g.bench_function(id("backward"), |bch| {
        bch.iter(|| {
            set_update_backward(
                x.belief(),
                &x.set_obs,
                &x.set_var,
                None,
                gseed,
                grad.view_mut(),
                &mut go,
                &mut gv,
            )
            .unwrap()
        })
    });
    g.finish();
}

/// The Bayesian aggregation, forward and backward.
fn bench_aggregation(c: &mut Criterion, case: &mut Case) {
    let (batch, m) = (case.batch, case.m);
    let (x, seed_grad) = (&case.x, &case.seed_grad);
    let mut g = c.benchmark_group("belief/bayesian_aggregation");
    let prior0 = DiagRef::new(&x.prior0_mean, &x.prior0_var).unwrap();
    let mut agg = DiagGaussian::<f32>::zeros(batch * 2 * m);
    let mut gagg = DiagGaussian::<f32>::zeros(batch * 2 * m);
    g.throughput(Throughput::Elements(flops_agg(batch, 2 * m, SET, false)));
    g.bench_function(case.id("forward"), |bch| {
        bch.iter(|| {
            bayesian_aggregation(prior0, &x.elems, &x.elem_var, None, batch, agg.view_mut())
                .unwrap()
        })
    });
    let (mut ge, mut gev) = (vec![0.0; x.elems.len()], vec![0.0; x.elem_var.len()]);
    let gout = DiagRef::new(&seed_grad.prior0_mean, &seed_grad.prior0_var).unwrap();
    g.throughput(Throughput::Elements(flops_agg(batch, 2 * m, SET, true)));
    g.bench_function(case.id("backward"), |bch| {
        bch.iter(|| {
            bayesian_aggregation_backward(
                prior0,
                &x.elems,
                &x.elem_var,
                None,
                batch,
                gout,
                gagg.view_mut(),
                &mut ge,
                &mut gev,
            )
            .unwrap()
        })
    });
    g.finish();
}

/// The block inverse and the factorized propagation `fact`, forward and backward.
fn bench_inverse_and_fact(c: &mut Criterion, case: &mut Case) {
    let (batch, m) = (case.batch, case.m);
    let Case {
        x,
        seed_grad,
        out,
        grad,
        ..
    } = case;
    let gseed = BeliefRef::new(&seed_grad.mean, &seed_grad.cov, m).unwrap();
    let id = |dir: &str| BenchmarkId::new(dir, format!("B{batch}/m{m}"));

    let mut g = c.benchmark_group("belief/block_inverse");
    let mut inv = vec![0.0f32; x.cov.len()];
    g.throughput(Throughput::Elements(flops_inv(batch, m, false)));
    g.bench_function(id("forward"), |bch| {
        bch.iter(|| block_inverse(&x.cov, m, &mut inv).unwrap())
    });
    let mut ginv = vec![0.0f32; x.cov.len()];
    g.throughput(Throughput::Elements(flops_inv(batch, m, true)));
    g.bench_function(id("backward"), |bch| {
        bch.iter(|| block_inverse_backward(&x.cov, m, &seed_grad.cov, &mut ginv).unwrap())
    });
    g.finish();

    let mut g = c.benchmark_group("belief/fact");
    g.throughput(Throughput::Elements(flops_fact(batch, m, false)));
    g.bench_function(id("forward"), |bch| {
        bch.iter(|| {
            x.a.forward_mean(&x.mean, &mut out.view_mut().mean[..], Accum::Replace)
                .unwrap();
            x.a.forward_cov(&x.cov, &mut out.view_mut().cov[..], Accum::Replace)
                .unwrap();
        })
    });
    let mut tg = TransitionGrad::zeros(m);
    g.throughput(Throughput::Elements(flops_fact(batch, m, true)));
    g.bench_function(id("backward"), |bch| {
        bch.iter(|| {
            let gv = grad.view_mut();
            x.a.backward_mean(&x.mean, gseed.mean, gv.mean, &mut tg)
                .unwrap();
            x.a.backward_cov(&x.cov, gseed.cov, gv.cov, &mut tg)
                .unwrap();
        })
    });
    g.finish();
}

/// The task-conditional (fast) predict and the task (slow) predict, forward and backward.
fn bench_predicts(c: &mut Criterion, case: &mut Case) {
    let (batch, m) = (case.batch, case.m);
    let Case {
        x,
        seed_grad,
        out,
        grad,
        g_task,
        ..
    } = case;
    let gseed = BeliefRef::new(&seed_grad.mean, &seed_grad.cov, m).unwrap();
    let id = |dir: &str| BenchmarkId::new(dir, format!("B{batch}/m{m}"));

    let mut g = c.benchmark_group("belief/task_conditional_predict");
    g.throughput(Throughput::Elements(flops_fast_predict(batch, m, false)));
    g.bench_function(id("forward"), |bch| {
        bch.iter(|| {
            task_conditional_predict(
                x.belief(),
                &x.control,
                x.belief(),
                &x.noise,
                &x.a,
                &x.c,
                out.view_mut(),
            )
            .unwrap()
        })
    });
    let (mut gctl, mut gn) = (vec![0.0; x.control.len()], vec![0.0; x.noise.len()]);
    let (mut ga, mut gc) = (TransitionGrad::zeros(m), TransitionGrad::zeros(m));
    g.throughput(Throughput::Elements(flops_fast_predict(batch, m, true)));
    g.bench_function(id("backward"), |bch| {
        bch.iter(|| {
            task_conditional_predict_backward(
                x.belief(),
                x.belief(),
                &x.a,
                &x.c,
                gseed,
                grad.view_mut(),
                &mut gctl,
                g_task.view_mut(),
                &mut gn,
                &mut ga,
                &mut gc,
            )
            .unwrap()
        })
    });
    g.finish();

    let mut g = c.benchmark_group("belief/task_predict");
    let action = DiagRef::new(&x.control, &x.prior0_var).unwrap();
    g.throughput(Throughput::Elements(flops_task_predict(batch, m, false)));
    g.bench_function(id("forward"), |bch| {
        bch.iter(|| task_predict(x.belief(), action, &x.noise, &x.a, &x.c, out.view_mut()).unwrap())
    });
    let (mut gam, mut gav) = (vec![0.0; x.control.len()], vec![0.0; x.control.len()]);
    g.throughput(Throughput::Elements(flops_task_predict(batch, m, true)));
    g.bench_function(id("backward"), |bch| {
        bch.iter(|| {
            task_predict_backward(
                x.belief(),
                action,
                &x.a,
                &x.c,
                gseed,
                grad.view_mut(),
                &mut gam,
                &mut gav,
                &mut gn,
                &mut ga,
                &mut gc,
            )
            .unwrap()
        })
    });
    g.finish();
}

/// This machine's single-thread f32 matmul rate through faer, at a size where it is near peak.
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
        .warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_millis(800))
        .sample_size(20);
    targets = bench_peak, bench_ops
}
criterion_main!(benches);
