//! One entry point for a user-given dataset path: a folder of CSV trajectories, an `.npz` in our
//! layout or in the original MTS3 layout, told apart by what is on disk.

use std::path::Path;

use crate::csv_folder::{CsvLayout, load_csv_folder};
use crate::dataset::Dataset;
use crate::error::{DataError, Result};
use crate::npy::{METADATA_KEY, Mts3Npz, Npz, read_dataset_npz, read_mts3_npz};
use crate::trajectory::TrajectorySet;

/// What [`load_path`] found.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub enum Loaded {
    /// A folder of CSV trajectories (still to be split and windowed).
    Trajectories(TrajectorySet),
    /// An `.npz` in our layout.
    Dataset(Dataset),
    /// An `.npz` in the original MTS3 layout (train and test).
    Mts3(Mts3Npz),
}

/// Loads `path`: a folder with [`load_csv_folder`] and `layout`; a file whose archive has
/// `metadata_json` with [`read_dataset_npz`]; one with `train_obs` with [`read_mts3_npz`] at
/// `rate_hz` (the original layout stores no rate).
///
/// # Errors
/// Those of the loader used; [`DataError::Npy`] listing the keys of an `.npz` in neither layout;
/// [`DataError::InvalidParam`] for an MTS3 file without `rate_hz`.
pub fn load_path(
    path: impl AsRef<Path>,
    layout: &CsvLayout,
    rate_hz: Option<f64>,
) -> Result<Loaded> {
    let path = path.as_ref();
    if path.is_dir() {
        return load_csv_folder(path, layout).map(Loaded::Trajectories);
    }
    let npz = Npz::open(path)?;
    if npz.contains(METADATA_KEY) {
        return read_dataset_npz(path).map(Loaded::Dataset);
    }
    if npz.contains("train_obs") {
        let rate = rate_hz.ok_or_else(|| {
            crate::error::invalid(
                "rate_hz",
                format!(
                    "{} is in the original MTS3 layout, which stores no sampling rate: give one",
                    path.display()
                ),
            )
        })?;
        return read_mts3_npz(path, rate).map(Loaded::Mts3);
    }
    let mut names = npz.names();
    names.sort();
    let others = npz.other_members();
    let others = if others.is_empty() {
        String::new()
    } else {
        format!(
            "; members without the .npy suffix, not read as arrays: {others:?} (numpy.savez \
             names them KEY.npy)"
        )
    };
    Err(DataError::Npy {
        path: path.to_owned(),
        key: String::new(),
        reason: format!(
            "neither our layout (`{METADATA_KEY}`, `obs`, …) nor the MTS3 one (`train_obs`, …); \
             keys: {names:?}{others}"
        ),
    })
}
