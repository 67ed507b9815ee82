//! Adam (Kingma & Ba, 2015) with PyTorch's defaults and its L2 weight decay.

use crate::error::{NnError, Result};
use crate::params::ParamStore;
use mts3_kernels::Real;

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

impl<T: Real> Adam<T> {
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

    /// First moments `m`, one buffer per parameter in the store's order (empty before the first
    /// step).
    pub fn first_moments(&self) -> &[Vec<T>] {
        &self.m
    }

    /// Second moments `v`, like [`first_moments`](Self::first_moments).
    pub fn second_moments(&self) -> &[Vec<T>] {
        &self.v
    }

    /// Replaces the state with saved moments and step count (to continue a stopped run with the
    /// same numbers). The moments must fit `store` (one buffer per parameter, of its size), or
    /// be empty with `steps == 0`; they must be finite and `v ≥ 0`. On error nothing changes.
    pub fn set_state(
        &mut self,
        store: &ParamStore<T>,
        m: Vec<Vec<T>>,
        v: Vec<Vec<T>>,
        steps: u64,
    ) -> Result<()> {
        let bad = |reason: String| {
            Err(NnError::InvalidHyper {
                name: "adam state",
                reason,
            })
        };
        if m.is_empty() && v.is_empty() {
            if steps != 0 {
                return bad(format!("{steps} steps taken but no moments"));
            }
        } else {
            if steps == 0 {
                return bad("moments given for 0 steps".into());
            }
            if m.len() != store.len() || v.len() != store.len() {
                return bad(format!(
                    "{} first and {} second moments for {} parameters",
                    m.len(),
                    v.len(),
                    store.len()
                ));
            }
            for (k, id) in store.ids().enumerate() {
                let n = store.value(id)?.as_slice().len();
                if m[k].len() != n || v[k].len() != n {
                    return bad(format!(
                        "moments of `{}` have {} and {} values, the parameter {n}",
                        store.name(id)?,
                        m[k].len(),
                        v[k].len()
                    ));
                }
                if m[k].iter().any(|x| !x.is_finite())
                    || v[k].iter().any(|x| !x.is_finite() || *x < T::zero())
                {
                    return bad(format!(
                        "moments of `{}` are not finite (or v < 0)",
                        store.name(id)?
                    ));
                }
            }
        }
        self.m = m;
        self.v = v;
        self.t = steps;
        Ok(())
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
                self.m.push(vec![T::zero(); n]);
                self.v.push(vec![T::zero(); n]);
            }
        }
        self.t += 1;
        let c = self.cfg;
        let bc1 = 1.0 - c.beta1.powi(self.t as i32);
        let bc2 = 1.0 - c.beta2.powi(self.t as i32);
        let (b1, b2) = (T::from_f64(c.beta1), T::from_f64(c.beta2));
        let (ob1, ob2) = (T::from_f64(1.0 - c.beta1), T::from_f64(1.0 - c.beta2));
        let wd = T::from_f64(c.weight_decay);
        // Folding the bias corrections into the step size and ε, as PyTorch does.
        let step = T::from_f64(c.lr / bc1);
        let sqrt_bc2 = T::from_f64(bc2.sqrt());
        let eps = T::from_f64(c.eps);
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tensor::Tensor;

    fn store() -> ParamStore<f32> {
        let mut s = ParamStore::new();
        s.add(
            "a",
            Tensor::from_slice(2, 2, &[1.0, -2.0, 0.5, 3.0]).unwrap(),
        )
        .unwrap();
        s.add("b", Tensor::from_slice(1, 3, &[0.1, 0.2, -0.3]).unwrap())
            .unwrap();
        s
    }

    fn set_grads(s: &mut ParamStore<f32>, t: usize) {
        for id in s.ids().collect::<Vec<_>>() {
            for (k, g) in s
                .grad_mut(id)
                .unwrap()
                .as_mut_slice()
                .iter_mut()
                .enumerate()
            {
                *g = ((t * 7 + k) as f32).sin();
            }
        }
    }

    #[test]
    fn a_restored_state_continues_bit_identically() {
        let cfg = AdamConfig::default().check().unwrap();
        let (mut a, mut sa) = (Adam::new(cfg), store());
        for t in 0..5 {
            set_grads(&mut sa, t);
            a.step(&mut sa).unwrap();
        }
        // A fresh optimizer and a copy of the parameters, given the saved moments.
        let mut b = Adam::new(cfg);
        let mut sb = sa.clone();
        b.set_state(
            &sb,
            a.first_moments().to_vec(),
            a.second_moments().to_vec(),
            a.steps(),
        )
        .unwrap();
        for t in 5..10 {
            set_grads(&mut sa, t);
            set_grads(&mut sb, t);
            a.step(&mut sa).unwrap();
            b.step(&mut sb).unwrap();
        }
        for id in sa.ids() {
            let (x, y) = (
                sa.value(id).unwrap().as_slice(),
                sb.value(id).unwrap().as_slice(),
            );
            assert_eq!(
                x.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                y.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
            );
        }
        assert_eq!(a.steps(), b.steps());
    }

    #[test]
    fn a_state_that_does_not_fit_is_rejected_and_changes_nothing() {
        let cfg = AdamConfig::default().check().unwrap();
        let s = store();
        let mut a = Adam::<f32>::new(cfg);
        let good = vec![vec![0.0; 4], vec![0.0; 3]];
        for (m, v, t) in [
            (vec![], vec![], 3),
            (good.clone(), good.clone(), 0),
            (vec![vec![0.0; 4]], vec![vec![0.0; 4]], 1),
            (vec![vec![0.0; 4], vec![0.0; 2]], good.clone(), 1),
            (good.clone(), vec![vec![0.0; 4], vec![-1.0; 3]], 1),
            (vec![vec![f32::NAN; 4], vec![0.0; 3]], good.clone(), 1),
        ] {
            assert!(a.set_state(&s, m, v, t).is_err());
            assert_eq!(a.steps(), 0);
            assert!(a.first_moments().is_empty());
        }
        a.set_state(&s, good.clone(), good, 2).unwrap();
        assert_eq!(a.steps(), 2);
    }
}
