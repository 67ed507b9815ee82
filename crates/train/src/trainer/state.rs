//! The saved, resumable state of a training run: [`TrainState`] (tensors) and [`TrainProgress`]
//! (counters, logs, random streams, configurations, with floats kept exact through JSON), their
//! checks, and the parameter-buffer helpers the loop shares.

use mts3_data::batch::RngState;
use mts3_nn::{ParamStore, Tensor};
use serde::{Deserialize, Serialize};

use super::epochs::EpochLog;
use crate::config::TrainConfig;
use crate::error::{ModelError, Result};
use crate::forecaster::Forecaster;

/// Copies every parameter value of `src` into `dst` (same names and shapes, as clones are).
pub(super) fn copy_values(dst: &mut ParamStore<f32>, src: &ParamStore<f32>) -> Result<()> {
    for id in src.ids() {
        let v = src.value(id)?.as_slice();
        dst.value_mut(id)?.as_mut_slice().copy_from_slice(v);
    }
    Ok(())
}

fn mts3_kind() -> String {
    "mts3".into()
}

/// Everything a stopped run needs to continue with the same numbers (see
/// [`Training`](super::Training)): its
/// progress (serialisable on its own, e.g. as JSON) and four sets of tensors, each one buffer
/// per parameter in the model's [`ParamStore`] order, named and shaped by `param_names` and
/// `param_shapes`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    /// Counters, logs, random streams, configurations.
    pub progress: TrainProgress,
    /// The parameters' names, in the store's order.
    pub param_names: Vec<String>,
    /// The parameters' shapes `[rows, cols]`.
    pub param_shapes: Vec<[usize; 2]>,
    /// The parameters when the state was taken.
    pub params: Vec<Vec<f32>>,
    /// The parameters of the best epoch so far.
    pub best: Vec<Vec<f32>>,
    /// Adam's first moments (empty before the first step).
    pub adam_m: Vec<Vec<f32>>,
    /// Adam's second moments (empty before the first step).
    pub adam_v: Vec<Vec<f32>>,
}

/// The non-tensor part of a [`TrainState`]. Its floats are serialised as strings of their
/// shortest exact decimal form (`"0.1"`, `"inf"`), so that a round trip through JSON gives the
/// same bits (JSON parsers in general, serde_json's default one included, may round the last
/// digit).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainProgress {
    /// The configuration the run was started with.
    pub config: TrainConfig,
    /// The kind of model trained ([`Forecaster::kind`]); states saved before there were other
    /// kinds read as `"mts3"`.
    #[serde(default = "mts3_kind")]
    pub model_kind: String,
    /// The configuration of the model trained ([`Forecaster::config_value`]).
    pub model_config: serde_json::Value,
    /// Epochs completed.
    pub epoch: usize,
    /// Training steps taken.
    pub steps: usize,
    /// Adam's step count.
    pub adam_steps: u64,
    /// Training seconds so far.
    #[serde(with = "exact_f64")]
    pub elapsed_s: f64,
    /// Epoch of the best validation NLL so far.
    pub best_epoch: usize,
    /// The best validation NLL so far (infinite before the first epoch).
    #[serde(with = "exact_f64")]
    pub best_val_nll: f64,
    /// Epochs since the best one.
    pub since_best: usize,
    /// Learning-rate decays so far (`[train] lr_decay`); absent (0) in states of versions
    /// before it.
    #[serde(default)]
    pub lr_decays: u32,
    /// Epochs since the better validation NLL or the learning-rate decay that came last;
    /// absent in states of versions before it, where it is `since_best`.
    #[serde(default)]
    pub since_change: Option<usize>,
    /// The log of every epoch completed.
    #[serde(with = "exact_logs")]
    pub epochs: Vec<EpochLog>,
    /// The batch sampler's current order of the training sequences.
    pub batch_order: Vec<usize>,
    /// The batch sampler's random stream.
    pub batch_rng: RngState,
    /// Each worker's mask stream, worker 0 first.
    pub mask_rngs: Vec<RngState>,
}

