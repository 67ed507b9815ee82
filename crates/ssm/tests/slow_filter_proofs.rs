//! Proofs on the slow filter op itself ([`mts3_ssm::SlowFilter`], docs/math.md §8):
//!
//! * **permutation invariance**: permuting, within each window, the abstract observations
//!   (`β`, `ν` rows with their observed flags — in the model they are encoded from `[o, τ]`, so
//!   this is the observations together with their time features) and, independently, the
//!   abstract-action elements (`α`, `ρ`) leaves every task prior and posterior and every
//!   abstract action unchanged, to rounding: the set update and the aggregation see a set;
//! * **one observation per window is one RKN update**: with one observed step per window
//!   (H = 1, or H > 1 with all but one step masked) the task posterior is
//!   `mts3_belief::observation_update` of the op's own task prior.
//!
//! Shown once to fail (by hand, reverted, never committed): with the set
//! update's weight `1/ν` of a window's first element and `σu⁺` of `observation_update` each
//! scaled by `1 + 1e-6`, 16 cases, both failed and shrank: the permutation proof with "task
//! posterior mean[12]: -0.9724985942260765 against -0.9724979866996394" (the first element's
//! weight moved with the permutation), the RKN proof with "task posterior cov (window 0)[0]:
//! 0.5419984705572357 against 0.5419995215400438".

use crate::common;

use std::sync::Arc;

use common::{block_diagonals, block_matrix, check_all, flags, values};
use mts3_belief::{BeliefMut, BeliefRef, observation_update};
use mts3_nn::{CustomOp, Tape, Tensor};
use mts3_ssm::{ActionInputs, SlowFilter, SlowFilterInputs, SlowFilterOutputs};
use proptest::prelude::*;

/// What the slow filter op is given, by name.
struct SlowInputs<'a> {
    batch: usize,
    steps: usize,
    m: usize,
    window: usize,
    observed: &'a [bool],
    init: (f64, f64),
    drop_action_covariance: bool,
    /// `T·B × m` abstract observations and their variances.
    beta: &'a [f64],
    nu: &'a [f64],
    /// `T·B × 2m` abstract-action elements and their variances.
    alpha: &'a [f64],
    rho: &'a [f64],
    /// `2m × 2m` task transition and abstract-action matrix; `1 × 2m` process noise (positive).
    x: &'a [f64],
    y: &'a [f64],
    s: &'a [f64],
}

/// What it gives back, `K·B` rows each.
#[derive(Debug)]
struct SlowOutputs {
    prior: (Vec<f64>, Vec<f64>),
    post: (Vec<f64>, Vec<f64>),
    action: (Vec<f64>, Vec<f64>),
}

/// Runs the slow filter op of a top level directly on a tape, through its named inputs and
/// outputs ([`SlowFilterInputs`], [`SlowFilterOutputs`]): the only place in the file that builds
/// the op.
fn run_slow_filter(i: &SlowInputs<'_>) -> SlowOutputs {
    let (tb, m) = (i.steps * i.batch, i.m);
    let mut tape = Tape::<f64>::new();
    let mut input = |rows, cols, data: &[f64]| {
        tape.input(&Tensor::from_slice(rows, cols, data).unwrap())
            .unwrap()
    };
    let inputs = SlowFilterInputs {
        beta: input(tb, m, i.beta),
        nu: input(tb, m, i.nu),
        x: input(2 * m, 2 * m, i.x),
        s: input(1, 2 * m, i.s),
        action: Some(ActionInputs {
            alpha: input(tb, 2 * m, i.alpha),
            rho: input(tb, 2 * m, i.rho),
            y: input(2 * m, 2 * m, i.y),
        }),
        upper: None,
    };
    let op: Arc<dyn CustomOp<f64>> = Arc::new(SlowFilter {
        batch: i.batch,
        steps: i.steps,
        m,
        window: i.window,
        upper_window: None,
        observed: i.observed.to_vec(),
        init: i.init,
        drop_action_covariance: i.drop_action_covariance,
        action_abstraction: true,
        memory: true,
        divergence: Default::default(),
    });
    let outs = SlowFilterOutputs::from(tape.custom(&op, &inputs.to_vec()).unwrap());
    let v = |var| tape.value(var).unwrap().as_slice().to_vec();
    SlowOutputs {
        prior: (v(outs.prior.0), v(outs.prior.1)),
        post: (v(outs.post.0), v(outs.post.1)),
        action: (v(outs.action.0), v(outs.action.1)),
    }
}

