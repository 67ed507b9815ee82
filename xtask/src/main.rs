//! The project's task runner: `cargo xtask <command>` (see `cargo xtask --help`).
//!
//! It drives the workspace's crates and tools; it holds no model code of its own.

use std::path::{Path, PathBuf};

use xshell::{Shell, cmd};

mod data;
mod perf;
mod plot;
mod prove;
mod test;
#[cfg(test)]
mod tidy;

mod flags {
    use std::path::PathBuf;

    xflags::xflags! {
        /// Project tasks for mts3-rs.
        cmd xtask {
            /// Run what CI runs, `.ci/run`: formatting, clippy with warnings denied, the docs,
            /// the feature combinations, the test suite (which includes the tidy checks of
            /// xtask/src/tidy.rs) and the Python package's suite.
            cmd ci {}
            /// Run the proofs with many proptest cases: the belief algebra's property tests,
            /// the model-level proofs (Kalman equivalence at H = 1, the slow filter's
            /// permutation invariance and one-observation RKN update) and streaming = batch;
            /// prints a summary. `cargo test` runs the same proofs with 16 cases.
            cmd prove {
                /// Proptest cases per property (default 1024), passed as PROPTEST_CASES.
                optional --cases cases: u32
                /// Cargo profile to build them in (default `release`; `test` reuses the build of
                /// a plain `cargo test`).
                optional --profile profile: String
            }
            /// Run the workspace's tests (`cargo test --workspace`); with `--slow`, only the slow
            /// tests that `cargo test` skips (`#[ignore]`d naming this command).
            cmd test {
                /// Run the slow ignored tests (listed in xtask/src/test.rs).
                optional --slow
                /// Cargo profile to build the tests in (default: cargo's, `dev`).
                optional --profile profile: String
            }
            /// Run the criterion benchmarks (`crates/bench`, every crate's in one package).
            cmd bench {
                /// Only this benchmark target, e.g. `belief` or `training` (default: all of
                /// them; the names are the `[[bench]]`s of crates/bench/Cargo.toml).
                optional --bench bench: String
                /// Criterion filter: only benchmarks whose name contains this.
                optional filter: String
            }
            /// Print criterion results (median, GFLOP/s, fraction of the f32 matmul peak) as the
            /// markdown table of docs/PERFORMANCE.md.
            cmd perf-table {
                /// Only benchmarks whose id starts with this, e.g. `belief/`.
                optional prefix: String
                /// Cargo target directory holding `criterion/` (default: $CARGO_TARGET_DIR or target).
                optional --target-dir target_dir: PathBuf
            }
            /// Run the paper's experiments on every built-in dataset (the simulators, and the
            /// Schunk arm where MTS3_SCHUNK_DIR is set): every model kind, the ablations, the H
            /// sweep, three levels against two and long open loops, 3 seeds each; write the
            /// tables into docs/RESULTS.md and the figures into docs/img/. Runs live in
            /// target/reproduce, keyed by configuration: an interrupted run resumes.
            cmd reproduce {
                /// A check of the pipeline in minutes (small models, 2 epochs, 2 seeds); the
                /// numbers are not results.
                optional --quick
                /// The paper's epoch counts (the default fits about two hours on 2 cores).
                optional --full
                /// The budget by name: quick, default, full, or converge (until 20 epochs bring
                /// no better validation NLL, at most the paper's epochs).
                optional --budget budget: String
                /// Train nothing: write the plan (a config.toml per run, manifest.jsonl) to DIR.
                optional --plan-only plan_only: PathBuf
                /// Run the plan on the Ray cluster at ADDRESS (`auto`, or HOST:PORT) with the
                /// Python package's executor (`python -m mts3.ray reproduce`; the interpreter
                /// is $MTS3_PYTHON or python3, with `pip install ./crates/python[ray]`).
                optional --ray ray: String
                /// Where the run folders go (default target/reproduce); with --ray, a folder
                /// every node of the cluster sees.
                optional --storage storage: PathBuf
                /// Seeds per configuration (default 3, 2 with --quick).
                optional --seeds seeds: usize
                /// Only these datasets, model kinds or experiments (models, ablations, h-sweep,
                /// levels, long-horizon); repeatable, or comma-separated.
                repeated --only only: String
                /// Train nothing: write the tables and figures from the runs already finished.
                optional --report
            }
            /// Generate a built-in simulator's dataset as `.npz` (mts3-data layout: `obs`, `act`,
            /// `targets`, `metadata_json`) plus `<name>.conditions.npy` with the hidden condition.
            cmd data {
                /// Simulator name; `--list` prints them.
                optional simulator: String
                /// Output file (default: `target/data/<simulator>.npz`).
                optional -o, --out out: PathBuf
                /// Print the simulators' names, one a line.
                optional --list
                /// Seed of the random streams (default 0).
                optional --seed seed: u64
                /// Number of trajectories (default: the simulator's preset).
                optional -n, --trajectories trajectories: usize
                /// Steps per trajectory (default: the simulator's preset).
                optional --steps steps: usize
                /// Also plot trajectory 0 to this PNG file.
                optional --plot plot: PathBuf
            }
        }
    }
}

