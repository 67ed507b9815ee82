//! The floating-point types the workspace computes in.

use std::fmt::{Debug, Display};
use std::iter::Sum;
use std::ops::Neg;

use crate::fastmath;

mod sealed {
    pub trait Sealed {}
    impl Sealed for f32 {}
    impl Sealed for f64 {}
}

/// `f32` (training, prediction, streaming) or `f64` (references, gradient checks, parity in
/// double precision): what tensors, the tape, faer products and the Gaussian algebra accept.
///
/// Sealed: the numerical guarantees of the workspace are stated and tested for these two types
/// only. Zero and one are faer's (`T::zero()`, `T::one()`, from [`faer::traits::RealField`]).
///
/// `f32` uses the fast approximations of [`crate::fastmath`] for `exp`, `tanh`, `sigmoid` and
/// `softplus`; `f64` uses the standard library, so finite-difference checks in `f64` see the
/// exact functions. Every other method is the standard library's.
///
/// The methods have the standard library's names, so on a concrete `f32` or `f64` a call such
/// as `x.exp()` is the inherent method (the standard library's `exp`, not the fast one): only
/// generic code (`T: Real`) and `Real::exp(x)` reach the fast versions.
pub trait Real:
    faer::traits::RealField
    + Copy
    + Default
    + Debug
    + Display
    + PartialOrd
    + Send
    + Sync
    + Sum
    + Neg<Output = Self>
    + sealed::Sealed
    + 'static
{
    /// `"F32"` or `"F64"`, the safetensors dtype name.
    const DTYPE: &'static str;
    /// Convert from f64, rounding to nearest.
    fn from_f64(x: f64) -> Self;
    /// Widen to f64 (exact).
    fn to_f64(self) -> f64;
    /// `self · a + b` rounded once, on every instruction set: one instruction in code compiled
    /// with FMA, the C library's software `fma` elsewhere (see the FMA rule, [`crate::simd`]).
    fn fma(self, a: Self, b: Self) -> Self;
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
    /// Larger of two values (the other one if one is NaN).
    fn max(self, o: Self) -> Self;
    /// Smaller of two values (the other one if one is NaN).
    fn min(self, o: Self) -> Self;
    /// Neither NaN nor ±∞.
    fn is_finite(self) -> bool;
    /// Every element finite; a branch-free bit test the compiler vectorises.
    fn all_finite(s: &[Self]) -> bool;
}

impl Real for f32 {
    const DTYPE: &'static str = "F32";
    #[inline(always)]
    fn from_f64(x: f64) -> Self {
        x as f32
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        f64::from(self)
    }
    #[inline(always)]
    fn fma(self, a: Self, b: Self) -> Self {
        f32::mul_add(self, a, b)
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

impl Real for f64 {
    const DTYPE: &'static str = "F64";
    #[inline(always)]
    fn from_f64(x: f64) -> Self {
        x
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self
    }
    #[inline(always)]
    fn fma(self, a: Self, b: Self) -> Self {
        f64::mul_add(self, a, b)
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
