//! The operations the model's filter ops and the streaming filter are built from: the window's
//! task term, the fast predict that takes it, the slow predict with the
//! upper coupling and without the action covariance, and the batch-1 row kernels.
//!
//! Each forward against a dense f64 reference (`M Σ Mᵀ` in `faer`, its three block diagonals
//! kept), each row kernel against its batched twin, and each backward against central finite
//! differences (norm-wise relative error below 1e-6). Inputs come from structured strategies
//! (`common`), so failures shrink and are persisted; `PROPTEST_CASES` raises the case count.

use crate::common::{
    beliefs, config, dense_fact, dense_mean, dot, finite_diff, flags, matrix, max_rel_diff,
    rel_err, values, variances,
};
use mts3_belief::*;
use proptest::prelude::*;

const H: f64 = 1e-6;
const TOL: f64 = 1e-6;

fn latent() -> impl Strategy<Value = usize> {
    prop::sample::select(vec![1usize, 2, 3, 5, 17])
}

/// Inputs of a fast predict with a task term.
#[derive(Debug, Clone)]
struct FastCase {
    batch: usize,
    m: usize,
    post: (Vec<f64>, Vec<f64>),
    task: (Vec<f64>, Vec<f64>),
    control: Vec<f64>,
    noise: Vec<f64>,
    a: Vec<f64>,
    c: Vec<f64>,
}

fn fast_case(max_m: usize) -> impl Strategy<Value = FastCase> {
    (
        1usize..4,
        latent().prop_filter("small", move |m| *m <= max_m),
    )
        .prop_flat_map(|(batch, m)| {
            (
                beliefs(batch, m),
                beliefs(batch, m),
                values(batch * 2 * m, 1.0),
                variances(2 * m, 0.01, 1.0),
                matrix(m),
                matrix(m),
            )
                .prop_map(move |(post, task, control, noise, a, c)| FastCase {
                    batch,
                    m,
                    post,
                    task,
                    control,
                    noise,
                    a,
                    c,
                })
        })
}

/// Inputs of a slow predict with an upper level.
#[derive(Debug, Clone)]
struct SlowCase {
    batch: usize,
    m: usize,
    post: (Vec<f64>, Vec<f64>),
    action: (Vec<f64>, Vec<f64>),
    upper: (Vec<f64>, Vec<f64>),
    noise: Vec<f64>,
    x: Vec<f64>,
    y: Vec<f64>,
    c: Vec<f64>,
    action_covariance: bool,
    coupled: bool,
}

fn slow_case(max_m: usize) -> impl Strategy<Value = SlowCase> {
    (
        1usize..4,
        latent().prop_filter("small", move |m| *m <= max_m),
    )
        .prop_flat_map(|(batch, m)| {
            (
                (beliefs(batch, m), beliefs(batch, m)),
                (
                    values(batch * 2 * m, 1.5),
                    variances(batch * 2 * m, 0.05, 2.0),
                ),
                variances(2 * m, 0.01, 1.0),
                (matrix(m), matrix(m), matrix(m)),
                (any::<bool>(), any::<bool>()),
            )
                .prop_map(
                    move |(
                        (post, upper),
                        action,
                        noise,
                        (x, y, c),
                        (action_covariance, coupled),
                    )| {
                        SlowCase {
                            batch,
                            m,
                            post,
                            action,
                            upper,
                            noise,
                            x,
                            y,
                            c,
                            action_covariance,
                            coupled,
                        }
                    },
                )
        })
}

/// Dense reference of the fast predict with a task term.
fn dense_fast(k: &FastCase) -> (Vec<f64>, Vec<f64>) {
    let (n2, m) = (2 * k.m, k.m);
    let (mut mean, mut cov) = (Vec::new(), Vec::new());
    for b in 0..k.batch {
        let am = dense_mean(&k.a, &k.post.0, m, b);
        let cm = dense_mean(&k.c, &k.task.0, m, b);
        mean.extend((0..n2).map(|i| am[i] + cm[i] + k.control[b * n2 + i]));
        let ac = dense_fact(&k.a, &k.post.1, m, b);
        let cc = dense_fact(&k.c, &k.task.1, m, b);
        cov.extend((0..3 * m).map(|i| ac[i] + cc[i] + if i < n2 { k.noise[i] } else { 0.0 }));
    }
    (mean, cov)
}

