//! The integration tests of `mts3-metrics`, linked into one binary (`cargo test -p mts3-metrics
//! --test integration`) instead of one per file: each file of `tests/` is a module of this crate
//! (`autotests = false` in Cargo.toml, so a new file must be added here).
//!
//! This root is deliberately not called `main.rs` (nor `lib.rs`): proptest's default
//! `FileFailurePersistence::SourceParallel` searches the test file's ancestor folders for one of
//! those, and finding `tests/main.rs` would move the persisted failures of `tests/<file>.rs` from
//! `tests/<file>.proptest-regressions` to `proptest-regressions/<file>.txt` (next to `tests/`),
//! so the committed ones would no longer be replayed.

mod calibration;
mod common;
mod errors_and_report;
mod evaluate;
mod gaussian;
mod per_channel;
mod seeds;
