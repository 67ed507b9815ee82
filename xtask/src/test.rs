//! `cargo xtask test`: the workspace's tests; with `--slow`, the slow tests that `cargo test`
//! skips. Each of those is `#[ignore = "… cargo xtask test --slow …"]` and listed in [`SLOW`]
//! (the tidy test `ignored_tests_name_the_command_that_runs_them` keeps the two in step).

use xshell::{Shell, cmd};

/// A test that is `#[ignore]`d because it is slow.
pub(crate) struct SlowTest {
    pub(crate) package: &'static str,
    /// The package's integration-test binary (`[[test]] name`).
    pub(crate) binary: &'static str,
    /// The test's file under `tests/` (without `.rs`), its module in that binary.
    pub(crate) target: &'static str,
    /// The test function's name.
    pub(crate) name: &'static str,
}

pub(crate) const SLOW: &[SlowTest] = &[SlowTest {
    package: "mts3-ssm",
    binary: "integration",
    target: "two_levels",
    name: "margin_holds_across_seeds",
}];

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
        let (package, binary, name) = (t.package, t.binary, format!("{}::{}", t.target, t.name));
        let profile_args = &profile;
        eprintln!("==> slow test {package} {name}");
        let run = cmd!(
            sh,
            "cargo test {profile_args...} -p {package} --test {binary} -- --ignored --exact {name}"
        )
        .run();
        if run.is_err() {
            failed.push(format!("{package} {name}"));
        }
    }
    if !failed.is_empty() {
        return Err(format!("slow tests failed: {}", failed.join(", ")).into());
    }
    println!("cargo xtask test --slow: {} slow tests passed", SLOW.len());
    Ok(())
}
