//! The floating-point types the algebra runs in.

use std::fmt::Debug;
use std::ops::Neg;

mod sealed {
    pub trait Sealed {}
    impl Sealed for f32 {}
    impl Sealed for f64 {}
}

/// `f32` (the training hot path) or `f64` (references and gradient checks).
///
/// Sealed: the algebra's numerical guarantees are stated and tested for these two types only.
pub trait Real:
    faer::traits::RealField
    + Copy
    + Default
    + Debug
    + Send
    + Sync
    + Neg<Output = Self>
    + sealed::Sealed
    + 'static
{
    /// Convert from f64, rounding to nearest.
    fn from_f64(x: f64) -> Self;
    /// Widen to f64 (exact).
    fn to_f64(self) -> f64;
    /// Neither NaN nor ±∞.
    fn is_finite(self) -> bool;
    /// `self · a + b` rounded once: one instruction in code compiled with FMA, a call to a
    /// software routine elsewhere.
    fn fma(self, a: Self, b: Self) -> Self;
}

impl Real for f32 {
    #[inline(always)]
    fn from_f64(x: f64) -> Self {
        x as f32
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        f64::from(self)
    }
    #[inline(always)]
    fn is_finite(self) -> bool {
        f32::is_finite(self)
    }
    #[inline(always)]
    fn fma(self, a: Self, b: Self) -> Self {
        f32::mul_add(self, a, b)
    }
}

impl Real for f64 {
    #[inline(always)]
    fn from_f64(x: f64) -> Self {
        x
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self
    }
    #[inline(always)]
    fn is_finite(self) -> bool {
        f64::is_finite(self)
    }
    #[inline(always)]
    fn fma(self, a: Self, b: Self) -> Self {
        f64::mul_add(self, a, b)
    }
}
