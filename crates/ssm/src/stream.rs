//! The streaming filter: the trained model run one time step at a time, for a robot that
//! observes, plans and acts online (SPEC §3–5): the numbers of [`Mts3::forward`] to f32
//! rounding (tested to 1e-5).
//!
//! A [`Filter`] owns a packed copy of a model's weights and the filter state of every level.
//! Per step `t` of window `k` it does what the batch path does, in the same order (SPEC §3):
//! the observation update with `o_t` (if observed), the task-conditional predict with `a_t` and
//! window `k`'s task **prior**, and the decoder on that prior, which is the prediction of
//! `o_{t+1}`. The slow levels update at their window boundaries: each window's task update
//! (set update, SPEC §2 rule 3) is folded in incrementally, one abstract observation per
//! observed step, and finished when the window's last step is done; the next window's task
//! prior `X μ⁺(k−1) + Y μα(k) (+ C · upper prior)` is formed at its first step.
//!
//! # Planned actions
//!
//! The abstract action `α(k)` of window `k` aggregates (rule 4) **all** the actions of window
//! `k`, so window `k`'s task prior — and with it the very first prediction made in the window —
//! depends on actions that are applied later in the window. A planner knows them: it queues its
//! planned actions with [`Filter::push_actions`] (any number of steps at a time, up to the
//! queue's capacity), and [`Filter::step`] consumes one per step. The control term `b(a)` and
//! the abstract-action encodings of an action are computed when it is pushed, and each
//! window's aggregation is finished as soon as its last action arrives. A step that starts a
//! window of level `i` needs that whole level-`i` window queued (with several levels the top
//! window dominates: its boundaries are boundaries of every level); otherwise `step` returns
//! an [`SsmError::Shape`] error that says which steps are missing, and changes nothing.
//!
//! `compat.task_posterior` (the fast level of window `k` conditions on window `k`'s task
//! *posterior*, which has seen the window's later observations) cannot be run causally and
//! [`Filter::new`] refuses it with [`SsmError::Config`]. Every other option that affects
//! inference is supported: `drop_action_covariance`, `initial_cov_ul_one`,
//! `control_layer_norm`, `transition_init`/coupling init (through the weights), any number of
//! levels.
//!
//! # Cost
//!
//! No allocation after construction, O(1) work per step and per pushed action: the matrix–vector
//! products run over weights packed at construction (input-major for the wide layers, so that
//! each input scales one contiguous row; inputs that ReLU zeroed are skipped), with AVX2 or
//! AVX-512 chosen at run time where the CPU has it. Multiply–adds at the paper's size (D = A = 6, m = 30,
//! hidden 120 / 240, two levels, [`Filter::cost`]): an observed step 74 580 (observation
//! encoder 7 920, abstract-observation encoder 16 080, `A·μ` 3 600, `fact(A, Σ)` 8 100,
//! decoder 38 880), a missing step 50 580, each pushed action 38 400 (control model 7 920,
//! abstract-action encoder 30 480), and a window start 32 400 more. An observed step plus its
//! action, 112 980 multiply–adds, is 0.23 MFLOP (1.65 µs at the 137 GFLOP/s faer peak of one
//! core of the project's VM) and 452 KB of f32 weights, each used once, streamed from L2 (they
//! do not fit L1): the 3 µs goal would need 150 GB/s. Measured there under load (`cargo bench
//! -p mts3-ssm --bench streaming`, `docs/PERFORMANCE.md`, "Streaming filter"): two levels,
//! `step` p50 5.4 µs / p99 8.8 µs, `push_actions` of one action p50 2.0 µs; one level, `step`
//! p50 4.6 µs / p99 5.3 µs. The goal is not met.
//!
//! # Example
//!
//! ```
//! use mts3_ssm::{Filter, ModelConfig, Mts3};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let cfg = ModelConfig {
//!     obs_dim: 2, act_dim: 1, latent: 4, strides: vec![5],
//!     encoder_hidden: 8, control_hidden: 8, abstract_hidden: 8, decoder_hidden: 8,
//!     ..ModelConfig::default()
//! }
//! .check()?;
//! let model = Mts3::<f32>::new(cfg, 0)?;
//! let mut filter = Filter::new(&model)?;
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

use mts3_belief::FactorizedTransition;
use mts3_nn::{Float, Linear, ParamId, ParamStore};

use crate::error::{Result, SsmError};
use crate::model::{GaussianEncoder, Mts3};

/// Softplus floor of every variance head (SPEC §1), as in the batch path.
const VAR_FLOOR: f32 = 1e-4;

