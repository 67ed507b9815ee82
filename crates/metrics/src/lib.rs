//! Evaluation metrics of probabilistic multi-step predictions (docs/math.md §15, the paper's
//! §"Experiments"), and the workspace's one Gaussian NLL ([`gaussian::gaussian_nll`]).
//!
//! This crate knows nothing of models: it scores buffers of numbers. It is what the training
//! loss, validation, evaluation and reports of `mts3-ssm` and `mts3` share.
//!
//! A model predicts, for every step `t`, sequence `n` and channel `d`, a Gaussian `N(μ, v)` of the
//! target (normally the next observation `o_{t+1}`). This module scores such predictions the way
//! the paper does — RMSE on denormalized values, NLL on normalized values — and adds calibration
//! (coverage of central intervals) and the CRPS, all pooled, per horizon step (curves vs horizon)
//! and per bin of horizon steps.
//!
//! # Layout
//! Every buffer is **time-major** like the model's output and `mts3_data::Batch`: `T × N × D`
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
//!   (the loss, docs/math.md (M43); per step, summed over channels);
//! - **coverage** at level `p`: fraction of scored `(t, n, d)` with `|y − μ| ≤ z_p σ`,
//!   `z_p = Φ⁻¹((1 + p)/2)` computed by [`gaussian::central_interval_z`] (0.6745, 1.6449, 1.9600
//!   for 50 / 90 / 95 %); a calibrated model covers `p`;
//! - **CRPS** `= mean over scored (t, n, d) of σ̃[z(2Φ(z) − 1) + 2φ(z) − 1/√π]`, `z = (y − μ)/σ`,
//!   `σ̃ = σ · s_d`, in data units like the RMSE (for a point forecast it would be the MAE).
//!
//! A model's [`Forecast`] is scored by [`evaluate`](crate::evaluate()); a point prediction without variances (e.g.
//! the hold-last baseline of `mts3-baselines`) by [`evaluate_point`], which computes only the RMSE
//! (the probabilistic entries of [`Scores`] are `None`). [`mean_nll`] is the pooled NLL alone,
//! for validation.
//!
//! [`evaluate`](crate::evaluate()) returns a [`Report`] (serde-serializable, [`Report::to_markdown`] renders its
//! bins as a table); [`summarize_seeds`] turns one report per seed into mean ± std.
//!
//! # Speed
//! One pass over the scored values; a HalfCheetah-sized evaluation (horizon 300 × 64 sequences ×
//! 17 channels, 326 400 values) takes 34.6 ms with variances (≈ 106 ns a value: ln, erf, exp) and
//! 1.5 ms for a point prediction; the baseline 0.30 ms (`cargo bench -p mts3-bench --features bench --bench metrics
//! -- --warm-up-time 1 --measurement-time 2`, release, on the shared 2-core machine while others
//! built).
//!
//! # Example
//! ```
//! use mts3_metrics::{Bin, Forecast, Layout, MetricsParams, evaluate};
//!
//! // T = 6 steps, N = 2 sequences, D = 1 channel; context of 2 steps, horizon 4.
//! let layout = Layout::new(6, 2, 1)?;
//! let target = vec![0.0f32; 12];
//! // Off by half a unit everywhere, unit variance.
//! let forecast = Forecast::new(layout, 2, vec![0.5; 12], vec![1.0; 12])?;
//! let scored = forecast.horizon()?; // steps 2..6
//! let config = MetricsParams::paper().with_bins(Bin::consecutive(2, 4)?).check()?;
//! let report = evaluate(&forecast, &target, &scored, None, &config)?;
//! assert!((report.pooled.rmse - 0.5).abs() < 1e-12);
//! let nll = 0.5 * (2.0 * std::f64::consts::PI).ln() + 0.125;
//! assert!((report.pooled.nll.unwrap() - nll).abs() < 1e-12);
//! assert_eq!(report.per_step.len(), 4);
//! println!("{}", report.to_markdown());
//! # Ok::<(), mts3_metrics::MetricsError>(())
//! ```

pub mod bins;
pub mod calibration;
pub mod config;
pub mod error;
pub mod evaluate;
pub mod forecast;
pub mod gaussian;
pub mod layout;
mod number;
pub mod report;
pub mod seeds;

pub use bins::{Bin, fmt_plain};
pub use calibration::{SCALE_RANGE, VarianceCalibration, fit_variance_scale};
pub use config::{MetricsConfig, MetricsParams};
pub use error::{MetricsError, Result};
pub use evaluate::{evaluate, evaluate_point, mean_nll, mean_nll_and_coverage_90};
pub use forecast::{DataUnits, Divergence, Forecast};
pub use layout::{Layout, Scored};
pub use report::{BinScores, Diverged, Report, Scores, fmt_sig};
pub use seeds::{MeanStd, SeedSummary, SummaryRow, summarize_seeds};
