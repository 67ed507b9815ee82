//! The slow time-scale filter of one level as one tape operation (docs/math.md §8–§9).

use mts3_belief::{
    ActionTerm, Belief, BeliefMut, BeliefRef, DiagMut, DiagRef, FactorizedTransition, UpperTask,
    bayesian_aggregation, diagonal_projection, diagonal_set_update, set_update,
    task_predict_general,
};
use mts3_nn::{BackwardCtx, CustomOp, InGrads, Inputs, NnError, Outputs, Pool, TensorRef};

mod backward;

use super::io::{SlowIn, SlowOut};
use super::{Divergence, add_into, check_shape, op_err};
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
        self.backward_pass(ctx, grads, ws)
    }
}
