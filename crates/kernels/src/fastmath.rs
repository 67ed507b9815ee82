//! Fast, branch-free `exp`, `tanh`, `sigmoid`, `softplus` for `f32`.
//!
//! At our sizes (batch 64 × width 64) the standard library's transcendental functions cost as much
//! as the matrix products, because they are scalar calls that block vectorisation. These versions
//! are straight-line arithmetic (range reduction + polynomial, selects instead of branches) so the
//! compiler vectorises the slice loops.
//!
//! Error bounds (asserted by the tests in this file, `cargo test -p mts3-kernels fastmath`, against
//! `f64` on grids of 2·10⁶ points) and the maxima measured on those grids:
//!
//! | function | domain | bound: relative | bound: absolute | measured max relative / absolute |
//! |---|---|---|---|---|
//! | [`exp_f32`] | [−87, 88] | 3e-7 | — | 8.1e-8 / — |
//! | [`tanh_f32`] | [−20, 20] and [−1e-3, 1e-3] | 1e-6 | 2e-7 | 3.0e-7 / 8.2e-8 |
//! | [`sigmoid_f32`] | [−80, 80] | 1e-6 | 2e-7 | 1.5e-7 / 8.9e-8 |
//! | [`softplus_f32`] | [−80, 80] | 1e-6 | — | 2.4e-7 / 4.8e-7 (at x ≈ 80) |
//!
//! Beyond ±20, tanh is ±1 to within f32 rounding.
//! Outside the `exp` domain the result saturates: below −87.3 it is about 1.2e-38 instead of a
//! subnormal or zero, above 88.37 it is about 2.4e38 instead of infinity. NaN propagates.

const LOG2E: f32 = std::f32::consts::LOG2_E;
// Cody–Waite split of ln 2: the high part has few mantissa bits so `n * LN2_HI` is exact.
const LN2_HI: f32 = 0.693_359_4;
const LN2_LO: f32 = -2.121_944_4e-4;
/// 1.5 · 2^23: adding it rounds to the nearest integer and leaves that integer in the low bits.
const ROUND_MAGIC: f32 = 12_582_912.0;
const EXP_MAX: f32 = 88.376_26;
const EXP_MIN: f32 = -87.336_54;

/// e^x for `f32`, relative error ≤ 3e-7 on [−87, 88] (Cephes `expf` polynomial).
#[inline(always)]
pub fn exp_f32(x: f32) -> f32 {
    let x = x.clamp(EXP_MIN, EXP_MAX);
    let t = x * LOG2E + ROUND_MAGIC;
    let n = t - ROUND_MAGIC;
    let ni = (t.to_bits() as i32).wrapping_sub(ROUND_MAGIC.to_bits() as i32);
    let r = x - n * LN2_HI - n * LN2_LO;
    let mut p = 1.987_569_1e-4_f32;
    p = p * r + 1.398_2e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 1.666_666_5e-1;
    p = p * r + 0.5;
    let er = p * r * r + r + 1.0;
    let scale = f32::from_bits(((ni + 127) as u32) << 23);
    er * scale
}

/// tanh x for `f32`: odd Taylor polynomial near zero (keeps relative accuracy for tiny x), and
/// 1 − 2/(e^{2|x|} + 1) elsewhere. Relative error ≤ 1e-6, absolute ≤ 2e-7.
#[inline(always)]
pub fn tanh_f32(x: f32) -> f32 {
    let a = x.abs();
    let a2 = a * a;
    // Taylor to x^9; the first neglected term is 1382/155925 x^11 < 3e-9 relative at |x| = 0.25.
    let mut p = 62.0_f32 / 2835.0;
    p = p * a2 - 17.0 / 315.0;
    p = p * a2 + 2.0 / 15.0;
    p = p * a2 - 1.0 / 3.0;
    let small = a + a * a2 * p;
    let e = exp_f32(2.0 * a);
    let large = 1.0 - 2.0 / (e + 1.0);
    let t = if a < 0.25 { small } else { large };
    t.copysign(x)
}

