//! The whole RKN recurrence of a batch of sequences as one tape operation (Becker et al. 2019,
//! §3; its structure follows MTS3's `mts3_ssm::FastFilter`): per step the observation update,
//! the mixing weights `α = softmax(W μ⁺ + b)` of the posterior mean, and the locally linear
//! predict. Every Gaussian formula is an `mts3-belief` call; what is written here is the
//! softmax-of-a-linear-map coefficient net and the gradient bookkeeping.

use mts3_belief::{
    Belief, BeliefMut, BeliefRef, BeliefShape, FactorizedTransition, MixedGrads, MixedShape,
    TaskTerm, TransitionGrad, mixed_transition_predict, mixed_transition_predict_backward,
    observation_update, observation_update_backward, task_term_backward_input,
    task_term_backward_params,
};
use mts3_kernels::{Real, Trans, gemm};
use mts3_nn::{BackwardCtx, CustomOp, InGrads, Inputs, NnError, Outputs, Pool, TensorRef};

const OP: &str = "rkn filter";

/// Positions of the op's inputs; the optional task group (HiP-RSSM) comes last.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RknIn {
    /// Latent observations `w` (`T·B × m`).
    W,
    /// Their variances `r` (`T·B × m`).
    R,
    /// Control terms `b(a_t)` (`T·B × 2m`).
    Control,
    /// Basis transitions (`K × 4m²`, each `2m × 2m` row-major).
    Basis,
    /// Coefficient-net weight (`K × 2m`).
    CoefWeight,
    /// Coefficient-net bias (`1 × K`).
    CoefBias,
    /// Process noise `Q` after its positivity transform (`1 × 2m`).
    Q,
    /// Task belief means per window (`N_w·B × 2m`).
    TaskMean,
    /// Task belief covariances per window (`N_w·B × 3m`).
    TaskCov,
    /// Task coupling `C` (`2m × 2m`).
    C,
}

impl RknIn {
    const ALL: [Self; 10] = [
        Self::W,
        Self::R,
        Self::Control,
        Self::Basis,
        Self::CoefWeight,
        Self::CoefBias,
        Self::Q,
        Self::TaskMean,
        Self::TaskCov,
        Self::C,
    ];
    /// Tape position.
    pub fn at(self) -> usize {
        self as usize
    }
    fn is_task(self) -> bool {
        matches!(self, Self::TaskMean | Self::TaskCov | Self::C)
    }
}

/// Positions of the op's outputs (`T·B` rows each).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RknOut {
    /// Prior means (`2m`): the prediction of step `t + 1`.
    PriorMean,
    /// Prior covariances (`3m`).
    PriorCov,
    /// Posterior means (`2m`).
    PostMean,
    /// Posterior covariances (`3m`).
    PostCov,
    /// Mixing weights `α_t` (`K`).
    Weights,
}

impl RknOut {
    const ALL: [Self; 5] = [
        Self::PriorMean,
        Self::PriorCov,
        Self::PostMean,
        Self::PostCov,
        Self::Weights,
    ];
    /// Tape position.
    pub fn at(self) -> usize {
        self as usize
    }
}

/// The RKN (and, with a task, HiP-RSSM) filter over whole sequences: per step `t`, the
/// observation update with `(w_t, r_t)` where observed (else prior = posterior), the weights
/// `α_t = softmax(W μ⁺_t + b)`, then `μ⁻ = A_t μ⁺ + b(a_t) (+ C μ_l)`,
/// `Σ⁻ = fact(A_t, Σ⁺) (+ fact(C, Σ_l)) + Q` with `A_t = Σ_k α_tk A⁽ᵏ⁾`. The task of step `t` is
/// row block `t / window` of the task inputs. Back-propagation runs through the whole sequence.
#[derive(Debug, Clone)]
pub struct RknFilter {
    /// Batch size `B`.
    pub batch: usize,
    /// Sequence length `T`.
    pub steps: usize,
    /// Latent size `m`.
    pub m: usize,
    /// Number of basis transitions `K`.
    pub bases: usize,
    /// Task window: step `t` uses task block `t / window` (ignored without a task).
    pub window: usize,
    /// `T·B` observation flags (time-major); `false` = missing.
    pub observed: Vec<bool>,
    /// Initial belief `N(0, [[v, s], [s, v]])`: `(v, s)`.
    pub init: (f64, f64),
    /// Whether the predict adds a task term (HiP-RSSM).
    pub has_task: bool,
}

