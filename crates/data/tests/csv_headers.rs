//! Channel names from the headers of a CSV trajectory folder: names and units, the column
//! selection, and headers that disagree or repeat a name.

use std::path::PathBuf;

use mts3_data::{Channel, CsvLayout, load_csv_folder};

/// A fresh folder with trajectories `(name, states file, inputs file)`, 10 Hz time files.
fn folder(tag: &str, trajs: &[(&str, &str, &str)]) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("mts3-data-hdr-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    for (name, s, i) in trajs {
        let d = dir.join(name);
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join("trajectory.csv"), s).unwrap();
        std::fs::write(d.join("input.csv"), i).unwrap();
        std::fs::write(d.join("time.csv"), "t\n0\n0.1\n0.2\n").unwrap();
    }
    dir
}

const S: &str = "shoulder [deg], elbow [deg],,grip force [N]\n1,2,3,4\n5,6,7,8\n9,10,11,12\n";
const I: &str = "torque\n0.5\n-0.5\n";

fn headed() -> CsvLayout {
    CsvLayout {
        has_headers: true,
        ..CsvLayout::default()
    }
}

#[test]
fn headers_name_the_channels_with_their_units() {
    let dir = folder("names", &[("a", S, I), ("b", S, I)]);
    let set = load_csv_folder(&dir, &headed()).unwrap();
    let m = set.metadata();
    assert_eq!(
        m.obs_channels,
        [
            Channel::new("shoulder", "deg"),
            Channel::new("elbow", "deg"),
            Channel::new("state_2", ""),
            Channel::new("grip force", "N"),
        ]
    );
    assert_eq!(m.act_channels, [Channel::new("torque", "")]);
    assert!((m.rate_hz - 10.0).abs() < 1e-3);
    // The selection keeps the names of the kept columns, in its order.
    let sel = CsvLayout {
        state_columns: Some(vec![3, 0]),
        ..headed()
    };
    let set = load_csv_folder(&dir, &sel).unwrap();
    assert_eq!(
        set.metadata().obs_channels,
        [
            Channel::new("grip force", "N"),
            Channel::new("shoulder", "deg")
        ]
    );
    // Given names win over the header's.
    let given = CsvLayout {
        state_channels: Some(Channel::numbered("q", 4, "rad")),
        ..headed()
    };
    let set = load_csv_folder(&dir, &given).unwrap();
    assert_eq!(set.metadata().obs_channels[0], Channel::new("q_0", "rad"));
    // Without headers, the numbered names as before.
    let plain = folder(
        "plain",
        &[
            ("a", "1,2\n3,4\n5,6\n", "0\n1\n"),
            ("b", "1,2\n3,4\n5,6\n", "0\n1\n"),
        ],
    );
    std::fs::write(plain.join("a/time.csv"), "0\n0.1\n0.2\n").unwrap();
    std::fs::write(plain.join("b/time.csv"), "0\n0.1\n0.2\n").unwrap();
    let set = load_csv_folder(&plain, &CsvLayout::default()).unwrap();
    assert_eq!(
        set.metadata().obs_channels,
        Channel::numbered("state", 2, "")
    );
}

#[test]
fn a_header_unlike_the_first_trajectorys_is_refused_with_its_file() {
    let other = "shoulder [deg],elbow [deg],wrist,grip force [N]\n1,2,3,4\n5,6,7,8\n9,10,11,12\n";
    let dir = folder("differ", &[("a", S, I), ("b", other, I)]);
    let e = load_csv_folder(&dir, &headed()).unwrap_err().to_string();
    assert!(e.contains("b/trajectory.csv"), "{e}");
    assert!(e.contains("trajectory.csv:1:"), "{e}");
    assert!(e.contains("differs from the first trajectory's (a)"), "{e}");
}

#[test]
fn a_repeated_name_is_refused_unless_the_selection_keeps_one() {
    let twice = "x,y,x\n1,2,3\n4,5,6\n7,8,9\n";
    let dir = folder("twice", &[("a", twice, I)]);
    let e = load_csv_folder(&dir, &headed()).unwrap_err().to_string();
    assert!(e.contains("a/trajectory.csv"), "{e}");
    assert!(e.contains("two columns `x`"), "{e}");
    assert!(e.contains("state_columns"), "{e}");
    let one = CsvLayout {
        state_columns: Some(vec![0, 1]),
        ..headed()
    };
    let set = load_csv_folder(&dir, &one).unwrap();
    assert_eq!(set.metadata().obs_channels[0].name, "x");
}

#[test]
fn a_header_of_another_width_than_the_rows_is_refused() {
    let dir = folder("width", &[("a", "x,y\n1,2,3\n4,5,6\n7,8,9\n", I)]);
    let e = load_csv_folder(&dir, &headed()).unwrap_err().to_string();
    assert!(e.contains("trajectory.csv:1:"), "{e}");
    assert!(e.contains("the header has 2 columns, the rows 3"), "{e}");
}
