//! Layers: plain structs holding [`crate::ParamId`] handles into a [`crate::ParamStore`], each
//! with a `forward` that records onto a [`crate::Tape`] (the backward is the tape's).

mod activation;
mod attention;
mod gru;
mod gru_seq;
mod layer_norm;
mod linear;
mod lstm;
mod mlp;
mod transformer;

pub use activation::Activation;
pub use attention::{AttentionOp, MultiHeadAttention};
pub use gru::{Gru, GruCell, GruCellOp};
pub use gru_seq::GruSeqOp;
pub use layer_norm::LayerNorm;
pub use linear::Linear;
pub use lstm::{Lstm, LstmCell, LstmCellOp};
pub use mlp::Mlp;
pub use transformer::{TransformerDecoderBlock, TransformerEncoderBlock, sinusoidal_encoding};

use crate::tensor::Tensor;
use mts3_kernels::Real;
use rand::Rng;

/// U(−bound, bound) initialisation, PyTorch's default for Linear (bound = 1/√fan_in) and the
/// recurrent cells (bound = 1/√hidden).
pub fn uniform_init<T: Real>(
    rows: usize,
    cols: usize,
    bound: f64,
    rng: &mut impl Rng,
) -> Tensor<T> {
    Tensor::from_fn(rows, cols, |_, _| {
        T::from_f64(rng.random_range(-bound..=bound))
    })
}
