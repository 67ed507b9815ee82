//! Arbitrary bytes as an `.npz` archive (both layouts, every member) and as a lone `.npy`:
//! any result but a panic or an abort. The same entry point replays the committed corpus in
//! `crates/data/tests/fuzz_corpus.rs` on stable Rust.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    mts3_data::npy::fuzz_npz(data);
});
