//! `mts3.Config`: the run configuration of `mts3 train`, from a TOML file or from keyword
//! arguments named like its keys. A key names its section where only one section has it
//! (`Config(latent=4, strides=[15], epochs=3)`); a section can be given whole as a dict
//! (`Config(train={"seed": 1}, data={"seed": 2})`). Either way the text goes through
//! `RunConfig::from_toml_given_data`, the CLI's parser and checks, so an unknown key or a bad value
//! is refused with the CLI's words.

use std::path::{Path, PathBuf};

use mts3::RunConfig;
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};

use crate::error::{IntoPy, one_line, value_error};

/// The sections of a run config, in the order keys are looked up.
const SECTIONS: [&str; 5] = ["data", "model", "train", "eval", "run"];

/// A run configuration (see the module docs of `mts3`).
#[pyclass(module = "mts3", name = "Config", frozen)]
#[derive(Debug, Clone)]
pub struct Config {
    pub(crate) cfg: RunConfig,
    /// The file it was read from (empty for keyword arguments): errors name it.
    pub(crate) path: PathBuf,
}

/// A Python value as a TOML value.
fn to_toml(v: &Bound<'_, PyAny>, key: &str) -> PyResult<toml::Value> {
    if v.is_instance_of::<PyBool>() {
        return Ok(toml::Value::Boolean(v.extract()?));
    }
    if v.is_instance_of::<PyInt>() {
        let i: i64 = v
            .extract()
            .map_err(|_| value_error(format!("{key}: {v} does not fit a 64-bit integer")))?;
        return Ok(toml::Value::Integer(i));
    }
    if v.is_instance_of::<PyFloat>() {
        return Ok(toml::Value::Float(v.extract()?));
    }
    if v.is_instance_of::<PyString>() {
        return Ok(toml::Value::String(v.extract()?));
    }
    if v.hasattr("__fspath__")? {
        let p: PathBuf = v.extract()?;
        return Ok(toml::Value::String(p.to_string_lossy().into_owned()));
    }
    if v.is_instance_of::<PyDict>() {
        let d = v.cast::<PyDict>()?;
        let mut t = toml::Table::new();
        for (k, x) in d.iter() {
            let k: String = k
                .extract()
                .map_err(|_| value_error(format!("{key}: keys must be strings")))?;
            if x.is_none() {
                continue;
            }
            let inner = to_toml(&x, &format!("{key}.{k}"))?;
            t.insert(k, inner);
        }
        return Ok(toml::Value::Table(t));
    }
    if v.is_instance_of::<PyList>() || v.is_instance_of::<PyTuple>() || v.hasattr("tolist")? {
        let seq = if v.hasattr("tolist")? {
            v.call_method0("tolist")?
        } else {
            v.clone()
        };
        if !seq.is_instance_of::<PyList>() && !seq.is_instance_of::<PyTuple>() {
            return to_toml(&seq, key);
        }
        let items: Vec<toml::Value> = seq
            .try_iter()?
            .map(|x| to_toml(&x?, key))
            .collect::<PyResult<_>>()?;
        return Ok(toml::Value::Array(items));
    }
    Err(value_error(format!(
        "{key} = {}: not a value of a config (a number, string, bool, list or dict)",
        v.repr().map_or_else(|_| "?".to_string(), |r| r.to_string())
    )))
}

/// `reason` without the parser's trailing ` (line N)`: a line of the text that keyword arguments
/// became, which the caller never saw.
fn without_line(reason: &str) -> &str {
    match reason.rfind(" (line ") {
        Some(i) if reason.ends_with(')') => &reason[..i],
        _ => reason,
    }
}

impl Config {
    fn from_text(text: &str, path: &Path) -> PyResult<Self> {
        let cfg = RunConfig::from_toml_given_data(text, path).py()?;
        Ok(Self {
            cfg,
            path: path.to_path_buf(),
        })
    }

    /// The TOML text of keyword arguments: each in its section.
    fn kwargs_text(kwargs: &Bound<'_, PyDict>) -> PyResult<String> {
        let root = Self::kwargs_table(kwargs)?;
        toml::to_string(&root).map_err(|e| value_error(format!("config: {e}")))
    }