fn err(e: mts3_belief::BeliefError) -> NnError {
    NnError::CustomOp {
        op: OP,
        detail: e.to_string(),
    }
}

fn add_into<T: Real>(dst: &mut [T], src: &[T]) {
    for (d, s) in dst.iter_mut().zip(src) {
        *d += *s;
    }
}

/// Row-wise softmax in place (rows of `k`), with the maximum subtracted first.
fn softmax_rows<T: Real>(x: &mut [T], k: usize) {
    for row in x.chunks_exact_mut(k) {
        let max = row.iter().fold(row[0], |a, &b| if b > a { b } else { a });
        let mut sum = T::zero();
        for v in row.iter_mut() {
            *v = Real::exp(*v - max);
            sum += *v;
        }
        for v in row.iter_mut() {
            *v /= sum;
        }
    }
}

impl RknFilter {
    fn n_windows(&self) -> usize {
        self.steps.div_ceil(self.window.max(1))
    }

    fn shape_of(&self, i: RknIn) -> (usize, usize) {
        let (tb, m, k) = (self.steps * self.batch, self.m, self.bases);
        let kb = self.n_windows() * self.batch;
        match i {
            RknIn::W | RknIn::R => (tb, m),
            RknIn::Control => (tb, 2 * m),
            RknIn::Basis => (k, 4 * m * m),
            RknIn::CoefWeight => (k, 2 * m),
            RknIn::CoefBias => (1, k),
            RknIn::Q => (1, 2 * m),
            RknIn::TaskMean => (kb, 2 * m),
            RknIn::TaskCov => (kb, 3 * m),
            RknIn::C => (2 * m, 2 * m),
        }
    }

    /// How many inputs the op takes.
    pub fn n_inputs(has_task: bool) -> usize {
        RknIn::ALL
            .iter()
            .filter(|i| has_task || !i.is_task())
            .count()
    }

    fn check<T: Real>(&self, ins: &Inputs<'_, T>) -> mts3_nn::Result<()> {
        let tb = self.steps * self.batch;
        let want = Self::n_inputs(self.has_task);
        if ins.len() != want
            || self.observed.len() != tb
            || self.window == 0
            || self.bases == 0
            || self.m == 0
        {
            return Err(NnError::Shape {
                op: OP,
                detail: format!(
                    "{} inputs (want {want}), {} flags (want {tb}), window {}, K {}, m {}",
                    ins.len(),
                    self.observed.len(),
                    self.window,
                    self.bases,
                    self.m
                ),
            });
        }
        for &i in RknIn::ALL.iter().filter(|i| self.has_task || !i.is_task()) {
            let want = self.shape_of(i);
            let got = ins.get(i.at()).shape();
            if got != want {
                return Err(NnError::Shape {
                    op: OP,
                    detail: format!("{i:?}: expected {want:?}, got {got:?}"),
                });
            }
        }
        Ok(())
    }

    fn coupling<'a, T: Real>(
        &self,
        input: impl Fn(RknIn) -> TensorRef<'a, T>,
    ) -> mts3_nn::Result<Option<FactorizedTransition<T>>> {
        if !self.has_task {
            return Ok(None);
        }
        Ok(Some(
            FactorizedTransition::new(input(RknIn::C).as_slice(), self.m).map_err(err)?,
        ))
    }

    fn init<T: Real>(&self) -> mts3_nn::Result<Belief<T>> {
        Belief::isotropic(
            self.batch,
            self.m,
            T::zero(),
            T::from_f64(self.init.0),
            T::from_f64(self.init.1),
        )
        .map_err(err)
    }
}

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

