//! [`ControlModel`]: the action's additive effect on the latent state, `b(a)`.

use crate::{LayerNorm, Linear, ParamStore, Result, Tape, Var};
use mts3_kernels::Real;

/// The control model `b(a)`: Linear → ReLU (→ LayerNorm, as the public code has it) → Linear,
/// deterministic.
#[derive(Debug, Clone)]
pub struct ControlModel {
    /// Hidden layer.
    pub hidden: Linear,
    /// Optional LayerNorm after the ReLU.
    pub norm: Option<LayerNorm>,
    /// Output layer.
    pub out: Linear,
}

impl ControlModel {
    /// `b(a)` of the actions `act` (`N × A`): `N × out`.
    pub fn forward<T: Real>(
        &self,
        tape: &mut Tape<T>,
        store: &ParamStore<T>,
        act: Var,
    ) -> Result<Var> {
        let mut h = self.hidden.forward_relu(tape, store, act)?;
        if let Some(norm) = &self.norm {
            h = norm.forward(tape, store, h)?;
        }
        self.out.forward(tape, store, h)
    }
}
