//! A folder of trajectories as CSV files, in the layout of the Schunk arm data: one subfolder per
//! trajectory holding a states file (`trajectory.csv`, `L` rows), an inputs file (`input.csv`,
//! `L − 1` rows: row `t` acts between states `t` and `t + 1`) and optionally a time file
//! (`time.csv`, `L` rows of seconds), read with the `csv` crate.
//!
//! Subfolders are taken in natural order (`measurement_2` before `measurement_10`); a trajectory's
//! id is its subfolder name. Subfolders without any of the layout's files (`plots/`) are skipped.
//! An inputs file with `L` rows is accepted too: its last row acts after the last state, so it is
//! dropped. Any other row count is a [`DataError::LengthMismatch`].
//! The sampling rate comes from the time files (every step must be within 1 % of the median step,
//! and all trajectories must agree) or from [`CsvLayout::rate_hz`].
//!
//! With headers, the channels are named by the header of the first trajectory's files (unless
//! [`CsvLayout::state_channels`] / [`CsvLayout::input_channels`] name them): a column `angle [rad]`
//! is the channel `angle` in `rad`, an empty cell keeps the default name (`state_2`). Every
//! trajectory's header must be the first one's (the same columns in the same order), and the kept
//! columns' names must differ.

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
    let t = read_csv_table(path, has_headers)?;
    Ok((t.rows, t.cols, t.values))
}

/// A CSV file of numbers as [`read_csv_table`] reads it.
#[derive(Clone, Debug, PartialEq)]
pub struct CsvTable {
    /// Rows of numbers (the header not counted).
    pub rows: usize,
    /// Columns.
    pub cols: usize,
    /// The numbers, row-major.
    pub values: Vec<f32>,
    /// The header's cells, trimmed; `None` for a file read without headers.
    pub header: Option<Vec<String>>,
}

/// Like [`read_csv_matrix`], keeping the header's cells. A header of another column count than
/// the rows is refused (naming line 1).
pub fn read_csv_table(path: &Path, has_headers: bool) -> Result<CsvTable> {
    let (rows, cols, values, header) = read_csv_parts(path, has_headers)?;
    if let Some(h) = &header
        && h.len() != cols
    {
        return Err(DataError::Csv {
            path: path.to_owned(),
            line: 1,
            reason: format!("the header has {} columns, the rows {cols}", h.len()),
        });
    }
    Ok(CsvTable {
        rows,
        cols,
        values,
        header,
    })
}

type CsvParts = (usize, usize, Vec<f32>, Option<Vec<String>>);

/// The first trajectory's headers of states and inputs, and their files.
type FirstHeaders = (Option<Vec<String>>, Option<Vec<String>>, PathBuf, PathBuf);

fn read_csv_parts(path: &Path, has_headers: bool) -> Result<CsvParts> {
    check_regular_file(path)?;
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(has_headers)
        .flexible(true)
        .trim(csv::Trim::All)
        .from_path(path)
        .map_err(|e| csv_err(path, &e))?;
    let header = if has_headers {
        let h = reader.headers().map_err(|e| csv_err(path, &e))?;
        Some(h.iter().map(str::to_owned).collect())
    } else {
        None
    };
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
    Ok((rows, cols.unwrap_or(0), values, header))
}

/// A header cell as a channel: `angle [rad]` is `angle` in `rad`, `angle` has no unit, and an
/// empty cell is `default` (the channel's number).
fn channel_of_header(cell: &str, default: String) -> Channel {
    let cell = cell.trim();
    if let Some(open) = cell.rfind('[')
        && cell.ends_with(']')
        && !cell[..open].trim().is_empty()
    {
        return Channel::new(cell[..open].trim(), cell[open + 1..cell.len() - 1].trim());
    }
    if cell.is_empty() {
        Channel::new(default, "")
    } else {
        Channel::new(cell, "")
    }
}

/// The channels named by the header of the first trajectory's file (`prefix_k` for empty cells).
fn channels_of_header(header: &[String], prefix: &str) -> Vec<Channel> {
    header
        .iter()
        .enumerate()
        .map(|(k, cell)| channel_of_header(cell, format!("{prefix}_{k}")))
        .collect()
}

