//! The committed corpus of the `npz` fuzz target (`fuzz/corpus/npz/`) replayed through the same
//! entry point on stable Rust: no input may panic or abort. The fuzzer itself runs with
//! `cargo +nightly fuzz run npz` (fuzz/README.md).

use std::path::PathBuf;

#[test]
fn every_committed_input_of_the_npz_fuzz_target_loads_or_fails_without_a_panic() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/corpus/npz");
    let mut n = 0;
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        let bytes = std::fs::read(&path).unwrap();
        assert!(bytes.len() <= 16 * 1024, "{path:?}: keep the corpus small");
        mts3_data::npy::fuzz_npz(&bytes);
        n += 1;
    }
    assert!(n >= 3, "{n} inputs");
}
