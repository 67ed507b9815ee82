//! The fast time-scale filter of a whole sequence as one tape operation (docs/math.md §7).

use mts3_belief::{
    Belief, BeliefMut, BeliefRef, BeliefShape, FactorizedTransition, TaskTerm, TransitionGrad,
    diagonal_observation_update, diagonal_observation_update_backward, diagonal_projection,
    diagonal_projection_backward, fast_predict, fast_predict_backward_input,
    fast_predict_backward_params, observation_update, observation_update_backward,
    task_term_backward_input, task_term_backward_params,
};
use mts3_nn::{BackwardCtx, CustomOp, InGrads, Inputs, NnError, Outputs, Pool, TensorRef};

use super::io::{FastIn, FastOut};
use super::{Divergence, add_input_grads, add_into, check_shape, op_err};
use mts3_kernels::Real;

const OP: &str = "fast filter";

/// The fast time-scale filter over a whole sequence (docs/math.md (M23)): per step `t`, the
/// observation update with `(w_t, r_t)` where observed, then the task-conditional predict with the
/// control term `b(a_t)` and the task belief of window `⌊t/H⌋`. The prediction is the prior of step
/// `t + 1` and is what the decoder reads for target `t`.
///
/// Inputs are [`FastIn`] (built from [`super::FastFilterInputs`]): `w`, `r` (`T·B × m`), `b`
/// (`T·B × 2m`), `A` (`2m × 2m`), `q` (`1 × 2m`, process noise after its positivity transform)
/// and, with a task, the task beliefs per window (`K·B × 2m`, `K·B × 3m`) and `C` (`2m × 2m`).
/// Outputs are [`FastOut`] (read back as [`super::FastFilterOutputs`]): the priors and
/// posteriors of every step.
///
/// Truncated back-propagation (docs/math.md (M25)): the gradient reaching the prior of a window's
/// first step from that step's update is not passed on to the previous window's last predict; the
/// previous window still receives gradients through its own outputs and through the slow scale.
#[derive(Debug, Clone)]
pub struct FastFilter {
    /// Batch size `B`.
    pub batch: usize,
    /// Sequence length `T`.
    pub steps: usize,
    /// Latent size `m`.
    pub m: usize,
    /// Window length `H`: the task index of step `t` is `t / H`.
    pub window: usize,
    /// Gradients of the state are cut every `truncate` steps (0 = never).
    pub truncate: usize,
    /// `T·B` observation flags (time-major); `false` = missing.
    pub observed: Vec<bool>,
    /// Initial belief `N(0, [[v, s], [s, v]])`: `(v, s)`.
    pub init: (f64, f64),
    /// Whether the predict is conditioned on a task.
    pub has_task: bool,
    /// `false`: the memoryless ablation (paper §6.3): `w`, `r` are `T·B × 2m` and observe the
    /// whole state (`H = I`, `mts3_belief::diagonal_observation_update`), and every prior is
    /// projected to a diagonal covariance (`σs = 0`, `mts3_belief::diagonal_projection`).
    pub memory: bool,
    /// Set by the forward pass to the first step whose belief is not finite, where it stops
    /// (an open loop that overflowed); `Default` to create.
    pub divergence: Divergence,
}

impl FastFilter {
    /// Width of `w` and `r`: `m`, or `2m` without memory.
    fn obs_width(&self) -> usize {
        if self.memory { self.m } else { 2 * self.m }
    }

    /// Rows and columns input `i` must have.
    fn shape_of(&self, i: FastIn) -> (usize, usize) {
        let (tb, m) = (self.steps * self.batch, self.m);
        let kb = self.steps.div_ceil(self.window.max(1)) * self.batch;
        match i {
            FastIn::W | FastIn::R => (tb, self.obs_width()),
            FastIn::Control => (tb, 2 * m),
            FastIn::A | FastIn::C => (2 * m, 2 * m),
            FastIn::Q => (1, 2 * m),
            FastIn::TaskMean => (kb, 2 * m),
            FastIn::TaskCov => (kb, 3 * m),
        }
    }

