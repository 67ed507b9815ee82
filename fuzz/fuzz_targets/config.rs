//! `cargo fuzz run config`: arbitrary text through the run configuration's parse and validation
//! (the body is `fuzz/harness/config.rs`, replayed on stable by
//! `crates/mts3/tests/fuzz_replay.rs`).
#![no_main]

#[path = "../harness/config.rs"]
mod harness;

libfuzzer_sys::fuzz_target!(|data: &[u8]| harness::run(data));
