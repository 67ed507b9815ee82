//! The whole RKN recurrence of a batch of sequences as one tape operation (Becker et al. 2019,
//! §3; its structure follows MTS3's `mts3_ssm::FastFilter`): per step the observation update,
//! the mixing weights `α = softmax(W μ⁺ + b)` of the posterior mean, and the locally linear
//! predict. Every Gaussian formula is an `mts3-belief` call; what is written here is the
//! softmax-of-a-linear-map coefficient net and the gradient bookkeeping.

mod backward;

use mts3_belief::{
    Belief, BeliefMut, BeliefRef, BeliefShape, FactorizedTransition, MixedShape, TaskTerm,
    mixed_transition_predict, observation_update,
};
use mts3_kernels::{Real, Trans, gemm};
use mts3_nn::{BackwardCtx, CustomOp, InGrads, Inputs, NnError, Outputs, Pool, TensorRef};
use mts3_train::rollout::Divergence;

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
    /// Where the recurrence first left the finite range (training) or the rollout bounds (a
    /// prediction), recorded so that the model can name the step; the op stops there.
    pub divergence: Divergence,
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
            // An overflowed belief poisons every later step: stop at the first, where the
            // model can still say which step it was (as MTS3's filters do).
            if let Err(e) = self.divergence.check(
                OP,
                t,
                &[(&rest_m[..n2], 2 * m), (&qm[t * n2..(t + 1) * n2], 2 * m)],
                &[(&rest_c[..n3], 3 * m), (&qc[t * n3..(t + 1) * n3], 3 * m)],
            ) {
                out.pool().give(scratch);
                return Err(e);
            }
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
        self.backward_pass(ctx, grads, ws)
    }
}