/// Layers with at least this many outputs are stored input-major (one output row per input,
/// accumulated `y += x_i · row_i`); narrower ones (the decoders' `D` outputs) output-major, as
/// dot products.
const ROW_MIN: usize = 8;

fn value(store: &ParamStore<f32>, id: ParamId) -> Result<&[f32]> {
    Ok(store.value(id)?.as_slice())
}

/// ELU + 1, the positivity transform of the process noise (SPEC §1).
fn elu1(v: f32) -> f32 {
    if v > 0.0 { v + 1.0 } else { Float::exp(v) }
}

// ---------------------------------------------------------------------------------------------
// Kernels: batch-1 products, written so the compiler vectorises them (slice zips of equal
// length). All `#[inline(always)]`, so that the AVX2 and AVX-512 copies of the step compile them wide.

/// `y += x0·r0 + x1·r1 + x2·r2 + x3·r3`: four rows per pass over `y`, a quarter of the loads
/// and stores of `y` of one row at a time.
#[inline(always)]
fn add_rows4(y: &mut [f32], x: [f32; 4], r: [&[f32]; 4]) {
    for ((((yj, a), b), c), d) in y.iter_mut().zip(r[0]).zip(r[1]).zip(r[2]).zip(r[3]) {
        *yj += (x[0] * a + x[1] * b) + (x[2] * c + x[3] * d);
    }
}

#[inline(always)]
fn add_row(y: &mut [f32], x: f32, r: &[f32]) {
    for (yj, a) in y.iter_mut().zip(r) {
        *yj += x * a;
    }
}

/// `y += Σ_i x_i · w[i, ..]` for an input-major `w` (`len(x) × len(y)`), skipping the inputs
/// that are exactly zero (after a ReLU, about half). The non-zero inputs are first listed
/// without branches (`idx`), so the skip costs no mispredicted branches.
#[inline(always)]
fn add_rows_sparse(w: &[f32], x: &[f32], idx: &mut [u32], y: &mut [f32]) {
    let out = y.len();
    let mut n = 0;
    for (i, &v) in x.iter().enumerate() {
        idx[n] = i as u32;
        n += usize::from(v != 0.0);
    }
    let row = |i: u32| &w[i as usize * out..(i as usize + 1) * out];
    let mut quads = idx[..n].chunks_exact(4);
    for q in &mut quads {
        let x4 = [
            x[q[0] as usize],
            x[q[1] as usize],
            x[q[2] as usize],
            x[q[3] as usize],
        ];
        add_rows4(y, x4, [row(q[0]), row(q[1]), row(q[2]), row(q[3])]);
    }
    for &i in quads.remainder() {
        add_row(y, x[i as usize], row(i));
    }
}

/// `y += Σ_i x_i · w[i, ..]` for dense inputs (no zeros to skip), four rows per pass.
#[inline(always)]
fn add_rows_dense(w: &[f32], x: &[f32], y: &mut [f32]) {
    let out = y.len();
    let mut quads = w.chunks_exact(4 * out).zip(x.chunks_exact(4));
    for (r, x4) in &mut quads {
        let (r0, rest) = r.split_at(out);
        let (r1, rest) = rest.split_at(out);
        let (r2, r3) = rest.split_at(out);
        add_rows4(y, [x4[0], x4[1], x4[2], x4[3]], [r0, r1, r2, r3]);
    }
    let done = x.len() / 4 * 4;
    for (i, &xi) in x.iter().enumerate().skip(done) {
        add_row(y, xi, &w[i * out..(i + 1) * out]);
    }
}

/// Dot product with eight partial sums (vectorises; the order differs from a plain sum only by
/// rounding).
#[inline(always)]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7])) + tail
}

#[inline(always)]
fn relu(x: &mut [f32]) {
    for v in x {
        *v = v.max(0.0);
    }
}

#[inline(always)]
fn softplus_floor(x: &mut [f32]) {
    for v in x {
        *v = mts3_nn::fastmath::softplus_f32(*v) + VAR_FLOOR;
    }
}

// ---------------------------------------------------------------------------------------------
// Packed layers.

/// A `Linear` layer packed for batch-1 products: `y = W x + b`.
#[derive(Debug, Clone)]
struct Dense {
    input: usize,
    output: usize,
    /// Input-major (`input × output`) when `output ≥ ROW_MIN`, else PyTorch's output-major.
    w: Vec<f32>,
    b: Vec<f32>,
    /// The input comes out of a ReLU: list and skip its zeros.
    sparse: bool,
}

