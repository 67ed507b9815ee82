//! Candidate plans rolled out from a [`Filter`]'s belief, in one call: what a model-predictive
//! planner asks of the world model at every control step.
//!
//! After real observations, the filter holds both levels' beliefs, the queued (committed)
//! actions and its place in the current windows. [`Filter::rollout`] branches `K` candidate
//! plans off that state — each continues the queue with its own `horizon` actions — and
//! predicts every step open loop: the queued actions first, then the candidate's. The first
//! step may take the current observation, one the filter has not stepped yet because the action
//! after it is the planner's to choose (in a closed loop: the observation at a window's start).
//! The filter itself is not touched. Each worker is a clone of the streaming filter made once
//! ([`Rollouts::new`]); a rollout copies the filter's state into it
//! ([`mts3_ssm::StreamingFilter::copy_state_from`]), so after the first call of a given size
//! nothing is allocated (with one thread; more threads spawn scoped threads per call).
//!
//! The numbers are the batch path's: candidate `k`'s rollout equals [`crate::Model::predict`]
//! of the same context and actions (the context, the queued actions, then the candidate's),
//! rows 1 onwards (rows 0 onwards when the current observation is the context's last), to f32
//! rounding (`crates/mts3/tests/library.rs`).
//!
//! Why candidates begin after the queue: a window's abstract action summarises all of its
//! actions, so the current window's task prior was fixed when the window began, from the
//! actions queued then. A planner therefore commits a window at a time (push its first window
//! to the filter, replan at the next window start), and a plan must end at a window boundary of
//! the top level.

use crate::error::{Error, Result};
use crate::filter::Filter;

/// The workers and the outputs of [`Filter::rollout`], allocated once and reused.
#[derive(Debug)]
pub struct Rollouts {
    workers: Vec<Worker>,
    /// The current observation, normalized.
    observed: Vec<f32>,
    candidates: usize,
    steps: usize,
    obs_dim: usize,
    mean: Vec<f32>,
    var: Vec<f32>,
    diverged: Vec<Option<usize>>,
}

#[derive(Debug)]
struct Worker {
    filter: mts3_ssm::StreamingFilter,
    /// One candidate's actions, normalized.
    act: Vec<f32>,
}

impl Rollouts {
    /// Rollout buffers for `filter`'s model, with `threads` workers (each a copy of the packed
    /// weights).
    ///
    /// # Errors
    /// [`Error::Usage`] for `threads = 0`.
    pub fn new(filter: &Filter, threads: usize) -> Result<Self> {
        if threads == 0 {
            return Err(Error::Usage("rollouts: threads must be at least 1".into()));
        }
        let workers = (0..threads)
            .map(|_| Worker {
                filter: filter.inner().clone(),
                act: Vec::new(),
            })
            .collect();
        Ok(Self {
            workers,
            observed: vec![0.0; filter.obs_dim()],
            candidates: 0,
            steps: 0,
            obs_dim: filter.obs_dim(),
            mean: Vec::new(),
            var: Vec::new(),
            diverged: Vec::new(),
        })
    }

    /// Worker threads.
    pub fn threads(&self) -> usize {
        self.workers.len()
    }

    /// Candidates of the last rollout.
    pub fn candidates(&self) -> usize {
        self.candidates
    }

    /// Predicted steps per candidate in the last rollout: the queued actions' and the
    /// candidate's. Step `j` predicts the observation `j + 1` steps after the filter's last
    /// prediction.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// Candidate `k`'s predicted means, `steps × D` row-major, in the data's units.
    pub fn mean(&self, k: usize) -> &[f32] {
        let n = self.steps * self.obs_dim;
        &self.mean[k * n..(k + 1) * n]
    }

    /// Candidate `k`'s predicted variances, `steps × D`, in the data's units (calibrated where
    /// the model is).
    pub fn var(&self, k: usize) -> &[f32] {
        let n = self.steps * self.obs_dim;
        &self.var[k * n..(k + 1) * n]
    }

