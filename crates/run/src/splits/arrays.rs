//! Parts of trajectories the caller gives in memory (the Python package's NumPy arrays), split
//! and cut exactly as a CSV folder's trajectories are: the sizes `validation` and `test` with
//! `split_seed`, or a validation set of the caller's own; windows of `seq_len` every
//! `window_stride` steps; the normalizer fitted on the training trajectories.

use std::path::PathBuf;

use mts3_data::{PartSize, TrajectorySet};

use super::{Located, Part, Splits, draw_sizes, finish};
use crate::config::DataConfig;
use crate::error::Result;

/// The splits of `train` (trajectories named by their row, as `train_what` calls them in
/// messages: "the arrays obs, act") and, where given, the caller's own `validation`
/// trajectories; the parts without their own set are drawn from `train` by `cfg`'s sizes. The
/// channels are named as `[data] channels` says.
pub fn from_trajectories(
    cfg: &DataConfig,
    train: TrajectorySet,
    train_what: &str,
    validation: Option<(TrajectorySet, &str)>,
    default_seq_len: usize,
) -> Result<Splits> {
    let (v, t) = match validation {
        Some(_) => (PartSize::Count(0), cfg.test),
        None => (cfg.validation, cfg.test),
    };
    let (mut parts, mut how) = draw_sizes(cfg, Part::Trajectories(train), train_what, v, t)?;
    for part in [&mut parts.train, &mut parts.validation, &mut parts.test]
        .into_iter()
        .flatten()
    {
        part.file = PathBuf::from(train_what);
    }
    if let Some((set, what)) = validation {
        how.push_str(&format!("; validation: {what}"));
        parts.validation = Some(Located {
            part: Part::Trajectories(set),
            file: PathBuf::from(what),
            key: format!("the validation set ({what})"),
        });
    }
    let splits = finish(cfg, parts, default_seq_len, train_what.to_string(), how)?;
    super::name_splits(cfg, splits)
}
