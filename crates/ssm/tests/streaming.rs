//! The streaming `StreamingFilter` gives the batch path's numbers (`Mts3::forward`) step
//! by step — predictions, fast priors and posteriors, task priors and posteriors — on 1, 2 and 3
//! levels with compat options, observed and missing steps; typed errors for bad input; `reset`
//! repeats a run exactly; a warmed-up step allocates nothing.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use mts3_nn::{Tape, Tensor};
use mts3_ssm::{Compat, ModelConfig, Mts3, StreamingFilter};
use mts3_train::{ModelError, SeqBatch};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

struct Counting;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static COUNT: Cell<usize> = const { Cell::new(0) };
}

// SAFETY: forwards to the system allocator; only counts calls made by the test thread.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        if COUNTING.with(Cell::get) {
            COUNT.with(|c| c.set(c.get() + 1));
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        if COUNTING.with(Cell::get) {
            COUNT.with(|c| c.set(c.get() + 1));
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations_during(f: impl FnOnce()) -> usize {
    COUNT.with(|c| c.set(0));
    COUNTING.with(|c| c.set(true));
    f();
    COUNTING.with(|c| c.set(false));
    COUNT.with(Cell::get)
}

const D: usize = 3;
const A: usize = 2;
const M: usize = 4;
const T: usize = 36;

/// A small model whose every parameter is perturbed at random, so that the couplings `C`, `Y`
/// (zero at init) and the LayerNorm act and every weight matters.
fn model(strides: &[usize], compat: Compat, seed: u64) -> Mts3<f32> {
    let cfg = ModelConfig {
        obs_dim: D,
        act_dim: A,
        latent: M,
        strides: strides.to_vec(),
        encoder_hidden: 7,
        control_hidden: 9,
        abstract_hidden: 10,
        decoder_hidden: 11,
        compat,
        ..ModelConfig::default()
    }
    .check()
    .unwrap();
    let mut model = Mts3::<f32>::new(cfg, seed).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed + 100);
    let ids: Vec<_> = model.store.ids().collect();
    for id in ids {
        let name = model.store.name(id).unwrap().to_string();
        // Transitions and couplings stay near their (stable) init; the rest moves more.
        let scale = if name.ends_with(".A") || name.ends_with(".X") {
            0.05
        } else if name.ends_with(".C") || name.ends_with(".Y") {
            0.15
        } else {
            0.3
        };
        for v in model.store.value_mut(id).unwrap().as_mut_slice() {
            *v += rng.random_range(-scale..scale);
        }
    }
    model
}

struct Sequence {
    obs: Vec<f32>,
    act: Vec<f32>,
    observed: Vec<bool>,
}

fn sequence(seed: u64, observed: impl Fn(usize, &mut ChaCha8Rng) -> bool) -> Sequence {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let obs = (0..T * D).map(|_| rng.random_range(-1.0..1.0)).collect();
    let act = (0..T * A).map(|_| rng.random_range(-1.0..1.0)).collect();
    let observed = (0..T).map(|t| observed(t, &mut rng)).collect();
    Sequence { obs, act, observed }
}

/// Random mask (p = 0.7) with the whole window of steps 12..18 missing.
fn mixed(seed: u64) -> Sequence {
    sequence(seed, |t, rng| {
        !(12..18).contains(&t) && rng.random_range(0.0..1.0) < 0.7
    })
}

/// The long-horizon pattern: the first 12 steps observed, the rest missing.
fn long_horizon(seed: u64) -> Sequence {
    sequence(seed, |t, _| t < 12)
}

/// Everything the batch path computes, one row per step (or window).
struct Batch {
    pred: (Vec<f32>, Vec<f32>),
    prior: (Vec<f32>, Vec<f32>),
    post: (Vec<f32>, Vec<f32>),
    task_prior: Vec<(Vec<f32>, Vec<f32>)>,
    task_post: Vec<(Vec<f32>, Vec<f32>)>,
}

fn batch(model: &Mts3<f32>, s: &Sequence) -> Batch {
    let b = SeqBatch {
        batch: 1,
        steps: T,
        obs: Tensor::new(T, D, s.obs.clone()).unwrap(),
        act: Tensor::new(T, A, s.act.clone()).unwrap(),
        observed: s.observed.clone(),
    };
    let mut tape = Tape::new();
    let tr = model.forward(&mut tape, &b).unwrap();
    let v = |x| tape.value(x).unwrap().as_slice().to_vec();
    Batch {
        pred: (v(tr.pred.0), v(tr.pred.1)),
        prior: (v(tr.prior.0), v(tr.prior.1)),
        post: (v(tr.post.0), v(tr.post.1)),
        task_prior: tr
            .slow
            .iter()
            .map(|l| (v(l.prior.0), v(l.prior.1)))
            .collect(),
        task_post: tr.slow.iter().map(|l| (v(l.post.0), v(l.post.1))).collect(),
    }
}

