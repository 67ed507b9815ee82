//! Scalar Gaussian functions in `f64`: `erf`, `erfc`, `Φ`, `φ`, `Φ⁻¹`, and the per-value NLL and
//! CRPS the metrics are built from.
//!
//! [`gaussian_nll`] is the workspace's one Gaussian negative log-likelihood: the training loss
//! (`mts3_train::GaussianNll`), validation (`mts3_train::evaluate_nll`) and [`crate::evaluate()`] all
//! compute their values with it.

use crate::error::{Result, invalid};

// erf / erfc: a port of FreeBSD msun's s_erf.c (fdlibm), whose rational approximations have
// an error below 2^-57 on each of their intervals; the result is within about 1 ulp.
// Measured against mpmath (40 digits) on the table in tests/gaussian.rs: max absolute error of
// erf 1.1e-16, max relative error of erfc 2.4e-16 (down to erfc(26) ≈ 6e-296)
// (`cargo test -p mts3-metrics --test integration gaussian::erf_and -- --nocapture`).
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
/// [`crate::MetricsError::InvalidParam`] unless `1e-300 ≤ p ≤ 1 − 1e-16` (`0 < p < 1` with a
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
/// [`crate::MetricsError::InvalidParam`] unless `0 < level < 1`.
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
/// (one channel of the loss, docs/math.md (M43)). Needs `var > 0`; callers add their variance
/// epsilon to `var` first (docs/math.md §17, option 6).
///
/// `ln 2π` is the correctly rounded constant. Before this function was the one NLL, training and
/// validation computed `(2π).ln()`, which the platform's `ln` returns one ulp lower: their values
/// moved by at most about `D · 1e-16` (D channels), their gradients not at all.
#[inline]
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
