//! The cross-entropy method over action sequences (Rubinstein 1999; as mbrl-lib's
//! `CEMOptimizer` and PETS use it): sample candidates from a diagonal Gaussian over the plan,
//! keep the lowest-cost `elites`, refit the Gaussian to them (smoothed by `alpha`), repeat.

use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::sampling::sample_around;
use crate::{
    BatchCost, Bounds, Budget, Cost, Error, PerStep, Plan, Result, Rollout, candidate_costs,
    check_channels, shift_plan,
};

/// The cross-entropy method's settings.
#[derive(Debug, Clone, PartialEq)]
pub struct CemConfig {
    /// Actions per plan.
    pub horizon: usize,
    /// Candidates per iteration.
    pub candidates: usize,
    /// Lowest-cost candidates the Gaussian is refitted to.
    pub elites: usize,
    /// The sampling standard deviation at the start of every control step, as a fraction of
    /// each channel's half range `(high − low) / 2`.
    pub init_std: f32,
    /// Smoothing of the refit: `μ ← α μ + (1 − α) μ_elites`, the same for `σ` (mbrl-lib's
    /// `alpha`, 0.1 there).
    pub alpha: f32,
    /// The seed of the candidates' draws.
    pub seed: u64,
}

impl Default for CemConfig {
    fn default() -> Self {
        Self {
            horizon: 30,
            candidates: 500,
            elites: 50,
            init_std: 0.5,
            alpha: 0.1,
            seed: 0,
        }
    }
}

/// The cross-entropy method: sample around a diagonal Gaussian over the plan, refit it to the
/// lowest-cost elites, repeat; its buffers are allocated once.
#[derive(Debug)]
pub struct Cem {
    cfg: CemConfig,
    bounds: Bounds,
    rng: ChaCha8Rng,
    mean: Vec<f32>,
    std: Vec<f32>,
    init_std: Vec<f32>,
    plans: Vec<f32>,
    costs: Vec<f32>,
    order: Vec<usize>,
    elite_mean: Vec<f32>,
    elite_std: Vec<f32>,
    best: Vec<f32>,
}

impl Cem {
    /// A planner with `cfg` within `bounds`; its first plan is the bounds' middle.
    ///
    /// # Errors
    /// [`Error::Config`] for a zero horizon, fewer than 2 candidates, elites not in
    /// `1..=candidates`, `init_std` not positive or `alpha` outside `[0, 1)`.
    pub fn new(cfg: CemConfig, bounds: Bounds) -> Result<Self> {
        let bad = |why: String| Err(Error::Config(why));
        if cfg.horizon == 0 {
            return bad("cem: horizon = 0: plan at least one step".into());
        }
        if cfg.candidates < 2 {
            return bad(format!(
                "cem: candidates = {}: need at least 2",
                cfg.candidates
            ));
        }
        if cfg.elites == 0 || cfg.elites > cfg.candidates {
            return bad(format!(
                "cem: elites = {} must be in 1..={} (the candidates)",
                cfg.elites, cfg.candidates
            ));
        }
        if !(cfg.init_std > 0.0 && cfg.init_std.is_finite()) {
            return bad(format!(
                "cem: init_std = {}: must be positive",
                cfg.init_std
            ));
        }
        if !(0.0..1.0).contains(&cfg.alpha) {
            return bad(format!("cem: alpha = {}: must be in [0, 1)", cfg.alpha));
        }
        let a = bounds.channels();
        let n = cfg.horizon * a;
        let middle: Vec<f32> = bounds.middle().collect();
        let half: Vec<f32> = bounds
            .low()
            .iter()
            .zip(bounds.high())
            .map(|(l, h)| 0.5 * (h - l) * cfg.init_std)
            .collect();
        Ok(Self {
            rng: ChaCha8Rng::seed_from_u64(cfg.seed),
            mean: (0..n).map(|i| middle[i % a]).collect(),
            std: vec![0.0; n],
            init_std: (0..n).map(|i| half[i % a]).collect(),
            plans: vec![0.0; cfg.candidates * n],
            costs: vec![0.0; cfg.candidates],
            order: Vec::with_capacity(cfg.candidates),
            elite_mean: vec![0.0; n],
            elite_std: vec![0.0; n],
            best: vec![0.0; n],
            cfg,
            bounds,
        })
    }

