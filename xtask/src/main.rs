//! The project's task runner: `cargo xtask <command>` (see `cargo xtask --help`).
//!
//! It drives the workspace's crates and tools; it holds no model code of its own.

use std::path::{Path, PathBuf};

use xshell::{Shell, cmd};

mod flags {
    xflags::xflags! {
        /// Project tasks for mts3-rs.
        cmd xtask {
            /// Run what CI runs: formatting, clippy with warnings denied, and the test suite.
            cmd ci {}
            /// Run the criterion benchmarks of one package (default: every package with benches).
            cmd bench {
                /// Package to benchmark, e.g. `mts3-belief`.
                optional -p, --package package: String
                /// Criterion filter: only benchmarks whose name contains this.
                optional filter: String
            }
        }
    }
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
        flags::XtaskCmd::Ci(_) => {
            cmd!(sh, "cargo fmt --all -- --check").run()?;
            cmd!(sh, "cargo clippy --workspace --all-targets -- -D warnings").run()?;
            cmd!(sh, "cargo test --workspace").run()?;
        }
        flags::XtaskCmd::Bench(b) => {
            let pkg: Vec<String> = match b.package {
                Some(p) => vec!["-p".into(), p],
                None => vec!["--workspace".into()],
            };
            let filter: Vec<String> = b.filter.into_iter().collect();
            cmd!(sh, "cargo bench {pkg...} -- {filter...}").run()?;
        }
    }
    Ok(())
}
