//! The scalar Gaussian functions of `mts3_metrics::gaussian` against mpmath values, numeric
//! integration and known values.

use mts3_metrics::MetricsError;
use mts3_metrics::gaussian::{
    central_interval_z, erf, erfc, gaussian_crps, gaussian_nll, normal_cdf, normal_pdf,
    normal_quantile,
};

const LN_2PI: f64 = 1.8378770664093456;

/// `(x, erf(x), erfc(x))`: mpmath at 40 digits, at the exact `f64` value of `x`, correctly rounded
/// to `f64` (python: `float(mp.erf(mp.mpf(float(x))))`).
const ERF_TABLE: [(f64, f64, f64); 40] = [
    (-27.0, -1.0, 2.0),
    (-6.0, -1.0, 2.0),
    (-5.0, -0.9999999999984626, 1.9999999999984626),
    (-3.0, -0.9999779095030014, 1.9999779095030015),
    (-2.5, -0.999593047982555, 1.999593047982555),
    (-1.3, -0.9340079449406524, 1.9340079449406524),
    (-1.0, -0.8427007929497149, 1.8427007929497148),
    (-0.84375, -0.7672256612323416, 1.7672256612323416),
    (-0.5, -0.5204998778130465, 1.5204998778130465),
    (-0.2, -0.22270258921047847, 1.2227025892104784),
    (-1e-20, -1.1283791670955125e-20, 1.0),
    (0.0, 0.0, 1.0),
    (1e-300, 1.1283791670955126e-300, 1.0),
    (1e-09, 1.1283791670955127e-09, 0.9999999988716208),
    (0.05, 0.05637197779701663, 0.9436280222029834),
    (0.2, 0.22270258921047847, 0.7772974107895215),
    (0.25, 0.27632639016823696, 0.7236736098317631),
    (0.3, 0.3286267594591274, 0.6713732405408726),
    (0.6, 0.6038560908479259, 0.3961439091520741),
    (0.84, 0.7651427114549945, 0.23485728854500548),
    (0.84375, 0.7672256612323416, 0.23277433876765838),
    (0.9, 0.7969082124228322, 0.20309178757716786),
    (1.0, 0.8427007929497149, 0.15729920705028513),
    (1.2, 0.9103139782296353, 0.08968602177036464),
    (1.25, 0.9229001282564583, 0.07709987174354177),
    (1.3, 0.9340079449406524, 0.06599205505934755),
    (2.0, 0.9953222650189527, 0.004677734981047266),
    (2.5, 0.999593047982555, 0.0004069520174449589),
    (
        2.857142857142857,
        0.9999466876886117,
        5.3312311388322795e-05,
    ),
    (2.86, 0.9999475988269556, 5.24011730443978e-05),
    (3.5, 0.9999992569016276, 7.430983723414128e-07),
    (4.0, 0.9999999845827421, 1.541725790028002e-08),
    (5.0, 0.9999999999984626, 1.537459794428035e-12),
    (5.9, 0.9999999999999999, 7.190409783550478e-17),
    (6.0, 1.0, 2.1519736712498913e-17),
    (7.0, 1.0, 4.183825607779414e-23),
    (10.0, 1.0, 2.088487583762545e-45),
    (15.0, 1.0, 7.212994172451207e-100),
    (20.0, 1.0, 5.395865611607901e-176),
    (26.0, 1.0, 5.663192408856143e-296),
];

#[test]
fn erf_and_erfc_match_mpmath() {
    let (mut max_abs, mut max_rel) = (0.0f64, 0.0f64);
    for &(x, e, c) in &ERF_TABLE {
        let (ge, gc) = (erf(x), erfc(x));
        let abs = (ge - e).abs();
        let rel = if c == 0.0 {
            gc.abs()
        } else {
            ((gc - c) / c).abs()
        };
        assert!(abs <= 1e-15, "erf({x}) = {ge:e}, want {e:e}");
        assert!(rel <= 4e-15, "erfc({x}) = {gc:e}, want {c:e} (rel {rel:e})");
        max_abs = max_abs.max(abs);
        max_rel = max_rel.max(rel);
        // erf is odd and erf + erfc = 1 (to rounding).
        assert_eq!(erf(-x), -ge);
        assert!((ge + gc - 1.0).abs() <= 2e-16);
    }
    println!("max |erf - mpmath| = {max_abs:e}, max rel err of erfc = {max_rel:e}");
    assert!(erf(f64::INFINITY) == 1.0 && erf(f64::NEG_INFINITY) == -1.0);
    assert!(erfc(f64::INFINITY) == 0.0 && erfc(f64::NEG_INFINITY) == 2.0);
    assert!(erf(f64::NAN).is_nan() && erfc(f64::NAN).is_nan());
}

#[test]
fn erf_matches_its_taylor_series_densely() {
    // erf(x) = 2/√π Σ (−1)^k x^{2k+1} / (k! (2k+1)), summed in f64 where it converges fast.
    for i in 0..=400 {
        let x = -1.0 + i as f64 * 0.005;
        let (mut term, mut sum) = (x, x);
        for k in 1..60 {
            term *= -x * x / k as f64;
            sum += term / (2 * k + 1) as f64;
        }
        let series = sum * 2.0 / std::f64::consts::PI.sqrt();
        assert!((erf(x) - series).abs() <= 4e-16, "x = {x}");
    }
}

