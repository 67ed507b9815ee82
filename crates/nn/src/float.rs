//! The scalar types the crate is generic over: `f32` on the hot path, `f64` for gradient checks.

use crate::fastmath;

/// A real scalar usable in tensors, on the tape and in faer products.
///
/// `f32` uses the fast approximations of [`crate::fastmath`] for `exp`, `tanh`, `sigmoid` and
/// `softplus`; `f64` uses the standard library, so finite-difference checks in `f64` see the
/// exact functions.
pub trait Float:
    faer::traits::RealField
    + Copy
    + Default
    + std::fmt::Debug
    + std::fmt::Display
    + PartialOrd
    + Send
    + Sync
    + std::iter::Sum
    + std::ops::Neg<Output = Self>
    + 'static
{
    /// `"F32"` or `"F64"`, the safetensors dtype name.
    const DTYPE: &'static str;
    /// Lossy conversion from `f64`.
    fn of(v: f64) -> Self;
    /// Widening conversion to `f64`.
    fn to_f64(self) -> f64;
    /// e^x.
    fn exp(self) -> Self;
    /// Natural logarithm.
    fn ln(self) -> Self;
    /// Square root.
    fn sqrt(self) -> Self;
    /// Hyperbolic tangent.
    fn tanh(self) -> Self;
    /// Logistic sigmoid 1/(1 + e^{−x}).
    fn sigmoid(self) -> Self;
    /// ln(1 + e^x), computed without overflow.
    fn softplus(self) -> Self;
    /// |x|.
    fn abs(self) -> Self;
    /// Larger of two values.
    fn max(self, o: Self) -> Self;
    /// Smaller of two values.
    fn min(self, o: Self) -> Self;
    /// Neither NaN nor infinite.
    fn is_finite(self) -> bool;
    /// Every element finite; a branch-free bit test the compiler vectorises.
    fn all_finite(s: &[Self]) -> bool;
    /// Zero.
    const ZERO: Self;
    /// One.
    const ONE: Self;
}

impl Float for f32 {
    const DTYPE: &'static str = "F32";
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    #[inline(always)]
    fn of(v: f64) -> Self {
        v as f32
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self as f64
    }
    #[inline(always)]
    fn exp(self) -> Self {
        fastmath::exp_f32(self)
    }
    #[inline(always)]
    fn ln(self) -> Self {
        f32::ln(self)
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        f32::sqrt(self)
    }
    #[inline(always)]
    fn tanh(self) -> Self {
        fastmath::tanh_f32(self)
    }
    #[inline(always)]
    fn sigmoid(self) -> Self {
        fastmath::sigmoid_f32(self)
    }
    #[inline(always)]
    fn softplus(self) -> Self {
        fastmath::softplus_f32(self)
    }
    #[inline(always)]
    fn abs(self) -> Self {
        f32::abs(self)
    }
    #[inline(always)]
    fn max(self, o: Self) -> Self {
        f32::max(self, o)
    }
    #[inline(always)]
    fn min(self, o: Self) -> Self {
        f32::min(self, o)
    }
    #[inline(always)]
    fn is_finite(self) -> bool {
        f32::is_finite(self)
    }
    #[inline]
    fn all_finite(s: &[Self]) -> bool {
        // Exponent all ones means inf or NaN.
        s.iter().fold(0u32, |acc, v| {
            acc | u32::from(v.to_bits() & 0x7f80_0000 == 0x7f80_0000)
        }) == 0
    }
}

impl Float for f64 {
    const DTYPE: &'static str = "F64";
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    #[inline(always)]
    fn of(v: f64) -> Self {
        v
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self
    }
    #[inline(always)]
    fn exp(self) -> Self {
        f64::exp(self)
    }
    #[inline(always)]
    fn ln(self) -> Self {
        f64::ln(self)
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    #[inline(always)]
    fn tanh(self) -> Self {
        f64::tanh(self)
    }
    #[inline(always)]
    fn sigmoid(self) -> Self {
        // Two forms so neither branch overflows.
        if self >= 0.0 {
            1.0 / (1.0 + (-self).exp())
        } else {
            let e = self.exp();
            e / (1.0 + e)
        }
    }
    #[inline(always)]
    fn softplus(self) -> Self {
        self.max(0.0) + (-self.abs()).exp().ln_1p()
    }
    #[inline(always)]
    fn abs(self) -> Self {
        f64::abs(self)
    }
    #[inline(always)]
    fn max(self, o: Self) -> Self {
        f64::max(self, o)
    }
    #[inline(always)]
    fn min(self, o: Self) -> Self {
        f64::min(self, o)
    }
    #[inline(always)]
    fn is_finite(self) -> bool {
        f64::is_finite(self)
    }
    #[inline]
    fn all_finite(s: &[Self]) -> bool {
        const EXP: u64 = 0x7ff0_0000_0000_0000;
        s.iter()
            .fold(0u64, |acc, v| acc | u64::from(v.to_bits() & EXP == EXP))
            == 0
    }
}
