//! The `config` fuzz target's body, shared with its stable replay test
//! (`crates/mts3/tests/fuzz_replay.rs`): arbitrary text through the real TOML parse and
//! validation of a run configuration. It must return `Ok` or a typed error, never panic, abort
//! or allocate without bound (every size is checked before allocation).

use std::path::Path;

/// Parses and validates `data` as a run configuration; the result is dropped.
pub fn run(data: &[u8]) {
    if let Ok(text) = std::str::from_utf8(data)
        && let Ok(cfg) = mts3::config::RunConfig::from_toml(text, Path::new("fuzz/run.toml"))
    {
        // A config that validates can be written back out (what a run folder keeps).
        let _ = cfg.to_toml();
    }
}
