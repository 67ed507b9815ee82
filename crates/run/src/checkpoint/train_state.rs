//! The training state (`train-state.safetensors`, see the table in [`super`]): the parameters,
//! the best parameters so far, Adam's moments and the progress record of a stopped run, so that
//! [`mts3_train::Training::resume`] continues it with the same numbers.

use std::path::Path;

use mts3_train::Forecaster;

use crate::network::ModelSpec;
use mts3_train::{TrainProgress, TrainState};

use super::TRAIN_STATE_FORMAT;
use super::format::{Reader, Writer, bad};
use crate::atomic::write_atomic;
use crate::error::{Error, Result};

/// Writes a training state (see [`mts3_train::Training::state`]) to `path` atomically.
///
/// # Errors
/// [`Error::Checkpoint`] when the state's tensors do not fit its names and shapes or hold a
/// non-finite value; [`Error::Io`] when the file cannot be written.
pub fn save_train_state(path: &Path, state: &TrainState) -> Result<()> {
    let n = state.param_names.len();
    if state.param_shapes.len() != n {
        return Err(bad(
            path,
            format!(
                "{n} parameter names but {} shapes",
                state.param_shapes.len()
            ),
        ));
    }
    let mut file = Writer::new(path, TRAIN_STATE_FORMAT);
    for (prefix, set) in state_sets(state) {
        if set.is_empty() && prefix.starts_with("adam") {
            continue;
        }
        if set.len() != n {
            return Err(bad(
                path,
                format!("{prefix}: {} tensors for {n} parameters", set.len()),
            ));
        }
        for ((name, shape), values) in state.param_names.iter().zip(&state.param_shapes).zip(set) {
            file.push(&format!("{prefix}/{name}"), *shape, values)?;
        }
    }
    file.json("train_progress", &state.progress)?;
    write_atomic(path, &file.finish()?)
}

/// Reads the training state at `path` for `model`, which must be built from the configuration
/// of the run (its parameter values do not matter: [`mts3_train::Training::resume`] sets
/// them from the state). Every tensor is checked against `model`'s names and shapes, and the
/// state's parts against each other.
pub fn load_train_state<F: Forecaster + ?Sized>(path: &Path, model: &F) -> Result<TrainState> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    train_state_from_bytes(&bytes, path, model)
}

/// Like [`load_train_state`] from the file's bytes; `path` only names the file in errors.
pub fn train_state_from_bytes<F: Forecaster + ?Sized>(
    bytes: &[u8],
    path: &Path,
    model: &F,
) -> Result<TrainState> {
    let file = Reader::open(bytes, path, TRAIN_STATE_FORMAT)?;
    let mut progress: TrainProgress = file.json("train_progress", "a training progress record")?;
    // The model's configuration as this version writes it: a state of an older version left
    // out keys at their defaults (MTS3's `stable_transitions` when off), which the resume
    // comparison would otherwise count as a difference.
    if let Ok(spec) = ModelSpec::from_json(&progress.model_kind, progress.model_config.clone())
        && let Ok(v) = spec.fields_json()
    {
        progress.model_config = v;
    }
    let store = model.store();
    let mut param_names = Vec::with_capacity(store.len());
    let mut param_shapes = Vec::with_capacity(store.len());
    for id in store.ids() {
        let t = store.value(id)?;
        param_names.push(store.name(id)?.to_string());
        param_shapes.push([t.rows(), t.cols()]);
    }
    let with_adam = progress.adam_steps > 0;
    let mut sets: [Vec<Vec<f32>>; 4] = Default::default();
    let mut expected = Vec::with_capacity(4 * store.len());
    for (k, prefix) in ["params", "best", "adam_m", "adam_v"]
        .into_iter()
        .enumerate()
    {
        if prefix.starts_with("adam") && !with_adam {
            continue;
        }
        for (name, shape) in param_names.iter().zip(&param_shapes) {
            let key = format!("{prefix}/{name}");
            let mut buf = vec![0.0f32; shape[0] * shape[1]];
            file.read_into(&key, *shape, &mut buf)?;
            sets[k].push(buf);
            expected.push(key);
        }
    }
    file.no_other_tensors(
        &expected,
        if with_adam {
            "tensors of a training state of this model"
        } else {
            "tensors of a training state of this model before its first step"
        },
    )?;
    file.verify_checksum()?;
    let [params, best, adam_m, adam_v] = sets;
    let state = TrainState {
        progress,
        param_names,
        param_shapes,
        params,
        best,
        adam_m,
        adam_v,
    };
    state.check(model).map_err(|e| bad(path, e.to_string()))?;
    Ok(state)
}

fn state_sets(state: &TrainState) -> [(&'static str, &Vec<Vec<f32>>); 4] {
    [
        ("params", &state.params),
        ("best", &state.best),
        ("adam_m", &state.adam_m),
        ("adam_v", &state.adam_v),
    ]
}
