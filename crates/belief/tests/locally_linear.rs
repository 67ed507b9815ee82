//! The locally linear (RKN / HiP-RSSM) predict with per-row mixing weights:
//! the forward against a dense f64 reference (the `2m × 2m` mixed matrix built in `faer`,
//! `A Σ Aᵀ` on the block-diagonal covariance, its three block diagonals and the mean compared),
//! and the backward (posterior, weights, basis, control, noise and, through the task term, the
//! task belief and `C`) against central finite differences. Structured strategies as in
//! `fused.rs`: failures shrink and are persisted; `PROPTEST_CASES` raises the case count.

use crate::common::{
    beliefs, config, dense_fact, dense_mean, dot, finite_diff, matrix, max_rel_diff, rel_err_floor,
    values, variances,
};
use mts3_belief::*;
use proptest::prelude::*;

const H: f64 = 1e-6;
const TOL: f64 = 1e-6;

/// A task belief `(mean, cov)` and its coupling `C`.
type TaskCase = ((Vec<f64>, Vec<f64>), Vec<f64>);

#[derive(Debug, Clone)]
struct Case {
    batch: usize,
    m: usize,
    bases: usize,
    post: (Vec<f64>, Vec<f64>),
    weights: Vec<f64>,
    basis: Vec<f64>,
    control: Vec<f64>,
    noise: Vec<f64>,
    task: Option<TaskCase>,
    grad: (Vec<f64>, Vec<f64>),
}

fn case() -> impl Strategy<Value = Case> {
    (
        1usize..4,
        prop::sample::select(vec![1usize, 2, 3, 5]),
        1usize..5,
        any::<bool>(),
    )
        .prop_flat_map(|(batch, m, bases, with_task)| {
            (
                beliefs(batch, m),
                values(batch * bases, 1.0),
                prop::collection::vec(matrix(m), bases),
                values(batch * 2 * m, 1.0),
                variances(2 * m, 0.01, 1.0),
                (beliefs(batch, m), matrix(m)),
                (values(batch * 2 * m, 1.0), values(batch * 3 * m, 1.0)),
            )
                .prop_map(move |(post, weights, basis, control, noise, task, grad)| {
                    Case {
                        batch,
                        m,
                        bases,
                        post,
                        weights,
                        basis: basis.concat(),
                        control,
                        noise,
                        task: with_task.then_some(task),
                        grad,
                    }
                })
        })
}

fn shape(k: &Case) -> BeliefShape {
    BeliefShape {
        batch: k.batch,
        m: k.m,
    }
}

/// The dense reference: per row, `A = Σ α_k A⁽ᵏ⁾` built entry by entry, then `A μ`, the block
/// diagonals of `A Σ Aᵀ` (`common::dense_fact`), the control, the task term and the noise.
fn dense(k: &Case) -> (Vec<f64>, Vec<f64>) {
    let (m, n2, ml) = (k.m, 2 * k.m, 4 * k.m * k.m);
    let (mut mean, mut cov) = (Vec::new(), Vec::new());
    for b in 0..k.batch {
        let a: Vec<f64> = (0..ml)
            .map(|e| {
                (0..k.bases)
                    .map(|j| k.weights[b * k.bases + j] * k.basis[j * ml + e])
                    .sum()
            })
            .collect();
        let am = dense_mean(&a, &k.post.0, m, b);
        let ac = dense_fact(&a, &k.post.1, m, b);
        let (tm, tc) = match &k.task {
            Some(((mu, cv), c)) => (dense_mean(c, mu, m, b), dense_fact(c, cv, m, b)),
            None => (vec![0.0; n2], vec![0.0; 3 * m]),
        };
        mean.extend((0..n2).map(|i| am[i] + tm[i] + k.control[b * n2 + i]));
        cov.extend((0..3 * m).map(|i| ac[i] + tc[i] + if i < n2 { k.noise[i] } else { 0.0 }));
    }
    (mean, cov)
}

/// Runs the predict on the flat inputs `x` = [post mean, post cov, weights, basis, control,
/// noise, (task mean, task cov, C)].
fn run(k: &Case, x: &[Vec<f64>]) -> Belief<f64> {
    let s = shape(k);
    let term = k.task.as_ref().map(|_| {
        let c = FactorizedTransition::new(&x[8], k.m).unwrap();
        let mut term = TaskTerm::zeros(s);
        term.compute(&c, BeliefRef::new(&x[6], &x[7], k.m).unwrap())
            .unwrap();
        term
    });
    let mut prior = Belief::zeros(s);
    let mut scratch = vec![
        0.0;
        MixedShape {
            batch: k.batch,
            m: k.m,
            bases: k.bases
        }
        .scratch_len()
    ];
    mixed_transition_predict(
        BeliefRef::new(&x[0], &x[1], k.m).unwrap(),
        &x[2],
        &x[3],
        k.bases,
        &x[4],
        term.as_ref(),
        &x[5],
        &mut scratch,
        prior.view_mut(),
    )
    .unwrap();
    prior
}

fn inputs(k: &Case) -> Vec<Vec<f64>> {
    let mut x = vec![
        k.post.0.clone(),
        k.post.1.clone(),
        k.weights.clone(),
        k.basis.clone(),
        k.control.clone(),
        k.noise.clone(),
    ];
    if let Some(((mu, cv), c)) = &k.task {
        x.extend([mu.clone(), cv.clone(), c.clone()]);
    }
    x
}

