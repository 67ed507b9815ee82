//! HiP-RSSM (Shaj et al., ICLR 2022; the MTS3 paper's §5 baseline, kind `"hip-rssm"`): the RKN
//! whose transition is conditioned on a latent task `l` inferred by Bayesian conditioning on a
//! context set, `μ⁻ = A_t μ⁺ + b(a_t) + C μ_l`, `Σ⁻ = fact(A_t, Σ⁺) + fact(C, Σ_l) + Q`
//! (`mts3_belief::TaskTerm` and `mixed_transition_predict`). The task does not evolve: there is
//! no task transition, only more evidence.
//!
//! **The context under the forecaster contract.** HiP-RSSM infers the task of a segment from
//! the observed transitions of the segment before it. Here the sequence is cut into windows of
//! `H` steps (the config's `window`); each step `t` yields a context element `(β_t, ν_t)` =
//! `enc([o_t, a_t])` (a Gaussian encoder of the observation with the action taken after it; the
//! element counts only where `o_t`'s flag is set), and the task of window `k` is the posterior
//! of the set update (docs/math.md (M11), `mts3_belief::set_update`) from the prior `N(0, I)` on
//! every element of windows `0 … k − 1` — computed window by window,
//! `task_k = set_update(task_{k−1}, window k−1)`, which is the same Gaussian conditioning. Window 0
//! uses the prior. So the task of row `t` uses only observations of steps `< ⌊t/H⌋·H ≤ t` whose
//! flag is set (no information from the future, tested), and in the long-horizon protocol (context
//! `c·H` observed steps) the horizon's task is the posterior of the whole context, as HiP-RSSM
//! conditions its prediction on the context set. The latent task is a factorized belief of the
//! state's size `2m` (paper: latent task 30 = latent state 30).

use std::sync::Arc;

use mts3_belief::{Belief, BeliefMut, BeliefRef, set_update, set_update_backward};
use mts3_kernels::Real;
use mts3_nn::GaussianEncoder;
use mts3_nn::{
    BackwardCtx, CustomOp, InGrads, Inputs, Linear, NnError, Outputs, ParamId, ParamStore, Pool,
    Tape, Tensor, Var,
};
use mts3_train::{Forecaster, Result, SeqBatch};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{RknConfig, RknParts, RknTrace, check_positive_f64, check_size, check_store};
use crate::window::{Window, check_steps};

/// HiP-RSSM's hyperparameters: the RKN's (see [`RknConfig`]) and the width of the context
/// encoder. `Default` is the paper's appendix E (Half-Cheetah column): latent observation 15
/// (state and task 30), 32 bases, widths 120.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HipRssmConfig {
    /// Observation channels `D`.
    pub obs_dim: usize,
    /// Action channels `A`.
    pub act_dim: usize,
    /// The window `H`: the unit of the masks, of the evaluation context and of task inference.
    pub window: usize,
    /// Latent observation size `m`; state and task have `2m` entries.
    pub latent: usize,
    /// Number of basis transitions `K`.
    pub bases: usize,
    /// Hidden width of the observation encoder (paper 120).
    pub encoder_hidden: usize,
    /// Hidden width of the control model (paper 120).
    pub control_hidden: usize,
    /// Hidden width of the decoder's two MLPs (paper 120).
    pub decoder_hidden: usize,
    /// Hidden width of the context encoder `[o, a] ↦ (β, ν)` (not in the paper's tables; 120 as
    /// every other encoder).
    pub task_hidden: usize,
    /// Initial variances `σu = σl` of the first state belief.
    pub initial_variance: f64,
    /// Initial process noise `Q` after `elu + 1`.
    pub noise_init: f64,
    /// Keep every basis transition contractive, as the RKN's
    /// ([`RknConfig::stable_transitions`]); the task enters as a bounded input.
    pub stable_transitions: bool,
}

