//! A folder of trajectories as CSV files, in the layout of the Schunk arm data: one subfolder per
//! trajectory holding a states file (`trajectory.csv`, `L` rows), an inputs file (`input.csv`,
//! `L − 1` rows: row `t` acts between states `t` and `t + 1`) and optionally a time file
//! (`time.csv`, `L` rows of seconds), read with the `csv` crate.
//!
//! Subfolders are taken in natural order (`measurement_2` before `measurement_10`); a trajectory's
//! id is its subfolder name. An inputs file with `L` rows is accepted too: its last row acts after
//! the last state, so it is dropped. Any other row count is a [`DataError::LengthMismatch`].
//! The sampling rate comes from the time files (every step must be within 1 % of the median step,
//! and all trajectories must agree) or from [`CsvLayout::rate_hz`].

use std::path::{Path, PathBuf};

use crate::dataset::{Channel, Metadata, check_selection};
use crate::error::{DataError, Result, invalid};
use crate::trajectory::{Trajectory, TrajectorySet};

/// How a CSV trajectory folder is laid out.
#[derive(Clone, Debug, PartialEq)]
pub struct CsvLayout {
    /// File of states in each subfolder.
    pub states_file: String,
    /// File of inputs (actions) in each subfolder; `None` for autonomous data.
    pub inputs_file: Option<String>,
    /// File of time stamps (seconds) in each subfolder; `None` to use [`rate_hz`](Self::rate_hz).
    pub time_file: Option<String>,
    /// Whether each file starts with a header row (skipped).
    pub has_headers: bool,
    /// State columns to keep, in order (`None`: all).
    pub state_columns: Option<Vec<usize>>,
    /// Input columns to keep, in order (`None`: all).
    pub input_columns: Option<Vec<usize>>,
    /// Names and units of *all* state columns of the file (`None`: `state_0`, … without units).
    pub state_channels: Option<Vec<Channel>>,
    /// Names and units of *all* input columns of the file (`None`: `input_0`, …).
    pub input_channels: Option<Vec<Channel>>,
    /// Sampling rate; required when there is no time file, checked against it otherwise.
    pub rate_hz: Option<f64>,
}

impl Default for CsvLayout {
    /// The Schunk layout without names: `trajectory.csv`, `input.csv`, `time.csv`, no headers,
    /// all columns.
    fn default() -> Self {
        Self {
            states_file: "trajectory.csv".into(),
            inputs_file: Some("input.csv".into()),
            time_file: Some("time.csv".into()),
            has_headers: false,
            state_columns: None,
            input_columns: None,
            state_channels: None,
            input_channels: None,
            rate_hz: None,
        }
    }
}

/// Reads a headerless or headed CSV of numbers: returns `(rows, columns, values row-major)`.
/// Every row must have the same number of fields; every field must parse as a finite number.
pub fn read_csv_matrix(path: &Path, has_headers: bool) -> Result<(usize, usize, Vec<f32>)> {
    check_regular_file(path)?;
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(has_headers)
        .flexible(true)
        .trim(csv::Trim::All)
        .from_path(path)
        .map_err(|e| csv_err(path, &e))?;
    let mut values = Vec::new();
    let mut cols = None;
    let mut rows = 0;
    let mut record = csv::StringRecord::new();
    loop {
        match reader.read_record(&mut record) {
            Ok(false) => break,
            Ok(true) => {}
            Err(e) => return Err(csv_err(path, &e)),
        }
        let line = record.position().map_or(0, csv::Position::line);
        let expected = *cols.get_or_insert(record.len());
        if record.len() != expected {
            return Err(DataError::Csv {
                path: path.to_owned(),
                line,
                reason: format!(
                    "{} fields, expected {expected} like the first row",
                    record.len()
                ),
            });
        }
        for (c, field) in record.iter().enumerate() {
            let v: f32 = field.parse().map_err(|_| DataError::Csv {
                path: path.to_owned(),
                line,
                reason: format!("column {}: `{field}` is not a number", c + 1),
            })?;
            if !v.is_finite() {
                return Err(DataError::NonFinite {
                    what: path.display().to_string(),
                    location: format!("line {line}, column {}", c + 1),
                    value: f64::from(v),
                });
            }
            values.push(v);
        }
        rows += 1;
    }
    if rows == 0 {
        return Err(DataError::Empty {
            what: format!("CSV file {}", path.display()),
        });
    }
    Ok((rows, cols.unwrap_or(0), values))
}