impl TrainState {
    /// Checks that the parts fit together and fit `model`'s parameters (number, sizes), and that
    /// every value is finite.
    pub fn check<F: Forecaster + ?Sized>(&self, model: &F) -> Result<()> {
        let p = &self.progress;
        let bad = |detail: String| ModelError::Shape {
            what: "training state",
            detail,
        };
        if p.epochs.len() != p.epoch || p.epochs.iter().enumerate().any(|(i, e)| e.epoch != i) {
            return Err(bad(format!(
                "{} epochs completed but {} logs (numbered 0, 1, …)",
                p.epoch,
                p.epochs.len()
            )));
        }
        if p.epoch > 0 && (p.best_epoch >= p.epoch || p.since_best > p.epoch) {
            return Err(bad(format!(
                "best epoch {} / {} since best, of {} epochs",
                p.best_epoch, p.since_best, p.epoch
            )));
        }
        if p.since_change.is_some_and(|n| n > p.since_best) {
            return Err(bad(format!(
                "{:?} epochs since the last change, more than the {} since the best",
                p.since_change, p.since_best
            )));
        }
        if p.lr_decays > 0 && p.config.lr_decay == 0.0 {
            return Err(bad(format!(
                "{} learning-rate decays in a run without lr_decay",
                p.lr_decays
            )));
        }
        if p.mask_rngs.len() != p.config.threads {
            return Err(bad(format!(
                "{} mask streams for {} threads",
                p.mask_rngs.len(),
                p.config.threads
            )));
        }
        if p.model_kind != model.kind() {
            return Err(bad(format!(
                "taken on a model of kind `{}`, this one is `{}`",
                p.model_kind,
                model.kind()
            )));
        }
        if let Some(key) = json_difference(&p.model_config, &model.config_value()?) {
            return Err(bad(format!(
                "taken on a model with another configuration (`{key}` differs)"
            )));
        }
        let store = model.store();
        if self.param_names.len() != store.len() || self.param_shapes.len() != store.len() {
            return Err(bad(format!(
                "{} parameter names and {} shapes, the model has {} parameters",
                self.param_names.len(),
                self.param_shapes.len(),
                store.len()
            )));
        }
        for ((id, name), shape) in store.ids().zip(&self.param_names).zip(&self.param_shapes) {
            let t = store.value(id)?;
            let (ours, theirs) = (store.name(id)?, [t.rows(), t.cols()]);
            if ours != name || theirs != *shape {
                return Err(bad(format!(
                    "parameter {} is `{name}` {shape:?} in the state, `{ours}` {theirs:?} in the model",
                    id.index()
                )));
            }
        }
        let sets: [(&str, &Vec<Vec<f32>>); 4] = [
            ("params", &self.params),
            ("best", &self.best),
            ("adam_m", &self.adam_m),
            ("adam_v", &self.adam_v),
        ];
        for (what, set) in sets {
            if set.is_empty() && what.starts_with("adam") && p.adam_steps == 0 {
                continue;
            }
            if set.len() != store.len() {
                return Err(bad(format!(
                    "{what}: {} tensors, the model has {} parameters",
                    set.len(),
                    store.len()
                )));
            }
            for (id, buf) in store.ids().zip(set) {
                let n = store.value(id)?.as_slice().len();
                if buf.len() != n {
                    return Err(bad(format!(
                        "{what}.{}: {} values, the model's parameter has {n}",
                        store.name(id)?,
                        buf.len()
                    )));
                }
                if let Some(i) = buf.iter().position(|v| !v.is_finite()) {
                    return Err(ModelError::NonFinite {
                        what: "training state tensor",
                        index: i,
                    });
                }
            }
        }
        Ok(())
    }
}

