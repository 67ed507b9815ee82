//! The backward pass of the RKN recurrence (reverse mode): per step, in reverse, the seeded
//! adjoints through the task term, the locally linear predict, the coefficient net and the
//! observation update, summed into the gradients of the inputs.

use mts3_belief::{
    Belief, BeliefMut, BeliefRef, FactorizedTransition, MixedGrads, MixedShape, TransitionGrad,
    mixed_transition_predict_backward, observation_update_backward, task_term_backward_input,
    task_term_backward_params,
};
use mts3_kernels::{Real, Trans, gemm};
use mts3_nn::{BackwardCtx, InGrads, Pool};

use super::{RknFilter, RknIn, RknOut, add_into, err};

/// The gradient accumulators of the backward pass, summed over all steps and written to the
/// inputs after the reverse loop.
struct RknGrads<T> {
    w: Vec<T>,
    r: Vec<T>,
    ctl: Vec<T>,
    basis: Vec<T>,
    coef_weight: Vec<T>,
    coef_bias: Vec<T>,
    q: Vec<T>,
    task_m: Vec<T>,
    task_c: Vec<T>,
    /// ∂L/∂prior summed over each window: `∂L/∂C` is one product over all windows after the
    /// loop.
    win_all_gm: Vec<T>,
    win_all_gc: Vec<T>,
}

/// Per-step buffers of the backward pass, allocated once before the reverse loop.
struct RknScratch<T> {
    /// The initial belief, the prior that step 0's update read.
    init: Belief<T>,
    /// Workspace of `mixed_transition_predict_backward`.
    mixed: Vec<T>,
    /// ∂L/∂α_t, then in place ∂L/∂z_t of the coefficient net's logits.
    galpha: Vec<T>,
    /// ∂L/∂prior_t in total.
    tot_m: Vec<T>,
    tot_c: Vec<T>,
    /// ∂L/∂posterior_t.
    post_m: Vec<T>,
    post_c: Vec<T>,
    /// ∂L/∂prior_t from update `t`, carried to the predict of step `t−1`.
    carry_m: Vec<T>,
    carry_c: Vec<T>,
    /// ∂L/∂prior summed over the steps of the current window so far.
    win_gm: Vec<T>,
    win_gc: Vec<T>,
}

impl RknFilter {
    /// The reverse pass over the steps: each step's output adjoints seeded, then the task term,
    /// the predict, the coefficient net and the update back-propagated, and the gradients
    /// written to the inputs (the body of [`mts3_nn::CustomOp::backward`]).
    pub(super) fn backward_pass<T: Real>(
        &self,
        ctx: &BackwardCtx<'_, T>,
        grads: &mut InGrads<'_, T>,
        ws: &mut Pool<T>,
    ) -> mts3_nn::Result<()> {
        let cm = self.coupling(|i: RknIn| ctx.input(i.at()))?;
        // Accumulators and per-step buffers, allocated once per backward pass.
        let (mut g, mut sc) = self.backward_buffers(ws)?;
        for t in (0..self.steps).rev() {
            self.seed_step_adjoints(ctx, t, &mut sc);
            if let Some(cm) = &cm {
                self.task_term_backward(t, cm, &mut g, &mut sc)?;
            }
            self.predict_backward(ctx, t, &mut g, &mut sc)?;
            self.coef_net_backward(ctx, t, &mut g, &mut sc);
            self.update_backward(ctx, t, &mut g, &mut sc)?;
        }
        self.write_input_grads(ctx, cm.as_ref(), &g, grads)?;
        for v in [
            g.w,
            g.r,
            g.ctl,
            g.basis,
            g.coef_weight,
            g.task_m,
            g.task_c,
            g.win_all_gm,
            g.win_all_gc,
            sc.mixed,
        ] {
            ws.give(v);
        }
        Ok(())
    }

    fn mixed_shape(&self) -> MixedShape {
        MixedShape {
            batch: self.batch,
            m: self.m,
            bases: self.bases,
        }
    }

