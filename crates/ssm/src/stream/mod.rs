//! The streaming filter: the trained model run one time step at a time, for a robot that
//! observes, plans and acts online (docs/math.md §7–§9): the numbers of [`Mts3::forward`] to f32
//! rounding (tested to 1e-5).
//!
//! A [`StreamingFilter`] owns a packed copy of a model's weights and the filter state of every level.
//! Per step `t` of window `k` it does what the batch path does, in the same order
//! (docs/math.md (M23)): the observation update with `o_t` (if observed), the task-conditional
//! predict with `a_t` and window `k`'s task **prior**, and the decoder on that prior, which is the
//! prediction of `o_{t+1}`. The slow levels update at their window boundaries: each window's task
//! update (set update, docs/math.md (M11)) is folded in incrementally, one abstract observation per
//! observed step, and finished when the window's last step is done; the next window's task
//! prior `X μ⁺(k−1) + Y μα(k) (+ C · upper prior)` is begun right after (`X μ⁺(k−1)` and its
//! covariance need only that posterior) and finished at the next window's first step.
//!
//! # Planned actions
//!
//! The abstract action `α(k)` of window `k` aggregates (rule 4) **all** the actions of window
//! `k`, so window `k`'s task prior — and with it the very first prediction made in the window —
//! depends on actions that are applied later in the window. A planner knows them: it queues its
//! planned actions with [`StreamingFilter::push_actions`] (any number of steps at a time, up to the
//! queue's capacity), and [`StreamingFilter::step`] consumes one per step. The control term `b(a)` and
//! the abstract-action encodings of an action are computed when it is pushed, and each
//! window's aggregation is finished as soon as its last action arrives. A step that starts a
//! window of level `i` needs that whole level-`i` window queued (with several levels the top
//! window dominates: its boundaries are boundaries of every level); otherwise `step` returns
//! an [`ModelError::Shape`] error that says which steps are missing, and changes nothing.
//!
//! `compat.task_posterior` (the fast level of window `k` conditions on window `k`'s task
//! *posterior*, which has seen the window's later observations) cannot be run causally and
//! [`StreamingFilter::new`] refuses it with [`ModelError::Config`]. Every other option that affects
//! inference is supported: `drop_action_covariance`, `initial_cov_ul_one`,
//! `control_layer_norm`, `transition_init`/coupling init (through the weights), any number of
//! levels.
//!
//! # Cost
//!
//! No allocation after construction, O(1) work per step and per pushed action: every
//! matrix–vector product is an [`mts3_belief::RowProduct`] over weights packed at construction
//! (panels of 64 outputs accumulated in registers, each row on a cache line; inputs that ReLU
//! zeroed are skipped), in the copy of the step for the widest instruction set the CPU has
//! (AVX-512, AVX2 or portable, chosen at run time; the same bits in each), whose network layers
//! fuse their multiply–adds. Multiply–adds at the paper's size (D = A = 6, m = 30,
//! hidden 120 / 240, two levels, [`StreamingFilter::cost`]): an observed step 74 580
//! (observation encoder 7 920, abstract-observation encoder 16 080, `A·μ` 3 600, `fact(A, Σ)`
//! 8 100, decoder 38 880), a missing step 50 580, each pushed action 38 400 (control model
//! 7 920, abstract-action encoder 30 480), and a window start 32 400 more. An observed step plus
//! its action, 112 980 multiply–adds, reads 452 KB of f32 weights, each once: more than an L1
//! cache holds, so the step is bound by the L2 cache's bandwidth rather than by arithmetic.
//! Latencies measured with `cargo bench -p mts3-bench --features bench --bench streaming` are in
//! `docs/PERFORMANCE.md`, "Streaming filter".
//!
//! # Example
//!
//! ```
//! use mts3_ssm::{StreamingFilter, ModelConfig, Mts3};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let cfg = ModelConfig {
//!     obs_dim: 2, act_dim: 1, latent: 4, strides: vec![5],
//!     encoder_hidden: 8, control_hidden: 8, abstract_hidden: 8, decoder_hidden: 8,
//!     ..ModelConfig::default()
//! }
//! .check()?;
//! let model = Mts3::<f32>::new(cfg, 0)?;
//! let mut filter = StreamingFilter::new(&model)?;
//! filter.push_actions(&[0.1, 0.2, 0.3, 0.4, 0.5])?;      // the plan of the first window
//! for t in 0..5 {
//!     let obs = [0.5, -0.5];
//!     let observed = if t < 3 { Some(&obs[..]) } else { None };
//!     let p = filter.step(observed)?;                      // prediction of o_{t+1}
//!     assert!(p.var.iter().all(|v| *v > 0.0));
//! }
//! // Window 2 starts now: its task prior needs its five planned actions.
//! assert!(filter.step(None).is_err());
//! filter.push_actions(&[0.0; 5])?;
//! let p = filter.step(None)?;
//! assert_eq!(p.mean.len(), 2);
//! # Ok(())
//! # }
//! ```

