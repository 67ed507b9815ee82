//! # mts3-kernels
//!
//! The numeric foundation every other crate of the workspace computes with, and nothing else:
//!
//! - [`Real`]: the one scalar trait, sealed, implemented for `f32` (training, prediction,
//!   streaming) and `f64` (references, gradient checks, parity in double precision). `f32` takes
//!   its `exp`, `tanh`, `sigmoid` and `softplus` from [`fastmath`], `f64` from the standard
//!   library.
//! - [`gemm`] (row-major slices) and [`gemm_mat`] (faer views, for blocks of a larger
//!   matrix): the one way a product into a preallocated buffer reaches faer, always
//!   `Par::Seq`, with one rule for an empty inner dimension.
//! - [`simd`]: the one run-time choice of instruction set ([`Isa`]), for free generic kernels
//!   ([`multiversion!`]) and for methods ([`Kernel`], [`Isa::run`]), and the one FMA rule: the
//!   choice never changes a number.
//!
//! It depends on faer alone and knows no model, tensor or belief: what is here is what the
//! Gaussian algebra (`mts3-belief`), the tape (`mts3-nn`) and the models share.

pub mod fastmath;
mod gemm;
mod real;
pub mod simd;

pub use gemm::{Trans, gemm, gemm_mat};
pub use real::Real;
pub use simd::{Isa, Kernel};