impl Default for HipRssmConfig {
    fn default() -> Self {
        let r = RknConfig::default();
        Self {
            obs_dim: r.obs_dim,
            act_dim: r.act_dim,
            window: r.window,
            latent: r.latent,
            bases: r.bases,
            encoder_hidden: r.encoder_hidden,
            control_hidden: r.control_hidden,
            decoder_hidden: r.decoder_hidden,
            task_hidden: 120,
            initial_variance: r.initial_variance,
            noise_init: r.noise_init,
            stable_transitions: r.stable_transitions,
        }
    }
}

impl HipRssmConfig {
    /// The paper's values for dataset `name` (as [`RknConfig::for_dataset`]); the learning rate
    /// is [`super::paper_lr`].
    pub fn for_dataset(name: &str) -> Option<Self> {
        let r = RknConfig::for_dataset(name)?;
        Some(Self {
            window: r.window,
            latent: r.latent,
            bases: r.bases,
            ..Self::default()
        })
    }

    /// The RKN part of the config.
    pub fn rkn(&self) -> RknConfig {
        RknConfig {
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            window: self.window,
            latent: self.latent,
            bases: self.bases,
            encoder_hidden: self.encoder_hidden,
            control_hidden: self.control_hidden,
            decoder_hidden: self.decoder_hidden,
            initial_variance: self.initial_variance,
            noise_init: self.noise_init,
            stable_transitions: self.stable_transitions,
        }
    }

    /// Validates every field once.
    ///
    /// # Errors
    /// [`mts3_train::ModelError::Config`] naming the field.
    pub fn check(self) -> Result<CheckedHipRssmConfig> {
        self.rkn().check()?;
        check_size("task_hidden", self.task_hidden)?;
        check_positive_f64("initial_variance", self.initial_variance)?;
        Ok(CheckedHipRssmConfig(self))
    }
}

/// A [`HipRssmConfig`] whose values have been checked.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckedHipRssmConfig(HipRssmConfig);

impl std::ops::Deref for CheckedHipRssmConfig {
    type Target = HipRssmConfig;
    fn deref(&self) -> &HipRssmConfig {
        &self.0
    }
}

impl CheckedHipRssmConfig {
    /// The unchecked config (e.g. to save it).
    pub fn as_config(&self) -> &HipRssmConfig {
        &self.0
    }
}

const OP: &str = "hip-rssm task";

fn err(e: mts3_belief::BeliefError) -> NnError {
    NnError::CustomOp {
        op: OP,
        detail: e.to_string(),
    }
}

/// The task beliefs of every window as one tape operation (module docs): inputs `β`, `ν`
/// (`T·B × m`, time-major); outputs the task means (`N_w·B × 2m`) and covariances
/// (`N_w·B × 3m`), window `0` the prior `N(0, I)`, window `k` the set-update posterior of
/// window `k − 1`'s task given window `k − 1`'s observed elements.
#[derive(Debug, Clone)]
pub struct HipTaskOp {
    /// Batch size `B`.
    pub batch: usize,
    /// Sequence length `T`.
    pub steps: usize,
    /// Latent size `m`.
    pub m: usize,
    /// Window `H`.
    pub window: usize,
    /// `T·B` observation flags (time-major).
    pub observed: Vec<bool>,
}

impl HipTaskOp {
    fn n_windows(&self) -> usize {
        self.steps.div_ceil(self.window)
    }

    /// Gathers window `k`'s elements into the set layout `B × H × m` (and the mask `B × H`).
    fn gather<T: Real>(&self, k: usize, src: &[T], dst: &mut [T], mask: &mut [bool]) {
        let (b, m, h) = (self.batch, self.m, self.window);
        for row in 0..b {
            for n in 0..h {
                let t = k * h + n;
                let at = (t * b + row) * m;
                dst[(row * h + n) * m..(row * h + n + 1) * m].copy_from_slice(&src[at..at + m]);
                mask[row * h + n] = self.observed[t * b + row];
            }
        }
    }

