//! Evaluation metrics of probabilistic multi-step predictions (SPEC §7, the paper's §"Experiments").
//!
//! A model predicts, for every step `t`, sequence `n` and channel `d`, a Gaussian `N(μ, v)` of the
//! target (normally the next observation `o_{t+1}`). This module scores such predictions the way
//! the paper does — RMSE on denormalized values, NLL on normalized values — and adds calibration
//! (coverage of central intervals) and the CRPS, all pooled, per horizon step (curves vs horizon)
//! and per bin of horizon steps.
//!
//! # Layout
//! Every buffer is **time-major** like the model's output and [`mts3_data::Batch`]: `T × N × D`
//! contiguous `f32`, element `(t, n, d)` at `(t · N + n) · D + d` (row index `t · N + n`). Masks
//! and the scored set are `T × N` (`t · N + n`). See [`Layout`].
//!
//! # What is scored
//! A [`Scored`] set of `(t, n)` pairs; a scored pair counts with all its `D` channels. The
//! long-horizon protocol observes the first `2H` steps and scores the rest:
//! [`Scored::horizon`]`(layout, 2H..T)`. Horizon step `h = 1, 2, …` is absolute step
//! `origin + h − 1`, where the origin is the first scored step (or set by [`Scored::with_origin`]).
//! Values at unscored pairs are never read, so they may be anything (NaN included).
//!
//! # The numbers (all accumulated in `f64`)
//! With `ε` = [`MetricsParams::var_epsilon`], `σ² = v + ε`, `s_d = std_d + std_epsilon`:
//! - **RMSE** `= sqrt(mean over scored (t, n, d) of (μ̃ − ỹ)²)` on denormalized values
//!   `x̃ = x · s_d + mean_d` (data units; without statistics, in the units given);
//! - **NLL** `= mean over scored (t, n) of Σ_d ½[ln σ² + ln 2π + (y − μ)²/σ²]` on normalized values
//!   (SPEC §6 loss; per step, summed over channels);
//! - **coverage** at level `p`: fraction of scored `(t, n, d)` with `|y − μ| ≤ z_p σ`,
//!   `z_p = Φ⁻¹((1 + p)/2)` computed by [`gaussian::central_interval_z`] (0.6745, 1.6449, 1.9600
//!   for 50 / 90 / 95 %); a calibrated model covers `p`;
//! - **CRPS** `= mean over scored (t, n, d) of σ̃[z(2Φ(z) − 1) + 2φ(z) − 1/√π]`, `z = (y − μ)/σ`,
//!   `σ̃ = σ · s_d`, in data units like the RMSE (for a point forecast it would be the MAE).
//!
//! Without variances ([`Prediction::point`], e.g. the [`hold_last_observation`] baseline) only the
//! RMSE is computed; the probabilistic entries of [`Scores`] are `None`.
//!
//! [`evaluate`] returns a [`Report`] (serde-serializable, [`Report::to_markdown`] renders its
//! bins as a table); [`summarize_seeds`] turns one report per seed into mean ± std.
//!
//! # Speed
//! One pass over the scored values; a HalfCheetah-sized evaluation (horizon 300 × 64 sequences ×
//! 17 channels, 326 400 values) takes 34.6 ms with variances (≈ 106 ns a value: ln, erf, exp) and
//! 1.5 ms for a point prediction; the baseline 0.30 ms (`cargo bench -p mts3-ssm --bench metrics
//! -- --warm-up-time 1 --measurement-time 2`, release, on the shared 2-core machine while others
//! built).
//!
//! # Example
//! ```
//! use mts3_ssm::metrics::{Bin, Layout, MetricsParams, Prediction, Scored, evaluate};
//!
//! // T = 6 steps, N = 2 sequences, D = 1 channel; context of 2 steps, horizon 4.
//! let layout = Layout::new(6, 2, 1)?;
//! let target = vec![0.0f32; 12];
//! let mean = vec![0.5f32; 12]; // off by half a unit everywhere
//! let var = vec![1.0f32; 12];
//! let scored = Scored::horizon(layout, 2..6)?;
//! let config = MetricsParams::paper().with_bins(Bin::consecutive(2, 4)?).check()?;
//! let report = evaluate(layout, Prediction::gaussian(&mean, &var), &target, &scored, None, &config)?;
//! assert!((report.pooled.rmse - 0.5).abs() < 1e-12);
//! let nll = 0.5 * (2.0 * std::f64::consts::PI).ln() + 0.125;
//! assert!((report.pooled.nll.unwrap() - nll).abs() < 1e-12);
//! assert_eq!(report.per_step.len(), 4);
//! println!("{}", report.to_markdown());
//! # Ok::<(), mts3_ssm::metrics::MetricsError>(())
//! ```

use std::fmt::Write as _;
use std::ops::Range;

use mts3_data::ChannelStats;
use serde::{Deserialize, Serialize};

/// Why a metric refused its inputs.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum MetricsError {
    /// A buffer does not have the length its layout requires.
    #[error("{what}: expected {expected} values, got {got}")]
    Shape {
        /// Which argument.
        what: &'static str,
        /// Length implied by the layout.
        expected: usize,
        /// Length given.
        got: usize,
    },
    /// NaN or infinity where a value is read.
    #[error(
        "{what}: non-finite value {value} at step {step}, sequence {sequence}, channel {channel}"
    )]
    NonFinite {
        /// Which argument.
        what: &'static str,
        /// Step `t`.
        step: usize,
        /// Sequence `n`.
        sequence: usize,
        /// Channel `d`.
        channel: usize,
        /// The offending value.
        value: f64,
    },
    /// A predicted variance that is zero or negative.
    #[error(
        "variance {value} at step {step}, sequence {sequence}, channel {channel} is not positive"
    )]
    NonPositiveVariance {
        /// Step `t`.
        step: usize,
        /// Sequence `n`.
        sequence: usize,
        /// Channel `d`.
        channel: usize,
        /// The offending value.
        value: f64,
    },
    /// Nothing to score (an empty layout, range or mask).
    #[error("nothing to score: {what}")]
    Empty {
        /// What was empty.
        what: String,
    },
    /// The hold-last-observation baseline met a step before the sequence's first observation.
    #[error("sequence {sequence} has no observed step at or before step {step}")]
    NoObservation {
        /// Sequence `n`.
        sequence: usize,
        /// The first step without an earlier observation.
        step: usize,
    },
    /// A parameter outside its valid range.
    #[error("invalid parameter `{name}`: {reason}")]
    InvalidParam {
        /// Parameter name.
        name: &'static str,
        /// Why it is invalid.
        reason: String,
    },
}

