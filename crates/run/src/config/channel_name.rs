//! [`ChannelName`], one entry of `[data] channels` / `action_channels`, as the config file
//! writes it.

use std::fmt;

use mts3_data::Channel;
use serde::de::{self, MapAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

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
