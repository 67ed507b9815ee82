//! What a step costs: the multiply–adds of the streaming filter's products, per step, per
//! pushed action and per window boundary ([`StreamingFilter::cost`]).

use super::StreamingFilter;

/// Multiply–adds of the streaming filter's products (dense count: ReLU zeros not skipped).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StepCost {
    /// A step with an observation (encoders, update, predict, decoder).
    pub observed_step: usize,
    /// A step without one (predict and decoder).
    pub missing_step: usize,
    /// Each pushed action (control model and every level's abstract-action encoder).
    pub per_action: usize,
    /// Extra work at a window boundary of every level (task priors, task terms), split between
    /// the window's last step (each level's `X μ⁺`, `fact(X, Σ⁺)`) and the next window's first.
    pub boundary: usize,
}

impl StreamingFilter {
    /// Multiply–adds per step, per action and per window boundary of this filter's sizes.
    pub fn cost(&self) -> StepCost {
        let (n2, n3) = (2 * self.m, 3 * self.m);
        let fast_task = if self.c.is_some() {
            n2 * n2 + n3 * n3
        } else {
            0
        };
        let decoder = self.dec_mean_hidden.macs()
            + self.dec_mean_out.macs()
            + self.dec_var_hidden.macs()
            + self.dec_var_out.macs();
        let predict = n2 * n2 + n3 * n3;
        let abs_obs: usize = self.slow.iter().map(|l| l.obs_enc.macs()).sum();
        let abs_act: usize = self.slow.iter().map(|l| l.act_enc.macs()).sum();
        let boundary: usize = self
            .slow
            .iter()
            .map(|l| {
                let up = if l.c.is_some() { n2 * n2 + n3 * n3 } else { 0 };
                n2 * n2 + n3 * n3 + n2 * n2 + n2 * n3 + up
            })
            .sum::<usize>()
            + fast_task;
        StepCost {
            observed_step: self.enc.macs() + abs_obs + predict + decoder,
            missing_step: predict + decoder,
            per_action: self.ctl_hidden.macs() + self.ctl_out.macs() + abs_act,
            boundary,
        }
    }
}