/// `Result` with a [`MetricsError`].
pub type Result<T> = std::result::Result<T, MetricsError>;

fn invalid(name: &'static str, reason: impl Into<String>) -> MetricsError {
    MetricsError::InvalidParam {
        name,
        reason: reason.into(),
    }
}

fn check_len(what: &'static str, buf_len: usize, expected: usize) -> Result<()> {
    if buf_len == expected {
        Ok(())
    } else {
        Err(MetricsError::Shape {
            what,
            expected,
            got: buf_len,
        })
    }
}

/// Scalar Gaussian functions in `f64`: `erf`, `erfc`, `Φ`, `φ`, `Φ⁻¹`, and the per-value NLL and
/// CRPS the metrics are built from.
pub mod gaussian {
    use super::{Result, invalid};

    // erf / erfc: a port of FreeBSD msun's s_erf.c (fdlibm), whose rational approximations have
    // an error below 2^-57 on each of their intervals; the result is within about 1 ulp.
    // Measured against mpmath (40 digits) on the table in tests/metrics.rs: max absolute error of
    // erf 1.1e-16, max relative error of erfc 2.4e-16 (down to erfc(26) ≈ 6e-296)
    // (`cargo test -p mts3-ssm --test metrics erf_and -- --nocapture`).
    //
    // ====================================================
    // Copyright (C) 1993 by Sun Microsystems, Inc. All rights reserved.
    //
    // Developed at SunPro, a Sun Microsystems, Inc. business.
    // Permission to use, copy, modify, and distribute this
    // software is freely granted, provided that this notice
    // is preserved.
    // ====================================================
    const ERX: f64 = 0.8450629115104675;
    const EFX8: f64 = 1.0270333367641007;
    const PP: [f64; 5] = [
        0.12837916709551256,
        -0.3250421072470015,
        -0.02848174957559851,
        -0.005770270296489442,
        -2.3763016656650163e-05,
    ];
    const QQ: [f64; 5] = [
        0.39791722395915535,
        0.0650222499887673,
        0.005081306281875766,
        0.00013249473800432164,
        -3.960228278775368e-06,
    ];
    const PA: [f64; 7] = [
        -0.0023621185607526594,
        0.41485611868374833,
        -0.3722078760357013,
        0.31834661990116175,
        -0.11089469428239668,
        0.035478304325618236,
        -0.002166375594868791,
    ];
    const QA: [f64; 6] = [
        0.10642088040084423,
        0.540397917702171,
        0.07182865441419627,
        0.12617121980876164,
        0.01363708391202905,
        0.011984499846799107,
    ];
    const RA: [f64; 8] = [
        -0.009864944034847148,
        -0.6938585727071818,
        -10.558626225323291,
        -62.375332450326006,
        -162.39666946257347,
        -184.60509290671104,
        -81.2874355063066,
        -9.814329344169145,
    ];
    const SA: [f64; 8] = [
        19.651271667439257,
        137.65775414351904,
        434.56587747522923,
        645.3872717332679,
        429.00814002756783,
        108.63500554177944,
        6.570249770319282,
        -0.0604244152148581,
    ];
    const RB: [f64; 7] = [
        -0.0098649429247001,
        -0.799283237680523,
        -17.757954917754752,
        -160.63638485582192,
        -637.5664433683896,
        -1025.0951316110772,
        -483.5191916086514,
    ];
    const SB: [f64; 7] = [
        30.33806074348246,
        325.7925129965739,
        1536.729586084437,
        3199.8582195085955,
        2553.0504064331644,
        474.52854120695537,
        -22.44095244658582,
    ];

    /// `c0 + s (c1 + s (c2 + …))`.
    fn horner(s: f64, c: &[f64]) -> f64 {
        c.iter().rev().fold(0.0, |acc, &ci| acc * s + ci)
    }

    /// `1 + s (c0 + s (c1 + …))`, the denominators of fdlibm.
    fn horner1(s: f64, c: &[f64]) -> f64 {
        1.0 + s * horner(s, c)
    }

    /// `erf(x) − x` as `x · R(x²)`, `|x| < 0.84375`.
    fn erf_small(x: f64) -> f64 {
        let z = x * x;
        x * (horner(z, &PP) / horner1(z, &QQ))
    }

    /// `erfc(|x|)` for `0.84375 ≤ |x| < 28`.
    fn erfc_mid(ax: f64) -> f64 {
        if ax < 1.25 {
            let s = ax - 1.0;
            return 1.0 - ERX - horner(s, &PA) / horner1(s, &QA);
        }
        let s = 1.0 / (ax * ax);
        let (r, q) = if ax < 1.0 / 0.35 {
            (horner(s, &RA), horner1(s, &SA))
        } else {
            (horner(s, &RB), horner1(s, &SB))
        };
        // exp(−x²) with x² split exactly: z has the low 32 bits of x cleared, so z² is exact and
        // −x² = −z² + (z − x)(z + x) loses nothing to rounding.
        let z = f64::from_bits(ax.to_bits() & 0xffff_ffff_0000_0000);
        (-z * z - 0.5625).exp() * ((z - ax) * (z + ax) + r / q).exp() / ax
    }

    /// The error function `erf(x) = 2/√π ∫₀ˣ e^{−t²} dt`, within about 1 ulp (see the module
    /// source for the measured error). `erf(±∞) = ±1`; NaN gives NaN.
    pub fn erf(x: f64) -> f64 {
        if x.is_nan() {
            return x;
        }
        let ax = x.abs();
        if ax < 2f64.powi(-28) {
            // x + x·(2/√π − 1) without underflow for tiny x.
            0.125 * (8.0 * x + EFX8 * x)
        } else if ax < 0.84375 {
            x + erf_small(x)
        } else if ax < 6.0 {
            (1.0 - erfc_mid(ax)).copysign(x)
        } else {
            1.0f64.copysign(x)
        }
    }