//!
//! # Rooms
//!
//! `mod.rs` holds the state machine's state and its public face; `step.rs` one step and one
//! pushed action; `layers.rs` the packed network layers; `isa.rs` the run-time choice of
//! instruction set; `cost.rs` the multiply–adds of a step. Every Gaussian formula of the step
//! is a row kernel of `mts3-belief` ([`mts3_belief::observation_update_row`],
//! [`mts3_belief::SetSums`], [`mts3_belief::AggregationSums`], [`mts3_belief::FastPredictTerm`],
//! [`mts3_belief::fast_predict_row`], [`mts3_belief::task_predict_row_posterior`] and
//! [`mts3_belief::task_predict_row_rest`]).

mod cost;
mod isa;
mod layers;
mod step;

pub use cost::StepCost;

use mts3_belief::{AggregationSums, FactorizedTransition, FastPredictTerm, RowTransition, SetSums};
use mts3_nn::ParamId;

use crate::config::CheckedModelConfig;
use crate::model::{Mts3, SlowLevel};
use isa::{Advance, PushOne};
use layers::{Dense, Encoder, elu1, value};
use mts3_kernels::Isa;
use mts3_train::{ModelError, Result};

/// A transition `M` of the model (docs/math.md (M15)), packed once for the row kernels.
fn transition(
    store: &mts3_nn::ParamStore<f32>,
    id: ParamId,
    m: usize,
) -> Result<RowTransition<f32>> {
    Ok(RowTransition::new(&FactorizedTransition::new(
        value(store, id)?,
        m,
    )?))
}

// ---------------------------------------------------------------------------------------------
// The levels.

/// A slow level `i ≥ 1` (docs/math.md §8–§9): its packed weights and its filter state.
#[derive(Debug, Clone)]
struct SlowStage {
    stride: usize,
    obs_enc: Encoder,
    act_enc: Encoder,
    x: RowTransition<f32>,
    y: RowTransition<f32>,
    /// Coupling to the level above (absent at the top).
    c: Option<RowTransition<f32>>,
    /// `S = elu(θ_s) + 1` on `[u | l]`.
    noise: Vec<f32>,
    /// Task prior of the current window.
    prior_mean: Vec<f32>,
    prior_cov: Vec<f32>,
    /// The next window's task prior as far as it is known at this window's end: `X μ⁺`,
    /// `fact(X, Σ⁺)` ([`mts3_belief::task_predict_row_posterior`]), finished at the next
    /// window's first step. Splits the boundary's work over the two steps.
    next_mean: Vec<f32>,
    next_cov: Vec<f32>,
    /// Task posterior of the last finished window.
    post_mean: Vec<f32>,
    post_cov: Vec<f32>,
    has_post: bool,
    /// Set-update sums of the current window over its observed steps.
    sums: SetSums<f32>,
    /// Aggregation sums of the window the next pushed action belongs to (prior `N(0, 1)`).
    act_sums: AggregationSums<f32>,
    /// Finished abstract actions (mean, variance) by window, `slots` windows kept.
    act_mean: Vec<f32>,
    act_var: Vec<f32>,
    slots: usize,
}

/// A noise parameter after its positivity transform `elu(θ) + 1`.
fn noise(store: &mts3_nn::ParamStore<f32>, id: ParamId) -> Result<Vec<f32>> {
    Ok(value(store, id)?.iter().map(|&v| elu1(v)).collect())
}