/// Logistic sigmoid 1/(1 + e^{−x}) for `f32`; relative error ≤ 1e-6 on [−80, 80].
#[inline(always)]
pub fn sigmoid_f32(x: f32) -> f32 {
    1.0 / (1.0 + exp_f32(-x))
}

/// softplus x = ln(1 + e^x) for `f32`, computed as max(x, 0) + ln(1 + e^{−|x|}), the logarithm as
/// 2·atanh(e/(2 + e)) by its odd series (argument ≤ 1/3), which avoids forming 1 + e and so keeps
/// full relative accuracy when e is tiny. Relative error ≤ 1e-6.
#[inline(always)]
pub fn softplus_f32(x: f32) -> f32 {
    let e = exp_f32(-x.abs());
    let s = e / (2.0 + e);
    let s2 = s * s;
    // 2 atanh(s) = 2 (s + s^3/3 + ... + s^13/13); the first neglected term is < 1e-8 at s = 1/3.
    let mut p = 1.0_f32 / 13.0;
    p = p * s2 + 1.0 / 11.0;
    p = p * s2 + 1.0 / 9.0;
    p = p * s2 + 1.0 / 7.0;
    p = p * s2 + 1.0 / 5.0;
    p = p * s2 + 1.0 / 3.0;
    p = p * s2 + 1.0;
    x.max(0.0) + 2.0 * s * p
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(lo: f32, hi: f32, n: usize) -> impl Iterator<Item = f32> {
        (0..=n).map(move |i| lo + (hi - lo) * (i as f32) / (n as f32))
    }

    fn max_err(
        f: impl Fn(f32) -> f32,
        g: impl Fn(f64) -> f64,
        xs: impl Iterator<Item = f32>,
    ) -> (f64, f64) {
        let (mut rel, mut abs) = (0.0_f64, 0.0_f64);
        for x in xs {
            let got = f(x) as f64;
            let want = g(x as f64);
            let e = (got - want).abs();
            abs = abs.max(e);
            if want.abs() > 1e-30 {
                rel = rel.max(e / want.abs());
            }
        }
        (rel, abs)
    }

    #[test]
    fn exp_error_bound() {
        let (rel, _) = max_err(exp_f32, f64::exp, grid(-87.0, 88.0, 2_000_000));
        assert!(rel <= 3e-7, "exp rel err {rel}");
        assert_eq!(exp_f32(0.0), 1.0);
        assert!(exp_f32(f32::NAN).is_nan());
        assert!(exp_f32(-1000.0) < 1.2e-38 && exp_f32(-1000.0) >= 0.0);
        assert!(exp_f32(1000.0).is_finite() && exp_f32(1000.0) > 2e38);
    }

    #[test]
    fn tanh_error_bound() {
        let xs = grid(-20.0, 20.0, 2_000_000).chain(grid(-1e-3, 1e-3, 100_000));
        let (rel, abs) = max_err(tanh_f32, f64::tanh, xs);
        assert!(rel <= 1e-6 && abs <= 2e-7, "tanh rel {rel} abs {abs}");
        assert_eq!(tanh_f32(1e4), 1.0);
        assert_eq!(tanh_f32(-1e4), -1.0);
        assert_eq!(tanh_f32(0.0), 0.0);
    }

    #[test]
    fn sigmoid_error_bound() {
        let (rel, abs) = max_err(
            sigmoid_f32,
            |x| 1.0 / (1.0 + (-x).exp()),
            grid(-80.0, 80.0, 2_000_000),
        );
        assert!(rel <= 1e-6 && abs <= 2e-7, "sigmoid rel {rel} abs {abs}");
    }

    #[test]
    fn softplus_error_bound() {
        let sp = |x: f64| x.max(0.0) + (-x.abs()).exp().ln_1p();
        let (rel, _) = max_err(softplus_f32, sp, grid(-80.0, 80.0, 2_000_000));
        assert!(rel <= 1e-6, "softplus rel {rel}");
    }
}
