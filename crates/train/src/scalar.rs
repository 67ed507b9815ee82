//! The floating-point types the models run in: what both the tape (`mts3_nn::Float`) and the
//! belief algebra (`mts3_belief::Real`) accept.

/// `f32` (training and prediction) or `f64` (gradient checks and parity in double precision).
pub trait Scalar: mts3_nn::Float + mts3_belief::Real {}

impl Scalar for f32 {}
impl Scalar for f64 {}
