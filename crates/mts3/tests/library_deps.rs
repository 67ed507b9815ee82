//! The library apart from the program: `mts3` without its default `plots` feature depends on
//! none of the program's crates (argument parsing, progress bars, figures and image codecs), so
//! a user's build of the model does not compile them; the program itself is `mts3-cli`.

use std::process::Command;

#[test]
fn the_library_without_default_features_has_none_of_the_programs_dependencies() {
    let out = Command::new(env!("CARGO"))
        .args([
            "tree",
            "-p",
            "mts3",
            "--no-default-features",
            "-e",
            "normal",
            "--prefix",
            "none",
            "--offline",
            "--locked",
        ])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("cargo runs");
    assert!(
        out.status.success(),
        "cargo tree: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let tree = String::from_utf8_lossy(&out.stdout);
    let crates: Vec<&str> = tree
        .lines()
        .filter_map(|l| l.split_whitespace().next())
        .collect();
    assert!(crates.contains(&"mts3-ssm"), "{tree}");
    for program_only in [
        "clap",
        "indicatif",
        "plotters",
        "plotters-bitmap",
        "image",
        "png",
        "ab_glyph",
        "console",
    ] {
        assert!(
            !crates.contains(&program_only),
            "the library pulls in {program_only}:\n{tree}"
        );
    }
    // With the default features (the figures) the plotting crates are there: the test can
    // tell; the program's own crates never are, they belong to `mts3-cli`.
    let full = Command::new(env!("CARGO"))
        .args(["tree", "-p", "mts3", "-e", "normal", "--prefix", "none"])
        .args(["--offline", "--locked"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("cargo runs");
    let full = String::from_utf8_lossy(&full.stdout);
    assert!(full.lines().any(|l| l.starts_with("plotters ")), "{full}");
    assert!(!full.lines().any(|l| l.starts_with("clap ")), "{full}");
}