    /// All candidates' means, `K × steps × D`.
    pub fn means(&self) -> &[f32] {
        &self.mean
    }

    /// All candidates' variances, `K × steps × D`.
    pub fn vars(&self) -> &[f32] {
        &self.var
    }

    /// The first step of candidate `k` whose prediction overflowed, if any: a result, not an
    /// error (a planner gives that candidate an infinite cost). From there on its means are NaN
    /// and its variances infinite.
    pub fn diverged_at(&self, k: usize) -> Option<usize> {
        self.diverged[k]
    }

    fn resize(&mut self, candidates: usize, steps: usize) {
        self.candidates = candidates;
        self.steps = steps;
        let n = candidates * steps * self.obs_dim;
        self.mean.resize(n, 0.0);
        self.var.resize(n, 0.0);
        self.diverged.resize(candidates, None);
    }
}

impl Filter {
    /// Rolls out the candidate plans `plans` (`K × horizon × A` row-major, the data's units)
    /// from this filter's state into `out` (see the [module docs](crate::rollouts)), the first
    /// step with the current observation `observed` (`D` values, the data's units) where given;
    /// this filter is unchanged.
    ///
    /// # Errors
    /// [`Error::Usage`] when `plans` is not whole candidates of `horizon` actions, holds a
    /// non-finite value, or does not end at a top-level window boundary, when `observed` is not
    /// `D` finite values, or when `out` was made for another model.
    pub fn rollout(
        &self,
        observed: Option<&[f32]>,
        plans: &[f32],
        horizon: usize,
        out: &mut Rollouts,
    ) -> Result<()> {
        let a = self.act_dim();
        let f = self.inner();
        let per = horizon.checked_mul(a).filter(|&n| n > 0).ok_or_else(|| {
            Error::Usage(format!("rollout: horizon = {horizon}: must be at least 1"))
        })?;
        if plans.is_empty() || plans.len() % per != 0 {
            return Err(Error::Usage(format!(
                "rollout: {} plan values are not whole candidates of {horizon} steps × {a} \
                 actions",
                plans.len()
            )));
        }
        if let Some(i) = plans.iter().position(|v| !v.is_finite()) {
            return Err(Error::Usage(format!(
                "rollout: plan value {} at index {i} (candidate {}, step {}) is not finite",
                plans[i],
                i / per,
                (i % per) / a
            )));
        }
        let (t, queued, top) = (f.steps(), f.queued(), f.top_window());
        let end = t + queued + horizon;
        if end % top != 0 {
            return Err(Error::Usage(format!(
                "rollout: the plans end at step {end}, {} steps into a window of {top}: plan \
                 whole windows (the slow scale summarises each window's actions); horizon {} \
                 would end at the next boundary",
                end % top,
                horizon + top - end % top
            )));
        }
        if out.obs_dim != self.obs_dim() {
            return Err(Error::Usage(
                "rollout: the buffers were made for another model".into(),
            ));
        }
        let observed = match observed {
            Some(o) => {
                if o.len() != self.obs_dim() || o.iter().any(|v| !v.is_finite()) {
                    return Err(Error::Usage(format!(
                        "rollout: the current observation must be {} finite values, got {:?}",
                        self.obs_dim(),
                        o
                    )));
                }
                out.observed.copy_from_slice(o);
                self.normalize_observation(&mut out.observed);
                true
            }
            None => false,
        };
        let k = plans.len() / per;
        out.resize(k, queued + horizon);
        let threads = out.workers.len().min(k);
        let chunk = k.div_ceil(threads);
        let n = out.steps * out.obs_dim;
        let Rollouts {
            workers,
            observed: first,
            mean,
            var,
            diverged,
            ..
        } = out;
        let first = observed.then_some(&first[..]);
        let jobs = workers
            .iter_mut()
            .zip(plans.chunks(chunk * per))
            .zip(mean.chunks_mut(chunk * n))
            .zip(var.chunks_mut(chunk * n))
            .zip(diverged.chunks_mut(chunk));
        if threads == 1 {
            for ((((w, p), m), v), d) in jobs {
                self.roll(w, first, p, per, m, v, d)?;
            }
            return Ok(());
        }
        std::thread::scope(|scope| {
            let handles: Vec<_> = jobs
                .map(|((((w, p), m), v), d)| {
                    scope.spawn(move || self.roll(w, first, p, per, m, v, d))
                })
                .collect();
            handles
                .into_iter()
                .try_for_each(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
        })
    }

    /// One worker's candidates (`plans`, `per` values each) into its rows of the outputs.
    fn roll(
        &self,
        w: &mut Worker,
        first: Option<&[f32]>,
        plans: &[f32],
        per: usize,
        mean: &mut [f32],
        var: &mut [f32],
        diverged: &mut [Option<usize>],
    ) -> Result<()> {
        let (d, a) = (self.obs_dim(), self.act_dim());
        let steps = mean.len() / diverged.len().max(1) / d;
        for (c, plan) in plans.chunks_exact(per).enumerate() {
            w.act.clear();
            w.act.extend_from_slice(plan);
            self.normalize_actions(&mut w.act);
            let f = &mut w.filter;
            f.copy_state_from(self.inner())?;
            let (m, v) = (
                &mut mean[c * steps * d..(c + 1) * steps * d],
                &mut var[c * steps * d..(c + 1) * steps * d],
            );
            diverged[c] = None;
            let mut pushed = 0;
            for s in 0..steps {
                // Greedy: the queue takes what it can; a window's start then has its window.
                while pushed * a < w.act.len() && f.queued() < f.capacity() {
                    f.push_actions(&w.act[pushed * a..(pushed + 1) * a])?;
                    pushed += 1;
                }
                let row = s * d..(s + 1) * d;
                match f.step(if s == 0 { first } else { None }) {
                    Ok(p) => {
                        m[row.clone()].copy_from_slice(p.mean);
                        v[row.clone()].copy_from_slice(p.var);
                        self.to_data_units(&mut m[row.clone()], &mut v[row]);
                    }
                    Err(mts3_train::ModelError::NonFinite { .. }) => {
                        diverged[c] = Some(s);
                        m[s * d..].fill(f32::NAN);
                        v[s * d..].fill(f32::INFINITY);
                        break;
                    }
                    Err(e) => return Err(e.into()),
                }
            }
        }
        Ok(())
    }
}

/// A filter and its rollout buffers as the model a planner plans on ([`mts3_plan::Rollout`]):
/// `Cem::plan(&mut FilterRollout { filter: &f, rollouts: &mut r }, …)`.
#[derive(Debug)]
pub struct FilterRollout<'a> {
    /// The filter whose belief the candidates branch off.
    pub filter: &'a Filter,
    /// The buffers the candidates are rolled out into.
    pub rollouts: &'a mut Rollouts,
    /// The current observation, not stepped yet (see [`Filter::rollout`]).
    pub observed: Option<&'a [f32]>,
}

impl mts3_plan::Rollout for FilterRollout<'_> {
    fn act_dim(&self) -> usize {
        self.filter.act_dim()
    }

    fn obs_dim(&self) -> usize {
        self.filter.obs_dim()
    }

    fn rollout(
        &mut self,
        plans: &[f32],
        horizon: usize,
    ) -> mts3_plan::Result<mts3_plan::Predictions<'_>> {
        self.filter
            .rollout(self.observed, plans, horizon, self.rollouts)
            .map_err(|e| mts3_plan::Error::Model(e.to_string()))?;
        let r = &*self.rollouts;
        Ok(mts3_plan::Predictions {
            steps: r.steps,
            mean: &r.mean,
            var: &r.var,
            diverged: Some(&r.diverged),
        })
    }
}