    /// The gradient accumulators and per-step buffers of the backward pass, allocated once.
    fn backward_buffers<T: Real>(
        &self,
        ws: &mut Pool<T>,
    ) -> mts3_nn::Result<(RknGrads<T>, RknScratch<T>)> {
        let (b, m, k, steps) = (self.batch, self.m, self.bases, self.steps);
        let (n1, n2, n3, nk) = (b * m, b * 2 * m, b * 3 * m, b * k);
        let init = self.init::<T>()?;
        let n_task = if self.has_task { self.n_windows() } else { 0 };
        let ms = self.mixed_shape();
        let grads = RknGrads {
            w: ws.take_zeroed(steps * n1),
            r: ws.take_zeroed(steps * n1),
            ctl: ws.take_zeroed(steps * n2),
            basis: ws.take_zeroed(ms.basis_len()),
            coef_weight: ws.take_zeroed(k * 2 * m),
            coef_bias: vec![T::zero(); k],
            q: vec![T::zero(); 2 * m],
            task_m: ws.take_zeroed(n_task * n2),
            task_c: ws.take_zeroed(n_task * n3),
            win_all_gm: ws.take_zeroed(n_task * n2),
            win_all_gc: ws.take_zeroed(n_task * n3),
        };
        let scratch = RknScratch {
            init,
            mixed: ws.take(ms.backward_scratch_len()),
            galpha: vec![T::zero(); nk],
            tot_m: vec![T::zero(); n2],
            tot_c: vec![T::zero(); n3],
            post_m: vec![T::zero(); n2],
            post_c: vec![T::zero(); n3],
            carry_m: vec![T::zero(); n2],
            carry_c: vec![T::zero(); n3],
            win_gm: vec![T::zero(); n2],
            win_gc: vec![T::zero(); n3],
        };
        Ok((grads, scratch))
    }

    /// Seeds the adjoints of step `t` from the output gradients: ∂L/∂prior_t (plus the carry
    /// from step `t+1`'s update), ∂L/∂posterior_t and ∂L/∂α_t.
    fn seed_step_adjoints<T: Real>(
        &self,
        ctx: &BackwardCtx<'_, T>,
        t: usize,
        sc: &mut RknScratch<T>,
    ) {
        let (b, m, k) = (self.batch, self.m, self.bases);
        let (n2, n3, nk) = (b * 2 * m, b * 3 * m, b * k);
        let out_grad = |j: RknOut| ctx.out_grad(j.at());
        // ∂L/∂prior_t: from the decoder, plus from step t+1's update.
        if t + 1 == self.steps {
            sc.tot_m.fill(T::zero());
            sc.tot_c.fill(T::zero());
        } else {
            sc.tot_m.copy_from_slice(&sc.carry_m);
            sc.tot_c.copy_from_slice(&sc.carry_c);
        }
        if let Some(g) = &out_grad(RknOut::PriorMean) {
            add_into(&mut sc.tot_m, &g.as_slice()[t * n2..(t + 1) * n2]);
        }
        if let Some(g) = &out_grad(RknOut::PriorCov) {
            add_into(&mut sc.tot_c, &g.as_slice()[t * n3..(t + 1) * n3]);
        }
        sc.post_m.fill(T::zero());
        sc.post_c.fill(T::zero());
        if let Some(g) = &out_grad(RknOut::PostMean) {
            add_into(&mut sc.post_m, &g.as_slice()[t * n2..(t + 1) * n2]);
        }
        if let Some(g) = &out_grad(RknOut::PostCov) {
            add_into(&mut sc.post_c, &g.as_slice()[t * n3..(t + 1) * n3]);
        }
        sc.galpha.fill(T::zero());
        if let Some(g) = &out_grad(RknOut::Weights) {
            add_into(&mut sc.galpha, &g.as_slice()[t * nk..(t + 1) * nk]);
        }
    }

