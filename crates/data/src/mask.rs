//! Observation masks: imputation masks for training and context/horizon masks for evaluation.
//!
//! A [`Mask`] covers one batch of `B` sequences of `T` steps, cut into windows of `H` steps
//! (window `k` holds steps `kH … kH + H − 1`; the last window may be shorter when `H ∤ T`). It is
//! stored **time-major** like [`crate::Batch`]: step `t` of all sequences is the contiguous `B`-slice
//! [`Mask::step`], which is what a recurrence over `t` reads.
//!
//! # Training (docs/math.md §13, paper §"Imputation Based Training")
//! Resampled for every batch by a seeded [`MaskSampler`]:
//! 1. one window rate `p ~ U(0, p_task)` is drawn for the batch;
//! 2. every window except the first of every sequence is masked whole with probability `p` —
//!    the first window is never masked, so the slow scale always starts from real data;
//! 3. every step of a window that is not masked is observed with probability `step_observed`
//!    (paper: 0.85), independently — optionally except the first window's steps, which
//!    [`TrainMaskConfig::first_window_fully_observed`] keeps all.
//!
//! `p_task` follows the [`Curriculum`]: 0.05, raised by 0.1 every 10 epochs, capped at 0.75.
//!
//! # Evaluation (docs/math.md (M49))
//! [`eval_mask`]: the first `k` windows observed, everything after masked (no randomness).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::batch::RngState;
use crate::error::{Result, invalid};

/// Which steps of a batch are observed (`true`) or must be imputed (`false`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Mask {
    batch: usize,
    seq_len: usize,
    window_len: usize,
    observed: Vec<bool>,
    window_observed: Vec<bool>,
}

impl Mask {
    fn all_observed(batch: usize, seq_len: usize, window_len: usize) -> Self {
        let k = seq_len.div_ceil(window_len);
        Self {
            batch,
            seq_len,
            window_len,
            observed: vec![true; seq_len * batch],
            window_observed: vec![true; k * batch],
        }
    }

    /// Batch size `B`.
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// Steps per sequence `T`.
    pub fn seq_len(&self) -> usize {
        self.seq_len
    }

    /// Window length `H`.
    pub fn window_len(&self) -> usize {
        self.window_len
    }

    /// Number of windows `K = ⌈T / H⌉`.
    pub fn n_windows(&self) -> usize {
        self.seq_len.div_ceil(self.window_len)
    }

    /// All step flags, `T × B` time-major.
    pub fn observed(&self) -> &[bool] {
        &self.observed
    }

    /// Flags of step `t` for the whole batch (`B` values). Panics if `t >= T`.
    pub fn step(&self, t: usize) -> &[bool] {
        &self.observed[t * self.batch..(t + 1) * self.batch]
    }

    /// Whether step `t` of sequence `b` is observed. Panics if out of range.
    pub fn is_observed(&self, b: usize, t: usize) -> bool {
        assert!(
            b < self.batch && t < self.seq_len,
            "mask index out of range"
        );
        self.observed[t * self.batch + b]
    }

    /// Window flags, `K × B` time-major: `false` where a whole window was masked.
    pub fn window_observed(&self) -> &[bool] {
        &self.window_observed
    }

    /// Fraction of observed steps.
    pub fn observed_fraction(&self) -> f64 {
        self.observed.iter().filter(|&&o| o).count() as f64 / self.observed.len() as f64
    }
}

/// Training-mask hyperparameters, unchecked; [`check`](Self::check) them once.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrainMaskConfig {
    /// Probability that a step (of a window that is not masked) is observed; paper 0.85.
    pub step_observed: f64,
    /// Window length `H` of the slow time scale.
    pub window_len: usize,
    /// Also exempt the first window's steps from per-step masking, so that every step of it is
    /// observed. Default (`false`): the first window is only exempt from whole-window masking.
    pub first_window_fully_observed: bool,
}

impl TrainMaskConfig {
    /// The paper's setting (`step_observed = 0.85`) for windows of `window_len` steps.
    pub fn paper(window_len: usize) -> Self {
        Self {
            step_observed: 0.85,
            window_len,
            first_window_fully_observed: false,
        }
    }

    /// Validates: `step_observed ∈ [0, 1]`, `window_len ≥ 1`.
    pub fn check(self) -> Result<TrainMaskParams> {
        if !(0.0..=1.0).contains(&self.step_observed) {
            return Err(invalid(
                "step_observed",
                format!("must be in [0, 1], got {}", self.step_observed),
            ));
        }
        if self.window_len == 0 {
            return Err(invalid("window_len", "must be ≥ 1"));
        }
        Ok(TrainMaskParams(self))
    }
}

/// Checked [`TrainMaskConfig`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrainMaskParams(TrainMaskConfig);

impl TrainMaskParams {
    /// The validated values.
    pub fn config(&self) -> &TrainMaskConfig {
        &self.0
    }
}

