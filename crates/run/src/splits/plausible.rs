//! Implausible values ([`mts3_data::outliers`]) anywhere in the parts, refused (or warned about)
//! with the file, line and column where they were read; scales from the training part.

use std::path::Path;

use mts3_data::{Dataset, TrajectorySet, find_outliers, robust_scales};

use super::{Part, data_error};
use crate::config::{DataConfig, OutlierAction};
use crate::error::{Error, Result};

/// One part to check: its name, the file or folder it was read from, its data.
pub(super) struct Checked<'a> {
    pub what: &'static str,
    pub file: &'a Path,
    pub data: &'a Part,
}

/// The robust scales of the training part's observations and actions, and the check of a
/// limit (`[data] outlier_spreads`); `None` when the check is off.
fn outlier_limit(cfg: &DataConfig) -> Result<Option<f64>> {
    let limit = cfg.outlier_spreads;
    if !(limit.is_finite() && limit >= 0.0) {
        return Err(data_error(format!(
            "outlier_spreads = {limit}: must be a number ≥ 0 (0: no check)"
        )));
    }
    Ok((limit > 0.0).then_some(limit))
}

/// Refuses (or warns about) an implausible value in any of `parts` (the first is the training
/// part, whose robust scales are the reference).
pub(super) fn check(cfg: &DataConfig, parts: &[Checked<'_>]) -> Result<()> {
    let Some(limit) = outlier_limit(cfg)? else {
        return Ok(());
    };
    let Some(train) = parts.first() else {
        return Ok(());
    };
    for actions in [false, true] {
        let channels = match train.data {
            Part::Trajectories(t) => t.metadata(),
            Part::Windows(d) => d.metadata(),
        };
        let channels = if actions {
            &channels.act_channels
        } else {
            &channels.obs_channels
        };
        let scales = robust_scales(rows(train.data, actions), channels.len());
        // Every part's rows in one list, each chunk knowing its part: the first implausible
        // value is named, with the count over all parts.
        let mut chunks = Vec::new();
        let mut owner = Vec::new();
        for (k, p) in parts.iter().enumerate() {
            let r = rows(p.data, actions);
            owner.extend((0..r.len()).map(|c| (k, c)));
            chunks.extend(r);
        }
        let (Some(o), count) = find_outliers(chunks, &scales, limit) else {
            continue;
        };
        let (k, chunk) = owner[o.chunk];
        let p = &parts[k];
        let kind = if actions { "action" } else { "observation" };
        let place = match p.data {
            Part::Trajectories(set) if p.file.is_dir() => {
                let id = set.trajectories()[chunk].id();
                let (file, selection) = if actions {
                    (&cfg.csv.inputs_file, &cfg.csv.input_columns)
                } else {
                    (&cfg.csv.states_file, &cfg.csv.state_columns)
                };
                let column = selection
                    .as_ref()
                    .and_then(|s| s.get(o.channel).copied())
                    .unwrap_or(o.channel)
                    + 1;
                let line = o.row + 1 + usize::from(cfg.csv.has_headers);
                format!(
                    "{}:{line}: column {column}",
                    p.file.join(id).join(file).display()
                )
            }
            Part::Trajectories(set) => format!(
                "{}: trajectory {}, step {}, {kind} channel {}",
                p.file.display(),
                set.trajectories()[chunk].id(),
                o.row,
                o.channel + 1
            ),
            Part::Windows(_) => format!(
                "{}: {} sequence {chunk}, step {}, {kind} channel {}",
                p.file.display(),
                if p.what == "train" {
                    "training"
                } else {
                    p.what
                },
                o.row,
                o.channel + 1
            ),
        };
        implausible(cfg, &place, &o, &scales, channels, count, limit)?;
    }
    Ok(())
}

/// The states (or actions) of every trajectory, or the observations (or actions) of every
/// sequence.
fn rows(part: &Part, actions: bool) -> Vec<&[f32]> {
    match part {
        Part::Trajectories(set) => trajectory_rows(set, actions),
        Part::Windows(d) => sequence_rows(d, actions),
    }
}

fn trajectory_rows(set: &TrajectorySet, actions: bool) -> Vec<&[f32]> {
    set.trajectories()
        .iter()
        .map(|t| if actions { t.actions() } else { t.states() })
        .collect()
}

fn sequence_rows(d: &Dataset, actions: bool) -> Vec<&[f32]> {
    let (v, dim) = if actions {
        (d.act(), d.act_dim())
    } else {
        (d.obs(), d.obs_dim())
    };
    v.chunks((d.seq_len() * dim).max(1)).collect()
}

/// The error (or, with `outliers = "warn"`, the warning line) for the implausible value `o`.
fn implausible(
    cfg: &DataConfig,
    place: &str,
    o: &mts3_data::Outlier,
    scales: &[mts3_data::RobustScale],
    channels: &[mts3_data::Channel],
    count: usize,
    limit: f64,
) -> Result<()> {
    let s = scales[o.channel];
    let name = channels
        .get(o.channel)
        .map_or(String::new(), |c| format!(" ({})", c.name));
    let others = match count {
        0 | 1 => String::new(),
        n => format!(", and {} more such values", n - 1),
    };
    let what = format!(
        "{place}: the value {} is implausible for its channel{name}: {:.3e} robust spreads from \
         its median {:.4} in the training split (spread {:.4}; the limit is [data] \
         outlier_spreads = {limit}){others}",
        o.value, o.spreads, s.median, s.spread
    );
    match cfg.outliers {
        OutlierAction::Refuse => Err(Error::Data(mts3_data::DataError::Implausible {
            reason: format!(
                "{what}; fix the file, or set [data] outliers = \"warn\" to train on it"
            ),
        })),
        OutlierAction::Warn => {
            crate::warnings::warn(what);
            Ok(())
        }
    }
}