    fn check<T: Real>(&self, ins: &Inputs<'_, T>) -> mts3_nn::Result<()> {
        let tb = self.steps * self.batch;
        let want = FastIn::count(self.has_task);
        if ins.len() != want || self.observed.len() != tb || self.window == 0 {
            return Err(NnError::Shape {
                op: OP,
                detail: format!(
                    "{} inputs (want {want}), {} flags (want {tb}), window {}",
                    ins.len(),
                    self.observed.len(),
                    self.window
                ),
            });
        }
        for &i in FastIn::ALL.iter().filter(|i| self.has_task || !i.is_task()) {
            let (rows, cols) = self.shape_of(i);
            check_shape(OP, i.name(), &ins.get(i.at()), rows, cols)?;
        }
        Ok(())
    }

    /// `A` and, with a task, `C`, from their inputs.
    fn transitions<'a, T: Real>(
        &self,
        input: impl Fn(FastIn) -> TensorRef<'a, T>,
    ) -> mts3_belief::Result<(FactorizedTransition<T>, Option<FactorizedTransition<T>>)> {
        let a = FactorizedTransition::new(input(FastIn::A).as_slice(), self.m)?;
        let c = if self.has_task {
            Some(FactorizedTransition::new(
                input(FastIn::C).as_slice(),
                self.m,
            )?)
        } else {
            None
        };
        Ok((a, c))
    }
}

/// The gradient accumulators of the backward pass, summed over all steps and written to the
/// inputs after the reverse loop.
struct FastGrads<T> {
    w: Vec<T>,
    r: Vec<T>,
    ctl: Vec<T>,
    q: Vec<T>,
    task_m: Vec<T>,
    task_c: Vec<T>,
    /// Number of task windows (rows of the task beliefs over `B`).
    n_task: usize,
    /// ∂L/∂prior of every step and the summed one of every window: `∂L/∂A` and `∂L/∂C` are
    /// then one product each over all rows after the loop, not an outer product per step
    /// (with the few rows of a micro-batch, those dominated the filter's backward).
    all_gm: Vec<T>,
    all_gc: Vec<T>,
    win_all_gm: Vec<T>,
    win_all_gc: Vec<T>,
    a: TransitionGrad<T>,
    c: TransitionGrad<T>,
}

