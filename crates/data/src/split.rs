//! Train / validation / test splits by trajectory (docs/math.md (M57): never select on the test
//! set).
//!
//! A split assigns whole trajectories, so no trajectory's windows appear in two parts. Random
//! splits are drawn from an explicit seed with ChaCha8: same seed, same split.

use std::path::Path;

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::dataset::Dataset;
use crate::error::{DataError, Result, invalid};
use crate::human::number;
use crate::trajectory::TrajectorySet;

/// Three parts of a split.
#[derive(Clone, Debug, PartialEq)]
pub struct Split<T> {
    /// Training part (normalization is fitted here only).
    pub train: T,
    /// Validation part (model selection, early stopping).
    pub validation: T,
    /// Test part (reported numbers only).
    pub test: T,
}

impl<T> Split<T> {
    /// Applies `f` to each part, stopping at the first error.
    pub fn try_map<U>(self, mut f: impl FnMut(T, &str) -> Result<U>) -> Result<Split<U>> {
        Ok(Split {
            train: f(self.train, "train")?,
            validation: f(self.validation, "validation")?,
            test: f(self.test, "test")?,
        })
    }
}

/// Fractions of items in validation and test; the rest is training.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SplitFractions {
    /// Fraction in validation, in `[0, 1)`.
    pub validation: f64,
    /// Fraction in test, in `[0, 1)`.
    pub test: f64,
}

impl Default for SplitFractions {
    /// 10 % validation, 20 % test (the Schunk split's proportions).
    fn default() -> Self {
        Self {
            validation: 0.1,
            test: 0.2,
        }
    }
}

/// Indices `0..n` shuffled with `seed` and cut by `fractions` (each part's count rounded to the
/// nearest integer, training gets the rest). Each part is returned sorted.
///
/// # Errors
/// [`DataError::InvalidParam`] for fractions outside `[0, 1)` or summing to ≥ 1;
/// [`DataError::Empty`] naming the part that would be empty.
pub fn split_indices(n: usize, fractions: SplitFractions, seed: u64) -> Result<Split<Vec<usize>>> {
    let SplitFractions { validation, test } = fractions;
    for (name, f) in [("validation fraction", validation), ("test fraction", test)] {
        if !(0.0..1.0).contains(&f) {
            return Err(invalid(
                if name.starts_with('v') {
                    "fractions.validation"
                } else {
                    "fractions.test"
                },
                format!("{name} must be in [0, 1), got {f}"),
            ));
        }
    }
    if validation + test >= 1.0 {
        return Err(invalid(
            "fractions",
            format!(
                "validation + test = {} leaves no training data",
                validation + test
            ),
        ));
    }
    let n_val = (validation * n as f64).round() as usize;
    let n_test = (test * n as f64).round() as usize;
    let n_train = n.saturating_sub(n_val + n_test);
    for (what, count) in [("train", n_train), ("validation", n_val), ("test", n_test)] {
        if count == 0 {
            return Err(DataError::Empty {
                what: format!(
                    "{what} split ({n} items, fractions: validation {}, test {})",
                    number(validation),
                    number(test)
                ),
            });
        }
    }
    Ok(shuffled_parts(n, n_val, n_test, seed))
}

/// How many items a part of a seeded split gets: a fraction of them (`0.15`), a ratio written as
/// a person does (`"1/12"`), or a count (`3`). In a TOML or JSON file a float is a fraction, an
/// integer a count and a string a ratio (or either of the others, as on a command line).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PartSize {
    /// A fraction of the items, in `[0, 1)`.
    Fraction(f64),
    /// `numerator / denominator` of the items, below 1.
    Ratio(u64, u64),
    /// This many items.
    Count(usize),
}

impl PartSize {
    /// Why the size cannot be used, in words that follow the key (`validation = …: `), or
    /// `None` when it can.
    pub fn problem(&self) -> Option<String> {
        match *self {
            Self::Fraction(f) if !f.is_finite() || f < 0.0 => {
                Some("a fraction must be in [0, 1)".into())
            }
            Self::Fraction(f) if f >= 1.0 => Some(
                "a fraction must be below 1 (a count of trajectories is an integer: `= 3`)".into(),
            ),
            Self::Ratio(_, 0) => Some("the denominator must be positive".into()),
            Self::Ratio(a, b) if a >= b => Some("a ratio must be below 1".into()),
            _ => None,
        }
    }

