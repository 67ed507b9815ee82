//! The Schunk 6-DoF arm data (Liu & Althoff, IROS 2018; `shared/data/schunk-arm`, CC0) and the
//! project's fixed split of it (`shared/data/schunk-split.json`).
//!
//! 100 trajectories `measurement_1 … measurement_100` of 234–1088 states at 250 Hz: 12 state
//! channels (6 joint angles in rad, then 6 angular velocities in rad/s) and 6 input channels
//! (motor torques). The partially observed setting of the paper observes the angles only.

use std::path::Path;

use serde::Deserialize;

use crate::csv_folder::{CsvLayout, load_csv_folder};
use crate::dataset::{Channel, Dataset};
use crate::error::Result;
use crate::normalize::Normalizer;
use crate::split::Split;
use crate::trajectory::TrajectorySet;

/// Sampling rate of the Schunk data.
pub const SCHUNK_RATE_HZ: f64 = 250.0;
/// Steps per sequence of the split file's windows (`T + 1 = 451` states).
pub const SCHUNK_SEQ_LEN: usize = 450;
/// Stride between windows of the split file.
pub const SCHUNK_STRIDE: usize = 75;
/// Slow-scale window length for 250 Hz by the paper's rule `H · Δt ≈ 0.3 s`.
pub const SCHUNK_WINDOW_LEN: usize = 75;
/// State channels that are angles (observed in the partially observed setting).
pub const SCHUNK_ANGLES: [usize; 6] = [0, 1, 2, 3, 4, 5];

/// Names and units of the 12 state channels.
pub fn schunk_state_channels() -> Vec<Channel> {
    (1..=6)
        .map(|j| Channel::new(format!("angle_{j}"), "rad"))
        .chain((1..=6).map(|j| Channel::new(format!("velocity_{j}"), "rad/s")))
        .collect()
}

/// Names and units of the 6 input channels. The data's readme calls them motor torques without
/// a unit; we record `N m`.
pub fn schunk_input_channels() -> Vec<Channel> {
    (1..=6)
        .map(|j| Channel::new(format!("torque_{j}"), "N m"))
        .collect()
}

/// The CSV layout of the Schunk folder, with channel names.
pub fn schunk_layout() -> CsvLayout {
    CsvLayout {
        state_channels: Some(schunk_state_channels()),
        input_channels: Some(schunk_input_channels()),
        rate_hz: Some(SCHUNK_RATE_HZ),
        ..CsvLayout::default()
    }
}

/// Loads all trajectories of the Schunk folder `dir`, all 12 state and 6 input channels.
///
/// # Errors
/// As [`load_csv_folder`].
pub fn load_schunk(dir: impl AsRef<Path>) -> Result<TrajectorySet> {
    load_csv_folder(dir, &schunk_layout())
}

/// The split file: measurement numbers per part (plus free text).
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct SchunkSplitFile {
    /// Description of the protocol.
    #[serde(default)]
    pub about: String,
    /// Measurement numbers of the training trajectories.
    pub train: Vec<u32>,
    /// Measurement numbers of the validation trajectories.
    pub validation: Vec<u32>,
    /// Measurement numbers of the test trajectories.
    pub test: Vec<u32>,
}

impl SchunkSplitFile {
    /// Reads and parses a split file.
    ///
    /// # Errors
    /// [`DataError::Io`](crate::DataError::Io) if unreadable, [`DataError::Json`](crate::DataError::Json) if malformed.
    pub fn read(path: impl AsRef<Path>) -> Result<Self> {
        crate::split::read_json(path.as_ref(), |e| e.to_string())
    }

    fn ids(nums: &[u32]) -> Vec<String> {
        nums.iter().map(|n| format!("measurement_{n}")).collect()
    }
}

/// The Schunk data prepared exactly as the split file describes.
#[derive(Clone, Debug, PartialEq)]
pub struct SchunkSplit {
    /// Windows in data units: observations the 6 angles, actions the 6 torques, targets the next
    /// angles; `T = 450`, stride 75, each part from its own trajectories.
    pub raw: Split<Dataset>,
    /// The same windows normalized with [`normalizer`](Self::normalizer).
    pub normalized: Split<Dataset>,
    /// Per-channel mean / population std over all angle rows and all torque rows of the
    /// training trajectories (targets share the angle statistics).
    pub normalizer: Normalizer,
}

/// Loads the Schunk folder and applies the split file: trajectories per part by measurement
/// number, angles observed (velocities hidden), windows of 451 states with stride 75 in order
/// (shorter trajectories give none), normalization fitted on the training trajectories.
///
/// # Errors
/// As [`load_schunk`] and [`SchunkSplitFile::read`]; [`DataError::InvalidParam`](crate::DataError::InvalidParam) for a
/// measurement number not in the folder or listed twice; [`DataError::Empty`](crate::DataError::Empty) /
/// [`DataError::TooShort`](crate::DataError::TooShort) for a part without any window.
pub fn load_schunk_split(
    dir: impl AsRef<Path>,
    split_file: impl AsRef<Path>,
) -> Result<SchunkSplit> {
    let split = SchunkSplitFile::read(split_file)?;
    let set = load_schunk(dir)?.select_channels(&SCHUNK_ANGLES, &[0, 1, 2, 3, 4, 5])?;
    let parts = set.split_by_ids(
        &SchunkSplitFile::ids(&split.train),
        &SchunkSplitFile::ids(&split.validation),
        &SchunkSplitFile::ids(&split.test),
    )?;
    let normalizer = Normalizer::fit_trajectories(&parts.train)?;
    let raw = parts.try_map(|p, what| {
        p.windows(SCHUNK_SEQ_LEN, SCHUNK_STRIDE).map(|d| {
            let text = format!("Schunk arm, {what} split; {}", d.provenance());
            d.with_provenance(text)
        })
    })?;
    let normalized = raw.clone().try_map(|d, _| normalizer.normalize(&d))?;
    Ok(SchunkSplit {
        raw,
        normalized,
        normalizer,
    })
}
