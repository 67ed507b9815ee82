//! The slow time-scale filter of one level as one tape operation (docs/math.md §8–§9).

use mts3_belief::{
    ActionTerm, ActionTermGrad, Belief, BeliefMut, BeliefRef, DiagMut, DiagRef,
    FactorizedTransition, TransitionGrad, UpperTask, UpperTaskGrad, bayesian_aggregation,
    bayesian_aggregation_backward, diagonal_projection, diagonal_projection_backward,
    diagonal_set_update, diagonal_set_update_backward, set_update, set_update_backward,
    task_predict_general, task_predict_general_backward,
};
use mts3_nn::{BackwardCtx, CustomOp, InGrads, Inputs, NnError, Outputs, Pool, TensorRef};

use super::io::{SlowIn, SlowOut};
use super::{Divergence, add_input_grads, add_into, check_shape, op_err};
use mts3_kernels::Real;

const OP: &str = "slow filter";

/// The slow time-scale filter of one level over a whole sequence (docs/math.md §8): per window `k`
/// of `H` steps, the task update (set update) with the abstract observations `(β, ν)` of the
/// window's observed steps, then, for the next window, the abstract action (Bayesian aggregation
/// of `(α, ρ)` over the next window's actions from the prior `N(0, 1)`) and the task predict
/// `X·l + Y·α (+ C·upper)`.
///
/// Inputs are [`SlowIn`] (built from [`super::SlowFilterInputs`]): `β`, `ν` (`T·B × m`), `α`, `ρ`
/// (`T·B × 2m`), `X`, `Y` (`2m × 2m`), `S` (`1 × 2m`) and, below the top level, the upper
/// level's task beliefs per upper window (`K'·B × 2m`, `K'·B × 3m`) and `C` (`2m × 2m`).
/// Outputs are [`SlowOut`] (read back as [`super::SlowFilterOutputs`], `K·B` rows, `K = T/H`):
/// task priors, task posteriors, and the abstract actions (row `k` drives the transition into
/// window `k`, row 0 is the aggregation prior).
#[derive(Debug, Clone)]
pub struct SlowFilter {
    /// Batch size `B`.
    pub batch: usize,
    /// Sequence length `T` (a multiple of `window`).
    pub steps: usize,
    /// Latent size `m`.
    pub m: usize,
    /// This level's window `H` in base steps.
    pub window: usize,
    /// The upper level's window (when there is one), a multiple of `window`.
    pub upper_window: Option<usize>,
    /// `T·B` observation flags (time-major).
    pub observed: Vec<bool>,
    /// Initial task belief `N(0, [[v, s], [s, v]])`: `(v, s)`.
    pub init: (f64, f64),
    /// Compat option 2: leave `fact(Y, Σα)` out of the task predict.
    pub drop_action_covariance: bool,
    /// Whether the op takes abstract actions and `Y` (the [`super::ActionInputs`] group). Without
    /// them (the paper's "no action abstraction" ablation, §6.3) the task predict is
    /// `X·l (+ C·upper)` and the abstract-action outputs are zero.
    pub action_abstraction: bool,
    /// `false`: the memoryless ablation (paper §6.3): `β`, `ν` are `T·B × 2m` and observe the
    /// whole task (`H = I`, `mts3_belief::diagonal_set_update`), and every task prior is
    /// projected to a diagonal covariance (`σs = 0`, `mts3_belief::diagonal_projection`).
    pub memory: bool,
    /// Set by the forward pass to the first window whose task belief is not finite, where it
    /// stops (an open loop that overflowed or, for a prediction, left the rollout bounds); `Default` to create.
    pub divergence: Divergence,
}

impl SlowFilter {
    fn windows(&self) -> usize {
        self.steps / self.window
    }

    /// Width of `β` and `ν`: `m`, or `2m` without memory.
    fn obs_width(&self) -> usize {
        if self.memory { self.m } else { 2 * self.m }
    }

    /// Tape position of input `i` in this op.
    fn pos(&self, i: SlowIn) -> usize {
        i.at(self.action_abstraction, self.upper_window.is_some())
    }

