//! Model-predictive path integral control (Williams et al. 2017; as TD-MPC2 plans): sample
//! candidates around the nominal plan, weight each by `exp(−(S − min S)/λ)`, and move the
//! nominal plan to the weighted mean of the candidates.

use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::sampling::sample_around;
use crate::{
    BatchCost, Bounds, Budget, Cost, Error, PerStep, Plan, Result, Rollout, candidate_costs,
    check_channels, shift_plan,
};

/// MPPI's settings.
#[derive(Debug, Clone, PartialEq)]
pub struct MppiConfig {
    /// Actions per plan.
    pub horizon: usize,
    /// Candidates per iteration.
    pub candidates: usize,
    /// The sampling noise's standard deviation, as a fraction of each channel's half range.
    pub noise_std: f32,
    /// The temperature `λ` of the weights (in units of the cost).
    pub temperature: f32,
    /// The seed of the candidates' draws.
    pub seed: u64,
}

impl Default for MppiConfig {
    fn default() -> Self {
        Self {
            horizon: 30,
            candidates: 500,
            noise_std: 0.3,
            temperature: 1.0,
            seed: 0,
        }
    }
}

/// MPPI: sample around the nominal plan, move it to the candidates' mean weighted by
/// `exp(−(S − min S)/λ)`; its buffers are allocated once.
#[derive(Debug)]
pub struct Mppi {
    cfg: MppiConfig,
    bounds: Bounds,
    rng: ChaCha8Rng,
    nominal: Vec<f32>,
    std: Vec<f32>,
    plans: Vec<f32>,
    costs: Vec<f32>,
    weights: Vec<f32>,
}

impl Mppi {
    /// A planner with `cfg` within `bounds`; its first nominal plan is the bounds' middle.
    ///
    /// # Errors
    /// [`Error::Config`] for a zero horizon, fewer than 2 candidates, or a noise or
    /// temperature that is not positive.
    pub fn new(cfg: MppiConfig, bounds: Bounds) -> Result<Self> {
        let bad = |why: String| Err(Error::Config(why));
        if cfg.horizon == 0 {
            return bad("mppi: horizon = 0: plan at least one step".into());
        }
        if cfg.candidates < 2 {
            return bad(format!(
                "mppi: candidates = {}: need at least 2",
                cfg.candidates
            ));
        }
        if !(cfg.noise_std > 0.0 && cfg.noise_std.is_finite()) {
            return bad(format!(
                "mppi: noise_std = {}: must be positive",
                cfg.noise_std
            ));
        }
        if !(cfg.temperature > 0.0 && cfg.temperature.is_finite()) {
            return bad(format!(
                "mppi: temperature = {}: must be positive",
                cfg.temperature
            ));
        }
        let a = bounds.channels();
        let n = cfg.horizon * a;
        let middle: Vec<f32> = bounds.middle().collect();
        let std: Vec<f32> = bounds
            .low()
            .iter()
            .zip(bounds.high())
            .map(|(l, h)| 0.5 * (h - l) * cfg.noise_std)
            .collect();
        Ok(Self {
            rng: ChaCha8Rng::seed_from_u64(cfg.seed),
            nominal: (0..n).map(|i| middle[i % a]).collect(),
            std: (0..n).map(|i| std[i % a]).collect(),
            plans: vec![0.0; cfg.candidates * n],
            costs: vec![0.0; cfg.candidates],
            weights: vec![0.0; cfg.candidates],
            cfg,
            bounds,
        })
    }

    /// The nominal plan, `horizon × A`.
    pub fn nominal(&self) -> &[f32] {
        &self.nominal
    }

    /// Action channels.
    pub fn act_dim(&self) -> usize {
        self.bounds.channels()
    }

    /// Shifts the nominal plan by the `n` actions just committed (the warm start).
    pub fn shift(&mut self, n: usize) {
        shift_plan(&mut self.nominal, n, self.bounds.channels());
    }

    /// Plans one control step on `model` under `cost` within `budget`: the nominal plan after
    /// the last iteration's update.
    ///
    /// # Errors
    /// [`Error::Config`] when the model's action channels are not the bounds'; the model's
    /// errors.
    pub fn plan<R: Rollout + ?Sized>(
        &mut self,
        model: &mut R,
        cost: &dyn Cost,
        budget: Budget,
    ) -> Result<Plan<'_>> {
        let mut per_step = PerStep::new(cost, &self.bounds, model.obs_dim());
        self.plan_batch(model, &mut per_step, budget)
    }

    /// As [`plan`](Self::plan), with the candidates' costs computed in one call
    /// ([`BatchCost`]).
    ///
    /// # Errors
    /// As [`plan`](Self::plan), and the cost's own errors.
    pub fn plan_batch<R: Rollout + ?Sized>(
        &mut self,
        model: &mut R,
        cost: &mut dyn BatchCost,
        budget: Budget,
    ) -> Result<Plan<'_>> {
        let a = check_channels("mppi", &self.bounds, model.act_dim())?;
        let (h, d) = (self.cfg.horizon, model.obs_dim());
        let n = h * a;
        let start = Instant::now();
        let (mut expected, mut done, mut diverged) = (f32::INFINITY, 0, 0);
        while budget.go_on(done, start) {
            sample_around(
                &mut self.rng,
                &self.nominal,
                &self.std,
                &self.bounds,
                &mut self.plans,
            );
            let p = model.rollout(&self.plans, h)?;
            diverged += candidate_costs(&p, &self.plans, h, d, cost, &mut self.costs)?;
            if mppi_weights(&self.costs, self.cfg.temperature, &mut self.weights) {
                self.nominal.fill(0.0);
                expected = 0.0;
                for (k, &w) in self.weights.iter().enumerate() {
                    if w == 0.0 {
                        continue;
                    }
                    for (u, v) in self.nominal.iter_mut().zip(&self.plans[k * n..(k + 1) * n]) {
                        *u += w * v;
                    }
                    expected += w * self.costs[k];
                }
            }
            done += 1;
        }
        Ok(Plan {
            actions: &self.nominal,
            cost: expected,
            iterations: done,
            diverged,
        })
    }
}

/// MPPI's weights: `w_k = exp(−(S_k − min S)/λ) / Σ_j exp(−(S_j − min S)/λ)` into `weights`
/// (`+∞` costs weigh 0). Returns `false` (weights all 0) when every cost is `+∞`.
pub fn mppi_weights(costs: &[f32], temperature: f32, weights: &mut [f32]) -> bool {
    let min = costs.iter().copied().fold(f32::INFINITY, f32::min);
    if !min.is_finite() {
        weights.fill(0.0);
        return false;
    }
    let mut sum = 0.0f32;
    for (w, &s) in weights.iter_mut().zip(costs) {
        *w = if s.is_finite() {
            (-(s - min) / temperature).exp()
        } else {
            0.0
        };
        sum += *w;
    }
    // The minimum's weight is exp(0) = 1, so the sum is at least 1.
    for w in weights.iter_mut() {
        *w /= sum;
    }
    true
}
