//! Splits the user chooses: sizes as fractions, ratios or counts (with an empty test part), split
//! files of folder names or numbers, and the stray subfolders a CSV folder skips.

use std::path::{Path, PathBuf};

use mts3_data::{
    CsvLayout, PartSize, SplitFile, SplitFractions, load_csv_folder, skipped_subfolders,
    skipped_warning, split_indices, split_sizes,
};

#[test]
fn sizes_are_fractions_ratios_or_counts() {
    assert_eq!("1/12".parse(), Ok(PartSize::Ratio(1, 12)));
    assert_eq!("0.15".parse(), Ok(PartSize::Fraction(0.15)));
    assert_eq!("3".parse(), Ok(PartSize::Count(3)));
    assert!("a third".parse::<PartSize>().is_err());
    assert_eq!(PartSize::Ratio(1, 12).count(24), 2);
    assert_eq!(PartSize::Count(3).count(24), 3);
    // A nonzero share never rounds to an empty part; zero is empty.
    assert_eq!(PartSize::Fraction(0.15).count(3), 1);
    assert_eq!(PartSize::Fraction(0.0).count(30), 0);
    assert!(PartSize::Fraction(1.0).problem().is_some());
    assert!(PartSize::Ratio(12, 12).problem().is_some());
    assert!(PartSize::Ratio(1, 0).problem().is_some());
}

#[test]
fn sizes_read_and_write_as_written() {
    #[derive(serde::Serialize, serde::Deserialize, Debug, PartialEq)]
    struct K {
        v: PartSize,
    }
    for (json, size) in [
        (r#"{"v":0.15}"#, PartSize::Fraction(0.15)),
        (r#"{"v":3}"#, PartSize::Count(3)),
        (r#"{"v":"1/12"}"#, PartSize::Ratio(1, 12)),
    ] {
        let k: K = serde_json::from_str(json).unwrap();
        assert_eq!(k.v, size);
        assert_eq!(serde_json::to_string(&k).unwrap(), json);
    }
    assert!(serde_json::from_str::<K>(r#"{"v":-1}"#).is_err());
}

#[test]
fn seeded_sizes_agree_with_fractions_and_allow_no_test_part() {
    let f = SplitFractions {
        validation: 0.15,
        test: 0.15,
    };
    let old = split_indices(40, f, 3).unwrap();
    let new = split_sizes(40, PartSize::Fraction(0.15), PartSize::Fraction(0.15), 3).unwrap();
    assert_eq!(old, new, "a fraction splits as before");
    let s = split_sizes(12, PartSize::Ratio(1, 12), PartSize::Count(0), 0).unwrap();
    assert_eq!(
        (s.train.len(), s.validation.len(), s.test.len()),
        (11, 1, 0)
    );
    let e = split_sizes(3, PartSize::Count(2), PartSize::Count(1), 0).unwrap_err();
    assert!(e.to_string().contains("leave none for training"), "{e}");
}

#[test]
fn the_empty_part_message_prints_fractions_as_written() {
    let f = SplitFractions {
        validation: 1.0 / 12.0,
        test: 0.2,
    };
    let e = split_indices(3, f, 0).unwrap_err().to_string();
    assert!(e.contains("validation 0.0833, test 0.2"), "{e}");
    assert!(!e.contains("SplitFractions"), "no debug struct: {e}");
}

fn file(json: &str) -> SplitFile {
    serde_json::from_str(json).unwrap()
}

#[test]
fn split_files_name_folders_by_name_or_number() {
    let ids = ["measurement_1", "measurement_2", "measurement_10", "extra"];
    let p = Path::new("split.json");
    let (s, unlisted) = file(r#"{"train": [1, "measurement_10"], "validation": [2]}"#)
        .positions(p, &ids, "logs")
        .unwrap();
    assert_eq!(
        (s.train, s.validation, s.test),
        (vec![0, 2], vec![1], vec![])
    );
    assert_eq!(unlisted, [3]);

    let e = file(r#"{"train": [1], "validation": ["measurement_7"], "test": []}"#)
        .positions(p, &ids, "logs")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("split.json") && e.contains("`validation`") && e.contains("measurement_7"),
        "{e}"
    );
    let e = file(r#"{"train": [1, 2], "validation": [], "test": ["measurement_2"]}"#)
        .positions(p, &ids, "logs")
        .unwrap_err()
        .to_string();
    assert!(e.contains("both `train` and `test`"), "{e}");
    let e = file(r#"{"train": [1, 1], "validation": []}"#)
        .positions(p, &ids, "logs")
        .unwrap_err()
        .to_string();
    assert!(e.contains("listed twice"), "{e}");
}

/// The shape of `shared/data/schunk-split.json`: free text and measurement numbers per part.
#[test]
fn the_schunk_split_file_reads_as_a_plain_split_file() {
    let dir = fresh("schunk-shape");
    let path = dir.join("schunk-split.json");
    std::fs::write(
        &path,
        r#"{"about": "measurement numbers per split", "train": [1, 2, 3, 4, 5, 6, 7],
            "validation": [8], "test": [9, 10]}"#,
    )
    .unwrap();
    let f = SplitFile::read(&path).unwrap();
    let ids: Vec<String> = (1..=10).map(|n| format!("measurement_{n}")).collect();
    let (s, unlisted) = f.positions(&path, &ids, "schunk-arm").unwrap();
    assert_eq!(s.validation, [7]);
    assert_eq!(s.test, [8, 9]);
    assert!(unlisted.is_empty());
    let _ = std::fs::remove_dir_all(&dir);
}

fn fresh(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("mts3-data-splits-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn stray_subfolders_are_skipped_and_named() {
    let root = fresh("stray");
    for name in ["run_1", "run_2"] {
        let d = root.join(name);
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join("trajectory.csv"), "1,2\n3,4\n5,6\n").unwrap();
        std::fs::write(d.join("input.csv"), "0\n1\n").unwrap();
    }
    for stray in ["plots", "notes"] {
        std::fs::create_dir_all(root.join(stray)).unwrap();
        std::fs::write(root.join(stray).join("fig.png"), "x").unwrap();
    }
    let layout = CsvLayout {
        time_file: None,
        rate_hz: Some(10.0),
        ..CsvLayout::default()
    };
    let set = load_csv_folder(&root, &layout).unwrap();
    assert_eq!(set.len(), 2);
    let skipped = skipped_subfolders(&root, &layout).unwrap();
    assert_eq!(skipped, ["notes", "plots"]);
    assert_eq!(
        skipped_warning(&skipped, "trajectory.csv").unwrap(),
        "skipped 2 subfolders without trajectory.csv: notes, plots"
    );
    // A folder of nothing but stray subfolders is still refused, naming them.
    let only = fresh("only-stray");
    std::fs::create_dir_all(only.join("plots")).unwrap();
    let e = load_csv_folder(&only, &layout).unwrap_err().to_string();
    assert!(
        e.contains("no subfolder holds trajectory.csv") && e.contains("plots"),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(&root);
    let _ = std::fs::remove_dir_all(&only);
}