    /// Adds the set layout's gradients back into the time-major buffer.
    fn scatter<T: Real>(&self, k: usize, src: &[T], dst: &mut [T]) {
        let (b, m, h) = (self.batch, self.m, self.window);
        for row in 0..b {
            for n in 0..h {
                let t = k * h + n;
                let at = (t * b + row) * m;
                for (d, s) in dst[at..at + m]
                    .iter_mut()
                    .zip(&src[(row * h + n) * m..(row * h + n + 1) * m])
                {
                    *d += *s;
                }
            }
        }
    }

    fn check<T: Real>(&self, ins: &Inputs<'_, T>) -> mts3_nn::Result<()> {
        let tb = self.steps * self.batch;
        let ok = ins.len() == 2
            && self.window > 0
            && self.observed.len() == tb
            && ins.get(0).shape() == (tb, self.m)
            && ins.get(1).shape() == (tb, self.m);
        if !ok {
            return Err(NnError::Shape {
                op: OP,
                detail: format!("want β, ν of {tb}×{} and {tb} flags", self.m),
            });
        }
        Ok(())
    }
}

impl<T: Real> CustomOp<T> for HipTaskOp {
    fn name(&self) -> &'static str {
        OP
    }

    fn arity(&self) -> usize {
        2
    }

    fn forward(&self, ins: &Inputs<'_, T>, out: &mut Outputs<'_, T>) -> mts3_nn::Result<()> {
        self.check(ins)?;
        let (b, m, h, nw) = (self.batch, self.m, self.window, self.n_windows());
        let (n2, n3) = (b * 2 * m, b * 3 * m);
        let prior = Belief::<T>::isotropic(b, m, T::zero(), T::one(), T::zero()).map_err(err)?;
        let (mut obs, mut var) = (out.pool().take(b * h * m), out.pool().take(b * h * m));
        let mut mask = vec![false; b * h];
        out.alloc_uninit(nw * b, 2 * m);
        out.alloc_uninit(nw * b, 3 * m);
        let (outs, _) = out.buffers();
        let [tm, tc] = outs else {
            unreachable!("two outputs were allocated")
        };
        let (tm, tc) = (tm.as_mut_slice(), tc.as_mut_slice());
        tm[..n2].copy_from_slice(prior.mean());
        tc[..n3].copy_from_slice(prior.cov());
        for k in 1..nw {
            self.gather(k - 1, ins.get(0).as_slice(), &mut obs, &mut mask);
            self.gather(k - 1, ins.get(1).as_slice(), &mut var, &mut mask);
            let (done_m, rest_m) = tm.split_at_mut(k * n2);
            let (done_c, rest_c) = tc.split_at_mut(k * n3);
            set_update(
                BeliefRef::new(&done_m[(k - 1) * n2..], &done_c[(k - 1) * n3..], m).map_err(err)?,
                &obs,
                &var,
                Some(&mask),
                BeliefMut::new(&mut rest_m[..n2], &mut rest_c[..n3], m).map_err(err)?,
            )
            .map_err(err)?;
        }
        out.pool().give(obs);
        out.pool().give(var);
        Ok(())
    }

    fn backward(
        &self,
        ctx: &BackwardCtx<'_, T>,
        grads: &mut InGrads<'_, T>,
        ws: &mut Pool<T>,
    ) -> mts3_nn::Result<()> {
        let (b, m, h, nw) = (self.batch, self.m, self.window, self.n_windows());
        let (n2, n3, tb) = (b * 2 * m, b * 3 * m, self.steps * b);
        let (tm, tc) = (ctx.output(0).as_slice(), ctx.output(1).as_slice());
        let (gtm, gtc) = (ctx.out_grad(0), ctx.out_grad(1));
        let mut gbeta = ws.take_zeroed(tb * m);
        let mut gnu = ws.take_zeroed(tb * m);
        let (mut obs, mut var) = (ws.take(b * h * m), ws.take(b * h * m));
        let (mut go, mut gv) = (ws.take(b * h * m), ws.take(b * h * m));
        let mut mask = vec![false; b * h];
        // ∂L/∂task_k: its own output gradient plus what window k+1's update passed back.
        let (mut cur_m, mut cur_c) = (vec![T::zero(); n2], vec![T::zero(); n3]);
        let (mut carry_m, mut carry_c) = (vec![T::zero(); n2], vec![T::zero(); n3]);
        for k in (1..nw).rev() {
            cur_m.copy_from_slice(&carry_m);
            cur_c.copy_from_slice(&carry_c);
            if let Some(g) = &gtm {
                for (c, x) in cur_m.iter_mut().zip(&g.as_slice()[k * n2..(k + 1) * n2]) {
                    *c += *x;
                }
            }
            if let Some(g) = &gtc {
                for (c, x) in cur_c.iter_mut().zip(&g.as_slice()[k * n3..(k + 1) * n3]) {
                    *c += *x;
                }
            }
            self.gather(k - 1, ctx.input(0).as_slice(), &mut obs, &mut mask);
            self.gather(k - 1, ctx.input(1).as_slice(), &mut var, &mut mask);
            go.fill(T::zero());
            gv.fill(T::zero());
            carry_m.fill(T::zero());
            carry_c.fill(T::zero());
            set_update_backward(
                BeliefRef::new(&tm[(k - 1) * n2..k * n2], &tc[(k - 1) * n3..k * n3], m)
                    .map_err(err)?,
                &obs,
                &var,
                Some(&mask),
                BeliefRef::new(&cur_m, &cur_c, m).map_err(err)?,
                BeliefMut::new(&mut carry_m, &mut carry_c, m).map_err(err)?,
                &mut go,
                &mut gv,
            )
            .map_err(err)?;
            self.scatter(k - 1, &go, &mut gbeta);
            self.scatter(k - 1, &gv, &mut gnu);
        }
        for (i, g) in [(0, &gbeta), (1, &gnu)] {
            if let Some(dst) = grads.get_mut(i) {
                for (d, s) in dst.iter_mut().zip(g.iter()) {
                    *d += *s;
                }
            }
        }
        for v in [gbeta, gnu, obs, var, go, gv] {
            ws.give(v);
        }
        Ok(())
    }
}

