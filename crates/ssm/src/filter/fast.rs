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

    fn backward(
        &self,
        ctx: &BackwardCtx<'_, T>,
        grads: &mut InGrads<'_, T>,
        ws: &mut Pool<T>,
    ) -> mts3_nn::Result<()> {
        let err = op_err(OP);
        let (b, m, steps) = (self.batch, self.m, self.steps);
        let (n1, n2, n3) = (b * self.obs_width(), b * 2 * m, b * 3 * m);
        let input = |i: FastIn| ctx.input(i.at());
        let output = |j: FastOut| ctx.output(j.at());
        let out_grad = |j: FastOut| ctx.out_grad(j.at());
        let (w, r) = (input(FastIn::W), input(FastIn::R));
        let (a, cm) = self.transitions(input).map_err(&err)?;
        let init = Belief::isotropic(
            b,
            m,
            T::zero(),
            T::from_f64(self.init.0),
            T::from_f64(self.init.1),
        )
        .map_err(&err)?;
        let (pm, pc, qm, qc) = (
            output(FastOut::PriorMean),
            output(FastOut::PriorCov),
            output(FastOut::PostMean),
            output(FastOut::PostCov),
        );
        let (gpm, gpc, gqm, gqc) = (
            out_grad(FastOut::PriorMean),
            out_grad(FastOut::PriorCov),
            out_grad(FastOut::PostMean),
            out_grad(FastOut::PostCov),
        );
        let n_task = if self.has_task {
            input(FastIn::TaskMean).rows() / b
        } else {
            0
        };
        // Gradient accumulators, allocated once per backward pass.
        let mut gw = ws.take_zeroed(steps * n1);
        let mut gr = ws.take_zeroed(steps * n1);
        let mut gctl = ws.take_zeroed(steps * n2);
        let mut gq = vec![T::zero(); 2 * m];
        let mut gtm = ws.take_zeroed(n_task * n2);
        let mut gtc = ws.take_zeroed(n_task * n3);
        // ∂L/∂prior of every step and the summed one of every window: `∂L/∂A` and `∂L/∂C` are
        // then one product each over all rows after the loop, not an outer product per step
        // (with the few rows of a micro-batch, those dominated the filter's backward).
        let mut all_gm = ws.take(steps * n2);
        let mut all_gc = ws.take(steps * n3);
        let mut win_all_gm = ws.take_zeroed(n_task * n2);
        let mut win_all_gc = ws.take_zeroed(n_task * n3);
        let mut ga = TransitionGrad::zeros(m);
        let mut gc = TransitionGrad::zeros(m);
        let (mut tot_m, mut tot_c) = (vec![T::zero(); n2], vec![T::zero(); n3]);
        let (mut post_m, mut post_c) = (vec![T::zero(); n2], vec![T::zero(); n3]);
        let (mut carry_m, mut carry_c) = (vec![T::zero(); n2], vec![T::zero(); n3]);
        let (mut win_gm, mut win_gc) = (vec![T::zero(); n2], vec![T::zero(); n3]);
        for t in (0..steps).rev() {
            // ∂L/∂prior_t: from the decoder, plus from step t+1's update unless t+1 starts a
            // window (truncated back-propagation).
            let cut = t + 1 == steps || (self.truncate > 0 && (t + 1) % self.truncate == 0);
            if cut {
                tot_m.fill(T::zero());
                tot_c.fill(T::zero());
            } else {
                tot_m.copy_from_slice(&carry_m);
                tot_c.copy_from_slice(&carry_c);
            }
            if let Some(g) = &gpm {
                add_into(&mut tot_m, &g.as_slice()[t * n2..(t + 1) * n2]);
            }
            if let Some(g) = &gpc {
                add_into(&mut tot_c, &g.as_slice()[t * n3..(t + 1) * n3]);
            }
            if !self.memory {
                // The prior was projected to σs = 0 after the predict.
                diagonal_projection_backward(&mut tot_c, m).map_err(&err)?;
            }
            post_m.fill(T::zero());
            post_c.fill(T::zero());
            if let Some(g) = &gqm {
                add_into(&mut post_m, &g.as_slice()[t * n2..(t + 1) * n2]);
            }
            if let Some(g) = &gqc {
                add_into(&mut post_c, &g.as_slice()[t * n3..(t + 1) * n3]);
            }
            all_gm[t * n2..(t + 1) * n2].copy_from_slice(&tot_m);
            all_gc[t * n3..(t + 1) * n3].copy_from_slice(&tot_c);
            let k = t / self.window;
            // The task term is linear in the prior's gradient and constant over the window:
            // sum the gradient over the window, one backward product per window.
            if let Some(cm) = &cm {
                add_into(&mut win_gm, &tot_m);
                add_into(&mut win_gc, &tot_c);
                if t % self.window == 0 {
                    task_term_backward_input(
                        cm,
                        BeliefRef::new(&win_gm, &win_gc, m).map_err(&err)?,
                        BeliefMut::new(
                            &mut gtm[k * n2..(k + 1) * n2],
                            &mut gtc[k * n3..(k + 1) * n3],
                            m,
                        )
                        .map_err(&err)?,
                    )
                    .map_err(&err)?;
                    win_all_gm[k * n2..(k + 1) * n2].copy_from_slice(&win_gm);
                    win_all_gc[k * n3..(k + 1) * n3].copy_from_slice(&win_gc);
                    win_gm.fill(T::zero());
                    win_gc.fill(T::zero());
                }
            }
            fast_predict_backward_input(
                &a,
                BeliefRef::new(&tot_m, &tot_c, m).map_err(&err)?,
                BeliefMut::new(&mut post_m, &mut post_c, m).map_err(&err)?,
                &mut gctl[t * n2..(t + 1) * n2],
                &mut gq,
            )
            .map_err(&err)?;
            let prior_in = if t == 0 {
                init.view()
            } else {
                BeliefRef::new(
                    &pm.as_slice()[(t - 1) * n2..t * n2],
                    &pc.as_slice()[(t - 1) * n3..t * n3],
                    m,
                )
                .map_err(&err)?
            };
            carry_m.fill(T::zero());
            carry_c.fill(T::zero());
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
                BeliefRef::new(&post_m, &post_c, m).map_err(&err)?,
                BeliefMut::new(&mut carry_m, &mut carry_c, m).map_err(&err)?,
                &mut gw[t * n1..(t + 1) * n1],
                &mut gr[t * n1..(t + 1) * n1],
            )
            .map_err(&err)?;
        }
        // Step t's predict read the posterior of step t: the rows line up.
        fast_predict_backward_params(
            &a,
            BeliefRef::new(qm.as_slice(), qc.as_slice(), m).map_err(&err)?,
            BeliefRef::new(&all_gm, &all_gc, m).map_err(&err)?,
            &mut ga,
        )
        .map_err(&err)?;
        let ga = ga.finish(&a).map_err(&err)?;
        add_input_grads(
            grads,
            &[
                (FastIn::W.at(), &gw[..]),
                (FastIn::R.at(), &gr[..]),
                (FastIn::Control.at(), &gctl[..]),
                (FastIn::A.at(), ga),
                (FastIn::Q.at(), &gq[..]),
            ],
        );
        if let Some(cm) = &cm {
            // Windows the loop did not reach (none when H divides T) keep a zero gradient.
            let (tm, tc) = (
                input(FastIn::TaskMean).as_slice(),
                input(FastIn::TaskCov).as_slice(),
            );
            task_term_backward_params(
                cm,
                BeliefRef::new(&tm[..n_task * n2], &tc[..n_task * n3], m).map_err(&err)?,
                BeliefRef::new(&win_all_gm, &win_all_gc, m).map_err(&err)?,
                &mut gc,
            )
            .map_err(&err)?;
            let gcm = gc.finish(cm).map_err(&err)?;
            add_input_grads(
                grads,
                &[
                    (FastIn::TaskMean.at(), &gtm[..]),
                    (FastIn::TaskCov.at(), &gtc[..]),
                    (FastIn::C.at(), gcm),
                ],
            );
        }
        for v in [
            gw, gr, gctl, gtm, gtc, all_gm, all_gc, win_all_gm, win_all_gc,
        ] {
            ws.give(v);
        }
        Ok(())
    }
}
