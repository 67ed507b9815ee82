//! The checks of how `[data]` makes its parts, before any data is read: exactly one way of
//! splitting (seeded sizes, a split file, the Schunk split, or a folder per part), sizes that are
//! sizes, and a validation part that is not asked to be empty.

use std::path::Path;

use super::{DataConfig, bad};
use crate::error::Result;

impl DataConfig {
    /// Whether the seeded sizes are the defaults (so that a split file or a folder per part does
    /// not contradict them).
    fn default_size(&self, key: &str) -> bool {
        let d = DataConfig::default();
        match key {
            "validation" => self.validation == d.validation,
            _ => self.test == d.test,
        }
    }

    /// Refuses a `[data]` section that mixes ways of splitting (naming the keys), a size that is
    /// no size, and an empty validation part (model selection needs one).
    pub(super) fn check_parts(&self, path: &Path) -> Result<()> {
        let given = |key: &'static str, v: bool| v.then_some(key);
        if let Some(t) = &self.train_path {
            let other = [
                given("path", self.path.is_some()),
                given("simulator", self.simulator.is_some()),
                given("split", self.split.is_some()),
                given("schunk_split", self.schunk_split.is_some()),
            ];
            if let Some(key) = other.into_iter().flatten().next() {
                return Err(bad(
                    path,
                    format!(
                        "[data] train_path = \"{}\" and {key}: give the data one way, `path` \
                         (with `split`, or `validation` / `test`) or a folder per part \
                         (`train_path`, `validation_path`, `test_path`)",
                        t.display()
                    ),
                ));
            }
        } else {
            for (key, p) in [
                ("validation_path", &self.validation_path),
                ("test_path", &self.test_path),
            ] {
                if let Some(p) = p {
                    return Err(bad(
                        path,
                        format!(
                            "[data] {key} = \"{}\" needs train_path, the training data (with \
                             `path`, a split file `split` gives the parts)",
                            p.display()
                        ),
                    ));
                }
            }
        }
        if let (Some(s), Some(k)) = (&self.split, &self.schunk_split) {
            return Err(bad(
                path,
                format!(
                    "[data] split = \"{}\" and schunk_split = \"{}\": give one split file",
                    s.display(),
                    k.display()
                ),
            ));
        }
        // A part given by a file or a folder is not also drawn by a size.
        let by_file = [("split", &self.split), ("schunk_split", &self.schunk_split)]
            .into_iter()
            .find_map(|(k, p)| p.as_ref().map(|p| (k, p)));
        for (key, size, own) in [
            ("validation", self.validation, &self.validation_path),
            ("test", self.test, &self.test_path),
        ] {
            if self.default_size(key) {
                continue;
            }
            let (other, p) = match (by_file, own) {
                (Some((k, p)), _) => (k, p),
                (None, Some(p)) => (
                    if key == "test" {
                        "test_path"
                    } else {
                        "validation_path"
                    },
                    p,
                ),
                (None, None) => continue,
            };
            return Err(bad(
                path,
                format!(
                    "[data] {key} = {size} and {other} = \"{}\": the {key} part is given by \
                     {other}; remove one of the two keys",
                    p.display()
                ),
            ));
        }
        for (key, size) in [("validation", self.validation), ("test", self.test)] {
            if let Some(why) = size.problem() {
                return Err(bad(path, format!("[data] {key} = {size}: {why}")));
            }
        }
        let drawn = by_file.is_none() && self.validation_path.is_none();
        if drawn && self.validation.is_zero() {
            return Err(bad(
                path,
                format!(
                    "[data] validation = {}: the validation part may not be empty (model \
                     selection and early stopping use it); give a fraction (0.15), a ratio \
                     (\"1/12\") or a count of trajectories (1)",
                    self.validation
                ),
            ));
        }
        Ok(())
    }
}
