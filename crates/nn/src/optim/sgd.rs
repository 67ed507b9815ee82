//! Stochastic gradient descent with optional momentum and L2 weight decay (PyTorch semantics).

use crate::error::{NnError, Result};
use crate::params::ParamStore;
use mts3_kernels::Real;

/// SGD hyperparameters, unchecked.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SgdConfig {
    /// Learning rate.
    pub lr: f64,
    /// Momentum μ (0 = plain SGD): b ← μb + g, θ ← θ − lr·b.
    pub momentum: f64,
    /// L2 penalty added to the gradient.
    pub weight_decay: f64,
}

impl Default for SgdConfig {
    fn default() -> Self {
        Self {
            lr: 1e-2,
            momentum: 0.0,
            weight_decay: 0.0,
        }
    }
}

/// Validated [`SgdConfig`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ValidSgdConfig(SgdConfig);

impl SgdConfig {
    /// Checks 0 < lr, 0 ≤ momentum < 1, 0 ≤ weight decay, all finite.
    pub fn check(self) -> Result<ValidSgdConfig> {
        let bad = |name, reason: &str| {
            Err(NnError::InvalidHyper {
                name,
                reason: reason.into(),
            })
        };
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad("lr", "must be positive and finite");
        }
        if !(0.0..1.0).contains(&self.momentum) {
            return bad("momentum", "must lie in [0, 1)");
        }
        if !(self.weight_decay.is_finite() && self.weight_decay >= 0.0) {
            return bad("weight_decay", "must be non-negative and finite");
        }
        Ok(ValidSgdConfig(self))
    }
}

/// SGD state (momentum buffers).
#[derive(Debug)]
pub struct Sgd<T> {
    cfg: SgdConfig,
    buf: Vec<Vec<T>>,
}

impl<T: Real> Sgd<T> {
    /// Fresh state.
    pub fn new(cfg: ValidSgdConfig) -> Self {
        Self {
            cfg: cfg.0,
            buf: Vec::new(),
        }
    }

    /// One update of every parameter; a non-finite gradient is an error and changes nothing.
    pub fn step(&mut self, store: &mut ParamStore<T>) -> Result<()> {
        if store
            .ids()
            .any(|id| store.grad(id).map(|g| !g.is_finite()).unwrap_or(true))
        {
            return Err(NnError::NonFinite {
                what: "gradient given to SGD",
            });
        }
        if self.buf.len() != store.len() {
            self.buf = store
                .ids()
                .map(|id| vec![T::zero(); store.grad(id).map(|g| g.as_slice().len()).unwrap_or(0)])
                .collect();
        }
        let (lr, mu, wd) = (
            T::from_f64(self.cfg.lr),
            T::from_f64(self.cfg.momentum),
            T::from_f64(self.cfg.weight_decay),
        );
        for (k, (val, grad)) in store.values_and_grads_mut().enumerate() {
            for ((p, &g), b) in val
                .as_mut_slice()
                .iter_mut()
                .zip(grad.as_slice())
                .zip(self.buf[k].iter_mut())
            {
                let g = g + wd * *p;
                *b = mu * *b + g;
                *p -= lr * *b;
            }
        }
        Ok(())
    }
}
