//! Kalman equivalence: MTS3 with one observation per window (`strides = [1]`,
//! H = 1) and, separately, the one-level model (`strides = []`) equal a dense Kalman filter in
//! f64 with the same block transitions, noise and observation model, on random parameters,
//! observations and masks.
//!
//! The model's networks are not linear, so the proof is about everything between them: the
//! encoders' outputs — `w`, `r` (fast level) and `β`, `ν` (slow level) — are the observations
//! and observation variances of the reference filter, the control model's `b(a_t)` is its control
//! input and `α`, `ρ` give the abstract action; the decoder reads the compared prior. The dense
//! filter keeps full `2m × 2m` covariances: per step the update with `H = [I, 0]`,
//! `R = diag(r)`, then the predict `μ' = A μ + b + C μtask`, `Σ' = A Σ Aᵀ + C Σtask Cᵀ + Q`. At
//! H = 1 the slow level is the same filter for the task: update with `(β, ν)`, predict with
//! `X`, `Y μα`, `Y diag(σα) Yᵀ`, `S`, the abstract action `(μα, σα)` aggregated from `(α, ρ)` of
//! the window's one step (prior `N(0, 1)`). The transitions drawn have the model's block form
//! (each `m × m` block diagonal, as `transition()` in `crates/ssm/src/model/mod.rs` initialises
//! them), for which the factorized covariance is exact: the test also checks that the dense
//! filter's covariance has no entry outside the three block diagonals.
//!
//! The Compat options that touch the filters are drawn too (task posterior instead of prior,
//! dropped action covariance, `σs = 1` initially); with all off it is the paper's model.
//!
//! Shown once to fail (by hand, reverted, never committed): with `σu⁺` of
//! `mts3_belief::observation_update` and the set update's weight `1/ν` of a window's first
//! element each scaled by `1 + 1e-6`, 16 cases, both proofs failed and shrank (to zero
//! transitions): the two-level one with "task posterior (window 0, row 0): mean[0]
//! 0.014081029078481156 against dense 0.014081024191999721", the one-level one with "fast
//! posterior (step 0, row 0): σu[0] 0.6353674131140125 against dense 0.6353667777472349".

use crate::common;

use common::{Dense, block_diagonals, block_matrix, check_all, check_row, elu1, flags, values};
use mts3_nn::{Tape, Tensor, Var};
use mts3_ssm::{Compat, ModelConfig, Mts3};
use mts3_train::SeqBatch;
use proptest::prelude::*;

const D: usize = 2;
const A: usize = 2;
const TOL: f64 = 1e-9;

/// One drawn case: sizes, the transitions' block diagonals, noise parameters, the sequence.
#[derive(Debug, Clone)]
struct Case {
    m: usize,
    b: usize,
    t: usize,
    /// Block diagonals `[d11 | d12 | d21 | d22]` of `A`, `C`, `X`, `Y`.
    a: Vec<f64>,
    c: Vec<f64>,
    x: Vec<f64>,
    y: Vec<f64>,
    /// Noise parameters θ of `Q = elu(θ) + 1` and `S = elu(θs) + 1`.
    q_theta: Vec<f64>,
    s_theta: Vec<f64>,
    initial_variance: f64,
    /// Compat options 1, 2, 4.
    flags: (bool, bool, bool),
    obs: Vec<f64>,
    act: Vec<f64>,
    observed: Vec<bool>,
}

fn case() -> impl Strategy<Value = Case> {
    (1usize..=3, 1usize..=2, 1usize..=6).prop_flat_map(|(m, b, t)| {
        (
            (
                block_diagonals(m),
                block_diagonals(m),
                block_diagonals(m),
                block_diagonals(m),
            ),
            (values(-3.0..1.0, 2 * m), values(-3.0..1.0, 2 * m)),
            1.5f64..10.0,
            (any::<bool>(), any::<bool>(), any::<bool>()),
            values(-2.0..2.0, t * b * D),
            values(-2.0..2.0, t * b * A),
            flags(t * b),
        )
            .prop_map(
                move |(
                    (a, c, x, y),
                    (q_theta, s_theta),
                    initial_variance,
                    flags,
                    obs,
                    act,
                    observed,
                )| {
                    Case {
                        m,
                        b,
                        t,
                        a,
                        c,
                        x,
                        y,
                        q_theta,
                        s_theta,
                        initial_variance,
                        flags,
                        obs,
                        act,
                        observed,
                    }
                },
            )
    })
}