    /// The complementary error function `erfc(x) = 1 − erf(x)`, computed directly so that the
    /// upper tail keeps its relative accuracy (`erfc(26) ≈ 5.7e-296`).
    pub fn erfc(x: f64) -> f64 {
        if x.is_nan() {
            return x;
        }
        let ax = x.abs();
        if ax < 0.84375 {
            if ax < 2f64.powi(-56) {
                return 1.0 - x;
            }
            let r = erf_small(x);
            return if x < 0.25 {
                1.0 - (x + r)
            } else {
                0.5 - (x - 0.5 + r)
            };
        }
        let upper = if ax < 28.0 { erfc_mid(ax) } else { 0.0 };
        if x > 0.0 { upper } else { 2.0 - upper }
    }

    /// Standard normal density `φ(z) = e^{−z²/2} / √(2π)`.
    pub fn normal_pdf(z: f64) -> f64 {
        const INV_SQRT_2PI: f64 = 0.3989422804014327;
        INV_SQRT_2PI * (-0.5 * z * z).exp()
    }

    /// Standard normal distribution function `Φ(z) = ½ erfc(−z/√2)`, accurate in the lower tail.
    pub fn normal_cdf(z: f64) -> f64 {
        0.5 * erfc(-z * std::f64::consts::FRAC_1_SQRT_2)
    }

    /// Upper tail `1 − Φ(z) = ½ erfc(z/√2)`, accurate in the upper tail.
    fn normal_sf(z: f64) -> f64 {
        0.5 * erfc(z * std::f64::consts::FRAC_1_SQRT_2)
    }

    /// The standard normal quantile `Φ⁻¹(p)`.
    ///
    /// Solves `ln(1 − Φ(z)) = ln q` for the tail probability `q = min(p, 1 − p)` by Newton's
    /// method in log space (nearly linear in the tail), safeguarded by bisection on `[0, 38]`, to
    /// a relative step below 1e-15; the error is then that of [`erfc`], about 1e-15 relative.
    ///
    /// # Errors
    /// [`super::MetricsError::InvalidParam`] unless `1e-300 ≤ p ≤ 1 − 1e-16` (`0 < p < 1` with a
    /// tail probability `erfc` resolves).
    pub fn normal_quantile(p: f64) -> Result<f64> {
        if !(1e-300..=1.0 - 1e-16).contains(&p) {
            return Err(invalid(
                "p",
                format!("a probability in [1e-300, 1 − 1e-16], got {p}"),
            ));
        }
        if p == 0.5 {
            return Ok(0.0);
        }
        // 1 − p is exact for p ≥ 0.5 (Sterbenz), so the upper tail loses nothing here.
        let q = if p < 0.5 { p } else { 1.0 - p };
        let target = q.ln();
        let (mut lo, mut hi) = (0.0f64, 38.0f64);
        let mut z = (-2.0 * target).sqrt().clamp(lo, hi);
        for _ in 0..200 {
            let tail = normal_sf(z);
            let g = tail.ln() - target; // decreasing in z
            if g == 0.0 {
                break;
            }
            if g > 0.0 {
                lo = z;
            } else {
                hi = z;
            }
            // d ln(1 − Φ)/dz = −φ/(1 − Φ).
            let newton = z + g * tail / normal_pdf(z);
            let next = if newton > lo && newton < hi {
                newton
            } else {
                0.5 * (lo + hi)
            };
            let done = (next - z).abs() <= 1e-15 * z.max(1.0);
            z = next;
            if done {
                break;
            }
        }
        Ok(if p < 0.5 { -z } else { z })
    }

    /// Half-width `z` of the central interval `μ ± zσ` holding `level` of a Gaussian's mass:
    /// `z = Φ⁻¹((1 + level)/2)`, e.g. 0.674 489 750 196 for 50 %, 1.959 963 984 540 for 95 %.
    ///
    /// # Errors
    /// [`super::MetricsError::InvalidParam`] unless `0 < level < 1`.
    pub fn central_interval_z(level: f64) -> Result<f64> {
        if !(level > 0.0 && level < 1.0) {
            return Err(invalid(
                "level",
                format!("a coverage level in (0, 1), got {level}"),
            ));
        }
        // Φ⁻¹((1 + p)/2) through the upper tail (1 − p)/2, exact where 1 + p would round.
        let tail = 0.5 * (1.0 - level);
        normal_quantile(tail).map(|z| -z)
    }

    /// Negative log-likelihood of `y` under `N(mean, var)`: `½[ln var + ln 2π + (y − mean)²/var]`
    /// (one channel of the SPEC §6 loss). Needs `var > 0`.
    pub fn gaussian_nll(y: f64, mean: f64, var: f64) -> f64 {
        const LN_2PI: f64 = 1.8378770664093456;
        let e = y - mean;
        0.5 * (var.ln() + LN_2PI + e * e / var)
    }

    /// Continuous ranked probability score of `N(mean, std²)` at `y`, in closed form:
    /// `σ[z(2Φ(z) − 1) + 2φ(z) − 1/√π]`, `z = (y − mean)/σ` (Gneiting & Raftery 2007, eq. 21).
    /// `std = 0` gives the point forecast's `|y − mean|`; a negative `std` is not a Gaussian.
    pub fn gaussian_crps(y: f64, mean: f64, std: f64) -> f64 {
        const INV_SQRT_PI: f64 = 0.5641895835477563;
        if std == 0.0 {
            return (y - mean).abs();
        }
        let z = (y - mean) / std;
        // 2Φ(z) − 1 = erf(z/√2), without the cancellation of forming Φ first.
        std * (z * erf(z * std::f64::consts::FRAC_1_SQRT_2) + 2.0 * normal_pdf(z) - INV_SQRT_PI)
    }
}

/// Shape `T × N × D` of a time-major buffer: element `(t, n, d)` at `(t · N + n) · D + d`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Layout {
    steps: usize,
    sequences: usize,
    channels: usize,
}

