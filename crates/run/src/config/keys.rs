//! The keys of each section of a run config, read from the config types themselves: serde's
//! derive passes a struct's field names to `Deserializer::deserialize_struct`, and the
//! deserializer here records them and stops. (The Python package offers them as keyword
//! arguments; the names cannot drift from what the parser accepts.)

use std::fmt;

use serde::Deserialize;
use serde::de::{self, Deserializer, Visitor};

use super::{DataConfig, EvalConfig, RunSection};
use crate::network::ModelSpec;

/// Why [`Capture`] stopped: it never produces a value.
#[derive(Debug)]
struct Stop;

impl fmt::Display for Stop {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("field names captured")
    }
}

impl std::error::Error for Stop {}

impl de::Error for Stop {
    fn custom<T: fmt::Display>(_: T) -> Self {
        Stop
    }
}

/// A deserializer that records the field names of the first struct asked of it.
struct Capture<'a>(&'a mut &'static [&'static str]);

impl<'de> Deserializer<'de> for Capture<'_> {
    type Error = Stop;

    fn deserialize_any<V: Visitor<'de>>(self, _: V) -> Result<V::Value, Stop> {
        Err(Stop)
    }

    fn deserialize_struct<V: Visitor<'de>>(
        self,
        _name: &'static str,
        fields: &'static [&'static str],
        _visitor: V,
    ) -> Result<V::Value, Stop> {
        *self.0 = fields;
        Err(Stop)
    }

    serde::forward_to_deserialize_any! {
        bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 f64 char str string bytes byte_buf
        option unit unit_struct newtype_struct seq tuple tuple_struct map enum identifier
        ignored_any
    }
}

/// The field names of `T`, a struct deriving `Deserialize` (empty for any other type).
fn fields_of<T: for<'de> Deserialize<'de>>() -> &'static [&'static str] {
    let mut fields: &'static [&'static str] = &[];
    let _ = T::deserialize(Capture(&mut fields));
    fields
}

/// The keys of `[section]` (`data`, `model`, `train`, `eval`, `run`) of a run config; for
/// `[model]`, those of the model kind `kind` (without `kind` itself). Empty for an unknown
/// section or kind.
pub fn section_keys(section: &str, kind: &str) -> Vec<&'static str> {
    let fields = match section {
        "data" => fields_of::<DataConfig>(),
        "train" => fields_of::<mts3_train::TrainConfig>(),
        "eval" => fields_of::<EvalConfig>(),
        "run" => fields_of::<RunSection>(),
        "model" => {
            let mut fields: &'static [&'static str] = &[];
            let _ = ModelSpec::from_fields(kind, Capture(&mut fields));
            fields
        }
        _ => &[],
    };
    fields.iter().copied().filter(|k| *k != "kind").collect()
}

#[cfg(test)]
mod tests {
    use super::section_keys;
    use crate::RunConfig;

    /// The keys serde itself names when it refuses an unknown key of `[section]`: the oracle
    /// the captured lists must equal.
    fn refused_with(section: &str, kind: &str) -> Vec<String> {
        let probe = match section {
            "model" => format!("[model]\nkind = \"{kind}\"\nzz_probe_ = 0\n"),
            s => format!("[{s}]\nzz_probe_ = 0\n"),
        };
        let text = if section == "data" {
            probe
        } else {
            format!("[data]\n{probe}")
        };
        let msg = toml::from_str::<RunConfig>(&text)
            .unwrap_err()
            .message()
            .to_string();
        // "expected one of `a`, `b`", or "expected `a`" for a section of one key.
        let (_, list) = msg.split_once("expected").expect(&msg);
        list.split('`')
            .skip(1)
            .step_by(2)
            .map(str::to_string)
            .filter(|k| k != "kind")
            .collect()
    }

    #[test]
    fn every_section_and_kind_lists_the_keys_the_parser_accepts() {
        for section in ["data", "train", "eval", "run"] {
            assert_eq!(
                section_keys(section, ""),
                refused_with(section, ""),
                "[{section}]"
            );
        }
        for kind in crate::network::KINDS {
            let keys = section_keys("model", kind);
            assert!(
                keys.contains(&"latent") || keys.contains(&"latent_obs") || keys.contains(&"embed"),
                "{kind}: {keys:?}"
            );
            assert_eq!(keys, refused_with("model", kind), "[model] kind = {kind}");
        }
        assert!(section_keys("nope", "").is_empty());
        assert!(section_keys("model", "nope").is_empty());
    }
}