/// Refuses what the streaming filter cannot run: a queue shorter than the top window, and the
/// options that only the batch path supports.
fn check_streamable(cfg: &CheckedModelConfig, capacity: usize) -> Result<()> {
    let top = cfg.strides.last().copied().unwrap_or(1);
    if capacity < top {
        return Err(ModelError::Config {
            field: "capacity",
            reason: format!(
                "{capacity} queued actions cannot hold a whole top window of {top} steps"
            ),
        });
    }
    if cfg.compat.task_posterior {
        return Err(ModelError::Config {
            field: "compat.task_posterior",
            reason: "the task posterior of window k includes observations that arrive later \
                     in the window, so a causal streaming filter cannot condition on it; use \
                     the batch path (Mts3::forward)"
                .into(),
        });
    }
    if !cfg.memory {
        return Err(ModelError::Config {
            field: "memory",
            reason: "the streaming filter runs the paper's model only; the memoryless \
                     ablation (diagonal beliefs, H = I) runs on the batch path (Mts3::forward)"
                .into(),
        });
    }
    if !cfg.action_abstraction {
        return Err(ModelError::Config {
            field: "action_abstraction",
            reason: "the streaming filter runs the paper's model only; the ablation without \
                     action abstraction runs on the batch path (Mts3::forward)"
                .into(),
        });
    }
    Ok(())
}

/// Length of the shared scratch rows: the widest layer input or output of a step.
fn scratch_width(cfg: &CheckedModelConfig) -> usize {
    let n3 = 3 * cfg.latent;
    [
        cfg.encoder_hidden,
        cfg.control_hidden,
        cfg.abstract_hidden,
        cfg.decoder_hidden,
        cfg.obs_dim + 1,
        cfg.act_dim + 1,
        n3,
    ]
    .into_iter()
    .max()
    .unwrap_or(n3)
}

impl SlowStage {
    /// Slow level `level` packed, with its state allocated for a queue of `capacity` actions.
    fn new(
        s: &mts3_nn::ParamStore<f32>,
        level: &SlowLevel,
        m: usize,
        capacity: usize,
    ) -> Result<Self> {
        let (n2, n3) = (2 * m, 3 * m);
        let h = level.stride;
        let (Some(act_encoder), Some(y)) = (&level.act_encoder, level.y) else {
            return Err(ModelError::Config {
                field: "action_abstraction",
                reason: "a slow level without abstract actions".into(),
            });
        };
        let slots = capacity / h + 2;
        Ok(SlowStage {
            stride: h,
            obs_enc: Encoder::new(s, &level.obs_encoder)?,
            act_enc: Encoder::new(s, act_encoder)?,
            x: transition(s, level.x, m)?,
            y: transition(s, y, m)?,
            c: level.c.map(|c| transition(s, c, m)).transpose()?,
            noise: noise(s, level.noise)?,
            prior_mean: vec![0.0; n2],
            prior_cov: vec![0.0; n3],
            next_mean: vec![0.0; n2],
            next_cov: vec![0.0; n3],
            post_mean: vec![0.0; n2],
            post_cov: vec![0.0; n3],
            has_post: false,
            sums: SetSums::new(m),
            act_sums: AggregationSums::new(&vec![0.0; n2], &vec![1.0; n2])?,
            act_mean: vec![0.0; slots * n2],
            act_var: vec![0.0; slots * n2],
            slots,
        })
    }
}

/// The mean and covariance `[σu | σl | σs]` of one factorized belief (docs/math.md (M2)).
#[derive(Debug, Clone, Copy)]
pub struct BeliefView<'a> {
    /// `[μu | μl]`, `2m`.
    pub mean: &'a [f32],
    /// `[σu | σl | σs]`, `3m`.
    pub cov: &'a [f32],
}

/// The prediction of the next observation made by one [`StreamingFilter::step`]: the decoded fast prior
/// (docs/math.md (M24)), in the model's normalized units.
#[derive(Debug, Clone, Copy)]
pub struct StepPrediction<'a> {
    /// Index `t` of the step just taken; the prediction is of `o_{t+1}`.
    pub step: usize,
    /// Predicted mean, `D`.
    pub mean: &'a [f32],
    /// Predicted variance, `D`.
    pub var: &'a [f32],
}

