//! The integration tests of `mts3-baselines` as one binary (`cargo test -p mts3-baselines --test baselines`): each former
//! test file is a module, kept at its path, so proptest's persisted failures beside it are still
//! read.

mod hold_last;
mod recurrent;
mod rkn;
mod transformers;