impl Dense {
    /// Packs `heads` (same input size) as one layer whose outputs are theirs, concatenated.
    fn stack(store: &ParamStore<f32>, heads: &[&Linear], sparse: bool) -> Result<Self> {
        let input = heads[0].in_dim;
        let output: usize = heads.iter().map(|l| l.out_dim).sum();
        let (mut rows, mut b) = (
            Vec::with_capacity(input * output),
            Vec::with_capacity(output),
        );
        for l in heads {
            if l.in_dim != input {
                return Err(SsmError::Weights(format!(
                    "stacked heads with inputs {} and {input}",
                    l.in_dim
                )));
            }
            let w = value(store, l.weight)?;
            if w.len() != l.in_dim * l.out_dim {
                return Err(SsmError::Weights(format!(
                    "linear weight of {} values for {}×{}",
                    w.len(),
                    l.out_dim,
                    l.in_dim
                )));
            }
            rows.extend_from_slice(w);
            match l.bias {
                Some(id) => b.extend_from_slice(value(store, id)?),
                None => b.extend(std::iter::repeat_n(0.0, l.out_dim)),
            }
        }
        let w = if output >= ROW_MIN {
            let mut t = vec![0.0; input * output];
            for o in 0..output {
                for i in 0..input {
                    t[i * output + o] = rows[o * input + i];
                }
            }
            t
        } else {
            rows
        };
        Ok(Self {
            input,
            output,
            w,
            b,
            sparse,
        })
    }

    fn new(store: &ParamStore<f32>, l: &Linear, sparse: bool) -> Result<Self> {
        Self::stack(store, &[l], sparse)
    }

    fn macs(&self) -> usize {
        self.input * self.output
    }

    #[inline(always)]
    fn forward(&self, x: &[f32], idx: &mut [u32], y: &mut [f32]) {
        let (x, y) = (&x[..self.input], &mut y[..self.output]);
        y.copy_from_slice(&self.b);
        if self.output < ROW_MIN {
            for (yo, w) in y.iter_mut().zip(self.w.chunks_exact(self.input)) {
                *yo += dot(w, x);
            }
        } else if self.sparse {
            add_rows_sparse(&self.w, x, idx, y);
        } else {
            add_rows_dense(&self.w, x, y);
        }
    }
}

/// A Gaussian encoder (SPEC §3–4): hidden ReLU layer, then the mean and variance heads as one
/// stacked layer; `y = [mean | softplus(v) + 1e-4]`.
#[derive(Debug, Clone)]
struct Encoder {
    hidden: Dense,
    heads: Dense,
    out: usize,
}

impl Encoder {
    fn new(store: &ParamStore<f32>, e: &GaussianEncoder) -> Result<Self> {
        Ok(Self {
            hidden: Dense::new(store, &e.hidden, false)?,
            heads: Dense::stack(store, &[&e.mean, &e.var], true)?,
            out: e.mean.out_dim,
        })
    }

    fn macs(&self) -> usize {
        self.hidden.macs() + self.heads.macs()
    }

    #[inline(always)]
    fn forward(&self, x: &[f32], h: &mut [f32], idx: &mut [u32], y: &mut [f32]) {
        let h = &mut h[..self.hidden.output];
        self.hidden.forward(x, idx, h);
        relu(h);
        self.heads.forward(h, idx, y);
        softplus_floor(&mut y[self.out..2 * self.out]);
    }
}

/// A transition `M` (SPEC §2 rule 5) packed for one belief: `Mᵀ` input-major for the mean and
/// the propagation matrix `W` (`3m × 3m`, input-major already) for `fact(M, Σ) = cov · W`.
#[derive(Debug, Clone)]
struct Transition {
    mt: Vec<f32>,
    w: Vec<f32>,
}

impl Transition {
    fn new(store: &ParamStore<f32>, id: ParamId, m: usize) -> Result<Self> {
        let matrix = value(store, id)?;
        let ft = FactorizedTransition::new(matrix, m)?;
        let n2 = 2 * m;
        let mut mt = vec![0.0; n2 * n2];
        for o in 0..n2 {
            for i in 0..n2 {
                mt[i * n2 + o] = matrix[o * n2 + i];
            }
        }
        Ok(Self {
            mt,
            w: ft.propagation_matrix().to_vec(),
        })
    }

    /// `y += M x`.
    #[inline(always)]
    fn mean(&self, x: &[f32], y: &mut [f32]) {
        add_rows_dense(&self.mt, x, y);
    }

    /// `y += fact(M, Σ)` for `cov = [σu | σl | σs]`.
    #[inline(always)]
    fn cov(&self, cov: &[f32], y: &mut [f32]) {
        add_rows_dense(&self.w, cov, y);
    }

    /// `y += fact(M, diag var)` (`σs = 0`: the abstract action).
    #[inline(always)]
    fn diag_cov(&self, var: &[f32], y: &mut [f32]) {
        add_rows_dense(&self.w[..var.len() * y.len()], var, y);
    }
}

