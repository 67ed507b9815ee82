//! `cargo fuzz run csv_folder`: arbitrary bytes as a trajectory's CSV files through the CSV
//! folder loader (the body is `fuzz/harness/csv_folder.rs`, replayed on stable by
//! `crates/mts3/tests/fuzz_replay.rs`).
#![no_main]

#[path = "../harness/csv_folder.rs"]
mod harness;

libfuzzer_sys::fuzz_target!(|data: &[u8]| harness::run(data));
