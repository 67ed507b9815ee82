//! The Multi-Transformer baseline (paper §5 (c), appendix E.5, Algorithm 1 "MultiStep
//! Transformer"): an encoder–decoder Transformer with a direct multi-step Gaussian output —
//! the steps to be predicted are fed zero observations and their actions, never the model's
//! own predictions, and all of them are predicted in one pass (paper: width 128, 2 encoder
//! layers, 1 decoder layer, 4 heads).
//!
//! # Algorithm 1 on the forecaster contract
//! Algorithm 1 takes `S` context steps `X_inp = [o_inp, a_inp]` and `O` steps to predict
//! `X_pred = [0, a_pred]`; the encoder reads `X_inp`, the decoder reads `[X_inp; X_pred]` and
//! cross-attends to the encoder's output, and an MLP maps each decoder row to a prediction. A
//! forecaster instead gets `T` steps with a flag per step, observed steps anywhere (the
//! trainer's window masks clear whole windows throughout the sequence), and row `t` must
//! predict `o_{t+1}` from the observations of steps `≤ t` only. The mapping:
//!
//! * **Tokens.** Step `t`'s token is `[o_t·m_t, m_t, a_t]`: an observed step is a context
//!   token of `X_inp` (plus its flag), an unobserved one is a token of `X_pred` — zeros and its
//!   action. The flag tells the two apart wherever they fall. Encoder and decoder read the same
//!   `T` tokens through one embedding (Algorithm 1's `Embed`, lines 5 and 9) plus the
//!   positional encoding; under the protocol of `mts3_train::predict` (the first
//!   `context_windows·H` steps observed) this is exactly `X_enc = X_inp` followed by `X_pred`.
//! * **Masks.** Every attention is causal: encoder self-attention, decoder self-attention and
//!   decoder-to-encoder cross-attention all let row `t` see rows `≤ t` only. In training an
//!   observed step may follow `t`, and any attention from row `t` to a row `s > t` — in either
//!   stack, at any depth — would carry `o_s` into row `t`'s prediction. The cross-attention
//!   must be causal too, because encoder row `s` summarises `o_s` (a mask on the encoder side
//!   alone would not do). Future actions are therefore not seen either: a mask that let row
//!   `t` see action tokens of later steps but not their observations would need separate
//!   action tokens, and `o_{t+1}` depends on actions up to `a_t` only, which row `t` sees.
//! * **Output.** Line 14's MLP is one ReLU layer (`head_hidden` wide) and the Gaussian head of
//!   the other baselines (mean, variance `softplus + 1e-4`), trained by the NLL of the
//!   trainer — the probabilistic form of the direct multi-step loss.
//!
//! What stays of Algorithm 1 is what makes it a direct multi-step model: over an unobserved
//! horizon nothing is fed back, each horizon row is predicted from the context and the actions
//! in the same single pass. One difference: the paper's decoder attends to an encoder of the
//! `S` context tokens only; here encoder rows of unobserved steps (zeros, flag 0 and the
//! action) are attended too, which adds action information and no observation.

use mts3_kernels::Real;
use mts3_nn::{Linear, ParamStore, Tape, Var};
use mts3_train::{Forecaster, Result, SeqBatch};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{
    GaussianHead, Layer, batch_to_time_major, check_heads, check_sizes, embed, positions,
    token_width, tokens,
};
use crate::window::{Window, check_steps};

/// The Multi-Transformer's hyperparameters; [`Default`] is the paper's Half-Cheetah setting
/// (appendix E: width 128, 2 encoder layers, 1 decoder layer, 4 heads; learning rate 1e-5,
/// see [`MultiTransformerConfig::paper_lr`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MultiTransformerConfig {
    /// Observation channels `D`.
    pub obs_dim: usize,
    /// Action channels `A`.
    pub act_dim: usize,
    /// The window `H` of the imputation masks and of the evaluation context (default 30).
    pub window: usize,
    /// Embedding (model) width `d_k` (paper 128 / 64 by dataset).
    pub embed: usize,
    /// Encoder layers `N` (paper 2; 4 for the wheeled robot).
    pub encoder_layers: usize,
    /// Decoder layers `M` (paper 1; 2 for the wheeled robot).
    pub decoder_layers: usize,
    /// Attention heads, dividing `embed` (paper 4).
    pub heads: usize,
    /// Width of each layer's feed-forward network (the paper does not say; `4·embed`).
    pub ff_hidden: usize,
    /// Hidden width of the output MLP (Algorithm 1, line 14; the paper does not say).
    pub head_hidden: usize,
}

