//! What a CSV trajectory folder's entries are, said as they are: symbolic links to trajectory
//! folders are followed, and a states file that is a folder, a FIFO, a link to nothing or a loop
//! of links is named as such (not "missing file", not skipped).

#![cfg(unix)]

use std::os::unix::fs::symlink;
use std::path::{Path, PathBuf};

use mts3_data::{CsvLayout, load_csv_folder};

const S: &str = "1,2,3\n4,5,6\n7,8,9\n";
const I: &str = "0.5\n-0.5\n";
const T: &str = "0\n0.01\n0.02\n";

fn fresh(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("mts3-data-files-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn trajectory(d: &Path) {
    std::fs::create_dir_all(d).unwrap();
    std::fs::write(d.join("trajectory.csv"), S).unwrap();
    std::fs::write(d.join("input.csv"), I).unwrap();
    std::fs::write(d.join("time.csv"), T).unwrap();
}

fn err(dir: &Path) -> String {
    load_csv_folder(dir, &CsvLayout::default())
        .unwrap_err()
        .to_string()
}

#[test]
fn symlinked_trajectory_folders_are_read() {
    let root = fresh("links");
    let real = root.join("elsewhere");
    trajectory(&real.join("run_1"));
    trajectory(&real.join("run_2"));
    let data = root.join("data");
    std::fs::create_dir_all(&data).unwrap();
    symlink(real.join("run_1"), data.join("run_1")).unwrap();
    symlink(real.join("run_2"), data.join("run_2")).unwrap();
    let set = load_csv_folder(&data, &CsvLayout::default()).unwrap();
    assert_eq!(set.len(), 2, "every linked trajectory is read");
    let ids: Vec<&str> = set.trajectories().iter().map(|t| t.id()).collect();
    assert_eq!(ids, ["run_1", "run_2"]);

    // A link that leads nowhere is named.
    symlink(root.join("gone"), data.join("run_3")).unwrap();
    let e = err(&data);
    assert!(e.contains("run_3") && e.contains("symbolic link"), "{e}");
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn a_states_file_that_is_no_regular_file_is_named_for_what_it_is() {
    let root = fresh("kinds");
    let t = root.join("m_1");
    trajectory(&t);
    let states = t.join("trajectory.csv");

    std::fs::remove_file(&states).unwrap();
    std::fs::create_dir_all(&states).unwrap();
    let e = err(&root);
    assert!(
        e.contains("trajectory.csv") && e.contains("is a folder"),
        "{e}"
    );

    std::fs::remove_dir(&states).unwrap();
    let made = std::process::Command::new("mkfifo")
        .arg(&states)
        .status()
        .unwrap();
    assert!(made.success());
    let e = err(&root);
    assert!(e.contains("trajectory.csv") && e.contains("FIFO"), "{e}");

    std::fs::remove_file(&states).unwrap();
    symlink(&states, &states).unwrap();
    let e = err(&root);
    assert!(
        e.contains("trajectory.csv") && !e.contains("missing file"),
        "a loop of links is not a missing file: {e}"
    );

    std::fs::remove_file(&states).unwrap();
    symlink(root.join("nowhere.csv"), &states).unwrap();
    let e = err(&root);
    assert!(e.contains("symbolic link to nothing"), "{e}");

    std::fs::remove_file(&states).unwrap();
    let e = err(&root);
    assert!(
        e.contains("trajectory.csv") && e.contains("missing file"),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(&root);
}
