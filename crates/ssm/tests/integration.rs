//! The integration tests of `mts3-ssm` as one binary
//! (`cargo test -p mts3-ssm --test integration`): each former test file is a module, kept at
//! its path, so proptest's persisted failures beside it are still read (the root is not
//! `main.rs`: proptest would then look for them under `proptest-regressions/` instead).

mod ablations;
mod common;
mod compat;
mod config_bounds;
mod first_beyond;
mod kalman_h1;
mod long_rollout;
mod masking;
mod model_gradients;
mod one_basis_rkn;
mod overflow;
mod parity;
mod parity_training;
mod presets;
mod slow_filter_proofs;
mod sparse_encoders;
mod stable_transitions;
mod trainer;
mod training;
mod two_levels;
