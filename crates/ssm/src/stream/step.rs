//! One step and one pushed action of the [`StreamingFilter`] (docs/math.md §7–§9): the network
//! layers (`layers.rs`) around `mts3-belief`'s row kernels, in the batch path's order. Compiled
//! inline into each instruction set's copy (`isa.rs`).

use mts3_belief::{
    fast_predict_row, observation_update_row, task_predict_row_posterior, task_predict_row_rest,
};

use super::StreamingFilter;
use super::layers::{relu, softplus_floor};

impl StreamingFilter {
    /// One planned action: its control term into the ring, its abstract-action elements into
    /// each level's aggregation (docs/math.md (M13), prior `N(0, 1)`), finished at the window's
    /// end.
    #[inline(always)]
    pub(super) fn push_one(&mut self, act: &[f32]) {
        let s = self.pushed;
        let (a, n2) = (self.act_dim, 2 * self.m);
        let row = &mut self.control[(s % self.capacity) * n2..(s % self.capacity + 1) * n2];
        let h = &mut self.hidden[..self.ctl_hidden.output];
        self.ctl_hidden.forward(act, &mut self.idx, h);
        relu(h);
        if let Some((g, b, eps)) = &self.ctl_norm {
            let inv_n = 1.0 / h.len() as f32;
            let mu = h.iter().copied().sum::<f32>() * inv_n;
            let var = h.iter().map(|&v| (v - mu) * (v - mu)).sum::<f32>() * inv_n;
            let rstd = 1.0 / (var + eps).sqrt();
            for ((v, g), b) in h.iter_mut().zip(g).zip(b) {
                *v = g * ((*v - mu) * rstd) + b;
            }
        }
        self.ctl_out.forward(h, &mut self.idx, row);
        self.input[..a].copy_from_slice(act);
        for l in &mut self.slow {
            let k = s % l.stride;
            self.input[a] = (k as f64 / l.stride as f64) as f32;
            l.act_enc.forward(
                &self.input[..a + 1],
                &mut self.hidden,
                &mut self.idx,
                &mut self.enc_out,
            );
            let (alpha, rho) = self.enc_out.split_at(n2);
            l.act_sums.add(alpha, rho);
            if k + 1 == l.stride {
                let slot = (s / l.stride) % l.slots;
                l.act_sums.finish(
                    &mut l.act_mean[slot * n2..(slot + 1) * n2],
                    &mut l.act_var[slot * n2..(slot + 1) * n2],
                );
            }
        }
        self.pushed += 1;
    }

    /// One step (docs/math.md §7–§9); the caller checked the inputs and the queue.
    #[inline(always)]
    pub(super) fn advance(&mut self, obs: Option<&[f32]>) {
        let t = self.t;
        self.begin_windows(t);
        self.observe(t, obs);
        self.predict(t);
        self.decode();
        self.end_windows(t);
        self.t += 1;
    }

    /// 1. Window boundaries, bottom level first: level i's new prior uses level i+1's prior of
    ///    the window just ended, before level i+1 itself moves on; then the fast predict's task
    ///    term of a new level-1 window. Inline into the caller's instruction-set copy, as every
    ///    stage of [`Self::advance`].
    #[inline(always)]
    fn begin_windows(&mut self, t: usize) {
        let n2 = 2 * self.m;
        for i in 0..self.slow.len() {
            let (lower, upper) = self.slow.split_at_mut(i + 1);
            let l = &mut lower[i];
            if t == 0 || t % l.stride != 0 {
                continue;
            }
            let slot = (t / l.stride) % l.slots;
            let (am, av) = (
                &l.act_mean[slot * n2..(slot + 1) * n2],
                &l.act_var[slot * n2..(slot + 1) * n2],
            );
            let coupling = match (&l.c, upper.first()) {
                (Some(c), Some(up)) => Some((c, &up.prior_mean[..], &up.prior_cov[..])),
                _ => None,
            };
            // `X μ⁺`, `fact(X, Σ⁺)` were done at the last window's end.
            task_predict_row_rest(
                &l.y,
                am,
                (!self.drop_action_covariance).then_some(av),
                coupling,
                &l.noise,
                &mut l.next_mean,
                &mut l.next_cov,
            );
            std::mem::swap(&mut l.prior_mean, &mut l.next_mean);
            std::mem::swap(&mut l.prior_cov, &mut l.next_cov);
        }
        if let (Some(c), Some(l1)) = (&self.c, self.slow.first())
            && t % l1.stride == 0
        {
            self.term.set(c, &l1.prior_mean, &l1.prior_cov, &self.q);
        }
    }

