//! Fully connected layer y = x Wᵀ + b (PyTorch's `nn.Linear`, same layout and default init).

use rand::Rng;

use super::uniform_init;
use crate::error::{NnError, Result};
use crate::params::{ParamId, ParamStore};
use crate::tape::{Tape, Var};
use crate::tensor::Tensor;
use mts3_kernels::Real;

/// y = x Wᵀ + b with W `out × in` (`"{name}.weight"`) and b `1 × out` (`"{name}.bias"`).
#[derive(Clone, Copy, Debug)]
pub struct Linear {
    /// Weight handle.
    pub weight: ParamId,
    /// Bias handle, if the layer has one.
    pub bias: Option<ParamId>,
    /// Input width.
    pub in_dim: usize,
    /// Output width.
    pub out_dim: usize,
}

impl Linear {
    /// Registers the parameters with PyTorch's default init, W, b ~ U(−1/√in, 1/√in).
    pub fn new<T: Real>(
        store: &mut ParamStore<T>,
        name: &str,
        in_dim: usize,
        out_dim: usize,
        bias: bool,
        rng: &mut impl Rng,
    ) -> Result<Self> {
        if in_dim == 0 || out_dim == 0 {
            return Err(NnError::InvalidHyper {
                name: "linear dims",
                reason: format!("{in_dim} -> {out_dim}"),
            });
        }
        let bound = 1.0 / (in_dim as f64).sqrt();
        let weight = store.add(
            format!("{name}.weight"),
            uniform_init(out_dim, in_dim, bound, rng),
        )?;
        let bias = if bias {
            Some(store.add(format!("{name}.bias"), uniform_init(1, out_dim, bound, rng))?)
        } else {
            None
        };
        Ok(Self {
            weight,
            bias,
            in_dim,
            out_dim,
        })
    }

    /// Registers given parameters (e.g. copied from PyTorch).
    pub fn from_tensors<T: Real>(
        store: &mut ParamStore<T>,
        name: &str,
        w: Tensor<T>,
        b: Option<Tensor<T>>,
    ) -> Result<Self> {
        let (out_dim, in_dim) = w.shape();
        if let Some(b) = &b
            && b.shape() != (1, out_dim)
        {
            return Err(crate::error::shape_err(
                "linear",
                format!("bias {:?} for weight {:?}", b.shape(), w.shape()),
            ));
        }
        let weight = store.add(format!("{name}.weight"), w)?;
        let bias = match b {
            Some(b) => Some(store.add(format!("{name}.bias"), b)?),
            None => None,
        };
        Ok(Self {
            weight,
            bias,
            in_dim,
            out_dim,
        })
    }

    /// Records y = x Wᵀ + b for `x` of shape `B × in`.
    pub fn forward<T: Real>(
        &self,
        tape: &mut Tape<T>,
        store: &ParamStore<T>,
        x: Var,
    ) -> Result<Var> {
        let w = tape.param(store, self.weight)?;
        let b = match self.bias {
            Some(b) => Some(tape.param(store, b)?),
            None => None,
        };
        tape.linear(x, w, b)
    }

    /// Records max(x Wᵀ + b, 0) as one fused operation ([`Tape::linear_relu`]): the same values
    /// and gradients as [`Self::forward`] followed by [`Tape::relu`], fewer passes over memory.
    pub fn forward_relu<T: Real>(
        &self,
        tape: &mut Tape<T>,
        store: &ParamStore<T>,
        x: Var,
    ) -> Result<Var> {
        let w = tape.param(store, self.weight)?;
        let b = match self.bias {
            Some(b) => Some(tape.param(store, b)?),
            None => None,
        };
        tape.linear_relu(x, w, b)
    }
}
