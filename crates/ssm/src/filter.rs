//! The recurrences of MTS3 as fused tape operations: the whole fast-scale filter of a sequence
//! ([`FastFilter`], SPEC §3) and the whole slow-scale filter of one level ([`SlowFilter`],
//! SPEC §4–5), each one [`CustomOp`] with a hand-written backward built from `mts3-belief`'s
//! adjoints.
//!
//! Fusing the recurrence into one operation keeps the tape small (a few dozen nodes per training
//! step instead of thousands), lets the backward run the reverse recurrence with preallocated
//! buffers (no allocation per time step), and computes each transition's propagation matrix
//! `W(M)` once per sequence.
//!
//! Layout: every per-step tensor is time-major, `T·B × width` with row `t·B + b`, so that step
//! `t` of the whole batch is one contiguous `B × width` block and the encoders and decoders run as
//! one product over all steps, outside the recurrence.

use faer::Accum;
use mts3_belief::{
    Belief, BeliefMut, BeliefRef, DiagMut, DiagRef, FactorizedTransition, TransitionGrad,
    bayesian_aggregation, bayesian_aggregation_backward, observation_update,
    observation_update_backward, set_update, set_update_backward,
};
use mts3_nn::{BackwardCtx, CustomOp, InGrads, Inputs, NnError, Outputs, Pool};

use crate::scalar::{Scalar, c};

fn op_err(op: &'static str) -> impl Fn(mts3_belief::BeliefError) -> NnError {
    move |e| NnError::CustomOp {
        op,
        detail: e.to_string(),
    }
}

fn add_into<T: Scalar>(dst: &mut [T], src: &[T]) {
    for (d, s) in dst.iter_mut().zip(src) {
        *d += *s;
    }
}

/// Adds each accumulated gradient into the tape's buffer of the input it belongs to, where that
/// input needs one.
fn add_input_grads<T: Scalar>(grads: &mut InGrads<'_, T>, pairs: &[(usize, &[T])]) {
    for &(i, g) in pairs {
        if let Some(dst) = grads.get_mut(i) {
            add_into(dst, g);
        }
    }
}

fn check_shape<T: Scalar>(
    op: &'static str,
    what: &str,
    t: &mts3_nn::TensorRef<'_, T>,
    rows: usize,
    cols: usize,
) -> mts3_nn::Result<()> {
    if t.shape() != (rows, cols) {
        return Err(NnError::Shape {
            op,
            detail: format!("{what}: expected {rows}×{cols}, got {:?}", t.shape()),
        });
    }
    Ok(())
}

/// `prior = A·post + b (+ C·task)`, `Σ = fact(A, Σpost) (+ fact(C, Σtask)) + diag(q)`; the
/// no-task form is the one-level (RKN) model. `task` is the window's task term
/// `(C·task mean, fact(C, Σtask))`, computed once per window by the caller: it does not change
/// within a window.
fn predict<T: Scalar>(
    post: BeliefRef<'_, T>,
    control: &[T],
    task: Option<(&[T], &[T])>,
    noise: &[T],
    a: &FactorizedTransition<T>,
    prior: BeliefMut<'_, T>,
) -> mts3_belief::Result<()> {
    let m = a.m();
    prior.mean.copy_from_slice(control);
    a.forward_mean(post.mean, prior.mean, Accum::Add)?;
    a.forward_cov(post.cov, prior.cov, Accum::Replace)?;
    if let Some((task_mean, task_cov)) = task {
        add_into(prior.mean, task_mean);
        add_into(prior.cov, task_cov);
    }
    for row in prior.cov.chunks_exact_mut(3 * m) {
        add_into(&mut row[..2 * m], noise);
    }
    Ok(())
}