/// Tolerance, relative to the magnitude of the compared quantity (the largest element of the
/// vector — a covariance row `[σu | σl | σs]`, a mean, a prediction — and at least `FLOOR`):
/// `σs` and small means are differences of larger terms, so their f32 rounding is relative to
/// those terms, not to the result.
const TOL: f32 = 1e-5;
const FLOOR: f32 = 1e-1;

fn assert_close(what: &str, t: usize, got: &[f32], want: &[f32]) {
    assert_eq!(got.len(), want.len(), "{what} at step {t}: lengths");
    let scale = want.iter().fold(FLOOR, |a, w| a.max(w.abs()));
    for (j, (g, w)) in got.iter().zip(want).enumerate() {
        let err = (g - w).abs() / scale;
        assert!(
            err <= TOL,
            "{what} at step {t}, element {j}: stream {g}, batch {w} (error {err:e} of {scale})"
        );
    }
}

/// How far ahead the streaming run queues planned actions.
#[derive(Clone, Copy, Debug)]
enum Plan {
    /// As many as the queue holds (the ring wraps).
    Greedy,
    /// Only what the next step needs: a whole top window at its start, else one action.
    JustEnough,
}

fn push_for_step(
    f: &mut StreamingFilter,
    s: &Sequence,
    t: usize,
    pushed: &mut usize,
    top: usize,
    plan: Plan,
) {
    let until = match plan {
        Plan::Greedy => T.min(t + f.capacity()),
        Plan::JustEnough if t % top == 0 => T.min(t + top),
        Plan::JustEnough => T.min(t + 1),
    };
    while *pushed < until {
        f.push_actions(&s.act[*pushed * A..(*pushed + 1) * A])
            .unwrap();
        *pushed += 1;
    }
}

/// Runs the filter over `s`, comparing each step with the batch path; returns the predictions.
fn stream_and_compare(model: &Mts3<f32>, s: &Sequence, plan: Plan) -> Vec<f32> {
    let want = batch(model, s);
    let strides = model.config().strides.clone();
    let top = strides.last().copied().unwrap_or(1);
    let mut f = StreamingFilter::new(model).unwrap();
    let mut pushed = 0;
    let mut preds = Vec::new();
    let (n2, n3) = (2 * M, 3 * M);
    for t in 0..T {
        push_for_step(&mut f, s, t, &mut pushed, top, plan);
        let o = &s.obs[t * D..(t + 1) * D];
        let p = f.step(s.observed[t].then_some(o)).unwrap();
        assert_eq!(p.step, t);
        assert_close(
            "predicted mean",
            t,
            p.mean,
            &want.pred.0[t * D..(t + 1) * D],
        );
        assert_close(
            "predicted variance",
            t,
            p.var,
            &want.pred.1[t * D..(t + 1) * D],
        );
        preds.extend_from_slice(p.mean);
        preds.extend_from_slice(p.var);
        let (q, r) = (f.fast_posterior(), f.fast_prior());
        assert_close(
            "fast posterior mean",
            t,
            q.mean,
            &want.post.0[t * n2..(t + 1) * n2],
        );
        assert_close(
            "fast posterior cov",
            t,
            q.cov,
            &want.post.1[t * n3..(t + 1) * n3],
        );
        assert_close(
            "fast prior mean",
            t,
            r.mean,
            &want.prior.0[t * n2..(t + 1) * n2],
        );
        assert_close(
            "fast prior cov",
            t,
            r.cov,
            &want.prior.1[t * n3..(t + 1) * n3],
        );
        for (i, &h) in strides.iter().enumerate() {
            let k = t / h;
            let prior = f.task_prior(i + 1).unwrap();
            let (pm, pc) = &want.task_prior[i];
            assert_close("task prior mean", t, prior.mean, &pm[k * n2..(k + 1) * n2]);
            assert_close("task prior cov", t, prior.cov, &pc[k * n3..(k + 1) * n3]);
            let post = f.task_posterior(i + 1);
            if (t + 1) % h == 0 {
                let post = post.expect("a finished window has a posterior");
                let (qm, qc) = &want.task_post[i];
                assert_close(
                    "task posterior mean",
                    t,
                    post.mean,
                    &qm[k * n2..(k + 1) * n2],
                );
                assert_close("task posterior cov", t, post.cov, &qc[k * n3..(k + 1) * n3]);
            } else {
                assert_eq!(
                    post.is_some(),
                    t >= h,
                    "posterior exists after the first window"
                );
            }
        }
        assert!(f.task_prior(strides.len() + 1).is_none());
    }
    preds
}

