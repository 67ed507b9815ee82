//! The `csv_folder` fuzz target's body, shared with its stable replay test
//! (`crates/mts3/tests/fuzz_replay.rs`): arbitrary bytes as one trajectory's `trajectory.csv`
//! (and, after the first `0xFF` byte, its `input.csv`) in a temporary folder, through the real
//! CSV folder loader. It must return `Ok` or a typed error naming the file, never panic.

use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};

use mts3::data::{CsvLayout, load_csv_folder};

/// A folder of this process (one per call on threads, reused by a fuzzing loop).
fn folder() -> PathBuf {
    static NEXT: AtomicUsize = AtomicUsize::new(0);
    std::env::temp_dir().join(format!(
        "mts3-fuzz-csv-{}-{}",
        std::process::id(),
        NEXT.fetch_add(1, Ordering::Relaxed)
    ))
}

/// Loads `data` as a one-trajectory CSV folder; the result is dropped.
pub fn run(data: &[u8]) {
    let dir = folder();
    let traj = dir.join("t0");
    if std::fs::create_dir_all(&traj).is_err() {
        return;
    }
    let (states, inputs) = match data.iter().position(|&b| b == 0xFF) {
        Some(i) => (&data[..i], Some(&data[i + 1..])),
        None => (data, None),
    };
    let written = std::fs::write(traj.join("trajectory.csv"), states).is_ok()
        && inputs.is_none_or(|i| std::fs::write(traj.join("input.csv"), i).is_ok());
    if written {
        let layout = CsvLayout {
            inputs_file: inputs.map(|_| "input.csv".to_string()),
            time_file: None,
            rate_hz: Some(100.0),
            ..CsvLayout::default()
        };
        let _ = load_csv_folder(&dir, &layout);
    }
    let _ = std::fs::remove_dir_all(&dir);
}
