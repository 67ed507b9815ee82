//! The integration tests of `mts3-cli` as one binary
//! (`cargo test -p mts3-cli --test integration`): each former test file is a module, kept at
//! its path, so proptest's persisted failures beside it are still read (the root is not
//! `main.rs`: proptest would then look for them under `proptest-regressions/` instead).

mod calibration;
mod channels;
mod cli;
mod control;
mod curves;
mod diverged;
mod faults;
mod flags;
mod foreign_layout;
mod implausible;
mod kinds;
mod long_horizon;
// `ulimit -v` through bash: Linux only.
#[cfg(target_os = "linux")]
mod memory_limits;
mod messages;
mod old_checkpoint;
mod own_logs;
mod plan;
mod program;
mod run_folder;
mod splits;
