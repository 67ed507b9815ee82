//! The names and units of a run's channels: `[data] channels` and `action_channels`, given to data
//! without names (or with other ones), checked against the data's channel counts, and the names a
//! checkpoint gives to the data it scores.
//!
//! A name is a string (`"shoulder"`) or a table with a unit (`{ name = "shoulder", unit = "deg" }`);
//! names must be non-empty and differ within a list. Without the keys, the data's own names are
//! used: a CSV folder's headers ([`mts3_data::load_csv_folder`]), an `.npz` file's metadata, a
//! simulator's channels, or `state_0`, `input_0`, ….

use std::fmt;

use mts3_data::{Channel, Dataset};
use serde::de::{self, MapAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::config::DataConfig;
use crate::error::{Error, Result};
use crate::splits::Splits;

/// One entry of `[data] channels` / `action_channels`: `"name"` or `{ name = "…", unit = "…" }`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelName {
    /// The name, e.g. `"shoulder"`.
    pub name: String,
    /// The unit, e.g. `"deg"`; `""` when not given.
    pub unit: String,
}

impl ChannelName {
    /// The data's [`Channel`] of this name and unit.
    pub fn channel(&self) -> Channel {
        Channel::new(self.name.clone(), self.unit.clone())
    }
}

impl Serialize for ChannelName {
    /// As written: a string without a unit, a table with one.
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        use serde::ser::SerializeStruct;
        if self.unit.is_empty() {
            s.serialize_str(&self.name)
        } else {
            let mut t = s.serialize_struct("ChannelName", 2)?;
            t.serialize_field("name", &self.name)?;
            t.serialize_field("unit", &self.unit)?;
            t.end()
        }
    }
}

impl<'de> Deserialize<'de> for ChannelName {
    // By hand rather than `#[serde(untagged)]`, whose error ("did not match any variant") names
    // neither the key nor what is wrong.
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = ChannelName;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(r#"a name ("shoulder") or a table { name = "shoulder", unit = "deg" }"#)
            }
            fn visit_str<E: de::Error>(self, v: &str) -> std::result::Result<ChannelName, E> {
                Ok(ChannelName {
                    name: v.to_string(),
                    unit: String::new(),
                })
            }
            fn visit_map<A: MapAccess<'de>>(
                self,
                mut map: A,
            ) -> std::result::Result<ChannelName, A::Error> {
                let (mut name, mut unit) = (None, None);
                while let Some(key) = map.next_key::<String>()? {
                    match key.as_str() {
                        "name" => name = Some(map.next_value::<String>()?),
                        "unit" => unit = Some(map.next_value::<String>()?),
                        other => return Err(de::Error::unknown_field(other, &["name", "unit"])),
                    }
                }
                Ok(ChannelName {
                    name: name.ok_or_else(|| de::Error::missing_field("name"))?,
                    unit: unit.unwrap_or_default(),
                })
            }
        }
        d.deserialize_any(V)
    }
}

fn config_error(reason: String) -> Error {
    Error::Config {
        path: Default::default(),
        reason,
    }
}

/// Checks what can be checked before the data is read: every name non-empty, no name twice in a
/// list, no empty list. The message names the key (`[data] channels`); `bad` adds the config file.
pub fn check_names(data: &DataConfig, bad: impl Fn(String) -> Error) -> Result<()> {
    for (key, names) in [
        ("channels", &data.channels),
        ("action_channels", &data.action_channels),
    ] {
        let Some(names) = names else { continue };
        if names.is_empty() && key == "channels" {
            return Err(bad(format!(
                "[data] {key} = []: name every observation channel, or leave the key out"
            )));
        }
        for (k, c) in names.iter().enumerate() {
            if c.name.trim().is_empty() {
                return Err(bad(format!(
                    "[data] {key}: entry {} has an empty name",
                    k + 1
                )));
            }
            if names[..k].iter().any(|o| o.name == c.name) {
                return Err(bad(format!(
                    "[data] {key}: `{}` is named twice; channels need different names",
                    c.name
                )));
            }
        }
    }
    Ok(())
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

/// Every part of `s` named by [`name_dataset`].
///
/// # Errors
/// As [`name_dataset`].
pub fn name_splits(data: &DataConfig, s: Splits) -> Result<Splits> {
    Ok(Splits {
        train: name_dataset(data, s.train)?,
        validation: name_dataset(data, s.validation)?,
        test: s.test.map(|t| name_dataset(data, t)).transpose()?,
        ..s
    })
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
