//! (i) Every backward pass against central finite differences in f64 (norm-wise relative error
//! below 1e-6), on random valid inputs, with random masks and random output weights, read from a
//! tape of uniforms that proptest draws and shrinks (`common::tape`).
//!
//! The loss is `L = ⟨c, outputs⟩` for random `c`; its gradient from a backward pass seeded with
//! `c` must match the finite differences of `L` with respect to every input.

use crate::common::{self, Rng, dot, finite_diff, random_belief, rel_err_floor};
use faer::Accum;
use mts3_belief::*;
use proptest::prelude::*;

const H: f64 = 1e-6;
const TOL: f64 = 1e-6;

fn config() -> ProptestConfig {
    common::config(24)
}

fn assert_grads(
    name: &str,
    analytic: &[Vec<f64>],
    numeric: &[Vec<f64>],
) -> Result<(), TestCaseError> {
    // Each input's error relative to its own gradient, or to 1e-3 of the largest gradient of
    // the same function where its own is smaller: a central difference's error is absolute
    // (the rounding of the function's value over the step), the same for every input, so a
    // gradient far below the others cannot be checked to the same relative precision. (A
    // case with batch 1, m 1 drew ∂r 1.7e-6 off relative to its own small norm.)
    let largest = numeric.iter().map(|n| dot(n, n).sqrt()).fold(0.0, f64::max);
    for (k, (a, n)) in analytic.iter().zip(numeric).enumerate() {
        let e = rel_err_floor(a, n, 1e-3 * largest);
        prop_assert!(
            e < TOL,
            "{name}: input {k}: relative error {e:.3e}\n analytic {a:?}\n numeric  {n:?}"
        );
    }
    Ok(())
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn block_inverse_gradient(tape in common::tape(), batch in 1usize..3, m in 1usize..4) {
        let mut rng = Rng::from_tape(tape);
        let (_, a) = random_belief(&mut rng, batch, m);
        let c = rng.normals(a.len(), 1.0);
        let mut f = |x: &[Vec<f64>]| {
            let mut b = vec![0.0; x[0].len()];
            block_inverse(&x[0], m, &mut b).unwrap();
            dot(&c, &b)
        };
        let numeric = finite_diff(std::slice::from_ref(&a), &mut f, H);
        let mut g = vec![0.0; a.len()];
        block_inverse_backward(&a, m, &c, &mut g).unwrap();
        assert_grads("block inverse", &[g], &numeric)?;
    }

    #[test]
    fn observation_update_gradient(tape in common::tape(), batch in 1usize..4, m in 1usize..4) {
        let mut rng = Rng::from_tape(tape);
        let (mean, cov) = random_belief(&mut rng, batch, m);
        let w = rng.normals(batch * m, 1.5);
        let r = rng.variances(batch * m, 0.01, 10.0);
        let mask = rng.bools(batch, 0.7);
        let (cm, cc) = (rng.normals(mean.len(), 1.0), rng.normals(cov.len(), 1.0));
        let mut f = |x: &[Vec<f64>]| {
            let prior = BeliefRef::new(&x[0], &x[1], m).unwrap();
            let mut post = Belief::zeros(prior.shape());
            observation_update(prior, &x[2], &x[3], Some(&mask), post.view_mut()).unwrap();
            dot(&cm, post.mean()) + dot(&cc, post.cov())
        };
        let inputs = [mean.clone(), cov.clone(), w.clone(), r.clone()];
        let numeric = finite_diff(&inputs, &mut f, H);
        let mut gp = Belief::zeros(BeliefRef::new(&mean, &cov, m).unwrap().shape());
        let (mut gw, mut gr) = (vec![0.0; w.len()], vec![0.0; r.len()]);
        observation_update_backward(
            BeliefRef::new(&mean, &cov, m).unwrap(), &w, &r, Some(&mask),
            BeliefRef::new(&cm, &cc, m).unwrap(), gp.view_mut(), &mut gw, &mut gr,
        ).unwrap();
        let (gm, gc) = gp.into_parts();
        assert_grads("observation update", &[gm, gc, gw, gr], &numeric)?;
    }

    #[test]
    fn set_update_gradient(tape in common::tape(), batch in 1usize..3, m in prop::sample::select(vec![1usize, 2, 3, 17]), n in 1usize..12) {
        let mut rng = Rng::from_tape(tape);
        let (mean, cov) = random_belief(&mut rng, batch, m);
        let obs = rng.normals(batch * n * m, 1.5);
        let var = rng.variances(batch * n * m, 0.05, 10.0);
        let mask = rng.bools(batch * n, 0.7);
        let (cm, cc) = (rng.normals(mean.len(), 1.0), rng.normals(cov.len(), 1.0));
        let mut f = |x: &[Vec<f64>]| {
            let prior = BeliefRef::new(&x[0], &x[1], m).unwrap();
            let mut post = Belief::zeros(prior.shape());
            set_update(prior, &x[2], &x[3], Some(&mask), post.view_mut()).unwrap();
            dot(&cm, post.mean()) + dot(&cc, post.cov())
        };
        let inputs = [mean.clone(), cov.clone(), obs.clone(), var.clone()];
        let numeric = finite_diff(&inputs, &mut f, H);
        let mut gp = Belief::zeros(BeliefRef::new(&mean, &cov, m).unwrap().shape());
        let (mut go, mut gv) = (vec![0.0; obs.len()], vec![0.0; var.len()]);
        set_update_backward(
            BeliefRef::new(&mean, &cov, m).unwrap(), &obs, &var, Some(&mask),
            BeliefRef::new(&cm, &cc, m).unwrap(), gp.view_mut(), &mut go, &mut gv,
        ).unwrap();
        let (gm, gc) = gp.into_parts();
        assert_grads("set update", &[gm, gc, go, gv], &numeric)?;
    }

    #[test]
    fn aggregation_gradient(tape in common::tape(), batch in 1usize..3, width in prop::sample::select(vec![1usize, 2, 4, 17]), n in 1usize..12) {
        let mut rng = Rng::from_tape(tape);
        let mu0 = rng.normals(batch * width, 1.0);
        let s0 = rng.variances(batch * width, 0.1, 5.0);
        let elems = rng.normals(batch * n * width, 1.5);
        let vars = rng.variances(batch * n * width, 0.05, 10.0);
        let mask = rng.bools(batch * n, 0.7);
        let (cm, cv) = (rng.normals(batch * width, 1.0), rng.normals(batch * width, 1.0));
        let mut f = |x: &[Vec<f64>]| {
            let mut out = DiagGaussian::zeros(batch * width);
            bayesian_aggregation(DiagRef::new(&x[0], &x[1]).unwrap(), &x[2], &x[3], Some(&mask), batch, out.view_mut()).unwrap();
            dot(&cm, out.mean()) + dot(&cv, out.var())
        };
        let inputs = [mu0.clone(), s0.clone(), elems.clone(), vars.clone()];
        let numeric = finite_diff(&inputs, &mut f, H);
        let mut gprior = DiagGaussian::zeros(batch * width);
        let (mut ge, mut gv) = (vec![0.0; elems.len()], vec![0.0; vars.len()]);
        bayesian_aggregation_backward(
            DiagRef::new(&mu0, &s0).unwrap(), &elems, &vars, Some(&mask), batch,
            DiagRef::new(&cm, &cv).unwrap(), gprior.view_mut(), &mut ge, &mut gv,
        ).unwrap();
        assert_grads("aggregation", &[gprior.mean().to_vec(), gprior.var().to_vec(), ge, gv], &numeric)?;
    }

    /// `fact(M, Σ)`, `M μ` and the diagonal-input variant, including `∂L/∂M` through `W(M)`.
    #[test]
    fn transition_gradient(tape in common::tape(), batch in 1usize..4, m in 1usize..4) {
        let mut rng = Rng::from_tape(tape);
        let (mean, cov) = random_belief(&mut rng, batch, m);
        let var = rng.variances(batch * 2 * m, 0.05, 5.0);
        let mat = rng.normals(4 * m * m, 0.5);
        let (cm, cc, cd) = (rng.normals(mean.len(), 1.0), rng.normals(cov.len(), 1.0), rng.normals(cov.len(), 1.0));
        let mut f = |x: &[Vec<f64>]| {
            let t = FactorizedTransition::new(&x[0], m).unwrap();
            let (mut om, mut oc, mut od) = (vec![0.0; mean.len()], vec![0.0; cov.len()], vec![0.0; cov.len()]);
            t.forward_mean(&x[1], &mut om, Accum::Replace).unwrap();
            t.forward_cov(&x[2], &mut oc, Accum::Replace).unwrap();
            t.forward_diag_cov(&x[3], &mut od, Accum::Replace).unwrap();
            dot(&cm, &om) + dot(&cc, &oc) + dot(&cd, &od)
        };
        let inputs = [mat.clone(), mean.clone(), cov.clone(), var.clone()];
        let numeric = finite_diff(&inputs, &mut f, H);
        let t = FactorizedTransition::new(&mat, m).unwrap();
        let mut grad = TransitionGrad::zeros(m);
        let (mut gm, mut gc, mut gv) = (vec![0.0; mean.len()], vec![0.0; cov.len()], vec![0.0; var.len()]);
        t.backward_mean(&mean, &cm, &mut gm, &mut grad).unwrap();
        t.backward_cov(&cov, &cc, &mut gc, &mut grad).unwrap();
        t.backward_diag_cov(&var, &cd, &mut gv, &mut grad).unwrap();
        let gmat = grad.finish(&t).unwrap().to_vec();
        assert_grads("transition", &[gmat, gm, gc, gv], &numeric)?;
    }

    /// The split backward (input gradients per step, `∂L/∂M` once over all steps' rows, as the
    /// filters use it) gives the gradients of the per-step combined backward.
    #[test]
    fn transition_split_backward_matches_per_step(tape in common::tape(), batch in 1usize..4, m in 1usize..4, steps in 1usize..6) {
        let mut rng = Rng::from_tape(tape);
        let mat = rng.normals(4 * m * m, 0.5);
        let t = FactorizedTransition::new(&mat, m).unwrap();
        let (n2, n3) = (batch * 2 * m, batch * 3 * m);
        let means = rng.normals(steps * n2, 1.0);
        let covs = rng.variances(steps * n3, 0.05, 5.0);
        let (gms, gcs) = (rng.normals(steps * n2, 1.0), rng.normals(steps * n3, 1.0));
        let mut per_step = TransitionGrad::zeros(m);
        let (mut gm1, mut gc1) = (vec![0.0; steps * n2], vec![0.0; steps * n3]);
        for s in 0..steps {
            let (r2, r3) = (s * n2..(s + 1) * n2, s * n3..(s + 1) * n3);
            t.backward_mean(&means[r2.clone()], &gms[r2.clone()], &mut gm1[r2], &mut per_step).unwrap();
            t.backward_cov(&covs[r3.clone()], &gcs[r3.clone()], &mut gc1[r3], &mut per_step).unwrap();
        }
        let mut split = TransitionGrad::zeros(m);
        let (mut gm2, mut gc2) = (vec![0.0; steps * n2], vec![0.0; steps * n3]);
        for s in 0..steps {
            let (r2, r3) = (s * n2..(s + 1) * n2, s * n3..(s + 1) * n3);
            t.backward_mean_input(&gms[r2.clone()], &mut gm2[r2]).unwrap();
            t.backward_cov_input(&gcs[r3.clone()], &mut gc2[r3]).unwrap();
        }
        split.accumulate_mean(&t, &means, &gms).unwrap();
        split.accumulate_cov(&t, &covs, &gcs).unwrap();
        let (a, b) = (per_step.finish(&t).unwrap().to_vec(), split.finish(&t).unwrap().to_vec());
        for (what, x, y) in [("∂M", &a, &b), ("∂mean", &gm1, &gm2), ("∂cov", &gc1, &gc2)] {
            for (p, q) in x.iter().zip(y.iter()) {
                prop_assert!((p - q).abs() <= 1e-12 * (1.0 + p.abs()), "{what}: {p} vs {q}");
            }
        }
    }

    #[test]
    fn task_conditional_predict_gradient(tape in common::tape(), batch in 1usize..3, m in 1usize..4) {
        let mut rng = Rng::from_tape(tape);
        let (mean, cov) = random_belief(&mut rng, batch, m);
        let (tmean, tcov) = random_belief(&mut rng, batch, m);
        let control = rng.normals(batch * 2 * m, 1.0);
        let noise = rng.variances(2 * m, 0.01, 1.0);
        let (amat, cmat) = (rng.normals(4 * m * m, 0.5), rng.normals(4 * m * m, 0.5));
        let (wm, wc) = (rng.normals(mean.len(), 1.0), rng.normals(cov.len(), 1.0));
        let mut f = |x: &[Vec<f64>]| {
            let (a, c) = (FactorizedTransition::new(&x[0], m).unwrap(), FactorizedTransition::new(&x[1], m).unwrap());
            let post = BeliefRef::new(&x[2], &x[3], m).unwrap();
            let task = BeliefRef::new(&x[5], &x[6], m).unwrap();
            let mut prior = Belief::zeros(post.shape());
            task_conditional_predict(post, &x[4], task, &x[7], &a, &c, prior.view_mut()).unwrap();
            dot(&wm, prior.mean()) + dot(&wc, prior.cov())
        };
        let inputs = [amat.clone(), cmat.clone(), mean.clone(), cov.clone(), control.clone(), tmean.clone(), tcov.clone(), noise.clone()];
        let numeric = finite_diff(&inputs, &mut f, H);
        let (a, c) = (FactorizedTransition::new(&amat, m).unwrap(), FactorizedTransition::new(&cmat, m).unwrap());
        let shape = BeliefRef::new(&mean, &cov, m).unwrap().shape();
        let (mut gpost, mut gtask) = (Belief::zeros(shape), Belief::zeros(shape));
        let (mut gctl, mut gnoise) = (vec![0.0; control.len()], vec![0.0; noise.len()]);
        let (mut ga, mut gc) = (TransitionGrad::zeros(m), TransitionGrad::zeros(m));
        task_conditional_predict_backward(
            BeliefRef::new(&mean, &cov, m).unwrap(), BeliefRef::new(&tmean, &tcov, m).unwrap(), &a, &c,
            BeliefRef::new(&wm, &wc, m).unwrap(), gpost.view_mut(), &mut gctl, gtask.view_mut(), &mut gnoise,
            &mut ga, &mut gc,
        ).unwrap();
        let (gam, gcm) = (ga.finish(&a).unwrap().to_vec(), gc.finish(&c).unwrap().to_vec());
        let (gpm, gpc) = gpost.into_parts();
        let (gtm, gtc) = gtask.into_parts();
        assert_grads("task-conditional predict", &[gam, gcm, gpm, gpc, gctl, gtm, gtc, gnoise], &numeric)?;
    }

    #[test]
    fn task_predict_gradient(tape in common::tape(), batch in 1usize..3, m in 1usize..4) {
        let mut rng = Rng::from_tape(tape);
        let (mean, cov) = random_belief(&mut rng, batch, m);
        let amean = rng.normals(batch * 2 * m, 1.0);
        let avar = rng.variances(batch * 2 * m, 0.05, 5.0);
        let noise = rng.variances(2 * m, 0.01, 1.0);
        let (xmat, ymat) = (rng.normals(4 * m * m, 0.5), rng.normals(4 * m * m, 0.5));
        let (wm, wc) = (rng.normals(mean.len(), 1.0), rng.normals(cov.len(), 1.0));
        let mut f = |x: &[Vec<f64>]| {
            let (tx, ty) = (FactorizedTransition::new(&x[0], m).unwrap(), FactorizedTransition::new(&x[1], m).unwrap());
            let post = BeliefRef::new(&x[2], &x[3], m).unwrap();
            let mut prior = Belief::zeros(post.shape());
            task_predict(post, DiagRef::new(&x[4], &x[5]).unwrap(), &x[6], &tx, &ty, prior.view_mut()).unwrap();
            dot(&wm, prior.mean()) + dot(&wc, prior.cov())
        };
        let inputs = [xmat.clone(), ymat.clone(), mean.clone(), cov.clone(), amean.clone(), avar.clone(), noise.clone()];
        let numeric = finite_diff(&inputs, &mut f, H);
        let (tx, ty) = (FactorizedTransition::new(&xmat, m).unwrap(), FactorizedTransition::new(&ymat, m).unwrap());
        let mut gpost = Belief::zeros(BeliefRef::new(&mean, &cov, m).unwrap().shape());
        let (mut gam, mut gav, mut gn) = (vec![0.0; amean.len()], vec![0.0; avar.len()], vec![0.0; noise.len()]);
        let (mut gx, mut gy) = (TransitionGrad::zeros(m), TransitionGrad::zeros(m));
        task_predict_backward(
            BeliefRef::new(&mean, &cov, m).unwrap(), DiagRef::new(&amean, &avar).unwrap(), &tx, &ty,
            BeliefRef::new(&wm, &wc, m).unwrap(), gpost.view_mut(), &mut gam, &mut gav, &mut gn, &mut gx, &mut gy,
        ).unwrap();
        let (gxm, gym) = (gx.finish(&tx).unwrap().to_vec(), gy.finish(&ty).unwrap().to_vec());
        let (gpm, gpc) = gpost.into_parts();
        assert_grads("task predict", &[gxm, gym, gpm, gpc, gam, gav, gn], &numeric)?;
    }
}