/// The MTS3 model as a streaming filter: one step at a time, no allocation, the batch path's
/// numbers. See the [module docs](self).
#[derive(Debug, Clone)]
pub struct StreamingFilter {
    m: usize,
    obs_dim: usize,
    act_dim: usize,
    init: (f32, f32),
    drop_action_covariance: bool,
    isa: Isa,
    // Fast level (level 0).
    enc: Encoder,
    ctl_hidden: Dense,
    /// LayerNorm `(γ, β, ε)` after the control model's ReLU (compat).
    ctl_norm: Option<(Vec<f32>, Vec<f32>, f32)>,
    ctl_out: Dense,
    dec_mean_hidden: Dense,
    dec_mean_out: Dense,
    dec_var_hidden: Dense,
    dec_var_out: Dense,
    a: RowTransition<f32>,
    c: Option<RowTransition<f32>>,
    q: Vec<f32>,
    slow: Vec<SlowStage>,
    // State.
    t: usize,
    pushed: usize,
    capacity: usize,
    /// Control terms `b(a_s)` of the queued actions, ring of `capacity` rows of `2m`.
    control: Vec<f32>,
    prior_mean: Vec<f32>,
    prior_cov: Vec<f32>,
    post_mean: Vec<f32>,
    post_cov: Vec<f32>,
    /// `C μ_task` and `fact(C, Σ_task) + diag(Q)`: the fast predict's task term, constant over
    /// a level-1 window, so computed once per window.
    term: FastPredictTerm<f32>,
    // Scratch.
    hidden: Vec<f32>,
    idx: Vec<u32>,
    input: Vec<f32>,
    enc_out: Vec<f32>,
    pred_mean: Vec<f32>,
    pred_var: Vec<f32>,
}

impl StreamingFilter {
    /// A filter for `model` with a queue of twice the top window of planned actions (64 for a
    /// one-level model).
    pub fn new(model: &Mts3<f32>) -> Result<Self> {
        let cap = model.config().strides.last().map_or(64, |h| 2 * h);
        Self::with_capacity(model, cap)
    }

    /// A filter for `model` whose action queue holds `capacity` planned steps (at least the top
    /// window). The weights are copied: later changes to `model` do not reach the filter.
    pub fn with_capacity(model: &Mts3<f32>, capacity: usize) -> Result<Self> {
        let cfg = model.config();
        check_streamable(cfg, capacity)?;
        let s = &model.store;
        let m = cfg.latent;
        let (n2, n3) = (2 * m, 3 * m);
        let f = &model.fast;
        let ctl_norm = match &f.control.norm {
            Some(ln) => Some((
                value(s, ln.gamma)?.to_vec(),
                value(s, ln.beta)?.to_vec(),
                ln.eps as f32,
            )),
            None => None,
        };
        let slow = model
            .slow
            .iter()
            .map(|level| SlowStage::new(s, level, m, capacity))
            .collect::<Result<Vec<_>>>()?;
        let widest = scratch_width(cfg);
        let (init_v, init_s) = cfg.initial_belief();
        let q = noise(s, f.noise)?;
        let mut filter = Self {
            m,
            obs_dim: cfg.obs_dim,
            act_dim: cfg.act_dim,
            init: (init_v as f32, init_s as f32),
            drop_action_covariance: cfg.compat.drop_action_covariance,
            isa: Isa::detected(),
            enc: Encoder::new(s, &f.encoder)?,
            ctl_hidden: Dense::new(s, &f.control.hidden, false)?,
            // After a LayerNorm the hidden values are no longer ReLU zeros.
            ctl_out: Dense::new(s, &f.control.out, ctl_norm.is_none())?,
            ctl_norm,
            dec_mean_hidden: Dense::new(s, &f.decoder.mean_hidden, false)?,
            dec_mean_out: Dense::new(s, &f.decoder.mean_out, true)?,
            dec_var_hidden: Dense::new(s, &f.decoder.var_hidden, false)?,
            dec_var_out: Dense::new(s, &f.decoder.var_out, true)?,
            a: transition(s, f.a, m)?,
            c: f.c.map(|c| transition(s, c, m)).transpose()?,
            term: FastPredictTerm::without_task(&q),
            q,
            slow,
            t: 0,
            pushed: 0,
            capacity,
            control: vec![0.0; capacity * n2],
            prior_mean: vec![0.0; n2],
            prior_cov: vec![0.0; n3],
            post_mean: vec![0.0; n2],
            post_cov: vec![0.0; n3],
            hidden: vec![0.0; widest],
            idx: vec![0; widest],
            input: vec![0.0; cfg.obs_dim.max(cfg.act_dim) + 1],
            enc_out: vec![0.0; 2 * n2],
            pred_mean: vec![0.0; cfg.obs_dim],
            pred_var: vec![0.0; cfg.obs_dim],
        };
        filter.reset();
        Ok(filter)
    }

