//! What an evaluation computes: variance and std epsilons, coverage levels, bins; checked once.

use serde::{Deserialize, Serialize};

use crate::bins::Bin;
use crate::error::{Result, invalid};
use crate::gaussian;

/// Evaluation settings as given (unchecked); [`check`](Self::check) them into a [`MetricsConfig`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MetricsParams {
    /// `ε` added to every predicted variance in NLL, coverage and CRPS: paper 0, public code 1e-8
    /// in evaluation (docs/math.md §17, option 6).
    pub var_epsilon: f64,
    /// Added to the normalizer's std when denormalizing: paper 0, public code 1e-10
    /// (docs/math.md (M48)).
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
    /// [`MetricsError::InvalidParam`](crate::MetricsError::InvalidParam) for a negative or non-finite epsilon, a level outside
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
    pub(crate) params: MetricsParams,
    pub(crate) z: Vec<f64>,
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
