//! Variance calibration: one scale per channel on a forecast's predicted variances, fitted by
//! maximum likelihood on a held-out forecast (docs/math.md (M55a)).
//!
//! For channel `d`, the Gaussian NLL of `N(μ, s·v)` over the scored values is minimised at
//! `s_d = mean((y − μ)² / v)`: a model whose intervals are too narrow gets `s_d > 1`, one whose
//! intervals are too wide `s_d < 1`, a calibrated one `s_d ≈ 1`. The scale multiplies the
//! variance in normalized units and so in the data's units alike.

use serde::{Deserialize, Serialize};

use crate::error::{MetricsError, Result, check_len};
use crate::forecast::Forecast;
use crate::layout::Scored;

/// Smallest and largest scale fitted: a channel predicted exactly (errors 0) or absurdly
/// (errors 10⁴ standard deviations) does not make its intervals vanish or cover everything.
pub const SCALE_RANGE: (f64, f64) = (1e-4, 1e4);

/// A fitted calibration, as a checkpoint keeps it: the scales and what they did on the split
/// they were fitted on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VarianceCalibration {
    /// Per observation channel: every predicted variance is multiplied by this.
    pub variance_scale: Vec<f64>,
    /// What it was fitted on, in words.
    pub fitted_on: String,
    /// Mean NLL per step of that forecast before and after (normalized values).
    pub nll: (f64, f64),
    /// The coverage levels of `coverage`.
    pub coverage_levels: Vec<f64>,
    /// Coverage of that forecast at each level, before and after.
    pub coverage: (Vec<f64>, Vec<f64>),
}

/// `s_d = mean over the scored (t, n) of (y − μ)² / v` for every channel `d` of `forecast`
/// (normalized units, `targets` in its layout), within [`SCALE_RANGE`]; 1 for a channel with
/// nothing scored.
///
/// # Errors
/// [`MetricsError::Shape`] for targets or a scored set of another layout;
/// [`MetricsError::NonFinite`] for a scored value that is not finite or a variance ≤ 0.
pub fn fit_variance_scale(
    forecast: &Forecast,
    targets: &[f32],
    scored: &Scored,
) -> Result<Vec<f64>> {
    let layout = forecast.layout;
    check_len("targets", targets.len(), layout.len())?;
    check_len(
        "scored mask (T × N)",
        scored.mask.len(),
        layout.steps * layout.sequences,
    )?;
    let (n, d) = (layout.sequences, layout.channels);
    let mut sum = vec![0.0f64; d];
    let mut count = vec![0usize; d];
    for t in 0..layout.steps {
        for j in 0..n {
            if !scored.mask[t * n + j] {
                continue;
            }
            for c in 0..d {
                let i = layout.index(t, j, c);
                let (y, mu, v) = (
                    f64::from(targets[i]),
                    f64::from(forecast.mean[i]),
                    f64::from(forecast.var[i]),
                );
                if !(y.is_finite() && mu.is_finite() && v.is_finite() && v > 0.0) {
                    return Err(MetricsError::NonFinite {
                        what: "calibration forecast",
                        step: t,
                        sequence: j,
                        channel: c,
                        value: if v > 0.0 { mu } else { v },
                    });
                }
                sum[c] += (y - mu) * (y - mu) / v;
                count[c] += 1;
            }
        }
    }
    Ok(sum
        .iter()
        .zip(&count)
        .map(|(&s, &k)| {
            if k == 0 {
                1.0
            } else {
                (s / k as f64).clamp(SCALE_RANGE.0, SCALE_RANGE.1)
            }
        })
        .collect())
}

impl Forecast {
    /// Multiplies every variance of channel `d` by `scale[d]` (a [`VarianceCalibration`]), in
    /// `f32` as every predictor applies it.
    ///
    /// # Errors
    /// [`MetricsError::Shape`] unless `scale` has one entry per channel.
    pub fn scale_variances(&mut self, scale: &[f64]) -> Result<()> {
        let d = self.layout.channels;
        check_len("variance scales", scale.len(), d)?;
        for (i, v) in self.var.iter_mut().enumerate() {
            *v *= scale[i % d] as f32;
        }
        Ok(())
    }
}
