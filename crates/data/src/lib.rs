//! # mts3-data
//!
//! Trajectory datasets for MTS3 (Shaj et al., NeurIPS 2023): the [`Dataset`] type every model and
//! simulator crate exchanges, variable-length [`TrajectorySet`]s and their windowing.
//!
//! ```
//! use mts3_data::{Channel, Dataset, Metadata};
//!
//! // Two sequences of three steps, one observation and one action channel.
//! let meta = Metadata::new(
//!     vec![Channel::new("x", "m")],
//!     vec![Channel::new("u", "N")],
//!     100.0,
//!     "doc example",
//! );
//! let obs = vec![0.0, 1.0, 2.0, 10.0, 11.0, 12.0];
//! let targets = vec![1.0, 2.0, 3.0, 11.0, 12.0, 13.0];
//! let act = vec![0.5; 6];
//! let data = Dataset::new(2, 3, obs, act, targets, meta)?;
//! assert_eq!(data.sequence_obs(1), &[10.0, 11.0, 12.0]);
//! # Ok::<(), mts3_data::DataError>(())
//! ```

pub mod batch;
pub mod csv_folder;
pub mod dataset;
pub mod error;
pub mod mask;
pub mod normalize;
pub mod npy;
pub mod paths;
pub mod schunk;
pub mod split;
pub mod trajectory;

pub use batch::{Batch, BatchSampler};
pub use csv_folder::{CsvLayout, load_csv_folder, read_csv_matrix};
pub use dataset::{Channel, Dataset, Metadata};
pub use error::{DataError, Result};
pub use mask::{Curriculum, Mask, MaskSampler, TrainMaskConfig, TrainMaskParams, eval_mask};
pub use normalize::{ChannelStats, Normalizer};
pub use npy::{
    Array, Mts3Npz, Npz, read_dataset_npz, read_mts3_npz, read_npy, write_dataset_npz,
    write_mts3_npz, write_npy, write_npz,
};
pub use paths::{resolve_path, schunk_dir, schunk_dir_for_test, schunk_split_file};
pub use schunk::{SchunkSplit, SchunkSplitFile, load_schunk, load_schunk_split};
pub use split::{Split, SplitFractions, split_indices};
pub use trajectory::{Trajectory, TrajectorySet, WindowOrigin};
