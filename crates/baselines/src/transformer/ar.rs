//! The AR-Transformer baseline (paper §5 (c), appendix E.5): "a GPT-like autoregressive
//! version of transformers except that for the autoregressive input we also concatenate the
//! actions to make action conditional predictions".
//!
//! A causal decoder-only stack (`layers` post-norm layers of causal self-attention and a
//! feed-forward network, paper: width 96, 4 layers, 4 heads) over one token per step
//! `x_t = [õ_t, m_t, a_t]` (linear embedding plus positional encoding), and a Gaussian head on
//! every row: row `t` predicts `o_{t+1}` from the tokens of steps `≤ t` (the causal mask).
//!
//! # The rollout
//! Where step `t`'s flag `m_t` is set, `õ_t = o_t`. Where it is clear, `õ_t` is the model's own
//! predicted mean of `o_t` — the output of row `t − 1` — so that over an unobserved horizon the
//! model rolls out autoregressively on its own means (`õ_0 = 0` for an unobserved first step,
//! which has no prediction). The flag stays clear, so the model can tell its own predictions
//! from observations.
//!
//! Every unobserved step needs the step before it, so the rollout is sequential. Instead of
//! re-running the sequence for every unobserved step (`O(T)` forwards of up to `T` tokens, so
//! `O(T²)` token passes) it decodes with the self-attention keys and values of earlier steps
//! cached (a `KvCache` per layer), in blocks: a block ends before each step that is
//! unobserved in some sequence, so the observed context is decoded as one block and an
//! unobserved stretch one step at a time, each step costing one token's projections per layer
//! and its attention over the cached steps. Up to the last unobserved step the rollout does the
//! arithmetic of one forward pass (no backward), in as many sequential blocks as there are
//! unobserved steps; it is skipped when every step after the first is observed. Its price is
//! the small products of one-step blocks: at the paper's widths (96, 4 layers, 4 heads), one
//! batch of 4 sequences × 450 steps with half the steps masked at random (so nearly every step
//! is a block) added 0.8 s of rollout to 0.4 s for the recorded forward and 0.85 s for
//! forward + backward, about twice that on a busier run (`cargo test -p mts3-baselines --test
//! transformers paper_width -- --ignored --nocapture`, the workspace's optimised debug profile,
//! a shared 2-core machine).
//!
//! # Training: the rollout is detached
//! With the trainer's window masks, masked steps are fed the model's own means as above (the
//! same function serves training and prediction, so the model is trained on the inputs it will
//! see in a rollout), but those means are computed as values, outside the tape: no gradient
//! flows through the fed-back means. Recording them would put one graph per unobserved step on
//! the tape (memory `O(T · layers · width)` per step for the cached keys alone) and turn the
//! backward into back-propagation through the whole rollout; the paper trains the model by the
//! NLL of each next observation given its inputs, which is what the detached rollout gives.

use mts3_kernels::Real;
use mts3_nn::{Linear, ParamStore, Tape, Tensor, Var};
use mts3_train::{Forecaster, Result, SeqBatch};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{
    GaussianHead, KvCache, Layer, batch_to_time_major, check_heads, check_sizes, embed, positions,
    token_width, tokens,
};
use crate::window::{Window, check_steps};

/// The AR-Transformer's hyperparameters; [`Default`] is the paper's Half-Cheetah setting
/// (appendix E: embedding 96, 4 decoder layers, 4 heads; learning rate 1e-5, see
/// [`ArTransformerConfig::paper_lr`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArTransformerConfig {
    /// Observation channels `D`.
    pub obs_dim: usize,
    /// Action channels `A`.
    pub act_dim: usize,
    /// The window `H` of the imputation masks and of the evaluation context (default 30).
    pub window: usize,
    /// Embedding (model) width (paper 96 / 64 / 128 by dataset).
    pub embed: usize,
    /// Decoder layers (paper 4).
    pub layers: usize,
    /// Attention heads, dividing `embed` (paper 4).
    pub heads: usize,
    /// Width of each layer's feed-forward network (the paper does not say; GPT's `4·embed`).
    pub ff_hidden: usize,
}

impl Default for ArTransformerConfig {
    fn default() -> Self {
        Self {
            obs_dim: 0,
            act_dim: 0,
            window: 30,
            embed: 96,
            layers: 4,
            heads: 4,
            ff_hidden: 4 * 96,
        }
    }
}

/// The paper's AR-Transformer rows of appendix E: (dataset, embedding, learning rate); every
/// dataset uses 4 decoder layers and 4 heads.
const PAPER: &[(&str, usize, f64)] = &[
    ("half-cheetah", 96, 1e-5),
    ("franka-kitchen", 64, 5e-5),
    ("maze2d", 96, 5e-5),
    ("panda", 64, 5e-5),
    ("hydraulic", 96, 1e-5),
    ("mobile-robot", 128, 5e-5),
];

