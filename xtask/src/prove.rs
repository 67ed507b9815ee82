//! `cargo xtask prove`: the project's proofs with many more proptest cases than `cargo test`
//! runs — the belief algebra's property tests, the model-level proofs (Kalman
//! equivalence at H = 1, the slow filter's permutation invariance and its one-observation RKN
//! update) and the streaming filter against the batch path.
//!
//! Every proptest of these suites reads its case count from `PROPTEST_CASES` (their default in
//! `cargo test` is small); a failure is persisted beside its test file
//! (`<file>.proptest-regressions`) and replayed first on the next run.

use std::time::Instant;

use xshell::{Shell, cmd};

/// One suite: what it proves, and the `cargo test` arguments that run it.
struct Suite {
    what: &'static str,
    args: &'static [&'static str],
}

const SUITES: &[Suite] = &[
    Suite {
        what: "belief algebra: property tests against dense references, finite differences",
        args: &["-p", "mts3-belief", "--tests"],
    },
    Suite {
        what: "model: Kalman equivalence at H = 1 and of the one-level model",
        args: &["-p", "mts3-ssm", "--test", "integration", "kalman_h1::"],
    },
    Suite {
        what: "slow filter: permutation invariance, one observation = one RKN update",
        args: &[
            "-p",
            "mts3-ssm",
            "--test",
            "integration",
            "slow_filter_proofs::",
        ],
    },
    Suite {
        what: "streaming filter = batch path",
        args: &["-p", "mts3-ssm", "--test", "streaming"],
    },
];

/// Default case count: enough to find rare corners in a few minutes on two cores.
pub(crate) const DEFAULT_CASES: u32 = 1024;

/// Runs every suite with `cases` proptest cases in `profile`, then prints one line per suite;
/// fails if any suite failed (all run regardless).
pub(crate) fn run(sh: &Shell, cases: u32, profile: &str) -> Result<(), Box<dyn std::error::Error>> {
    let cases = cases.to_string();
    // `test` is the profile a plain `cargo test` uses: no flag, so that its build is reused
    // (`--profile dev` names another profile and rebuilds every dependency).
    let profile_args: Vec<&str> = if profile == "test" {
        Vec::new()
    } else {
        vec!["--profile", profile]
    };
    let mut results = Vec::new();
    for s in SUITES {
        eprintln!("==> {} (PROPTEST_CASES={cases}, profile {profile})", s.what);
        let (args, profile_args) = (s.args, &profile_args);
        let start = Instant::now();
        let ok = cmd!(sh, "cargo test {profile_args...} {args...}")
            .env("PROPTEST_CASES", &cases)
            .run()
            .is_ok();
        results.push((s.what, ok, start.elapsed().as_secs_f64()));
    }
    println!("\ncargo xtask prove: {cases} cases per property, profile {profile}");
    for (what, ok, secs) in &results {
        println!(
            "  {}  {what} ({secs:.0} s)",
            if *ok { "ok    " } else { "FAILED" }
        );
    }
    let failed = results.iter().filter(|r| !r.1).count();
    if failed > 0 {
        return Err(format!("{failed} of {} proof suites failed", results.len()).into());
    }
    Ok(())
}
