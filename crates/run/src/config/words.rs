//! Refusals of the model's and training's checks in the user's words: the section, the key as the
//! config writes it and its value (`[model] latent = 0: must be positive`), not the field name of
//! a lower crate.

use mts3_train::TrainConfig;

use crate::error::Error;
use crate::network::ModelSpec;

/// A model's refusal in the user's words: `[model] latent = 0: must be positive` (the key, as the
/// config writes it, with its value).
pub(super) fn model_error(spec: &ModelSpec, e: Error) -> String {
    match e {
        Error::Model(mts3_train::ModelError::Config { field, reason }) => {
            format!(
                "[model] {}: {reason}",
                key_value(toml::Value::try_from(spec), field)
            )
        }
        e => format!("[model] {e}"),
    }
}

/// `[train]`'s refusal in the user's words: `[train] time_budget_s = -1.0: must be …`.
pub(super) fn train_error(cfg: &TrainConfig, e: mts3_train::ModelError) -> String {
    match e {
        mts3_train::ModelError::Config { field, reason } => {
            format!(
                "[train] {}: {reason}",
                key_value(toml::Value::try_from(cfg), field)
            )
        }
        e => format!("[train] {e}"),
    }
}

/// `key = value` for a dotted `key` of `fields` (`compat.epsilons`), the value as TOML writes it
/// (`nan`, `-1.0`, `[0]`); the key alone when it is not one field (`"threads / batch_size"`).
fn key_value<E>(fields: std::result::Result<toml::Value, E>, key: &str) -> String {
    let value = fields.ok().and_then(|f| {
        key.split('.')
            .try_fold(&f, |v, k| v.get(k))
            .filter(|v| !v.is_table())
            .map(|v| v.to_string())
    });
    match value {
        Some(v) => format!("{key} = {v}"),
        None => key.to_string(),
    }
}