impl Case {
    fn compat(&self) -> Compat {
        Compat {
            task_posterior: self.flags.0,
            drop_action_covariance: self.flags.1,
            initial_cov_ul_one: self.flags.2,
            ..Compat::default()
        }
    }

    /// The model with the drawn transitions and noise; its networks keep a fixed seed's weights
    /// (they only make the observations, which are read back from the trace).
    fn model(&self, strides: Vec<usize>, compat: Compat) -> Mts3<f64> {
        let cfg = ModelConfig {
            obs_dim: D,
            act_dim: A,
            latent: self.m,
            strides: strides.clone(),
            encoder_hidden: 5,
            control_hidden: 5,
            abstract_hidden: 6,
            decoder_hidden: 5,
            initial_variance: self.initial_variance,
            compat,
            ..ModelConfig::default()
        }
        .check()
        .unwrap();
        let mut model = Mts3::<f64>::new(cfg, 11).unwrap();
        let m = self.m;
        let mut set = |name: &str, v: &[f64]| {
            let id = model.store.id(name).unwrap();
            model
                .store
                .value_mut(id)
                .unwrap()
                .as_mut_slice()
                .copy_from_slice(v);
        };
        set("fast.A", &block_matrix(m, &self.a));
        set("fast.noise", &self.q_theta);
        if !strides.is_empty() {
            set("fast.C", &block_matrix(m, &self.c));
            set("level1.X", &block_matrix(m, &self.x));
            set("level1.Y", &block_matrix(m, &self.y));
            set("level1.noise", &self.s_theta);
        }
        model
    }

    fn batch(&self) -> SeqBatch<f64> {
        let tb = self.t * self.b;
        SeqBatch {
            batch: self.b,
            steps: self.t,
            obs: Tensor::from_slice(tb, D, &self.obs).unwrap(),
            act: Tensor::from_slice(tb, A, &self.act).unwrap(),
            observed: self.observed.clone(),
        }
    }
}

/// Row `i` of a `width`-wide buffer.
fn row(v: &[f64], i: usize, width: usize) -> &[f64] {
    &v[i * width..(i + 1) * width]
}

/// The fast level's dense Kalman filter against the model's fast priors and posteriors, with
/// `task(i)` the task belief row `i = t·B + b` conditions on (none for one level).
fn check_fast_level(
    case: &Case,
    model: &Mts3<f64>,
    tape: &Tape<f64>,
    tr: &mts3_ssm::Trace,
    task: impl Fn(usize) -> Option<Dense>,
) -> Result<(), TestCaseError> {
    let (m, b, n) = (case.m, case.b, 2 * case.m);
    let v = |x: Var| tape.value(x).unwrap().as_slice().to_vec();
    let (w, r, ctl) = (v(tr.enc.0), v(tr.enc.1), v(tr.control));
    let (pm, pc, qm, qc) = (v(tr.prior.0), v(tr.prior.1), v(tr.post.0), v(tr.post.1));
    let a = block_matrix(m, &case.a);
    let c = block_matrix(m, &case.c);
    let q = elu1(&case.q_theta);
    let init = model.config().initial_belief();
    let mut prior = vec![Dense::isotropic(m, init); b];
    for t in 0..case.t {
        for (k, p) in prior.iter_mut().enumerate() {
            let i = t * b + k;
            let post = p.update_if(case.observed[i], row(&w, i, m), row(&r, i, m));
            let at = format!("(step {t}, row {k})");
            check_row(
                &format!("fast posterior {at}"),
                (row(&qm, i, n), row(&qc, i, 3 * m)),
                &post,
                m,
                TOL,
            )?;
            *p = match task(i) {
                Some(task) => {
                    let c_mean = common::matmul(&c, &task.mean, (n, n, 1));
                    let c_cov = common::sandwich(&c, &task.cov, n);
                    post.predict(&a, &[row(&ctl, i, n), &c_mean], &[&c_cov], &q)
                }
                None => post.predict(&a, &[row(&ctl, i, n)], &[], &q),
            };
            check_row(
                &format!("fast prior {at}"),
                (row(&pm, i, n), row(&pc, i, 3 * m)),
                p,
                m,
                TOL,
            )?;
        }
    }
    Ok(())
}

