//! Sinusoidal positional encoding and Transformer encoder / decoder blocks (Vaswani et al.,
//! 2017, §3.1 and §3.5), post-norm as PyTorch's default (`norm_first = False`):
//!
//! encoder: x ← LN(x + SelfAttn(x)); x ← LN(x + FF(x))
//! decoder: x ← LN(x + CausalSelfAttn(x)); x ← LN(x + CrossAttn(x, memory)); x ← LN(x + FF(x))
//!
//! with FF(x) = W₂ ReLU(W₁ x + b₁) + b₂. Dropout is left out (these are deterministic baselines).

use rand::Rng;

use super::{LayerNorm, Linear, MultiHeadAttention};
use crate::error::{NnError, Result};
use crate::params::ParamStore;
use crate::tape::{Tape, Var};
use crate::tensor::Tensor;
use mts3_kernels::Real;

/// PE(t, 2i) = sin(t / 10000^{2i/d}), PE(t, 2i+1) = cos(t / 10000^{2i/d}) (§3.5), repeated for
/// `batch` sequences: a `batch·len × dim` tensor matching the batch-major sequence layout.
pub fn sinusoidal_encoding<T: Real>(batch: usize, len: usize, dim: usize) -> Tensor<T> {
    Tensor::from_fn(batch * len, dim, |r, j| {
        let t = (r % len) as f64;
        let freq = (10000f64).powf(-((j - j % 2) as f64) / dim as f64);
        T::from_f64(if j % 2 == 0 {
            (t * freq).sin()
        } else {
            (t * freq).cos()
        })
    })
}

/// The position-wise feed-forward network FF(x) = W₂ ReLU(W₁x + b₁) + b₂.
#[derive(Clone, Copy, Debug)]
struct FeedForward {
    l1: Linear,
    l2: Linear,
}

impl FeedForward {
    fn new<T: Real>(
        store: &mut ParamStore<T>,
        name: &str,
        dim: usize,
        hidden: usize,
        rng: &mut impl Rng,
    ) -> Result<Self> {
        Ok(Self {
            l1: Linear::new(store, &format!("{name}.linear1"), dim, hidden, true, rng)?,
            l2: Linear::new(store, &format!("{name}.linear2"), hidden, dim, true, rng)?,
        })
    }
    fn forward<T: Real>(&self, tape: &mut Tape<T>, store: &ParamStore<T>, x: Var) -> Result<Var> {
        let h = self.l1.forward(tape, store, x)?;
        let h = tape.relu(h)?;
        self.l2.forward(tape, store, h)
    }
}

fn check_dims(dim: usize, heads: usize, ff: usize) -> Result<()> {
    if dim == 0 || ff == 0 || heads == 0 || dim % heads != 0 {
        return Err(NnError::InvalidHyper {
            name: "transformer",
            reason: format!("dim {dim}, heads {heads}, ff {ff}"),
        });
    }
    Ok(())
}

/// One Transformer encoder layer (self-attention + feed-forward, post-norm).
#[derive(Clone, Debug)]
pub struct TransformerEncoderBlock<T: Real> {
    /// Self-attention.
    pub attn: MultiHeadAttention<T>,
    ff: FeedForward,
    norm1: LayerNorm,
    norm2: LayerNorm,
    /// Mask future positions in the self-attention (for autoregressive encoders).
    pub causal: bool,
}

impl<T: Real> TransformerEncoderBlock<T> {
    /// Registers a layer of width `dim`, `heads` heads, feed-forward width `ff`.
    pub fn new(
        store: &mut ParamStore<T>,
        name: &str,
        dim: usize,
        heads: usize,
        ff: usize,
        batch: usize,
        causal: bool,
        rng: &mut impl Rng,
    ) -> Result<Self> {
        check_dims(dim, heads, ff)?;
        Ok(Self {
            attn: MultiHeadAttention::new(
                store,
                &format!("{name}.self_attn"),
                dim,
                heads,
                batch,
                rng,
            )?,
            ff: FeedForward::new(store, name, dim, ff, rng)?,
            norm1: LayerNorm::new(store, &format!("{name}.norm1"), dim, 1e-5)?,
            norm2: LayerNorm::new(store, &format!("{name}.norm2"), dim, 1e-5)?,
            causal,
        })
    }

    /// `x` is `B·T × dim`.
    pub fn forward(&self, tape: &mut Tape<T>, store: &ParamStore<T>, x: Var) -> Result<Var> {
        let a = self.attn.forward(tape, store, x, x, self.causal)?;
        let x = tape.add(x, a)?;
        let x = self.norm1.forward(tape, store, x)?;
        let f = self.ff.forward(tape, store, x)?;
        let x = tape.add(x, f)?;
        self.norm2.forward(tape, store, x)
    }
}

/// One Transformer decoder layer (causal self-attention, cross-attention, feed-forward).
#[derive(Clone, Debug)]
pub struct TransformerDecoderBlock<T: Real> {
    /// Causal self-attention.
    pub self_attn: MultiHeadAttention<T>,
    /// Attention over the encoder memory.
    pub cross_attn: MultiHeadAttention<T>,
    ff: FeedForward,
    norm1: LayerNorm,
    norm2: LayerNorm,
    norm3: LayerNorm,
}

impl<T: Real> TransformerDecoderBlock<T> {
    /// Registers a layer of width `dim`, `heads` heads, feed-forward width `ff`.
    pub fn new(
        store: &mut ParamStore<T>,
        name: &str,
        dim: usize,
        heads: usize,
        ff: usize,
        batch: usize,
        rng: &mut impl Rng,
    ) -> Result<Self> {
        check_dims(dim, heads, ff)?;
        Ok(Self {
            self_attn: MultiHeadAttention::new(
                store,
                &format!("{name}.self_attn"),
                dim,
                heads,
                batch,
                rng,
            )?,
            cross_attn: MultiHeadAttention::new(
                store,
                &format!("{name}.multihead_attn"),
                dim,
                heads,
                batch,
                rng,
            )?,
            ff: FeedForward::new(store, name, dim, ff, rng)?,
            norm1: LayerNorm::new(store, &format!("{name}.norm1"), dim, 1e-5)?,
            norm2: LayerNorm::new(store, &format!("{name}.norm2"), dim, 1e-5)?,
            norm3: LayerNorm::new(store, &format!("{name}.norm3"), dim, 1e-5)?,
        })
    }

    /// `x` is `B·Tq × dim` (targets), `memory` is `B·Tk × dim` (encoder output).
    pub fn forward(
        &self,
        tape: &mut Tape<T>,
        store: &ParamStore<T>,
        x: Var,
        memory: Var,
    ) -> Result<Var> {
        let a = self.self_attn.forward(tape, store, x, x, true)?;
        let x = tape.add(x, a)?;
        let x = self.norm1.forward(tape, store, x)?;
        let c = self.cross_attn.forward(tape, store, x, memory, false)?;
        let x = tape.add(x, c)?;
        let x = self.norm2.forward(tape, store, x)?;
        let f = self.ff.forward(tape, store, x)?;
        let x = tape.add(x, f)?;
        self.norm3.forward(tape, store, x)
    }
}
