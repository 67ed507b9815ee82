//! The memoryless ablation's operations (`H = I`, diagonal covariance; `diagonal.rs`, paper
//! §6.3): each forward against a dense f64 Kalman reference in `faer` (the style of
//! `properties.rs`), and each backward against central finite differences (the style of
//! `gradients.rs`, norm-wise relative error below 1e-6).

use crate::common::{
    self, Rng, dense_inverse, dot, finite_diff, max_rel_diff, random_belief, rel_err,
};
use faer::Mat;
use mts3_belief::*;
use proptest::prelude::*;

const H: f64 = 1e-6;
const TOL: f64 = 1e-6;

fn latent() -> impl Strategy<Value = usize> {
    prop::sample::select(vec![1usize, 2, 3, 5, 17])
}

/// A random diagonal belief (`σs = 0`).
fn diagonal_belief(rng: &mut Rng, batch: usize, m: usize) -> (Vec<f64>, Vec<f64>) {
    let (mean, mut cov) = random_belief(rng, batch, m);
    diagonal_projection(&mut cov, m).unwrap();
    (mean, cov)
}

/// Dense `2m × 2m` diagonal covariance of row `b` (its `σs` must be zero).
fn dense_diag(cov: &[f64], m: usize, b: usize) -> Mat<f64> {
    let row = &cov[b * 3 * m..(b + 1) * 3 * m];
    assert!(row[2 * m..].iter().all(|&s| s == 0.0));
    Mat::from_fn(2 * m, 2 * m, |i, j| if i == j { row[i] } else { 0.0 })
}

/// `(mean 2m, covariance rows [σu | σl | σs])` of a dense Gaussian, and the largest entry off
/// its diagonal.
fn read_dense(mean: &Mat<f64>, cov: &Mat<f64>, m: usize) -> (Vec<f64>, Vec<f64>, f64) {
    let n = 2 * m;
    let mu = (0..n).map(|i| mean[(i, 0)]).collect();
    let mut c = vec![0.0; 3 * m];
    let mut off = 0.0f64;
    for i in 0..n {
        for j in 0..n {
            if i == j {
                c[i] = cov[(i, i)];
            } else {
                off = off.max(cov[(i, j)].abs());
            }
        }
    }
    for i in 0..m {
        c[2 * m + i] = cov[(i, m + i)];
    }
    (mu, c, off)
}