    /// The items of `n` this part gets: a fraction's or ratio's share rounded to the nearest
    /// integer, but at least one when the share is not zero (a part asked for is never silently
    /// empty); a count as given.
    pub fn count(&self, n: usize) -> usize {
        match *self {
            Self::Fraction(f) => {
                let k = (f * n as f64).round() as usize;
                if f > 0.0 && n > 0 { k.max(1) } else { k }
            }
            Self::Ratio(a, b) => {
                let b = u128::from(b.max(1));
                let k = ((u128::from(a) * n as u128 + b / 2) / b) as usize;
                if a > 0 && n > 0 { k.max(1) } else { k }
            }
            Self::Count(c) => c,
        }
    }

    /// Whether the size asks for no item at all (`0`, `0.0`, `"0/5"`).
    pub fn is_zero(&self) -> bool {
        match *self {
            Self::Fraction(f) => f == 0.0,
            Self::Ratio(a, _) => a == 0,
            Self::Count(c) => c == 0,
        }
    }
}

impl std::fmt::Display for PartSize {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            Self::Fraction(x) => write!(f, "{}", number(x)),
            Self::Ratio(a, b) => write!(f, "\"{a}/{b}\""),
            Self::Count(c) => write!(f, "{c}"),
        }
    }
}

impl std::str::FromStr for PartSize {
    type Err = String;

    /// `1/12`, `0.15` or `3` (a command line's words).
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        let s = s.trim();
        let bad = || format!("`{s}` is not a fraction (0.15), a ratio (1/12) or a count (3)");
        if let Some((a, b)) = s.split_once('/') {
            let (a, b) = (
                a.trim().parse().map_err(|_| bad())?,
                b.trim().parse().map_err(|_| bad())?,
            );
            return Ok(Self::Ratio(a, b));
        }
        if let Ok(c) = s.parse::<usize>() {
            return Ok(Self::Count(c));
        }
        s.parse::<f64>().map(Self::Fraction).map_err(|_| bad())
    }
}

impl Serialize for PartSize {
    /// A fraction as a float, a count as an integer, a ratio as the string `"a/b"`: what the
    /// user wrote, so that a config written back reads the same (and a default `0.15` is written
    /// `0.15`, as before ratios and counts existed).
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        match *self {
            Self::Fraction(f) => s.serialize_f64(f),
            Self::Ratio(a, b) => s.serialize_str(&format!("{a}/{b}")),
            Self::Count(c) => s.serialize_u64(c as u64),
        }
    }
}

impl<'de> Deserialize<'de> for PartSize {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = PartSize;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("a fraction (0.15), a ratio (\"1/12\") or a count of trajectories (3)")
            }
            fn visit_f64<E: serde::de::Error>(self, v: f64) -> std::result::Result<PartSize, E> {
                Ok(PartSize::Fraction(v))
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> std::result::Result<PartSize, E> {
                usize::try_from(v)
                    .map(PartSize::Count)
                    .map_err(|_| E::custom(format!("{v} is too large a count")))
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> std::result::Result<PartSize, E> {
                u64::try_from(v)
                    .map_err(|_| E::custom(format!("{v}: a count cannot be negative")))
                    .and_then(|v| self.visit_u64(v))
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> std::result::Result<PartSize, E> {
                v.parse().map_err(E::custom)
            }
        }
        d.deserialize_any(V)
    }
}

/// How many of `n` items go to validation and test with these sizes ([`PartSize::count`]).
pub fn part_counts(n: usize, validation: PartSize, test: PartSize) -> (usize, usize) {
    (validation.count(n), test.count(n))
}

