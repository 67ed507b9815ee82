//! Arbitrary bytes as a checkpoint and as a training state: any result but a panic or an
//! abort. The same entry point replays the committed corpus in
//! `crates/mts3/tests/fuzz_corpus.rs` on stable Rust.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    mts3::checkpoint::fuzz_checkpoint(data);
});