/// A drawn slow level: sizes, set elements, masks, parameters.
#[derive(Debug, Clone)]
struct Level {
    m: usize,
    b: usize,
    h: usize,
    k: usize,
    beta: Vec<f64>,
    nu: Vec<f64>,
    alpha: Vec<f64>,
    rho: Vec<f64>,
    observed: Vec<bool>,
    x: Vec<f64>,
    y: Vec<f64>,
    s: Vec<f64>,
    init_var: f64,
    drop_action_covariance: bool,
}

impl Level {
    fn inputs<'a>(&'a self, x: &'a [f64], y: &'a [f64]) -> SlowInputs<'a> {
        SlowInputs {
            batch: self.b,
            steps: self.h * self.k,
            m: self.m,
            window: self.h,
            observed: &self.observed,
            init: (self.init_var, 0.0),
            drop_action_covariance: self.drop_action_covariance,
            beta: &self.beta,
            nu: &self.nu,
            alpha: &self.alpha,
            rho: &self.rho,
            x,
            y,
            s: &self.s,
        }
    }

    fn run(&self) -> SlowOutputs {
        let (x, y) = (block_matrix(self.m, &self.x), block_matrix(self.m, &self.y));
        run_slow_filter(&self.inputs(&x, &y))
    }
}

/// A level with windows of `h ∈ hs` steps.
fn level(hs: std::ops::RangeInclusive<usize>) -> impl Strategy<Value = Level> {
    (1usize..=3, 1usize..=2, hs, 1usize..=3).prop_flat_map(|(m, b, h, k)| {
        let tb = h * k * b;
        (
            (values(-2.0..2.0, tb * m), values(0.05..5.0, tb * m)),
            (values(-2.0..2.0, tb * 2 * m), values(0.05..5.0, tb * 2 * m)),
            flags(tb),
            (block_diagonals(m), block_diagonals(m)),
            values(0.05..2.0, 2 * m),
            0.5f64..10.0,
            any::<bool>(),
        )
            .prop_map(
                move |((beta, nu), (alpha, rho), observed, (x, y), s, init_var, drop)| Level {
                    m,
                    b,
                    h,
                    k,
                    beta,
                    nu,
                    alpha,
                    rho,
                    observed,
                    x,
                    y,
                    s,
                    init_var,
                    drop_action_covariance: drop,
                },
            )
    })
}

/// One permutation of `0..h` per window and batch row (`K·B`, row `k·B + b`).
fn permutations(h: usize, n: usize) -> impl Strategy<Value = Vec<Vec<usize>>> {
    prop::collection::vec(Just((0..h).collect::<Vec<_>>()).prop_shuffle(), n)
}

/// `src` (time-major `T·B × width`) with the steps of window `k`, row `b` reordered by
/// `perm[k·B + b]`: position `n` of the window takes the step `perm[n]`.
fn permute<V: Copy>(
    src: &[V],
    width: usize,
    (b, h): (usize, usize),
    perm: &[Vec<usize>],
) -> Vec<V> {
    let mut dst = src.to_vec();
    for (kb, p) in perm.iter().enumerate() {
        let (k, row) = (kb / b, kb % b);
        for (n, &from) in p.iter().enumerate() {
            let d = ((k * h + n) * b + row) * width;
            let s = ((k * h + from) * b + row) * width;
            dst[d..d + width].copy_from_slice(&src[s..s + width]);
        }
    }
    dst
}

/// Sums of up to five terms taken in another order: rounding only.
const PERM_TOL: f64 = 1e-11;

