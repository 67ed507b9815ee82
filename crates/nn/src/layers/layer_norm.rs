//! Layer normalisation with learned scale and shift (`"{name}.weight"`, `"{name}.bias"`).

use crate::error::{NnError, Result};
use crate::params::{ParamId, ParamStore};
use crate::tape::{Tape, Var};
use crate::tensor::Tensor;
use mts3_kernels::Real;

/// y = γ ⊙ (x − μ)/√(σ² + ε) + β over each row, γ initialised to 1 and β to 0 (as PyTorch).
#[derive(Clone, Copy, Debug)]
pub struct LayerNorm {
    /// Scale γ.
    pub gamma: ParamId,
    /// Shift β.
    pub beta: ParamId,
    /// ε inside the square root (PyTorch default 1e-5).
    pub eps: f64,
}

impl LayerNorm {
    /// Registers γ = 1, β = 0 for `dim` features.
    pub fn new<T: Real>(
        store: &mut ParamStore<T>,
        name: &str,
        dim: usize,
        eps: f64,
    ) -> Result<Self> {
        if dim == 0 || !(eps.is_finite() && eps > 0.0) {
            return Err(NnError::InvalidHyper {
                name: "layer_norm",
                reason: format!("dim {dim}, eps {eps}"),
            });
        }
        let gamma = store.add(
            format!("{name}.weight"),
            Tensor::from_fn(1, dim, |_, _| T::one()),
        )?;
        let beta = store.add(format!("{name}.bias"), Tensor::zeros(1, dim))?;
        Ok(Self { gamma, beta, eps })
    }

    /// Records the normalisation of `x` (`B × dim`).
    pub fn forward<T: Real>(
        &self,
        tape: &mut Tape<T>,
        store: &ParamStore<T>,
        x: Var,
    ) -> Result<Var> {
        let g = tape.param(store, self.gamma)?;
        let b = tape.param(store, self.beta)?;
        tape.layer_norm(x, g, b, self.eps)
    }
}