#[test]
fn normal_quantile_matches_mpmath() {
    // mpmath: −√2·erfinv(1 − 2p) (findroot on ln Φ for the far tail), at the f64 value of p.
    let table = [
        (1e-300, -37.0470962993612),
        (1e-20, -9.262340089798407),
        (1e-05, -4.264890793922825),
        (0.001, -3.0902323061678136),
        (0.025, -1.9599639845400543),
        (0.3, -0.5244005127080408),
        (0.5, 0.0),
        (0.75, 0.6744897501960817),
        (0.8, 0.8416212335729144),
        (0.95, 1.6448536269514722),
        (0.975, 1.9599639845400538),
        (0.9999999, 5.199337582290661),
    ];
    for (p, z) in table {
        let got = normal_quantile(p).unwrap();
        assert!(
            (got - z).abs() <= 4e-15 * z.abs().max(1.0),
            "Φ⁻¹({p}) = {got}, want {z}"
        );
    }
    for i in 1..1000 {
        let p = i as f64 / 1000.0;
        let z = normal_quantile(p).unwrap();
        assert!(
            (normal_cdf(z) - p).abs() <= 2e-16 * p.max(1e-3) * 10.0,
            "p = {p}"
        );
    }
    for bad in [0.0, 1.0, -0.1, 1.5, f64::NAN, f64::INFINITY] {
        assert!(matches!(
            normal_quantile(bad),
            Err(MetricsError::InvalidParam { .. })
        ));
    }
}

#[test]
fn central_interval_half_widths_are_the_exact_quantiles() {
    // mpmath: √2·erfinv(level).
    for (level, z) in [
        (0.5, 0.6744897501960817),
        (0.9, 1.6448536269514729),
        (0.95, 1.959963984540054),
        (0.99, 2.5758293035489004),
    ] {
        let got = central_interval_z(level).unwrap();
        assert!((got - z).abs() <= 2e-15, "level {level}: {got}, want {z}");
        // The interval holds `level` of the mass.
        assert!((normal_cdf(got) - normal_cdf(-got) - level).abs() <= 1e-15);
    }
    for bad in [0.0, 1.0, -1.0, f64::NAN] {
        assert!(central_interval_z(bad).is_err());
    }
}

#[test]
fn normal_pdf_and_cdf_known_values() {
    assert!((normal_pdf(0.0) - 1.0 / (2.0 * std::f64::consts::PI).sqrt()).abs() < 1e-17);
    assert_eq!(normal_cdf(0.0), 0.5);
    // mpmath ncdf(1) and ncdf(−8).
    assert!((normal_cdf(1.0) - 0.8413447460685429).abs() < 2e-16);
    assert!((normal_cdf(-8.0) / 6.22096057427178e-16 - 1.0).abs() < 1e-14);
}

/// Composite Simpson's rule on `[a, b]` with `m` (even) intervals.
fn simpson(f: impl Fn(f64) -> f64, a: f64, b: f64, m: usize) -> f64 {
    let h = (b - a) / m as f64;
    let mut s = f(a) + f(b);
    for i in 1..m {
        let w = if i % 2 == 1 { 4.0 } else { 2.0 };
        s += w * f(a + i as f64 * h);
    }
    s * h / 3.0
}

#[test]
fn crps_matches_numeric_integration_of_its_definition() {
    // CRPS(F, y) = ∫ (F(x) − 1{x ≥ y})² dx, integrated on both sides of the jump at y.
    for &(y, mu, sigma) in &[
        (0.0, 0.0, 1.0),
        (1.3, -0.4, 0.7),
        (-2.0, 1.0, 2.5),
        (5.0, 0.0, 1.0),
        (0.1, 0.12, 0.01),
    ] {
        let cdf = |x: f64| normal_cdf((x - mu) / sigma);
        let (lo, hi) = (mu.min(y) - 12.0 * sigma, mu.max(y) + 12.0 * sigma);
        let left = simpson(|x| cdf(x).powi(2), lo, y, 20_000);
        let right = simpson(|x| (1.0 - cdf(x)).powi(2), y, hi, 20_000);
        let numeric = left + right;
        let closed = gaussian_crps(y, mu, sigma);
        assert!(
            (closed - numeric).abs() <= 1e-10 * numeric.max(1e-3),
            "y {y}, μ {mu}, σ {sigma}: {closed} vs {numeric}"
        );
    }
    // At y = μ the CRPS is σ(2φ(0) − 1/√π) = σ(√2 − 1)/√π.
    let at_mean = (2f64.sqrt() - 1.0) / std::f64::consts::PI.sqrt();
    assert!((gaussian_crps(0.0, 0.0, 1.0) - at_mean).abs() < 1e-16);
    // A point forecast scores its absolute error.
    assert_eq!(gaussian_crps(1.5, -0.5, 0.0), 2.0);
}

#[test]
fn nll_of_the_standard_normal() {
    assert!((gaussian_nll(0.0, 0.0, 1.0) - 0.5 * LN_2PI).abs() < 1e-16);
    assert!((gaussian_nll(3.0, 1.0, 4.0) - 0.5 * (4f64.ln() + LN_2PI + 1.0)).abs() < 1e-15);
}