    /// Rows and columns input `i` must have.
    fn shape_of(&self, i: SlowIn) -> (usize, usize) {
        let (tb, m) = (self.steps * self.batch, self.m);
        let kb = self.steps / self.upper_window.unwrap_or(self.steps).max(1) * self.batch;
        match i {
            SlowIn::Beta | SlowIn::Nu => (tb, self.obs_width()),
            SlowIn::Alpha | SlowIn::Rho => (tb, 2 * m),
            SlowIn::X | SlowIn::Y | SlowIn::C => (2 * m, 2 * m),
            SlowIn::S => (1, 2 * m),
            SlowIn::UpperMean => (kb, 2 * m),
            SlowIn::UpperCov => (kb, 3 * m),
        }
    }

    fn check<T: Real>(&self, ins: &Inputs<'_, T>) -> mts3_nn::Result<()> {
        let tb = self.steps * self.batch;
        let has_upper = self.upper_window.is_some();
        let has_action = self.action_abstraction;
        let want = SlowIn::count(has_action, has_upper);
        let bad_window = self.window == 0
            || self.steps % self.window != 0
            || self
                .upper_window
                .is_some_and(|u| u == 0 || u % self.window != 0 || self.steps % u != 0);
        if ins.len() != want || self.observed.len() != tb || bad_window {
            return Err(NnError::Shape {
                op: OP,
                detail: format!(
                    "{} inputs (want {want}), {} flags (want {tb}), T = {}, H = {}, upper H = {:?}",
                    ins.len(),
                    self.observed.len(),
                    self.steps,
                    self.window,
                    self.upper_window
                ),
            });
        }
        for &i in SlowIn::ALL
            .iter()
            .filter(|i| i.present(has_action, has_upper))
        {
            let (rows, cols) = self.shape_of(i);
            check_shape(OP, i.name(), &ins.get(self.pos(i)), rows, cols)?;
        }
        Ok(())
    }

    /// `X`, `Y` (with action abstraction) and, below the top, `C`, from their inputs.
    #[allow(clippy::type_complexity)]
    fn transitions<'a, T: Real>(
        &self,
        input: impl Fn(SlowIn) -> TensorRef<'a, T>,
    ) -> mts3_belief::Result<(
        FactorizedTransition<T>,
        Option<FactorizedTransition<T>>,
        Option<FactorizedTransition<T>>,
    )> {
        let x = FactorizedTransition::new(input(SlowIn::X).as_slice(), self.m)?;
        let y = match self.action_abstraction {
            true => Some(FactorizedTransition::new(
                input(SlowIn::Y).as_slice(),
                self.m,
            )?),
            false => None,
        };
        let c = match self.upper_window {
            Some(_) => Some(FactorizedTransition::new(
                input(SlowIn::C).as_slice(),
                self.m,
            )?),
            None => None,
        };
        Ok((x, y, c))
    }

    /// Copies window `k` of a time-major `T·B × width` tensor into set layout `B × H × width`.
    fn gather<T: Real>(&self, src: &[T], width: usize, k: usize, dst: &mut [T]) {
        let (b, h) = (self.batch, self.window);
        for n in 0..h {
            let t = k * h + n;
            for row in 0..b {
                let s = (t * b + row) * width;
                let d = (row * h + n) * width;
                dst[d..d + width].copy_from_slice(&src[s..s + width]);
            }
        }
    }

    /// The inverse of [`Self::gather`], adding.
    fn scatter_add<T: Real>(&self, src: &[T], width: usize, k: usize, dst: &mut [T]) {
        let (b, h) = (self.batch, self.window);
        for n in 0..h {
            let t = k * h + n;
            for row in 0..b {
                let s = (row * h + n) * width;
                let d = (t * b + row) * width;
                add_into(&mut dst[d..d + width], &src[s..s + width]);
            }
        }
    }

    fn gather_mask(&self, k: usize, dst: &mut [bool]) {
        let (b, h) = (self.batch, self.window);
        for n in 0..h {
            for row in 0..b {
                dst[row * h + n] = self.observed[(k * h + n) * b + row];
            }
        }
    }

    /// Index of the upper window that holds window `k`.
    fn upper_index(&self, k: usize) -> usize {
        self.upper_window.map_or(0, |u| k * self.window / u)
    }
}