impl Default for MultiTransformerConfig {
    fn default() -> Self {
        Self {
            obs_dim: 0,
            act_dim: 0,
            window: 30,
            embed: 128,
            encoder_layers: 2,
            decoder_layers: 1,
            heads: 4,
            ff_hidden: 4 * 128,
            head_hidden: 128,
        }
    }
}

/// The paper's Multi-Transformer rows of appendix E: (dataset, width, encoder layers, decoder
/// layers, learning rate); every dataset uses 4 heads.
const PAPER: &[(&str, usize, usize, usize, f64)] = &[
    ("half-cheetah", 128, 2, 1, 1e-5),
    ("franka-kitchen", 64, 2, 1, 1e-5),
    ("maze2d", 128, 2, 1, 1e-5),
    ("panda", 64, 2, 1, 2e-5),
    ("hydraulic", 64, 2, 1, 5e-5),
    ("mobile-robot", 64, 4, 2, 5e-5),
];

impl MultiTransformerConfig {
    /// The paper's setting for the dataset `name` (the names of `mts3_train::presets`:
    /// `half-cheetah`, `franka-kitchen`, `maze2d`, `panda`, `hydraulic`, `mobile-robot`), with
    /// the preset's window; `obs_dim` and `act_dim` are left 0 for the data to fill in.
    pub fn for_dataset(name: &str) -> Option<Self> {
        let &(_, embed, enc, dec, _) = PAPER.iter().find(|r| r.0 == name)?;
        let window = mts3_train::preset(name).ok()?.window;
        Some(Self {
            window,
            embed,
            encoder_layers: enc,
            decoder_layers: dec,
            ff_hidden: 4 * embed,
            head_hidden: embed,
            ..Self::default()
        })
    }

    /// The paper's Adam learning rate for the dataset `name` (appendix E), for `TrainConfig::lr`.
    pub fn paper_lr(name: &str) -> Option<f64> {
        PAPER.iter().find(|r| r.0 == name).map(|r| r.4)
    }

    /// Validates every field.
    ///
    /// # Errors
    /// [`mts3_train::ModelError::Config`] naming the field: a size of 0 or above 1 000 000, or
    /// `heads` not dividing `embed`.
    pub fn check(self) -> Result<CheckedMultiTransformerConfig> {
        check_sizes(&[
            ("obs_dim", self.obs_dim),
            ("act_dim", self.act_dim),
            ("window", self.window),
            ("embed", self.embed),
            ("encoder_layers", self.encoder_layers),
            ("decoder_layers", self.decoder_layers),
            ("heads", self.heads),
            ("ff_hidden", self.ff_hidden),
            ("head_hidden", self.head_hidden),
        ])?;
        Window::new(self.window, "window")?;
        check_heads(self.embed, self.heads)?;
        // Decoder layers attend twice (self and cross): count them twice.
        let layers = self
            .encoder_layers
            .saturating_add(self.decoder_layers.saturating_mul(2));
        super::check_memory(self.embed, layers, self.ff_hidden)?;
        Ok(CheckedMultiTransformerConfig(self))
    }
}

/// A [`MultiTransformerConfig`] whose values have been checked.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckedMultiTransformerConfig(MultiTransformerConfig);

impl std::ops::Deref for CheckedMultiTransformerConfig {
    type Target = MultiTransformerConfig;
    fn deref(&self) -> &MultiTransformerConfig {
        &self.0
    }
}

impl CheckedMultiTransformerConfig {
    /// The unchecked config (to save).
    pub fn as_config(&self) -> &MultiTransformerConfig {
        &self.0
    }
}