    /// The current plan's mean, `horizon × A` (the warm start of the next control step).
    pub fn mean(&self) -> &[f32] {
        &self.mean
    }

    /// Action channels.
    pub fn act_dim(&self) -> usize {
        self.bounds.channels()
    }

    /// Shifts the plan's mean by the `n` actions just committed (the warm start).
    pub fn shift(&mut self, n: usize) {
        shift_plan(&mut self.mean, n, self.bounds.channels());
    }

    /// Plans one control step on `model` under `cost` within `budget`: the best candidate of
    /// all iterations.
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
        let a = check_channels("cem", &self.bounds, model.act_dim())?;
        let (h, d) = (self.cfg.horizon, model.obs_dim());
        let start = Instant::now();
        self.std.copy_from_slice(&self.init_std);
        let (mut best_cost, mut done, mut diverged) = (f32::INFINITY, 0, 0);
        self.best.copy_from_slice(&self.mean);
        while self.cfg.horizon > 0 && budget.go_on(done, start) {
            sample_around(
                &mut self.rng,
                &self.mean,
                &self.std,
                &self.bounds,
                &mut self.plans,
            );
            let p = model.rollout(&self.plans, h)?;
            diverged += candidate_costs(&p, &self.plans, h, d, cost, &mut self.costs)?;
            let n = h * a;
            if let Some(i) = elite_update(
                &self.plans,
                &self.costs,
                n,
                self.cfg.elites,
                &mut self.order,
                &mut self.elite_mean,
                &mut self.elite_std,
            ) {
                if self.costs[i] < best_cost {
                    best_cost = self.costs[i];
                    self.best.copy_from_slice(&self.plans[i * n..(i + 1) * n]);
                }
                let al = self.cfg.alpha;
                for j in 0..n {
                    self.mean[j] = al * self.mean[j] + (1.0 - al) * self.elite_mean[j];
                    self.std[j] = al * self.std[j] + (1.0 - al) * self.elite_std[j];
                }
            }
            done += 1;
        }
        Ok(Plan {
            actions: &self.best,
            cost: best_cost,
            iterations: done,
            diverged,
        })
    }
}

/// CEM's refit: the mean and the (population) standard deviation, per plan element, of the
/// `elites` lowest-cost candidates of `plans` (`K × width`), ties broken by the lower index.
/// Candidates of cost `+∞` are never elites. Returns the lowest-cost candidate's index, or
/// `None` (nothing written) when every cost is `+∞`. `order` is scratch.
pub fn elite_update(
    plans: &[f32],
    costs: &[f32],
    width: usize,
    elites: usize,
    order: &mut Vec<usize>,
    mean: &mut [f32],
    std: &mut [f32],
) -> Option<usize> {
    order.clear();
    order.extend((0..costs.len()).filter(|&i| costs[i] < f32::INFINITY));
    order.sort_unstable_by(|&i, &j| costs[i].total_cmp(&costs[j]).then(i.cmp(&j)));
    let e = elites.min(order.len());
    if e == 0 {
        return None;
    }
    let elite = &order[..e];
    for j in 0..width {
        let mu = elite.iter().map(|&i| plans[i * width + j]).sum::<f32>() / e as f32;
        let var = elite
            .iter()
            .map(|&i| (plans[i * width + j] - mu).powi(2))
            .sum::<f32>()
            / e as f32;
        mean[j] = mu;
        std[j] = var.sqrt();
    }
    Some(order[0])
}