/// The first key (a dotted path) where `a` and `b` differ as JSON, with floats compared to 1e-12
/// relative (configs may have come through a JSON file whose parser rounds the last digit).
fn json_difference<T: Serialize>(a: &T, b: &T) -> Option<String> {
    use serde_json::Value;
    fn diff(a: &Value, b: &Value, at: &str) -> Option<String> {
        match (a, b) {
            (Value::Object(x), Value::Object(y)) => {
                for (k, v) in x {
                    let path = if at.is_empty() {
                        k.clone()
                    } else {
                        format!("{at}.{k}")
                    };
                    match y.get(k) {
                        Some(w) => {
                            if let Some(d) = diff(v, w, &path) {
                                return Some(d);
                            }
                        }
                        None => return Some(path),
                    }
                }
                y.keys()
                    .find(|k| !x.contains_key(*k))
                    .map(|k| format!("{at}.{k}"))
            }
            (Value::Array(x), Value::Array(y)) if x.len() == y.len() => x
                .iter()
                .zip(y)
                .enumerate()
                .find_map(|(i, (v, w))| diff(v, w, &format!("{at}[{i}]"))),
            (Value::Number(x), Value::Number(y)) => match (x.as_f64(), y.as_f64()) {
                (Some(u), Some(v)) if u == v || (u - v).abs() <= 1e-12 * u.abs().max(v.abs()) => {
                    None
                }
                _ if x == y => None,
                _ => Some(at.to_string()),
            },
            _ if a == b => None,
            _ => Some(at.to_string()),
        }
    }
    match (serde_json::to_value(a), serde_json::to_value(b)) {
        (Ok(x), Ok(y)) => diff(&x, &y, ""),
        _ => Some("(not serialisable)".into()),
    }
}

/// A resumed run must be the same run: only its length and stopping rules may change.
pub(super) fn check_same_run(saved: &TrainConfig, cfg: &TrainConfig) -> Result<()> {
    // Floats may have come through JSON, whose parsers may round the last digit: compare the
    // values as they read back.
    let json = |v: f64| {
        serde_json::to_string(&v)
            .ok()
            .and_then(|s| serde_json::from_str::<f64>(&s).ok())
    };
    let same_f = |a: f64, b: f64| a == b || json(a) == Some(b) || json(b) == Some(a);
    let floats = [
        ("lr", saved.lr, cfg.lr),
        ("clip_norm", saved.clip_norm, cfg.clip_norm),
        ("step_observed", saved.step_observed, cfg.step_observed),
        (
            "curriculum_start",
            saved.curriculum_start,
            cfg.curriculum_start,
        ),
        (
            "curriculum_increment",
            saved.curriculum_increment,
            cfg.curriculum_increment,
        ),
        ("curriculum_max", saved.curriculum_max, cfg.curriculum_max),
        ("lr_decay", saved.lr_decay, cfg.lr_decay),
        ("lr_min", saved.lr_min, cfg.lr_min),
    ];
    let ints = [
        ("batch_size", saved.batch_size as u64, cfg.batch_size as u64),
        ("seed", saved.seed, cfg.seed),
        (
            "curriculum_every",
            saved.curriculum_every as u64,
            cfg.curriculum_every as u64,
        ),
        (
            "context_windows",
            saved.context_windows as u64,
            cfg.context_windows as u64,
        ),
        (
            "context_steps",
            saved.context_steps as u64,
            cfg.context_steps as u64,
        ),
        (
            "mask_window",
            saved.mask_window as u64,
            cfg.mask_window as u64,
        ),
        ("threads", saved.threads as u64, cfg.threads as u64),
        (
            "lr_decay_patience",
            saved.lr_decay_patience as u64,
            cfg.lr_decay_patience as u64,
        ),
    ];
    let differs = floats
        .iter()
        .find(|(_, a, b)| !same_f(*a, *b))
        .map(|(f, a, b)| (*f, a.to_string(), b.to_string()))
        .or_else(|| {
            ints.iter()
                .find(|(_, a, b)| a != b)
                .map(|(f, a, b)| (*f, a.to_string(), b.to_string()))
        });
    match differs {
        None => Ok(()),
        Some((field, a, b)) => Err(ModelError::Config {
            field,
            reason: format!(
                "the saved run used {a}, resuming with {b}; a resumed run continues the same \
                 run, so only epochs, patience, patience_fraction and time_budget_s may change"
            ),
        }),
    }
}

/// Every value of `store`, one buffer per parameter (as a [`TrainState`] saves them).
pub fn values(store: &ParamStore<f32>) -> Vec<Vec<f32>> {
    store
        .ids()
        .map(|id| {
            store
                .value(id)
                .map(|t| t.as_slice().to_vec())
                .unwrap_or_default()
        })
        .collect()
}

