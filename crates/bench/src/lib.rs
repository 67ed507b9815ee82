//! The criterion benchmarks of every mts3-rs crate, in `benches/`; this library is empty.
//!
//! Run one with `cargo bench -p mts3-bench --features bench --bench <name>` (or
//! `cargo xtask bench`); docs/PERFORMANCE.md has each benchmark's numbers and command.