    /// 2. Observation update (docs/math.md (M7)), and 3. the abstract observations' sums.
    #[inline(always)]
    fn observe(&mut self, t: usize, obs: Option<&[f32]>) {
        let (m, d) = (self.m, self.obs_dim);
        let idx = &mut self.idx;
        match obs {
            None => {
                self.post_mean.copy_from_slice(&self.prior_mean);
                self.post_cov.copy_from_slice(&self.prior_cov);
            }
            Some(o) => {
                self.enc
                    .forward(o, &mut self.hidden, idx, &mut self.enc_out);
                let (w, r) = (&self.enc_out[..m], &self.enc_out[m..2 * m]);
                observation_update_row(
                    &self.prior_mean,
                    &self.prior_cov,
                    w,
                    r,
                    &mut self.post_mean,
                    &mut self.post_cov,
                );
                self.input[..d].copy_from_slice(o);
                for l in &mut self.slow {
                    self.input[d] = ((t % l.stride) as f64 / l.stride as f64) as f32;
                    l.obs_enc.forward(
                        &self.input[..d + 1],
                        &mut self.hidden,
                        idx,
                        &mut self.enc_out,
                    );
                    l.sums.add(&self.enc_out[..m], &self.enc_out[m..2 * m]);
                }
            }
        }
    }

    /// 4. Task-conditional predict with a_t and the window's task term.
    #[inline(always)]
    fn predict(&mut self, t: usize) {
        let n2 = 2 * self.m;
        let slot = t % self.capacity;
        fast_predict_row(
            &self.a,
            &self.post_mean,
            &self.post_cov,
            &self.control[slot * n2..(slot + 1) * n2],
            &self.term,
            &mut self.prior_mean,
            &mut self.prior_cov,
        );
    }

    /// 5. Decode the prior: the prediction of o_{t+1}.
    #[inline(always)]
    fn decode(&mut self) {
        let idx = &mut self.idx;
        let h = &mut self.hidden[..self.dec_mean_hidden.output];
        self.dec_mean_hidden.forward(&self.prior_mean, idx, h);
        relu(h);
        self.dec_mean_out.forward(h, idx, &mut self.pred_mean);
        let h = &mut self.hidden[..self.dec_var_hidden.output];
        self.dec_var_hidden.forward(&self.prior_cov, idx, h);
        relu(h);
        self.dec_var_out.forward(h, idx, &mut self.pred_var);
        softplus_floor(&mut self.pred_var);
    }

    /// 6. Window ends: the task update of each finished window (docs/math.md (M28)), and the
    ///    first part of the next window's task prior.
    #[inline(always)]
    fn end_windows(&mut self, t: usize) {
        for l in &mut self.slow {
            if (t + 1) % l.stride != 0 {
                continue;
            }
            l.sums.update(
                &l.prior_mean,
                &l.prior_cov,
                &mut l.post_mean,
                &mut l.post_cov,
            );
            l.has_post = true;
            l.sums.clear();
            // The part of the next window's task prior that needs only this posterior.
            task_predict_row_posterior(
                &l.x,
                &l.post_mean,
                &l.post_cov,
                &mut l.next_mean,
                &mut l.next_cov,
            );
        }
    }
}