    /// A refusal of keyword arguments names the key. A check's message already does
    /// (`[train] lr = NaN: …`, it starts with the section) and is the answer. Otherwise (a value
    /// of the wrong type: the parser's message has only a line of text the caller never saw) the
    /// text of the keys one at a time finds the first the parser refuses. Only such a parse
    /// error counts there: one key alone meets the other keys' defaults, and a check that fails
    /// on that mix (`seq_len = 60` beside the default strides) is not the caller's error.
    fn kwargs_error(kwargs: &Bound<'_, PyDict>, e: mts3::Error) -> PyErr {
        if let mts3::Error::Config { reason, .. } = &e
            && reason.starts_with('[')
        {
            return value_error(format!("config: {}", one_line(without_line(reason))));
        }
        let Ok(root) = Self::kwargs_table(kwargs) else {
            return crate::error::to_py(e);
        };
        for (section, value) in &root {
            let entries: Vec<(String, toml::Value)> = match value {
                toml::Value::Table(t) if section != "name" => {
                    t.iter().map(|(k, v)| (k.clone(), v.clone())).collect()
                }
                v => vec![(String::new(), v.clone())],
            };
            for (key, v) in entries {
                let mut one = toml::Table::new();
                if key.is_empty() {
                    one.insert(section.clone(), v.clone());
                } else {
                    let mut t = toml::Table::new();
                    t.insert(key.clone(), v.clone());
                    // A model key is parsed with the kind it belongs to.
                    if section == "model"
                        && let Some(kind) = root.get("model").and_then(|m| m.get("kind"))
                    {
                        t.insert("kind".into(), kind.clone());
                    }
                    one.insert(section.clone(), toml::Value::Table(t));
                }
                let Ok(text) = toml::to_string(&one) else {
                    continue;
                };
                if let Err(mts3::Error::Config { reason, .. }) =
                    RunConfig::from_toml_given_data(&text, Path::new(""))
                {
                    let reason = without_line(&reason);
                    let place = if key.is_empty() {
                        format!("{section} = {v}")
                    } else {
                        format!("[{section}] {key} = {v}")
                    };
                    if reason.starts_with('[') {
                        continue;
                    }
                    return value_error(format!("config: {place}: {}", one_line(reason)));
                }
            }
        }
        crate::error::to_py(e)
    }

    fn kwargs_table(kwargs: &Bound<'_, PyDict>) -> PyResult<toml::Table> {
        let kind = match kwargs.get_item("kind")? {
            Some(k) => k
                .extract::<String>()
                .map_err(|_| value_error("kind: must be a string, e.g. \"mts3\" or \"lstm\""))?,
            None => "mts3".to_string(),
        };
        // The keys each section's config type declares (`mts3::config::section_keys`).
        let keys: Vec<(&str, Vec<String>)> = SECTIONS
            .iter()
            .map(|s| {
                let names = mts3::config::section_keys(s, &kind);
                (*s, names.into_iter().map(str::to_string).collect())
            })
            .collect();
        let mut root = toml::Table::new();
        fn put(root: &mut toml::Table, section: &str, key: String, value: toml::Value) {
            let t = root
                .entry(section.to_string())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
            if let toml::Value::Table(t) = t {
                t.insert(key, value);
            }
        }
        for (k, v) in kwargs.iter() {
            let k: String = k.extract()?;
            if v.is_none() {
                continue;
            }
            if k == "name" {
                root.insert(k.clone(), to_toml(&v, &k)?);
                continue;
            }
            if k == "kind" {
                put(&mut root, "model", k.clone(), to_toml(&v, &k)?);
                continue;
            }
            if SECTIONS.contains(&k.as_str()) && v.is_instance_of::<PyDict>() {
                if let toml::Value::Table(t) = to_toml(&v, &k)? {
                    for (key, value) in t {
                        put(&mut root, &k, key, value);
                    }
                }
                continue;
            }
            let homes: Vec<&str> = keys
                .iter()
                .filter(|(_, ks)| ks.contains(&k))
                .map(|(s, _)| *s)
                .collect();
            match homes.as_slice() {
                [one] => put(&mut root, one, k.clone(), to_toml(&v, &k)?),
                [] => {
                    return Err(value_error(format!(
                        "config: unknown key `{k}`: not a key of [data], [model] (kind = \
                         \"{kind}\"), [train], [eval] or [run] (see docs/configs.md)"
                    )));
                }
                many => {
                    let sections: Vec<String> = many.iter().map(|s| format!("[{s}]")).collect();
                    let dicts: Vec<String> =
                        many.iter().map(|s| format!("{s}={{\"{k}\": …}}")).collect();
                    return Err(value_error(format!(
                        "config: `{k}` is a key of {}: say which, as {}",
                        sections.join(" and "),
                        dicts.join(" or ")
                    )));
                }
            }
        }
        Ok(root)
    }
}