/// The HiP-RSSM baseline with its parameters (module docs).
#[derive(Debug)]
pub struct HipRssm<T: Real> {
    config: CheckedHipRssmConfig,
    /// Parameters, by name (`"hip_rssm.…"`).
    pub store: ParamStore<T>,
    /// The RKN's layers and parameter handles.
    pub parts: RknParts,
    /// Context encoder `[o, a] ↦ (β, ν)`.
    pub task_encoder: GaussianEncoder,
    /// Task coupling `C` (`2m × 2m`), initialised at zero as MTS3's default coupling: the task
    /// enters only as training makes it.
    pub c: ParamId,
}

impl<T: Real> HipRssm<T> {
    /// Builds the model with freshly initialised parameters drawn from `seed`.
    ///
    /// # Errors
    /// Parameter-store errors (none for a checked config).
    pub fn new(config: CheckedHipRssmConfig, seed: u64) -> Result<Self> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut store = ParamStore::new();
        let rkn = config.rkn();
        let parts = RknParts::new(&mut store, "hip_rssm", &rkn, &mut rng)?;
        if rkn.stable_transitions {
            parts.limit_bases(&mut store)?;
        }
        let (d, a, m, th) = (
            config.obs_dim,
            config.act_dim,
            config.latent,
            config.task_hidden,
        );
        let s = &mut store;
        let task_encoder = GaussianEncoder {
            hidden: Linear::new(s, "hip_rssm.task_encoder.hidden", d + a, th, true, &mut rng)?,
            mean: Linear::new(s, "hip_rssm.task_encoder.mean", th, m, true, &mut rng)?,
            var: Linear::new(s, "hip_rssm.task_encoder.var", th, m, true, &mut rng)?,
        };
        let c = s.add("hip_rssm.C", Tensor::zeros(2 * m, 2 * m))?;
        Ok(Self {
            config,
            store,
            parts,
            task_encoder,
            c,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &CheckedHipRssmConfig {
        &self.config
    }

    /// Records the forward pass of `batch`; also returns the task beliefs per window (mean,
    /// cov).
    ///
    /// # Errors
    /// Shape errors for a batch that does not fit; a store of another model.
    pub fn trace_with(
        &self,
        store: &ParamStore<T>,
        tape: &mut Tape<T>,
        batch: &SeqBatch<T>,
    ) -> Result<(RknTrace, (Var, Var))> {
        self.trace(store, tape, batch, false)
    }

    /// [`trace_with`](Self::trace_with) of an open-loop prediction: every step's belief held to
    /// the rollout bounds (`mts3_train::rollout`), the first step beyond them an error naming it.
    ///
    /// # Errors
    /// [`ModelError::RolloutDiverged`](mts3_train::ModelError::RolloutDiverged) naming the step
    /// and sequence; those of `trace_with`.
    pub fn trace_prediction_with(
        &self,
        store: &ParamStore<T>,
        tape: &mut Tape<T>,
        batch: &SeqBatch<T>,
    ) -> Result<(RknTrace, (Var, Var))> {
        self.trace(store, tape, batch, true)
    }

    fn trace(
        &self,
        store: &ParamStore<T>,
        tape: &mut Tape<T>,
        batch: &SeqBatch<T>,
        rollout: bool,
    ) -> Result<(RknTrace, (Var, Var))> {
        check_steps(batch.steps)?;
        batch.check_dims(self.config.obs_dim, self.config.act_dim)?;
        check_store(store, &self.store)?;
        let window = self.config.window.min(batch.steps).max(1);
        let obs = tape.input(&batch.obs)?;
        let act = tape.input(&batch.act)?;
        let oa = tape.concat(&[obs, act])?;
        let (beta, nu) = self.task_encoder.forward(tape, store, oa)?;
        let op: Arc<dyn CustomOp<T>> = Arc::new(HipTaskOp {
            batch: batch.batch,
            steps: batch.steps,
            m: self.config.latent,
            window,
            observed: batch.observed.clone(),
        });
        let o = tape.custom(&op, &[beta, nu])?;
        let (task_m, task_c) = (o.get(0), o.get(1));
        let c = tape.param(store, self.c)?;
        let trace = self.parts.forward(
            &self.config.rkn(),
            store,
            tape,
            batch,
            Some((window, [task_m, task_c, c])),
            rollout,
        )?;
        Ok((trace, (task_m, task_c)))
    }
}

impl Forecaster for HipRssm<f32> {
    fn kind(&self) -> &'static str {
        "hip-rssm"
    }

    fn obs_dim(&self) -> usize {
        self.config.obs_dim
    }

    fn act_dim(&self) -> usize {
        self.config.act_dim
    }

    fn store(&self) -> &ParamStore<f32> {
        &self.store
    }

    fn store_mut(&mut self) -> &mut ParamStore<f32> {
        &mut self.store
    }

    fn window(&self, steps: usize) -> usize {
        Window::new(self.config.window, "window")
            .map(|w| w.for_steps(steps))
            .unwrap_or(1)
    }

    fn check_steps(&self, steps: usize) -> Result<()> {
        check_steps(steps)
    }

    fn forward_with(
        &self,
        store: &ParamStore<f32>,
        tape: &mut Tape<f32>,
        batch: &SeqBatch<f32>,
    ) -> Result<(Var, Var)> {
        Ok(HipRssm::trace_with(self, store, tape, batch)?.0.pred)
    }

    fn predict_with(
        &self,
        store: &ParamStore<f32>,
        tape: &mut Tape<f32>,
        batch: &SeqBatch<f32>,
    ) -> Result<(Var, Var)> {
        let pred = self.trace_prediction_with(store, tape, batch)?.0.pred;
        mts3_train::rollout::check_rollout(tape, pred, batch.batch, batch.steps, "the decoder")?;
        Ok(pred)
    }

    fn config_value(&self) -> Result<serde_json::Value> {
        serde_json::to_value(&self.config.0).map_err(mts3_train::ModelError::config_json)
    }

    fn constrain(&mut self) -> Result<()> {
        if self.config.stable_transitions {
            self.parts.limit_bases(&mut self.store)?;
        }
        Ok(())
    }
}