/// Dense reference of the slow predict.
fn dense_slow(k: &SlowCase) -> (Vec<f64>, Vec<f64>) {
    let (n2, m) = (2 * k.m, k.m);
    let (mut mean, mut cov) = (Vec::new(), Vec::new());
    for b in 0..k.batch {
        let xm = dense_mean(&k.x, &k.post.0, m, b);
        let ym = dense_mean(&k.y, &k.action.0, m, b);
        let cm = dense_mean(&k.c, &k.upper.0, m, b);
        let up = if k.coupled { 1.0 } else { 0.0 };
        mean.extend((0..n2).map(|i| xm[i] + ym[i] + up * cm[i]));
        let xc = dense_fact(&k.x, &k.post.1, m, b);
        // The action's covariance is diagonal: σs = 0.
        let mut act = vec![0.0; 3 * m];
        act[..n2].copy_from_slice(&k.action.1[b * n2..(b + 1) * n2]);
        let yc = dense_fact(&k.y, &act, m, 0);
        let cc = dense_fact(&k.c, &k.upper.1, m, b);
        let with_y = if k.action_covariance { 1.0 } else { 0.0 };
        cov.extend(
            (0..3 * m).map(|i| {
                xc[i] + with_y * yc[i] + up * cc[i] + if i < n2 { k.noise[i] } else { 0.0 }
            }),
        );
    }
    (mean, cov)
}

fn assert_grads(
    name: &str,
    analytic: &[Vec<f64>],
    numeric: &[Vec<f64>],
) -> Result<(), TestCaseError> {
    for (k, (a, n)) in analytic.iter().zip(numeric).enumerate() {
        let e = rel_err(a, n);
        prop_assert!(
            e < TOL,
            "{name}: input {k}: relative error {e:.3e}\n analytic {a:?}\n numeric  {n:?}"
        );
    }
    Ok(())
}

fn shape(batch: usize, m: usize) -> BeliefShape {
    BeliefShape { batch, m }
}

/// Runs `fast_predict` with the task term of `k` (f64).
fn run_fast(
    k: &FastCase,
    post: (&[f64], &[f64]),
    control: &[f64],
    noise: &[f64],
    a: &[f64],
    task: (&[f64], &[f64]),
    c: &[f64],
) -> Belief<f64> {
    let s = shape(k.batch, k.m);
    let a = FactorizedTransition::new(a, k.m).unwrap();
    let c = FactorizedTransition::new(c, k.m).unwrap();
    let mut term = TaskTerm::zeros(s);
    term.compute(&c, BeliefRef::new(task.0, task.1, k.m).unwrap())
        .unwrap();
    let mut prior = Belief::zeros(s);
    fast_predict(
        BeliefRef::new(post.0, post.1, k.m).unwrap(),
        control,
        Some(&term),
        noise,
        &a,
        prior.view_mut(),
    )
    .unwrap();
    prior
}

fn run_slow(
    k: &SlowCase,
    post: (&[f64], &[f64]),
    action: (&[f64], &[f64]),
    upper: (&[f64], &[f64]),
    noise: &[f64],
    (x, y, c): (&[f64], &[f64], &[f64]),
) -> Belief<f64> {
    let m = k.m;
    let (x, y, c) = (
        FactorizedTransition::new(x, m).unwrap(),
        FactorizedTransition::new(y, m).unwrap(),
        FactorizedTransition::new(c, m).unwrap(),
    );
    let mut prior = Belief::zeros(shape(k.batch, m));
    let up = k.coupled.then(|| UpperTask {
        c: &c,
        task: BeliefRef::new(upper.0, upper.1, m).unwrap(),
    });
    task_predict_coupled(
        BeliefRef::new(post.0, post.1, m).unwrap(),
        DiagRef::new(action.0, action.1).unwrap(),
        k.action_covariance,
        up,
        noise,
        &x,
        &y,
        prior.view_mut(),
    )
    .unwrap();
    prior
}

