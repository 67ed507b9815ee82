//! `cargo xtask test`: the workspace's tests; with `--slow`, the slow tests that `cargo test`
//! skips. Each of those is `#[ignore = "… cargo xtask test --slow …"]` and listed in [`SLOW`]
//! (the tidy test `ignored_tests_name_the_command_that_runs_them` keeps the two in step).

use xshell::{Shell, cmd};

/// A test that is `#[ignore]`d because it is slow.
pub(crate) struct SlowTest {
    pub(crate) package: &'static str,
    /// Integration-test target (the file name under `tests/`).
    pub(crate) target: &'static str,
    /// The test function's name.
    pub(crate) name: &'static str,
}

pub(crate) const SLOW: &[SlowTest] = &[
    SlowTest {
        package: "mts3-ssm",
        target: "two_levels",
        name: "margin_holds_across_seeds",
    },
    SlowTest {
        package: "mts3-baselines",
        target: "transformers",
        name: "paper_width_batch_timing",
    },
];

/// `cargo test --workspace`, or with `slow` each test of [`SLOW`] (all run; fails if any failed).
pub(crate) fn run(
    sh: &Shell,
    slow: bool,
    profile: Option<&str>,
) -> Result<(), Box<dyn std::error::Error>> {
    let profile: Vec<String> = profile
        .map(|p| vec!["--profile".into(), p.into()])
        .unwrap_or_default();
    if !slow {
        cmd!(sh, "cargo test --workspace {profile...}").run()?;
        return Ok(());
    }
    let mut failed = Vec::new();
    for t in SLOW {
        let (package, target, name) = (t.package, t.target, t.name);
        let profile_args = &profile;
        eprintln!("==> slow test {package} {target}::{name}");
        let run = cmd!(
            sh,
            "cargo test {profile_args...} -p {package} --test {target} -- --ignored --exact {name}"
        )
        .run();
        if run.is_err() {
            failed.push(format!("{package} {target}::{name}"));
        }
    }
    if !failed.is_empty() {
        return Err(format!("slow tests failed: {}", failed.join(", ")).into());
    }
    println!("cargo xtask test --slow: {} slow tests passed", SLOW.len());
    Ok(())
}