fn options() -> Compat {
    Compat {
        drop_action_covariance: true,
        initial_cov_ul_one: true,
        control_layer_norm: true,
        transition_init: true,
        ..Compat::default()
    }
}

#[test]
fn one_level_matches_the_batch_path() {
    for (seed, compat) in [(1, Compat::default()), (2, options())] {
        let model = model(&[], compat, seed);
        for s in [mixed(seed), long_horizon(seed)] {
            stream_and_compare(&model, &s, Plan::Greedy);
        }
    }
}

#[test]
fn two_levels_match_the_batch_path() {
    for (seed, compat) in [(3, Compat::default()), (4, options())] {
        let model = model(&[6], compat, seed);
        for s in [mixed(seed), long_horizon(seed)] {
            let a = stream_and_compare(&model, &s, Plan::Greedy);
            let b = stream_and_compare(&model, &s, Plan::JustEnough);
            assert_eq!(a, b, "how far ahead actions are queued changes nothing");
        }
    }
}

#[test]
fn three_levels_match_the_batch_path() {
    let layer_norm_only = Compat {
        control_layer_norm: true,
        ..Compat::default()
    };
    for (seed, compat) in [(5, layer_norm_only), (6, options())] {
        let model = model(&[3, 12], compat, seed);
        for s in [mixed(seed), long_horizon(seed)] {
            let a = stream_and_compare(&model, &s, Plan::Greedy);
            let b = stream_and_compare(&model, &s, Plan::JustEnough);
            assert_eq!(a, b);
        }
    }
}

/// Runs a whole sequence and returns every prediction (mean and variance).
fn run(f: &mut StreamingFilter, s: &Sequence) -> Vec<f32> {
    let mut out = Vec::new();
    let mut pushed = 0;
    for t in 0..T {
        push_for_step(f, s, t, &mut pushed, 1, Plan::Greedy);
        let o = &s.obs[t * D..(t + 1) * D];
        let p = f.step(s.observed[t].then_some(o)).unwrap();
        out.extend_from_slice(p.mean);
        out.extend_from_slice(p.var);
    }
    out
}

#[test]
fn reset_repeats_a_run_exactly() {
    let model = model(&[3, 6], options(), 7);
    let s = mixed(7);
    let mut f = StreamingFilter::new(&model).unwrap();
    let first = run(&mut f, &s);
    f.reset();
    assert_eq!(f.steps(), 0);
    assert_eq!(f.queued(), 0);
    assert!(f.task_posterior(1).is_none());
    let second = run(&mut f, &s);
    assert_eq!(first, second);
    // A different sequence gives different numbers (the comparison can fail).
    f.reset();
    assert_ne!(first, run(&mut f, &mixed(8)));
}

#[test]
fn bad_input_is_a_typed_error_and_changes_nothing() {
    let model = model(&[6], Compat::default(), 9);
    let s = mixed(9);
    let mut f = StreamingFilter::new(&model).unwrap();
    let mut reference = StreamingFilter::new(&model).unwrap();

    // No planned actions yet.
    let e = f.step(None).unwrap_err();
    assert!(
        matches!(
            e,
            ModelError::Shape {
                what: "planned actions",
                ..
            }
        ),
        "{e}"
    );
    // Actions: ragged, NaN, more than the queue holds.
    let e = f.push_actions(&[0.0; A + 1]).unwrap_err();
    assert!(matches!(e, ModelError::Shape { .. }), "{e}");
    let e = f.push_actions(&[0.0, f32::NAN]).unwrap_err();
    assert!(matches!(e, ModelError::NonFinite { index: 1, .. }), "{e}");
    let e = f
        .push_actions(&vec![0.0; (f.capacity() + 1) * A])
        .unwrap_err();
    assert!(matches!(e, ModelError::Shape { .. }), "{e}");
    assert_eq!(f.queued(), 0, "a refused push queues nothing");

    for g in [&mut f, &mut reference] {
        g.push_actions(&s.act[..6 * A]).unwrap();
    }
    // Observations: wrong length, NaN, infinity.
    assert!(matches!(
        f.step(Some(&[0.0; D + 1])).unwrap_err(),
        ModelError::Shape {
            what: "observation",
            ..
        }
    ));
    assert!(matches!(
        f.step(Some(&[0.0, f32::NAN, 0.0])).unwrap_err(),
        ModelError::NonFinite { index: 1, .. }
    ));
    assert!(matches!(
        f.step(Some(&[f32::INFINITY, 0.0, 0.0])).unwrap_err(),
        ModelError::NonFinite { index: 0, .. }
    ));
    for t in 0..6 {
        let o = &s.obs[t * D..(t + 1) * D];
        let a = f.step(Some(o)).unwrap().mean.to_vec();
        assert_eq!(
            a,
            reference.step(Some(o)).unwrap().mean,
            "errors left no trace"
        );
    }
    // Step 6 starts window 1: its prior needs all six planned actions of the window.
    f.push_actions(&s.act[6 * A..11 * A]).unwrap();
    let e = f.step(None).unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("window 1") && msg.contains("6..11"), "{msg}");
    assert_eq!(f.steps(), 6);
    f.push_actions(&s.act[11 * A..12 * A]).unwrap();
    reference.push_actions(&s.act[6 * A..12 * A]).unwrap();
    let a = f.step(None).unwrap().mean.to_vec();
    assert_eq!(a, reference.step(None).unwrap().mean);
}