proptest! {
    #![proptest_config(config(48))]

    #[test]
    fn fast_predict_with_task_term_equals_dense(k in fast_case(17)) {
        let prior = run_fast(&k, (&k.post.0, &k.post.1), &k.control, &k.noise, &k.a, (&k.task.0, &k.task.1), &k.c);
        let (mean, cov) = dense_fast(&k);
        prop_assert!(max_rel_diff(prior.mean(), &mean) < 1e-12);
        prop_assert!(max_rel_diff(prior.cov(), &cov) < 1e-12);
        // The per-step form with the full task belief gives the same prior.
        let (a, c) = (FactorizedTransition::new(&k.a, k.m).unwrap(), FactorizedTransition::new(&k.c, k.m).unwrap());
        let mut other = Belief::zeros(shape(k.batch, k.m));
        task_conditional_predict(
            BeliefRef::new(&k.post.0, &k.post.1, k.m).unwrap(), &k.control,
            BeliefRef::new(&k.task.0, &k.task.1, k.m).unwrap(), &k.noise, &a, &c, other.view_mut(),
        ).unwrap();
        prop_assert!(max_rel_diff(other.mean(), prior.mean()) < 1e-12);
        prop_assert!(max_rel_diff(other.cov(), prior.cov()) < 1e-12);
    }

    #[test]
    fn fast_predict_row_equals_dense(k in fast_case(17)) {
        let (fa, fc) = (FactorizedTransition::new(&k.a, k.m).unwrap(), FactorizedTransition::new(&k.c, k.m).unwrap());
        let (a, c) = (RowTransition::new(&fa), RowTransition::new(&fc));
        let (n2, n3) = (2 * k.m, 3 * k.m);
        let (mean, cov) = dense_fast(&k);
        let mut term = FastPredictTerm::without_task(&k.noise);
        let (mut pm, mut pc) = (vec![0.0; n2], vec![0.0; n3]);
        for b in 0..k.batch {
            term.set(&c, &k.task.0[b * n2..(b + 1) * n2], &k.task.1[b * n3..(b + 1) * n3], &k.noise);
            fast_predict_row(&a, &k.post.0[b * n2..(b + 1) * n2], &k.post.1[b * n3..(b + 1) * n3],
                &k.control[b * n2..(b + 1) * n2], &term, &mut pm, &mut pc);
            prop_assert!(max_rel_diff(&pm, &mean[b * n2..(b + 1) * n2]) < 1e-12);
            prop_assert!(max_rel_diff(&pc, &cov[b * n3..(b + 1) * n3]) < 1e-12);
        }
        // Without a task the term is the noise alone.
        term.set_without_task(&k.noise);
        fast_predict_row(&a, &k.post.0[..n2], &k.post.1[..n3], &k.control[..n2], &term, &mut pm, &mut pc);
        let mut want = Belief::zeros(shape(1, k.m));
        fast_predict(BeliefRef::new(&k.post.0[..n2], &k.post.1[..n3], k.m).unwrap(), &k.control[..n2],
            None, &k.noise, &fa, want.view_mut()).unwrap();
        prop_assert!(max_rel_diff(&pm, want.mean()) < 1e-12);
        prop_assert!(max_rel_diff(&pc, want.cov()) < 1e-12);
    }

    #[test]
    fn task_predict_coupled_equals_dense(k in slow_case(17)) {
        let prior = run_slow(&k, (&k.post.0, &k.post.1), (&k.action.0, &k.action.1), (&k.upper.0, &k.upper.1), &k.noise, (&k.x, &k.y, &k.c));
        let (mean, cov) = dense_slow(&k);
        prop_assert!(max_rel_diff(prior.mean(), &mean) < 1e-12);
        prop_assert!(max_rel_diff(prior.cov(), &cov) < 1e-12);
        let m = k.m;
        let (x, y, c) = (FactorizedTransition::new(&k.x, m).unwrap(), FactorizedTransition::new(&k.y, m).unwrap(), FactorizedTransition::new(&k.c, m).unwrap());
        let (x, y, c) = (RowTransition::new(&x), RowTransition::new(&y), RowTransition::new(&c));
        let (n2, n3) = (2 * m, 3 * m);
        let (mut pm, mut pc) = (vec![0.0; n2], vec![0.0; n3]);
        for b in 0..k.batch {
            let var = &k.action.1[b * n2..(b + 1) * n2];
            let up = k.coupled.then_some((&c, &k.upper.0[b * n2..(b + 1) * n2], &k.upper.1[b * n3..(b + 1) * n3]));
            task_predict_row(&x, &y, &k.post.0[b * n2..(b + 1) * n2], &k.post.1[b * n3..(b + 1) * n3],
                &k.action.0[b * n2..(b + 1) * n2], k.action_covariance.then_some(var), up, &k.noise, &mut pm, &mut pc);
            prop_assert!(max_rel_diff(&pm, &mean[b * n2..(b + 1) * n2]) < 1e-12);
            prop_assert!(max_rel_diff(&pc, &cov[b * n3..(b + 1) * n3]) < 1e-12);
        }
    }

    /// The streaming filter's running sums give the batched set update and aggregation bit for
    /// bit: the same additions in the same order, then the same per-element formula.
    #[test]
    fn running_sums_equal_batched_updates(
        (m, prior, obs, var, mask, agg_prior, agg_var) in (latent(), 1usize..30).prop_flat_map(|(m, n)| (
            Just(m), beliefs(1, m), values(n * m, 2.0), variances(n * m, 0.01, 10.0), flags(n, 0.7),
            values(2 * m, 1.0), variances(2 * m, 0.1, 3.0),
        ))
    ) {
        let n = mask.len();
        let p = BeliefRef::new(&prior.0, &prior.1, m).unwrap();
        let mut want = Belief::zeros(p.shape());
        set_update(p, &obs, &var, Some(&mask), want.view_mut()).unwrap();
        let mut sums = SetSums::new(m);
        for j in (0..n).filter(|&j| mask[j]) {
            sums.add(&obs[j * m..(j + 1) * m], &var[j * m..(j + 1) * m]);
        }
        let (mut qm, mut qc) = (vec![0.0; 2 * m], vec![0.0; 3 * m]);
        sums.update(&prior.0, &prior.1, &mut qm, &mut qc);
        prop_assert_eq!(&qm[..], want.mean());
        prop_assert_eq!(&qc[..], want.cov());
        // Aggregation of the same values read as 2m-wide elements (pairs of observations).
        let pairs = n / 2;
        let w = 2 * m;
        let (elems, evar) = (&obs[..pairs * w], &var[..pairs * w]);
        let mut out = DiagGaussian::zeros(w);
        bayesian_aggregation(DiagRef::new(&agg_prior, &agg_var).unwrap(), elems, evar, None, 1, out.view_mut()).unwrap();
        let mut agg = AggregationSums::new(&agg_prior, &agg_var).unwrap();
        for j in 0..pairs {
            agg.add(&elems[j * w..(j + 1) * w], &evar[j * w..(j + 1) * w]);
        }
        let (mut am, mut av) = (vec![0.0; w], vec![0.0; w]);
        agg.finish(&mut am, &mut av);
        prop_assert_eq!(&am[..], out.mean());
        prop_assert_eq!(&av[..], out.var());
        // finish() cleared the sums: a second finish returns the prior.
        agg.finish(&mut am, &mut av);
        prop_assert_eq!(&am[..], &agg_prior[..]);
    }

    /// The row observation update is the batched one's per-row code.
    #[test]
    fn observation_update_row_equals_batched(
        (m, prior, w, r) in latent().prop_flat_map(|m| (Just(m), beliefs(1, m), values(m, 2.0), variances(m, 0.01, 10.0)))
    ) {
        let mut want = Belief::zeros(BeliefShape { batch: 1, m });
        observation_update(BeliefRef::new(&prior.0, &prior.1, m).unwrap(), &w, &r, None, want.view_mut()).unwrap();
        let (mut qm, mut qc) = (vec![0.0; 2 * m], vec![0.0; 3 * m]);
        observation_update_row(&prior.0, &prior.1, &w, &r, &mut qm, &mut qc);
        prop_assert_eq!(&qm[..], want.mean());
        prop_assert_eq!(&qc[..], want.cov());
    }

    #[test]
    fn task_term_gradient(k in fast_case(3), seed in (values(1, 1.0))) {
        let (s, m) = (shape(k.batch, k.m), k.m);
        let wm: Vec<f64> = k.control.iter().map(|v| v + seed[0]).collect();
        let wc: Vec<f64> = k.post.1.clone();
        let mut f = |x: &[Vec<f64>]| {
            let c = FactorizedTransition::new(&x[2], m).unwrap();
            let mut term = TaskTerm::zeros(s);
            term.compute(&c, BeliefRef::new(&x[0], &x[1], m).unwrap()).unwrap();
            dot(&wm, term.mean()) + dot(&wc, term.cov())
        };
        let inputs = vec![k.task.0.clone(), k.task.1.clone(), k.c.clone()];
        let numeric = finite_diff(&inputs, &mut f, H);
        let c = FactorizedTransition::new(&k.c, m).unwrap();
        let mut g_task = Belief::zeros(s);
        let g = BeliefRef::new(&wm, &wc, m).unwrap();
        task_term_backward_input(&c, g, g_task.view_mut()).unwrap();
        let mut gc = TransitionGrad::zeros(m);
        task_term_backward_params(&c, BeliefRef::new(&k.task.0, &k.task.1, m).unwrap(), g, &mut gc).unwrap();
        let gc = gc.finish(&c).unwrap().to_vec();
        let (gm, gv) = g_task.into_parts();
        assert_grads("task term", &[gm, gv, gc], &numeric)?;
    }

    #[test]
    fn fast_predict_gradient(k in fast_case(3), weights in (values(3 * 3 * 3, 1.0))) {
        let (s, m) = (shape(k.batch, k.m), k.m);
        let wm: Vec<f64> = (0..s.mean_len()).map(|i| weights[i % weights.len()] + 0.3).collect();
        let wc: Vec<f64> = (0..s.cov_len()).map(|i| weights[(i * 7) % weights.len()] - 0.2).collect();
        let mut f = |x: &[Vec<f64>]| {
            let p = run_fast(&k, (&x[0], &x[1]), &x[2], &x[3], &x[4], (&k.task.0, &k.task.1), &k.c);
            dot(&wm, p.mean()) + dot(&wc, p.cov())
        };
        let inputs = vec![k.post.0.clone(), k.post.1.clone(), k.control.clone(), k.noise.clone(), k.a.clone()];
        let numeric = finite_diff(&inputs, &mut f, H);
        let a = FactorizedTransition::new(&k.a, m).unwrap();
        let g = BeliefRef::new(&wm, &wc, m).unwrap();
        let mut g_post = Belief::zeros(s);
        let (mut g_ctl, mut g_q) = (vec![0.0; s.mean_len()], vec![0.0; 2 * m]);
        fast_predict_backward_input(&a, g, g_post.view_mut(), &mut g_ctl, &mut g_q).unwrap();
        let mut ga = TransitionGrad::zeros(m);
        fast_predict_backward_params(&a, BeliefRef::new(&k.post.0, &k.post.1, m).unwrap(), g, &mut ga).unwrap();
        let ga = ga.finish(&a).unwrap().to_vec();
        let (gm, gv) = g_post.into_parts();
        assert_grads("fast predict", &[gm, gv, g_ctl, g_q, ga], &numeric)?;
    }

    #[test]
    fn task_predict_coupled_gradient(k in slow_case(3), weights in (values(27, 1.0))) {
        let (s, m) = (shape(k.batch, k.m), k.m);
        let wm: Vec<f64> = (0..s.mean_len()).map(|i| weights[i % weights.len()] + 0.3).collect();
        let wc: Vec<f64> = (0..s.cov_len()).map(|i| weights[(i * 7) % weights.len()] - 0.2).collect();
        let mut f = |x: &[Vec<f64>]| {
            let p = run_slow(&k, (&x[0], &x[1]), (&x[2], &x[3]), (&x[4], &x[5]), &x[6], (&x[7], &x[8], &x[9]));
            dot(&wm, p.mean()) + dot(&wc, p.cov())
        };
        let inputs = vec![
            k.post.0.clone(), k.post.1.clone(), k.action.0.clone(), k.action.1.clone(),
            k.upper.0.clone(), k.upper.1.clone(), k.noise.clone(), k.x.clone(), k.y.clone(), k.c.clone(),
        ];
        let numeric = finite_diff(&inputs, &mut f, H);
        let (x, y, c) = (FactorizedTransition::new(&k.x, m).unwrap(), FactorizedTransition::new(&k.y, m).unwrap(), FactorizedTransition::new(&k.c, m).unwrap());
        let g = BeliefRef::new(&wm, &wc, m).unwrap();
        let mut g_post = Belief::zeros(s);
        let (mut g_am, mut g_av) = (vec![0.0; s.mean_len()], vec![0.0; s.mean_len()]);
        let mut g_up = Belief::zeros(s);
        let mut g_s = vec![0.0; 2 * m];
        let (mut gx, mut gy, mut gc) = (TransitionGrad::zeros(m), TransitionGrad::zeros(m), TransitionGrad::zeros(m));
        let up = k.coupled.then(|| UpperTask { c: &c, task: BeliefRef::new(&k.upper.0, &k.upper.1, m).unwrap() });
        let g_upper = k.coupled.then(|| UpperTaskGrad { c: &mut gc, task: g_up.view_mut() });
        task_predict_coupled_backward(
            BeliefRef::new(&k.post.0, &k.post.1, m).unwrap(),
            DiagRef::new(&k.action.0, &k.action.1).unwrap(),
            k.action_covariance, up, &x, &y, g, g_post.view_mut(), &mut g_am, &mut g_av, g_upper,
            &mut g_s, &mut gx, &mut gy,
        ).unwrap();
        let gx = gx.finish(&x).unwrap().to_vec();
        let gy = gy.finish(&y).unwrap().to_vec();
        let gc = gc.finish(&c).unwrap().to_vec();
        let (gpm, gpc) = g_post.into_parts();
        let (gum, guc) = g_up.into_parts();
        assert_grads("slow predict", &[gpm, gpc, g_am, g_av, gum, guc, g_s, gx, gy, gc], &numeric)?;
    }
}