    /// Starts a new sequence: initial beliefs on every level (docs/math.md (M36)), empty action
    /// queue.
    pub fn reset(&mut self) {
        let (v, s) = self.init;
        let m = self.m;
        let init = |mean: &mut [f32], cov: &mut [f32]| {
            mean.fill(0.0);
            cov[..2 * m].fill(v);
            cov[2 * m..].fill(s);
        };
        init(&mut self.prior_mean, &mut self.prior_cov);
        init(&mut self.post_mean, &mut self.post_cov);
        for l in &mut self.slow {
            init(&mut l.prior_mean, &mut l.prior_cov);
            init(&mut l.next_mean, &mut l.next_cov);
            init(&mut l.post_mean, &mut l.post_cov);
            l.has_post = false;
            l.sums.clear();
            l.act_sums.clear();
        }
        // Without a task the fast predict's task term is just the process noise.
        self.term.set_without_task(&self.q);
        self.pred_mean.fill(0.0);
        self.pred_var.fill(0.0);
        self.t = 0;
        self.pushed = 0;
    }

    /// Makes this filter's state — every level's beliefs, the queued actions, the position in
    /// the current windows — a copy of `other`'s, without touching the weights and without
    /// allocating: how a planner branches candidate rollouts off a filter that has seen real
    /// observations, each worker a clone of the filter made once.
    ///
    /// # Errors
    /// [`ModelError::Shape`] when `other` is a filter of another model shape (latent size,
    /// channels, levels and strides, queue capacity); this filter is then unchanged.
    pub fn copy_state_from(&mut self, other: &Self) -> Result<()> {
        let strides = |f: &Self| f.slow.iter().map(|l| l.stride).collect::<Vec<_>>();
        let same = self.m == other.m
            && self.obs_dim == other.obs_dim
            && self.act_dim == other.act_dim
            && self.capacity == other.capacity
            && self.slow.len() == other.slow.len()
            && self
                .slow
                .iter()
                .zip(&other.slow)
                .all(|(a, b)| a.stride == b.stride);
        if !same {
            return Err(ModelError::Shape {
                what: "filter state",
                detail: format!(
                    "a filter of latent {}, {} channels, strides {:?} and a queue of {} cannot \
                     take the state of one of latent {}, {} channels, strides {:?} and a queue \
                     of {}",
                    self.m,
                    self.obs_dim,
                    strides(self),
                    self.capacity,
                    other.m,
                    other.obs_dim,
                    strides(other),
                    other.capacity
                ),
            });
        }
        self.t = other.t;
        self.pushed = other.pushed;
        self.control.copy_from_slice(&other.control);
        self.prior_mean.copy_from_slice(&other.prior_mean);
        self.prior_cov.copy_from_slice(&other.prior_cov);
        self.post_mean.copy_from_slice(&other.post_mean);
        self.post_cov.copy_from_slice(&other.post_cov);
        self.term.copy_from(&other.term);
        self.pred_mean.copy_from_slice(&other.pred_mean);
        self.pred_var.copy_from_slice(&other.pred_var);
        for (l, o) in self.slow.iter_mut().zip(&other.slow) {
            l.prior_mean.copy_from_slice(&o.prior_mean);
            l.prior_cov.copy_from_slice(&o.prior_cov);
            l.next_mean.copy_from_slice(&o.next_mean);
            l.next_cov.copy_from_slice(&o.next_cov);
            l.post_mean.copy_from_slice(&o.post_mean);
            l.post_cov.copy_from_slice(&o.post_cov);
            l.has_post = o.has_post;
            l.sums.copy_from(&o.sums);
            l.act_sums.copy_from(&o.act_sums);
            l.act_mean.copy_from_slice(&o.act_mean);
            l.act_var.copy_from_slice(&o.act_var);
        }
        Ok(())
    }

    /// The top level's window `H` in steps (1 for a one-level model): a step at a multiple of
    /// it needs the whole window's actions queued.
    pub fn top_window(&self) -> usize {
        self.slow.last().map_or(1, |l| l.stride)
    }