/// Per-step buffers of the backward pass, allocated once before the reverse loop.
struct FastScratch<T> {
    /// The initial belief, the prior that step 0's update read.
    init: Belief<T>,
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

impl FastFilter {
    /// The gradient accumulators and per-step buffers of the backward pass, allocated once.
    fn backward_buffers<T: Real>(
        &self,
        n_task: usize,
        ws: &mut Pool<T>,
    ) -> mts3_nn::Result<(FastGrads<T>, FastScratch<T>)> {
        let (b, m, steps) = (self.batch, self.m, self.steps);
        let (n1, n2, n3) = (b * self.obs_width(), b * 2 * m, b * 3 * m);
        let init = Belief::isotropic(
            b,
            m,
            T::zero(),
            T::from_f64(self.init.0),
            T::from_f64(self.init.1),
        )
        .map_err(op_err(OP))?;
        let grads = FastGrads {
            w: ws.take_zeroed(steps * n1),
            r: ws.take_zeroed(steps * n1),
            ctl: ws.take_zeroed(steps * n2),
            q: vec![T::zero(); 2 * m],
            task_m: ws.take_zeroed(n_task * n2),
            task_c: ws.take_zeroed(n_task * n3),
            n_task,
            all_gm: ws.take(steps * n2),
            all_gc: ws.take(steps * n3),
            win_all_gm: ws.take_zeroed(n_task * n2),
            win_all_gc: ws.take_zeroed(n_task * n3),
            a: TransitionGrad::zeros(m),
            c: TransitionGrad::zeros(m),
        };
        let scratch = FastScratch {
            init,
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

    /// Seeds the adjoints of step `t`: ∂L/∂prior_t from the decoder, plus from step `t+1`'s
    /// update unless `t+1` starts a window (truncated back-propagation, docs/math.md (M25)),
    /// through the diagonal projection without memory; ∂L/∂posterior_t from its output
    /// gradient. ∂L/∂prior_t is kept for the parameter gradients after the loop.
    fn seed_step_adjoints<T: Real>(
        &self,
        ctx: &BackwardCtx<'_, T>,
        t: usize,
        g: &mut FastGrads<T>,
        sc: &mut FastScratch<T>,
    ) -> mts3_nn::Result<()> {
        let (n2, n3) = (self.batch * 2 * self.m, self.batch * 3 * self.m);
        let out_grad = |j: FastOut| ctx.out_grad(j.at());
        // ∂L/∂prior_t: from the decoder, plus from step t+1's update unless t+1 starts a
        // window (truncated back-propagation).
        let cut = t + 1 == self.steps || (self.truncate > 0 && (t + 1) % self.truncate == 0);
        if cut {
            sc.tot_m.fill(T::zero());
            sc.tot_c.fill(T::zero());
        } else {
            sc.tot_m.copy_from_slice(&sc.carry_m);
            sc.tot_c.copy_from_slice(&sc.carry_c);
        }
        if let Some(gr) = &out_grad(FastOut::PriorMean) {
            add_into(&mut sc.tot_m, &gr.as_slice()[t * n2..(t + 1) * n2]);
        }
        if let Some(gr) = &out_grad(FastOut::PriorCov) {
            add_into(&mut sc.tot_c, &gr.as_slice()[t * n3..(t + 1) * n3]);
        }
        if !self.memory {
            // The prior was projected to σs = 0 after the predict.
            diagonal_projection_backward(&mut sc.tot_c, self.m).map_err(op_err(OP))?;
        }
        sc.post_m.fill(T::zero());
        sc.post_c.fill(T::zero());
        if let Some(gr) = &out_grad(FastOut::PostMean) {
            add_into(&mut sc.post_m, &gr.as_slice()[t * n2..(t + 1) * n2]);
        }
        if let Some(gr) = &out_grad(FastOut::PostCov) {
            add_into(&mut sc.post_c, &gr.as_slice()[t * n3..(t + 1) * n3]);
        }
        g.all_gm[t * n2..(t + 1) * n2].copy_from_slice(&sc.tot_m);
        g.all_gc[t * n3..(t + 1) * n3].copy_from_slice(&sc.tot_c);
        Ok(())
    }

    /// Inverts the task term `C·task`, `fact(C, Σtask)` of step `t`'s predict into ∂L/∂task of
    /// window `⌊t/H⌋`. The term is linear in the prior's gradient and constant over the window:
    /// the gradient is summed over the window, one backward product per window (at its first
    /// step, which the reverse loop reaches last).
    fn task_term_backward<T: Real>(
        &self,
        t: usize,
        cm: &FactorizedTransition<T>,
        g: &mut FastGrads<T>,
        sc: &mut FastScratch<T>,
    ) -> mts3_nn::Result<()> {
        let err = op_err(OP);
        let (m, k) = (self.m, t / self.window);
        let (n2, n3) = (self.batch * 2 * m, self.batch * 3 * m);
        add_into(&mut sc.win_gm, &sc.tot_m);
        add_into(&mut sc.win_gc, &sc.tot_c);
        if t % self.window != 0 {
            return Ok(());
        }
        task_term_backward_input(
            cm,
            BeliefRef::new(&sc.win_gm, &sc.win_gc, m).map_err(&err)?,
            BeliefMut::new(
                &mut g.task_m[k * n2..(k + 1) * n2],
                &mut g.task_c[k * n3..(k + 1) * n3],
                m,
            )
            .map_err(&err)?,
        )
        .map_err(&err)?;
        g.win_all_gm[k * n2..(k + 1) * n2].copy_from_slice(&sc.win_gm);
        g.win_all_gc[k * n3..(k + 1) * n3].copy_from_slice(&sc.win_gc);
        sc.win_gm.fill(T::zero());
        sc.win_gc.fill(T::zero());
        Ok(())
    }

    /// Inverts step `t`'s predict (the part that reaches its inputs, not `A`): from ∂L/∂prior
    /// into ∂L/∂posterior_t, ∂L/∂b(a_t) and ∂L/∂q.
    fn predict_backward<T: Real>(
        &self,
        t: usize,
        a: &FactorizedTransition<T>,
        g: &mut FastGrads<T>,
        sc: &mut FastScratch<T>,
    ) -> mts3_nn::Result<()> {
        let err = op_err(OP);
        let n2 = self.batch * 2 * self.m;
        fast_predict_backward_input(
            a,
            BeliefRef::new(&sc.tot_m, &sc.tot_c, self.m).map_err(&err)?,
            BeliefMut::new(&mut sc.post_m, &mut sc.post_c, self.m).map_err(&err)?,
            &mut g.ctl[t * n2..(t + 1) * n2],
            &mut g.q,
        )
        .map_err(&err)
    }

    /// Inverts step `t`'s observation update: from ∂L/∂posterior_t into ∂L/∂w_t, ∂L/∂r_t and
    /// the carry ∂L/∂ of the prior it read.
    fn update_backward<T: Real>(
        &self,
        ctx: &BackwardCtx<'_, T>,
        t: usize,
        g: &mut FastGrads<T>,
        sc: &mut FastScratch<T>,
    ) -> mts3_nn::Result<()> {
        let err = op_err(OP);
        let (b, m) = (self.batch, self.m);
        let (n1, n2, n3) = (b * self.obs_width(), b * 2 * m, b * 3 * m);
        let (w, r) = (ctx.input(FastIn::W.at()), ctx.input(FastIn::R.at()));
        let (pm, pc) = (
            ctx.output(FastOut::PriorMean.at()),
            ctx.output(FastOut::PriorCov.at()),
        );
        let prior_in = if t == 0 {
            sc.init.view()
        } else {
            BeliefRef::new(
                &pm.as_slice()[(t - 1) * n2..t * n2],
                &pc.as_slice()[(t - 1) * n3..t * n3],
                m,
            )
            .map_err(&err)?
        };
        sc.carry_m.fill(T::zero());
        sc.carry_c.fill(T::zero());
        let update_backward = if self.memory {
            observation_update_backward
        } else {
            diagonal_observation_update_backward
        };
        update_backward(
            prior_in,
            &w.as_slice()[t * n1..(t + 1) * n1],
            &r.as_slice()[t * n1..(t + 1) * n1],
            Some(&self.observed[t * b..(t + 1) * b]),
            BeliefRef::new(&sc.post_m, &sc.post_c, m).map_err(&err)?,
            BeliefMut::new(&mut sc.carry_m, &mut sc.carry_c, m).map_err(&err)?,
            &mut g.w[t * n1..(t + 1) * n1],
            &mut g.r[t * n1..(t + 1) * n1],
        )
        .map_err(&err)
    }

    /// The parameter gradients after the loop, one product each over all rows: `∂L/∂A` from the
    /// posteriors and ∂L/∂prior of every step, `∂L/∂C` from the task beliefs and ∂L/∂prior
    /// summed per window; then writes every input's gradient.
    fn write_input_grads<T: Real>(
        &self,
        ctx: &BackwardCtx<'_, T>,
        a: &FactorizedTransition<T>,
        cm: Option<&FactorizedTransition<T>>,
        g: &mut FastGrads<T>,
        grads: &mut InGrads<'_, T>,
    ) -> mts3_nn::Result<()> {
        let err = op_err(OP);
        let m = self.m;
        let (qm, qc) = (
            ctx.output(FastOut::PostMean.at()),
            ctx.output(FastOut::PostCov.at()),
        );
        // Step t's predict read the posterior of step t: the rows line up.
        fast_predict_backward_params(
            a,
            BeliefRef::new(qm.as_slice(), qc.as_slice(), m).map_err(&err)?,
            BeliefRef::new(&g.all_gm, &g.all_gc, m).map_err(&err)?,
            &mut g.a,
        )
        .map_err(&err)?;
        let ga = g.a.finish(a).map_err(&err)?;
        add_input_grads(
            grads,
            &[
                (FastIn::W.at(), &g.w[..]),
                (FastIn::R.at(), &g.r[..]),
                (FastIn::Control.at(), &g.ctl[..]),
                (FastIn::A.at(), ga),
                (FastIn::Q.at(), &g.q[..]),
            ],
        );
        if let Some(cm) = cm {
            let (n2, n3) = (self.batch * 2 * m, self.batch * 3 * m);
            let n_task = g.n_task;
            // Windows the loop did not reach (none when H divides T) keep a zero gradient.
            let (tm, tc) = (
                ctx.input(FastIn::TaskMean.at()).as_slice(),
                ctx.input(FastIn::TaskCov.at()).as_slice(),
            );
            task_term_backward_params(
                cm,
                BeliefRef::new(&tm[..n_task * n2], &tc[..n_task * n3], m).map_err(&err)?,
                BeliefRef::new(&g.win_all_gm, &g.win_all_gc, m).map_err(&err)?,
                &mut g.c,
            )
            .map_err(&err)?;
            let gcm = g.c.finish(cm).map_err(&err)?;
            add_input_grads(
                grads,
                &[
                    (FastIn::TaskMean.at(), &g.task_m[..]),
                    (FastIn::TaskCov.at(), &g.task_c[..]),
                    (FastIn::C.at(), gcm),
                ],
            );
        }
        Ok(())
    }
}

impl<T: Real> CustomOp<T> for FastFilter {
    fn name(&self) -> &'static str {
        OP
    }

    fn arity(&self) -> usize {
        FastIn::count(self.has_task)
    }

    fn forward(&self, ins: &Inputs<'_, T>, out: &mut Outputs<'_, T>) -> mts3_nn::Result<()> {
        self.check(ins)?;
        let err = op_err(OP);
        let (b, m, steps) = (self.batch, self.m, self.steps);
        let get = |i: FastIn| ins.get(i.at());
        let (w, r, ctl, q) = (
            get(FastIn::W),
            get(FastIn::R),
            get(FastIn::Control),
            get(FastIn::Q),
        );
        let (a, cm) = self.transitions(get).map_err(&err)?;
        let init = Belief::isotropic(
            b,
            m,
            T::zero(),
            T::from_f64(self.init.0),
            T::from_f64(self.init.1),
        )
        .map_err(&err)?;
        // Every element is written below: each step's predict writes its prior in full, and
        // the observation update writes the posterior of every row (the prior where missing).
        for o in FastOut::ALL {
            out.alloc_uninit(steps * b, o.cols(m));
        }
        let (outs, _) = out.buffers();
        let [pm, pc, qm, qc] = outs else {
            unreachable!("four outputs were allocated")
        };
        let (pm, pc, qm, qc) = (
            pm.as_mut_slice(),
            pc.as_mut_slice(),
            qm.as_mut_slice(),
            qc.as_mut_slice(),
        );
        let (n1, n2, n3) = (b * self.obs_width(), b * 2 * m, b * 3 * m);
        let mut term = TaskTerm::zeros(BeliefShape { batch: b, m });
        for t in 0..steps {
            let (done_m, rest_m) = pm.split_at_mut(t * n2);
            let (done_c, rest_c) = pc.split_at_mut(t * n3);
            let prior_in = if t == 0 {
                init.view()
            } else {
                BeliefRef::new(&done_m[(t - 1) * n2..], &done_c[(t - 1) * n3..], m).map_err(&err)?
            };
            let post = BeliefMut::new(
                &mut qm[t * n2..(t + 1) * n2],
                &mut qc[t * n3..(t + 1) * n3],
                m,
            )
            .map_err(&err)?;
            let update = if self.memory {
                observation_update
            } else {
                diagonal_observation_update
            };
            update(
                prior_in,
                &w.as_slice()[t * n1..(t + 1) * n1],
                &r.as_slice()[t * n1..(t + 1) * n1],
                Some(&self.observed[t * b..(t + 1) * b]),
                post,
            )
            .map_err(&err)?;
            let post = BeliefRef::new(&qm[t * n2..(t + 1) * n2], &qc[t * n3..(t + 1) * n3], m)
                .map_err(&err)?;
            let k = t / self.window;
            // C·task and fact(C, Σtask) are constant over a window: once per window.
            if let Some(cm) = &cm
                && t % self.window == 0
            {
                let task = BeliefRef::new(
                    &get(FastIn::TaskMean).as_slice()[k * n2..(k + 1) * n2],
                    &get(FastIn::TaskCov).as_slice()[k * n3..(k + 1) * n3],
                    m,
                )
                .map_err(&err)?;
                term.compute(cm, task).map_err(&err)?;
            }
            let prior = BeliefMut::new(&mut rest_m[..n2], &mut rest_c[..n3], m).map_err(&err)?;
            fast_predict(
                post,
                &ctl.as_slice()[t * n2..(t + 1) * n2],
                cm.is_some().then_some(&term),
                q.as_slice(),
                &a,
                prior,
            )
            .map_err(&err)?;
            if !self.memory {
                diagonal_projection(&mut rest_c[..n3], m).map_err(&err)?;
            }
            // An overflowed belief poisons every later step: stop at the first, where the
            // model can still say which step it was.
            self.divergence.check(
                OP,
                t,
                &[(&rest_m[..n2], 2 * m), (&qm[t * n2..(t + 1) * n2], 2 * m)],
                &[(&rest_c[..n3], 3 * m), (&qc[t * n3..(t + 1) * n3], 3 * m)],
            )?;
        }
        Ok(())
    }

    /// The reverse time loop (docs/math.md (M23) inverted): per step `t` (last first), seed the
    /// adjoints, invert the task term and the predict, then the observation update; the
    /// parameter gradients are one product each after the loop.
    fn backward(
        &self,
        ctx: &BackwardCtx<'_, T>,
        grads: &mut InGrads<'_, T>,
        ws: &mut Pool<T>,
    ) -> mts3_nn::Result<()> {
        let err = op_err(OP);
        let (a, cm) = self
            .transitions(|i: FastIn| ctx.input(i.at()))
            .map_err(&err)?;
        let n_task = if self.has_task {
            ctx.input(FastIn::TaskMean.at()).rows() / self.batch
        } else {
            0
        };
        let (mut g, mut sc) = self.backward_buffers(n_task, ws)?;
        for t in (0..self.steps).rev() {
            self.seed_step_adjoints(ctx, t, &mut g, &mut sc)?;
            if let Some(cm) = &cm {
                self.task_term_backward(t, cm, &mut g, &mut sc)?;
            }
            self.predict_backward(t, &a, &mut g, &mut sc)?;
            self.update_backward(ctx, t, &mut g, &mut sc)?;
        }
        self.write_input_grads(ctx, &a, cm.as_ref(), &mut g, grads)?;
        for v in [
            g.w,
            g.r,
            g.ctl,
            g.task_m,
            g.task_c,
            g.all_gm,
            g.all_gc,
            g.win_all_gm,
            g.win_all_gc,
        ] {
            ws.give(v);
        }
        Ok(())
    }
}
