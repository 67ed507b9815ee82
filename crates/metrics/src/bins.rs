//! Bins of horizon steps, counted from 1 like the paper's "steps 1–50".

use serde::{Deserialize, Serialize};

use crate::error::{Result, invalid};
use crate::number::fmt_sig;

/// A number as a person writes it: four significant digits without trailing zeros (`0.5`, `12`,
/// `0.03333`), scientific outside `[1e-3, 1e5)` like [`fmt_sig`].
pub fn fmt_plain(x: f64) -> String {
    let s = fmt_sig(x);
    if s.contains('.') && !s.contains('e') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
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
    /// [`MetricsError::InvalidParam`](crate::MetricsError::InvalidParam) unless `1 ≤ first ≤ last`.
    pub fn new(first: usize, last: usize) -> Result<Self> {
        let bin = Self { first, last };
        bin.check()?;
        Ok(bin)
    }

    /// `"1–50"`, or with the time between steps `dt` (seconds) the span of time the bin covers
    /// after the last observation: `"1–50 (0–0.5 s)"` at 100 Hz (step `h` is `h · dt` after it).
    pub fn label(&self, dt: Option<f64>) -> String {
        match dt {
            Some(dt) if dt.is_finite() && dt > 0.0 => format!(
                "{}–{} ({}–{} s)",
                self.first,
                self.last,
                fmt_plain((self.first - 1) as f64 * dt),
                fmt_plain(self.last as f64 * dt)
            ),
            _ => format!("{}–{}", self.first, self.last),
        }
    }

    pub(crate) fn check(&self) -> Result<()> {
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
    /// [`MetricsError::InvalidParam`](crate::MetricsError::InvalidParam) if `width` or `len` is 0.
    pub fn consecutive(width: usize, len: usize) -> Result<Vec<Self>> {
        Self::sliding_inner(width, width, len, true)
    }

    /// Sliding bins of `width` steps, starting every `stride` steps, all inside `1..=len`.
    ///
    /// # Errors
    /// [`MetricsError::InvalidParam`](crate::MetricsError::InvalidParam) if `width`, `stride` or `len` is 0 or `width > len`.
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
