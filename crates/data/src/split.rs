//! Train / validation / test splits by trajectory (SPEC §7: never select on the test set).
//!
//! A split assigns whole trajectories, so no trajectory's windows appear in two parts. Random
//! splits are drawn from an explicit seed with ChaCha8: same seed, same split.

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::dataset::Dataset;
use crate::error::{DataError, Result, invalid};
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
                what: format!("{what} split ({n} items, fractions {fractions:?})"),
            });
        }
    }
    let mut order: Vec<usize> = (0..n).collect();
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
    let part = |range: std::ops::Range<usize>| {
        let mut v = order[range].to_vec();
        v.sort_unstable();
        v
    };
    Ok(Split {
        validation: part(0..n_val),
        test: part(n_val..n_val + n_test),
        train: part(n_val + n_test..n),
    })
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