    /// Latent size `m`.
    pub fn latent(&self) -> usize {
        self.m
    }
    /// Number of levels (1 + slow levels).
    pub fn levels(&self) -> usize {
        1 + self.slow.len()
    }
    /// Steps taken since construction or [`Self::reset`].
    pub fn steps(&self) -> usize {
        self.t
    }
    /// Planned actions queued and not yet consumed by a step.
    pub fn queued(&self) -> usize {
        self.pushed - self.t
    }
    /// Most planned actions the queue holds.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// The fast prior after the last step: the belief the last prediction decoded (before any
    /// step: the initial belief).
    pub fn fast_prior(&self) -> BeliefView<'_> {
        BeliefView {
            mean: &self.prior_mean,
            cov: &self.prior_cov,
        }
    }
    /// The fast posterior of the last step (after its observation update).
    pub fn fast_posterior(&self) -> BeliefView<'_> {
        BeliefView {
            mean: &self.post_mean,
            cov: &self.post_cov,
        }
    }
    /// The task prior of slow level `level` (1 = the first slow level) for the window of the
    /// last step (before any step: the initial belief); `None` for a level the model lacks.
    pub fn task_prior(&self, level: usize) -> Option<BeliefView<'_>> {
        let l = self.slow.get(level.checked_sub(1)?)?;
        Some(BeliefView {
            mean: &l.prior_mean,
            cov: &l.prior_cov,
        })
    }
    /// The task posterior of slow level `level` for its last finished window; `None` before a
    /// window of that level has finished or for a level the model lacks.
    pub fn task_posterior(&self, level: usize) -> Option<BeliefView<'_>> {
        let l = self.slow.get(level.checked_sub(1)?)?;
        l.has_post.then_some(BeliefView {
            mean: &l.post_mean,
            cov: &l.post_cov,
        })
    }

    /// Queues planned actions (`n × A`, row-major, normalized units), to be applied at the next
    /// `n` steps in order. Computes their control terms and abstract-action encodings now. All
    /// or nothing: on an error nothing is queued.
    pub fn push_actions(&mut self, actions: &[f32]) -> Result<()> {
        let a = self.act_dim;
        if actions.len() % a != 0 {
            return Err(ModelError::Shape {
                what: "planned actions",
                detail: format!("{} values are not whole actions of {a}", actions.len()),
            });
        }
        if let Some(index) = actions.iter().position(|v| !v.is_finite()) {
            return Err(ModelError::NonFinite {
                what: "planned actions",
                index,
            });
        }
        let n = actions.len() / a;
        if self.queued() + n > self.capacity {
            return Err(ModelError::Shape {
                what: "planned actions",
                detail: format!(
                    "{n} more actions overflow the queue ({} of {} queued)",
                    self.queued(),
                    self.capacity
                ),
            });
        }
        for act in actions.chunks_exact(a) {
            let isa = self.isa;
            isa.run(PushOne { filter: self, act });
        }
        Ok(())
    }

    /// Advances one step with observation `obs` (`D` values, normalized; `None` = missing) and
    /// the next queued action, and returns the prediction of the next observation. Errors (and
    /// changes nothing) for a wrong length or a non-finite value, or when the queue lacks the
    /// planned actions this step needs (its own, and at a window start the whole window's).
    /// A prediction that overflowed is an error too; the filter must then be [`reset`](Self::reset).
    pub fn step(&mut self, obs: Option<&[f32]>) -> Result<StepPrediction<'_>> {
        if let Some(o) = obs {
            if o.len() != self.obs_dim {
                return Err(ModelError::Shape {
                    what: "observation",
                    detail: format!("expected {} values, got {}", self.obs_dim, o.len()),
                });
            }
            if let Some(index) = o.iter().position(|v| !v.is_finite()) {
                return Err(ModelError::NonFinite {
                    what: "observation",
                    index,
                });
            }
        }
        let t = self.t;
        let mut need = t + 1;
        let mut why = None;
        for (i, l) in self.slow.iter().enumerate() {
            if t > 0 && t % l.stride == 0 && t + l.stride > need {
                need = t + l.stride;
                why = Some((i + 1, l.stride));
            }
        }
        if self.pushed < need {
            let detail = match why {
                Some((level, h)) => format!(
                    "step {t} starts window {} of level {level} (H = {h}), whose task prior needs \
                     the abstract action of all its planned actions, steps {t}..{}; {} queued: \
                     push_actions first",
                    t / h,
                    need - 1,
                    self.queued()
                ),
                None => format!("no planned action queued for step {t}: push_actions first"),
            };
            return Err(ModelError::Shape {
                what: "planned actions",
                detail,
            });
        }
        let isa = self.isa;
        isa.run(Advance { filter: self, obs });
        if let Some(index) = self
            .pred_mean
            .iter()
            .chain(&self.pred_var)
            .position(|v| !v.is_finite())
        {
            return Err(ModelError::NonFinite {
                what: "prediction (the state overflowed; reset the filter)",
                index,
            });
        }
        Ok(StepPrediction {
            step: t,
            mean: &self.pred_mean,
            var: &self.pred_var,
        })
    }
}