/// Refuses what is not a regular file (after following symbolic links), saying what it is: a
/// missing file, a folder, a FIFO or device, a broken link or a loop of links.
fn check_regular_file(path: &Path) -> Result<()> {
    let not_a_file = |reason: &str| DataError::Io {
        path: path.to_owned(),
        source: std::io::Error::new(std::io::ErrorKind::InvalidInput, reason.to_string()),
    };
    match std::fs::metadata(path) {
        Ok(m) if m.is_file() => Ok(()),
        Ok(m) if m.is_dir() => Err(not_a_file("is a folder, not a CSV file")),
        Ok(_) => Err(not_a_file(
            "is not a regular file (a FIFO, socket or device), not a CSV file",
        )),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            if std::fs::symlink_metadata(path).is_ok() {
                Err(not_a_file("is a symbolic link to nothing"))
            } else {
                Err(not_a_file("missing file"))
            }
        }
        Err(e) => Err(DataError::Io {
            path: path.to_owned(),
            source: e,
        }),
    }
}

fn csv_err(path: &Path, e: &csv::Error) -> DataError {
    DataError::Csv {
        path: path.to_owned(),
        line: e.position().map_or(0, csv::Position::line),
        reason: e.to_string(),
    }
}

/// Natural sort key: (name without trailing digits, trailing number, name).
fn natural_key(name: &str) -> (String, u64, String) {
    let stem = name.trim_end_matches(|c: char| c.is_ascii_digit());
    let num = name[stem.len()..].parse().unwrap_or(0);
    (stem.to_owned(), num, name.to_owned())
}

/// The trajectory subfolders of `dir`, in natural order.
fn subfolders(dir: &Path) -> Result<Vec<(String, PathBuf)>> {
    let io = |source| DataError::Io {
        path: dir.to_owned(),
        source,
    };
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io)? {
        let entry = entry.map_err(io)?;
        // Symbolic links to folders are followed (a folder of links to trajectories elsewhere
        // is a layout users make); a link that leads nowhere is named, not skipped.
        let kind = entry.file_type().map_err(io)?;
        let is_dir = if kind.is_symlink() {
            match std::fs::metadata(entry.path()) {
                Ok(m) => m.is_dir(),
                Err(source) => {
                    return Err(DataError::Io {
                        path: entry.path(),
                        source: std::io::Error::new(
                            source.kind(),
                            format!("a symbolic link that cannot be followed ({source})"),
                        ),
                    });
                }
            }
        } else {
            kind.is_dir()
        };
        if is_dir {
            out.push((
                entry.file_name().to_string_lossy().into_owned(),
                entry.path(),
            ));
        }
    }
    out.sort_by_cached_key(|(name, _)| natural_key(name));
    Ok(out)
}

/// Rate implied by a time column: `1 / median step`, every step within 1 % of the median.
fn rate_from_times(path: &Path, times: &[f32]) -> Result<f64> {
    if times.len() < 2 {
        return Err(DataError::TooShort {
            what: format!("time file {}", path.display()),
            len: times.len(),
            required: 2,
        });
    }
    let steps: Vec<f64> = times
        .windows(2)
        .map(|w| f64::from(w[1]) - f64::from(w[0]))
        .collect();
    let mut sorted = steps.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    if median <= 0.0 {
        return Err(DataError::Csv {
            path: path.to_owned(),
            line: 2,
            reason: "time stamps do not increase".into(),
        });
    }
    if let Some(k) = steps
        .iter()
        .position(|s| (s - median).abs() > 0.01 * median)
    {
        return Err(DataError::Csv {
            path: path.to_owned(),
            line: k as u64 + 2,
            reason: format!(
                "time step {} s differs from the median step {median} s by more than 1 % (non-uniform sampling)",
                steps[k]
            ),
        });
    }
    Ok(1.0 / median)
}

