//! A constant in the model's precision.

pub(crate) use mts3_train::Scalar;

#[inline(always)]
pub(crate) fn c<T: Scalar>(x: f64) -> T {
    <T as mts3_nn::Float>::of(x)
}