/// Backward of [`predict`] without its task term (the caller back-propagates that once per
/// window from the window's summed prior gradient) and without `∂L/∂A` (the caller accumulates
/// it over all steps at once from the stored prior gradients); adds into every gradient.
fn predict_backward<T: Scalar>(
    a: &FactorizedTransition<T>,
    grad_prior: BeliefRef<'_, T>,
    grad_post: BeliefMut<'_, T>,
    grad_control: &mut [T],
    grad_noise: &mut [T],
) -> mts3_belief::Result<()> {
    let m = a.m();
    add_into(grad_control, grad_prior.mean);
    a.backward_mean_input(grad_prior.mean, grad_post.mean)?;
    a.backward_cov_input(grad_prior.cov, grad_post.cov)?;
    for row in grad_prior.cov.chunks_exact(3 * m) {
        add_into(grad_noise, &row[..2 * m]);
    }
    Ok(())
}

/// The fast time-scale filter over a whole sequence (SPEC §3): per step `t`, the observation
/// update with `(w_t, r_t)` where observed, then the task-conditional predict with the control
/// term `b(a_t)` and the task belief of window `⌊t/H⌋`. The prediction is the prior of step
/// `t + 1` and is what the decoder reads for target `t`.
///
/// Inputs: `w`, `r` (`T·B × m`), `b` (`T·B × 2m`), `A` (`2m × 2m`), `q` (`1 × 2m`, process noise
/// after its positivity transform) and, with a task, the task beliefs per window `task_mean`
/// (`K·B × 2m`), `task_cov` (`K·B × 3m`) and `C` (`2m × 2m`).
/// Outputs: the priors `prior_mean` (`T·B × 2m`), `prior_cov` (`T·B × 3m`) and posteriors
/// `post_mean`, `post_cov` of every step.
///
/// Truncated back-propagation (SPEC §3): the gradient reaching the prior of a window's first step
/// from that step's update is not passed on to the previous window's last predict; the previous
/// window still receives gradients through its own outputs and through the slow scale.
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
}

impl FastFilter {
    fn check<T: Scalar>(&self, ins: &Inputs<'_, T>) -> mts3_nn::Result<()> {
        const OP: &str = "fast filter";
        let (tb, m) = (self.steps * self.batch, self.m);
        let want = if self.has_task { 8 } else { 5 };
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
        check_shape(OP, "w", &ins.get(0), tb, m)?;
        check_shape(OP, "r", &ins.get(1), tb, m)?;
        check_shape(OP, "control", &ins.get(2), tb, 2 * m)?;
        check_shape(OP, "A", &ins.get(3), 2 * m, 2 * m)?;
        check_shape(OP, "Q", &ins.get(4), 1, 2 * m)?;
        if self.has_task {
            let kb = self.steps.div_ceil(self.window) * self.batch;
            check_shape(OP, "task mean", &ins.get(5), kb, 2 * m)?;
            check_shape(OP, "task cov", &ins.get(6), kb, 3 * m)?;
            check_shape(OP, "C", &ins.get(7), 2 * m, 2 * m)?;
        }
        Ok(())
    }
}

