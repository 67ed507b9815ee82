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
    fn transitions<'a, T: Real>(
        &self,
        input: impl Fn(SlowIn) -> TensorRef<'a, T>,
    ) -> mts3_belief::Result<SlowTransitions<T>> {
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
        Ok(SlowTransitions { x, y, c })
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

/// The slow filter's transitions: `X`, `Y` (with action abstraction) and, below the top, `C`.
struct SlowTransitions<T> {
    x: FactorizedTransition<T>,
    y: Option<FactorizedTransition<T>>,
    c: Option<FactorizedTransition<T>>,
}

/// The six output buffers of the forward pass, in [`SlowOut`] order.
struct SlowOutBufs<'o, T> {
    pm: &'o mut [T],
    pc: &'o mut [T],
    qm: &'o mut [T],
    qc: &'o mut [T],
    am: &'o mut [T],
    av: &'o mut [T],
}

/// Per-window buffers of the forward pass, allocated once before the window loop.
struct SlowForwardScratch<T> {
    /// The aggregation prior `N(0, 1)` of the abstract action (`N(0, 0)` without actions).
    act_prior_mean: Vec<T>,
    act_prior_var: Vec<T>,
    /// Window `k`'s abstract observations and mask in set layout `B × H × ·`.
    set_obs: Vec<T>,
    set_var: Vec<T>,
    set_mask: Vec<bool>,
    /// Window `k+1`'s abstract actions in set layout.
    set_act: Vec<T>,
    set_act_var: Vec<T>,
}

/// The gradient accumulators of the backward pass, summed over all windows and written to the
/// inputs after the reverse loop.
struct SlowGrads<T> {
    beta: Vec<T>,
    nu: Vec<T>,
    alpha: Vec<T>,
    rho: Vec<T>,
    s: Vec<T>,
    upper_m: Vec<T>,
    upper_c: Vec<T>,
    x: TransitionGrad<T>,
    y: TransitionGrad<T>,
    c: TransitionGrad<T>,
}

/// Per-window buffers of the backward pass, allocated once before the reverse loop.
struct SlowBackwardScratch<T> {
    /// Window `k`'s abstract observations and mask, and their adjoints, in set layout.
    set_obs: Vec<T>,
    set_var: Vec<T>,
    set_gobs: Vec<T>,
    set_gvar: Vec<T>,
    set_mask: Vec<bool>,
    /// Window `k+1`'s abstract actions and their adjoints in set layout.
    set_act: Vec<T>,
    set_act_var: Vec<T>,
    set_gact: Vec<T>,
    set_gact_var: Vec<T>,
    /// The aggregation prior `N(0, 1)`.
    act_prior_mean: Vec<T>,
    act_prior_var: Vec<T>,
    /// ∂L/∂prior_{k+1}.
    g_prior_next_m: Vec<T>,
    g_prior_next_c: Vec<T>,
    /// ∂L/∂posterior_k.
    g_post_m: Vec<T>,
    g_post_c: Vec<T>,
    /// ∂L/∂ of the abstract action into window `k+1`.
    g_act_m: Vec<T>,
    g_act_v: Vec<T>,
    /// ∂L/∂prior_k from update `k`, carried to the predict of window `k−1`.
    carry_m: Vec<T>,
    carry_c: Vec<T>,
    /// The aggregation prior N(0, 1) is a constant: its gradient is dropped.
    g_act_prior_m: Vec<T>,
    g_act_prior_v: Vec<T>,
}

/// Adds rows `k·n..(k+1)·n` of an output gradient (when one reached the output) into `dst`.
fn add_rows<T: Real>(g: &Option<TensorRef<'_, T>>, k: usize, n: usize, dst: &mut [T]) {
    if let Some(g) = g {
        add_into(dst, &g.as_slice()[k * n..(k + 1) * n]);
    }
}