impl<T: Real> CustomOp<T> for SlowFilter {
    fn name(&self) -> &'static str {
        OP
    }

    fn arity(&self) -> usize {
        SlowIn::count(self.action_abstraction, self.upper_window.is_some())
    }

    fn forward(&self, ins: &Inputs<'_, T>, out: &mut Outputs<'_, T>) -> mts3_nn::Result<()> {
        self.check(ins)?;
        let err = op_err(OP);
        let (b, m, h, nk) = (self.batch, self.m, self.window, self.windows());
        let (n2, n3) = (b * 2 * m, b * 3 * m);
        let get = |i: SlowIn| ins.get(self.pos(i));
        let (x, y, cm) = self.transitions(get).map_err(&err)?;
        let s_noise = get(SlowIn::S);
        let init = Belief::isotropic(
            b,
            m,
            T::zero(),
            T::from_f64(self.init.0),
            T::from_f64(self.init.1),
        )
        .map_err(&err)?;
        let act_prior_mean = vec![T::zero(); n2];
        let act_prior_var = vec![if y.is_some() { T::one() } else { T::zero() }; n2];
        let ow = self.obs_width();
        let mut set_obs = vec![T::zero(); b * h * ow];
        let mut set_var = vec![T::zero(); b * h * ow];
        let mut set_act = vec![T::zero(); b * h * 2 * m];
        let mut set_act_var = vec![T::zero(); b * h * 2 * m];
        let mut set_mask = vec![false; b * h];
        for o in SlowOut::ALL {
            out.alloc(nk * b, o.cols(m));
        }
        let (outs, _) = out.buffers();
        let [pm, pc, qm, qc, am, av] = outs else {
            unreachable!("six outputs were allocated")
        };
        let (pm, pc, qm, qc, am, av) = (
            pm.as_mut_slice(),
            pc.as_mut_slice(),
            qm.as_mut_slice(),
            qc.as_mut_slice(),
            am.as_mut_slice(),
            av.as_mut_slice(),
        );
        pm[..n2].copy_from_slice(init.mean());
        pc[..n3].copy_from_slice(init.cov());
        am[..n2].copy_from_slice(&act_prior_mean);
        av[..n2].copy_from_slice(&act_prior_var);
        for k in 0..nk {
            self.gather(get(SlowIn::Beta).as_slice(), ow, k, &mut set_obs);
            self.gather(get(SlowIn::Nu).as_slice(), ow, k, &mut set_var);
            self.gather_mask(k, &mut set_mask);
            let update = if self.memory {
                set_update
            } else {
                diagonal_set_update
            };
            update(
                BeliefRef::new(&pm[k * n2..(k + 1) * n2], &pc[k * n3..(k + 1) * n3], m)
                    .map_err(&err)?,
                &set_obs,
                &set_var,
                Some(&set_mask),
                BeliefMut::new(
                    &mut qm[k * n2..(k + 1) * n2],
                    &mut qc[k * n3..(k + 1) * n3],
                    m,
                )
                .map_err(&err)?,
            )
            .map_err(&err)?;
            // An overflowed task belief poisons every later window: stop at the first, where
            // the model can still say which window it was.
            self.divergence.check(
                OP,
                k,
                &[
                    (&pm[k * n2..(k + 1) * n2], 2 * m),
                    (&qm[k * n2..(k + 1) * n2], 2 * m),
                ],
                &[
                    (&pc[k * n3..(k + 1) * n3], 3 * m),
                    (&qc[k * n3..(k + 1) * n3], 3 * m),
                ],
            )?;
            if k + 1 == nk {
                break;
            }
            let (am_k, av_k) = (
                &mut am[(k + 1) * n2..(k + 2) * n2],
                &mut av[(k + 1) * n2..(k + 2) * n2],
            );
            if y.is_some() {
                self.gather(get(SlowIn::Alpha).as_slice(), 2 * m, k + 1, &mut set_act);
                self.gather(get(SlowIn::Rho).as_slice(), 2 * m, k + 1, &mut set_act_var);
                bayesian_aggregation(
                    DiagRef::new(&act_prior_mean, &act_prior_var).map_err(&err)?,
                    &set_act,
                    &set_act_var,
                    None,
                    b,
                    DiagMut::new(am_k, av_k).map_err(&err)?,
                )
                .map_err(&err)?;
            }
            let post = BeliefRef::new(&qm[k * n2..(k + 1) * n2], &qc[k * n3..(k + 1) * n3], m)
                .map_err(&err)?;
            let (_, tail_m) = pm.split_at_mut((k + 1) * n2);
            let (_, tail_c) = pc.split_at_mut((k + 1) * n3);
            let prior = BeliefMut::new(&mut tail_m[..n2], &mut tail_c[..n3], m).map_err(&err)?;
            let action = DiagRef::new(
                &am[(k + 1) * n2..(k + 2) * n2],
                &av[(k + 1) * n2..(k + 2) * n2],
            )
            .map_err(&err)?;
            let upper = match &cm {
                Some(cm) => {
                    let ku = self.upper_index(k);
                    Some(UpperTask {
                        c: cm,
                        task: BeliefRef::new(
                            &get(SlowIn::UpperMean).as_slice()[ku * n2..(ku + 1) * n2],
                            &get(SlowIn::UpperCov).as_slice()[ku * n3..(ku + 1) * n3],
                            m,
                        )
                        .map_err(&err)?,
                    })
                }
                None => None,
            };
            let action = y.as_ref().map(|y| ActionTerm {
                y,
                action,
                covariance: !self.drop_action_covariance,
            });
            task_predict_general(post, action, upper, s_noise.as_slice(), &x, prior)
                .map_err(&err)?;
            if !self.memory {
                diagonal_projection(&mut tail_c[..n3], m).map_err(&err)?;
            }
        }
        Ok(())
    }

    fn backward(
        &self,
        ctx: &BackwardCtx<'_, T>,
        grads: &mut InGrads<'_, T>,
        ws: &mut Pool<T>,
    ) -> mts3_nn::Result<()> {
        let err = op_err(OP);
        let (b, m, h, nk) = (self.batch, self.m, self.window, self.windows());
        let (n2, n3) = (b * 2 * m, b * 3 * m);
        let tb = self.steps * b;
        let input = |i: SlowIn| ctx.input(self.pos(i));
        let output = |j: SlowOut| ctx.output(j.at());
        let (x, y, cm) = self.transitions(input).map_err(&err)?;
        let n_up = if cm.is_some() {
            input(SlowIn::UpperMean).rows() / b
        } else {
            0
        };
        let (pm, pc, qm, qc, am, av) = (
            output(SlowOut::PriorMean),
            output(SlowOut::PriorCov),
            output(SlowOut::PostMean),
            output(SlowOut::PostCov),
            output(SlowOut::ActionMean),
            output(SlowOut::ActionVar),
        );
        let out_g = SlowOut::ALL.map(|j| ctx.out_grad(j.at()));
        let g_of = |j: SlowOut| &out_g[j.at()];
        let act_prior_mean = vec![T::zero(); n2];
        let act_prior_var = vec![T::one(); n2];
        let ow = self.obs_width();
        let mut g_beta = ws.take_zeroed(tb * ow);
        let mut g_nu = ws.take_zeroed(tb * ow);
        let mut g_alpha = ws.take_zeroed(tb * 2 * m);
        let mut g_rho = ws.take_zeroed(tb * 2 * m);
        let mut g_s = vec![T::zero(); 2 * m];
        let mut g_up_m = vec![T::zero(); n_up * n2];
        let mut g_up_c = vec![T::zero(); n_up * n3];
        let (mut gx, mut gy, mut gc) = (
            TransitionGrad::zeros(m),
            TransitionGrad::zeros(m),
            TransitionGrad::zeros(m),
        );
        let mut set_obs = ws.take_zeroed(b * h * ow);
        let mut set_var = ws.take_zeroed(b * h * ow);
        let mut set_gobs = ws.take_zeroed(b * h * ow);
        let mut set_gvar = ws.take_zeroed(b * h * ow);
        let mut set_act = ws.take_zeroed(b * h * 2 * m);
        let mut set_act_var = ws.take_zeroed(b * h * 2 * m);
        let mut set_gact = ws.take_zeroed(b * h * 2 * m);
        let mut set_gact_var = ws.take_zeroed(b * h * 2 * m);
        let mut set_mask = vec![false; b * h];
        let (mut g_prior_next_m, mut g_prior_next_c) = (vec![T::zero(); n2], vec![T::zero(); n3]);
        let (mut g_post_m, mut g_post_c) = (vec![T::zero(); n2], vec![T::zero(); n3]);
        let (mut g_act_m, mut g_act_v) = (vec![T::zero(); n2], vec![T::zero(); n2]);
        let (mut carry_m, mut carry_c) = (vec![T::zero(); n2], vec![T::zero(); n3]);
        // The aggregation prior N(0, 1) is a constant: its gradient is dropped.
        let (mut g_act_prior_m, mut g_act_prior_v) = (vec![T::zero(); n2], vec![T::zero(); n2]);
        let rows = |g: &Option<TensorRef<'_, T>>, k: usize, n: usize, dst: &mut [T]| {
            if let Some(g) = g {
                add_into(dst, &g.as_slice()[k * n..(k + 1) * n]);
            }
        };
        for k in (0..nk).rev() {
            g_post_m.fill(T::zero());
            g_post_c.fill(T::zero());
            rows(g_of(SlowOut::PostMean), k, n2, &mut g_post_m);
            rows(g_of(SlowOut::PostCov), k, n3, &mut g_post_c);
            if k + 1 < nk {
                // ∂L/∂prior_{k+1}: its output gradient plus the carry from update k+1.
                g_prior_next_m.copy_from_slice(&carry_m);
                g_prior_next_c.copy_from_slice(&carry_c);
                rows(g_of(SlowOut::PriorMean), k + 1, n2, &mut g_prior_next_m);
                rows(g_of(SlowOut::PriorCov), k + 1, n3, &mut g_prior_next_c);
                if !self.memory {
                    // The prior was projected to σs = 0 after the predict.
                    diagonal_projection_backward(&mut g_prior_next_c, m).map_err(&err)?;
                }
                g_act_m.fill(T::zero());
                g_act_v.fill(T::zero());
                rows(g_of(SlowOut::ActionMean), k + 1, n2, &mut g_act_m);
                rows(g_of(SlowOut::ActionVar), k + 1, n2, &mut g_act_v);
                let post = BeliefRef::new(
                    &qm.as_slice()[k * n2..(k + 1) * n2],
                    &qc.as_slice()[k * n3..(k + 1) * n3],
                    m,
                )
                .map_err(&err)?;
                let action = DiagRef::new(
                    &am.as_slice()[(k + 1) * n2..(k + 2) * n2],
                    &av.as_slice()[(k + 1) * n2..(k + 2) * n2],
                )
                .map_err(&err)?;
                let ku = self.upper_index(k);
                let (upper, grad_upper) = match &cm {
                    Some(cm) => (
                        Some(UpperTask {
                            c: cm,
                            task: BeliefRef::new(
                                &input(SlowIn::UpperMean).as_slice()[ku * n2..(ku + 1) * n2],
                                &input(SlowIn::UpperCov).as_slice()[ku * n3..(ku + 1) * n3],
                                m,
                            )
                            .map_err(&err)?,
                        }),
                        Some(UpperTaskGrad {
                            c: &mut gc,
                            task: BeliefMut::new(
                                &mut g_up_m[ku * n2..(ku + 1) * n2],
                                &mut g_up_c[ku * n3..(ku + 1) * n3],
                                m,
                            )
                            .map_err(&err)?,
                        }),
                    ),
                    None => (None, None),
                };
                let action = y.as_ref().map(|y| {
                    (
                        ActionTerm {
                            y,
                            action,
                            covariance: !self.drop_action_covariance,
                        },
                        ActionTermGrad {
                            y: &mut gy,
                            mean: &mut g_act_m,
                            var: &mut g_act_v,
                        },
                    )
                });
                task_predict_general_backward(
                    post,
                    action,
                    upper,
                    &x,
                    BeliefRef::new(&g_prior_next_m, &g_prior_next_c, m).map_err(&err)?,
                    BeliefMut::new(&mut g_post_m, &mut g_post_c, m).map_err(&err)?,
                    grad_upper,
                    &mut g_s,
                    &mut gx,
                )
                .map_err(&err)?;
                if y.is_some() {
                    // The abstract action of window k+1.
                    self.gather(input(SlowIn::Alpha).as_slice(), 2 * m, k + 1, &mut set_act);
                    self.gather(
                        input(SlowIn::Rho).as_slice(),
                        2 * m,
                        k + 1,
                        &mut set_act_var,
                    );
                    set_gact.fill(T::zero());
                    set_gact_var.fill(T::zero());
                    bayesian_aggregation_backward(
                        DiagRef::new(&act_prior_mean, &act_prior_var).map_err(&err)?,
                        &set_act,
                        &set_act_var,
                        None,
                        b,
                        DiagRef::new(&g_act_m, &g_act_v).map_err(&err)?,
                        DiagMut::new(&mut g_act_prior_m, &mut g_act_prior_v).map_err(&err)?,
                        &mut set_gact,
                        &mut set_gact_var,
                    )
                    .map_err(&err)?;
                    self.scatter_add(&set_gact, 2 * m, k + 1, &mut g_alpha);
                    self.scatter_add(&set_gact_var, 2 * m, k + 1, &mut g_rho);
                }
            }
            // The task update of window k.
            self.gather(input(SlowIn::Beta).as_slice(), ow, k, &mut set_obs);
            self.gather(input(SlowIn::Nu).as_slice(), ow, k, &mut set_var);
            self.gather_mask(k, &mut set_mask);
            set_gobs.fill(T::zero());
            set_gvar.fill(T::zero());
            carry_m.fill(T::zero());
            carry_c.fill(T::zero());
            let update_backward = if self.memory {
                set_update_backward
            } else {
                diagonal_set_update_backward
            };
            update_backward(
                BeliefRef::new(
                    &pm.as_slice()[k * n2..(k + 1) * n2],
                    &pc.as_slice()[k * n3..(k + 1) * n3],
                    m,
                )
                .map_err(&err)?,
                &set_obs,
                &set_var,
                Some(&set_mask),
                BeliefRef::new(&g_post_m, &g_post_c, m).map_err(&err)?,
                BeliefMut::new(&mut carry_m, &mut carry_c, m).map_err(&err)?,
                &mut set_gobs,
                &mut set_gvar,
            )
            .map_err(&err)?;
            self.scatter_add(&set_gobs, ow, k, &mut g_beta);
            self.scatter_add(&set_gvar, ow, k, &mut g_nu);
        }
        let gx = gx.finish(&x).map_err(&err)?.to_vec();
        add_input_grads(
            grads,
            &[
                (self.pos(SlowIn::Beta), &g_beta[..]),
                (self.pos(SlowIn::Nu), &g_nu[..]),
                (self.pos(SlowIn::X), &gx[..]),
                (self.pos(SlowIn::S), &g_s[..]),
            ],
        );
        if let Some(y) = &y {
            let gy = gy.finish(y).map_err(&err)?;
            add_input_grads(
                grads,
                &[
                    (self.pos(SlowIn::Alpha), &g_alpha[..]),
                    (self.pos(SlowIn::Rho), &g_rho[..]),
                    (self.pos(SlowIn::Y), gy),
                ],
            );
        }
        if let Some(cm) = &cm {
            let gcm = gc.finish(cm).map_err(&err)?;
            add_input_grads(
                grads,
                &[
                    (self.pos(SlowIn::UpperMean), &g_up_m[..]),
                    (self.pos(SlowIn::UpperCov), &g_up_c[..]),
                    (self.pos(SlowIn::C), gcm),
                ],
            );
        }
        for v in [
            g_beta,
            g_nu,
            g_alpha,
            g_rho,
            set_obs,
            set_var,
            set_gobs,
            set_gvar,
            set_act,
            set_act_var,
            set_gact,
            set_gact_var,
        ] {
            ws.give(v);
        }
        Ok(())
    }
}
