//! Activation functions as a layer choice.

use crate::error::Result;
use crate::tape::{Tape, Var};
use mts3_kernels::Real;

/// The nonlinearity between layers (or on an output head).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Activation {
    /// No nonlinearity.
    Identity,
    /// max(x, 0).
    Relu,
    /// tanh.
    Tanh,
    /// Logistic sigmoid.
    Sigmoid,
    /// ELU(x) + 1, positive (variance heads in RKN / MTS3).
    Elu1,
    /// softplus(x) + ε, positive.
    Softplus {
        /// Added constant ε.
        eps: f64,
    },
}

impl Activation {
    /// Records the activation of `x`.
    pub fn apply<T: Real>(self, tape: &mut Tape<T>, x: Var) -> Result<Var> {
        match self {
            Activation::Identity => Ok(x),
            Activation::Relu => tape.relu(x),
            Activation::Tanh => tape.tanh(x),
            Activation::Sigmoid => tape.sigmoid(x),
            Activation::Elu1 => tape.elu1(x),
            Activation::Softplus { eps } => tape.softplus(x, eps),
        }
    }
}
