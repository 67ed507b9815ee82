//! # mts3-nn
//!
//! Neural building blocks for MTS3 with our own small reverse-mode autodiff over faer.
//!
//! Training MTS3 is backpropagation through hundreds to thousands of small recurrent steps, so
//! the gradient machinery works at the level of whole layers: a [`Tape`] records layer-level
//! operations on row-major, batch-major 2-D [`Tensor`]s (`B × features`), each with a
//! hand-written backward; buffers are recycled through a [`Pool`] so a warmed-up training step
//! allocates nothing per operation. Anything with its own fused backward (a GRU cell, the belief
//! crate's Gaussian updates) enters the graph through the [`CustomOp`] trait.
//!
//! - Tensors: [`Tensor`], [`TensorRef`]; products through [`gemm`] (faer, sequential; the
//!   workspace's one entry point, `mts3_kernels::gemm`). The scalar type is `mts3_kernels::Real`.
//! - Tape: [`Tape`] records operations on [`Var`]s; [`Tape::backward`] from a 1×1 loss;
//!   [`Tape::detach`] is the stop-gradient for truncated backpropagation through time.
//! - Operations: elementwise ([`Tape::tanh`], [`Tape::softplus`], [`Tape::elu1`], …),
//!   [`Tape::linear`], [`Tape::matmul_t`], [`Tape::layer_norm`], [`Tape::softmax`],
//!   [`Tape::log_softmax`], [`Tape::concat`], [`Tape::split_cols`], [`Tape::slice_rows`],
//!   losses [`Tape::mse`], [`Tape::cross_entropy`]; custom ones via [`Tape::custom`].
//! - Layers ([`layers`]): [`Linear`], [`Mlp`], [`LayerNorm`], [`GruCell`] / [`Gru`],
//!   [`LstmCell`] / [`Lstm`] with hand-fused backwards, [`layers::MultiHeadAttention`],
//!   Transformer encoder / decoder blocks, [`layers::sinusoidal_encoding`].
//! - Training: [`ParamStore`] (named, safetensors), [`Adam`], [`Sgd`], [`clip_grad_norm`].
//! - Files: [`TensorFile`] / [`TensorFileWriter`], the one safetensors container of the
//!   workspace (parameters, imported weights, checkpoints).
//! - Checks: [`gradcheck::check_gradients`] compares any backward with central differences.
//! - Speed: f32 `mts3_kernels::fastmath` with stated error bounds, AVX2 kernels chosen at run
//!   time (`mts3_kernels::multiversion!`), [`flush_denormals`]. Measured numbers: `docs/PERFORMANCE.md`.
//!
//! ```
//! use mts3_nn::{Activation, Adam, AdamConfig, Mlp, ParamStore, Tape, Tensor};
//! use rand::SeedableRng;
//!
//! let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
//! let mut store = ParamStore::<f32>::new();
//! let mlp = Mlp::new(&mut store, "mlp", &[1, 16, 1], Activation::Tanh, &mut rng)?;
//! let mut adam = Adam::new(AdamConfig { lr: 1e-2, ..AdamConfig::default() }.check()?);
//! let x = Tensor::from_fn(32, 1, |i, _| i as f32 / 16.0 - 1.0);
//! let y = Tensor::from_fn(32, 1, |i, _| (3.0 * (i as f32 / 16.0 - 1.0)).sin());
//! let mut tape = Tape::new();
//! let mut first = None;
//! let mut last = 0.0;
//! for _ in 0..200 {
//!     tape.reset();
//!     let xv = tape.input(&x)?;
//!     let yv = tape.input(&y)?;
//!     let pred = mlp.forward(&mut tape, &store, xv)?;
//!     let loss = tape.mse(pred, yv)?;
//!     last = tape.value(loss)?.as_slice()[0];
//!     first.get_or_insert(last);
//!     tape.backward(loss)?;
//!     store.zero_grad();
//!     tape.accumulate_param_grads(&mut store)?;
//!     adam.step(&mut store)?;
//! }
//! assert!(last < 0.2 * first.unwrap());
//! # Ok::<(), mts3_nn::NnError>(())
//! ```

pub mod blocks;
pub mod cache;
mod custom;
mod denormals;
mod error;
pub mod gradcheck;
pub mod layers;
pub mod ops;
pub mod optim;
mod params;
mod pool;
mod tape;
mod tensor;
pub mod tensor_file;

pub use blocks::{ControlModel, Decoder, GaussianEncoder, VAR_FLOOR};
pub use layers::{Activation, Gru, GruCell, LayerNorm, Linear, Lstm, LstmCell, Mlp};
pub use ops::RowIndex;
pub use optim::{Adam, AdamConfig, Sgd, SgdConfig, clip_grad_norm};

pub use cache::CacheSizes;
pub use custom::{BackwardCtx, CustomOp, InGrads, Inputs, Outputs};
pub use error::{FORWARD_NON_FINITE, NnError, Result};
// The workspace's one product entry point, named here too because the tape's public API has
// always offered it (and the benchmarks call it as `mts3_nn::gemm`).
pub use mts3_kernels::{Trans, gemm};

pub use denormals::flush_denormals;
pub use params::{ParamId, ParamStore};
pub use pool::Pool;
pub use tape::{OutVars, Tape, Var};
pub use tensor::{Tensor, TensorRef};
pub use tensor_file::{TensorFile, TensorFileError, TensorFileWriter};
