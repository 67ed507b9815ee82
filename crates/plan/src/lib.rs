//! Model-predictive planners over action sequences: the cross-entropy method ([`Cem`]) and
//! model-predictive path integral control ([`Mppi`]), for any model that rolls out a batch of
//! candidate plans ([`Rollout`]) — in this workspace, an MTS3 filter's belief branched into `K`
//! candidates (`mts3::Rollouts`).
//!
//! Both planners keep a plan of `horizon` actions within per-channel [`Bounds`], sample
//! candidates around it from a seeded generator (same seed, same plans), score each candidate
//! by the sum of a caller's [`Cost`] over its predicted steps — a function of the predicted mean
//! and variance per step, so a risk-averse cost such as `mean + β·σ` is one line — and stop at a
//! [`Budget`] of iterations or time per control step. After the caller commits the first `n`
//! actions, [`Cem::shift`] / [`Mppi::shift`] warm-start the next control step from the shifted
//! previous plan, as mbrl-lib's trajectory optimisers and TD-MPC2's MPPI do.
//!
//! A candidate whose rollout diverged costs `+∞` and never wins.
//!
//! ```
//! use mts3_plan::{Bounds, Budget, Cem, CemConfig, Predictions, Rollout, StepView};
//!
//! /// x' = x + u, observed exactly.
//! struct Integrator { x: f32, mean: Vec<f32>, var: Vec<f32> }
//! impl Rollout for Integrator {
//!     fn act_dim(&self) -> usize { 1 }
//!     fn obs_dim(&self) -> usize { 1 }
//!     fn rollout(&mut self, plans: &[f32], horizon: usize) -> mts3_plan::Result<Predictions<'_>> {
//!         self.mean.clear();
//!         for plan in plans.chunks(horizon) {
//!             let mut x = self.x;
//!             for u in plan { x += u; self.mean.push(x); }
//!         }
//!         self.var.clear();
//!         self.var.resize(self.mean.len(), 0.0);
//!         Ok(Predictions { steps: horizon, mean: &self.mean, var: &self.var, diverged: None })
//!     }
//! }
//!
//! # fn main() -> mts3_plan::Result<()> {
//! let mut model = Integrator { x: 3.0, mean: vec![], var: vec![] };
//! let cfg = CemConfig { horizon: 5, candidates: 200, elites: 20, ..CemConfig::default() };
//! let mut cem = Cem::new(cfg, Bounds::symmetric(&[1.0])?)?;
//! // Drive x to 0: the squared distance at every step.
//! let cost = |s: &StepView<'_>| s.mean[0] * s.mean[0];
//! let plan = cem.plan(&mut model, &cost, Budget::iterations(10))?;
//! assert!(plan.actions[0] < -0.9, "full speed towards 0 first: {}", plan.actions[0]);
//! # Ok(())
//! # }
//! ```

mod cem;
mod error;
mod mppi;
mod sampling;

pub use cem::{Cem, CemConfig, elite_update};
pub use error::{Error, Result};
pub use mppi::{Mppi, MppiConfig, mppi_weights};

use std::time::{Duration, Instant};

/// What a planner asks of a model: roll out `K` candidate plans at once.
pub trait Rollout {
    /// Action channels `A`.
    fn act_dim(&self) -> usize;
    /// Observation channels `D`.
    fn obs_dim(&self) -> usize;
    /// Predicts every candidate of `plans` (`K × horizon × A`, row-major) over its steps.
    ///
    /// # Errors
    /// Whatever the model refuses.
    fn rollout(&mut self, plans: &[f32], horizon: usize) -> Result<Predictions<'_>>;
}

/// The predictions of one [`Rollout::rollout`].
#[derive(Debug, Clone, Copy)]
pub struct Predictions<'a> {
    /// Predicted steps per candidate, `S ≥ horizon`: the model may predict steps that come
    /// before the candidate's actions (actions it had committed already); the candidate's
    /// action `j` is applied at step `S − horizon + j`.
    pub steps: usize,
    /// Means, `K × S × D`.
    pub mean: &'a [f32],
    /// Variances, `K × S × D`.
    pub var: &'a [f32],
    /// Per candidate, the first step whose prediction diverged (`None`: all finite). `None`
    /// for the whole slice: no candidate diverged.
    pub diverged: Option<&'a [Option<usize>]>,
}

/// One predicted step, as a [`Cost`] sees it.
#[derive(Debug, Clone, Copy)]
pub struct StepView<'a> {
    /// The step, from 0 (the first predicted step) to `steps − 1`.
    pub step: usize,
    /// Predicted steps per candidate.
    pub steps: usize,
    /// Predicted mean, `D`.
    pub mean: &'a [f32],
    /// Predicted variance, `D`.
    pub var: &'a [f32],
    /// The candidate's action at this step (`None` for a step of actions committed before the
    /// candidate's).
    pub action: Option<&'a [f32]>,
}

