//! Numbers in messages as a person writes them: a fraction computed as `1.0 / 12.0` is printed
//! `0.0833`, not `0.08333333333333333`, and `1000.0` is `1000`.

/// `x` with three significant digits (integers in full), without trailing zeros; very small or
/// very large magnitudes in scientific notation (`1e-7`, `2.5e9`).
pub fn number(x: f64) -> String {
    if !x.is_finite() {
        return x.to_string();
    }
    if x == 0.0 {
        return "0".into();
    }
    let a = x.abs();
    if (1e-4..1e9).contains(&a) {
        let digits = (2 - a.log10().floor() as i32).max(0) as usize;
        trim_zeros(format!("{x:.digits$}"))
    } else {
        let s = format!("{x:.2e}");
        match s.split_once('e') {
            Some((mantissa, exp)) => format!("{}e{exp}", trim_zeros(mantissa.to_string())),
            None => s,
        }
    }
}

fn trim_zeros(s: String) -> String {
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

#[cfg(test)]
mod tests {
    use super::number;

    #[test]
    fn numbers_as_written() {
        for (x, s) in [
            (1.0 / 12.0, "0.0833"),
            (0.15, "0.15"),
            (0.2, "0.2"),
            (1000.0, "1000"),
            (1.0, "1"),
            (-2.5, "-2.5"),
            (0.0, "0"),
            (1234.5678, "1235"),
            (1e-7, "1e-7"),
            (2.5e12, "2.5e12"),
            (f64::NAN, "NaN"),
        ] {
            assert_eq!(number(x), s, "{x}");
        }
    }
}
