//! mts3-kernels' integration tests: one binary, a module per file.

mod gemm;
mod real;
mod simd;