proptest! {
    #![proptest_config(config(48))]

    #[test]
    fn mixed_predict_equals_dense(k in case()) {
        let prior = run(&k, &inputs(&k));
        let (mean, cov) = dense(&k);
        prop_assert!(max_rel_diff(prior.mean(), &mean) < 1e-12, "{:?} vs {:?}", prior.mean(), mean);
        prop_assert!(max_rel_diff(prior.cov(), &cov) < 1e-12, "{:?} vs {:?}", prior.cov(), cov);
    }

    #[test]
    fn one_basis_with_weight_one_is_the_fast_predict(k in case()) {
        // K = 1 and α = 1: the RKN predict is MTS3's one-level fast predict.
        let mut k = k;
        k.bases = 1;
        k.weights = vec![1.0; k.batch];
        k.basis.truncate(4 * k.m * k.m);
        k.task = None;
        let prior = run(&k, &inputs(&k));
        let a = FactorizedTransition::new(&k.basis, k.m).unwrap();
        let mut want = Belief::zeros(shape(&k));
        fast_predict(BeliefRef::new(&k.post.0, &k.post.1, k.m).unwrap(), &k.control, None, &k.noise, &a, want.view_mut()).unwrap();
        prop_assert!(max_rel_diff(prior.mean(), want.mean()) < 1e-12);
        prop_assert!(max_rel_diff(prior.cov(), want.cov()) < 1e-12);
    }

    #[test]
    fn mixed_predict_backward_equals_finite_differences(k in case()) {
        let x = inputs(&k);
        let (gm, gc) = &k.grad;
        let loss = |x: &[Vec<f64>]| {
            let p = run(&k, x);
            dot(p.mean(), gm) + dot(p.cov(), gc)
        };
        let numeric = finite_diff(&x, &mut |x| loss(x), H);
        let ms = MixedShape { batch: k.batch, m: k.m, bases: k.bases };
        let mut g: Vec<Vec<f64>> = x.iter().map(|v| vec![0.0; v.len()]).collect();
        let mut scratch = vec![0.0; ms.backward_scratch_len()];
        {
            let [g0, g1, g2, g3, g4, g5, ..] = &mut g[..] else { unreachable!() };
            mixed_transition_predict_backward(
                BeliefRef::new(&x[0], &x[1], k.m).unwrap(),
                &x[2],
                &x[3],
                k.bases,
                BeliefRef::new(gm, gc, k.m).unwrap(),
                &mut scratch,
                MixedGrads {
                    post: BeliefMut::new(g0, g1, k.m).unwrap(),
                    weights: g2,
                    basis: g3,
                    control: g4,
                    noise: g5,
                },
            )
            .unwrap();
        }
        if k.task.is_some() {
            // The task term's gradient is the prior's: its adjoints come from mts3-belief.
            let c = FactorizedTransition::new(&x[8], k.m).unwrap();
            let grad_term = BeliefRef::new(gm, gc, k.m).unwrap();
            let [.., g6, g7, g8] = &mut g[..] else { unreachable!() };
            task_term_backward_input(&c, grad_term, BeliefMut::new(g6, g7, k.m).unwrap()).unwrap();
            let mut gcm = TransitionGrad::zeros(k.m);
            task_term_backward_params(&c, BeliefRef::new(&x[6], &x[7], k.m).unwrap(), grad_term, &mut gcm).unwrap();
            g8.copy_from_slice(gcm.finish(&c).unwrap());
        }
        // Each input's error relative to its own gradient, or to 1e-3 of the largest one when
        // its own is smaller (`rel_err_floor`): the weights enter the covariance squared, so a
        // small weight makes the covariance's gradient tiny beside the others.
        let largest = numeric.iter().map(|n| dot(n, n).sqrt()).fold(0.0, f64::max);
        for (i, (a, n)) in g.iter().zip(&numeric).enumerate() {
            let e = rel_err_floor(a, n, 1e-3 * largest);
            prop_assert!(e < TOL, "input {i}: relative error {e:.3e}\n analytic {a:?}\n numeric  {n:?}");
        }
    }
}

#[test]
fn shapes_are_checked_not_assumed() {
    let m = 2;
    let post = Belief::<f64>::isotropic(3, m, 0.0, 1.0, 0.0).unwrap();
    let mut prior = Belief::zeros(post.shape());
    let ms = MixedShape {
        batch: 3,
        m,
        bases: 4,
    };
    let basis = vec![0.0; ms.basis_len()];
    let (weights, control, noise) = (vec![0.25; 12], vec![0.0; 12], vec![0.1; 4]);
    let mut scratch = vec![0.0; ms.scratch_len()];
    // Weights for the wrong number of bases, a short basis, short scratch, K = 0.
    assert!(
        mixed_transition_predict(
            post.view(),
            &weights[..9],
            &basis,
            4,
            &control,
            None,
            &noise,
            &mut scratch,
            prior.view_mut()
        )
        .is_err()
    );
    assert!(
        mixed_transition_predict(
            post.view(),
            &weights,
            &basis[1..],
            4,
            &control,
            None,
            &noise,
            &mut scratch,
            prior.view_mut()
        )
        .is_err()
    );
    assert!(
        mixed_transition_predict(
            post.view(),
            &weights,
            &basis,
            4,
            &control,
            None,
            &noise,
            &mut scratch[1..],
            prior.view_mut()
        )
        .is_err()
    );
    assert!(
        mixed_transition_predict(
            post.view(),
            &weights,
            &basis,
            0,
            &control,
            None,
            &noise,
            &mut scratch,
            prior.view_mut()
        )
        .is_err()
    );
    mixed_transition_predict(
        post.view(),
        &weights,
        &basis,
        4,
        &control,
        None,
        &noise,
        &mut scratch,
        prior.view_mut(),
    )
    .unwrap();
    // A zero basis keeps only the noise.
    assert!(
        prior
            .cov()
            .chunks(3 * m)
            .all(|r| r[..2 * m] == [0.1; 4] && r[2 * m..] == [0.0; 2])
    );
}
