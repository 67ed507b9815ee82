//! Property tests of the belief algebra against dense references.
//!
//! Each case's inputs are read from a tape of uniforms that proptest draws and shrinks
//! (`common::tape`; failures are persisted, `PROPTEST_CASES` sets the count): valid beliefs
//! (variances in [0.05, 10], correlation of the halves in (−0.9, 0.9)), observation variances in
//! [0.01, 10] and sets of 1–100 observations.

use crate::common::{
    self, Rng, dense_cov, dense_inverse, factor_dense, max_rel_diff, random_belief,
};
use faer::Mat;
use mts3_belief::*;
use mts3_kernels::Real;
use proptest::prelude::*;

/// Latent sizes: small ones, and 17 and 20, which cross the kernels' 16-lane blocking.
fn latent() -> impl Strategy<Value = usize> {
    prop::sample::select(vec![1usize, 2, 3, 5, 17, 20])
}

fn config() -> ProptestConfig {
    common::config(64)
}

/// A random set of `n` observations of a batch: `(obs B×N×m, var B×N×m)`.
fn random_set(rng: &mut Rng, batch: usize, n: usize, m: usize) -> (Vec<f64>, Vec<f64>) {
    (
        rng.normals(batch * n * m, 1.5),
        rng.variances(batch * n * m, 0.01, 10.0),
    )
}

fn run_set(
    mean: &[f64],
    cov: &[f64],
    m: usize,
    obs: &[f64],
    var: &[f64],
    mask: Option<&[bool]>,
) -> (Vec<f64>, Vec<f64>) {
    let prior = BeliefRef::new(mean, cov, m).unwrap();
    let mut post = Belief::zeros(prior.shape());
    set_update(prior, obs, var, mask, post.view_mut()).unwrap();
    post.into_parts()
}

fn run_obs(
    mean: &[f64],
    cov: &[f64],
    m: usize,
    obs: &[f64],
    var: &[f64],
    mask: Option<&[bool]>,
) -> (Vec<f64>, Vec<f64>) {
    let prior = BeliefRef::new(mean, cov, m).unwrap();
    let mut post = Belief::zeros(prior.shape());
    observation_update(prior, obs, var, mask, post.view_mut()).unwrap();
    post.into_parts()
}

/// Element `n` of the set, as a `B × m` observation.
fn set_element(x: &[f64], batch: usize, n_total: usize, m: usize, n: usize) -> Vec<f64> {
    (0..batch)
        .flat_map(|b| x[(b * n_total + n) * m..(b * n_total + n + 1) * m].to_vec())
        .collect()
}

/// Dense Kalman posterior of row `b` given the observed elements of the set, in information form
/// on the full `2m × 2m` covariance: `Σ⁺ = (Σ⁻¹ + Hᵀ R⁻¹ H)⁻¹`, `μ⁺ = Σ⁺ (Σ⁻¹ μ + Hᵀ R⁻¹ y)`.
fn dense_posterior(
    mean: &[f64],
    cov: &[f64],
    m: usize,
    b: usize,
    obs: &[f64],
    var: &[f64],
    mask: Option<&[bool]>,
    n: usize,
) -> (Vec<f64>, Mat<f64>) {
    let sigma = dense_cov(cov, m, b);
    let mut precision = dense_inverse(&sigma);
    let mu = Mat::from_fn(2 * m, 1, |i, _| mean[b * 2 * m + i]);
    let mut info = &precision * &mu;
    for j in 0..n {
        if mask.is_some_and(|k| !k[b * n + j]) {
            continue;
        }
        for i in 0..m {
            let idx = (b * n + j) * m + i;
            precision[(i, i)] += 1.0 / var[idx];
            info[(i, 0)] += obs[idx] / var[idx];
        }
    }
    let post_cov = dense_inverse(&precision);
    let post_mean = &post_cov * &info;
    ((0..2 * m).map(|i| post_mean[(i, 0)]).collect(), post_cov)
}

fn random_transition(rng: &mut Rng, m: usize) -> Vec<f64> {
    rng.normals(4 * m * m, 0.5)
}

