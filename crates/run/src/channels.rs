//! The names and units of a run's channels: `[data] channels` and `action_channels`, given to data
//! without names (or with other ones), checked against the data's channel counts, and the names a
//! checkpoint gives to the data it scores.
//!
//! A name is a string (`"shoulder"`) or a table with a unit (`{ name = "shoulder", unit = "deg" }`);
//! names must be non-empty and differ within a list. Without the keys, the data's own names are
//! used: a CSV folder's headers ([`mts3_data::load_csv_folder`]), an `.npz` file's metadata, a
//! simulator's channels, or `state_0`, `input_0`, ….

use mts3_data::{Channel, Dataset};

use crate::config::{ChannelName, DataConfig};
use crate::error::{Error, Result};

fn config_error(reason: String) -> Error {
    Error::Config {
        path: Default::default(),
        reason,
    }
}

/// `ds` with the channels `[data] channels` / `action_channels` name (each list, where given,
/// must have the data's count of channels).
///
/// # Errors
/// [`Error::Config`] naming the key and both counts.
pub fn name_dataset(data: &DataConfig, ds: Dataset) -> Result<Dataset> {
    if data.channels.is_none() && data.action_channels.is_none() {
        return Ok(ds);
    }
    let mut lists = Vec::with_capacity(2);
    for (key, given, found, what) in [
        ("channels", &data.channels, ds.obs_channels(), "observation"),
        (
            "action_channels",
            &data.action_channels,
            ds.act_channels(),
            "action",
        ),
    ] {
        match given {
            None => lists.push(found.to_vec()),
            Some(names) if names.len() == found.len() => {
                lists.push(names.iter().map(ChannelName::channel).collect());
            }
            Some(names) => {
                let selection = if key == "channels" {
                    "state_columns"
                } else {
                    "input_columns"
                };
                return Err(config_error(format!(
                    "[data] {key}: {} {}, but the data has {} {what} {} (after [data.csv] \
                     {selection}, where given)",
                    names.len(),
                    plural(names.len(), "name", "names"),
                    found.len(),
                    plural(found.len(), "channel", "channels"),
                )));
            }
        }
    }
    let act = lists.pop().unwrap_or_default();
    let obs = lists.pop().unwrap_or_default();
    Ok(ds.with_channels(obs, act)?)
}

/// The data a model scores, named as the model's channels (its checkpoint's): the model predicts
/// those channels, whatever the file calls its columns. Data whose own names (not the numbered
/// defaults) differ from the model's gets one warning line: its columns may be in another order.
///
/// # Errors
/// [`Error::Usage`] when the channel counts differ.
pub fn as_model_channels(ds: Dataset, obs: &[Channel], act: &[Channel]) -> Result<Dataset> {
    if ds.obs_dim() != obs.len() || ds.act_dim() != act.len() {
        return Err(Error::Usage(format!(
            "the data has {} observation and {} action channels, the model {} and {}",
            ds.obs_dim(),
            ds.act_dim(),
            obs.len(),
            act.len()
        )));
    }
    let numbered = |c: &[Channel], prefix: &str| c == Channel::numbered(prefix, c.len(), "");
    let differs = |data: &[Channel], model: &[Channel], prefix: &str| {
        !numbered(data, prefix) && data.iter().zip(model).any(|(a, b)| a.name != b.name)
    };
    if differs(ds.obs_channels(), obs, "state") || differs(ds.act_channels(), act, "input") {
        let names = |c: &[Channel]| {
            c.iter()
                .map(|c| c.name.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        };
        crate::warnings::warn(format!(
            "the data's channels ({}) are not the model's ({}): scored as the model's, in the \
             data's column order",
            names(ds.obs_channels()),
            names(obs)
        ));
    }
    Ok(ds.with_channels(obs.to_vec(), act.to_vec())?)
}

/// `singular` for 1, `plural` otherwise: "1 level", "2 levels".
pub fn plural<'a>(n: usize, singular: &'a str, plural: &'a str) -> &'a str {
    if n == 1 { singular } else { plural }
}