impl ArTransformerConfig {
    /// The paper's setting for the dataset `name` (the names of `mts3_train::presets`:
    /// `half-cheetah`, `franka-kitchen`, `maze2d`, `panda`, `hydraulic`, `mobile-robot`), with
    /// the preset's window; `obs_dim` and `act_dim` are left 0 for the data to fill in.
    pub fn for_dataset(name: &str) -> Option<Self> {
        let &(_, embed, _) = PAPER.iter().find(|r| r.0 == name)?;
        let window = mts3_train::preset(name).ok()?.window;
        Some(Self {
            window,
            embed,
            ff_hidden: 4 * embed,
            ..Self::default()
        })
    }

    /// The paper's Adam learning rate for the dataset `name` (appendix E), for `TrainConfig::lr`.
    pub fn paper_lr(name: &str) -> Option<f64> {
        PAPER.iter().find(|r| r.0 == name).map(|r| r.2)
    }

    /// Validates every field.
    ///
    /// # Errors
    /// [`mts3_train::ModelError::Config`] naming the field: a size of 0 or above 1 000 000, or
    /// `heads` not dividing `embed`.
    pub fn check(self) -> Result<CheckedArTransformerConfig> {
        check_sizes(&[
            ("obs_dim", self.obs_dim),
            ("act_dim", self.act_dim),
            ("window", self.window),
            ("embed", self.embed),
            ("layers", self.layers),
            ("heads", self.heads),
            ("ff_hidden", self.ff_hidden),
        ])?;
        Window::new(self.window, "window")?;
        check_heads(self.embed, self.heads)?;
        super::check_memory(self.embed, self.layers, self.ff_hidden)?;
        Ok(CheckedArTransformerConfig(self))
    }
}

/// An [`ArTransformerConfig`] whose values have been checked.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckedArTransformerConfig(ArTransformerConfig);

impl std::ops::Deref for CheckedArTransformerConfig {
    type Target = ArTransformerConfig;
    fn deref(&self) -> &ArTransformerConfig {
        &self.0
    }
}

impl CheckedArTransformerConfig {
    /// The unchecked config (to save).
    pub fn as_config(&self) -> &ArTransformerConfig {
        &self.0
    }
}

/// The AR-Transformer with its parameters (`"artf.embed"`, `"artf.layer{i}.…"`,
/// `"artf.head.mean"`, `"artf.head.var"`).
#[derive(Debug)]
pub struct ArTransformer<T: Real> {
    config: CheckedArTransformerConfig,
    /// Parameters, by name.
    pub store: ParamStore<T>,
    embedding: Linear,
    layers: Vec<Layer<T>>,
    head: GaussianHead,
}

