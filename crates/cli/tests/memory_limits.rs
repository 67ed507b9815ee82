//! Memory limits the process runs under (here `ulimit -v`, an address-space limit, as a job
//! scheduler or a container sets one) are sizes like the machine's: a run or a prediction too
//! large for them is refused with one `error:` line naming the key or option and the bytes, exit
//! 1, instead of aborting (exit 134) on the allocation that fails.

use std::ffi::OsStr;
use std::path::Path;
use std::process::Output;

use crate::program;
use program::{TINY, assert_error, bin, run, stderr, tmp, train_quiet};

/// `mts3 ARGS…` under `ulimit -v kib` (through `bash -c`), run to its end.
fn under_limit<I, S>(kib: u64, args: I) -> Output
where
    I: IntoIterator<Item = S>,
    S: AsRef<OsStr>,
{
    let mts3 = bin().get_program().to_owned();
    run(std::process::Command::new("bash")
        .arg("-c")
        .arg(format!("ulimit -v {kib} && exec \"$0\" \"$@\""))
        .arg(mts3)
        .args(args))
}

#[test]
fn training_beyond_the_address_space_limit_is_refused_by_key() {
    let dir = tmp("ulimit-train");
    let cfg = dir.join("big.toml");
    // 100 × 10⁶ steps of 2 observation and 2 action channels: 2.4 GB per copy, well within
    // the machine's memory on the machines we test on but not within 1 GB of address space.
    // Before the limit was read, the simulator's buffers aborted the process (exit 134).
    let config = TINY
        .replace("trajectories = 12", "trajectories = 100")
        .replace("trajectory_steps = 200", "trajectory_steps = 1000000");
    std::fs::write(&cfg, config).unwrap();
    let out = dir.join("run");
    let o = under_limit(
        1_000_000,
        [
            OsStr::new("train"),
            OsStr::new("--quiet"),
            OsStr::new("--config"),
            cfg.as_os_str(),
            OsStr::new("--out"),
            out.as_os_str(),
        ],
    );
    assert_error(
        &o,
        &[
            "[data] trajectory_steps = 1000000",
            "4800000000 bytes",
            "this process has available",
        ],
    );
    assert!(!out.join("checkpoint.safetensors").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

/// A tiny run of `kind` (window 15) on the switching linear system, trained for one epoch.
fn tiny_run(dir: &Path, kind: &str, section: &str) -> std::path::PathBuf {
    let cfg = dir.join(format!("{kind}.toml"));
    let config = format!(
        "name = \"tiny-{kind}\"\n\n[data]\nsimulator = \"switching-lds\"\ntrajectories = 12\n\
         trajectory_steps = 120\nseq_len = 60\nwindow_stride = 30\nvalidation = 0.2\n\
         test = 0.2\n\n[model]\nkind = \"{kind}\"\n{section}\n[train]\nepochs = 1\n\
         batch_size = 8\nthreads = 2\n\n[eval]\nbin_width = 10\n"
    );
    std::fs::write(&cfg, config).unwrap();
    let out = dir.join(kind);
    let o = train_quiet(&cfg, &out, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    out
}

#[test]
fn a_long_transformer_forecast_is_refused_by_its_option_and_bytes() {
    let dir = tmp("ulimit-transformer");
    let runs = [
        tiny_run(
            &dir,
            "ar-transformer",
            "window = 15\nembed = 8\nlayers = 1\nheads = 2\nff_hidden = 16\n",
        ),
        tiny_run(
            &dir,
            "multi-transformer",
            "window = 15\nembed = 8\nencoder_layers = 1\ndecoder_layers = 1\nheads = 2\n\
             ff_hidden = 16\nhead_hidden = 8\n",
        ),
    ];
    // 30 000 planned steps: attention weights of 30 000² pairs per head and attention, 7.2 GB
    // a sequence at 2 heads and 1 layer, more than 4 GB of address space (before: the layers' allocations
    // aborted, or without a limit the kernel killed the process at the machine's memory).
    let ctx: String = (0..30).map(|_| "0.1,0.2\n").collect();
    let act: String = (0..30_000).map(|_| "0.0,0.0\n").collect();
    std::fs::write(dir.join("ctx.csv"), ctx).unwrap();
    std::fs::write(dir.join("act.csv"), act).unwrap();
    for run_dir in &runs {
        let o = under_limit(
            4_000_000,
            [
                OsStr::new("predict"),
                OsStr::new("--checkpoint"),
                run_dir.as_os_str(),
                OsStr::new("--context"),
                dir.join("ctx.csv").as_os_str(),
                OsStr::new("--actions"),
                dir.join("act.csv").as_os_str(),
                OsStr::new("--out"),
                dir.join("p.npz").as_os_str(),
            ],
        );
        assert_error(
            &o,
            &[
                "--actions steps = 30000",
                "attention weights",
                "bytes), more than",
            ],
        );
        assert!(!dir.join("p.npz").exists());
    }
    // The long open loop: 624 windows of 15 steps, each sequence's attention weights 701 MB,
    // beyond 600 MB of address space on any number of threads (and under the 8 GiB cap of
    // `MAX_ATTENTION_BYTES` on up to 8).
    let o = under_limit(
        600_000,
        [
            OsStr::new("eval"),
            OsStr::new("--checkpoint"),
            runs[0].as_os_str(),
            OsStr::new("--long-horizon"),
            OsStr::new("--windows"),
            OsStr::new("622"),
        ],
    );
    assert_error(&o, &["--windows = 622", "9360 steps", "bytes), more than"]);
    let _ = std::fs::remove_dir_all(&dir);
}
