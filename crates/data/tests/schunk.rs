//! The real Schunk arm data (skipped with a message where `MTS3_SCHUNK_DIR` is unset; required
//! in CI by `MTS3_REQUIRE_SCHUNK=1`).

use mts3_data::schunk::{SCHUNK_SEQ_LEN, load_schunk, load_schunk_split};
use std::path::PathBuf;

use mts3_data::{ChannelStats, schunk_dir, schunk_split_file};

/// For tests that need the Schunk data: the folder if `MTS3_SCHUNK_DIR` names an existing one;
/// otherwise prints why `test` is skipped and returns `None` — unless `MTS3_REQUIRE_SCHUNK` is
/// `1`, where a missing folder panics so that CI cannot silently skip.
fn schunk_dir_for_test(test: &str) -> Option<PathBuf> {
    let required = std::env::var("MTS3_REQUIRE_SCHUNK").is_ok_and(|v| v == "1");
    match schunk_dir(None) {
        Ok(p) => Some(p),
        Err(e) if required => {
            panic!("{test}: MTS3_REQUIRE_SCHUNK=1 but the Schunk data is unavailable: {e}")
        }
        Err(e) => {
            // Past the test harness's capture (which hides `eprintln!` of a passing test), so
            // that `cargo test` shows the skip.
            use std::io::Write;
            let _ = writeln!(std::io::stderr(), "SKIPPED {test}: {e}");
            None
        }
    }
}

#[test]
fn schunk_folder_loads_as_100_trajectories() {
    let Some(dir) = schunk_dir_for_test("schunk_folder_loads_as_100_trajectories") else {
        return;
    };
    let set = load_schunk(&dir).unwrap();
    assert_eq!(set.len(), 100);
    let meta = set.metadata();
    assert_eq!((meta.obs_dim(), meta.act_dim()), (12, 6));
    assert!((meta.rate_hz - 250.0).abs() < 1e-9);
    assert_eq!(meta.obs_channels[0].name, "angle_1");
    assert_eq!(meta.obs_channels[6].unit, "rad/s");
    let lens: Vec<usize> = set.trajectories().iter().map(|t| t.len()).collect();
    assert_eq!(*lens.iter().min().unwrap(), 234);
    assert_eq!(*lens.iter().max().unwrap(), 1088);
    assert_eq!(lens.iter().filter(|&&l| l >= 450).count(), 81);
    // Natural order, and the first row of measurement_1 as in the file.
    assert_eq!(set.trajectories()[1].id(), "measurement_2");
    let m1 = &set.trajectories()[0];
    assert_eq!(m1.id(), "measurement_1");
    assert_eq!(m1.len(), 937);
    assert_eq!(m1.states()[..2], [1.0572, -1.0014]);
    assert_eq!(m1.actions()[..2], [3.9644, 0.52411]);
}

#[test]
fn schunk_split_gives_the_documented_windows() {
    let Some(dir) = schunk_dir_for_test("schunk_split_gives_the_documented_windows") else {
        return;
    };
    let s = load_schunk_split(&dir, schunk_split_file(&dir)).unwrap();
    let n = |d: &mts3_data::Dataset| d.n_sequences();
    assert_eq!(
        (n(&s.raw.train), n(&s.raw.validation), n(&s.raw.test)),
        (291, 31, 79)
    );
    for d in [&s.raw.train, &s.raw.validation, &s.raw.test] {
        assert_eq!(
            (d.seq_len(), d.obs_dim(), d.act_dim()),
            (SCHUNK_SEQ_LEN, 6, 6)
        );
        assert_eq!(d.obs_channels()[5].name, "angle_6");
        // Targets are the next angles: obs at step t+1 equals target at step t.
        let (o, t) = (d.sequence_obs(0), d.sequence_targets(0));
        assert_eq!(o[6..12], t[..6]);
    }
    // Normalization statistics are those of the training trajectories' rows: re-fit on the
    // normalized training trajectories' windows is not the reference (windows overlap), so
    // check the statistics directly against a recomputation from the folder.
    let set = load_schunk(&dir)
        .unwrap()
        .select_channels(&[0, 1, 2, 3, 4, 5], &[0, 1, 2, 3, 4, 5])
        .unwrap();
    let train_ids: Vec<usize> = mts3_data::SchunkSplitFile::read(schunk_split_file(&dir))
        .unwrap()
        .train
        .iter()
        .map(|m| set.position(&format!("measurement_{m}")).unwrap())
        .collect();
    let rows: Vec<f32> = train_ids
        .iter()
        .flat_map(|&i| set.trajectories()[i].states().to_vec())
        .collect();
    let reference = ChannelStats::fit(&rows, 6).unwrap();
    assert_eq!(s.normalizer.obs, reference);
    assert_eq!(s.normalizer.targets, reference);
    // Normalized = (raw − mean) / std.
    let (r, z) = (s.raw.test.obs()[3], s.normalized.test.obs()[3]);
    assert!((z - (r - reference.mean[3]) / reference.std[3]).abs() < 1e-6);
}