proptest! {
    #![proptest_config(config())]

    /// (a) The set update does not depend on the order of the set.
    #[test]
    fn set_update_is_permutation_invariant(tape in common::tape(), batch in 1usize..4, m in latent(), n in 1usize..=100) {
        let mut rng = Rng::from_tape(tape);
        let (mean, cov) = random_belief(&mut rng, batch, m);
        let (obs, var) = random_set(&mut rng, batch, n, m);
        let mask = rng.bools(batch * n, 0.8);
        // A random permutation of the set elements (Fisher–Yates), the same for every row.
        let mut perm: Vec<usize> = (0..n).collect();
        for i in (1..n).rev() {
            perm.swap(i, (rng.next_u64() % (i as u64 + 1)) as usize);
        }
        let (mut obs_p, mut var_p, mut mask_p) = (obs.clone(), var.clone(), mask.clone());
        for b in 0..batch {
            for (j, &pj) in perm.iter().enumerate() {
                let (dst, src) = ((b * n + j) * m, (b * n + pj) * m);
                obs_p[dst..dst + m].copy_from_slice(&obs[src..src + m]);
                var_p[dst..dst + m].copy_from_slice(&var[src..src + m]);
                mask_p[b * n + j] = mask[b * n + pj];
            }
        }
        let (m1, c1) = run_set(&mean, &cov, m, &obs, &var, Some(&mask));
        let (m2, c2) = run_set(&mean, &cov, m, &obs_p, &var_p, Some(&mask_p));
        prop_assert!(max_rel_diff(&m1, &m2) < 1e-12);
        prop_assert!(max_rel_diff(&c1, &c2) < 1e-12);
    }

    /// (b) With one observation the set update is the RKN observation update, and (c) with N it
    /// equals N sequential observation updates.
    #[test]
    fn set_update_equals_sequential_rkn_updates(tape in common::tape(), batch in 1usize..4, m in latent(), n in 1usize..=100) {
        let mut rng = Rng::from_tape(tape);
        let (mean, cov) = random_belief(&mut rng, batch, m);
        let (obs, var) = random_set(&mut rng, batch, n, m);
        let mask = rng.bools(batch * n, 0.8);
        let (sm, sc) = run_set(&mean, &cov, m, &obs, &var, Some(&mask));
        let (mut qm, mut qc) = (mean.clone(), cov.clone());
        for j in 0..n {
            let w = set_element(&obs, batch, n, m, j);
            let r = set_element(&var, batch, n, m, j);
            let k: Vec<bool> = (0..batch).map(|b| mask[b * n + j]).collect();
            (qm, qc) = run_obs(&qm, &qc, m, &w, &r, Some(&k));
            if j == 0 && n == 1 {
                prop_assert!(max_rel_diff(&sm, &qm) < 1e-13, "N = 1 mean");
                prop_assert!(max_rel_diff(&sc, &qc) < 1e-13, "N = 1 cov");
            }
        }
        prop_assert!(max_rel_diff(&sm, &qm) < 1e-10, "mean {}", max_rel_diff(&sm, &qm));
        prop_assert!(max_rel_diff(&sc, &qc) < 1e-10, "cov {}", max_rel_diff(&sc, &qc));
    }

    /// (d) The set update, its precision form, and the sequential RKN updates all equal the dense
    /// Kalman posterior on the full 2m × 2m covariance, whose off-block-diagonal entries stay zero.
    #[test]
    fn set_update_equals_dense_kalman_posterior(tape in common::tape(), batch in 1usize..3, m in latent(), n in 1usize..=100) {
        let mut rng = Rng::from_tape(tape);
        let (mean, cov) = random_belief(&mut rng, batch, m);
        let (obs, var) = random_set(&mut rng, batch, n, m);
        let mask = rng.bools(batch * n, 0.8);
        let (sm, sc) = run_set(&mean, &cov, m, &obs, &var, Some(&mask));
        let prior = BeliefRef::new(&mean, &cov, m).unwrap();
        let mut pf = Belief::zeros(prior.shape());
        set_update_precision_form(prior, &obs, &var, Some(&mask), pf.view_mut()).unwrap();
        for b in 0..batch {
            let (dm, dc) = dense_posterior(&mean, &cov, m, b, &obs, &var, Some(&mask), n);
            let (drow, off) = factor_dense(&dc, m);
            prop_assert!(off < 1e-12, "dense posterior leaves the factorized structure: {off}");
            let row_m = &sm[b * 2 * m..(b + 1) * 2 * m];
            let row_c = &sc[b * 3 * m..(b + 1) * 3 * m];
            prop_assert!(max_rel_diff(row_m, &dm) < 1e-11, "mean {}", max_rel_diff(row_m, &dm));
            prop_assert!(max_rel_diff(row_c, &drow) < 1e-11, "cov {}", max_rel_diff(row_c, &drow));
            let pf_m = &pf.mean()[b * 2 * m..(b + 1) * 2 * m];
            let pf_c = &pf.cov()[b * 3 * m..(b + 1) * 3 * m];
            prop_assert!(max_rel_diff(pf_m, &dm) < 1e-10);
            prop_assert!(max_rel_diff(pf_c, &drow) < 1e-10);
        }
    }

    /// (e) The scalar block inverse equals faer's dense inverse of the 2m × 2m block matrix.
    #[test]
    fn block_inverse_equals_dense_inverse(tape in common::tape(), batch in 1usize..4, m in 1usize..6) {
        let mut rng = Rng::from_tape(tape);
        let (_, cov) = random_belief(&mut rng, batch, m);
        let mut inv = vec![0.0; cov.len()];
        block_inverse(&cov, m, &mut inv).unwrap();
        for b in 0..batch {
            let dense = dense_inverse(&dense_cov(&cov, m, b));
            let (row, off) = factor_dense(&dense, m);
            prop_assert!(off < 1e-12);
            prop_assert!(max_rel_diff(&inv[b * 3 * m..(b + 1) * 3 * m], &row) < 1e-12);
        }
        // The block inverse is an involution.
        let mut back = vec![0.0; cov.len()];
        block_inverse(&inv, m, &mut back).unwrap();
        prop_assert!(max_rel_diff(&back, &cov) < 1e-12);
    }

    /// (f) fact(M, Σ) equals the three block diagonals of the dense M Σ Mᵀ, and the mean product
    /// equals M μ; the diagonal-input variant equals fact(M, Σ) with σs = 0.
    #[test]
    fn fact_equals_dense_propagation(tape in common::tape(), batch in 1usize..4, m in latent()) {
        let mut rng = Rng::from_tape(tape);
        let (mean, cov) = random_belief(&mut rng, batch, m);
        let mat = random_transition(&mut rng, m);
        let t = FactorizedTransition::new(&mat, m).unwrap();
        let mut out_cov = vec![0.0; cov.len()];
        let mut out_mean = vec![0.0; mean.len()];
        t.forward_cov(&cov, &mut out_cov, faer::Accum::Replace).unwrap();
        t.forward_mean(&mean, &mut out_mean, faer::Accum::Replace).unwrap();
        let dm = Mat::from_fn(2 * m, 2 * m, |i, j| mat[i * 2 * m + j]);
        for b in 0..batch {
            let dense = &dm * dense_cov(&cov, m, b) * dm.transpose();
            let want: Vec<f64> = (0..m).map(|i| dense[(i, i)])
                .chain((0..m).map(|i| dense[(m + i, m + i)]))
                .chain((0..m).map(|i| dense[(m + i, i)]))
                .collect();
            prop_assert!(max_rel_diff(&out_cov[b * 3 * m..(b + 1) * 3 * m], &want) < 1e-12);
            let mu = Mat::from_fn(2 * m, 1, |i, _| mean[b * 2 * m + i]);
            let want_mean: Vec<f64> = {
                let p = &dm * &mu;
                (0..2 * m).map(|i| p[(i, 0)]).collect()
            };
            prop_assert!(max_rel_diff(&out_mean[b * 2 * m..(b + 1) * 2 * m], &want_mean) < 1e-12);
        }
        let var = rng.variances(batch * 2 * m, 0.05, 5.0);
        let mut as_cov = vec![0.0; batch * 3 * m];
        for b in 0..batch {
            as_cov[b * 3 * m..b * 3 * m + 2 * m].copy_from_slice(&var[b * 2 * m..(b + 1) * 2 * m]);
        }
        let (mut d1, mut d2) = (vec![0.0; batch * 3 * m], vec![0.0; batch * 3 * m]);
        t.forward_diag_cov(&var, &mut d1, faer::Accum::Replace).unwrap();
        t.forward_cov(&as_cov, &mut d2, faer::Accum::Replace).unwrap();
        prop_assert!(max_rel_diff(&d1, &d2) < 1e-14);
    }

    /// (g) Bayesian aggregation equals the dense Gaussian posterior of a latent vector observed
    /// N times, computed in gain form with a dense (N·n) × (N·n) inverse.
    #[test]
    fn aggregation_equals_dense_posterior(tape in common::tape(), batch in 1usize..3, width in latent(), n in 1usize..=25) {
        let mut rng = Rng::from_tape(tape);
        let mu0 = rng.normals(batch * width, 1.0);
        let s0 = rng.variances(batch * width, 0.1, 5.0);
        let elems = rng.normals(batch * n * width, 2.0);
        let vars = rng.variances(batch * n * width, 0.01, 10.0);
        let mask = rng.bools(batch * n, 0.8);
        let mut out = DiagGaussian::zeros(batch * width);
        bayesian_aggregation(DiagRef::new(&mu0, &s0).unwrap(), &elems, &vars, Some(&mask), batch, out.view_mut()).unwrap();
        for b in 0..batch {
            let kept: Vec<usize> = (0..n).filter(|&j| mask[b * n + j]).collect();
            let k = kept.len() * width;
            let prior = Mat::from_fn(width, width, |i, j| if i == j { s0[b * width + i] } else { 0.0 });
            let (want_mean, want_cov) = if k == 0 {
                ((0..width).map(|i| mu0[b * width + i]).collect::<Vec<_>>(), prior.clone())
            } else {
                let h = Mat::from_fn(k, width, |r, c| if r % width == c { 1.0 } else { 0.0 });
                let r = Mat::from_fn(k, k, |i, j| if i == j { vars[(b * n + kept[i / width]) * width + i % width] } else { 0.0 });
                let y = Mat::from_fn(k, 1, |i, _| elems[(b * n + kept[i / width]) * width + i % width]);
                let mu = Mat::from_fn(width, 1, |i, _| mu0[b * width + i]);
                let innovation_cov = &h * &prior * h.transpose() + &r;
                let gain = &prior * h.transpose() * dense_inverse(&innovation_cov);
                let post_mean = &mu + &gain * (&y - &h * &mu);
                let post_cov = &prior - &gain * &h * &prior;
                ((0..width).map(|i| post_mean[(i, 0)]).collect(), post_cov)
            };
            let got_var = &out.var()[b * width..(b + 1) * width];
            let want_var: Vec<f64> = (0..width).map(|i| want_cov[(i, i)]).collect();
            prop_assert!(max_rel_diff(&out.mean()[b * width..(b + 1) * width], &want_mean) < 1e-10);
            prop_assert!(max_rel_diff(got_var, &want_var) < 1e-10);
            for i in 0..width {
                for j in 0..width {
                    if i != j {
                        prop_assert!(want_cov[(i, j)].abs() < 1e-12, "posterior stays diagonal");
                    }
                }
            }
        }
    }

    /// (h) A masked observation leaves the belief unchanged bit for bit; masked set elements are
    /// the same as absent ones; a fully masked set (and aggregation) returns the prior exactly.
    #[test]
    fn masks_leave_beliefs_unchanged(tape in common::tape(), batch in 1usize..4, m in latent(), n in 1usize..=100) {
        let mut rng = Rng::from_tape(tape);
        let (mean, cov) = random_belief(&mut rng, batch, m);
        let w = rng.normals(batch * m, 1.0);
        let r = rng.variances(batch * m, 0.01, 10.0);
        let k = rng.bools(batch, 0.5);
        let (qm, qc) = run_obs(&mean, &cov, m, &w, &r, Some(&k));
        for b in 0..batch {
            if !k[b] {
                prop_assert_eq!(&qm[b * 2 * m..(b + 1) * 2 * m], &mean[b * 2 * m..(b + 1) * 2 * m]);
                prop_assert_eq!(&qc[b * 3 * m..(b + 1) * 3 * m], &cov[b * 3 * m..(b + 1) * 3 * m]);
            }
        }
        let (obs, var) = random_set(&mut rng, batch, n, m);
        let none = vec![false; batch * n];
        let (fm, fc) = run_set(&mean, &cov, m, &obs, &var, Some(&none));
        prop_assert_eq!(&fm, &mean);
        prop_assert_eq!(&fc, &cov);
        // Masking the last element equals dropping it from the set.
        if n > 1 {
            let mut mask = vec![true; batch * n];
            for b in 0..batch { mask[b * n + n - 1] = false; }
            let (m1, c1) = run_set(&mean, &cov, m, &obs, &var, Some(&mask));
            let drop = |x: &[f64]| -> Vec<f64> {
                (0..batch).flat_map(|b| x[b * n * m..(b * n + n - 1) * m].to_vec()).collect()
            };
            let (m2, c2) = run_set(&mean, &cov, m, &drop(&obs), &drop(&var), None);
            prop_assert!(max_rel_diff(&m1, &m2) < 1e-14);
            prop_assert!(max_rel_diff(&c1, &c2) < 1e-14);
        }
        let width = 2 * m;
        let mu0 = rng.normals(batch * width, 1.0);
        let s0 = rng.variances(batch * width, 0.1, 5.0);
        let elems = rng.normals(batch * n * width, 1.0);
        let evar = rng.variances(batch * n * width, 0.1, 5.0);
        let mut out = DiagGaussian::zeros(batch * width);
        bayesian_aggregation(DiagRef::new(&mu0, &s0).unwrap(), &elems, &evar, Some(&none), batch, out.view_mut()).unwrap();
        prop_assert!(max_rel_diff(out.mean(), &mu0) < 1e-15);
        prop_assert!(max_rel_diff(out.var(), &s0) < 1e-15);
    }

    /// (k) Updates and predicts keep the covariance valid (σu, σl > 0, σu σl − σs² > 0), in f64
    /// and f32, down to observation variances of 1e-4 (the encoders' floor), correlations of
    /// 0.99 and sets of 100 observations.
    #[test]
    fn updates_keep_covariance_valid(tape in common::tape(), batch in 1usize..4, m in 1usize..6, n in 1usize..=100) {
        let mut rng = Rng::from_tape(tape);
        let (mean, mut cov) = random_belief(&mut rng, batch, m);
        for b in 0..batch {
            for i in 0..m {
                let (su, sl) = (cov[b * 3 * m + i], cov[b * 3 * m + m + i]);
                cov[b * 3 * m + 2 * m + i] = rng.uniform(-0.99, 0.99) * (su * sl).sqrt();
            }
        }
        let obs = rng.normals(batch * n * m, 3.0);
        let var = rng.variances(batch * n * m, 1e-4, 100.0);
        let w = rng.normals(batch * m, 3.0);
        let r = rng.variances(batch * m, 1e-4, 100.0);
        let mat = random_transition(&mut rng, m);
        let noise = rng.variances(2 * m, 1e-3, 1.0);
        let control = rng.normals(batch * 2 * m, 1.0);
        check_valid::<f64>(&mean, &cov, m, &obs, &var, &w, &r, &mat, &noise, &control)?;
        let f = |x: &[f64]| x.iter().map(|&v| v as f32).collect::<Vec<f32>>();
        // Only rows whose f32-rounded prior is itself valid are a fair test in f32.
        if BeliefRef::new(&f(&mean), &f(&cov), m).unwrap().validate().is_ok() {
            check_valid::<f32>(&f(&mean), &f(&cov), m, &f(&obs), &f(&var), &f(&w), &f(&r), &f(&mat), &f(&noise), &f(&control))?;
        }
    }
}

fn check_valid<T: Real>(
    mean: &[T],
    cov: &[T],
    m: usize,
    obs: &[T],
    var: &[T],
    w: &[T],
    r: &[T],
    mat: &[T],
    noise: &[T],
    control: &[T],
) -> Result<(), TestCaseError> {
    let prior = BeliefRef::new(mean, cov, m).unwrap();
    let mut post = Belief::zeros(prior.shape());
    observation_update(prior, w, r, None, post.view_mut()).unwrap();
    prop_assert!(
        post.view().validate().is_ok(),
        "observation update: {:?}",
        post.view().validate()
    );
    set_update(prior, obs, var, None, post.view_mut()).unwrap();
    prop_assert!(
        post.view().validate().is_ok(),
        "set update: {:?}",
        post.view().validate()
    );
    let a = FactorizedTransition::new(mat, m).unwrap();
    let mut next = Belief::zeros(prior.shape());
    task_conditional_predict(post.view(), control, prior, noise, &a, &a, next.view_mut()).unwrap();
    prop_assert!(
        next.view().validate().is_ok(),
        "predict: {:?}",
        next.view().validate()
    );
    Ok(())
}
