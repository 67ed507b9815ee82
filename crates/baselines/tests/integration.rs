//! The integration tests of `mts3-baselines` as one binary
//! (`cargo test -p mts3-baselines --test integration`): each former test file is a module, kept at
//! its path, so proptest's persisted failures beside it are still read (the root is not
//! `main.rs`: proptest would then look for them under `proptest-regressions/` instead).

mod hold_last;
mod recurrent;
mod rkn;
mod stable_rkn;
mod transformers;
