//! (j) `f32` forwards agree with `f64` forwards on the same (f32-representable) inputs.
//!
//! Tolerance: every output element within `TOL · max(|x₆₄|, s)` of the f64 result, where `s` is
//! the largest magnitude in that output buffer (so near-zero entries such as a small `σs` are
//! judged on the buffer's scale). `TOL = 2e-5`, justified as follows: f32's unit roundoff is
//! `u = 2⁻²⁴ ≈ 6e-8`; the longest chains are the set sums over up to 100 elements and the
//! `3m`-term products of `fact` (≤ 90 terms at m = 30), whose forward error is bounded by about
//! `k·u·κ` with `k ≤ 100` terms and a condition factor `κ ≤ 1/(1 − ρ²) ≈ 5` for correlations
//! |ρ| ≤ 0.9, i.e. ≈ 3e-5 in the worst case; measured worst cases over the cases below are
//! printed by `cargo test -p mts3-belief --test integration precision:: -- --nocapture`
//! (≈ 1e-6).

use crate::common::{Rng, random_belief};
use faer::Accum;
use mts3_belief::*;

const TOL: f64 = 2e-5;

fn f32s(x: &[f64]) -> Vec<f32> {
    x.iter().map(|&v| v as f32).collect()
}

fn widen(x: &[f32]) -> Vec<f64> {
    x.iter().map(|&v| f64::from(v)).collect()
}

/// Rounds the inputs to f32 once, so that both precisions see identical inputs.
fn round(x: Vec<f64>) -> Vec<f64> {
    widen(&f32s(&x))
}

/// Worst error of `lo` against `hi`, in units of `max(|hi|, max|hi|)` (see the module docs).
fn worst(lo: &[f32], hi: &[f64]) -> f64 {
    let s = hi
        .iter()
        .fold(0.0f64, |a, x| a.max(x.abs()))
        .max(f64::MIN_POSITIVE);
    lo.iter()
        .zip(hi)
        .map(|(&l, &h)| (f64::from(l) - h).abs() / h.abs().max(s))
        .fold(0.0, f64::max)
}