/// Refuses two kept channels of one name, naming the file whose header gave them and the
/// selection (`selection`: `state_columns` or `input_columns`) that keeps only one.
fn check_unique_names(channels: &[Channel], file: &Path, selection: &str) -> Result<()> {
    for (k, c) in channels.iter().enumerate() {
        if channels[..k].iter().any(|o| o.name == c.name) {
            return Err(DataError::Csv {
                path: file.to_owned(),
                line: 1,
                reason: format!(
                    "the header names two columns `{}`: channels need different names \
                     (rename one in the files, or keep one with {selection})",
                    c.name
                ),
            });
        }
    }
    Ok(())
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

/// A trajectory subfolder: its name (the trajectory's id) and path.
type Subfolder = (String, PathBuf);

/// The trajectory subfolders of `dir` in natural order, and the names of the subfolders skipped
/// because they hold none of the layout's files (a `plots/` or `notes/` folder beside the logs),
/// also in natural order. A subfolder with some of the files but not the states file, or whose
/// states file cannot be read (a broken link, a folder), is kept, so that loading names it: it
/// is a broken trajectory, not a stray folder.
fn subfolders(dir: &Path, layout: &CsvLayout) -> Result<(Vec<Subfolder>, Vec<String>)> {
    let files: Vec<&str> = [
        Some(&layout.states_file),
        layout.inputs_file.as_ref(),
        layout.time_file.as_ref(),
    ]
    .into_iter()
    .flatten()
    .map(String::as_str)
    .collect();
    let io = |source| DataError::Io {
        path: dir.to_owned(),
        source,
    };
    let mut out = Vec::new();
    let mut skipped = Vec::new();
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
            let name = entry.file_name().to_string_lossy().into_owned();
            // `symlink_metadata`: a file that is a dangling link exists, and is named.
            let path = entry.path();
            if files
                .iter()
                .any(|f| std::fs::symlink_metadata(path.join(f)).is_ok())
            {
                out.push((name, path));
            } else {
                skipped.push(name);
            }
        }
    }
    out.sort_by_cached_key(|(name, _)| natural_key(name));
    skipped.sort_by_cached_key(|name| natural_key(name));
    Ok((out, skipped))
}

/// The subfolders of the CSV folder `dir` that [`load_csv_folder`] skips because they hold none
/// of the files of `layout`, in natural order (for the caller's one warning line).
///
/// # Errors
/// [`DataError::Io`] for a folder that cannot be listed or a link that cannot be followed.
pub fn skipped_subfolders(dir: impl AsRef<Path>, layout: &CsvLayout) -> Result<Vec<String>> {
    Ok(subfolders(dir.as_ref(), layout)?.1)
}