/// The cost of one predicted step; a candidate's cost is the sum over its steps.
pub trait Cost {
    /// The step's cost (lower is better); non-finite counts as `+∞`.
    fn step_cost(&self, step: &StepView<'_>) -> f32;
}

impl<F: Fn(&StepView<'_>) -> f32> Cost for F {
    fn step_cost(&self, step: &StepView<'_>) -> f32 {
        self(step)
    }
}

/// The cost of every candidate at once, for a cost computed in a batch (a NumPy function over
/// all candidates, a GPU kernel): [`Cem::plan_batch`], [`Mppi::plan_batch`].
pub trait BatchCost {
    /// Writes each candidate's total cost into `costs` (`K`); `plans` are the candidates
    /// (`K × horizon × A`). Non-finite costs count as `+∞`, and a diverged candidate costs
    /// `+∞` whatever is written for it.
    ///
    /// # Errors
    /// Whatever the cost's own computation reports.
    fn costs(
        &mut self,
        predictions: &Predictions<'_>,
        plans: &[f32],
        horizon: usize,
        costs: &mut [f32],
    ) -> Result<()>;
}

/// A per-step [`Cost`] summed over the steps, as a [`BatchCost`].
struct PerStep<'c> {
    cost: &'c dyn Cost,
    act_dim: usize,
    obs_dim: usize,
}

impl<'c> PerStep<'c> {
    fn new(cost: &'c dyn Cost, bounds: &Bounds, obs_dim: usize) -> Self {
        Self {
            cost,
            act_dim: bounds.channels(),
            obs_dim,
        }
    }
}

/// The action channels of `bounds`, refused by the planner `name` when the model has others.
fn check_channels(name: &str, bounds: &Bounds, model_act_dim: usize) -> Result<usize> {
    let a = bounds.channels();
    if model_act_dim != a {
        return Err(Error::Config(format!(
            "{name}: bounds for {a} action channels, the model has {model_act_dim}"
        )));
    }
    Ok(a)
}

impl BatchCost for PerStep<'_> {
    fn costs(
        &mut self,
        p: &Predictions<'_>,
        plans: &[f32],
        horizon: usize,
        costs: &mut [f32],
    ) -> Result<()> {
        step_costs(
            p,
            plans,
            horizon,
            self.act_dim,
            self.obs_dim,
            self.cost,
            costs,
        );
        Ok(())
    }
}

/// Per-channel action bounds `low ≤ a ≤ high`: every sampled action is clipped into them.
#[derive(Debug, Clone, PartialEq)]
pub struct Bounds {
    low: Vec<f32>,
    high: Vec<f32>,
}

impl Bounds {
    /// Bounds `low[i] ≤ a_i ≤ high[i]`.
    ///
    /// # Errors
    /// [`Error::Config`] for lengths that differ, no channel, a non-finite bound or
    /// `low > high`.
    pub fn new(low: &[f32], high: &[f32]) -> Result<Self> {
        if low.is_empty() || low.len() != high.len() {
            return Err(Error::Config(format!(
                "bounds: {} low and {} high values; need one of each per action channel",
                low.len(),
                high.len()
            )));
        }
        for (i, (l, h)) in low.iter().zip(high).enumerate() {
            if !l.is_finite() || !h.is_finite() || l > h {
                return Err(Error::Config(format!(
                    "bounds of action channel {i}: [{l}, {h}] is not a finite interval"
                )));
            }
        }
        Ok(Self {
            low: low.to_vec(),
            high: high.to_vec(),
        })
    }

    /// Bounds `−r[i] ≤ a_i ≤ r[i]`.
    ///
    /// # Errors
    /// As [`Bounds::new`].
    pub fn symmetric(r: &[f32]) -> Result<Self> {
        let low: Vec<f32> = r.iter().map(|v| -v).collect();
        Self::new(&low, r)
    }

    /// Action channels.
    pub fn channels(&self) -> usize {
        self.low.len()
    }

    /// Lower bounds.
    pub fn low(&self) -> &[f32] {
        &self.low
    }

    /// Upper bounds.
    pub fn high(&self) -> &[f32] {
        &self.high
    }

    /// The middle of each channel's interval.
    pub fn middle(&self) -> impl Iterator<Item = f32> + '_ {
        self.low.iter().zip(&self.high).map(|(l, h)| 0.5 * (l + h))
    }

    /// Clips `plan` (`… × A`) into the bounds.
    pub fn clip(&self, plan: &mut [f32]) {
        let a = self.low.len();
        for (i, v) in plan.iter_mut().enumerate() {
            *v = v.clamp(self.low[i % a], self.high[i % a]);
        }
    }
}

/// When a planner stops within one control step: after `iterations`, or once `time` has
/// passed (checked between iterations; at least one iteration always runs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Budget {
    /// Most iterations.
    pub iterations: usize,
    /// Most wall-clock time, if any.
    pub time: Option<Duration>,
}

impl Budget {
    /// `n` iterations, no time limit.
    pub fn iterations(n: usize) -> Self {
        Self {
            iterations: n,
            time: None,
        }
    }

    /// As many iterations as fit in `time` (at least one).
    pub fn time(time: Duration) -> Self {
        Self {
            iterations: usize::MAX,
            time: Some(time),
        }
    }