impl<T: Scalar> CustomOp<T> for FastFilter {
    fn name(&self) -> &'static str {
        "fast filter"
    }

    fn forward(&self, ins: &Inputs<'_, T>, out: &mut Outputs<'_, T>) -> mts3_nn::Result<()> {
        self.check(ins)?;
        let err = op_err("fast filter");
        let (b, m, steps) = (self.batch, self.m, self.steps);
        let (w, r, ctl, q) = (ins.get(0), ins.get(1), ins.get(2), ins.get(4));
        let a = FactorizedTransition::new(ins.get(3).as_slice(), m).map_err(&err)?;
        let cm = if self.has_task {
            Some(FactorizedTransition::new(ins.get(7).as_slice(), m).map_err(&err)?)
        } else {
            None
        };
        let init =
            Belief::isotropic(b, m, T::zero(), c(self.init.0), c(self.init.1)).map_err(&err)?;
        // Every element is written below: each step's predict writes its prior in full, and
        // the observation update writes the posterior of every row (the prior where missing).
        for cols in [2 * m, 3 * m, 2 * m, 3 * m] {
            out.alloc_uninit(steps * b, cols);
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
        let (n2, n3) = (b * 2 * m, b * 3 * m);
        let (mut task_pm, mut task_pc) = (vec![T::zero(); n2], vec![T::zero(); n3]);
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
            observation_update(
                prior_in,
                &w.as_slice()[t * b * m..(t + 1) * b * m],
                &r.as_slice()[t * b * m..(t + 1) * b * m],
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
                cm.forward_mean(
                    &ins.get(5).as_slice()[k * n2..(k + 1) * n2],
                    &mut task_pm,
                    Accum::Replace,
                )
                .map_err(&err)?;
                cm.forward_cov(
                    &ins.get(6).as_slice()[k * n3..(k + 1) * n3],
                    &mut task_pc,
                    Accum::Replace,
                )
                .map_err(&err)?;
            }
            let prior = BeliefMut::new(&mut rest_m[..n2], &mut rest_c[..n3], m).map_err(&err)?;
            predict(
                post,
                &ctl.as_slice()[t * n2..(t + 1) * n2],
                cm.is_some().then_some((&task_pm[..], &task_pc[..])),
                q.as_slice(),
                &a,
                prior,
            )
            .map_err(&err)?;
        }
        Ok(())
    }

    fn backward(
        &self,
        ctx: &BackwardCtx<'_, T>,
        grads: &mut InGrads<'_, T>,
        ws: &mut Pool<T>,
    ) -> mts3_nn::Result<()> {
        let err = op_err("fast filter");
        let (b, m, steps) = (self.batch, self.m, self.steps);
        let (n1, n2, n3) = (b * m, b * 2 * m, b * 3 * m);
        let (w, r) = (ctx.input(0), ctx.input(1));
        let a = FactorizedTransition::new(ctx.input(3).as_slice(), m).map_err(&err)?;
        let cm = if self.has_task {
            Some(FactorizedTransition::new(ctx.input(7).as_slice(), m).map_err(&err)?)
        } else {
            None
        };
        let init =
            Belief::isotropic(b, m, T::zero(), c(self.init.0), c(self.init.1)).map_err(&err)?;
        let (pm, pc, qm, qc) = (ctx.output(0), ctx.output(1), ctx.output(2), ctx.output(3));
        let (gpm, gpc, gqm, gqc) = (
            ctx.out_grad(0),
            ctx.out_grad(1),
            ctx.out_grad(2),
            ctx.out_grad(3),
        );
        let n_task = if self.has_task {
            ctx.input(5).rows() / b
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
            // the task term is linear in the prior's gradient and constant over the
            // window: sum the gradient over the window, one backward product per window.
            if let Some(cm) = &cm {
                add_into(&mut win_gm, &tot_m);
                add_into(&mut win_gc, &tot_c);
                if t % self.window == 0 {
                    cm.backward_mean_input(&win_gm, &mut gtm[k * n2..(k + 1) * n2])
                        .map_err(&err)?;
                    cm.backward_cov_input(&win_gc, &mut gtc[k * n3..(k + 1) * n3])
                        .map_err(&err)?;
                    win_all_gm[k * n2..(k + 1) * n2].copy_from_slice(&win_gm);
                    win_all_gc[k * n3..(k + 1) * n3].copy_from_slice(&win_gc);
                    win_gm.fill(T::zero());
                    win_gc.fill(T::zero());
                }
            }
            predict_backward(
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
            observation_update_backward(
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
        ga.accumulate_mean(&a, qm.as_slice(), &all_gm)
            .map_err(&err)?;
        ga.accumulate_cov(&a, qc.as_slice(), &all_gc)
            .map_err(&err)?;
        let ga = ga.finish(&a).map_err(&err)?;
        add_input_grads(
            grads,
            &[
                (0, &gw[..]),
                (1, &gr[..]),
                (2, &gctl[..]),
                (3, ga),
                (4, &gq[..]),
            ],
        );
        if let Some(cm) = &cm {
            // Windows the loop did not reach (none when H divides T) keep a zero gradient.
            let (tm, tc) = (ctx.input(5).as_slice(), ctx.input(6).as_slice());
            gc.accumulate_mean(cm, &tm[..n_task * n2], &win_all_gm)
                .map_err(&err)?;
            gc.accumulate_cov(cm, &tc[..n_task * n3], &win_all_gc)
                .map_err(&err)?;
            let gcm = gc.finish(cm).map_err(&err)?;
            add_input_grads(grads, &[(5, &gtm[..]), (6, &gtc[..]), (7, gcm)]);
        }
        for v in [
            gw, gr, gctl, gtm, gtc, all_gm, all_gc, win_all_gm, win_all_gc,
        ] {
            ws.give(v);
        }
        Ok(())
    }
}

/// The slow time-scale filter of one level over a whole sequence (SPEC §4–5): per window `k` of
/// `H` steps, the task update (set update) with the abstract observations `(β, ν)` of the
/// window's observed steps, then, for the next window, the abstract action (Bayesian aggregation
/// of `(α, ρ)` over the next window's actions from the prior `N(0, 1)`) and the task predict
/// `X·l + Y·α (+ C·upper)`.
///
/// Inputs: `β`, `ν` (`T·B × m`), `α`, `ρ` (`T·B × 2m`), `X`, `Y` (`2m × 2m`), `S` (`1 × 2m`) and,
/// below the top level, the upper level's task beliefs per upper window (`K'·B × 2m`,
/// `K'·B × 3m`) and `C` (`2m × 2m`).
/// Outputs (`K·B` rows, `K = T/H`): task priors (mean, cov), task posteriors (mean, cov), and the
/// abstract actions (mean, variance; row `k` drives the transition into window `k`, row 0 is
/// the aggregation prior).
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
}

impl SlowFilter {
    fn windows(&self) -> usize {
        self.steps / self.window
    }

    fn check<T: Scalar>(&self, ins: &Inputs<'_, T>) -> mts3_nn::Result<()> {
        const OP: &str = "slow filter";
        let (tb, m) = (self.steps * self.batch, self.m);
        let want = if self.upper_window.is_some() { 10 } else { 7 };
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
        check_shape(OP, "beta", &ins.get(0), tb, m)?;
        check_shape(OP, "nu", &ins.get(1), tb, m)?;
        check_shape(OP, "alpha", &ins.get(2), tb, 2 * m)?;
        check_shape(OP, "rho", &ins.get(3), tb, 2 * m)?;
        check_shape(OP, "X", &ins.get(4), 2 * m, 2 * m)?;
        check_shape(OP, "Y", &ins.get(5), 2 * m, 2 * m)?;
        check_shape(OP, "S", &ins.get(6), 1, 2 * m)?;
        if let Some(u) = self.upper_window {
            let kb = self.steps / u * self.batch;
            check_shape(OP, "upper task mean", &ins.get(7), kb, 2 * m)?;
            check_shape(OP, "upper task cov", &ins.get(8), kb, 3 * m)?;
            check_shape(OP, "C", &ins.get(9), 2 * m, 2 * m)?;
        }
        Ok(())
    }

    /// Copies window `k` of a time-major `T·B × width` tensor into set layout `B × H × width`.
    fn gather<T: Scalar>(&self, src: &[T], width: usize, k: usize, dst: &mut [T]) {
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
    fn scatter_add<T: Scalar>(&self, src: &[T], width: usize, k: usize, dst: &mut [T]) {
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

impl<T: Scalar> CustomOp<T> for SlowFilter {
    fn name(&self) -> &'static str {
        "slow filter"
    }

    fn forward(&self, ins: &Inputs<'_, T>, out: &mut Outputs<'_, T>) -> mts3_nn::Result<()> {
        self.check(ins)?;
        let err = op_err("slow filter");
        let (b, m, h, nk) = (self.batch, self.m, self.window, self.windows());
        let (n2, n3) = (b * 2 * m, b * 3 * m);
        let x = FactorizedTransition::new(ins.get(4).as_slice(), m).map_err(&err)?;
        let y = FactorizedTransition::new(ins.get(5).as_slice(), m).map_err(&err)?;
        let cm = match self.upper_window {
            Some(_) => Some(FactorizedTransition::new(ins.get(9).as_slice(), m).map_err(&err)?),
            None => None,
        };
        let s_noise = ins.get(6);
        let init =
            Belief::isotropic(b, m, T::zero(), c(self.init.0), c(self.init.1)).map_err(&err)?;
        let act_prior_mean = vec![T::zero(); n2];
        let act_prior_var = vec![T::one(); n2];
        let zero_var = vec![T::zero(); n2];
        let mut set_obs = vec![T::zero(); b * h * m];
        let mut set_var = vec![T::zero(); b * h * m];
        let mut set_act = vec![T::zero(); b * h * 2 * m];
        let mut set_act_var = vec![T::zero(); b * h * 2 * m];
        let mut set_mask = vec![false; b * h];
        for cols in [2 * m, 3 * m, 2 * m, 3 * m, 2 * m, 2 * m] {
            out.alloc(nk * b, cols);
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
            self.gather(ins.get(0).as_slice(), m, k, &mut set_obs);
            self.gather(ins.get(1).as_slice(), m, k, &mut set_var);
            self.gather_mask(k, &mut set_mask);
            set_update(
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
            if k + 1 == nk {
                break;
            }
            self.gather(ins.get(2).as_slice(), 2 * m, k + 1, &mut set_act);
            self.gather(ins.get(3).as_slice(), 2 * m, k + 1, &mut set_act_var);
            let (am_k, av_k) = (
                &mut am[(k + 1) * n2..(k + 2) * n2],
                &mut av[(k + 1) * n2..(k + 2) * n2],
            );
            bayesian_aggregation(
                DiagRef::new(&act_prior_mean, &act_prior_var).map_err(&err)?,
                &set_act,
                &set_act_var,
                None,
                b,
                DiagMut::new(am_k, av_k).map_err(&err)?,
            )
            .map_err(&err)?;
            let post = BeliefRef::new(&qm[k * n2..(k + 1) * n2], &qc[k * n3..(k + 1) * n3], m)
                .map_err(&err)?;
            let (_, tail_m) = pm.split_at_mut((k + 1) * n2);
            let (_, tail_c) = pc.split_at_mut((k + 1) * n3);
            let (prior_m, prior_c) = (&mut tail_m[..n2], &mut tail_c[..n3]);
            let act_var: &[T] = if self.drop_action_covariance {
                &zero_var
            } else {
                &av[(k + 1) * n2..(k + 2) * n2]
            };
            // X·l + Y·μα, fact(X, Σ) + fact(Y, diag σα) + diag(S).
            prior_m.fill(T::zero());
            x.forward_mean(post.mean, prior_m, Accum::Add)
                .map_err(&err)?;
            y.forward_mean(&am[(k + 1) * n2..(k + 2) * n2], prior_m, Accum::Add)
                .map_err(&err)?;
            x.forward_cov(post.cov, prior_c, Accum::Replace)
                .map_err(&err)?;
            y.forward_diag_cov(act_var, prior_c, Accum::Add)
                .map_err(&err)?;
            if let Some(cm) = &cm {
                let ku = self.upper_index(k);
                cm.forward_mean(
                    &ins.get(7).as_slice()[ku * n2..(ku + 1) * n2],
                    prior_m,
                    Accum::Add,
                )
                .map_err(&err)?;
                cm.forward_cov(
                    &ins.get(8).as_slice()[ku * n3..(ku + 1) * n3],
                    prior_c,
                    Accum::Add,
                )
                .map_err(&err)?;
            }
            for row in prior_c.chunks_exact_mut(3 * m) {
                add_into(&mut row[..2 * m], s_noise.as_slice());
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
        let err = op_err("slow filter");
        let (b, m, h, nk) = (self.batch, self.m, self.window, self.windows());
        let (n2, n3) = (b * 2 * m, b * 3 * m);
        let tb = self.steps * b;
        let x = FactorizedTransition::new(ctx.input(4).as_slice(), m).map_err(&err)?;
        let y = FactorizedTransition::new(ctx.input(5).as_slice(), m).map_err(&err)?;
        let cm = match self.upper_window {
            Some(_) => Some(FactorizedTransition::new(ctx.input(9).as_slice(), m).map_err(&err)?),
            None => None,
        };
        let n_up = if cm.is_some() {
            ctx.input(7).rows() / b
        } else {
            0
        };
        let (pm, pc, qm, qc, am, av) = (
            ctx.output(0),
            ctx.output(1),
            ctx.output(2),
            ctx.output(3),
            ctx.output(4),
            ctx.output(5),
        );
        let out_g: Vec<_> = (0..6).map(|j| ctx.out_grad(j)).collect();
        let act_prior_mean = vec![T::zero(); n2];
        let act_prior_var = vec![T::one(); n2];
        let zero_var = vec![T::zero(); n2];
        let mut g_beta = ws.take_zeroed(tb * m);
        let mut g_nu = ws.take_zeroed(tb * m);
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
        let mut set_obs = ws.take_zeroed(b * h * m);
        let mut set_var = ws.take_zeroed(b * h * m);
        let mut set_gobs = ws.take_zeroed(b * h * m);
        let mut set_gvar = ws.take_zeroed(b * h * m);
        let mut set_act = ws.take_zeroed(b * h * 2 * m);
        let mut set_act_var = ws.take_zeroed(b * h * 2 * m);
        let mut set_gact = ws.take_zeroed(b * h * 2 * m);
        let mut set_gact_var = ws.take_zeroed(b * h * 2 * m);
        let mut set_mask = vec![false; b * h];
        let (mut g_prior_next_m, mut g_prior_next_c) = (vec![T::zero(); n2], vec![T::zero(); n3]);
        let (mut g_post_m, mut g_post_c) = (vec![T::zero(); n2], vec![T::zero(); n3]);
        let (mut g_act_m, mut g_act_v) = (vec![T::zero(); n2], vec![T::zero(); n2]);
        let mut g_zero_var = vec![T::zero(); n2];
        let (mut carry_m, mut carry_c) = (vec![T::zero(); n2], vec![T::zero(); n3]);
        let rows = |g: &Option<mts3_nn::TensorRef<'_, T>>, k: usize, n: usize, dst: &mut [T]| {
            if let Some(g) = g {
                add_into(dst, &g.as_slice()[k * n..(k + 1) * n]);
            }
        };
        for k in (0..nk).rev() {
            g_post_m.fill(T::zero());
            g_post_c.fill(T::zero());
            rows(&out_g[2], k, n2, &mut g_post_m);
            rows(&out_g[3], k, n3, &mut g_post_c);
            if k + 1 < nk {
                // ∂L/∂prior_{k+1}: its output gradient plus the carry from update k+1.
                g_prior_next_m.copy_from_slice(&carry_m);
                g_prior_next_c.copy_from_slice(&carry_c);
                rows(&out_g[0], k + 1, n2, &mut g_prior_next_m);
                rows(&out_g[1], k + 1, n3, &mut g_prior_next_c);
                g_act_m.fill(T::zero());
                g_act_v.fill(T::zero());
                rows(&out_g[4], k + 1, n2, &mut g_act_m);
                rows(&out_g[5], k + 1, n2, &mut g_act_v);
                let post_m = &qm.as_slice()[k * n2..(k + 1) * n2];
                let post_c = &qc.as_slice()[k * n3..(k + 1) * n3];
                let act_m = &am.as_slice()[(k + 1) * n2..(k + 2) * n2];
                x.backward_mean(post_m, &g_prior_next_m, &mut g_post_m, &mut gx)
                    .map_err(&err)?;
                x.backward_cov(post_c, &g_prior_next_c, &mut g_post_c, &mut gx)
                    .map_err(&err)?;
                y.backward_mean(act_m, &g_prior_next_m, &mut g_act_m, &mut gy)
                    .map_err(&err)?;
                if self.drop_action_covariance {
                    y.backward_diag_cov(&zero_var, &g_prior_next_c, &mut g_zero_var, &mut gy)
                        .map_err(&err)?;
                } else {
                    let act_v = &av.as_slice()[(k + 1) * n2..(k + 2) * n2];
                    y.backward_diag_cov(act_v, &g_prior_next_c, &mut g_act_v, &mut gy)
                        .map_err(&err)?;
                }
                if let Some(cm) = &cm {
                    let ku = self.upper_index(k);
                    cm.backward_mean(
                        &ctx.input(7).as_slice()[ku * n2..(ku + 1) * n2],
                        &g_prior_next_m,
                        &mut g_up_m[ku * n2..(ku + 1) * n2],
                        &mut gc,
                    )
                    .map_err(&err)?;
                    cm.backward_cov(
                        &ctx.input(8).as_slice()[ku * n3..(ku + 1) * n3],
                        &g_prior_next_c,
                        &mut g_up_c[ku * n3..(ku + 1) * n3],
                        &mut gc,
                    )
                    .map_err(&err)?;
                }
                for row in g_prior_next_c.chunks_exact(3 * m) {
                    add_into(&mut g_s, &row[..2 * m]);
                }
                // The abstract action of window k+1.
                self.gather(ctx.input(2).as_slice(), 2 * m, k + 1, &mut set_act);
                self.gather(ctx.input(3).as_slice(), 2 * m, k + 1, &mut set_act_var);
                set_gact.fill(T::zero());
                set_gact_var.fill(T::zero());
                let mut g_prior_unused = (vec![T::zero(); n2], vec![T::zero(); n2]);
                bayesian_aggregation_backward(
                    DiagRef::new(&act_prior_mean, &act_prior_var).map_err(&err)?,
                    &set_act,
                    &set_act_var,
                    None,
                    b,
                    DiagRef::new(&g_act_m, &g_act_v).map_err(&err)?,
                    DiagMut::new(&mut g_prior_unused.0, &mut g_prior_unused.1).map_err(&err)?,
                    &mut set_gact,
                    &mut set_gact_var,
                )
                .map_err(&err)?;
                self.scatter_add(&set_gact, 2 * m, k + 1, &mut g_alpha);
                self.scatter_add(&set_gact_var, 2 * m, k + 1, &mut g_rho);
            }
            // The task update of window k.
            self.gather(ctx.input(0).as_slice(), m, k, &mut set_obs);
            self.gather(ctx.input(1).as_slice(), m, k, &mut set_var);
            self.gather_mask(k, &mut set_mask);
            set_gobs.fill(T::zero());
            set_gvar.fill(T::zero());
            carry_m.fill(T::zero());
            carry_c.fill(T::zero());
            set_update_backward(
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
            self.scatter_add(&set_gobs, m, k, &mut g_beta);
            self.scatter_add(&set_gvar, m, k, &mut g_nu);
        }
        let gx = gx.finish(&x).map_err(&err)?.to_vec();
        let gy = gy.finish(&y).map_err(&err)?.to_vec();
        add_input_grads(
            grads,
            &[
                (0, &g_beta[..]),
                (1, &g_nu[..]),
                (2, &g_alpha[..]),
                (3, &g_rho[..]),
                (4, &gx[..]),
                (5, &gy[..]),
                (6, &g_s[..]),
            ],
        );
        if let Some(cm) = &cm {
            let gcm = gc.finish(cm).map_err(&err)?;
            add_input_grads(grads, &[(7, &g_up_m[..]), (8, &g_up_c[..]), (9, gcm)]);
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