impl<T: Real> CustomOp<T> for RknFilter {
    fn name(&self) -> &'static str {
        OP
    }

    fn arity(&self) -> usize {
        Self::n_inputs(self.has_task)
    }

    fn forward(&self, ins: &Inputs<'_, T>, out: &mut Outputs<'_, T>) -> mts3_nn::Result<()> {
        self.check(ins)?;
        let (b, m, k, steps) = (self.batch, self.m, self.bases, self.steps);
        let get = |i: RknIn| ins.get(i.at());
        let (w, r, ctl, basis, cw, cb, q) = (
            get(RknIn::W).as_slice(),
            get(RknIn::R).as_slice(),
            get(RknIn::Control).as_slice(),
            get(RknIn::Basis).as_slice(),
            get(RknIn::CoefWeight).as_slice(),
            get(RknIn::CoefBias).as_slice(),
            get(RknIn::Q).as_slice(),
        );
        let cm = self.coupling(get)?;
        let init = self.init::<T>()?;
        let ms = MixedShape {
            batch: b,
            m,
            bases: k,
        };
        let mut scratch = out.pool().take(ms.scratch_len());
        // Every element is written below: each step's predict writes its prior in full, the
        // observation update the posterior of every row, the coefficient net every weight.
        for (o, cols) in RknOut::ALL.iter().zip([2 * m, 3 * m, 2 * m, 3 * m, k]) {
            let at = out.alloc_uninit(steps * b, cols);
            debug_assert_eq!(at, o.at());
        }
        let (outs, _) = out.buffers();
        let [pm, pc, qm, qc, al] = outs else {
            unreachable!("five outputs were allocated")
        };
        let (pm, pc, qm, qc, al) = (
            pm.as_mut_slice(),
            pc.as_mut_slice(),
            qm.as_mut_slice(),
            qc.as_mut_slice(),
            al.as_mut_slice(),
        );
        let (n1, n2, n3, nk) = (b * m, b * 2 * m, b * 3 * m, b * k);
        let mut term = TaskTerm::zeros(BeliefShape { batch: b, m });
        for t in 0..steps {
            let (done_m, rest_m) = pm.split_at_mut(t * n2);
            let (done_c, rest_c) = pc.split_at_mut(t * n3);
            let prior_in = if t == 0 {
                init.view()
            } else {
                BeliefRef::new(&done_m[(t - 1) * n2..], &done_c[(t - 1) * n3..], m).map_err(err)?
            };
            let (post_m, post_c) = (&mut qm[t * n2..(t + 1) * n2], &mut qc[t * n3..(t + 1) * n3]);
            observation_update(
                prior_in,
                &w[t * n1..(t + 1) * n1],
                &r[t * n1..(t + 1) * n1],
                Some(&self.observed[t * b..(t + 1) * b]),
                BeliefMut::new(post_m, post_c, m).map_err(err)?,
            )
            .map_err(err)?;
            let post = BeliefRef::new(&qm[t * n2..(t + 1) * n2], &qc[t * n3..(t + 1) * n3], m)
                .map_err(err)?;
            // α_t = softmax(μ⁺_t Wᵀ + b).
            let alpha = &mut al[t * nk..(t + 1) * nk];
            for row in alpha.chunks_exact_mut(k) {
                row.copy_from_slice(cb);
            }
            gemm(
                alpha,
                b,
                k,
                true,
                post.mean,
                b,
                2 * m,
                Trans::No,
                cw,
                k,
                2 * m,
                Trans::Yes,
                T::one(),
            );
            softmax_rows(alpha, k);
            if let Some(cm) = &cm
                && t % self.window == 0
            {
                let j = t / self.window;
                let task = BeliefRef::new(
                    &get(RknIn::TaskMean).as_slice()[j * n2..(j + 1) * n2],
                    &get(RknIn::TaskCov).as_slice()[j * n3..(j + 1) * n3],
                    m,
                )
                .map_err(err)?;
                term.compute(cm, task).map_err(err)?;
            }
            mixed_transition_predict(
                post,
                &al[t * nk..(t + 1) * nk],
                basis,
                k,
                &ctl[t * n2..(t + 1) * n2],
                cm.is_some().then_some(&term),
                q,
                &mut scratch,
                BeliefMut::new(&mut rest_m[..n2], &mut rest_c[..n3], m).map_err(err)?,
            )
            .map_err(err)?;
        }
        out.pool().give(scratch);
        Ok(())
    }

    /// The reverse time loop: per step `t` (last first), seed the adjoints, invert the task
    /// term, the locally linear predict and the coefficient net, then the observation update;
    /// `∂L/∂C` is one product after the loop.
    fn backward(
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
}