    fn go_on(&self, done: usize, start: Instant) -> bool {
        done == 0 || (done < self.iterations && self.time.is_none_or(|t| start.elapsed() < t))
    }
}

/// What one control step's planning found.
#[derive(Debug, Clone, Copy)]
pub struct Plan<'a> {
    /// The plan to act on, `horizon × A`: its first actions are the ones to commit.
    pub actions: &'a [f32],
    /// Its cost (for CEM the best candidate's; for MPPI the cost of the weighted plan's own
    /// rollout is not computed: the weighted mean of the last iteration's costs).
    pub cost: f32,
    /// Iterations run.
    pub iterations: usize,
    /// Candidates whose rollout diverged, over all iterations.
    pub diverged: usize,
}

/// Checks the rollout's shape, has `cost` fill `costs`, and sets `+∞` for diverged candidates
/// and non-finite costs; returns the number of diverged candidates.
fn candidate_costs(
    p: &Predictions<'_>,
    plans: &[f32],
    horizon: usize,
    obs_dim: usize,
    cost: &mut dyn BatchCost,
    costs: &mut [f32],
) -> Result<usize> {
    let (k, s, d) = (costs.len(), p.steps, obs_dim);
    if s < horizon || p.mean.len() != k * s * d || p.var.len() != k * s * d {
        return Err(Error::Model(format!(
            "the rollout returned {} means and {} variances for {k} candidates of {s} steps × \
             {d} channels (horizon {horizon})",
            p.mean.len(),
            p.var.len()
        )));
    }
    cost.costs(p, plans, horizon, costs)?;
    let mut diverged = 0;
    for (c, total) in costs.iter_mut().enumerate() {
        if p.diverged
            .is_some_and(|dv| dv.get(c).copied().flatten().is_some())
        {
            *total = f32::INFINITY;
            diverged += 1;
        } else if !total.is_finite() {
            *total = f32::INFINITY;
        }
    }
    Ok(diverged)
}

/// Sums each candidate's step costs into `costs` (diverged candidates are skipped: the caller
/// sets them to `+∞`).
fn step_costs(
    p: &Predictions<'_>,
    plans: &[f32],
    horizon: usize,
    act_dim: usize,
    d: usize,
    cost: &dyn Cost,
    costs: &mut [f32],
) {
    let s = p.steps;
    let first = s - horizon;
    for (c, total) in costs.iter_mut().enumerate() {
        if p.diverged
            .is_some_and(|dv| dv.get(c).copied().flatten().is_some())
        {
            continue;
        }
        let mut sum = 0.0f32;
        for step in 0..s {
            let row = (c * s + step) * d..(c * s + step + 1) * d;
            let action = (step >= first).then(|| {
                let j = (c * horizon + step - first) * act_dim;
                &plans[j..j + act_dim]
            });
            sum += cost.step_cost(&StepView {
                step,
                steps: s,
                mean: &p.mean[row.clone()],
                var: &p.var[row],
                action,
            });
        }
        *total = sum;
    }
}

/// Shifts a plan (`horizon × A`) left by `n` actions, filling the tail with its last action:
/// the warm start of the next control step after `n` actions were committed (`n ≥ horizon`:
/// the last action everywhere).
fn shift_plan(plan: &mut [f32], n: usize, a: usize) {
    let h = plan.len() / a;
    if n == 0 || h == 0 {
        return;
    }
    let keep = h.saturating_sub(n).max(1);
    if n < h {
        plan.copy_within(n * a.., 0);
    } else {
        plan.copy_within((h - 1) * a.., 0);
    }
    let (head, tail) = plan.split_at_mut(keep * a);
    let src = &head[(keep - 1) * a..keep * a];
    for row in tail.chunks_exact_mut(a) {
        row.copy_from_slice(src);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_shift_moves_the_plan_and_holds_its_last_action() {
        let mut p = [1.0, 10.0, 2.0, 20.0, 3.0, 30.0];
        shift_plan(&mut p, 1, 2);
        assert_eq!(p, [2.0, 20.0, 3.0, 30.0, 3.0, 30.0]);
        let mut p = [1.0, 2.0, 3.0];
        shift_plan(&mut p, 5, 1);
        assert_eq!(
            p,
            [3.0, 3.0, 3.0],
            "a shift past the end holds the last action"
        );
    }

    #[test]
    fn bounds_clip_and_refuse_what_is_no_interval() {
        let b = Bounds::new(&[-1.0, 0.0], &[1.0, 2.0]).unwrap();
        let mut p = [-3.0, 3.0, 0.5, -1.0];
        b.clip(&mut p);
        assert_eq!(p, [-1.0, 2.0, 0.5, 0.0]);
        assert!(Bounds::new(&[1.0], &[0.0]).is_err());
        assert!(Bounds::new(&[f32::NAN], &[0.0]).is_err());
        assert!(Bounds::new(&[], &[]).is_err());
        assert!(Bounds::new(&[0.0], &[1.0, 2.0]).is_err());
    }
}