/// Indices `0..n` shuffled with `seed` and cut by the sizes of validation and test (training gets
/// the rest); each part sorted. Unlike [`split_indices`], validation and test may be empty (a
/// size of zero), and a nonzero share never rounds to an empty part. The shuffle is the one of
/// [`split_indices`]: with fractions both give the same parts.
///
/// # Errors
/// [`DataError::InvalidParam`] for a size that is no size ([`PartSize::problem`]) and
/// [`DataError::Empty`] when nothing is left for training.
pub fn split_sizes(
    n: usize,
    validation: PartSize,
    test: PartSize,
    seed: u64,
) -> Result<Split<Vec<usize>>> {
    for (name, p) in [("validation", validation), ("test", test)] {
        if let Some(why) = p.problem() {
            return Err(invalid(name, format!("{name} = {p}: {why}")));
        }
    }
    let (n_val, n_test) = part_counts(n, validation, test);
    if n_val.saturating_add(n_test) >= n {
        return Err(DataError::Empty {
            what: format!(
                "train split: validation = {validation} ({n_val}) and test = {test} ({n_test}) \
                 of {n} items leave none for training"
            ),
        });
    }
    Ok(shuffled_parts(n, n_val, n_test, seed))
}

/// One entry of a split file: a name (`"measurement_7"`, `"run-b"`), or a number, which names
/// the folder called so or else the one whose name ends in that number (`7` names
/// `measurement_7`, so that the Schunk split file works as a plain split file).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum SplitName {
    /// A number.
    Number(u64),
    /// A name.
    Name(String),
}

impl std::fmt::Display for SplitName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Number(n) => write!(f, "{n}"),
            Self::Name(s) => write!(f, "{s}"),
        }
    }
}

/// A split file (`[data] split`): the trajectories (subfolder names, or sequence numbers of an
/// `.npz`) of each part, plus free text. `test` may be left out (no test part).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SplitFile {
    /// How the split was made.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub about: String,
    /// The training trajectories.
    pub train: Vec<SplitName>,
    /// The validation trajectories.
    pub validation: Vec<SplitName>,
    /// The test trajectories.
    #[serde(default)]
    pub test: Vec<SplitName>,
}

impl SplitFile {
    /// Reads and parses a split file.
    ///
    /// # Errors
    /// [`DataError::Io`] if unreadable, [`DataError::Json`] if malformed.
    pub fn read(path: impl AsRef<Path>) -> Result<Self> {
        read_json(path.as_ref(), |e| {
            format!(
                "{e}; a split file is a JSON object {{\"train\": [...], \"validation\": [...], \
                 \"test\": [...]}} of folder names"
            )
        })
    }

    /// A split file listing `names` per part.
    pub fn of_names(about: impl Into<String>, names: &Split<Vec<String>>) -> Self {
        let list = |v: &[String]| v.iter().cloned().map(SplitName::Name).collect();
        Self {
            about: about.into(),
            train: list(&names.train),
            validation: list(&names.validation),
            test: list(&names.test),
        }
    }

    /// The file as pretty JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default() + "\n"
    }

    /// The positions in `ids` (the trajectories of `source`, e.g. a folder's subfolder names) of
    /// each part, in the file's order, and the positions of the trajectories in no part.
    /// `path` is the split file, named in errors.
    ///
    /// # Errors
    /// [`DataError::Json`] naming the file, the part and the entry: an entry that names no
    /// trajectory of `source` (or, a number, several), or a trajectory in two parts or listed
    /// twice.
    pub fn positions<S: AsRef<str>>(
        &self,
        path: &Path,
        ids: &[S],
        source: &str,
    ) -> Result<(Split<Vec<usize>>, Vec<usize>)> {
        let err = |reason: String| DataError::Json {
            path: path.to_owned(),
            reason,
        };
        let mut part_of: Vec<Option<&'static str>> = vec![None; ids.len()];
        let mut lookup = |part: &'static str, names: &[SplitName]| -> Result<Vec<usize>> {
            let mut out = Vec::with_capacity(names.len());
            for name in names {
                let i = resolve_name(name, ids).map_err(|why| {
                    err(format!(
                        "part `{part}`: {why} among the trajectories of {source}"
                    ))
                })?;
                let id = ids[i].as_ref();
                match part_of[i] {
                    Some(p) if p == part => {
                        return Err(err(format!("part `{part}`: `{id}` is listed twice")));
                    }
                    Some(p) => {
                        return Err(err(format!(
                            "`{id}` is in both `{p}` and `{part}`: a trajectory belongs to one part"
                        )));
                    }
                    None => part_of[i] = Some(part),
                }
                out.push(i);
            }
            Ok(out)
        };
        let split = Split {
            train: lookup("train", &self.train)?,
            validation: lookup("validation", &self.validation)?,
            test: lookup("test", &self.test)?,
        };
        let unlisted = (0..ids.len()).filter(|&i| part_of[i].is_none()).collect();
        Ok((split, unlisted))
    }
}