#[test]
fn acausal_or_impossible_settings_are_refused() {
    let leaky = Compat {
        task_posterior: true,
        ..Compat::default()
    };
    let e = StreamingFilter::new(&model(&[6], leaky, 10)).unwrap_err();
    assert!(
        matches!(
            e,
            ModelError::Config {
                field: "compat.task_posterior",
                ..
            }
        ),
        "{e}"
    );
    let e = StreamingFilter::with_capacity(&model(&[6], Compat::default(), 10), 5).unwrap_err();
    assert!(
        matches!(
            e,
            ModelError::Config {
                field: "capacity",
                ..
            }
        ),
        "{e}"
    );
}

#[test]
fn warmed_up_steps_allocate_nothing() {
    let model = model(&[3, 6], options(), 11);
    let s = mixed(11);
    let mut f = StreamingFilter::new(&model).unwrap();
    f.push_actions(&s.act[..12 * A]).unwrap();
    let mut sink = 0.0;
    let n = allocations_during(|| {
        for t in 0..200 {
            let r = t % T;
            let o = &s.obs[r * D..(r + 1) * D];
            sink += f.step((t % 5 != 2).then_some(o)).unwrap().mean[0];
            f.push_actions(&s.act[r * A..(r + 1) * A]).unwrap();
        }
        f.reset();
        f.push_actions(&s.act[..6 * A]).unwrap();
        sink += f.step(None).unwrap().var[0];
    });
    assert!(sink.is_finite());
    assert_eq!(
        n, 0,
        "allocations in 200 steps with window boundaries and a reset"
    );
}

#[test]
fn cost_counts_the_papers_sizes() {
    // D = A = 6, m = 30, hidden 120/240, two levels H = 75: the numbers in the module docs.
    let cfg = ModelConfig {
        obs_dim: 6,
        act_dim: 6,
        ..ModelConfig::default()
    }
    .check()
    .unwrap();
    let f = StreamingFilter::new(&Mts3::<f32>::new(cfg, 0).unwrap()).unwrap();
    let c = f.cost();
    assert_eq!(c.observed_step, 74_580);
    assert_eq!(c.missing_step, 50_580);
    assert_eq!(c.per_action, 38_400);
    assert_eq!(c.boundary, 32_400);
}

#[test]
fn a_state_copy_reproduces_the_run_and_refuses_another_models_filter() {
    let model = model(&[6], options(), 11);
    let s = mixed(12);
    let mut f = StreamingFilter::new(&model).unwrap();
    let mut pushed = 0;
    for t in 0..15 {
        push_for_step(&mut f, &s, t, &mut pushed, 6, Plan::JustEnough);
        f.step(s.observed[t].then(|| &s.obs[t * D..(t + 1) * D]))
            .unwrap();
    }
    // A clone that ran elsewhere takes the state and continues exactly as the original.
    let mut branch = f.clone();
    branch.reset();
    branch.push_actions(&s.act[..A]).unwrap();
    branch.step(None).unwrap();
    let n = allocations_during(|| branch.copy_state_from(&f).unwrap());
    assert_eq!(n, 0, "allocations in a state copy");
    for t in 15..T {
        let before = pushed;
        push_for_step(&mut f, &s, t, &mut pushed, 6, Plan::JustEnough);
        branch.push_actions(&s.act[before * A..pushed * A]).unwrap();
        let o = s.observed[t].then(|| &s.obs[t * D..(t + 1) * D]);
        let want = f.step(o).unwrap().mean.to_vec();
        assert_eq!(branch.step(o).unwrap().mean, &want[..], "step {t}");
    }
    let other = StreamingFilter::new(&self::model(&[4], options(), 11)).unwrap();
    let err = branch.copy_state_from(&other).unwrap_err().to_string();
    assert!(err.contains("strides"), "{err}");
}