impl<T: Real> ArTransformer<T> {
    /// Registers the parameters, initialised from `seed` (PyTorch's default initialisation).
    ///
    /// # Errors
    /// [`mts3_train::ModelError::Nn`] if a layer refuses its sizes (not for a checked config).
    pub fn new(config: CheckedArTransformerConfig, seed: u64) -> Result<Self> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut store = ParamStore::new();
        let (d, w) = (config.embed, token_width(config.obs_dim, config.act_dim));
        let embedding = Linear::new(&mut store, "artf.embed", w, d, true, &mut rng)?;
        let layers = (0..config.layers)
            .map(|i| {
                let name = format!("artf.layer{i}");
                Layer::new(
                    &mut store,
                    &name,
                    d,
                    config.heads,
                    config.ff_hidden,
                    false,
                    &mut rng,
                )
            })
            .collect::<Result<Vec<_>>>()?;
        let head = GaussianHead::new(&mut store, "artf.head", d, config.obs_dim, &mut rng)?;
        Ok(Self {
            config,
            store,
            embedding,
            layers,
            head,
        })
    }

    /// The checked configuration.
    pub fn config(&self) -> &CheckedArTransformerConfig {
        &self.config
    }

    /// Records the forecast of `batch` with the parameters `store` (see the forecaster
    /// contract, [`Forecaster::forward_with`]): the detached rollout fills the unobserved
    /// steps' tokens with the model's own means, then one causal pass over all tokens gives
    /// every row's `(mean, var)`, `T·B × D` time-major.
    ///
    /// # Errors
    /// Shape errors for a batch that does not fit; [`mts3_train::ModelError::Nn`] when the
    /// rollout or a layer overflows.
    pub fn forward_with(
        &self,
        store: &ParamStore<T>,
        tape: &mut Tape<T>,
        batch: &SeqBatch<T>,
    ) -> Result<(Var, Var)> {
        batch.check_dims(self.config.obs_dim, self.config.act_dim)?;
        check_steps(batch.steps)?;
        let (b_len, t_len) = (batch.batch, batch.steps);
        let mut x = tokens(batch);
        self.rollout(store, &mut x, batch)?;
        let pe = positions::<T>(b_len, t_len, self.config.embed);
        let mut h = embed(tape, store, &self.embedding, &x, &pe)?;
        for layer in &self.layers {
            h = layer.forward(tape, store, h, None, b_len)?;
        }
        let h = batch_to_time_major(tape, h, b_len, t_len)?;
        self.head.forward(tape, store, h)
    }

    /// The tokens `[õ_t, m_t, a_t]` that [`forward_with`](Self::forward_with) reads after its
    /// rollout, batch-major (`B·T × (D + 1 + A)`, row `b·T + t`): the own means fed back at
    /// the unobserved steps, to check them against the recorded pass.
    ///
    /// # Errors
    /// As [`forward_with`](Self::forward_with).
    pub fn rolled_out_tokens(
        &self,
        store: &ParamStore<T>,
        batch: &SeqBatch<T>,
    ) -> Result<Tensor<T>> {
        batch.check_dims(self.config.obs_dim, self.config.act_dim)?;
        check_steps(batch.steps)?;
        let mut x = tokens(batch);
        self.rollout(store, &mut x, batch)?;
        Ok(x)
    }

    /// Writes the model's own mean of `o_t` into the observation columns of every unobserved
    /// step `t ≥ 1`'s token in `x` (batch-major tokens of `batch`), one step at a time with
    /// cached keys and values, as values only (on a scratch tape).
    fn rollout(&self, store: &ParamStore<T>, x: &mut Tensor<T>, batch: &SeqBatch<T>) -> Result<()> {
        let (b_len, t_len) = (batch.batch, batch.steps);
        let unobserved = |t: usize| (0..b_len).any(|b| !batch.observed[t * b_len + b]);
        let Some(last) = (1..t_len).rev().find(|&t| unobserved(t)) else {
            return Ok(());
        };
        let (dim, d) = (self.config.embed, self.config.obs_dim);
        let w = x.cols();
        let mut caches: Vec<KvCache<T>> = (0..self.layers.len())
            .map(|_| KvCache::new(b_len, last, dim))
            .collect();
        let pe = positions::<T>(1, t_len, dim);
        // One recording for the whole rollout: the tape reads each parameter once (a reset per
        // block would copy every weight again at every step, which dominated the rollout's
        // time); its values are about as many as the recorded pass's.
        let mut tape = Tape::new();
        // Blocks of steps decoded together: a block ends before every step whose token waits
        // for the step before it (an unobserved step of some sequence), so the observed
        // context is one block and an unobserved stretch one step per block.
        let mut t0 = 0;
        while t0 < last {
            let t1 = (t0 + 1..last).find(|&t| unobserved(t)).unwrap_or(last);
            let len = t1 - t0;
            let mut xb = Tensor::zeros(b_len * len, w);
            let mut peb = Tensor::zeros(b_len * len, dim);
            for b in 0..b_len {
                let src = (b * t_len + t0) * w;
                xb.as_mut_slice()[b * len * w..(b + 1) * len * w]
                    .copy_from_slice(&x.as_slice()[src..src + len * w]);
                peb.as_mut_slice()[b * len * dim..(b + 1) * len * dim]
                    .copy_from_slice(&pe.as_slice()[t0 * dim..t1 * dim]);
            }
            let mut h = embed(&mut tape, store, &self.embedding, &xb, &peb)?;
            for (layer, cache) in self.layers.iter().zip(&mut caches) {
                h = layer.block(&mut tape, store, h, cache, t0, len)?;
            }
            // Only the block's last row feeds a token: step t1's (unobserved somewhere); the
            // rows before it predict steps observed everywhere.
            let mean = self.head.mean(&mut tape, store, h)?;
            let m = tape.value(mean)?.as_slice();
            let xs = x.as_mut_slice();
            for b in 0..b_len {
                if !batch.observed[t1 * b_len + b] {
                    let (dst, src) = ((b * t_len + t1) * w, (b * len + len - 1) * d);
                    xs[dst..dst + d].copy_from_slice(&m[src..src + d]);
                }
            }
            t0 = t1;
        }
        Ok(())
    }
}

impl Forecaster for ArTransformer<f32> {
    fn kind(&self) -> &'static str {
        "ar-transformer"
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
        self.config.window.min(steps).max(1)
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
        ArTransformer::forward_with(self, store, tape, batch)
    }

    fn config_value(&self) -> Result<serde_json::Value> {
        serde_json::to_value(self.config.as_config()).map_err(mts3_train::ModelError::config_json)
    }

    fn attention_bytes(&self, steps: usize) -> Option<u64> {
        let c = self.config.as_config();
        Some(super::attention_bytes(steps, c.heads, c.layers))
    }
}