impl Layout {
    /// `steps` `T`, `sequences` `N`, `channels` `D`.
    ///
    /// # Errors
    /// [`MetricsError::Empty`] if any of them is 0.
    pub fn new(steps: usize, sequences: usize, channels: usize) -> Result<Self> {
        if steps == 0 || sequences == 0 || channels == 0 {
            return Err(MetricsError::Empty {
                what: format!("layout {steps} steps × {sequences} sequences × {channels} channels"),
            });
        }
        Ok(Self {
            steps,
            sequences,
            channels,
        })
    }

    /// Steps `T`.
    pub fn steps(&self) -> usize {
        self.steps
    }

    /// Sequences `N`.
    pub fn sequences(&self) -> usize {
        self.sequences
    }

    /// Channels `D`.
    pub fn channels(&self) -> usize {
        self.channels
    }

    /// `T · N · D`, the length of a value buffer.
    pub fn len(&self) -> usize {
        self.steps * self.sequences * self.channels
    }

    /// Always `false`: a layout has at least one element.
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Offset of element `(t, n, d)`.
    pub fn index(&self, t: usize, n: usize, d: usize) -> usize {
        (t * self.sequences + n) * self.channels + d
    }
}

/// The `(t, n)` pairs that are scored (time-major `T × N` booleans), and the step `origin` that is
/// horizon step 1. Never empty.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Scored {
    steps: usize,
    sequences: usize,
    mask: Vec<bool>,
    origin: usize,
}

impl Scored {
    /// Every sequence at the steps `range` (the long-horizon protocol: `2H..T`); origin
    /// `range.start`.
    ///
    /// # Errors
    /// [`MetricsError::Empty`] for an empty range, [`MetricsError::InvalidParam`] if it ends
    /// after `T`.
    pub fn horizon(layout: Layout, range: Range<usize>) -> Result<Self> {
        if range.end > layout.steps {
            return Err(invalid(
                "range",
                format!("steps {range:?} end after T = {}", layout.steps),
            ));
        }
        if range.is_empty() {
            return Err(MetricsError::Empty {
                what: format!("step range {range:?}"),
            });
        }
        let n = layout.sequences;
        let mut mask = vec![false; layout.steps * n];
        mask[range.start * n..range.end * n].fill(true);
        Ok(Self {
            steps: layout.steps,
            sequences: n,
            mask,
            origin: range.start,
        })
    }

    /// Every step after an observed context of `context` steps: `horizon(layout, context..T)`.
    ///
    /// # Errors
    /// As [`horizon`](Self::horizon).
    pub fn after_context(layout: Layout, context: usize) -> Result<Self> {
        Self::horizon(layout, context..layout.steps)
    }

    /// The pairs where `mask[t · N + n]` is `true`; origin the first scored step.
    ///
    /// # Errors
    /// [`MetricsError::Shape`] if `mask` is not `T × N`, [`MetricsError::Empty`] if it is all
    /// `false`.
    pub fn from_mask(layout: Layout, mask: &[bool]) -> Result<Self> {
        check_len(
            "scored mask (T × N)",
            mask.len(),
            layout.steps * layout.sequences,
        )?;
        let first = mask
            .iter()
            .position(|&m| m)
            .ok_or_else(|| MetricsError::Empty {
                what: "scored mask (all false)".into(),
            })?;
        Ok(Self {
            steps: layout.steps,
            sequences: layout.sequences,
            mask: mask.to_vec(),
            origin: first / layout.sequences,
        })
    }

    /// The pairs that were **not** observed, from an observation mask such as
    /// [`mts3_data::Mask::observed`] (`true` = observed): what the model had to impute.
    ///
    /// # Errors
    /// As [`from_mask`](Self::from_mask).
    pub fn unobserved(layout: Layout, observed: &[bool]) -> Result<Self> {
        let mask: Vec<bool> = observed.iter().map(|&o| !o).collect();
        Self::from_mask(layout, &mask)
    }

    /// The same pairs counted from another origin, e.g. 0 to index curves by absolute step.
    ///
    /// # Errors
    /// [`MetricsError::InvalidParam`] if a pair before `origin` is scored.
    pub fn with_origin(mut self, origin: usize) -> Result<Self> {
        let first = self.mask.iter().position(|&m| m).unwrap_or(0) / self.sequences;
        if origin > first {
            return Err(invalid(
                "origin",
                format!("{origin} is after the first scored step {first}"),
            ));
        }
        self.origin = origin;
        Ok(self)
    }

    /// The step that is horizon step 1.
    pub fn origin(&self) -> usize {
        self.origin
    }

    /// Number of horizon steps, `T − origin`.
    pub fn horizon_len(&self) -> usize {
        self.steps - self.origin
    }

    /// Whether `(t, n)` is scored (`false` out of range).
    pub fn is_scored(&self, t: usize, n: usize) -> bool {
        t < self.steps && n < self.sequences && self.mask[t * self.sequences + n]
    }

    /// Number of scored `(t, n)` pairs.
    pub fn count(&self) -> usize {
        self.mask.iter().filter(|&&m| m).count()
    }

    /// The `T × N` mask.
    pub fn mask(&self) -> &[bool] {
        &self.mask
    }
}

/// Horizon steps `first..=last`, counted from 1 like the paper's "steps 1–50".
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Bin {
    /// First horizon step (≥ 1).
    pub first: usize,
    /// Last horizon step (≥ `first`), inclusive.
    pub last: usize,
}

impl Bin {
    /// Horizon steps `first..=last`.
    ///
    /// # Errors
    /// [`MetricsError::InvalidParam`] unless `1 ≤ first ≤ last`.
    pub fn new(first: usize, last: usize) -> Result<Self> {
        let bin = Self { first, last };
        bin.check()?;
        Ok(bin)
    }

    fn check(&self) -> Result<()> {
        if self.first == 0 || self.last < self.first {
            return Err(invalid(
                "bin",
                format!("need 1 ≤ first ≤ last, got {}–{}", self.first, self.last),
            ));
        }
        Ok(())
    }

