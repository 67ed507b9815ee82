//! The committed corpus of the `checkpoint` fuzz target (`fuzz/corpus/checkpoint/`) replayed
//! through the same entry point on stable Rust: no input may panic or abort. The fuzzer itself
//! runs with `cargo +nightly fuzz run checkpoint` (fuzz/README.md); the seed files are written
//! by `cargo run -p mts3 --example fuzz_seeds`.

use std::path::PathBuf;

use mts3::checkpoint::fuzz_checkpoint;

fn corpus() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/corpus/checkpoint")
}

#[test]
fn every_committed_input_of_the_checkpoint_fuzz_target_loads_or_fails_without_a_panic() {
    let mut n = 0;
    for entry in std::fs::read_dir(corpus()).unwrap() {
        let path = entry.unwrap().path();
        let bytes = std::fs::read(&path).unwrap();
        assert!(bytes.len() <= 16 * 1024, "{path:?}: keep the corpus small");
        fuzz_checkpoint(&bytes);
        n += 1;
    }
    assert!(n >= 3, "{n} inputs");
}