/// Writes `bufs` (checked sizes) into `store`'s values.
pub(super) fn set_values(store: &mut ParamStore<f32>, bufs: &[Vec<f32>]) -> Result<()> {
    let ids: Vec<_> = store.ids().collect();
    for (id, b) in ids.into_iter().zip(bufs) {
        store.value_mut(id)?.as_mut_slice().copy_from_slice(b);
    }
    Ok(())
}

/// `Ok` when `a` and `b` hold parameters of the same names and shapes.
pub(super) fn same_shapes(a: &ParamStore<f32>, b: &ParamStore<f32>) -> Result<()> {
    let differs = a.len() != b.len()
        || a.ids().zip(b.ids()).any(|(i, j)| {
            a.name(i).ok() != b.name(j).ok()
                || a.value(i).map(Tensor::shape).ok() != b.value(j).map(Tensor::shape).ok()
        });
    if differs {
        return Err(ModelError::Weights(
            "the model is not the one this run trains (other parameters or shapes)".into(),
        ));
    }
    Ok(())
}

/// Floats as strings of their shortest round-trip decimal form (`{:?}`), parsed back exactly.
pub(super) mod exact_f64 {
    use serde::{Deserialize, Deserializer, Serializer, de::Error};

    pub(crate) fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&format!("{v:?}"))
    }

    pub(crate) fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        let s = String::deserialize(d)?;
        s.parse()
            .map_err(|_| D::Error::custom(format!("`{s}` is not a number")))
    }
}

/// Epoch logs with exact floats.
mod exact_logs {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    use crate::trainer::epochs::EpochLog;

    #[derive(Serialize, Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Exact {
        epoch: usize,
        #[serde(with = "super::exact_f64")]
        train_nll: f64,
        #[serde(with = "super::exact_f64")]
        val_nll: f64,
        // Absent from the states of versions before it: 0.
        #[serde(default, with = "super::exact_f64")]
        val_coverage_90: f64,
        #[serde(with = "super::exact_f64")]
        elapsed_s: f64,
        // Absent from the states of versions before them: 0.
        #[serde(default, with = "super::exact_f64")]
        grad_norm_mean: f64,
        #[serde(default, with = "super::exact_f64")]
        grad_norm_max: f64,
        #[serde(default, with = "super::exact_f64")]
        clipped: f64,
        #[serde(default, with = "super::exact_f64")]
        lr: f64,
    }

    pub(super) fn serialize<S: Serializer>(logs: &[EpochLog], s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(logs.iter().map(|l| Exact {
            epoch: l.epoch,
            train_nll: l.train_nll,
            val_nll: l.val_nll,
            val_coverage_90: l.val_coverage_90,
            elapsed_s: l.elapsed_s,
            grad_norm_mean: l.grad_norm_mean,
            grad_norm_max: l.grad_norm_max,
            clipped: l.clipped,
            lr: l.lr,
        }))
    }

    pub(super) fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<EpochLog>, D::Error> {
        Ok(Vec::<Exact>::deserialize(d)?
            .into_iter()
            .map(|e| EpochLog {
                epoch: e.epoch,
                train_nll: e.train_nll,
                val_nll: e.val_nll,
                val_coverage_90: e.val_coverage_90,
                elapsed_s: e.elapsed_s,
                grad_norm_mean: e.grad_norm_mean,
                grad_norm_max: e.grad_norm_max,
                clipped: e.clipped,
                lr: e.lr,
            })
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use serde::{Deserialize, Serialize};

    #[test]
    fn progress_floats_survive_json_exactly() {
        for v in [
            0.1,
            1.0 / 3.0,
            -12.345_678_901_234_567,
            1e-300,
            f64::INFINITY,
        ] {
            #[derive(Serialize, Deserialize)]
            struct W(#[serde(with = "super::exact_f64")] f64);
            let back: W = serde_json::from_str(&serde_json::to_string(&W(v)).unwrap()).unwrap();
            assert_eq!(back.0.to_bits(), v.to_bits());
        }
    }
}
