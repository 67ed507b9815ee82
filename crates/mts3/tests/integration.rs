//! The integration tests of `mts3` as one binary
//! (`cargo test -p mts3 --test integration`): each former test file is a module, kept at
//! its path, so proptest's persisted failures beside it are still read (the root is not
//! `main.rs`: proptest would then look for them under `proptest-regressions/` instead).

mod checkpoint;
mod checkpoint_integrity;
mod config;
mod config_bounds;
mod fuzz_corpus;
mod fuzz_replay;
mod library;
mod library_deps;
mod long_rollout;
mod resume;