    /// Consecutive bins of `width` steps covering horizon steps `1..=len`; the last bin holds the
    /// remainder.
    ///
    /// # Errors
    /// [`MetricsError::InvalidParam`] if `width` or `len` is 0.
    pub fn consecutive(width: usize, len: usize) -> Result<Vec<Self>> {
        Self::sliding_inner(width, width, len, true)
    }

    /// Sliding bins of `width` steps, starting every `stride` steps, all inside `1..=len`.
    ///
    /// # Errors
    /// [`MetricsError::InvalidParam`] if `width`, `stride` or `len` is 0 or `width > len`.
    pub fn sliding(width: usize, stride: usize, len: usize) -> Result<Vec<Self>> {
        if width > len {
            return Err(invalid(
                "width",
                format!("a bin of {width} steps does not fit a horizon of {len}"),
            ));
        }
        Self::sliding_inner(width, stride, len, false)
    }

    fn sliding_inner(width: usize, stride: usize, len: usize, partial: bool) -> Result<Vec<Self>> {
        if width == 0 || stride == 0 || len == 0 {
            return Err(invalid(
                "width/stride/len",
                format!("must be ≥ 1, got width {width}, stride {stride}, len {len}"),
            ));
        }
        let mut bins = Vec::new();
        let mut first = 1;
        while first <= len {
            let last = first + width - 1;
            if last > len {
                if partial {
                    bins.push(Self { first, last: len });
                }
                break;
            }
            bins.push(Self { first, last });
            first += stride;
        }
        Ok(bins)
    }
}

/// Evaluation settings as given (unchecked); [`check`](Self::check) them into a [`MetricsConfig`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MetricsParams {
    /// `ε` added to every predicted variance in NLL, coverage and CRPS: paper 0, public code 1e-8
    /// in evaluation (SPEC §9.6).
    pub var_epsilon: f64,
    /// Added to the normalizer's std when denormalizing: paper 0, public code 1e-10 (SPEC §9.6).
    pub std_epsilon: f64,
    /// Central-interval levels whose coverage is reported, each in (0, 1).
    pub coverage_levels: Vec<f64>,
    /// Bins of horizon steps to report besides the pooled and per-step numbers.
    pub bins: Vec<Bin>,
}

impl Default for MetricsParams {
    fn default() -> Self {
        Self::paper()
    }
}

impl MetricsParams {
    /// The paper's evaluation: no epsilons, coverage at 50 / 90 / 95 %, no bins.
    pub fn paper() -> Self {
        Self {
            var_epsilon: 0.0,
            std_epsilon: 0.0,
            coverage_levels: vec![0.5, 0.9, 0.95],
            bins: Vec::new(),
        }
    }

    /// The public code's evaluation epsilons (variance + 1e-8, std + 1e-10), else as
    /// [`paper`](Self::paper).
    pub fn public_code() -> Self {
        Self {
            var_epsilon: 1e-8,
            std_epsilon: 1e-10,
            ..Self::paper()
        }
    }

    /// With these bins of horizon steps.
    pub fn with_bins(mut self, bins: Vec<Bin>) -> Self {
        self.bins = bins;
        self
    }

    /// With these coverage levels.
    pub fn with_coverage_levels(mut self, levels: Vec<f64>) -> Self {
        self.coverage_levels = levels;
        self
    }

    /// Validates once and computes the interval half-widths `z`.
    ///
    /// # Errors
    /// [`MetricsError::InvalidParam`] for a negative or non-finite epsilon, a level outside
    /// (0, 1) or a bin with `first = 0` or `last < first`.
    pub fn check(self) -> Result<MetricsConfig> {
        for (name, eps) in [
            ("var_epsilon", self.var_epsilon),
            ("std_epsilon", self.std_epsilon),
        ] {
            if !(eps.is_finite() && eps >= 0.0) {
                return Err(invalid(name, format!("must be finite and ≥ 0, got {eps}")));
            }
        }
        let z = self
            .coverage_levels
            .iter()
            .map(|&p| gaussian::central_interval_z(p))
            .collect::<Result<Vec<_>>>()?;
        for bin in &self.bins {
            bin.check()?;
        }
        Ok(MetricsConfig { params: self, z })
    }
}

/// Checked [`MetricsParams`] with the interval half-widths computed.
#[derive(Clone, Debug, PartialEq)]
pub struct MetricsConfig {
    params: MetricsParams,
    z: Vec<f64>,
}

impl MetricsConfig {
    /// The settings.
    pub fn params(&self) -> &MetricsParams {
        &self.params
    }

    /// `z` of each coverage level, `Φ⁻¹((1 + level)/2)`.
    pub fn z(&self) -> &[f64] {
        &self.z
    }
}

/// Predicted means and, for a probabilistic model, variances (normalized units, `T × N × D`).
#[derive(Clone, Copy, Debug)]
pub struct Prediction<'a> {
    /// Means `μ`.
    pub mean: &'a [f32],
    /// Variances `v`, or `None` for a point prediction (RMSE only).
    pub var: Option<&'a [f32]>,
}

impl<'a> Prediction<'a> {
    /// A Gaussian prediction.
    pub fn gaussian(mean: &'a [f32], var: &'a [f32]) -> Self {
        Self {
            mean,
            var: Some(var),
        }
    }

    /// A point prediction (e.g. [`hold_last_observation`]).
    pub fn point(mean: &'a [f32]) -> Self {
        Self { mean, var: None }
    }
}

/// Metrics over one set of scored values.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Scores {
    /// Scored `(t, n)` pairs (the NLL's denominator).
    pub steps: usize,
    /// Scored `(t, n, d)` values (`steps · D`; the RMSE's, coverage's and CRPS's denominator).
    pub values: usize,
    /// RMSE of denormalized values.
    pub rmse: f64,
    /// NLL per step (summed over channels) of normalized values; `None` without variances.
    pub nll: Option<f64>,
    /// Coverage of each configured central interval; `None` without variances.
    pub coverage: Option<Vec<f64>>,
    /// CRPS in denormalized units; `None` without variances.
    pub crps: Option<f64>,
}

