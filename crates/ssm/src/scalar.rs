//! The floating-point types the model runs in: what both the tape and the belief algebra accept.

/// `f32` (training and prediction) or `f64` (gradient checks and parity in double precision).
pub trait Scalar: mts3_nn::Float + mts3_belief::Real {}

impl Scalar for f32 {}
impl Scalar for f64 {}

#[inline(always)]
pub(crate) fn c<T: Scalar>(x: f64) -> T {
    <T as mts3_nn::Float>::of(x)
}
