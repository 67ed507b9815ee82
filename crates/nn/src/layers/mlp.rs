//! Multi-layer perceptron: Linear layers with an activation between them (none after the last).

use rand::Rng;

use super::{Activation, Linear};
use crate::error::{NnError, Result};
use crate::params::ParamStore;
use crate::tape::{Tape, Var};
use mts3_kernels::Real;

/// `widths = [in, h₁, …, out]`: Linear → activation → … → Linear. Layer k is `"{name}.{k}"`.
#[derive(Clone, Debug)]
pub struct Mlp {
    /// The Linear layers in order.
    pub layers: Vec<Linear>,
    /// Activation after every layer but the last.
    pub activation: Activation,
}

impl Mlp {
    /// Registers the layers (PyTorch default init) with biases.
    pub fn new<T: Real>(
        store: &mut ParamStore<T>,
        name: &str,
        widths: &[usize],
        activation: Activation,
        rng: &mut impl Rng,
    ) -> Result<Self> {
        if widths.len() < 2 {
            return Err(NnError::InvalidHyper {
                name: "mlp widths",
                reason: "need at least input and output width".into(),
            });
        }
        let layers = widths
            .windows(2)
            .enumerate()
            .map(|(k, w)| Linear::new(store, &format!("{name}.{k}"), w[0], w[1], true, rng))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self { layers, activation })
    }

    /// Records the forward pass for `x` of shape `B × in`.
    pub fn forward<T: Real>(
        &self,
        tape: &mut Tape<T>,
        store: &ParamStore<T>,
        x: Var,
    ) -> Result<Var> {
        let mut h = x;
        for (k, l) in self.layers.iter().enumerate() {
            let hidden = k + 1 < self.layers.len();
            if hidden && self.activation == Activation::Relu {
                h = l.forward_relu(tape, store, h)?;
            } else {
                h = l.forward(tape, store, h)?;
                if hidden {
                    h = self.activation.apply(tape, h)?;
                }
            }
        }
        Ok(h)
    }
}