// ---------------------------------------------------------------------------------------------
// The levels.

/// A slow level `i ≥ 1` (SPEC §4–5): its packed weights and its filter state.
#[derive(Debug, Clone)]
struct SlowStage {
    stride: usize,
    obs_enc: Encoder,
    act_enc: Encoder,
    x: Transition,
    y: Transition,
    /// Coupling to the level above (absent at the top).
    c: Option<Transition>,
    /// `S = elu(θ_s) + 1` on `[u | l]`.
    noise: Vec<f32>,
    /// Task prior of the current window.
    prior_mean: Vec<f32>,
    prior_cov: Vec<f32>,
    /// Task posterior of the last finished window.
    post_mean: Vec<f32>,
    post_cov: Vec<f32>,
    has_post: bool,
    /// Set-update sums of the current window, `Σ 1/ν` and `Σ β/ν` over its observed steps.
    ssum: Vec<f32>,
    psum: Vec<f32>,
    /// Aggregation sums `Σ 1/ρ`, `Σ α/ρ` of the window the next pushed action belongs to.
    act_ssum: Vec<f32>,
    act_psum: Vec<f32>,
    /// Finished abstract actions (mean, variance) by window, `slots` windows kept.
    act_mean: Vec<f32>,
    act_var: Vec<f32>,
    slots: usize,
}

/// The mean and covariance `[σu | σl | σs]` of one factorized belief (SPEC §1).
#[derive(Debug, Clone, Copy)]
pub struct BeliefView<'a> {
    /// `[μu | μl]`, `2m`.
    pub mean: &'a [f32],
    /// `[σu | σl | σs]`, `3m`.
    pub cov: &'a [f32],
}

/// The prediction of the next observation made by one [`Filter::step`]: the decoded fast prior
/// (SPEC §3), in the model's normalized units.
#[derive(Debug, Clone, Copy)]
pub struct StepPrediction<'a> {
    /// Index `t` of the step just taken; the prediction is of `o_{t+1}`.
    pub step: usize,
    /// Predicted mean, `D`.
    pub mean: &'a [f32],
    /// Predicted variance, `D`.
    pub var: &'a [f32],
}

/// Multiply–adds of the streaming filter's products (dense count: ReLU zeros not skipped).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StepCost {
    /// A step with an observation (encoders, update, predict, decoder).
    pub observed_step: usize,
    /// A step without one (predict and decoder).
    pub missing_step: usize,
    /// Each pushed action (control model and every level's abstract-action encoder).
    pub per_action: usize,
    /// Extra work at a step that starts a window of every level (task priors, task terms).
    pub boundary: usize,
}

/// The MTS3 model as a streaming filter: one step at a time, no allocation, the batch path's
/// numbers. See the [module docs](self).
#[derive(Debug, Clone)]
pub struct Filter {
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
    a: Transition,
    c: Option<Transition>,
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
    task_mean: Vec<f32>,
    task_cov: Vec<f32>,
    // Scratch.
    hidden: Vec<f32>,
    idx: Vec<u32>,
    input: Vec<f32>,
    enc_out: Vec<f32>,
    pred_mean: Vec<f32>,
    pred_var: Vec<f32>,
}

