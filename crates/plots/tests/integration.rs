//! The figures of `mts3_plots`: files written atomically, PNG and SVG of the promised size and
//! content, deterministic, and every bad input a typed error without a file left behind.
//!
//! One test binary in three files: `prediction.rs` (the prediction figure),
//! `curves.rs` (curves and charts), `support.rs` (what both use), in `tests/plots/`.

mod curves;
mod prediction;
mod support;