/// Loads every trajectory subfolder of `dir` with `layout`.
///
/// # Errors
/// [`DataError::Io`] for a missing folder or file; [`DataError::Csv`] naming file and line for a
/// ragged row, a wrong column count (against the first trajectory) or a non-number;
/// [`DataError::NonFinite`] for NaN/inf; [`DataError::LengthMismatch`] when states, inputs and
/// times disagree in length; [`DataError::InvalidParam`] for a bad column selection or rate;
/// [`DataError::Empty`] for a folder without trajectory subfolders.
pub fn load_csv_folder(dir: impl AsRef<Path>, layout: &CsvLayout) -> Result<TrajectorySet> {
    let dir = dir.as_ref();
    if !dir.is_dir() {
        return Err(DataError::Io {
            path: dir.to_owned(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such folder"),
        });
    }
    if layout.time_file.is_none() && layout.rate_hz.is_none() {
        return Err(invalid(
            "rate_hz",
            "needed when the layout has no time file",
        ));
    }
    let folders = subfolders(dir)?;
    if folders.is_empty() {
        return Err(DataError::Empty {
            what: format!("trajectory folder {} (no subfolders)", dir.display()),
        });
    }
    let mut dims: Option<(usize, usize)> = None;
    let mut rate: Option<(f64, PathBuf)> = None;
    let mut trajectories = Vec::with_capacity(folders.len());
    for (name, path) in &folders {
        let sp = path.join(&layout.states_file);
        let (len, ds, states) = read_csv_matrix(&sp, layout.has_headers)?;
        let (act_rows, da, mut actions, ap) = match &layout.inputs_file {
            Some(f) => {
                let ap = path.join(f);
                let (r, c, v) = read_csv_matrix(&ap, layout.has_headers)?;
                (r, c, v, ap)
            }
            None => (len.saturating_sub(1), 0, Vec::new(), sp.clone()),
        };
        match dims {
            None => dims = Some((ds, da)),
            Some((ds0, da0)) => {
                for (p, got, want) in [(&sp, ds, ds0), (&ap, da, da0)] {
                    if got != want {
                        return Err(DataError::Csv {
                            path: p.clone(),
                            line: 1,
                            reason: format!(
                                "{got} columns, but the first trajectory ({}) has {want}",
                                folders[0].0
                            ),
                        });
                    }
                }
            }
        }
        if act_rows == len && da > 0 {
            actions.truncate((len - 1) * da);
        } else if act_rows + 1 != len {
            return Err(DataError::LengthMismatch {
                what: format!("{} vs {}", sp.display(), ap.display()),
                obs: len,
                act: act_rows,
                expected: len.saturating_sub(1),
            });
        }
        if let Some(f) = &layout.time_file {
            let tp = path.join(f);
            let (rows, cols, times) = read_csv_matrix(&tp, layout.has_headers)?;
            if cols != 1 {
                return Err(DataError::Csv {
                    path: tp,
                    line: 1,
                    reason: format!("{cols} columns, a time file has 1"),
                });
            }
            if rows != len {
                return Err(DataError::LengthMismatch {
                    what: format!("{} vs {}", sp.display(), tp.display()),
                    obs: len,
                    act: rows,
                    expected: len,
                });
            }
            let r = rate_from_times(&tp, &times)?;
            match &rate {
                None => rate = Some((r, tp)),
                Some((r0, p0)) if (r - r0).abs() > 0.01 * r0 => {
                    return Err(DataError::Csv {
                        path: tp,
                        line: 1,
                        reason: format!("rate {r} Hz differs from {r0} Hz of {}", p0.display()),
                    });
                }
                Some(_) => {}
            }
        }
        trajectories.push(Trajectory::new(name.clone(), states, ds, actions, da)?);
    }
    let (ds, da) = dims.unwrap_or((0, 0));
    let rate_hz = match (rate, layout.rate_hz) {
        (Some((r, p)), Some(given)) => {
            if (r - given).abs() > 0.01 * given {
                return Err(DataError::Csv {
                    path: p,
                    line: 1,
                    reason: format!("time stamps give {r} Hz but the layout says {given} Hz"),
                });
            }
            given
        }
        (Some((r, _)), None) => r,
        (None, Some(given)) => given,
        (None, None) => unreachable!("checked above"),
    };
    let names =
        |given: &Option<Vec<Channel>>, prefix: &str, n: usize, what: &'static str| match given {
            Some(c) if c.len() == n => Ok(c.clone()),
            Some(c) => Err(invalid(
                what,
                format!("{} names for {n} columns in the files", c.len()),
            )),
            None => Ok(Channel::numbered(prefix, n, "")),
        };
    let meta = Metadata::new(
        names(&layout.state_channels, "state", ds, "state_channels")?,
        names(&layout.input_channels, "input", da, "input_channels")?,
        rate_hz,
        format!("CSV trajectory folder {}", dir.display()),
    );
    let set = TrajectorySet::new(trajectories, meta)?;
    let states: Vec<usize> = match &layout.state_columns {
        Some(c) => {
            check_selection("state_columns", c, ds)?;
            c.clone()
        }
        None => (0..ds).collect(),
    };
    let inputs: Vec<usize> = match &layout.input_columns {
        Some(c) => {
            if !c.is_empty() {
                check_selection("input_columns", c, da)?;
            }
            c.clone()
        }
        None => (0..da).collect(),
    };
    if layout.state_columns.is_none() && layout.input_columns.is_none() {
        Ok(set)
    } else {
        set.select_channels(&states, &inputs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn natural_order() {
        let mut v = vec!["m_10", "m_2", "m_1", "a"];
        v.sort_by_key(|n| natural_key(n));
        assert_eq!(v, ["a", "m_1", "m_2", "m_10"]);
    }

    #[test]
    fn rate_from_uniform_and_jittery_times() {
        let p = Path::new("t.csv");
        let t: Vec<f32> = (0..10).map(|k| k as f32 * 0.004).collect();
        assert!((rate_from_times(p, &t).unwrap() - 250.0).abs() < 0.01);
        let mut bad = t.clone();
        bad[5] += 0.001;
        let e = rate_from_times(p, &bad).unwrap_err();
        assert!(matches!(e, DataError::Csv { line: 6, .. }), "{e}");
    }
}