impl SlowFilter {
    /// The per-window buffers of the forward pass.
    fn forward_scratch<T: Real>(&self, has_action: bool) -> SlowForwardScratch<T> {
        let (b, m, h) = (self.batch, self.m, self.window);
        let (n2, ow) = (b * 2 * m, self.obs_width());
        SlowForwardScratch {
            act_prior_mean: vec![T::zero(); n2],
            act_prior_var: vec![if has_action { T::one() } else { T::zero() }; n2],
            set_obs: vec![T::zero(); b * h * ow],
            set_var: vec![T::zero(); b * h * ow],
            set_act: vec![T::zero(); b * h * 2 * m],
            set_act_var: vec![T::zero(); b * h * 2 * m],
            set_mask: vec![false; b * h],
        }
    }

    /// The task update of window `k` (docs/math.md §8): the set update of prior `k` with the
    /// window's observed abstract observations into posterior `k`, then the divergence check.
    fn update_forward<T: Real>(
        &self,
        ins: &Inputs<'_, T>,
        k: usize,
        o: &mut SlowOutBufs<'_, T>,
        sc: &mut SlowForwardScratch<T>,
    ) -> mts3_nn::Result<()> {
        let err = op_err(OP);
        let (b, m, ow) = (self.batch, self.m, self.obs_width());
        let (n2, n3) = (b * 2 * m, b * 3 * m);
        let get = |i: SlowIn| ins.get(self.pos(i));
        self.gather(get(SlowIn::Beta).as_slice(), ow, k, &mut sc.set_obs);
        self.gather(get(SlowIn::Nu).as_slice(), ow, k, &mut sc.set_var);
        self.gather_mask(k, &mut sc.set_mask);
        let update = if self.memory {
            set_update
        } else {
            diagonal_set_update
        };
        update(
            BeliefRef::new(&o.pm[k * n2..(k + 1) * n2], &o.pc[k * n3..(k + 1) * n3], m)
                .map_err(&err)?,
            &sc.set_obs,
            &sc.set_var,
            Some(&sc.set_mask),
            BeliefMut::new(
                &mut o.qm[k * n2..(k + 1) * n2],
                &mut o.qc[k * n3..(k + 1) * n3],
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
                (&o.pm[k * n2..(k + 1) * n2], 2 * m),
                (&o.qm[k * n2..(k + 1) * n2], 2 * m),
            ],
            &[
                (&o.pc[k * n3..(k + 1) * n3], 3 * m),
                (&o.qc[k * n3..(k + 1) * n3], 3 * m),
            ],
        )
    }