/// The window-masking curriculum: `p_task(epoch) = min(start + increment · ⌊epoch / every⌋, max)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Curriculum {
    /// `p_task` at epoch 0; paper 0.05.
    pub start: f64,
    /// Raise per stage; paper 0.1.
    pub increment: f64,
    /// Epochs per stage; paper 10.
    pub every: usize,
    /// Cap; paper 0.75.
    pub max: f64,
}

impl Default for Curriculum {
    /// The curriculum of docs/math.md (M46).
    fn default() -> Self {
        Self {
            start: 0.05,
            increment: 0.1,
            every: 10,
            max: 0.75,
        }
    }
}

impl Curriculum {
    /// Validates: all rates in `[0, 1]`, `start ≤ max`, `increment ≥ 0`, `every ≥ 1`.
    pub fn check(self) -> Result<Self> {
        for (name, v) in [("start", self.start), ("max", self.max)] {
            if !(0.0..=1.0).contains(&v) {
                return Err(invalid(
                    if name == "start" {
                        "curriculum.start"
                    } else {
                        "curriculum.max"
                    },
                    format!("must be in [0, 1], got {v}"),
                ));
            }
        }
        if !(self.increment >= 0.0 && self.increment.is_finite()) || self.start > self.max {
            return Err(invalid("curriculum", "needs increment ≥ 0 and start ≤ max"));
        }
        if self.every == 0 {
            return Err(invalid("curriculum.every", "must be ≥ 1"));
        }
        Ok(self)
    }

    /// `p_task` for `epoch` (0-based).
    pub fn p_task(&self, epoch: usize) -> f64 {
        (self.start + self.increment * (epoch / self.every) as f64).min(self.max)
    }

    /// The first epoch (0-based) of the curriculum's last stage, from which `p_task` stays at
    /// `max` (0 when it starts there or never rises). A patience counted before it would judge
    /// a model while its training task is still getting harder.
    pub fn last_stage_epoch(&self) -> usize {
        if self.p_task(0) >= self.max || self.increment <= 0.0 {
            return 0;
        }
        // At most ⌈(max − start) / increment⌉ + 1 stages; the loop agrees with `p_task`'s
        // rounding, which a closed form would not at every rate.
        let stages = ((self.max - self.start) / self.increment).ceil() as usize + 1;
        (1..=stages)
            .map(|k| k * self.every)
            .find(|&e| self.p_task(e) >= self.max)
            .unwrap_or(stages * self.every)
    }
}

/// Seeded sampler of training masks; one per training run, [`sample`](Self::sample) per batch.
#[derive(Clone, Debug)]
pub struct MaskSampler {
    params: TrainMaskConfig,
    rng: ChaCha8Rng,
}

