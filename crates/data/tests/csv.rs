//! CSV trajectory folders: column selection, and a typed error naming file and line for every
//! kind of bad input.

use std::path::{Path, PathBuf};

use mts3_data::{Channel, CsvLayout, DataError, load_csv_folder};

/// A fresh folder with trajectories `(name, states rows, inputs rows, times rows)`.
fn folder(tag: &str, trajs: &[(&str, &str, &str, &str)]) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("mts3-data-csv-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    for (name, s, i, t) in trajs {
        let d = dir.join(name);
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join("trajectory.csv"), s).unwrap();
        std::fs::write(d.join("input.csv"), i).unwrap();
        std::fs::write(d.join("time.csv"), t).unwrap();
    }
    dir
}

const S: &str = "1,2,3\n4,5,6\n7,8,9\n";
const I: &str = "0.5\n-0.5\n";
const T: &str = "0\n0.01\n0.02\n";

fn err(dir: &Path) -> String {
    load_csv_folder(dir, &CsvLayout::default())
        .unwrap_err()
        .to_string()
}

#[test]
fn good_folder_with_column_selection() {
    let dir = folder("good", &[("run_10", S, I, T), ("run_2", S, "1\n2\n3\n", T)]);
    let set = load_csv_folder(&dir, &CsvLayout::default()).unwrap();
    assert_eq!(set.len(), 2);
    assert_eq!(set.trajectories()[0].id(), "run_2");
    // An inputs file with as many rows as states drops its last row.
    assert_eq!(set.trajectories()[0].actions(), [1.0, 2.0]);
    assert!((set.metadata().rate_hz - 100.0).abs() < 1e-3);
    match mts3_data::load_path(&dir, &CsvLayout::default(), None).unwrap() {
        mts3_data::Loaded::Trajectories(t) => assert_eq!(t, set),
        other => panic!("a folder must load as trajectories, got {other:?}"),
    }
    let layout = CsvLayout {
        state_columns: Some(vec![2, 0]),
        state_channels: Some(vec![
            Channel::new("a", "m"),
            Channel::new("b", "m"),
            Channel::new("c", "rad"),
        ]),
        ..CsvLayout::default()
    };
    let sel = load_csv_folder(&dir, &layout).unwrap();
    assert_eq!(
        sel.trajectories()[1].states(),
        [3.0, 1.0, 6.0, 4.0, 9.0, 7.0]
    );
    assert_eq!(sel.metadata().obs_channels[0], Channel::new("c", "rad"));
    let d = sel.windows(2, 1).unwrap();
    assert_eq!(d.sequence_targets(0), [6.0, 4.0, 9.0, 7.0]);
    let bad = CsvLayout {
        state_columns: Some(vec![3]),
        ..CsvLayout::default()
    };
    let e = load_csv_folder(&dir, &bad).unwrap_err();
    assert!(matches!(e, DataError::InvalidParam { .. }), "{e}");
}

#[test]
fn ragged_row_names_file_and_line() {
    let dir = folder("ragged", &[("m1", "1,2,3\n4,5\n7,8,9\n", I, T)]);
    let e = err(&dir);
    assert!(
        e.contains("m1/trajectory.csv:2") && e.contains("2 fields, expected 3"),
        "{e}"
    );
}

#[test]
fn wrong_column_count_across_trajectories() {
    let dir = folder("cols", &[("m1", S, I, T), ("m2", "1,2\n3,4\n5,6\n", I, T)]);
    let e = err(&dir);
    assert!(
        e.contains("m2/trajectory.csv") && e.contains("2 columns") && e.contains("has 3"),
        "{e}"
    );
}

#[test]
fn nan_and_garbage_name_line_and_column() {
    let dir = folder("nan", &[("m1", "1,2,3\n4,NaN,6\n7,8,9\n", I, T)]);
    let e = err(&dir);
    assert!(
        e.contains("line 2, column 2") && e.contains("m1/trajectory.csv"),
        "{e}"
    );
    let dir = folder("inf", &[("m1", S, "0.5\ninf\n", T)]);
    assert!(err(&dir).contains("input.csv") && err(&dir).contains("line 2, column 1"));
    let dir = folder("garbage", &[("m1", S, I, "0\n0.01\nabc\n")]);
    let e = err(&dir);
    assert!(
        e.contains("time.csv:3") && e.contains("`abc` is not a number"),
        "{e}"
    );
}

#[test]
fn mismatched_lengths_and_missing_files() {
    let dir = folder("len", &[("m1", S, "0.5\n", T)]);
    let e = load_csv_folder(&dir, &CsvLayout::default()).unwrap_err();
    assert!(
        matches!(
            e,
            DataError::LengthMismatch {
                obs: 3,
                act: 1,
                expected: 2,
                ..
            }
        ),
        "{e}"
    );
    let dir = folder("tlen", &[("m1", S, I, "0\n0.01\n")]);
    assert!(matches!(
        load_csv_folder(&dir, &CsvLayout::default()),
        Err(DataError::LengthMismatch { .. })
    ));
    let dir = folder("missing", &[("m1", S, I, T)]);
    std::fs::remove_file(dir.join("m1/input.csv")).unwrap();
    let e = load_csv_folder(&dir, &CsvLayout::default()).unwrap_err();
    assert!(
        matches!(e, DataError::Io { .. }) && e.to_string().contains("m1/input.csv"),
        "{e}"
    );
    let e = load_csv_folder(dir.join("nope"), &CsvLayout::default()).unwrap_err();
    assert!(matches!(e, DataError::Io { .. }), "{e}");
    let dir = folder("empty", &[]);
    std::fs::create_dir_all(&dir).unwrap();
    assert!(matches!(
        load_csv_folder(&dir, &CsvLayout::default()),
        Err(DataError::Empty { .. })
    ));
    let dir = folder("emptyfile", &[("m1", "", I, T)]);
    assert!(matches!(
        load_csv_folder(&dir, &CsvLayout::default()),
        Err(DataError::Empty { .. })
    ));
}

#[test]
fn non_uniform_time_and_too_short_windows() {
    let dir = folder("jitter", &[("m1", S, I, "0\n0.01\n0.03\n")]);
    assert!(err(&dir).contains("non-uniform"));
    let dir = folder("short", &[("m1", S, I, T)]);
    let set = load_csv_folder(&dir, &CsvLayout::default()).unwrap();
    let e = set.windows(5, 1).unwrap_err();
    assert!(
        matches!(
            e,
            DataError::TooShort {
                len: 3,
                required: 6,
                ..
            }
        ),
        "{e}"
    );
    let no_time = CsvLayout {
        time_file: None,
        ..CsvLayout::default()
    };
    assert!(matches!(
        load_csv_folder(&dir, &no_time),
        Err(DataError::InvalidParam { .. })
    ));
    let with_rate = CsvLayout {
        rate_hz: Some(50.0),
        ..no_time
    };
    assert_eq!(
        load_csv_folder(&dir, &with_rate)
            .unwrap()
            .metadata()
            .rate_hz,
        50.0
    );
}