impl Filter {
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
        let top = cfg.strides.last().copied().unwrap_or(1);
        if capacity < top {
            return Err(SsmError::Config {
                field: "capacity",
                reason: format!(
                    "{capacity} queued actions cannot hold a whole top window of {top} steps"
                ),
            });
        }
        if cfg.compat.task_posterior {
            return Err(SsmError::Config {
                field: "compat.task_posterior",
                reason: "the task posterior of window k includes observations that arrive later \
                         in the window, so a causal streaming filter cannot condition on it; use \
                         the batch path (Mts3::forward)"
                    .into(),
            });
        }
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
        let noise =
            |id| -> Result<Vec<f32>> { Ok(value(s, id)?.iter().map(|&v| elu1(v)).collect()) };
        let mut slow = Vec::with_capacity(model.slow.len());
        for level in &model.slow {
            let h = level.stride;
            let slots = capacity / h + 2;
            slow.push(SlowStage {
                stride: h,
                obs_enc: Encoder::new(s, &level.obs_encoder)?,
                act_enc: Encoder::new(s, &level.act_encoder)?,
                x: Transition::new(s, level.x, m)?,
                y: Transition::new(s, level.y, m)?,
                c: level.c.map(|c| Transition::new(s, c, m)).transpose()?,
                noise: noise(level.noise)?,
                prior_mean: vec![0.0; n2],
                prior_cov: vec![0.0; n3],
                post_mean: vec![0.0; n2],
                post_cov: vec![0.0; n3],
                has_post: false,
                ssum: vec![0.0; m],
                psum: vec![0.0; m],
                act_ssum: vec![0.0; n2],
                act_psum: vec![0.0; n2],
                act_mean: vec![0.0; slots * n2],
                act_var: vec![0.0; slots * n2],
                slots,
            });
        }
        let widest = [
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
        .unwrap_or(n3);
        let (init_v, init_s) = cfg.initial_belief();
        let mut filter = Self {
            m,
            obs_dim: cfg.obs_dim,
            act_dim: cfg.act_dim,
            init: (init_v as f32, init_s as f32),
            drop_action_covariance: cfg.compat.drop_action_covariance,
            isa: Isa::detect(),
            enc: Encoder::new(s, &f.encoder)?,
            ctl_hidden: Dense::new(s, &f.control.hidden, false)?,
            // After a LayerNorm the hidden values are no longer ReLU zeros.
            ctl_out: Dense::new(s, &f.control.out, ctl_norm.is_none())?,
            ctl_norm,
            dec_mean_hidden: Dense::new(s, &f.decoder.mean_hidden, false)?,
            dec_mean_out: Dense::new(s, &f.decoder.mean_out, true)?,
            dec_var_hidden: Dense::new(s, &f.decoder.var_hidden, false)?,
            dec_var_out: Dense::new(s, &f.decoder.var_out, true)?,
            a: Transition::new(s, f.a, m)?,
            c: f.c.map(|c| Transition::new(s, c, m)).transpose()?,
            q: noise(f.noise)?,
            slow,
            t: 0,
            pushed: 0,
            capacity,
            control: vec![0.0; capacity * n2],
            prior_mean: vec![0.0; n2],
            prior_cov: vec![0.0; n3],
            post_mean: vec![0.0; n2],
            post_cov: vec![0.0; n3],
            task_mean: vec![0.0; n2],
            task_cov: vec![0.0; n3],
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

    /// Starts a new sequence: initial beliefs on every level (SPEC §4), empty action queue.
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
            init(&mut l.post_mean, &mut l.post_cov);
            l.has_post = false;
            for b in [&mut l.ssum, &mut l.psum, &mut l.act_ssum, &mut l.act_psum] {
                b.fill(0.0);
            }
        }
        // Without a task the fast predict's task term is just the process noise.
        self.task_mean.fill(0.0);
        self.task_cov.fill(0.0);
        self.task_cov[..2 * m].copy_from_slice(&self.q);
        self.pred_mean.fill(0.0);
        self.pred_var.fill(0.0);
        self.t = 0;
        self.pushed = 0;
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

    /// Multiply–adds per step, per action and per window boundary of this filter's sizes.
    pub fn cost(&self) -> StepCost {
        let (n2, n3) = (2 * self.m, 3 * self.m);
        let fast_task = if self.c.is_some() {
            n2 * n2 + n3 * n3
        } else {
            0
        };
        let decoder = self.dec_mean_hidden.macs()
            + self.dec_mean_out.macs()
            + self.dec_var_hidden.macs()
            + self.dec_var_out.macs();
        let predict = n2 * n2 + n3 * n3;
        let abs_obs: usize = self.slow.iter().map(|l| l.obs_enc.macs()).sum();
        let abs_act: usize = self.slow.iter().map(|l| l.act_enc.macs()).sum();
        let boundary: usize = self
            .slow
            .iter()
            .map(|l| {
                let up = if l.c.is_some() { n2 * n2 + n3 * n3 } else { 0 };
                n2 * n2 + n3 * n3 + n2 * n2 + n2 * n3 + up
            })
            .sum::<usize>()
            + fast_task;
        StepCost {
            observed_step: self.enc.macs() + abs_obs + predict + decoder,
            missing_step: predict + decoder,
            per_action: self.ctl_hidden.macs() + self.ctl_out.macs() + abs_act,
            boundary,
        }
    }

    /// Queues planned actions (`n × A`, row-major, normalized units), to be applied at the next
    /// `n` steps in order. Computes their control terms and abstract-action encodings now. All
    /// or nothing: on an error nothing is queued.
    pub fn push_actions(&mut self, actions: &[f32]) -> Result<()> {
        let a = self.act_dim;
        if actions.len() % a != 0 {
            return Err(SsmError::Shape {
                what: "planned actions",
                detail: format!("{} values are not whole actions of {a}", actions.len()),
            });
        }
        if let Some(index) = actions.iter().position(|v| !v.is_finite()) {
            return Err(SsmError::NonFinite {
                what: "planned actions",
                index,
            });
        }
        let n = actions.len() / a;
        if self.queued() + n > self.capacity {
            return Err(SsmError::Shape {
                what: "planned actions",
                detail: format!(
                    "{n} more actions overflow the queue ({} of {} queued)",
                    self.queued(),
                    self.capacity
                ),
            });
        }
        for act in actions.chunks_exact(a) {
            match self.isa {
                Isa::Portable => self.push_one(act),
                // SAFETY: `isa` is only set to a level the CPU has (`Isa::detect`).
                #[cfg(target_arch = "x86_64")]
                Isa::Avx2 => unsafe { self.push_one_avx2(act) },
                // SAFETY: as above.
                #[cfg(target_arch = "x86_64")]
                Isa::Avx512 => unsafe { self.push_one_avx512(act) },
            }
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
                return Err(SsmError::Shape {
                    what: "observation",
                    detail: format!("expected {} values, got {}", self.obs_dim, o.len()),
                });
            }
            if let Some(index) = o.iter().position(|v| !v.is_finite()) {
                return Err(SsmError::NonFinite {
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
            return Err(SsmError::Shape {
                what: "planned actions",
                detail,
            });
        }
        match self.isa {
            Isa::Portable => self.advance(obs),
            // SAFETY: `isa` is only set to a level the CPU has (`Isa::detect`).
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => unsafe { self.advance_avx2(obs) },
            // SAFETY: as above.
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => unsafe { self.advance_avx512(obs) },
        }
        if let Some(index) = self
            .pred_mean
            .iter()
            .chain(&self.pred_var)
            .position(|v| !v.is_finite())
        {
            return Err(SsmError::NonFinite {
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

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn advance_avx2(&mut self, obs: Option<&[f32]>) {
        self.advance(obs);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx2,fma")]
    fn advance_avx512(&mut self, obs: Option<&[f32]>) {
        self.advance(obs);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn push_one_avx2(&mut self, act: &[f32]) {
        self.push_one(act);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx2,fma")]
    fn push_one_avx512(&mut self, act: &[f32]) {
        self.push_one(act);
    }

    /// One planned action: its control term into the ring, its abstract-action elements into
    /// each level's aggregation (SPEC §2 rule 4, prior `N(0, 1)`), finished at the window's end.
    #[inline(always)]
    fn push_one(&mut self, act: &[f32]) {
        let s = self.pushed;
        let (a, n2) = (self.act_dim, 2 * self.m);
        let row = &mut self.control[(s % self.capacity) * n2..(s % self.capacity + 1) * n2];
        let h = &mut self.hidden[..self.ctl_hidden.output];
        self.ctl_hidden.forward(act, &mut self.idx, h);
        relu(h);
        if let Some((g, b, eps)) = &self.ctl_norm {
            let inv_n = 1.0 / h.len() as f32;
            let mu = h.iter().copied().sum::<f32>() * inv_n;
            let var = h.iter().map(|&v| (v - mu) * (v - mu)).sum::<f32>() * inv_n;
            let rstd = 1.0 / (var + eps).sqrt();
            for ((v, g), b) in h.iter_mut().zip(g).zip(b) {
                *v = g * ((*v - mu) * rstd) + b;
            }
        }
        self.ctl_out.forward(h, &mut self.idx, row);
        self.input[..a].copy_from_slice(act);
        for l in &mut self.slow {
            let k = s % l.stride;
            self.input[a] = (k as f64 / l.stride as f64) as f32;
            l.act_enc.forward(
                &self.input[..a + 1],
                &mut self.hidden,
                &mut self.idx,
                &mut self.enc_out,
            );
            let (alpha, rho) = self.enc_out.split_at(n2);
            for (((ss, ps), al), r) in l
                .act_ssum
                .iter_mut()
                .zip(&mut l.act_psum)
                .zip(alpha)
                .zip(rho)
            {
                let inv = 1.0 / r;
                *ss += inv;
                *ps += al * inv;
            }
            if k + 1 == l.stride {
                let slot = (s / l.stride) % l.slots;
                let (mean, var) = (
                    &mut l.act_mean[slot * n2..(slot + 1) * n2],
                    &mut l.act_var[slot * n2..(slot + 1) * n2],
                );
                for (((mu, v), ss), ps) in mean
                    .iter_mut()
                    .zip(var)
                    .zip(&mut l.act_ssum)
                    .zip(&mut l.act_psum)
                {
                    *v = 1.0 / (1.0 + *ss);
                    *mu = *v * *ps;
                    (*ss, *ps) = (0.0, 0.0);
                }
            }
        }
        self.pushed += 1;
    }

    /// One step (SPEC §3–5); the caller checked the inputs and the queue.
    #[inline(always)]
    fn advance(&mut self, obs: Option<&[f32]>) {
        let t = self.t;
        let (m, n2, d) = (self.m, 2 * self.m, self.obs_dim);
        let idx = &mut self.idx;

        // 1. Window boundaries, bottom level first: level i's new prior uses level i+1's prior
        //    of the window just ended, before level i+1 itself moves on.
        for i in 0..self.slow.len() {
            let (lower, upper) = self.slow.split_at_mut(i + 1);
            let l = &mut lower[i];
            if t == 0 || t % l.stride != 0 {
                continue;
            }
            let k = t / l.stride;
            let slot = k % l.slots;
            let (am, av) = (
                &l.act_mean[slot * n2..(slot + 1) * n2],
                &l.act_var[slot * n2..(slot + 1) * n2],
            );
            // X·l⁺ + Y·μα (+ C·upper), fact(X, Σ⁺) + fact(Y, diag σα) (+ fact(C, Σup)) + S.
            l.prior_mean.fill(0.0);
            l.x.mean(&l.post_mean, &mut l.prior_mean);
            l.y.mean(am, &mut l.prior_mean);
            l.prior_cov.fill(0.0);
            l.x.cov(&l.post_cov, &mut l.prior_cov);
            if !self.drop_action_covariance {
                l.y.diag_cov(av, &mut l.prior_cov);
            }
            if let (Some(c), Some(up)) = (&l.c, upper.first()) {
                c.mean(&up.prior_mean, &mut l.prior_mean);
                c.cov(&up.prior_cov, &mut l.prior_cov);
            }
            for (v, s) in l.prior_cov[..n2].iter_mut().zip(&l.noise) {
                *v += s;
            }
        }
        if let (Some(c), Some(l1)) = (&self.c, self.slow.first())
            && t % l1.stride == 0
        {
            self.task_mean.fill(0.0);
            c.mean(&l1.prior_mean, &mut self.task_mean);
            self.task_cov.fill(0.0);
            c.cov(&l1.prior_cov, &mut self.task_cov);
            for (v, q) in self.task_cov[..n2].iter_mut().zip(&self.q) {
                *v += q;
            }
        }

        // 2. Observation update (SPEC §2 rule 2), and 3. the abstract observations' sums.
        match obs {
            None => {
                self.post_mean.copy_from_slice(&self.prior_mean);
                self.post_cov.copy_from_slice(&self.prior_cov);
            }
            Some(o) => {
                self.enc
                    .forward(o, &mut self.hidden, idx, &mut self.enc_out);
                let (w, r) = (&self.enc_out[..m], &self.enc_out[m..2 * m]);
                let (mu, ml) = self.prior_mean.split_at(m);
                let (su, rest) = self.prior_cov.split_at(m);
                let (sl, ss) = rest.split_at(m);
                let (qmu, qml) = self.post_mean.split_at_mut(m);
                let (qsu, rest) = self.post_cov.split_at_mut(m);
                let (qsl, qss) = rest.split_at_mut(m);
                for i in 0..m {
                    let inv = 1.0 / (su[i] + r[i]);
                    let e = w[i] - mu[i];
                    qmu[i] = mu[i] + su[i] * e * inv;
                    qml[i] = ml[i] + ss[i] * e * inv;
                    qsu[i] = su[i] * r[i] * inv;
                    qsl[i] = (su[i] * sl[i] - ss[i] * ss[i] + sl[i] * r[i]) * inv;
                    qss[i] = ss[i] * r[i] * inv;
                }
                self.input[..d].copy_from_slice(o);
                for l in &mut self.slow {
                    self.input[d] = ((t % l.stride) as f64 / l.stride as f64) as f32;
                    l.obs_enc.forward(
                        &self.input[..d + 1],
                        &mut self.hidden,
                        idx,
                        &mut self.enc_out,
                    );
                    let (beta, nu) = (&self.enc_out[..m], &self.enc_out[m..2 * m]);
                    for (((ss, ps), b), v) in l.ssum.iter_mut().zip(&mut l.psum).zip(beta).zip(nu) {
                        let inv = 1.0 / v;
                        *ss += inv;
                        *ps += b * inv;
                    }
                }
            }
        }

        // 4. Task-conditional predict with a_t: μ⁻ = A μ⁺ + b(a_t) + C μ_task,
        //    Σ⁻ = fact(A, Σ⁺) + fact(C, Σ_task) + diag(Q).
        let slot = t % self.capacity;
        self.prior_mean
            .copy_from_slice(&self.control[slot * n2..(slot + 1) * n2]);
        self.a.mean(&self.post_mean, &mut self.prior_mean);
        for (p, c) in self.prior_mean.iter_mut().zip(&self.task_mean) {
            *p += c;
        }
        self.prior_cov.copy_from_slice(&self.task_cov);
        self.a.cov(&self.post_cov, &mut self.prior_cov);

        // 5. Decode the prior: the prediction of o_{t+1}.
        let h = &mut self.hidden[..self.dec_mean_hidden.output];
        self.dec_mean_hidden.forward(&self.prior_mean, idx, h);
        relu(h);
        self.dec_mean_out.forward(h, idx, &mut self.pred_mean);
        let h = &mut self.hidden[..self.dec_var_hidden.output];
        self.dec_var_hidden.forward(&self.prior_cov, idx, h);
        relu(h);
        self.dec_var_out.forward(h, idx, &mut self.pred_var);
        softplus_floor(&mut self.pred_var);

        // 6. Window ends: the task update of each finished window (SPEC §2 rule 3).
        for l in &mut self.slow {
            if (t + 1) % l.stride != 0 {
                continue;
            }
            for i in 0..m {
                let (ssum, psum) = (l.ssum[i], l.psum[i]);
                let (mu, ml) = (l.prior_mean[i], l.prior_mean[m + i]);
                let (su, sl, ss) = (l.prior_cov[i], l.prior_cov[m + i], l.prior_cov[2 * m + i]);
                let v = psum - mu * ssum;
                let g = 1.0 / (1.0 + su * ssum);
                l.post_mean[i] = mu + su * g * v;
                l.post_mean[m + i] = ml + ss * g * v;
                l.post_cov[i] = su * g;
                l.post_cov[m + i] = (sl + (su * sl - ss * ss) * ssum) * g;
                l.post_cov[2 * m + i] = ss * g;
            }
            l.has_post = true;
            l.ssum.fill(0.0);
            l.psum.fill(0.0);
        }
        self.t += 1;
    }
}

/// The instruction set the step runs with, chosen once at construction. Rust never contracts
/// `a * b + c` into an FMA and never reorders float sums, so every level gives the same bits
/// (checked by the unit test below); only the vector width differs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Isa {
    /// The baseline target (SSE2 on x86-64).
    Portable,
    /// AVX2: eight lanes.
    #[cfg(target_arch = "x86_64")]
    Avx2,
    /// AVX-512F: sixteen lanes.
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

impl Isa {
    fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            let avx2 =
                std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma");
            if avx2 && std::is_x86_feature_detected!("avx512f") {
                return Self::Avx512;
            }
            if avx2 {
                return Self::Avx2;
            }
        }
        Self::Portable
    }

    /// Every level this CPU can run.
    #[cfg(test)]
    fn available() -> Vec<Self> {
        let mut v = vec![Self::Portable];
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                v.push(Self::Avx2);
                if std::is_x86_feature_detected!("avx512f") {
                    v.push(Self::Avx512);
                }
            }
        }
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Compat, ModelConfig};

    /// The portable, AVX2 and AVX-512 versions of the step give identical bits.
    #[test]
    fn every_instruction_set_gives_the_same_bits() {
        let cfg = ModelConfig {
            obs_dim: 3,
            act_dim: 2,
            latent: 9,
            strides: vec![4, 8],
            encoder_hidden: 21,
            control_hidden: 19,
            abstract_hidden: 23,
            decoder_hidden: 25,
            compat: Compat {
                control_layer_norm: true,
                ..Compat::default()
            },
            coupling_init: crate::CouplingInit::SameAsTransition,
            ..ModelConfig::default()
        }
        .check()
        .unwrap();
        let model = Mts3::<f32>::new(cfg, 4).unwrap();
        let run = |isa: Isa| {
            let mut f = Filter::new(&model).unwrap();
            f.isa = isa;
            let mut out = Vec::new();
            for t in 0..40usize {
                let a = [(t as f32 * 0.3).sin(), (t as f32 * 0.7).cos()];
                f.push_actions(&a).unwrap();
                if t >= 15 {
                    let o = [(t as f32).sin(), 0.5, -(t as f32 * 0.2).cos()];
                    let p = f.step((t % 3 != 0).then_some(&o[..])).unwrap();
                    out.extend(p.mean.iter().chain(p.var).map(|v| v.to_bits()));
                }
            }
            out
        };
        let levels = Isa::available();
        let want = run(Isa::Portable);
        assert_eq!(want.len(), 25 * 6);
        for isa in levels {
            assert_eq!(run(isa), want, "{isa:?}");
        }
    }
}