/// [`Scores`] of one [`Bin`]; `None` where the bin holds no scored value.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct BinScores {
    /// The horizon steps.
    pub bin: Bin,
    /// Their pooled metrics.
    pub scores: Option<Scores>,
}

/// The result of [`evaluate`]: pooled, per-channel, per-horizon-step and per-bin metrics.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Report {
    /// Shape of the scored buffers.
    pub layout: Layout,
    /// The absolute step that is horizon step 1.
    pub origin: usize,
    /// Whether RMSE and CRPS are in data units (statistics were given).
    pub denormalized: bool,
    /// The settings used.
    pub params: MetricsParams,
    /// `z` of each coverage level.
    pub coverage_z: Vec<f64>,
    /// Over every scored value.
    pub pooled: Scores,
    /// RMSE of each channel over every scored step.
    pub rmse_per_channel: Vec<f64>,
    /// Entry `h − 1` is horizon step `h` (absolute step `origin + h − 1`); `None` where nothing
    /// is scored.
    pub per_step: Vec<Option<Scores>>,
    /// One entry per configured bin.
    pub bins: Vec<BinScores>,
}

/// Sums of one group of scored values.
#[derive(Clone, Debug, Default)]
struct Acc {
    steps: usize,
    values: usize,
    sq_err: f64,
    nll: f64,
    crps: f64,
    hits: Vec<usize>,
}

impl Acc {
    fn new(levels: usize) -> Self {
        Self {
            hits: vec![0; levels],
            ..Self::default()
        }
    }

    fn add(&mut self, other: &Self) {
        self.steps += other.steps;
        self.values += other.values;
        self.sq_err += other.sq_err;
        self.nll += other.nll;
        self.crps += other.crps;
        for (a, b) in self.hits.iter_mut().zip(&other.hits) {
            *a += b;
        }
    }

    fn scores(&self, probabilistic: bool) -> Option<Scores> {
        if self.steps == 0 {
            return None;
        }
        let values = self.values as f64;
        Some(Scores {
            steps: self.steps,
            values: self.values,
            rmse: (self.sq_err / values).sqrt(),
            nll: probabilistic.then(|| self.nll / self.steps as f64),
            coverage: probabilistic.then(|| self.hits.iter().map(|&h| h as f64 / values).collect()),
            crps: probabilistic.then(|| self.crps / values),
        })
    }
}

/// Per-channel `(mean, s)` in `f64` for denormalizing, checked.
fn denorm_stats(
    stats: Option<&ChannelStats>,
    channels: usize,
    std_epsilon: f64,
) -> Result<Vec<(f64, f64)>> {
    let Some(stats) = stats else {
        return Ok(vec![(0.0, 1.0); channels]);
    };
    check_len("normalizer mean", stats.mean.len(), channels)?;
    check_len("normalizer std", stats.std.len(), channels)?;
    stats
        .mean
        .iter()
        .zip(&stats.std)
        .enumerate()
        .map(|(d, (&m, &s))| {
            let s = f64::from(s) + std_epsilon;
            if !(m.is_finite() && s.is_finite() && s > 0.0) {
                return Err(invalid(
                    "stats",
                    format!("channel {d}: need finite mean and std > 0, got mean {m}, std {s}"),
                ));
            }
            Ok((f64::from(m), s))
        })
        .collect()
}

/// Scores `pred` against `target` over the `scored` pairs.
///
/// `pred` and `target` are normalized, time-major `T × N × D` (see the [module docs](self));
/// `stats` (the normalizer's target statistics, e.g. `Normalizer::targets`) denormalizes for
/// RMSE and CRPS — `None` scores them in the units given. Values at unscored pairs are not read.
/// One pass over the scored values, `O(T·N·D·(1 + levels))`.
///
/// # Errors
/// [`MetricsError::Shape`] if a buffer, the mask or `stats` disagrees with `layout`;
/// [`MetricsError::NonFinite`] for NaN/inf in a scored mean, variance or target;
/// [`MetricsError::NonPositiveVariance`] for a scored variance ≤ 0;
/// [`MetricsError::InvalidParam`] for non-finite statistics or a std ≤ 0.
pub fn evaluate(
    layout: Layout,
    pred: Prediction<'_>,
    target: &[f32],
    scored: &Scored,
    stats: Option<&ChannelStats>,
    config: &MetricsConfig,
) -> Result<Report> {
    let (t_len, n_len, d_len) = (layout.steps, layout.sequences, layout.channels);
    check_len("predicted means", pred.mean.len(), layout.len())?;
    if let Some(var) = pred.var {
        check_len("predicted variances", var.len(), layout.len())?;
    }
    check_len("targets", target.len(), layout.len())?;
    check_len("scored mask (T × N)", scored.mask.len(), t_len * n_len)?;
    if scored.steps != t_len {
        return Err(MetricsError::Shape {
            what: "scored mask steps",
            expected: t_len,
            got: scored.steps,
        });
    }
    let params = &config.params;
    let scale = denorm_stats(stats, d_len, params.std_epsilon)?;
    let eps = params.var_epsilon;
    let z = &config.z;
    let probabilistic = pred.var.is_some();

    let horizon = scored.horizon_len();
    let mut per_step: Vec<Acc> = (0..horizon).map(|_| Acc::new(z.len())).collect();
    let mut chan_sq = vec![0.0f64; d_len];

    let read = |what: &'static str, buf: &[f32], t: usize, n: usize, d: usize| -> Result<f64> {
        let v = buf[layout.index(t, n, d)];
        if v.is_finite() {
            Ok(f64::from(v))
        } else {
            Err(MetricsError::NonFinite {
                what,
                step: t,
                sequence: n,
                channel: d,
                value: f64::from(v),
            })
        }
    };

    for t in scored.origin..t_len {
        let acc = &mut per_step[t - scored.origin];
        for n in 0..n_len {
            if !scored.mask[t * n_len + n] {
                continue;
            }
            acc.steps += 1;
            acc.values += d_len;
            for d in 0..d_len {
                let y = read("targets", target, t, n, d)?;
                let mu = read("predicted means", pred.mean, t, n, d)?;
                let (m, s) = scale[d];
                // Denormalize both, as the paper does, rather than scale the difference.
                let e = (mu * s + m) - (y * s + m);
                acc.sq_err += e * e;
                chan_sq[d] += e * e;
                if let Some(var) = pred.var {
                    let v = read("predicted variances", var, t, n, d)?;
                    if v <= 0.0 {
                        return Err(MetricsError::NonPositiveVariance {
                            step: t,
                            sequence: n,
                            channel: d,
                            value: v,
                        });
                    }
                    let v = v + eps;
                    let sigma = v.sqrt();
                    acc.nll += gaussian::gaussian_nll(y, mu, v);
                    acc.crps += s * gaussian::gaussian_crps(y, mu, sigma);
                    let err = (y - mu).abs();
                    for (hit, &zk) in acc.hits.iter_mut().zip(z) {
                        if err <= zk * sigma {
                            *hit += 1;
                        }
                    }
                }
            }
        }
    }

    let mut pooled = Acc::new(z.len());
    for acc in &per_step {
        pooled.add(acc);
    }
    let bins = params
        .bins
        .iter()
        .map(|&bin| {
            let mut acc = Acc::new(z.len());
            let end = bin.last.min(horizon);
            for h in bin.first..=end {
                acc.add(&per_step[h - 1]);
            }
            BinScores {
                bin,
                scores: acc.scores(probabilistic),
            }
        })
        .collect();
    let pooled = pooled
        .scores(probabilistic)
        .ok_or_else(|| MetricsError::Empty {
            what: "scored set".into(),
        })?;
    let rmse_per_channel = chan_sq
        .iter()
        .map(|&sq| (sq / pooled.steps as f64).sqrt())
        .collect();
    Ok(Report {
        layout,
        origin: scored.origin,
        denormalized: stats.is_some(),
        params: params.clone(),
        coverage_z: z.clone(),
        pooled,
        rmse_per_channel,
        per_step: per_step.iter().map(|a| a.scores(probabilistic)).collect(),
        bins,
    })
}