/// MTS3 at H = 1 against the dense filters of both levels.
fn two_levels_equal_dense_kalman(case: Case) -> Result<(), TestCaseError> {
    let compat = case.compat();
    let model = case.model(vec![1], compat);
    let mut tape = Tape::new();
    let tr = model.forward(&mut tape, &case.batch()).unwrap();
    let (m, b, n) = (case.m, case.b, 2 * case.m);
    let v = |x: Var| tape.value(x).unwrap().as_slice().to_vec();
    let s = &tr.slow[0];
    let (beta, nu, alpha, rho) = (
        v(s.beta.0),
        v(s.beta.1),
        v(s.alpha.unwrap().0),
        v(s.alpha.unwrap().1),
    );
    let (tpm, tpc, tqm, tqc) = (v(s.prior.0), v(s.prior.1), v(s.post.0), v(s.post.1));
    let (am, av) = (v(s.action.0), v(s.action.1));
    let x = block_matrix(m, &case.x);
    let y = block_matrix(m, &case.y);
    let s_noise = elu1(&case.s_theta);
    let init = model.config().initial_belief();

    // The slow level: window k is step k.
    let mut task_prior = vec![Dense::isotropic(m, init); b];
    let mut used = vec![None; case.t * b];
    // Row 0 of the abstract actions is the aggregation prior N(0, 1).
    check_all(
        "abstract action mean (window 0)",
        &am[..b * n],
        &vec![0.0; b * n],
        0.0,
    )?;
    check_all(
        "abstract action var (window 0)",
        &av[..b * n],
        &vec![1.0; b * n],
        0.0,
    )?;
    for k in 0..case.t {
        for (row_b, prior) in task_prior.iter_mut().enumerate() {
            let i = k * b + row_b;
            let at = format!("(window {k}, row {row_b})");
            check_row(
                &format!("task prior {at}"),
                (row(&tpm, i, n), row(&tpc, i, 3 * m)),
                prior,
                m,
                TOL,
            )?;
            let post = prior.update_if(case.observed[i], row(&beta, i, m), row(&nu, i, m));
            check_row(
                &format!("task posterior {at}"),
                (row(&tqm, i, n), row(&tqc, i, 3 * m)),
                &post,
                m,
                TOL,
            )?;
            used[i] = Some(if compat.task_posterior {
                post.clone()
            } else {
                prior.clone()
            });
            if k + 1 == case.t {
                continue;
            }
            // The abstract action of window k + 1 from its one step: σα = 1/(1 + 1/ρ),
            // μα = σα α/ρ.
            let j = i + b;
            let var_a: Vec<f64> = row(&rho, j, n)
                .iter()
                .map(|r| 1.0 / (1.0 + 1.0 / r))
                .collect();
            let mean_a: Vec<f64> = row(&alpha, j, n)
                .iter()
                .zip(row(&rho, j, n))
                .zip(&var_a)
                .map(|((a, r), s)| s * a / r)
                .collect();
            check_all(
                &format!("abstract action mean {at}"),
                row(&am, j, n),
                &mean_a,
                TOL,
            )?;
            check_all(
                &format!("abstract action var {at}"),
                row(&av, j, n),
                &var_a,
                TOL,
            )?;
            let y_mean = common::matmul(&y, &mean_a, (n, n, 1));
            let mut diag = vec![0.0; n * n];
            if !compat.drop_action_covariance {
                for e in 0..n {
                    diag[e * n + e] = var_a[e];
                }
            }
            let y_cov = common::sandwich(&y, &diag, n);
            *prior = post.predict(&x, &[&y_mean], &[&y_cov], &s_noise);
        }
    }
    check_fast_level(&case, &model, &tape, &tr, |i| used[i].clone())
}

/// The one-level model (MTS3 without the slow scale) against the dense filter without a task.
fn one_level_equals_dense_kalman(case: Case) -> Result<(), TestCaseError> {
    let compat = Compat {
        initial_cov_ul_one: case.flags.2,
        ..Compat::default()
    };
    let model = case.model(vec![], compat);
    let mut tape = Tape::new();
    let tr = model.forward(&mut tape, &case.batch()).unwrap();
    prop_assert!(tr.slow.is_empty());
    check_fast_level(&case, &model, &tape, &tr, |_| None)
}

proptest! {
    #![proptest_config(common::config())]

    #[test]
    fn mts3_at_h1_equals_a_dense_kalman_filter(case in case()) {
        two_levels_equal_dense_kalman(case)?;
    }

    #[test]
    fn the_one_level_model_equals_a_dense_kalman_filter(case in case()) {
        one_level_equals_dense_kalman(case)?;
    }
}