/// Backward passes add into their gradient buffers (so that a belief used twice gets both
/// contributions), rather than overwrite them.
#[test]
fn backward_accumulates() {
    let mut rng = Rng::new(7);
    let m = 3;
    let (mean, cov) = random_belief(&mut rng, 2, m);
    let w = rng.normals(2 * m, 1.0);
    let r = rng.variances(2 * m, 0.1, 1.0);
    let (cm, cc) = (rng.normals(mean.len(), 1.0), rng.normals(cov.len(), 1.0));
    let prior = BeliefRef::new(&mean, &cov, m).unwrap();
    let seed = BeliefRef::new(&cm, &cc, m).unwrap();
    let mut once = Belief::zeros(prior.shape());
    let mut twice = Belief::zeros(prior.shape());
    let (mut gw, mut gr) = (vec![0.0; w.len()], vec![0.0; r.len()]);
    observation_update_backward(prior, &w, &r, None, seed, once.view_mut(), &mut gw, &mut gr)
        .unwrap();
    for _ in 0..2 {
        observation_update_backward(
            prior,
            &w,
            &r,
            None,
            seed,
            twice.view_mut(),
            &mut gw,
            &mut gr,
        )
        .unwrap();
    }
    for (a, b) in once.mean().iter().zip(twice.mean()) {
        assert!((2.0 * a - b).abs() < 1e-12);
    }
}
