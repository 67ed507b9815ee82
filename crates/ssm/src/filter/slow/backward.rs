//! The backward pass of the slow filter (docs/math.md §8–§9, reverse mode): per window, in
//! reverse, the seeded adjoints through the task predict, the action aggregation and the task
//! update, summed into the gradients of the inputs.

use mts3_belief::{
    ActionTerm, ActionTermGrad, BeliefMut, BeliefRef, DiagMut, DiagRef, TransitionGrad, UpperTask,
    UpperTaskGrad, bayesian_aggregation_backward, diagonal_projection_backward,
    diagonal_set_update_backward, set_update_backward, task_predict_general_backward,
};
use mts3_nn::{BackwardCtx, InGrads, Pool, TensorRef};

use super::super::io::{SlowIn, SlowOut};
use super::super::{add_input_grads, add_into, op_err};
use super::{OP, SlowFilter, SlowTransitions};
use mts3_kernels::Real;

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
    /// The reverse pass over the windows: the adjoints of each window's outputs seeded, the
    /// task predict, the action aggregation and the task update back-propagated, then the
    /// gradients written to the inputs (the body of [`mts3_nn::CustomOp::backward`]).
    pub(super) fn backward_pass<T: Real>(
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