impl MaskSampler {
    /// A sampler whose whole sequence of masks is fixed by `seed`.
    pub fn new(params: TrainMaskParams, seed: u64) -> Self {
        Self {
            params: params.0,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// The position of the sampler's random stream, to continue it later with
    /// [`set_rng_state`](Self::set_rng_state).
    pub fn rng_state(&self) -> RngState {
        RngState::of(&self.rng)
    }

    /// Continues the random stream from a saved [`rng_state`](Self::rng_state): the following
    /// masks are those the saved sampler would have drawn.
    pub fn set_rng_state(&mut self, state: &RngState) {
        self.rng = state.to_rng();
    }

    /// A fresh mask for `batch` sequences of `seq_len` steps with window cap `p_task`.
    ///
    /// # Errors
    /// [`crate::DataError::InvalidParam`] for `batch == 0`, `seq_len == 0` or `p_task ∉ [0, 1]`.
    pub fn sample(&mut self, batch: usize, seq_len: usize, p_task: f64) -> Result<Mask> {
        if batch == 0 || seq_len == 0 {
            return Err(invalid("batch/seq_len", "a mask needs at least one step"));
        }
        let mut m = Mask::all_observed(batch, seq_len, self.params.window_len);
        self.sample_into(&mut m, p_task)?;
        Ok(m)
    }

    /// Resamples `mask` in place (same shape), without allocating.
    ///
    /// # Errors
    /// [`crate::DataError::InvalidParam`] for `p_task ∉ [0, 1]` or a mask of another window length.
    pub fn sample_into(&mut self, mask: &mut Mask, p_task: f64) -> Result<()> {
        if !(0.0..=1.0).contains(&p_task) {
            return Err(invalid(
                "p_task",
                format!("must be in [0, 1], got {p_task}"),
            ));
        }
        if mask.window_len != self.params.window_len {
            return Err(invalid("mask", "window length differs from the sampler's"));
        }
        let (b, h) = (mask.batch, mask.window_len);
        let p_window = p_task * self.rng.random::<f64>();
        let k = mask.n_windows();
        for w in 0..k {
            for i in 0..b {
                // Draw for window 0 too, so that the stream of numbers does not depend on it.
                let u: f64 = self.rng.random();
                mask.window_observed[w * b + i] = w == 0 || u >= p_window;
            }
        }
        for t in 0..mask.seq_len {
            let w = t / h;
            for i in 0..b {
                let u: f64 = self.rng.random();
                let keep = w == 0 && self.params.first_window_fully_observed;
                mask.observed[t * b + i] =
                    mask.window_observed[w * b + i] && (keep || u < self.params.step_observed);
            }
        }
        Ok(())
    }
}

/// Evaluation mask: the first `context_windows` windows of every sequence observed, the rest
/// masked (docs/math.md (M49) uses 2 context windows, horizon `T − 2H`).
///
/// # Errors
/// [`crate::DataError::InvalidParam`] for zero sizes or `context_windows · H > T`.
pub fn eval_mask(
    batch: usize,
    seq_len: usize,
    window_len: usize,
    context_windows: usize,
) -> Result<Mask> {
    if batch == 0 || seq_len == 0 || window_len == 0 {
        return Err(invalid("batch/seq_len/window_len", "must all be ≥ 1"));
    }
    if context_windows == 0 || context_windows * window_len > seq_len {
        return Err(invalid(
            "context_windows",
            format!(
                "need 1 ≤ context_windows and context_windows · H ≤ T; got {context_windows} windows of {window_len} for T = {seq_len}"
            ),
        ));
    }
    let mut m = Mask::all_observed(batch, seq_len, window_len);
    let context = context_windows * window_len;
    for t in context..seq_len {
        m.observed[t * batch..(t + 1) * batch].fill(false);
    }
    for w in context_windows..m.n_windows() {
        m.window_observed[w * batch..(w + 1) * batch].fill(false);
    }
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn curriculum_follows_the_paper() {
        let c = Curriculum::default().check().unwrap();
        assert!((c.p_task(0) - 0.05).abs() < 1e-12);
        assert!((c.p_task(9) - 0.05).abs() < 1e-12);
        assert!((c.p_task(10) - 0.15).abs() < 1e-12);
        assert!((c.p_task(65) - 0.65).abs() < 1e-12);
        assert!((c.p_task(70) - 0.75).abs() < 1e-12);
        assert!((c.p_task(10_000) - 0.75).abs() < 1e-12);
        let bad = Curriculum {
            start: 0.9,
            ..Curriculum::default()
        };
        assert!(bad.check().is_err());
    }

    #[test]
    fn the_last_stage_begins_where_p_task_reaches_its_cap() {
        assert_eq!(Curriculum::default().last_stage_epoch(), 70);
        for (start, increment, every, max) in [
            (0.05, 0.1, 10, 0.75),
            (0.0, 0.3, 4, 0.75),
            (0.1, 0.05, 3, 0.7),
            (0.2, 0.2, 1, 0.2),
            (0.0, 0.0, 10, 0.5),
        ] {
            let c = Curriculum {
                start,
                increment,
                every,
                max,
            };
            let e = c.last_stage_epoch();
            // From `e` on the rate is the cap (or never rises), and not before.
            assert!(
                (e..e + 3 * every).all(|k| c.p_task(k) == c.p_task(e)),
                "{c:?}"
            );
            if e > 0 {
                assert!(c.p_task(e - 1) < c.p_task(e), "{c:?}");
            }
        }
    }

    #[test]
    fn eval_mask_observes_exactly_the_context() {
        let m = eval_mask(3, 10, 3, 2).unwrap();
        assert_eq!(m.n_windows(), 4);
        for b in 0..3 {
            for t in 0..10 {
                assert_eq!(m.is_observed(b, t), t < 6);
            }
        }
        assert_eq!(&m.window_observed()[..6], &[true; 6]);
        assert_eq!(&m.window_observed()[6..], &[false; 6]);
        assert!(eval_mask(3, 10, 3, 4).is_err());
        assert!(eval_mask(3, 10, 3, 0).is_err());
    }

    #[test]
    fn bad_params_are_rejected() {
        assert!(
            TrainMaskConfig {
                step_observed: 1.5,
                ..TrainMaskConfig::paper(3)
            }
            .check()
            .is_err()
        );
        assert!(TrainMaskConfig::paper(0).check().is_err());
        let mut s = MaskSampler::new(TrainMaskConfig::paper(3).check().unwrap(), 0);
        assert!(s.sample(2, 6, 1.1).is_err());
        assert!(s.sample(0, 6, 0.1).is_err());
    }

    #[test]
    fn a_restored_sampler_continues_the_same_masks() {
        let params = TrainMaskConfig::paper(3).check().unwrap();
        let mut a = MaskSampler::new(params, 4);
        let _ = a.sample(5, 12, 0.5).unwrap();
        let mut b = MaskSampler::new(params, 99);
        b.set_rng_state(&a.rng_state());
        for _ in 0..3 {
            assert_eq!(a.sample(5, 12, 0.5).unwrap(), b.sample(5, 12, 0.5).unwrap());
        }
        assert_eq!(a.rng_state(), b.rng_state());
    }
}
