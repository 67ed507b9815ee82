//! Tick labels with as many decimals as the tick step needs, and a real minus sign.

/// The step plotters' key-point search (`compute_f64_key_points`) settles on for at most
/// `max_points` ticks in `[lo, hi]`: the smallest `m·10^k`, `m ∈ {1, 2, 5}`, with at most
/// `max_points` multiples inside the range. Knowing it lets labels show exactly the digits that
/// tell neighbouring ticks apart (`2.0, 2.5, 3.0`, not `2, 2.5, 3`).
pub(crate) fn nice_step(lo: f64, hi: f64, max_points: usize) -> f64 {
    let span = (hi - lo).abs();
    if span == 0.0 || !span.is_finite() || max_points == 0 {
        return 1.0;
    }
    let top = span.log10().floor() as i32;
    for k in (top - 2)..=(top + 1) {
        for m in [1.0, 2.0, 5.0] {
            let step = m * 10f64.powi(k);
            let count = (hi / step).floor() - (lo / step).ceil() + 1.0;
            if count <= max_points as f64 {
                return step;
            }
        }
    }
    10f64.powi(top + 1)
}

/// Decimals that show a multiple of `step` exactly.
pub(crate) fn decimals(step: f64) -> usize {
    let e = (step.log10() + 1e-9).floor();
    if e >= 0.0 { 0 } else { (-e) as usize }
}

/// Labels of a linear axis over `[lo, hi]` with at most `max_points` ticks: fixed-point with the
/// step's decimals, or, for magnitudes from 10⁶ up or below 10⁻³, one common power of ten per
/// axis (`1.5e6`, `2.0e6`), so labels stay short enough for the label area.
#[derive(Clone, Copy, Debug)]
pub(crate) struct LinearLabels {
    decimals: usize,
    exponent: Option<i32>,
}

impl LinearLabels {
    pub(crate) fn new(lo: f64, hi: f64, max_points: usize) -> Self {
        let step = nice_step(lo, hi, max_points);
        let mag = lo.abs().max(hi.abs());
        if mag >= 1e6 || (mag > 0.0 && mag < 1e-3) {
            let e = mag.log10().floor() as i32;
            let step_e = (step.log10() + 1e-9).floor() as i32;
            Self {
                decimals: (e - step_e).max(0) as usize,
                exponent: Some(e),
            }
        } else {
            Self {
                decimals: decimals(step),
                exponent: None,
            }
        }
    }

    pub(crate) fn label(&self, v: f64) -> String {
        match self.exponent {
            None => fixed(v, self.decimals),
            Some(e) => {
                let m = fixed(v / 10f64.powi(e), self.decimals);
                format!("{m}e{e}").replace('-', "\u{2212}")
            }
        }
    }
}

/// `v` with `decimals` decimals, `−` (U+2212) for negatives and no `−0`.
pub(crate) fn fixed(v: f64, decimals: usize) -> String {
    let s = format!("{:.*}", decimals, v.abs());
    let zero = s.chars().all(|c| c == '0' || c == '.');
    if v < 0.0 && !zero {
        format!("\u{2212}{s}")
    } else {
        s
    }
}

/// Label of a tick on a logarithmic axis: up to three significant digits, trailing zeros
/// dropped, scientific notation outside `[1e-3, 1e5)`.
pub(crate) fn log_label(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let e = v.abs().log10().floor();
    let s = if !(-3.0..5.0).contains(&e) {
        let m = v / 10f64.powf(e);
        let m = format!("{m:.2}");
        let m = m.trim_end_matches('0').trim_end_matches('.');
        format!("{m}e{e}")
    } else {
        let d = (2.0 - e).max(0.0) as usize;
        let s = format!("{v:.d$}");
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            s
        }
    };
    s.replace('-', "\u{2212}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_is_the_smallest_nice_step_within_the_count() {
        assert_eq!(nice_step(0.0, 10.0, 6), 2.0);
        assert_eq!(nice_step(0.0, 10.0, 11), 1.0);
        assert_eq!(nice_step(2.0, 2.5, 6), 0.1);
        assert_eq!(nice_step(-0.003, 0.004, 5), 0.002);
        assert_eq!(nice_step(0.0, 0.0, 5), 1.0);
    }

    #[test]
    fn labels_have_the_digits_of_the_step() {
        assert_eq!(fixed(2.0, decimals(0.5)), "2.0");
        assert_eq!(fixed(-0.25, decimals(0.05)), "\u{2212}0.25");
        assert_eq!(fixed(-0.0001, decimals(0.1)), "0.0");
        assert_eq!(fixed(1200.0, decimals(200.0)), "1200");
        let big = LinearLabels::new(0.0, 3.2e7, 5);
        assert_eq!(big.label(1e7), "1e7");
        assert_eq!(LinearLabels::new(1e6, 1.5e6, 6).label(1.2e6), "1.2e6");
        assert_eq!(LinearLabels::new(0.0, 5e-4, 6).label(2e-4), "2e\u{2212}4");
        assert_eq!(LinearLabels::new(-2.0, 2.0, 5).label(-1.0), "\u{2212}1");
        assert_eq!(log_label(0.05), "0.05");
        assert_eq!(log_label(2.0), "2");
        assert_eq!(log_label(150.0), "150");
        assert_eq!(log_label(2e-5), "2e\u{2212}5");
    }
}