/// The Multi-Transformer with its parameters (`"mtf.embed"`, `"mtf.enc{i}.…"`,
/// `"mtf.dec{i}.…"`, `"mtf.head.hidden"`, `"mtf.head.mean"`, `"mtf.head.var"`).
#[derive(Debug)]
pub struct MultiTransformer<T: Real> {
    config: CheckedMultiTransformerConfig,
    /// Parameters, by name.
    pub store: ParamStore<T>,
    embedding: Linear,
    encoder: Vec<Layer<T>>,
    decoder: Vec<Layer<T>>,
    hidden: Linear,
    head: GaussianHead,
}

impl<T: Real> MultiTransformer<T> {
    /// Registers the parameters, initialised from `seed` (PyTorch's default initialisation).
    ///
    /// # Errors
    /// [`mts3_train::ModelError::Nn`] if a layer refuses its sizes (not for a checked config).
    pub fn new(config: CheckedMultiTransformerConfig, seed: u64) -> Result<Self> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut store = ParamStore::new();
        let (d, w) = (config.embed, token_width(config.obs_dim, config.act_dim));
        let embedding = Linear::new(&mut store, "mtf.embed", w, d, true, &mut rng)?;
        let mut stack = |prefix: &str, n: usize, cross: bool, store: &mut ParamStore<T>| {
            (0..n)
                .map(|i| {
                    let name = format!("{prefix}{i}");
                    Layer::new(
                        store,
                        &name,
                        d,
                        config.heads,
                        config.ff_hidden,
                        cross,
                        &mut rng,
                    )
                })
                .collect::<Result<Vec<_>>>()
        };
        let encoder = stack("mtf.enc", config.encoder_layers, false, &mut store)?;
        let decoder = stack("mtf.dec", config.decoder_layers, true, &mut store)?;
        let hidden = Linear::new(
            &mut store,
            "mtf.head.hidden",
            d,
            config.head_hidden,
            true,
            &mut rng,
        )?;
        let head = GaussianHead::new(
            &mut store,
            "mtf.head",
            config.head_hidden,
            config.obs_dim,
            &mut rng,
        )?;
        Ok(Self {
            config,
            store,
            embedding,
            encoder,
            decoder,
            hidden,
            head,
        })
    }

    /// The checked configuration.
    pub fn config(&self) -> &CheckedMultiTransformerConfig {
        &self.config
    }

    /// Records the forecast of `batch` with the parameters `store` (see the forecaster
    /// contract, [`Forecaster::forward_with`]): one pass of the causal encoder and decoder over
    /// the tokens, every row's `(mean, var)`, `T·B × D` time-major.
    ///
    /// # Errors
    /// Shape errors for a batch that does not fit; [`mts3_train::ModelError::Nn`] when a layer
    /// overflows.
    pub fn forward_with(
        &self,
        store: &ParamStore<T>,
        tape: &mut Tape<T>,
        batch: &SeqBatch<T>,
    ) -> Result<(Var, Var)> {
        batch.check_dims(self.config.obs_dim, self.config.act_dim)?;
        check_steps(batch.steps)?;
        let (b_len, t_len) = (batch.batch, batch.steps);
        let x = tokens(batch);
        let pe = positions::<T>(b_len, t_len, self.config.embed);
        let x0 = embed(tape, store, &self.embedding, &x, &pe)?;
        let mut memory = x0;
        for layer in &self.encoder {
            memory = layer.forward(tape, store, memory, None, b_len)?;
        }
        let mut h = x0;
        for layer in &self.decoder {
            h = layer.forward(tape, store, h, Some(memory), b_len)?;
        }
        let h = batch_to_time_major(tape, h, b_len, t_len)?;
        let h = self.hidden.forward_relu(tape, store, h)?;
        self.head.forward(tape, store, h)
    }
}

impl Forecaster for MultiTransformer<f32> {
    fn kind(&self) -> &'static str {
        "multi-transformer"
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
        MultiTransformer::forward_with(self, store, tape, batch)
    }

    fn config_value(&self) -> Result<serde_json::Value> {
        serde_json::to_value(self.config.as_config()).map_err(mts3_train::ModelError::config_json)
    }

    fn attention_bytes(&self, steps: usize) -> Option<u64> {
        // The decoder layers attend twice: to themselves and to the encoder.
        let c = self.config.as_config();
        Some(super::attention_bytes(
            steps,
            c.heads,
            c.encoder_layers + 2 * c.decoder_layers,
        ))
    }
}