    /// The transition into window `k+1` (docs/math.md §9): the abstract action (Bayesian
    /// aggregation of window `k+1`'s `(α, ρ)` from the prior `N(0, 1)`), then the task predict
    /// `X·l + Y·α (+ C·upper)` from posterior `k` into prior `k+1`.
    fn predict_forward<T: Real>(
        &self,
        ins: &Inputs<'_, T>,
        k: usize,
        tr: &SlowTransitions<T>,
        o: &mut SlowOutBufs<'_, T>,
        sc: &mut SlowForwardScratch<T>,
    ) -> mts3_nn::Result<()> {
        let err = op_err(OP);
        let (b, m) = (self.batch, self.m);
        let (n2, n3) = (b * 2 * m, b * 3 * m);
        let get = |i: SlowIn| ins.get(self.pos(i));
        let (am_k, av_k) = (
            &mut o.am[(k + 1) * n2..(k + 2) * n2],
            &mut o.av[(k + 1) * n2..(k + 2) * n2],
        );
        if tr.y.is_some() {
            self.gather(get(SlowIn::Alpha).as_slice(), 2 * m, k + 1, &mut sc.set_act);
            self.gather(
                get(SlowIn::Rho).as_slice(),
                2 * m,
                k + 1,
                &mut sc.set_act_var,
            );
            bayesian_aggregation(
                DiagRef::new(&sc.act_prior_mean, &sc.act_prior_var).map_err(&err)?,
                &sc.set_act,
                &sc.set_act_var,
                None,
                b,
                DiagMut::new(am_k, av_k).map_err(&err)?,
            )
            .map_err(&err)?;
        }
        let post = BeliefRef::new(&o.qm[k * n2..(k + 1) * n2], &o.qc[k * n3..(k + 1) * n3], m)
            .map_err(&err)?;
        let (_, tail_m) = o.pm.split_at_mut((k + 1) * n2);
        let (_, tail_c) = o.pc.split_at_mut((k + 1) * n3);
        let prior = BeliefMut::new(&mut tail_m[..n2], &mut tail_c[..n3], m).map_err(&err)?;
        let action = DiagRef::new(
            &o.am[(k + 1) * n2..(k + 2) * n2],
            &o.av[(k + 1) * n2..(k + 2) * n2],
        )
        .map_err(&err)?;
        let upper = match &tr.c {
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
        let action = tr.y.as_ref().map(|y| ActionTerm {
            y,
            action,
            covariance: !self.drop_action_covariance,
        });
        task_predict_general(post, action, upper, get(SlowIn::S).as_slice(), &tr.x, prior)
            .map_err(&err)?;
        if !self.memory {
            diagonal_projection(&mut tail_c[..n3], m).map_err(&err)?;
        }
        Ok(())
    }

    /// The gradient accumulators and per-window buffers of the backward pass, allocated once.
    fn backward_buffers<T: Real>(
        &self,
        n_up: usize,
        ws: &mut Pool<T>,
    ) -> (SlowGrads<T>, SlowBackwardScratch<T>) {
        let (b, m, h) = (self.batch, self.m, self.window);
        let (n2, n3) = (b * 2 * m, b * 3 * m);
        let (tb, ow) = (self.steps * b, self.obs_width());
        let grads = SlowGrads {
            beta: ws.take_zeroed(tb * ow),
            nu: ws.take_zeroed(tb * ow),
            alpha: ws.take_zeroed(tb * 2 * m),
            rho: ws.take_zeroed(tb * 2 * m),
            s: vec![T::zero(); 2 * m],
            upper_m: vec![T::zero(); n_up * n2],
            upper_c: vec![T::zero(); n_up * n3],
            x: TransitionGrad::zeros(m),
            y: TransitionGrad::zeros(m),
            c: TransitionGrad::zeros(m),
        };
        let scratch = SlowBackwardScratch {
            set_obs: ws.take_zeroed(b * h * ow),
            set_var: ws.take_zeroed(b * h * ow),
            set_gobs: ws.take_zeroed(b * h * ow),
            set_gvar: ws.take_zeroed(b * h * ow),
            set_act: ws.take_zeroed(b * h * 2 * m),
            set_act_var: ws.take_zeroed(b * h * 2 * m),
            set_gact: ws.take_zeroed(b * h * 2 * m),
            set_gact_var: ws.take_zeroed(b * h * 2 * m),
            set_mask: vec![false; b * h],
            act_prior_mean: vec![T::zero(); n2],
            act_prior_var: vec![T::one(); n2],
            g_prior_next_m: vec![T::zero(); n2],
            g_prior_next_c: vec![T::zero(); n3],
            g_post_m: vec![T::zero(); n2],
            g_post_c: vec![T::zero(); n3],
            g_act_m: vec![T::zero(); n2],
            g_act_v: vec![T::zero(); n2],
            carry_m: vec![T::zero(); n2],
            carry_c: vec![T::zero(); n3],
            g_act_prior_m: vec![T::zero(); n2],
            g_act_prior_v: vec![T::zero(); n2],
        };
        (grads, scratch)
    }

    /// Seeds the adjoints of window `k`'s transition: ∂L/∂posterior_k from its output gradient
    /// and, below the last window, ∂L/∂prior_{k+1} (its output gradient plus the carry from
    /// update `k+1`, through the diagonal projection without memory) and ∂L/∂ of the abstract
    /// action into window `k+1`.
    fn seed_window_adjoints<T: Real>(
        &self,
        ctx: &BackwardCtx<'_, T>,
        k: usize,
        last: bool,
        sc: &mut SlowBackwardScratch<T>,
    ) -> mts3_nn::Result<()> {
        let (b, m) = (self.batch, self.m);
        let (n2, n3) = (b * 2 * m, b * 3 * m);
        let g_of = |j: SlowOut| ctx.out_grad(j.at());
        sc.g_post_m.fill(T::zero());
        sc.g_post_c.fill(T::zero());
        add_rows(&g_of(SlowOut::PostMean), k, n2, &mut sc.g_post_m);
        add_rows(&g_of(SlowOut::PostCov), k, n3, &mut sc.g_post_c);
        if last {
            return Ok(());
        }
        // ∂L/∂prior_{k+1}: its output gradient plus the carry from update k+1.
        sc.g_prior_next_m.copy_from_slice(&sc.carry_m);
        sc.g_prior_next_c.copy_from_slice(&sc.carry_c);
        add_rows(&g_of(SlowOut::PriorMean), k + 1, n2, &mut sc.g_prior_next_m);
        add_rows(&g_of(SlowOut::PriorCov), k + 1, n3, &mut sc.g_prior_next_c);
        if !self.memory {
            // The prior was projected to σs = 0 after the predict.
            diagonal_projection_backward(&mut sc.g_prior_next_c, m).map_err(op_err(OP))?;
        }
        sc.g_act_m.fill(T::zero());
        sc.g_act_v.fill(T::zero());
        add_rows(&g_of(SlowOut::ActionMean), k + 1, n2, &mut sc.g_act_m);
        add_rows(&g_of(SlowOut::ActionVar), k + 1, n2, &mut sc.g_act_v);
        Ok(())
    }

    /// Inverts the task predict into window `k+1` (`X·l + Y·α (+ C·upper)`): from ∂L/∂prior_{k+1}
    /// into ∂L/∂posterior_k, ∂L/∂ of the abstract action, of the upper task and of `X`, `Y`,
    /// `C`, `S`.
    fn task_predict_backward<T: Real>(
        &self,
        ctx: &BackwardCtx<'_, T>,
        k: usize,
        tr: &SlowTransitions<T>,
        g: &mut SlowGrads<T>,
        sc: &mut SlowBackwardScratch<T>,
    ) -> mts3_nn::Result<()> {
        let err = op_err(OP);
        let (b, m) = (self.batch, self.m);
        let (n2, n3) = (b * 2 * m, b * 3 * m);
        let input = |i: SlowIn| ctx.input(self.pos(i));
        let output = |j: SlowOut| ctx.output(j.at());
        let post = BeliefRef::new(
            &output(SlowOut::PostMean).as_slice()[k * n2..(k + 1) * n2],
            &output(SlowOut::PostCov).as_slice()[k * n3..(k + 1) * n3],
            m,
        )
        .map_err(&err)?;
        let action = DiagRef::new(
            &output(SlowOut::ActionMean).as_slice()[(k + 1) * n2..(k + 2) * n2],
            &output(SlowOut::ActionVar).as_slice()[(k + 1) * n2..(k + 2) * n2],
        )
        .map_err(&err)?;
        let ku = self.upper_index(k);
        let (upper, grad_upper) = match &tr.c {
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
                    c: &mut g.c,
                    task: BeliefMut::new(
                        &mut g.upper_m[ku * n2..(ku + 1) * n2],
                        &mut g.upper_c[ku * n3..(ku + 1) * n3],
                        m,
                    )
                    .map_err(&err)?,
                }),
            ),
            None => (None, None),
        };
        let action = tr.y.as_ref().map(|y| {
            (
                ActionTerm {
                    y,
                    action,
                    covariance: !self.drop_action_covariance,
                },
                ActionTermGrad {
                    y: &mut g.y,
                    mean: &mut sc.g_act_m,
                    var: &mut sc.g_act_v,
                },
            )
        });
        task_predict_general_backward(
            post,
            action,
            upper,
            &tr.x,
            BeliefRef::new(&sc.g_prior_next_m, &sc.g_prior_next_c, m).map_err(&err)?,
            BeliefMut::new(&mut sc.g_post_m, &mut sc.g_post_c, m).map_err(&err)?,
            grad_upper,
            &mut g.s,
            &mut g.x,
        )
        .map_err(&err)
    }

    /// Inverts the abstract action of window `k+1` (the Bayesian aggregation of its `(α, ρ)`):
    /// from ∂L/∂ of the action into ∂L/∂α, ∂L/∂ρ of the window's steps.
    fn action_backward<T: Real>(
        &self,
        ctx: &BackwardCtx<'_, T>,
        k: usize,
        g: &mut SlowGrads<T>,
        sc: &mut SlowBackwardScratch<T>,
    ) -> mts3_nn::Result<()> {
        let err = op_err(OP);
        let m = self.m;
        let input = |i: SlowIn| ctx.input(self.pos(i));
        // The abstract action of window k+1.
        self.gather(
            input(SlowIn::Alpha).as_slice(),
            2 * m,
            k + 1,
            &mut sc.set_act,
        );
        self.gather(
            input(SlowIn::Rho).as_slice(),
            2 * m,
            k + 1,
            &mut sc.set_act_var,
        );
        sc.set_gact.fill(T::zero());
        sc.set_gact_var.fill(T::zero());
        bayesian_aggregation_backward(
            DiagRef::new(&sc.act_prior_mean, &sc.act_prior_var).map_err(&err)?,
            &sc.set_act,
            &sc.set_act_var,
            None,
            self.batch,
            DiagRef::new(&sc.g_act_m, &sc.g_act_v).map_err(&err)?,
            DiagMut::new(&mut sc.g_act_prior_m, &mut sc.g_act_prior_v).map_err(&err)?,
            &mut sc.set_gact,
            &mut sc.set_gact_var,
        )
        .map_err(&err)?;
        self.scatter_add(&sc.set_gact, 2 * m, k + 1, &mut g.alpha);
        self.scatter_add(&sc.set_gact_var, 2 * m, k + 1, &mut g.rho);
        Ok(())
    }

    /// Inverts the task update of window `k` (the set update): from ∂L/∂posterior_k into
    /// ∂L/∂β, ∂L/∂ν of the window's steps and the carry ∂L/∂prior_k.
    fn task_update_backward<T: Real>(
        &self,
        ctx: &BackwardCtx<'_, T>,
        k: usize,
        g: &mut SlowGrads<T>,
        sc: &mut SlowBackwardScratch<T>,
    ) -> mts3_nn::Result<()> {
        let err = op_err(OP);
        let (b, m, ow) = (self.batch, self.m, self.obs_width());
        let (n2, n3) = (b * 2 * m, b * 3 * m);
        let input = |i: SlowIn| ctx.input(self.pos(i));
        let (pm, pc) = (
            ctx.output(SlowOut::PriorMean.at()),
            ctx.output(SlowOut::PriorCov.at()),
        );
        self.gather(input(SlowIn::Beta).as_slice(), ow, k, &mut sc.set_obs);
        self.gather(input(SlowIn::Nu).as_slice(), ow, k, &mut sc.set_var);
        self.gather_mask(k, &mut sc.set_mask);
        sc.set_gobs.fill(T::zero());
        sc.set_gvar.fill(T::zero());
        sc.carry_m.fill(T::zero());
        sc.carry_c.fill(T::zero());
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
            &sc.set_obs,
            &sc.set_var,
            Some(&sc.set_mask),
            BeliefRef::new(&sc.g_post_m, &sc.g_post_c, m).map_err(&err)?,
            BeliefMut::new(&mut sc.carry_m, &mut sc.carry_c, m).map_err(&err)?,
            &mut sc.set_gobs,
            &mut sc.set_gvar,
        )
        .map_err(&err)?;
        self.scatter_add(&sc.set_gobs, ow, k, &mut g.beta);
        self.scatter_add(&sc.set_gvar, ow, k, &mut g.nu);
        Ok(())
    }

    /// Writes the accumulated gradients into the inputs' buffers: `β`, `ν`, `X`, `S`, then with
    /// action abstraction `α`, `ρ`, `Y`, then below the top the upper task and `C`.
    fn write_input_grads<T: Real>(
        &self,
        tr: &SlowTransitions<T>,
        g: &mut SlowGrads<T>,
        grads: &mut InGrads<'_, T>,
    ) -> mts3_nn::Result<()> {
        let err = op_err(OP);
        let gx = g.x.finish(&tr.x).map_err(&err)?.to_vec();
        add_input_grads(
            grads,
            &[
                (self.pos(SlowIn::Beta), &g.beta[..]),
                (self.pos(SlowIn::Nu), &g.nu[..]),
                (self.pos(SlowIn::X), &gx[..]),
                (self.pos(SlowIn::S), &g.s[..]),
            ],
        );
        if let Some(y) = &tr.y {
            let gy = g.y.finish(y).map_err(&err)?;
            add_input_grads(
                grads,
                &[
                    (self.pos(SlowIn::Alpha), &g.alpha[..]),
                    (self.pos(SlowIn::Rho), &g.rho[..]),
                    (self.pos(SlowIn::Y), gy),
                ],
            );
        }
        if let Some(cm) = &tr.c {
            let gcm = g.c.finish(cm).map_err(&err)?;
            add_input_grads(
                grads,
                &[
                    (self.pos(SlowIn::UpperMean), &g.upper_m[..]),
                    (self.pos(SlowIn::UpperCov), &g.upper_c[..]),
                    (self.pos(SlowIn::C), gcm),
                ],
            );
        }
        Ok(())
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
        let (b, m, nk) = (self.batch, self.m, self.windows());
        let (n2, n3) = (b * 2 * m, b * 3 * m);
        let tr = self
            .transitions(|i: SlowIn| ins.get(self.pos(i)))
            .map_err(&err)?;
        let init = Belief::isotropic(
            b,
            m,
            T::zero(),
            T::from_f64(self.init.0),
            T::from_f64(self.init.1),
        )
        .map_err(&err)?;
        let mut sc = self.forward_scratch(tr.y.is_some());
        for o in SlowOut::ALL {
            out.alloc(nk * b, o.cols(m));
        }
        let (outs, _) = out.buffers();
        let [pm, pc, qm, qc, am, av] = outs else {
            unreachable!("six outputs were allocated")
        };
        let mut o = SlowOutBufs {
            pm: pm.as_mut_slice(),
            pc: pc.as_mut_slice(),
            qm: qm.as_mut_slice(),
            qc: qc.as_mut_slice(),
            am: am.as_mut_slice(),
            av: av.as_mut_slice(),
        };
        o.pm[..n2].copy_from_slice(init.mean());
        o.pc[..n3].copy_from_slice(init.cov());
        o.am[..n2].copy_from_slice(&sc.act_prior_mean);
        o.av[..n2].copy_from_slice(&sc.act_prior_var);
        for k in 0..nk {
            self.update_forward(ins, k, &mut o, &mut sc)?;
            if k + 1 == nk {
                break;
            }
            self.predict_forward(ins, k, &tr, &mut o, &mut sc)?;
        }
        Ok(())
    }

    /// The reverse window loop: per window `k` (last first), seed the adjoints, invert the task
    /// predict into window `k+1` and its abstract action, then the task update of window `k`;
    /// the accumulated parameter and input gradients are written after the loop.
    fn backward(
        &self,
        ctx: &BackwardCtx<'_, T>,
        grads: &mut InGrads<'_, T>,
        ws: &mut Pool<T>,
    ) -> mts3_nn::Result<()> {
        let err = op_err(OP);
        let nk = self.windows();
        let tr = self
            .transitions(|i: SlowIn| ctx.input(self.pos(i)))
            .map_err(&err)?;
        let n_up = if tr.c.is_some() {
            ctx.input(self.pos(SlowIn::UpperMean)).rows() / self.batch
        } else {
            0
        };
        let (mut g, mut sc) = self.backward_buffers(n_up, ws);
        for k in (0..nk).rev() {
            let last = k + 1 == nk;
            self.seed_window_adjoints(ctx, k, last, &mut sc)?;
            if !last {
                self.task_predict_backward(ctx, k, &tr, &mut g, &mut sc)?;
                if tr.y.is_some() {
                    self.action_backward(ctx, k, &mut g, &mut sc)?;
                }
            }
            self.task_update_backward(ctx, k, &mut g, &mut sc)?;
        }
        self.write_input_grads(&tr, &mut g, grads)?;
        for v in [
            g.beta,
            g.nu,
            g.alpha,
            g.rho,
            sc.set_obs,
            sc.set_var,
            sc.set_gobs,
            sc.set_gvar,
            sc.set_act,
            sc.set_act_var,
            sc.set_gact,
            sc.set_gact_var,
        ] {
            ws.give(v);
        }
        Ok(())
    }
}