/// The position of the trajectory `name` names among `ids` (see [`SplitName`]), or why none.
fn resolve_name<S: AsRef<str>>(name: &SplitName, ids: &[S]) -> std::result::Result<usize, String> {
    let exact = |s: &str| ids.iter().position(|id| id.as_ref() == s);
    match name {
        SplitName::Name(s) => exact(s).ok_or_else(|| format!("no trajectory `{s}`")),
        SplitName::Number(n) => {
            if let Some(i) = exact(&n.to_string()) {
                return Ok(i);
            }
            let ends_in = |id: &str| {
                let stem = id.trim_end_matches(|c: char| c.is_ascii_digit());
                stem.len() < id.len() && id[stem.len()..].parse::<u64>() == Ok(*n)
            };
            let found: Vec<usize> = (0..ids.len())
                .filter(|&i| ends_in(ids[i].as_ref()))
                .collect();
            match found[..] {
                [i] => Ok(i),
                [] => Err(format!("no trajectory named {n} or ending in {n}")),
                _ => Err(format!(
                    "{n} is ambiguous: {} end in it; write the name",
                    found
                        .iter()
                        .take(3)
                        .map(|&i| format!("`{}`", ids[i].as_ref()))
                        .collect::<Vec<_>>()
                        .join(", ")
                )),
            }
        }
    }
}

impl TrajectorySet {
    /// Splits the trajectories at random (seeded), whole trajectories per part.
    ///
    /// # Errors
    /// As [`split_indices`].
    pub fn split_random(
        &self,
        fractions: SplitFractions,
        seed: u64,
    ) -> Result<Split<TrajectorySet>> {
        let idx = split_indices(self.len(), fractions, seed)?;
        idx.try_map(|ix, what| self.subset(&ix, &format!("{what} split")))
    }

    /// Splits by trajectory ids (e.g. the Schunk split file). Ids in none of the lists are left
    /// out.
    ///
    /// # Errors
    /// [`DataError::InvalidParam`] for an unknown id or an id in two parts, [`DataError::Empty`]
    /// for an empty part.
    pub fn split_by_ids<S: AsRef<str>>(
        &self,
        train: &[S],
        validation: &[S],
        test: &[S],
    ) -> Result<Split<TrajectorySet>> {
        let mut seen = vec![false; self.len()];
        let mut lookup = |ids: &[S]| -> Result<Vec<usize>> {
            ids.iter()
                .map(|id| {
                    let id = id.as_ref();
                    let i = self.position(id).ok_or_else(|| {
                        invalid("ids", format!("no trajectory with id `{id}` in the set"))
                    })?;
                    if std::mem::replace(&mut seen[i], true) {
                        return Err(invalid(
                            "ids",
                            format!("trajectory `{id}` is listed twice (a split must not mix)"),
                        ));
                    }
                    Ok(i)
                })
                .collect()
        };
        let idx = Split {
            train: lookup(train)?,
            validation: lookup(validation)?,
            test: lookup(test)?,
        };
        idx.try_map(|ix, what| self.subset(&ix, &format!("{what} split")))
    }
}

