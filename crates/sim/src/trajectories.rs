//! Plain simulated trajectories in batch-major, row-major buffers.

use crate::spec::Spec;

/// `n` simulated trajectories of `steps` actions each, stored contiguously.
///
/// Layout (all row-major, trajectory-major):
/// - `observations`: `n × (steps + 1) × obs_dim`; observation `t` is the state logged *before*
///   action `t` is applied, so observation `t + 1` is the target of step `t`;
/// - `actions`: `n × steps × act_dim`;
/// - `conditions`: `n × (steps + 1) × cond_dim`, the hidden condition at the time of observation `t`.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectories {
    /// What the channels mean, and at which rate they were logged.
    pub spec: Spec,
    /// Seed the trajectories were drawn from.
    pub seed: u64,
    /// Number of trajectories.
    pub n: usize,
    /// Actions per trajectory (observations per trajectory: `steps + 1`).
    pub steps: usize,
    /// `n × (steps + 1) × obs_dim` observations.
    pub observations: Vec<f32>,
    /// `n × steps × act_dim` actions.
    pub actions: Vec<f32>,
    /// `n × (steps + 1) × cond_dim` hidden conditions.
    pub conditions: Vec<f32>,
}

impl Trajectories {
    /// Zero-filled buffers for `n` trajectories of `steps` steps.
    pub(crate) fn zeros(spec: Spec, seed: u64, n: usize, steps: usize) -> Self {
        let (d, a, c) = (spec.obs_dim(), spec.act_dim(), spec.cond_dim());
        Self {
            observations: vec![0.0; n * (steps + 1) * d],
            actions: vec![0.0; n * steps * a],
            conditions: vec![0.0; n * (steps + 1) * c],
            spec,
            seed,
            n,
            steps,
        }
    }

    /// Observations of trajectory `i`, `(steps + 1) × obs_dim`.
    pub fn observations_of(&self, i: usize) -> &[f32] {
        let len = (self.steps + 1) * self.spec.obs_dim();
        &self.observations[i * len..(i + 1) * len]
    }

    /// Actions of trajectory `i`, `steps × act_dim`.
    pub fn actions_of(&self, i: usize) -> &[f32] {
        let len = self.steps * self.spec.act_dim();
        &self.actions[i * len..(i + 1) * len]
    }

    /// Hidden conditions of trajectory `i`, `(steps + 1) × cond_dim`.
    pub fn conditions_of(&self, i: usize) -> &[f32] {
        let len = (self.steps + 1) * self.spec.cond_dim();
        &self.conditions[i * len..(i + 1) * len]
    }

    /// Observation `t` of trajectory `i`.
    pub fn observation(&self, i: usize, t: usize) -> &[f32] {
        let d = self.spec.obs_dim();
        &self.observations_of(i)[t * d..(t + 1) * d]
    }

    /// Action `t` of trajectory `i`.
    pub fn action(&self, i: usize, t: usize) -> &[f32] {
        let a = self.spec.act_dim();
        &self.actions_of(i)[t * a..(t + 1) * a]
    }

    /// Hidden condition at observation `t` of trajectory `i`.
    pub fn condition(&self, i: usize, t: usize) -> &[f32] {
        let c = self.spec.cond_dim();
        &self.conditions_of(i)[t * c..(t + 1) * c]
    }

    /// Duration of one step in seconds.
    pub fn dt(&self) -> f64 {
        1.0 / self.spec.rate_hz
    }
}

/// Mutable views of one trajectory's buffers, handed to a simulator's rollout.
#[derive(Debug)]
pub struct TrajectoryMut<'a> {
    /// `(steps + 1) × obs_dim`.
    pub observations: &'a mut [f32],
    /// `steps × act_dim`.
    pub actions: &'a mut [f32],
    /// `(steps + 1) × cond_dim`.
    pub conditions: &'a mut [f32],
    /// Number of actions.
    pub steps: usize,
}

/// Writes an f64 vector into an f32 row; returns `false` if any value is not finite.
pub(crate) fn write_row(dst: &mut [f32], src: &[f64]) -> bool {
    let mut finite = true;
    for (d, s) in dst.iter_mut().zip(src) {
        finite &= s.is_finite();
        *d = *s as f32;
    }
    finite
}
