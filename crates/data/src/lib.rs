//! # mts3-data
//!
//! Trajectory data for MTS3 (Shaj et al., *Multi Time Scale World Models*, NeurIPS 2023): the
//! [`Dataset`] every model and simulator crate exchanges, and everything between a user's log
//! files and a training batch.
//!
//! | step | items |
//! |---|---|
//! | load | [`load_csv_folder`] (Schunk layout: [`load_schunk`]), [`read_dataset_npz`], [`read_mts3_npz`], [`read_npy`], any of them by path: [`load_path`]; the path from a flag or environment variable: [`resolve_path`], [`schunk_dir`] |
//! | variable length | [`Trajectory`], [`TrajectorySet`]: channel selection, splits by trajectory ([`TrajectorySet::split_random`], [`TrajectorySet::split_by_ids`]), windowing ([`TrajectorySet::windows`]) |
//! | fixed length | [`Dataset`]: `N × T × D` contiguous `f32` observations, actions, targets |
//! | normalize | [`Normalizer`] fitted on training data only, serde-serializable |
//! | mask | [`MaskSampler`] + [`Curriculum`] for training (docs/math.md §13), [`eval_mask`] (docs/math.md (M49)) |
//! | batch | [`BatchSampler`] (seeded shuffle), [`Batch`] (time-major `T × B × D`) |
//! | write | [`write_dataset_npz`], [`write_mts3_npz`], [`write_npy`], [`write_npz`] |
//!
//! The Schunk arm protocol of `schunk-split.json` is [`load_schunk_split`]. Every failure on
//! user data is a [`DataError`] naming the file and line, the npz key or the position; every
//! random draw comes from an explicit seed.
//!
//! ```
//! use mts3_data::{
//!     Batch, BatchSampler, Channel, MaskSampler, Metadata, Normalizer, SplitFractions,
//!     TrainMaskConfig, Trajectory, TrajectorySet,
//! };
//!
//! // Ten logs of different lengths: one state channel (a ramp), one action channel.
//! let trajectories = (0..10)
//!     .map(|i| {
//!         let len = 20 + i;
//!         let states = (0..len).map(|t| t as f32 * 0.1).collect();
//!         let actions = vec![1.0; len - 1];
//!         Trajectory::new(format!("log_{i}"), states, 1, actions, 1)
//!     })
//!     .collect::<Result<Vec<_>, _>>()?;
//! let meta = Metadata::new(vec![Channel::new("x", "m")], vec![Channel::new("u", "N")], 100.0, "doc");
//! let set = TrajectorySet::new(trajectories, meta)?;
//!
//! // Split by trajectory, fit the normalizer on training logs, cut windows of T = 12 steps.
//! let split = set.split_random(SplitFractions::default(), 7)?;
//! let norm = Normalizer::fit_trajectories(&split.train)?;
//! let train = norm.normalize(&split.train.windows(12, 4)?)?;
//!
//! // One epoch of batches of 8 with imputation masks (windows of H = 4 steps).
//! let mut batches = BatchSampler::new(train.n_sequences(), 8, true, 1)?;
//! let mut masks = MaskSampler::new(TrainMaskConfig::paper(4).check()?, 2);
//! let mut batch = Batch::default();
//! for indices in batches.epoch() {
//!     batch.gather_into(&train, indices)?;
//!     let mask = masks.sample(batch.batch(), batch.seq_len(), 0.05)?;
//!     assert_eq!(batch.obs_step(0).len(), batch.batch()); // step 0, B × D_obs
//!     assert!(mask.step(0).len() == batch.batch());
//! }
//! # Ok::<(), mts3_data::DataError>(())
//! ```
pub mod atomic;
pub mod batch;
pub mod csv_folder;
pub mod dataset;
pub mod error;
pub mod human;
pub mod mask;
pub mod normalize;
pub mod npy;
pub mod outliers;
pub mod paths;
pub mod schunk;
pub mod source;
pub mod split;
pub mod trajectory;

pub use batch::{Batch, BatchSampler};
pub use csv_folder::{
    CsvLayout, CsvTable, load_csv_folder, read_csv_matrix, read_csv_table, skipped_subfolders,
    skipped_warning,
};
pub use dataset::{Channel, Dataset, Metadata};
pub use error::{DataError, Result};
pub use mask::{Curriculum, Mask, MaskSampler, TrainMaskConfig, TrainMaskParams, eval_mask};
pub use normalize::{ChannelStats, Normalizer};
pub use npy::{
    Array, Mts3Npz, Npz, npz_bytes, read_dataset_npz, read_mts3_npz, read_npy, write_dataset_npz,
    write_mts3_npz, write_npy, write_npz,
};
pub use outliers::{Outlier, RobustScale, find_outliers, robust_scales};
pub use paths::{resolve_path, schunk_dir, schunk_split_file};
pub use schunk::{SchunkSplit, SchunkSplitFile, load_schunk, load_schunk_split};
pub use source::{Loaded, load_path};
pub use split::{
    PartSize, Split, SplitFile, SplitFractions, SplitName, part_counts, split_indices, split_sizes,
};
pub use trajectory::{Trajectory, TrajectorySet, WindowOrigin};