/// Four significant digits, switching to scientific notation outside `[1e-3, 1e5)`.
fn fmt_sig(x: f64) -> String {
    let ax = x.abs();
    if x == 0.0 {
        "0".into()
    } else if (1e-3..1e5).contains(&ax) {
        let decimals = (3 - ax.log10().floor() as i32).max(0) as usize;
        format!("{x:.decimals$}")
    } else {
        format!("{x:.3e}")
    }
}

impl Report {
    /// One curve over horizon steps, e.g. `report.curve(|s| Some(s.rmse))`; `None` where nothing
    /// is scored.
    pub fn curve(&self, metric: impl Fn(&Scores) -> Option<f64>) -> Vec<Option<f64>> {
        self.per_step
            .iter()
            .map(|s| s.as_ref().and_then(&metric))
            .collect()
    }

    /// A markdown table: one row per bin and a last row over all scored steps; columns scored
    /// values, RMSE, NLL, coverage at each level, CRPS (`–` where not computed).
    pub fn to_markdown(&self) -> String {
        let mut out = String::from("| horizon steps | values | RMSE | NLL |");
        for level in &self.params.coverage_levels {
            // Percent rounded to 1e-3 so that 0.95 prints as 95, not 94.99999999999999.
            let pct = (level * 1e5).round() / 1e3;
            let _ = write!(out, " cov {pct} % |");
        }
        out.push_str(" CRPS |\n|---|---:|---:|---:|");
        for _ in &self.params.coverage_levels {
            out.push_str("---:|");
        }
        out.push_str("---:|\n");
        let dash = || "–".to_string();
        let mut row = |label: String, scores: Option<&Scores>| {
            let _ = write!(out, "| {label} |");
            match scores {
                None => {
                    let _ = write!(out, " 0 | – | – |");
                    for _ in &self.params.coverage_levels {
                        out.push_str(" – |");
                    }
                    out.push_str(" – |\n");
                }
                Some(s) => {
                    let nll = s.nll.map_or_else(dash, fmt_sig);
                    let _ = write!(out, " {} | {} | {nll} |", s.values, fmt_sig(s.rmse));
                    for k in 0..self.params.coverage_levels.len() {
                        let c = s
                            .coverage
                            .as_ref()
                            .map_or_else(dash, |c| format!("{:.3}", c[k]));
                        let _ = write!(out, " {c} |");
                    }
                    let _ = writeln!(out, " {} |", s.crps.map_or_else(dash, fmt_sig));
                }
            }
        };
        for b in &self.bins {
            row(format!("{}–{}", b.bin.first, b.bin.last), b.scores.as_ref());
        }
        row(
            format!("all (1–{})", self.per_step.len()),
            Some(&self.pooled),
        );
        out
    }
}

/// Mean and sample standard deviation (`n − 1` in the denominator; 0 for one value) over seeds.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct MeanStd {
    /// Mean.
    pub mean: f64,
    /// Sample standard deviation.
    pub std: f64,
}

impl MeanStd {
    /// Of `values` (in `f64`, two passes).
    ///
    /// # Errors
    /// [`MetricsError::Empty`] for no values.
    pub fn of(values: &[f64]) -> Result<Self> {
        if values.is_empty() {
            return Err(MetricsError::Empty {
                what: "values to average".into(),
            });
        }
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let std = if values.len() > 1 {
            (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
        } else {
            0.0
        };
        Ok(Self { mean, std })
    }

    /// `mean ± std` with four significant digits each.
    fn fmt(&self) -> String {
        format!("{} ± {}", fmt_sig(self.mean), fmt_sig(self.std))
    }
}

/// One row of a [`SeedSummary`]: each metric's mean ± std over the seeds; `None` where some
/// report lacks it (nothing scored in the bin, or a point prediction).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SummaryRow {
    /// `"first–last"` for a bin, `"all (1–len)"` for the pooled row.
    pub label: String,
    /// RMSE.
    pub rmse: Option<MeanStd>,
    /// NLL.
    pub nll: Option<MeanStd>,
    /// Coverage at each level.
    pub coverage: Option<Vec<MeanStd>>,
    /// CRPS.
    pub crps: Option<MeanStd>,
}