/// `cargo xtask reproduce`: the `mts3 reproduce` runner (built optimised: it trains models),
/// or with `--ray` the Python package's Ray executor, on the same options.
fn reproduce(sh: &Shell, r: flags::Reproduce) -> Result<(), Box<dyn std::error::Error>> {
    let mut args: Vec<String> = Vec::new();
    if r.quick {
        args.push("--quick".into());
    }
    if r.full {
        args.push("--full".into());
    }
    if let Some(b) = r.budget {
        args.extend(["--budget".into(), b]);
    }
    if let Some(s) = r.seeds {
        args.extend(["--seeds".into(), s.to_string()]);
    }
    for o in r.only {
        args.extend(["--only".into(), o]);
    }
    if let Some(dir) = r.plan_only {
        args.push("--plan-only".into());
        args.push(dir.display().to_string());
        cmd!(sh, "cargo run --release -p mts3-cli -- reproduce {args...}").run()?;
        return Ok(());
    }
    let storage = r
        .storage
        .unwrap_or_else(|| PathBuf::from("target/reproduce"));
    args.extend(["--docs".into(), "docs".into()]);
    if r.report {
        args.push("--report".into());
    }
    // The tables name the commit they came from (with `-dirty` for uncommitted changes).
    if let Ok(head) = cmd!(sh, "git rev-parse --short HEAD").quiet().read() {
        let dirty = cmd!(sh, "git status --porcelain --untracked-files=no")
            .quiet()
            .read()
            .is_ok_and(|s| !s.trim().is_empty());
        let commit = if dirty { format!("{head}-dirty") } else { head };
        args.extend(["--commit".into(), commit]);
    }
    match r.ray {
        Some(address) => {
            if args.iter().any(|a| a == "--report") {
                return Err(
                    "--report with --ray: tabulate with `cargo xtask reproduce --report \
                            --storage DIR` (no cluster needed)"
                        .into(),
                );
            }
            let python = std::env::var("MTS3_PYTHON").unwrap_or_else(|_| "python3".into());
            if cmd!(sh, "{python} -c 'import mts3.ray, ray'")
                .quiet()
                .ignore_stderr()
                .run()
                .is_err()
            {
                return Err(format!(
                    "--ray: {python} cannot import mts3.ray and ray: install the package with \
                     `{python} -m pip install './crates/python[ray]'` (or name another \
                     interpreter in MTS3_PYTHON)"
                )
                .into());
            }
            let storage = storage.display().to_string();
            cmd!(
                sh,
                "{python} -m mts3.ray reproduce --address {address} --storage {storage} {args...}"
            )
            .run()?;
        }
        None => {
            args.extend(["--out".into(), storage.display().to_string()]);
            cmd!(sh, "cargo run --release -p mts3-cli -- reproduce {args...}").run()?;
        }
    }
    Ok(())
}

fn project_root() -> PathBuf {
    // xtask lives one level below the workspace root.
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("xtask has a parent directory")
        .to_path_buf()
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let flags = flags::Xtask::from_env_or_exit();
    let sh = Shell::new()?;
    sh.change_dir(project_root());
    match flags.subcommand {
        // One definition of CI: the script CI itself runs.
        flags::XtaskCmd::Ci(_) => cmd!(sh, "bash .ci/run").run()?,
        flags::XtaskCmd::Prove(p) => {
            let profile = p.profile.as_deref().unwrap_or("release");
            prove::run(&sh, p.cases.unwrap_or(prove::DEFAULT_CASES), profile)?;
        }
        flags::XtaskCmd::Test(t) => test::run(&sh, t.slow, t.profile.as_deref())?,
        flags::XtaskCmd::Bench(b) => {
            // criterion is behind `mts3-bench`'s `bench` feature, so that tests never build it.
            let target: Vec<String> = match b.bench {
                Some(name) => vec!["--bench".into(), name],
                None => vec!["--benches".into()],
            };
            let filter: Vec<String> = b.filter.into_iter().collect();
            cmd!(
                sh,
                "cargo bench -p mts3-bench --features bench {target...} -- {filter...}"
            )
            .run()?;
        }
        flags::XtaskCmd::PerfTable(p) => {
            let target = p
                .target_dir
                .or_else(|| std::env::var_os("CARGO_TARGET_DIR").map(PathBuf::from))
                .unwrap_or_else(|| project_root().join("target"));
            perf::run(&target, p.prefix.as_deref().unwrap_or(""))?;
        }
        flags::XtaskCmd::Reproduce(r) => {
            if let Err(e) = reproduce(&sh, r) {
                eprintln!("error: {e}");
                std::process::exit(1);
            }
        }
        flags::XtaskCmd::Data(d) => {
            if let Err(e) = data::run(&project_root(), d) {
                // Errors of the data command are user-facing: print the message, not its Debug.
                eprintln!("error: {e}");
                std::process::exit(1);
            }
        }
    }
    Ok(())
}
