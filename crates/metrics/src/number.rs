//! Numbers as the reports print them.

/// Four significant digits, switching to scientific notation outside `[1e-3, 1e5)`.
pub fn fmt_sig(x: f64) -> String {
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