struct Worst(Vec<(&'static str, f64)>);

impl Worst {
    fn record(&mut self, what: &'static str, lo: &[f32], hi: &[f64]) {
        let e = worst(lo, hi);
        match self.0.iter_mut().find(|(w, _)| *w == what) {
            Some((_, v)) => *v = v.max(e),
            None => self.0.push((what, e)),
        }
    }
}

fn run_case(seed: u64, worst_seen: &mut Worst) {
    let mut rng = Rng::new(seed);
    let batch = 1 + (seed % 4) as usize;
    let m = [1, 5, 15, 30][(seed / 4 % 4) as usize];
    let n = [1, 10, 75, 100][(seed / 16 % 4) as usize];
    let (mean, cov) = random_belief(&mut rng, batch, m);
    let (mean, cov) = (round(mean), round(cov));
    let w = round(rng.normals(batch * m, 1.5));
    let r = round(rng.variances(batch * m, 1e-3, 10.0));
    let obs = round(rng.normals(batch * n * m, 1.5));
    let var = round(rng.variances(batch * n * m, 1e-2, 10.0));
    let mask = rng.bools(batch * n, 0.8);
    let mat = round(rng.normals(4 * m * m, 0.3));
    let noise = round(rng.variances(2 * m, 1e-3, 0.5));
    let control = round(rng.normals(batch * 2 * m, 1.0));

    let p64 = BeliefRef::new(&mean, &cov, m).unwrap();
    let (mean32, cov32) = (f32s(&mean), f32s(&cov));
    let p32 = BeliefRef::new(&mean32, &cov32, m).unwrap();
    let shape = p64.shape();

    let (mut o64, mut o32) = (Belief::<f64>::zeros(shape), Belief::<f32>::zeros(shape));
    observation_update(p64, &w, &r, None, o64.view_mut()).unwrap();
    observation_update(p32, &f32s(&w), &f32s(&r), None, o32.view_mut()).unwrap();
    worst_seen.record("observation update mean", o32.mean(), o64.mean());
    worst_seen.record("observation update cov", o32.cov(), o64.cov());

    let (mut s64, mut s32) = (Belief::<f64>::zeros(shape), Belief::<f32>::zeros(shape));
    set_update(p64, &obs, &var, Some(&mask), s64.view_mut()).unwrap();
    set_update(p32, &f32s(&obs), &f32s(&var), Some(&mask), s32.view_mut()).unwrap();
    worst_seen.record("set update mean", s32.mean(), s64.mean());
    worst_seen.record("set update cov", s32.cov(), s64.cov());

    let mut inv64 = vec![0.0; cov.len()];
    let mut inv32 = vec![0.0f32; cov.len()];
    block_inverse(&cov, m, &mut inv64).unwrap();
    block_inverse(&cov32, m, &mut inv32).unwrap();
    worst_seen.record("block inverse", &inv32, &inv64);

    let width = 2 * m;
    let mu0 = vec![0.0; batch * width];
    let s0 = vec![1.0; batch * width];
    let elems = round(rng.normals(batch * n * width, 1.0));
    let evar = round(rng.variances(batch * n * width, 1e-2, 10.0));
    let (mut a64, mut a32) = (
        DiagGaussian::<f64>::zeros(batch * width),
        DiagGaussian::<f32>::zeros(batch * width),
    );
    bayesian_aggregation(
        DiagRef::new(&mu0, &s0).unwrap(),
        &elems,
        &evar,
        Some(&mask),
        batch,
        a64.view_mut(),
    )
    .unwrap();
    let (mu0_32, s0_32) = (f32s(&mu0), f32s(&s0));
    bayesian_aggregation(
        DiagRef::new(&mu0_32, &s0_32).unwrap(),
        &f32s(&elems),
        &f32s(&evar),
        Some(&mask),
        batch,
        a32.view_mut(),
    )
    .unwrap();
    worst_seen.record("aggregation mean", a32.mean(), a64.mean());
    worst_seen.record("aggregation var", a32.var(), a64.var());

    let t64 = FactorizedTransition::new(&mat, m).unwrap();
    let t32 = FactorizedTransition::new(&f32s(&mat), m).unwrap();
    let (mut c64, mut c32) = (vec![0.0; cov.len()], vec![0.0f32; cov.len()]);
    t64.forward_cov(&cov, &mut c64, Accum::Replace).unwrap();
    t32.forward_cov(&cov32, &mut c32, Accum::Replace).unwrap();
    worst_seen.record("fact(M, Σ)", &c32, &c64);

    let (mut q64, mut q32) = (Belief::<f64>::zeros(shape), Belief::<f32>::zeros(shape));
    task_conditional_predict(
        s64.view(),
        &control,
        p64,
        &noise,
        &t64,
        &t64,
        q64.view_mut(),
    )
    .unwrap();
    // The f64 posterior rounded to f32, so that the comparison isolates the predict.
    let (sm32, sc32) = (f32s(s64.mean()), f32s(s64.cov()));
    let s64_as_32 = BeliefRef::new(&sm32, &sc32, m).unwrap();
    task_conditional_predict(
        s64_as_32,
        &f32s(&control),
        p32,
        &f32s(&noise),
        &t32,
        &t32,
        q32.view_mut(),
    )
    .unwrap();
    worst_seen.record("task-conditional predict mean", q32.mean(), q64.mean());
    worst_seen.record("task-conditional predict cov", q32.cov(), q64.cov());
}

#[test]
fn f32_forwards_agree_with_f64() {
    let mut worst_seen = Worst(Vec::new());
    for seed in 0..256 {
        run_case(seed, &mut worst_seen);
    }
    for (what, e) in &worst_seen.0 {
        println!("{what:32} worst f32 error {e:.2e} (tolerance {TOL:.0e})");
    }
    for (what, e) in &worst_seen.0 {
        assert!(*e < TOL, "{what}: f32 error {e:.3e} exceeds {TOL:.0e}");
    }
}

/// A 450-step filter (observation update, then predict with the paper's initial transition,
/// 30 % of the steps missing) run in both precisions: the f32 error does not accumulate,
/// because the filter forgets its past at the rate of the observation updates.
#[test]
fn f32_filter_stays_close_to_f64_over_450_steps() {
    let (batch, m, steps) = (4, 15, 450);
    let mut rng = Rng::new(42);
    let obs = round(rng.normals(steps * batch * m, 1.0));
    let var = round(rng.variances(steps * batch * m, 1e-2, 1.0));
    let mask = rng.bools(steps * batch, 0.7);
    let control = round(rng.normals(batch * 2 * m, 0.1));
    let noise = vec![0.1; 2 * m];
    let t64 = FactorizedTransition::<f64>::block_scaled(m, [1.0, 0.2, -0.2, 1.0]).unwrap();
    let t32 = FactorizedTransition::<f32>::block_scaled(m, [1.0, 0.2, -0.2, 1.0]).unwrap();
    let c64 = FactorizedTransition::<f64>::block_scaled(m, [0.0; 4]).unwrap();
    let c32 = FactorizedTransition::<f32>::block_scaled(m, [0.0; 4]).unwrap();
    let task64 = Belief::<f64>::isotropic(batch, m, 0.0, 1.0, 0.0).unwrap();
    let task32 = Belief::<f32>::isotropic(batch, m, 0.0, 1.0, 0.0).unwrap();
    let (mut prior64, mut prior32) = (
        Belief::<f64>::isotropic(batch, m, 0.0, 10.0, 0.0).unwrap(),
        Belief::<f32>::isotropic(batch, m, 0.0, 10.0, 0.0).unwrap(),
    );
    let (mut post64, mut post32) = (
        Belief::zeros(prior64.shape()),
        Belief::zeros(prior32.shape()),
    );
    let mut worst_seen = Worst(Vec::new());
    for t in 0..steps {
        let (w, r) = (
            &obs[t * batch * m..(t + 1) * batch * m],
            &var[t * batch * m..(t + 1) * batch * m],
        );
        let k = &mask[t * batch..(t + 1) * batch];
        observation_update(prior64.view(), w, r, Some(k), post64.view_mut()).unwrap();
        observation_update(
            prior32.view(),
            &f32s(w),
            &f32s(r),
            Some(k),
            post32.view_mut(),
        )
        .unwrap();
        task_conditional_predict(
            post64.view(),
            &control,
            task64.view(),
            &noise,
            &t64,
            &c64,
            prior64.view_mut(),
        )
        .unwrap();
        task_conditional_predict(
            post32.view(),
            &f32s(&control),
            task32.view(),
            &f32s(&noise),
            &t32,
            &c32,
            prior32.view_mut(),
        )
        .unwrap();
        worst_seen.record("filter mean", prior32.mean(), prior64.mean());
        worst_seen.record("filter cov", prior32.cov(), prior64.cov());
    }
    prior32.view().validate().unwrap();
    for (what, e) in &worst_seen.0 {
        println!("{what:32} worst f32 error over {steps} steps {e:.2e}");
        assert!(*e < 1e-4, "{what}: {e:.3e}");
    }
}