impl Dataset {
    /// Splits the sequences at random (seeded). Only sound when every sequence is its own
    /// trajectory (e.g. simulator episodes); windows cut from one log must be split with
    /// [`TrajectorySet::split_random`] before windowing, or the parts share data.
    ///
    /// # Errors
    /// As [`split_indices`].
    pub fn split_sequences(&self, fractions: SplitFractions, seed: u64) -> Result<Split<Dataset>> {
        let idx = split_indices(self.n_sequences(), fractions, seed)?;
        idx.try_map(|ix, _| self.subset(&ix))
    }
}

/// The seeded split of `0..n` into `n_val` validation, `n_test` test and the rest training
/// indices, each part sorted: a ChaCha8 shuffle of `seed`, validation first.
fn shuffled_parts(n: usize, n_val: usize, n_test: usize, seed: u64) -> Split<Vec<usize>> {
    let mut order: Vec<usize> = (0..n).collect();
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
    let part = |range: std::ops::Range<usize>| {
        let mut v = order[range].to_vec();
        v.sort_unstable();
        v
    };
    Split {
        validation: part(0..n_val),
        test: part(n_val..n_val + n_test),
        train: part(n_val + n_test..n),
    }
}

/// Reads the JSON file at `path` as a `T`; `reason` words a parse error.
///
/// # Errors
/// [`DataError::Io`] if unreadable, [`DataError::Json`] if malformed.
pub(crate) fn read_json<T: serde::de::DeserializeOwned>(
    path: &Path,
    reason: impl FnOnce(serde_json::Error) -> String,
) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|source| DataError::Io {
        path: path.to_owned(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|e| DataError::Json {
        path: path.to_owned(),
        reason: reason(e),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::{Channel, Metadata};
    use crate::trajectory::Trajectory;

    #[test]
    fn split_indices_partition_and_reproduce() {
        let f = SplitFractions::default();
        let a = split_indices(100, f, 7).unwrap();
        assert_eq!(
            (a.train.len(), a.validation.len(), a.test.len()),
            (70, 10, 20)
        );
        let mut all: Vec<usize> = [a.train.clone(), a.validation.clone(), a.test.clone()].concat();
        all.sort_unstable();
        assert_eq!(all, (0..100).collect::<Vec<_>>());
        assert_eq!(a, split_indices(100, f, 7).unwrap());
        assert_ne!(a, split_indices(100, f, 8).unwrap());
        assert!(matches!(
            split_indices(3, f, 0),
            Err(DataError::Empty { .. })
        ));
        let bad = SplitFractions {
            validation: 0.5,
            test: 0.5,
        };
        assert!(matches!(
            split_indices(10, bad, 0),
            Err(DataError::InvalidParam { .. })
        ));
    }

    #[test]
    fn trajectory_splits_never_mix() {
        let meta = Metadata::new(Channel::numbered("s", 1, ""), vec![], 1.0, "t");
        let trs = (0..10)
            .map(|i| Trajectory::new(format!("m{i}"), vec![i as f32; 5], 1, vec![], 0).unwrap())
            .collect();
        let set = TrajectorySet::new(trs, meta).unwrap();
        let s = set.split_random(SplitFractions::default(), 3).unwrap();
        let ids = |p: &TrajectorySet| {
            p.trajectories()
                .iter()
                .map(|t| t.id().to_owned())
                .collect::<Vec<_>>()
        };
        let (tr, va, te) = (ids(&s.train), ids(&s.validation), ids(&s.test));
        assert_eq!(tr.len() + va.len() + te.len(), 10);
        assert!(tr.iter().all(|i| !va.contains(i) && !te.contains(i)));
        let by = set.split_by_ids(&["m0", "m1"], &["m2"], &["m3"]).unwrap();
        assert_eq!(ids(&by.validation), ["m2"]);
        assert!(set.split_by_ids(&["m0"], &["m0"], &["m3"]).is_err());
        assert!(set.split_by_ids(&["m0"], &["zz"], &["m3"]).is_err());
        assert!(matches!(
            set.split_by_ids(&["m0"], &[], &["m3"]),
            Err(DataError::Empty { .. })
        ));
    }
}