/// Metrics as mean ± std over seeds (SPEC §7: "Report mean ± std over seeds"), one row per bin and
/// a last pooled row, from [`summarize_seeds`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SeedSummary {
    /// Number of reports (seeds).
    pub seeds: usize,
    /// The coverage levels of the reports.
    pub coverage_levels: Vec<f64>,
    /// Bins, then pooled.
    pub rows: Vec<SummaryRow>,
}

/// Mean ± std of every pooled and per-bin metric over `reports`, one per seed, all evaluated with
/// the same bins and coverage levels.
///
/// # Errors
/// [`MetricsError::Empty`] for no reports, [`MetricsError::InvalidParam`] if their bins or
/// coverage levels differ.
pub fn summarize_seeds(reports: &[Report]) -> Result<SeedSummary> {
    let first = reports.first().ok_or_else(|| MetricsError::Empty {
        what: "reports to summarize (0 seeds)".into(),
    })?;
    let levels = &first.params.coverage_levels;
    for r in reports {
        let bins = |r: &Report| r.bins.iter().map(|b| b.bin).collect::<Vec<_>>();
        if &r.params.coverage_levels != levels || bins(r) != bins(first) {
            return Err(invalid(
                "reports",
                "all reports need the same bins and coverage levels",
            ));
        }
    }
    // Each row's scores in every report, or None where one lacks them.
    let summarize = |label: String, scores: Vec<Option<&Scores>>| -> Result<SummaryRow> {
        let all: Option<Vec<&Scores>> = scores.into_iter().collect();
        let stat = |f: &dyn Fn(&Scores) -> Option<f64>| -> Result<Option<MeanStd>> {
            let values: Option<Vec<f64>> =
                all.as_ref().and_then(|a| a.iter().map(|s| f(s)).collect());
            values.map(|v| MeanStd::of(&v)).transpose()
        };
        let coverage = (0..levels.len())
            .map(|k| stat(&|s: &Scores| s.coverage.as_ref().map(|c| c[k])))
            .collect::<Result<Option<Vec<_>>>>()?;
        Ok(SummaryRow {
            label,
            rmse: stat(&|s: &Scores| Some(s.rmse))?,
            nll: stat(&|s: &Scores| s.nll)?,
            coverage: if levels.is_empty() { None } else { coverage },
            crps: stat(&|s: &Scores| s.crps)?,
        })
    };
    let mut rows = Vec::with_capacity(first.bins.len() + 1);
    for (i, b) in first.bins.iter().enumerate() {
        rows.push(summarize(
            format!("{}–{}", b.bin.first, b.bin.last),
            reports.iter().map(|r| r.bins[i].scores.as_ref()).collect(),
        )?);
    }
    rows.push(summarize(
        format!("all (1–{})", first.per_step.len()),
        reports.iter().map(|r| Some(&r.pooled)).collect(),
    )?);
    Ok(SeedSummary {
        seeds: reports.len(),
        coverage_levels: levels.clone(),
        rows,
    })
}

impl SeedSummary {
    /// A markdown table like [`Report::to_markdown`] with `mean ± std` cells (`–` where absent).
    pub fn to_markdown(&self) -> String {
        let mut out = format!("| horizon steps ({} seeds) | RMSE | NLL |", self.seeds);
        for level in &self.coverage_levels {
            let pct = (level * 1e5).round() / 1e3;
            let _ = write!(out, " cov {pct} % |");
        }
        out.push_str(" CRPS |\n|---|---:|---:|");
        for _ in &self.coverage_levels {
            out.push_str("---:|");
        }
        out.push_str("---:|\n");
        let cell = |m: Option<&MeanStd>| m.map_or_else(|| "–".to_string(), MeanStd::fmt);
        for row in &self.rows {
            let _ = write!(
                out,
                "| {} | {} | {} |",
                row.label,
                cell(row.rmse.as_ref()),
                cell(row.nll.as_ref())
            );
            for k in 0..self.coverage_levels.len() {
                let _ = write!(out, " {} |", cell(row.coverage.as_ref().map(|c| &c[k])));
            }
            let _ = writeln!(out, " {} |", cell(row.crps.as_ref()));
        }
        out
    }
}

/// The "hold the last observation" baseline: at step `t` of sequence `n`, predicts the latest
/// observed value `o_s`, `s ≤ t` with `observed[s · N + n]` — with targets `o_{t+1}` this is the
/// persistence forecast, and over a masked horizon it holds the last context observation.
///
/// `obs` is time-major `T × N × D` (`layout`), `observed` is `T × N`. Returns means in the same
/// layout, to be scored with [`Prediction::point`]. Values at unobserved steps are not read.
///
/// # Errors
/// [`MetricsError::Shape`] for buffers that disagree with `layout`, [`MetricsError::NonFinite`]
/// for NaN/inf in an observed value, [`MetricsError::NoObservation`] for a step before a
/// sequence's first observation.
pub fn hold_last_observation(layout: Layout, obs: &[f32], observed: &[bool]) -> Result<Vec<f32>> {
    let (t_len, n_len, d_len) = (layout.steps, layout.sequences, layout.channels);
    check_len("observations", obs.len(), layout.len())?;
    check_len("observed mask (T × N)", observed.len(), t_len * n_len)?;
    let mut out = vec![0.0f32; layout.len()];
    let mut last: Vec<Option<usize>> = vec![None; n_len];
    for t in 0..t_len {
        for n in 0..n_len {
            let row = layout.index(t, n, 0);
            if observed[t * n_len + n] {
                let values = &obs[row..row + d_len];
                if let Some(d) = values.iter().position(|v| !v.is_finite()) {
                    return Err(MetricsError::NonFinite {
                        what: "observations",
                        step: t,
                        sequence: n,
                        channel: d,
                        value: f64::from(values[d]),
                    });
                }
                last[n] = Some(t);
            }
            let s = last[n].ok_or(MetricsError::NoObservation {
                sequence: n,
                step: t,
            })?;
            let src = layout.index(s, n, 0);
            out[row..row + d_len].copy_from_slice(&obs[src..src + d_len]);
        }
    }
    Ok(out)
}
