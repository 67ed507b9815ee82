//! `mts3 predict`: future observations from an observed context under planned actions, read
//! from `.npy` / `.csv` files and written as one `.npz`; inputs are checked (shape, finite,
//! plausible against the training data) before the model runs, and the output never replaces
//! an input.

use std::path::Path;

use mts3_data::{Array, npz_bytes, read_csv_matrix, read_npy};
use mts3_run::atomic::write_atomic;
use mts3_run::error::{Error, Result};
use mts3_run::model::Model;

use crate::cli::checkpoint_of;

/// Reads a `.npy` (any rank ≥ 2) or a headerless `.csv` (2-D) of numbers.
fn read_matrix(path: &Path) -> Result<Array> {
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_lowercase())
        .unwrap_or_default();
    match ext.as_str() {
        "npy" => Ok(read_npy(path)?),
        "csv" => {
            let (rows, cols, data) = read_csv_matrix(path, false)?;
            Ok(Array {
                shape: vec![rows, cols],
                data,
            })
        }
        _ => Err(Error::Usage(format!(
            "{}: expected a .npy or .csv file",
            path.display()
        ))),
    }
}

/// Refuses a value of `buf` (`N × steps × channels`) that is not finite or lies beyond the
/// plausible range of the model's training data: more than
/// [`ROLLOUT_MEAN_BOUND`](mts3_train::rollout::ROLLOUT_MEAN_BOUND) training standard deviations
/// from its channel's mean, the bound an open-loop prediction is held to. Such a value is a
/// unit or file mistake, and the model would only "diverge at step 0" on it.
fn check_plausible(
    buf: &[f32],
    stats: &mts3_data::ChannelStats,
    file: &Path,
    steps: usize,
) -> Result<()> {
    let d = stats.mean.len().max(1);
    let bound = mts3_train::rollout::ROLLOUT_MEAN_BOUND;
    for (i, &x) in buf.iter().enumerate() {
        let (ch, row) = (i % d, i / d);
        let z = (f64::from(x) - f64::from(stats.mean[ch])) / f64::from(stats.std[ch]);
        let (seq, step) = (row / steps.max(1), row % steps.max(1));
        if !x.is_finite() {
            return Err(Error::Usage(format!(
                "{}: value {x} (sequence {seq}, step {step}, channel {ch}) is not a finite number",
                file.display()
            )));
        }
        if !(z.is_finite() && z.abs() <= bound) {
            return Err(Error::Usage(format!(
                "{}: value {x} (sequence {seq}, step {step}, channel {ch}) is {} training \
                 standard deviations from the channel's mean (mean {}, std {}); beyond ±{bound:e} \
                 is no plausible input: check the file's units",
                file.display(),
                if z.is_finite() {
                    format!("{z:.3e}")
                } else {
                    "infinitely many".into()
                },
                stats.mean[ch],
                stats.std[ch]
            )));
        }
    }
    Ok(())
}

/// `(N, steps, channels)` of a 2-D (one sequence) or 3-D array.
fn seq_shape(a: &Array, path: &Path, what: &str, channels: usize) -> Result<(usize, usize)> {
    let (n, t, c) = match a.shape[..] {
        [t, c] => (1, t, c),
        [n, t, c] => (n, t, c),
        _ => {
            return Err(Error::Usage(format!(
                "{}: {what} must be steps × channels or sequences × steps × channels, got shape {:?}",
                path.display(),
                a.shape
            )));
        }
    };
    if c != channels {
        return Err(Error::Usage(format!(
            "{}: {what} have {c} channels, the model expects {channels}",
            path.display()
        )));
    }
    Ok((n, t))
}

/// `mts3 predict`.
pub fn predict(checkpoint: &Path, context: &Path, actions: &Path, out: &Path) -> Result<()> {
    let checkpoint = &checkpoint_of(checkpoint)?;
    check_predict_out(
        out,
        &[
            ("--checkpoint", checkpoint),
            ("--context", context),
            ("--actions", actions),
        ],
    )?;
    let model = Model::load(checkpoint)?;
    let ctx = read_matrix(context)?;
    let act = read_matrix(actions)?;
    let (n, c) = seq_shape(&ctx, context, "observations", model.obs_dim())?;
    let (na, t) = seq_shape(&act, actions, "actions", model.act_dim())?;
    check_plausible(&ctx.data, &model.normalizer().obs, context, c)?;
    check_plausible(&act.data, &model.normalizer().act, actions, t)?;
    if n != na {
        return Err(Error::Usage(format!(
            "{} has {n} sequences but {} has {na}",
            context.display(),
            actions.display()
        )));
    }
    // The planned steps make the prediction's size (quadratic for a Transformer).
    mts3_train::check_prediction_memory(
        model.forecaster(),
        n,
        t,
        std::thread::available_parallelism().map_or(1, |k| k.get().min(8)),
        "--actions steps",
        t,
    )?;
    let f = model.predict(&ctx.data, &act.data, n)?;
    let (steps, d) = (f.layout.steps(), f.layout.channels());
    // The file keeps its layout, sequence-major `N × steps × D`; the forecast is time-major.
    let sequence_major = |buf: &[f32]| -> Vec<f32> {
        (0..n)
            .flat_map(|j| (0..steps).map(move |k| f.layout.index(k, j, 0)))
            .flat_map(|i| buf[i..i + d].iter().copied())
            .collect()
    };
    let shape = vec![n, steps, d];
    let mean = Array {
        shape: shape.clone(),
        data: sequence_major(&f.mean),
    };
    let var = Array {
        shape,
        data: sequence_major(&f.var),
    };
    let first = Array {
        shape: vec![1],
        data: vec![c as f32],
    };
    let bytes = npz_bytes(
        out,
        &[("mean", &mean), ("var", &var), ("first_step", &first)],
    )?;
    write_atomic(out, &bytes)?;
    say!(
        "predicted o_{} … o_{t} for {n} sequence(s) ({} channels) → {}",
        c,
        model.obs_dim(),
        out.display()
    );
    Ok(())
}

/// `predict`'s output: an `.npz` name (the format it writes), and never one of its inputs.
fn check_predict_out(out: &Path, inputs: &[(&str, &Path)]) -> Result<()> {
    let npz = out
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("npz"));
    if !npz {
        return Err(Error::Usage(format!(
            "--out {}: predict writes an NPZ archive (mean, var, first_step); give a name \
             ending in .npz",
            out.display()
        )));
    }
    let Ok(target) = out.canonicalize() else {
        // No such file yet: it cannot be an input.
        return Ok(());
    };
    for (flag, input) in inputs {
        if input.canonicalize().is_ok_and(|i| i == target) {
            return Err(Error::Usage(format!(
                "--out {} is the {flag} file: predict never overwrites its inputs; give \
                 another --out",
                out.display()
            )));
        }
    }
    Ok(())
}