/// The warning line for the subfolders skipped by [`load_csv_folder`] (`None` for none):
/// `skipped 2 subfolders without trajectory.csv: notes, plots`.
pub fn skipped_warning(skipped: &[String], states_file: &str) -> Option<String> {
    const NAMED: usize = 5;
    let (n, more) = (skipped.len(), skipped.len().saturating_sub(NAMED));
    (n > 0).then(|| {
        format!(
            "skipped {n} subfolder{} without {states_file}: {}{}",
            if n == 1 { "" } else { "s" },
            skipped[..n.min(NAMED)].join(", "),
            if more > 0 {
                format!(" and {more} more")
            } else {
                String::new()
            }
        )
    })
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
/// [`DataError::Empty`] for a folder without trajectory subfolders. Subfolders without the
/// states file are skipped ([`skipped_subfolders`] names them).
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
    let (folders, skipped) = subfolders(dir, layout)?;
    if folders.is_empty() {
        return Err(DataError::Empty {
            what: match skipped_warning(&skipped, &layout.states_file) {
                None => format!("trajectory folder {} (no subfolders)", dir.display()),
                Some(w) => format!(
                    "trajectory folder {}: no subfolder holds {} ({w})",
                    dir.display(),
                    layout.states_file
                ),
            },
        });
    }
    let mut first = FirstSeen::default();
    let mut trajectories = Vec::with_capacity(folders.len());
    for (name, path) in &folders {
        trajectories.push(read_trajectory(
            name,
            path,
            layout,
            &folders[0].0,
            &mut first,
        )?);
    }
    let rate_hz = match (first.rate, layout.rate_hz) {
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
    let headers = first
        .headers
        .unwrap_or((None, None, PathBuf::new(), PathBuf::new()));
    let (ds, da) = first.dims.unwrap_or((0, 0));
    name_and_select(trajectories, layout, headers, (ds, da), rate_hz, dir)
}

/// What the first trajectory of a folder fixed and every other one must repeat: its headers
/// (states, inputs, with their files), its column counts, and its rate (with its time file).
#[derive(Default)]
struct FirstSeen {
    headers: Option<FirstHeaders>,
    dims: Option<(usize, usize)>,
    rate: Option<(f64, PathBuf)>,
}

/// One trajectory subfolder: its states, inputs and (if the layout has one) time file, checked
/// against each other and against the first trajectory (`first_name`, what it fixed in
/// `first`).
fn read_trajectory(
    name: &str,
    path: &Path,
    layout: &CsvLayout,
    first_name: &str,
    first: &mut FirstSeen,
) -> Result<Trajectory> {
    let sp = path.join(&layout.states_file);
    let st = read_csv_table(&sp, layout.has_headers)?;
    let (len, ds, states) = (st.rows, st.cols, st.values);
    let (act_rows, da, mut actions, ap, act_header) = match &layout.inputs_file {
        Some(f) => {
            let ap = path.join(f);
            let t = read_csv_table(&ap, layout.has_headers)?;
            (t.rows, t.cols, t.values, ap, t.header)
        }
        None => (len.saturating_sub(1), 0, Vec::new(), sp.clone(), None),
    };
    match &first.headers {
        None => first.headers = Some((st.header, act_header, sp.clone(), ap.clone())),
        Some((s0, a0, _, _)) => {
            for (p, got, want) in [(&sp, &st.header, s0), (&ap, &act_header, a0)] {
                if got != want {
                    return Err(DataError::Csv {
                        path: p.clone(),
                        line: 1,
                        reason: format!(
                            "header `{}` differs from the first trajectory's ({first_name}) `{}`",
                            got.as_deref().unwrap_or_default().join(","),
                            want.as_deref().unwrap_or_default().join(",")
                        ),
                    });
                }
            }
        }
    }
    match first.dims {
        None => first.dims = Some((ds, da)),
        Some((ds0, da0)) => {
            for (p, got, want) in [(&sp, ds, ds0), (&ap, da, da0)] {
                if got != want {
                    return Err(DataError::Csv {
                        path: p.clone(),
                        line: 1,
                        reason: format!(
                            "{got} columns, but the first trajectory ({first_name}) has {want}"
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
        match &first.rate {
            None => first.rate = Some((r, tp)),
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
    Trajectory::new(name.to_string(), states, ds, actions, da)
}

/// The loaded trajectories as a set: channel names from the layout, else the headers, else
/// numbered; then the layout's column selections, and names that must differ checked.
fn name_and_select(
    trajectories: Vec<Trajectory>,
    layout: &CsvLayout,
    (state_header, input_header, state_file, input_file): FirstHeaders,
    (ds, da): (usize, usize),
    rate_hz: f64,
    dir: &Path,
) -> Result<TrajectorySet> {
    let names = |given: &Option<Vec<Channel>>,
                 header: &Option<Vec<String>>,
                 prefix: &str,
                 n: usize,
                 what: &'static str| match (given, header) {
        (Some(c), _) if c.len() == n => Ok(c.clone()),
        (Some(c), _) => Err(invalid(
            what,
            format!("{} names for {n} columns in the files", c.len()),
        )),
        (None, Some(h)) => Ok(channels_of_header(h, prefix)),
        (None, None) => Ok(Channel::numbered(prefix, n, "")),
    };
    let meta = Metadata::new(
        names(
            &layout.state_channels,
            &state_header,
            "state",
            ds,
            "state_channels",
        )?,
        names(
            &layout.input_channels,
            &input_header,
            "input",
            da,
            "input_channels",
        )?,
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
    let set = if layout.state_columns.is_none() && layout.input_columns.is_none() {
        set
    } else {
        set.select_channels(&states, &inputs)?
    };
    if layout.state_channels.is_none() && state_header.is_some() {
        check_unique_names(&set.metadata().obs_channels, &state_file, "state_columns")?;
    }
    if layout.input_channels.is_none() && input_header.is_some() {
        check_unique_names(&set.metadata().act_channels, &input_file, "input_columns")?;
    }
    Ok(set)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_cells_name_channels_with_units() {
        assert_eq!(
            channel_of_header(" shoulder [deg] ", "state_0".into()),
            Channel::new("shoulder", "deg")
        );
        assert_eq!(
            channel_of_header("force", "state_1".into()),
            Channel::new("force", "")
        );
        assert_eq!(
            channel_of_header("", "state_2".into()),
            Channel::new("state_2", "")
        );
        // A bracket alone is a name, not a unit without one.
        assert_eq!(
            channel_of_header("[x]", "state_3".into()),
            Channel::new("[x]", "")
        );
    }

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