    /// Inverts the task term of step `t`'s predict into ∂L/∂task of its window. The term adds
    /// linearly and is constant over its window: the prior's gradient is summed over the
    /// window, one backward per window (at its first step, which the reverse loop reaches last).
    fn task_term_backward<T: Real>(
        &self,
        t: usize,
        cm: &FactorizedTransition<T>,
        g: &mut RknGrads<T>,
        sc: &mut RknScratch<T>,
    ) -> mts3_nn::Result<()> {
        let m = self.m;
        let (n2, n3) = (self.batch * 2 * m, self.batch * 3 * m);
        add_into(&mut sc.win_gm, &sc.tot_m);
        add_into(&mut sc.win_gc, &sc.tot_c);
        if t % self.window != 0 {
            return Ok(());
        }
        let j = t / self.window;
        task_term_backward_input(
            cm,
            BeliefRef::new(&sc.win_gm, &sc.win_gc, m).map_err(err)?,
            BeliefMut::new(
                &mut g.task_m[j * n2..(j + 1) * n2],
                &mut g.task_c[j * n3..(j + 1) * n3],
                m,
            )
            .map_err(err)?,
        )
        .map_err(err)?;
        g.win_all_gm[j * n2..(j + 1) * n2].copy_from_slice(&sc.win_gm);
        g.win_all_gc[j * n3..(j + 1) * n3].copy_from_slice(&sc.win_gc);
        sc.win_gm.fill(T::zero());
        sc.win_gc.fill(T::zero());
        Ok(())
    }

    /// Inverts step `t`'s locally linear predict: from ∂L/∂prior into ∂L/∂posterior_t,
    /// ∂L/∂α_t, and the basis, control and noise gradients.
    fn predict_backward<T: Real>(
        &self,
        ctx: &BackwardCtx<'_, T>,
        t: usize,
        g: &mut RknGrads<T>,
        sc: &mut RknScratch<T>,
    ) -> mts3_nn::Result<()> {
        let (b, m, k) = (self.batch, self.m, self.bases);
        let (n2, n3, nk) = (b * 2 * m, b * 3 * m, b * k);
        let output = |j: RknOut| ctx.output(j.at()).as_slice();
        let (qm, qc) = (output(RknOut::PostMean), output(RknOut::PostCov));
        let post =
            BeliefRef::new(&qm[t * n2..(t + 1) * n2], &qc[t * n3..(t + 1) * n3], m).map_err(err)?;
        mixed_transition_predict_backward(
            post,
            &output(RknOut::Weights)[t * nk..(t + 1) * nk],
            ctx.input(RknIn::Basis.at()).as_slice(),
            k,
            BeliefRef::new(&sc.tot_m, &sc.tot_c, m).map_err(err)?,
            &mut sc.mixed,
            MixedGrads {
                post: BeliefMut::new(&mut sc.post_m, &mut sc.post_c, m).map_err(err)?,
                weights: &mut sc.galpha,
                basis: &mut g.basis,
                control: &mut g.ctl[t * n2..(t + 1) * n2],
                noise: &mut g.q,
            },
        )
        .map_err(err)
    }

    /// Inverts step `t`'s coefficient net `α = softmax(W μ⁺ + b)`: the softmax in place, then
    /// the linear map into ∂W, ∂b and ∂μ⁺ (added to ∂L/∂posterior_t).
    fn coef_net_backward<T: Real>(
        &self,
        ctx: &BackwardCtx<'_, T>,
        t: usize,
        g: &mut RknGrads<T>,
        sc: &mut RknScratch<T>,
    ) {
        let (b, m, k) = (self.batch, self.m, self.bases);
        let (n2, nk) = (b * 2 * m, b * k);
        let alpha = &ctx.output(RknOut::Weights.at()).as_slice()[t * nk..(t + 1) * nk];
        let post_mean = &ctx.output(RknOut::PostMean.at()).as_slice()[t * n2..(t + 1) * n2];
        let cw = ctx.input(RknIn::CoefWeight.at()).as_slice();
        // Softmax backward: ∂z = α ∘ (∂α − ⟨α, ∂α⟩), in place.
        for (g, a) in sc.galpha.chunks_exact_mut(k).zip(alpha.chunks_exact(k)) {
            let dot = g.iter().zip(a).fold(T::zero(), |s, (x, y)| s + *x * *y);
            for (x, y) in g.iter_mut().zip(a) {
                *x = *y * (*x - dot);
            }
        }
        for gz in sc.galpha.chunks_exact(k) {
            add_into(&mut g.coef_bias, gz);
        }
        // z = μ⁺ Wᵀ + b: ∂W += ∂zᵀ μ⁺, ∂μ⁺ += ∂z W.
        gemm(
            &mut g.coef_weight,
            k,
            2 * m,
            true,
            &sc.galpha,
            b,
            k,
            Trans::Yes,
            post_mean,
            b,
            2 * m,
            Trans::No,
            T::one(),
        );
        gemm(
            &mut sc.post_m,
            b,
            2 * m,
            true,
            &sc.galpha,
            b,
            k,
            Trans::No,
            cw,
            k,
            2 * m,
            Trans::No,
            T::one(),
        );
    }