/// Dense information-form posterior of row `b` after the observed elements of a set of
/// observations of the whole state (`H = I`, `R_n = diag ν_n`); `N = 1` is one Kalman update.
fn dense_posterior(
    mean: &[f64],
    cov: &[f64],
    m: usize,
    b: usize,
    (obs, var, mask, n): (&[f64], &[f64], &[bool], usize),
) -> (Mat<f64>, Mat<f64>) {
    let w = 2 * m;
    let sigma = dense_diag(cov, m, b);
    let mut precision = dense_inverse(&sigma);
    let mu = Mat::from_fn(w, 1, |i, _| mean[b * w + i]);
    let mut info = &precision * &mu;
    for e in 0..n {
        if !mask[b * n + e] {
            continue;
        }
        for j in 0..w {
            let at = (b * n + e) * w + j;
            precision[(j, j)] += 1.0 / var[at];
            info[(j, 0)] += obs[at] / var[at];
        }
    }
    let post_cov = dense_inverse(&precision);
    let post_mean = &post_cov * &info;
    (post_mean, post_cov)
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

proptest! {
    #![proptest_config(common::config(48))]

    /// The diagonal observation update is the dense Kalman update with `H = I`, `R = diag r`
    /// of a diagonal prior; the posterior stays diagonal; a masked row is the prior.
    #[test]
    fn diagonal_observation_update_equals_dense_kalman(tape in common::tape(), batch in 1usize..4, m in latent()) {
        let mut rng = Rng::from_tape(tape);
        let (mean, cov) = diagonal_belief(&mut rng, batch, m);
        let w = rng.normals(batch * 2 * m, 1.5);
        let r = rng.variances(batch * 2 * m, 0.01, 10.0);
        let mask = rng.bools(batch, 0.7);
        let mut post = Belief::zeros(BeliefShape { batch, m });
        diagonal_observation_update(BeliefRef::new(&mean, &cov, m).unwrap(), &w, &r, Some(&mask), post.view_mut()).unwrap();
        for b in 0..batch {
            let (gm, gc) = (&post.mean()[b * 2 * m..(b + 1) * 2 * m], &post.cov()[b * 3 * m..(b + 1) * 3 * m]);
            if !mask[b] {
                prop_assert_eq!(gm, &mean[b * 2 * m..(b + 1) * 2 * m]);
                prop_assert_eq!(gc, &cov[b * 3 * m..(b + 1) * 3 * m]);
                continue;
            }
            let (dm, dc) = dense_posterior(&mean, &cov, m, b, (&w, &r, &vec![true; batch], 1));
            let (wm, wc, off) = read_dense(&dm, &dc, m);
            prop_assert!(off < 1e-12, "the dense posterior is diagonal: {off}");
            prop_assert!(max_rel_diff(gm, &wm) < 1e-12, "mean {gm:?} vs {wm:?}");
            prop_assert!(max_rel_diff(gc, &wc) < 1e-12, "cov {gc:?} vs {wc:?}");
        }
        post.view().validate().unwrap();
    }

    /// The diagonal set update is the dense information-form posterior of the set's observed
    /// elements (`H = I`); an empty set gives the prior.
    #[test]
    fn diagonal_set_update_equals_dense_posterior(tape in common::tape(), batch in 1usize..3, m in latent(), n in 0usize..=30) {
        let mut rng = Rng::from_tape(tape);
        let (mean, cov) = diagonal_belief(&mut rng, batch, m);
        let obs = rng.normals(batch * n * 2 * m, 1.5);
        let var = rng.variances(batch * n * 2 * m, 0.05, 10.0);
        let mask = rng.bools(batch * n, 0.7);
        let mut post = Belief::zeros(BeliefShape { batch, m });
        diagonal_set_update(BeliefRef::new(&mean, &cov, m).unwrap(), &obs, &var, Some(&mask), post.view_mut()).unwrap();
        for b in 0..batch {
            let (dm, dc) = dense_posterior(&mean, &cov, m, b, (&obs, &var, &mask, n));
            let (wm, wc, off) = read_dense(&dm, &dc, m);
            prop_assert!(off < 1e-12, "the dense posterior is diagonal: {off}");
            prop_assert!(max_rel_diff(&post.mean()[b * 2 * m..(b + 1) * 2 * m], &wm) < 1e-11);
            prop_assert!(max_rel_diff(&post.cov()[b * 3 * m..(b + 1) * 3 * m], &wc) < 1e-11);
        }
    }

    /// The predict of a diagonal belief, projected, is the diagonal of the dense
    /// `A Σ Aᵀ + diag(Q)` with its mean `A μ + b`: `σu⁻ = (A11∘A11)σu + (A12∘A12)σl + q_u`,
    /// `σl⁻ = (A21∘A21)σu + (A22∘A22)σl + q_l`, `σs⁻ = 0`.
    #[test]
    fn projected_predict_equals_dense_diagonal(tape in common::tape(), batch in 1usize..4, m in latent()) {
        let mut rng = Rng::from_tape(tape);
        let (mean, cov) = diagonal_belief(&mut rng, batch, m);
        let a = rng.normals(4 * m * m, 0.5);
        let q = rng.variances(2 * m, 0.01, 1.0);
        let ctl = rng.normals(batch * 2 * m, 1.0);
        let at = FactorizedTransition::new(&a, m).unwrap();
        let mut prior = Belief::zeros(BeliefShape { batch, m });
        fast_predict(BeliefRef::new(&mean, &cov, m).unwrap(), &ctl, None, &q, &at, prior.view_mut()).unwrap();
        let (pm, mut pc) = prior.into_parts();
        diagonal_projection(&mut pc, m).unwrap();
        let da = common::dense(&a, m);
        for b in 0..batch {
            let p = &da * dense_diag(&cov, m, b) * da.transpose();
            let want_c: Vec<f64> = (0..2 * m).map(|i| p[(i, i)] + q[i]).chain(std::iter::repeat_n(0.0, m)).collect();
            let want_m: Vec<f64> = common::dense_mean(&a, &mean, m, b).iter().zip(&ctl[b * 2 * m..]).map(|(x, c)| x + c).collect();
            prop_assert!(max_rel_diff(&pc[b * 3 * m..(b + 1) * 3 * m], &want_c) < 1e-12);
            prop_assert!(max_rel_diff(&pm[b * 2 * m..(b + 1) * 2 * m], &want_m) < 1e-12);
        }
    }
}

proptest! {
    #![proptest_config(common::config(24))]

    #[test]
    fn diagonal_observation_update_gradient(tape in common::tape(), batch in 1usize..4, m in 1usize..4) {
        let mut rng = Rng::from_tape(tape);
        let (mean, cov) = diagonal_belief(&mut rng, batch, m);
        let w = rng.normals(batch * 2 * m, 1.5);
        let r = rng.variances(batch * 2 * m, 0.01, 10.0);
        let mask = rng.bools(batch, 0.7);
        let (cm, cc) = (rng.normals(mean.len(), 1.0), rng.normals(cov.len(), 1.0));
        let mut f = |x: &[Vec<f64>]| {
            let prior = BeliefRef::new(&x[0], &x[1], m).unwrap();
            let mut post = Belief::zeros(prior.shape());
            diagonal_observation_update(prior, &x[2], &x[3], Some(&mask), post.view_mut()).unwrap();
            dot(&cm, post.mean()) + dot(&cc, post.cov())
        };
        let inputs = [mean.clone(), cov.clone(), w.clone(), r.clone()];
        let numeric = finite_diff(&inputs, &mut f, H);
        let mut gp = Belief::zeros(BeliefShape { batch, m });
        let (mut gw, mut gr) = (vec![0.0; w.len()], vec![0.0; r.len()]);
        diagonal_observation_update_backward(
            BeliefRef::new(&mean, &cov, m).unwrap(), &w, &r, Some(&mask),
            BeliefRef::new(&cm, &cc, m).unwrap(), gp.view_mut(), &mut gw, &mut gr,
        ).unwrap();
        let (gm, gc) = gp.into_parts();
        assert_grads("diagonal observation update", &[gm, gc, gw, gr], &numeric)?;
    }

    #[test]
    fn diagonal_set_update_gradient(tape in common::tape(), batch in 1usize..3, m in prop::sample::select(vec![1usize, 2, 3]), n in 1usize..8) {
        let mut rng = Rng::from_tape(tape);
        let (mean, cov) = diagonal_belief(&mut rng, batch, m);
        let obs = rng.normals(batch * n * 2 * m, 1.5);
        let var = rng.variances(batch * n * 2 * m, 0.05, 10.0);
        let mask = rng.bools(batch * n, 0.7);
        let (cm, cc) = (rng.normals(mean.len(), 1.0), rng.normals(cov.len(), 1.0));
        let mut f = |x: &[Vec<f64>]| {
            let prior = BeliefRef::new(&x[0], &x[1], m).unwrap();
            let mut post = Belief::zeros(prior.shape());
            diagonal_set_update(prior, &x[2], &x[3], Some(&mask), post.view_mut()).unwrap();
            dot(&cm, post.mean()) + dot(&cc, post.cov())
        };
        let inputs = [mean.clone(), cov.clone(), obs.clone(), var.clone()];
        let numeric = finite_diff(&inputs, &mut f, H);
        let mut gp = Belief::zeros(BeliefShape { batch, m });
        let (mut go, mut gv) = (vec![0.0; obs.len()], vec![0.0; var.len()]);
        diagonal_set_update_backward(
            BeliefRef::new(&mean, &cov, m).unwrap(), &obs, &var, Some(&mask),
            BeliefRef::new(&cm, &cc, m).unwrap(), gp.view_mut(), &mut go, &mut gv,
        ).unwrap();
        let (gm, gc) = gp.into_parts();
        assert_grads("diagonal set update", &[gm, gc, go, gv], &numeric)?;
    }

    /// The projected predict, backward through the projection then the predict.
    #[test]
    fn projected_predict_gradient(tape in common::tape(), batch in 1usize..4, m in 1usize..4) {
        let mut rng = Rng::from_tape(tape);
        let (mean, cov) = diagonal_belief(&mut rng, batch, m);
        let a = rng.normals(4 * m * m, 0.5);
        let q = rng.variances(2 * m, 0.01, 1.0);
        let ctl = rng.normals(batch * 2 * m, 1.0);
        let (cm, cc) = (rng.normals(mean.len(), 1.0), rng.normals(cov.len(), 1.0));
        let mut f = |x: &[Vec<f64>]| {
            let at = FactorizedTransition::new(&x[2], m).unwrap();
            let mut prior = Belief::zeros(BeliefShape { batch, m });
            fast_predict(BeliefRef::new(&x[0], &x[1], m).unwrap(), &ctl, None, &x[3], &at, prior.view_mut()).unwrap();
            let (pm, mut pc) = prior.into_parts();
            diagonal_projection(&mut pc, m).unwrap();
            dot(&cm, &pm) + dot(&cc, &pc)
        };
        let inputs = [mean.clone(), cov.clone(), a.clone(), q.clone()];
        let numeric = finite_diff(&inputs, &mut f, H);
        let at = FactorizedTransition::new(&a, m).unwrap();
        let mut gcc = cc.clone();
        diagonal_projection_backward(&mut gcc, m).unwrap();
        let mut gp = Belief::zeros(BeliefShape { batch, m });
        let (mut gctl, mut gq) = (vec![0.0; ctl.len()], vec![0.0; 2 * m]);
        fast_predict_backward_input(&at, BeliefRef::new(&cm, &gcc, m).unwrap(), gp.view_mut(), &mut gctl, &mut gq).unwrap();
        let mut ga = TransitionGrad::zeros(m);
        fast_predict_backward_params(&at, BeliefRef::new(&mean, &cov, m).unwrap(), BeliefRef::new(&cm, &gcc, m).unwrap(), &mut ga).unwrap();
        let ga = ga.finish(&at).unwrap().to_vec();
        let (gm, gc) = gp.into_parts();
        assert_grads("projected predict", &[gm, gc, ga, gq], &numeric)?;
    }
}

/// Shapes of the wrong width are typed errors: a memoryless observation is `2m` wide.
#[test]
fn narrow_observations_are_refused() {
    let b = Belief::<f64>::isotropic(1, 2, 0.0, 1.0, 0.0).unwrap();
    let mut post = Belief::zeros(b.shape());
    let e = diagonal_observation_update(b.view(), &[0.0; 2], &[1.0; 2], None, post.view_mut());
    assert!(matches!(e, Err(BeliefError::Shape { .. })), "{e:?}");
    assert!(diagonal_projection(&mut [0.0; 5], 2).is_err());
}