proptest! {
    #![proptest_config(config(48))]

    /// The slow predict without an abstract action (the ablation of the paper's §6.3) is the
    /// coupled predict with a zero action of zero variance (`Y μα = 0`, `fact(Y, 0) = 0`),
    /// forward and backward: the coupled op is proven against the dense reference and finite
    /// differences above, so this proves the action-free form.
    #[test]
    fn task_predict_without_action_is_a_zero_action(k in slow_case(5), weights in (values(27, 1.0))) {
        let (s, m) = (shape(k.batch, k.m), k.m);
        let zeros = vec![0.0; s.mean_len()];
        let want = run_slow(&k, (&k.post.0, &k.post.1), (&zeros, &zeros), (&k.upper.0, &k.upper.1), &k.noise, (&k.x, &k.y, &k.c));
        let (x, y, c) = (FactorizedTransition::new(&k.x, m).unwrap(), FactorizedTransition::new(&k.y, m).unwrap(), FactorizedTransition::new(&k.c, m).unwrap());
        let post = BeliefRef::new(&k.post.0, &k.post.1, m).unwrap();
        let up = || k.coupled.then(|| UpperTask { c: &c, task: BeliefRef::new(&k.upper.0, &k.upper.1, m).unwrap() });
        let mut got = Belief::zeros(s);
        task_predict_general(post, None, up(), &k.noise, &x, got.view_mut()).unwrap();
        prop_assert!(max_rel_diff(got.mean(), want.mean()) < 1e-12);
        prop_assert!(max_rel_diff(got.cov(), want.cov()) < 1e-12);

        let wm: Vec<f64> = (0..s.mean_len()).map(|i| weights[i % weights.len()] + 0.3).collect();
        let wc: Vec<f64> = (0..s.cov_len()).map(|i| weights[(i * 7) % weights.len()] - 0.2).collect();
        let g = BeliefRef::new(&wm, &wc, m).unwrap();
        let run = |with_action: bool| {
            let mut g_post = Belief::zeros(s);
            let mut g_up = Belief::zeros(s);
            let mut g_s = vec![0.0; 2 * m];
            let (mut gx, mut gy, mut gc) = (TransitionGrad::zeros(m), TransitionGrad::zeros(m), TransitionGrad::zeros(m));
            let (mut g_am, mut g_av) = (vec![0.0; s.mean_len()], vec![0.0; s.mean_len()]);
            let g_upper = k.coupled.then(|| UpperTaskGrad { c: &mut gc, task: g_up.view_mut() });
            let action = with_action.then(|| (
                ActionTerm { y: &y, action: DiagRef::new(&zeros, &zeros).unwrap(), covariance: k.action_covariance },
                ActionTermGrad { y: &mut gy, mean: &mut g_am, var: &mut g_av },
            ));
            task_predict_general_backward(post, action, up(), &x, g, g_post.view_mut(), g_upper, &mut g_s, &mut gx).unwrap();
            let gx = gx.finish(&x).unwrap().to_vec();
            let gc = gc.finish(&c).unwrap().to_vec();
            let (gpm, gpc) = g_post.into_parts();
            let (gum, guc) = g_up.into_parts();
            [gpm, gpc, gum, guc, g_s, gx, gc]
        };
        for (a, b) in run(false).iter().zip(&run(true)) {
            prop_assert!(max_rel_diff(a, b) < 1e-12);
        }
    }
}

/// An upper task without its gradient buffers (or the reverse) is a typed error, not a panic.
#[test]
fn coupled_backward_refuses_a_missing_upper_gradient() {
    let m = 1;
    let t = FactorizedTransition::<f64>::identity(m).unwrap();
    let b = Belief::<f64>::isotropic(1, m, 0.0, 1.0, 0.0).unwrap();
    let act = DiagGaussian::<f64>::constant(2, 0.0, 1.0).unwrap();
    let mut g_post = Belief::zeros(b.shape());
    let (mut gam, mut gav, mut gs) = (vec![0.0; 2], vec![0.0; 2], vec![0.0; 2]);
    let (mut gx, mut gy) = (TransitionGrad::zeros(m), TransitionGrad::zeros(m));
    let e = task_predict_coupled_backward(
        b.view(),
        act.view(),
        true,
        Some(UpperTask {
            c: &t,
            task: b.view(),
        }),
        &t,
        &t,
        b.view(),
        g_post.view_mut(),
        &mut gam,
        &mut gav,
        None,
        &mut gs,
        &mut gx,
        &mut gy,
    );
    assert!(matches!(e, Err(BeliefError::Shape { .. })));
}
