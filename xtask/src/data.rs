//! `cargo xtask data`: generate a built-in simulator's dataset, optionally plot a sample.

use std::path::{Path, PathBuf};

use indicatif::{ProgressBar, ProgressStyle};
use mts3_data::write_npy;
use mts3_sim::{SIMULATORS, preset};

use crate::flags;

pub(crate) fn run(root: &Path, f: flags::Data) -> Result<(), Box<dyn std::error::Error>> {
    if f.list {
        for name in SIMULATORS {
            println!("{name}");
        }
        return Ok(());
    }
    let Some(name) = f.simulator else {
        return Err(format!(
            "name a simulator (one of: {}) or pass --list",
            SIMULATORS.join(", ")
        )
        .into());
    };
    let p = preset(&name)?;
    let n = f.trajectories.unwrap_or(p.trajectories);
    let steps = f.steps.unwrap_or(p.steps);
    let seed = f.seed.unwrap_or(0);
    let out = f
        .out
        .unwrap_or_else(|| root.join("target/data").join(format!("{name}.npz")));
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }

    let bar = ProgressBar::new(n as u64);
    bar.set_style(
        ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} trajectories ({eta})")?
            .progress_chars("=> "),
    );
    bar.set_message(name.clone());
    let tr = p
        .simulator
        .simulate_with_progress(n, steps, seed, &mut |_| bar.inc(1))?;
    bar.finish();

    let ds = tr.to_dataset()?;
    mts3_data::write_dataset_npz(&out, &ds)?;
    // The hidden condition is ground truth for analysis, not model input: it goes next to the
    // dataset, aligned with `obs` (condition at each observation step).
    let cond_path = conditions_path(&out);
    let c = tr.spec.cond_dim();
    let mut cond = Vec::with_capacity(n * steps * c);
    for i in 0..n {
        cond.extend_from_slice(&tr.conditions_of(i)[..steps * c]);
    }
    write_npy(&cond_path, &[n, steps, c], &cond)?;
    println!(
        "wrote {} ({n} x {steps} steps, {} obs / {} act channels, {} Hz) and {}",
        out.display(),
        ds.obs_dim(),
        ds.act_dim(),
        ds.rate_hz(),
        cond_path.display()
    );
    if let Some(png) = f.plot {
        crate::plot::trajectory(&tr, 0, &png)?;
        println!("plotted trajectory 0 to {}", png.display());
    }
    Ok(())
}

/// `dir/name.npz` → `dir/name.conditions.npy`.
fn conditions_path(out: &Path) -> PathBuf {
    let stem = out
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    out.with_file_name(format!("{stem}.conditions.npy"))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `cargo xtask data` writes a dataset that `mts3-data` reads back bit for bit, the
    /// conditions beside it, and a PNG.
    #[test]
    fn writes_a_readable_dataset_conditions_and_plot() {
        let dir = std::env::temp_dir().join(format!("mts3-xtask-data-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let out = dir.join("maze.npz");
        let png = dir.join("maze.png");
        let f = flags::Data {
            simulator: Some("maze2d".into()),
            out: Some(out.clone()),
            list: false,
            seed: Some(3),
            trajectories: Some(2),
            steps: Some(60),
            plot: Some(png.clone()),
        };
        run(&dir, f).unwrap();
        let back = mts3_data::read_dataset_npz(&out).unwrap();
        let fresh = preset("maze2d")
            .unwrap()
            .simulator
            .simulate(2, 60, 3)
            .unwrap();
        let ds = fresh.to_dataset().unwrap();
        assert_eq!(back.obs(), ds.obs());
        assert_eq!(back.act(), ds.act());
        assert_eq!(back.targets(), ds.targets());
        assert_eq!(back.metadata(), ds.metadata());
        let cond = mts3_data::read_npy(dir.join("maze.conditions.npy")).unwrap();
        assert_eq!(cond.shape, vec![2, 60, 3]);
        assert_eq!(&cond.data[..3], fresh.condition(0, 0));
        assert!(std::fs::metadata(&png).unwrap().len() > 1000);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn unknown_simulator_is_an_error_not_a_panic() {
        let f = flags::Data {
            simulator: Some("cartpole".into()),
            out: None,
            list: false,
            seed: None,
            trajectories: None,
            steps: None,
            plot: None,
        };
        let e = run(Path::new("/nonexistent"), f).unwrap_err();
        assert!(e.to_string().contains("unknown simulator `cartpole`"));
    }
}