fn permutation_leaves_the_task_unchanged(
    lv: Level,
    obs_perm: Vec<Vec<usize>>,
    act_perm: Vec<Vec<usize>>,
) -> Result<(), TestCaseError> {
    let (m, bh) = (lv.m, (lv.b, lv.h));
    let permuted = Level {
        beta: permute(&lv.beta, m, bh, &obs_perm),
        nu: permute(&lv.nu, m, bh, &obs_perm),
        observed: permute(&lv.observed, 1, bh, &obs_perm),
        alpha: permute(&lv.alpha, 2 * m, bh, &act_perm),
        rho: permute(&lv.rho, 2 * m, bh, &act_perm),
        ..lv.clone()
    };
    let (a, b) = (lv.run(), permuted.run());
    check_all("task prior mean", &b.prior.0, &a.prior.0, PERM_TOL)?;
    check_all("task prior cov", &b.prior.1, &a.prior.1, PERM_TOL)?;
    check_all("task posterior mean", &b.post.0, &a.post.0, PERM_TOL)?;
    check_all("task posterior cov", &b.post.1, &a.post.1, PERM_TOL)?;
    check_all("abstract action mean", &b.action.0, &a.action.0, PERM_TOL)?;
    check_all("abstract action var", &b.action.1, &a.action.1, PERM_TOL)?;
    Ok(())
}

/// Two formulas of the same update (set sums against the RKN gain): rounding only.
const RKN_TOL: f64 = 1e-12;

/// `pick[k·B + b]`: `Some(n)` observes step `n` of window `k` in row `b` and masks the others,
/// `None` masks the whole window.
fn one_observation_is_one_rkn_update(
    lv: Level,
    pick: Vec<Option<usize>>,
) -> Result<(), TestCaseError> {
    let (m, b, h) = (lv.m, lv.b, lv.h);
    let mut observed = vec![false; lv.observed.len()];
    for (kb, p) in pick.iter().enumerate() {
        if let Some(n) = p {
            observed[(kb / b * h + n % h) * b + kb % b] = true;
        }
    }
    let lv = Level { observed, ..lv };
    let out = lv.run();
    let (n2, n3) = (b * 2 * m, b * 3 * m);
    let (mut obs, mut var) = (vec![0.0; b * m], vec![1.0; b * m]);
    let mut mask = vec![false; b];
    let (mut qm, mut qc) = (vec![0.0; n2], vec![0.0; n3]);
    for k in 0..lv.k {
        for row in 0..b {
            mask[row] = false;
            for n in 0..h {
                let i = (k * h + n) * b + row;
                if lv.observed[i] {
                    obs[row * m..(row + 1) * m].copy_from_slice(&lv.beta[i * m..(i + 1) * m]);
                    var[row * m..(row + 1) * m].copy_from_slice(&lv.nu[i * m..(i + 1) * m]);
                    mask[row] = true;
                }
            }
        }
        let prior = BeliefRef::new(
            &out.prior.0[k * n2..(k + 1) * n2],
            &out.prior.1[k * n3..(k + 1) * n3],
            m,
        )
        .unwrap();
        observation_update(
            prior,
            &obs,
            &var,
            Some(&mask),
            BeliefMut::new(&mut qm, &mut qc, m).unwrap(),
        )
        .unwrap();
        check_all(
            &format!("task posterior mean (window {k})"),
            &out.post.0[k * n2..(k + 1) * n2],
            &qm,
            RKN_TOL,
        )?;
        check_all(
            &format!("task posterior cov (window {k})"),
            &out.post.1[k * n3..(k + 1) * n3],
            &qc,
            RKN_TOL,
        )?;
    }
    Ok(())
}

fn with_permutations() -> impl Strategy<Value = (Level, Vec<Vec<usize>>, Vec<Vec<usize>>)> {
    level(2..=5).prop_flat_map(|lv| {
        let n = lv.k * lv.b;
        let h = lv.h;
        (Just(lv), permutations(h, n), permutations(h, n))
    })
}

fn with_picks() -> impl Strategy<Value = (Level, Vec<Option<usize>>)> {
    level(1..=3).prop_flat_map(|lv| {
        let n = lv.k * lv.b;
        let h = lv.h;
        (
            Just(lv),
            prop::collection::vec(prop::option::weighted(0.8, 0..h), n),
        )
    })
}

proptest! {
    #![proptest_config(common::config())]

    #[test]
    fn permuting_a_window_leaves_the_task_unchanged((lv, obs_perm, act_perm) in with_permutations()) {
        permutation_leaves_the_task_unchanged(lv, obs_perm, act_perm)?;
    }

    #[test]
    fn one_observation_per_window_is_one_rkn_update((lv, pick) in with_picks()) {
        one_observation_is_one_rkn_update(lv, pick)?;
    }
}