    /// Inverts step `t`'s observation update: from ∂L/∂posterior_t into ∂L/∂w_t, ∂L/∂r_t and
    /// the carry ∂L/∂ of the prior it read.
    fn update_backward<T: Real>(
        &self,
        ctx: &BackwardCtx<'_, T>,
        t: usize,
        g: &mut RknGrads<T>,
        sc: &mut RknScratch<T>,
    ) -> mts3_nn::Result<()> {
        let (b, m) = (self.batch, self.m);
        let (n1, n2, n3) = (b * m, b * 2 * m, b * 3 * m);
        let output = |j: RknOut| ctx.output(j.at()).as_slice();
        let (pm, pc) = (output(RknOut::PriorMean), output(RknOut::PriorCov));
        let (w, r) = (
            ctx.input(RknIn::W.at()).as_slice(),
            ctx.input(RknIn::R.at()).as_slice(),
        );
        let prior_in = if t == 0 {
            sc.init.view()
        } else {
            BeliefRef::new(&pm[(t - 1) * n2..t * n2], &pc[(t - 1) * n3..t * n3], m).map_err(err)?
        };
        sc.carry_m.fill(T::zero());
        sc.carry_c.fill(T::zero());
        observation_update_backward(
            prior_in,
            &w[t * n1..(t + 1) * n1],
            &r[t * n1..(t + 1) * n1],
            Some(&self.observed[t * b..(t + 1) * b]),
            BeliefRef::new(&sc.post_m, &sc.post_c, m).map_err(err)?,
            BeliefMut::new(&mut sc.carry_m, &mut sc.carry_c, m).map_err(err)?,
            &mut g.w[t * n1..(t + 1) * n1],
            &mut g.r[t * n1..(t + 1) * n1],
        )
        .map_err(err)
    }

    /// After the loop: `∂L/∂C` as one product from the task beliefs and ∂L/∂prior summed per
    /// window, then every input's gradient written.
    fn write_input_grads<T: Real>(
        &self,
        ctx: &BackwardCtx<'_, T>,
        cm: Option<&FactorizedTransition<T>>,
        g: &RknGrads<T>,
        grads: &mut InGrads<'_, T>,
    ) -> mts3_nn::Result<()> {
        let m = self.m;
        let mut pairs: Vec<(usize, &[T])> = vec![
            (RknIn::W.at(), &g.w),
            (RknIn::R.at(), &g.r),
            (RknIn::Control.at(), &g.ctl),
            (RknIn::Basis.at(), &g.basis),
            (RknIn::CoefWeight.at(), &g.coef_weight),
            (RknIn::CoefBias.at(), &g.coef_bias),
            (RknIn::Q.at(), &g.q),
        ];
        let mut gc = TransitionGrad::zeros(m);
        if let Some(cm) = cm {
            let (tm, tc) = (
                ctx.input(RknIn::TaskMean.at()).as_slice(),
                ctx.input(RknIn::TaskCov.at()).as_slice(),
            );
            task_term_backward_params(
                cm,
                BeliefRef::new(tm, tc, m).map_err(err)?,
                BeliefRef::new(&g.win_all_gm, &g.win_all_gc, m).map_err(err)?,
                &mut gc,
            )
            .map_err(err)?;
            gc.finish(cm).map_err(err)?;
            pairs.extend([
                (RknIn::TaskMean.at(), &g.task_m[..]),
                (RknIn::TaskCov.at(), &g.task_c[..]),
                (RknIn::C.at(), gc.matrix()),
            ]);
        }
        for (i, g) in pairs {
            if let Some(dst) = grads.get_mut(i) {
                add_into(dst, g);
            }
        }
        Ok(())
    }
}
