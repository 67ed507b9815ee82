//! The `config` and `csv_folder` fuzz targets on stable Rust: every file of
//! their committed corpus (`fuzz/corpus/{config,csv_folder}/`), then a bounded run of seeded
//! mutations of it (byte flips, insertions, deletions, splices and the sizes that used to
//! crash), through exactly the bodies `cargo fuzz run` runs (`fuzz/harness/*.rs`). A panic, an
//! abort or an unbounded allocation fails the test; `Ok` and typed errors pass.
//!
//! `MTS3_FUZZ_CASES` sets the number of mutations per target (default 300, about a second).

use std::path::{Path, PathBuf};

/// SplitMix64: a seeded stream of mutations, the same on every machine (no dependency needed).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in `lo..hi` (`hi > lo`).
    fn below(&mut self, lo: usize, hi: usize) -> usize {
        lo + (self.next() % (hi - lo) as u64) as usize
    }
}

#[path = "../../../fuzz/harness/config.rs"]
mod config;
#[path = "../../../fuzz/harness/csv_folder.rs"]
mod csv_folder;

fn corpus(target: &str) -> Vec<Vec<u8>> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../fuzz/corpus")
        .join(target);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    assert!(!files.is_empty(), "{}: empty corpus", dir.display());
    files.iter().map(|f| std::fs::read(f).unwrap()).collect()
}

/// Pieces that once crashed or that loaders must treat with care.
const TOKENS: &[&[u8]] = &[
    b"strides = [0]",
    b"latent = 100000",
    b"latent = 9223372036854775807",
    b"encoder_hidden = 100000000",
    b"trajectories = 100000000",
    b"context_windows = 0",
    b"time_budget_s = -1.0",
    b"nan",
    b"inf",
    b"1e39",
    b"-0",
    b"\n[model]\n",
    b"\n[train]\n",
    b",",
    b"\n",
    b"\"",
    b"\xff",
];

fn mutate(rng: &mut Rng, seeds: &[Vec<u8>]) -> Vec<u8> {
    let mut v = seeds[rng.below(0, seeds.len())].clone();
    for _ in 0..rng.below(1, 6) {
        let at = rng.below(0, v.len() + 1);
        match rng.below(0, 5) {
            0 if !v.is_empty() => {
                let i = at.min(v.len() - 1);
                v[i] ^= 1u8 << rng.below(0, 8);
            }
            1 => v.insert(at, rng.next() as u8),
            2 if at < v.len() => {
                let end = (at + rng.below(1, 8)).min(v.len());
                v.drain(at..end);
            }
            3 => {
                let t = TOKENS[rng.below(0, TOKENS.len())];
                v.splice(at..at, t.iter().copied());
            }
            _ => {
                let other = &seeds[rng.below(0, seeds.len())];
                let from = rng.below(0, other.len() + 1);
                v.splice(at..at, other[from..].iter().copied());
            }
        }
    }
    v
}

fn cases() -> usize {
    std::env::var("MTS3_FUZZ_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(300)
}

fn replay(target: &str, run: fn(&[u8])) {
    let seeds = corpus(target);
    for s in &seeds {
        run(s);
    }
    let mut rng = Rng(15);
    for _ in 0..cases() {
        run(&mutate(&mut rng, &seeds));
    }
}

#[test]
fn config_target_replays_its_corpus_and_mutations() {
    replay("config", config::run);
}

#[test]
fn csv_folder_target_replays_its_corpus_and_mutations() {
    replay("csv_folder", csv_folder::run);
}
