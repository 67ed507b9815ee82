//! The checkpoint file: a round trip gives the same predictions bit for bit; every kind of
//! corruption is an `Error::Checkpoint` naming what is wrong; writes are atomic; Python's
//! `safetensors` package reads the file.
//!
//! One test binary in three files of `tests/checkpoint/`: `round_trip.rs`, `errors.rs`, and
//! `support.rs` (what both use).

mod errors;
mod round_trip;
mod support;