#[pymethods]
impl Config {
    /// A config of keyword arguments named like the config keys (see the class docs).
    #[new]
    #[pyo3(signature = (**kwargs))]
    fn new(kwargs: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        let Some(kwargs) = kwargs else {
            return Self::from_text("", Path::new(""));
        };
        let text = Self::kwargs_text(kwargs)?;
        match RunConfig::from_toml_given_data(&text, Path::new("")) {
            Ok(cfg) => Ok(Self {
                cfg,
                path: PathBuf::new(),
            }),
            Err(e) => Err(Self::kwargs_error(kwargs, e)),
        }
    }

    /// Reads a TOML run config (the CLI's format; relative paths are relative to its folder).
    #[staticmethod]
    fn load(path: PathBuf) -> PyResult<Self> {
        let text = std::fs::read_to_string(&path)
            .map_err(|e| crate::error::to_py(mts3::Error::io(&path, e)))?;
        Self::from_text(&text, &path)
    }

    /// Parses TOML text (errors name no file).
    #[staticmethod]
    fn from_toml(text: &str) -> PyResult<Self> {
        Self::from_text(text, Path::new(""))
    }

    /// The config as TOML, every key written (what a run folder's `config.toml` holds).
    fn to_toml(&self) -> PyResult<String> {
        self.cfg.to_toml().py()
    }

    /// The config as a dict of sections.
    fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let json = serde_json::to_string(&self.cfg).map_err(|e| value_error(e.to_string()))?;
        py.import("json")?.call_method1("loads", (json,))
    }

    /// A copy with some keys changed (keyword arguments as for `Config(...)`).
    #[pyo3(signature = (**kwargs))]
    fn replace(&self, kwargs: Option<&Bound<'_, PyDict>>) -> PyResult<Self> {
        let Some(kwargs) = kwargs else {
            return Ok(self.clone());
        };
        let mut base: toml::Table =
            toml::from_str(&self.to_toml()?).map_err(|e| value_error(one_line(&e.to_string())))?;
        let over: toml::Table = toml::from_str(&Self::kwargs_text(kwargs)?)
            .map_err(|e| value_error(one_line(&e.to_string())))?;
        for (k, v) in over {
            match (base.get_mut(&k), v) {
                (Some(toml::Value::Table(b)), toml::Value::Table(o)) => {
                    // A new kind replaces the model section: the old kind's keys are not its.
                    if k == "model" && o.contains_key("kind") {
                        *b = o;
                    } else {
                        b.extend(o);
                    }
                }
                (_, v) => {
                    base.insert(k, v);
                }
            }
        }
        let text = toml::to_string(&base).map_err(|e| value_error(e.to_string()))?;
        Self::from_text(&text, &self.path)
    }

    fn __repr__(&self) -> String {
        let (d, m, t) = (&self.cfg.data, &self.cfg.model, &self.cfg.train);
        format!(
            "Config({}, seq_len={}, epochs={}, time_budget_s={}, seed={})",
            m.describe(),
            d.seq_len,
            t.epochs,
            t.time_budget_s,
            t.seed
        )
    }
}
