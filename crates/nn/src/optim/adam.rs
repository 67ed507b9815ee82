//! Adam (Kingma & Ba, 2015) with PyTorch's defaults and its L2 weight decay.

use crate::error::{NnError, Result};
use crate::float::Float;
use crate::params::ParamStore;

/// Adam hyperparameters, unchecked; [`AdamConfig::check`] validates them once.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamConfig {
    /// Learning rate (PyTorch default 1e-3).
    pub lr: f64,
    /// First-moment decay β₁ (0.9).
    pub beta1: f64,
    /// Second-moment decay β₂ (0.999).
    pub beta2: f64,
    /// Denominator ε (1e-8).
    pub eps: f64,
    /// L2 penalty added to the gradient, as `torch.optim.Adam(weight_decay=…)` (0).
    pub weight_decay: f64,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self {
            lr: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 0.0,
        }
    }
}

/// Validated [`AdamConfig`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ValidAdamConfig(AdamConfig);

impl AdamConfig {
    /// Checks 0 < lr, 0 ≤ β < 1, 0 < ε, 0 ≤ weight decay, all finite.
    pub fn check(self) -> Result<ValidAdamConfig> {
        let bad = |name, reason: &str| {
            Err(NnError::InvalidHyper {
                name,
                reason: reason.into(),
            })
        };
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad("lr", "must be positive and finite");
        }
        if !(0.0..1.0).contains(&self.beta1) {
            return bad("beta1", "must lie in [0, 1)");
        }
        if !(0.0..1.0).contains(&self.beta2) {
            return bad("beta2", "must lie in [0, 1)");
        }
        if !(self.eps.is_finite() && self.eps > 0.0) {
            return bad("eps", "must be positive and finite");
        }
        if !(self.weight_decay.is_finite() && self.weight_decay >= 0.0) {
            return bad("weight_decay", "must be non-negative and finite");
        }
        Ok(ValidAdamConfig(self))
    }
}

/// Adam state: first and second moments per parameter, step count.
#[derive(Debug)]
pub struct Adam<T> {
    cfg: AdamConfig,
    m: Vec<Vec<T>>,
    v: Vec<Vec<T>>,
    t: u64,
}

impl<T: Float> Adam<T> {
    /// Fresh state (moments are created on the first step).
    pub fn new(cfg: ValidAdamConfig) -> Self {
        Self {
            cfg: cfg.0,
            m: Vec::new(),
            v: Vec::new(),
            t: 0,
        }
    }

    /// Current learning rate.
    pub fn lr(&self) -> f64 {
        self.cfg.lr
    }

    /// Changes the learning rate (schedules); must be positive and finite.
    pub fn set_lr(&mut self, lr: f64) -> Result<()> {
        self.cfg = AdamConfig { lr, ..self.cfg }.check()?.0;
        Ok(())
    }

    /// Number of steps taken.
    pub fn steps(&self) -> u64 {
        self.t
    }

    /// One update of every parameter from its accumulated gradient:
    /// m ← β₁m + (1−β₁)g, v ← β₂v + (1−β₂)g², θ ← θ − lr·m̂/(√v̂ + ε) with bias-corrected m̂, v̂.
    /// A non-finite gradient is an error and leaves every parameter unchanged.
    pub fn step(&mut self, store: &mut ParamStore<T>) -> Result<()> {
        if store
            .ids()
            .any(|id| store.grad(id).map(|g| !g.is_finite()).unwrap_or(true))
        {
            return Err(NnError::NonFinite {
                what: "gradient given to Adam",
            });
        }
        if self.m.len() != store.len() {
            if !self.m.is_empty() {
                return Err(NnError::InvalidHyper {
                    name: "store",
                    reason: "the parameter store changed size since the first step".into(),
                });
            }
            for id in store.ids() {
                let n = store.value(id)?.as_slice().len();
                self.m.push(vec![T::ZERO; n]);
                self.v.push(vec![T::ZERO; n]);
            }
        }
        self.t += 1;
        let c = self.cfg;
        let bc1 = 1.0 - c.beta1.powi(self.t as i32);
        let bc2 = 1.0 - c.beta2.powi(self.t as i32);
        let (b1, b2) = (T::of(c.beta1), T::of(c.beta2));
        let (ob1, ob2) = (T::of(1.0 - c.beta1), T::of(1.0 - c.beta2));
        let wd = T::of(c.weight_decay);
        // Folding the bias corrections into the step size and ε, as PyTorch does.
        let step = T::of(c.lr / bc1);
        let sqrt_bc2 = T::of(bc2.sqrt());
        let eps = T::of(c.eps);
        for (k, (val, grad)) in store.values_and_grads_mut().enumerate() {
            let (m, v) = (&mut self.m[k], &mut self.v[k]);
            for (((p, &g), m), v) in val
                .as_mut_slice()
                .iter_mut()
                .zip(grad.as_slice())
                .zip(m.iter_mut())
                .zip(v.iter_mut())
            {
                let g = g + wd * *p;
                *m = b1 * *m + ob1 * g;
                *v = b2 * *v + ob2 * g * g;
                *p -= step * *m / (v.sqrt() / sqrt_bc2 + eps);
            }
        }
        Ok(())
    }
}
