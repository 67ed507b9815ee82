//! Per-channel zero-mean / unit-std normalization (docs/math.md (M48)), fitted on training data
//! only.
//!
//! Statistics are accumulated in `f64` and use the population standard deviation (ddof 0), as the
//! Schunk split file prescribes. A channel that is constant on the training data (std 0, e.g. an
//! unused motor) gets std 1, so normalizing it subtracts the mean and never divides by zero.

use serde::{Deserialize, Serialize};

use crate::dataset::Dataset;
use crate::error::{DataError, Result, invalid};
use crate::trajectory::TrajectorySet;

/// Mean and standard deviation of each channel.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ChannelStats {
    /// Per-channel mean.
    pub mean: Vec<f32>,
    /// Per-channel standard deviation (> 0; see the module docs for constant channels).
    pub std: Vec<f32>,
}

impl ChannelStats {
    /// Fits mean and population std over the rows of a row-major buffer with `dim` columns.
    ///
    /// # Errors
    /// [`DataError::Empty`] for no rows, [`DataError::Shape`] for a partial row.
    pub fn fit(rows: &[f32], dim: usize) -> Result<Self> {
        Self::fit_chunks(std::iter::once(rows), dim)
    }

    /// Like [`fit`](Self::fit) over several buffers taken together (e.g. all trajectories).
    pub fn fit_chunks<'a>(chunks: impl IntoIterator<Item = &'a [f32]>, dim: usize) -> Result<Self> {
        let mut sum = vec![0.0f64; dim];
        let mut count = 0usize;
        let chunks: Vec<&[f32]> = chunks.into_iter().collect();
        for c in &chunks {
            if dim == 0 || c.len() % dim != 0 {
                return Err(DataError::Shape {
                    what: format!("rows of {dim} channels to fit statistics on"),
                    expected: c.len().div_ceil(dim.max(1)) * dim,
                    got: c.len(),
                });
            }
            for row in c.chunks_exact(dim) {
                for (s, &v) in sum.iter_mut().zip(row) {
                    *s += f64::from(v);
                }
                count += 1;
            }
        }
        if count == 0 {
            return Err(DataError::Empty {
                what: "data to fit normalization statistics on".into(),
            });
        }
        let mean: Vec<f64> = sum.iter().map(|s| s / count as f64).collect();
        // Two passes: the one-pass formula loses digits on channels with a large offset.
        let mut sq = vec![0.0f64; dim];
        for c in &chunks {
            for row in c.chunks_exact(dim) {
                for ((q, &v), m) in sq.iter_mut().zip(row).zip(&mean) {
                    let e = f64::from(v) - m;
                    *q += e * e;
                }
            }
        }
        let std = sq
            .iter()
            .map(|q| {
                let s = (q / count as f64).sqrt();
                if s > 0.0 { s as f32 } else { 1.0 }
            })
            .collect();
        Ok(Self {
            mean: mean.iter().map(|&m| m as f32).collect(),
            std,
        })
    }

    /// Identity statistics (mean 0, std 1) for `dim` channels.
    pub fn identity(dim: usize) -> Self {
        Self {
            mean: vec![0.0; dim],
            std: vec![1.0; dim],
        }
    }

    /// Number of channels.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// `x ← (x − mean) / std` on every row of `buf` (row-major, [`dim`](Self::dim) columns).
    pub fn apply(&self, buf: &mut [f32]) {
        for row in buf.chunks_exact_mut(self.dim().max(1)) {
            for ((x, m), s) in row.iter_mut().zip(&self.mean).zip(&self.std) {
                *x = (*x - m) / s;
            }
        }
    }

    /// `x ← x · std + mean`, the inverse of [`apply`](Self::apply).
    pub fn invert(&self, buf: &mut [f32]) {
        for row in buf.chunks_exact_mut(self.dim().max(1)) {
            for ((x, m), s) in row.iter_mut().zip(&self.mean).zip(&self.std) {
                *x = *x * s + m;
            }
        }
    }

    /// Variances into normalized units: `v ← v / std²`.
    pub fn apply_variance(&self, buf: &mut [f32]) {
        for row in buf.chunks_exact_mut(self.dim().max(1)) {
            for (v, s) in row.iter_mut().zip(&self.std) {
                *v /= s * s;
            }
        }
    }

    /// Variances back to data units: `v ← v · std²` (a variance does not shift with the mean).
    pub fn invert_variance(&self, buf: &mut [f32]) {
        for row in buf.chunks_exact_mut(self.dim().max(1)) {
            for (v, s) in row.iter_mut().zip(&self.std) {
                *v *= s * s;
            }
        }
    }
}

/// Normalization of observations, actions and targets; serialize it next to a trained model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    /// Observation statistics.
    pub obs: ChannelStats,
    /// Action statistics.
    pub act: ChannelStats,
    /// Target statistics (the observation statistics when targets are next observations).
    pub targets: ChannelStats,
}

impl Normalizer {
    /// Fits on a training dataset. Targets are next observations, so they share the observation
    /// statistics. Windows that overlap count their shared steps more than once; to weight every
    /// logged step once, fit on the trajectories instead ([`fit_trajectories`](Self::fit_trajectories)).
    pub fn fit(train: &Dataset) -> Result<Self> {
        let obs = ChannelStats::fit(train.obs(), train.obs_dim())?;
        let act = Self::fit_act(train.act(), train.act_dim())?;
        Ok(Self {
            targets: obs.clone(),
            obs,
            act,
        })
    }

    /// Like [`fit`](Self::fit), but targets get their own statistics — for data whose targets are
    /// not next observations (e.g. differences, in converted data of the original code).
    pub fn fit_separate_targets(train: &Dataset) -> Result<Self> {
        Ok(Self {
            targets: ChannelStats::fit(train.targets(), train.obs_dim())?,
            ..Self::fit(train)?
        })
    }

    /// Fits on every state row and every action row of the training trajectories (each logged
    /// step counted once); targets share the state statistics.
    pub fn fit_trajectories(train: &TrajectorySet) -> Result<Self> {
        let meta = train.metadata();
        let obs = ChannelStats::fit_chunks(
            train.trajectories().iter().map(|t| t.states()),
            meta.obs_dim(),
        )?;
        let act = if meta.act_dim() == 0 {
            ChannelStats::identity(0)
        } else {
            ChannelStats::fit_chunks(
                train.trajectories().iter().map(|t| t.actions()),
                meta.act_dim(),
            )?
        };
        Ok(Self {
            targets: obs.clone(),
            obs,
            act,
        })
    }

    fn fit_act(act: &[f32], dim: usize) -> Result<ChannelStats> {
        if dim == 0 {
            Ok(ChannelStats::identity(0))
        } else {
            ChannelStats::fit(act, dim)
        }
    }

    fn check_dims(&self, data: &Dataset) -> Result<()> {
        if self.obs.dim() != data.obs_dim()
            || self.act.dim() != data.act_dim()
            || self.targets.dim() != data.obs_dim()
        {
            return Err(invalid(
                "normalizer",
                format!(
                    "fitted for {} observation / {} action channels, dataset has {} / {}",
                    self.obs.dim(),
                    self.act.dim(),
                    data.obs_dim(),
                    data.act_dim()
                ),
            ));
        }
        Ok(())
    }

    /// A normalized copy of `data`.
    ///
    /// # Errors
    /// [`DataError::InvalidParam`] if the channel counts differ from the fitted ones.
    pub fn normalize(&self, data: &Dataset) -> Result<Dataset> {
        self.transform(data, true)
    }

    /// A denormalized copy of `data` (inverse of [`normalize`](Self::normalize)).
    pub fn denormalize(&self, data: &Dataset) -> Result<Dataset> {
        self.transform(data, false)
    }

    fn transform(&self, data: &Dataset, forward: bool) -> Result<Dataset> {
        self.check_dims(data)?;
        let (n, t) = (data.n_sequences(), data.seq_len());
        // A copy as large as the data: fallible, as the data's size comes from the user.
        let copy = |buf: &[f32], what: &str| crate::error::try_copy(buf, what);
        let (mut obs, mut act, mut targets, meta) = (
            copy(data.obs(), "a normalized copy of the observations")?,
            copy(data.act(), "a normalized copy of the actions")?,
            copy(data.targets(), "a normalized copy of the targets")?,
            data.metadata().clone(),
        );
        for (stats, buf) in [
            (&self.obs, &mut obs),
            (&self.act, &mut act),
            (&self.targets, &mut targets),
        ] {
            if forward {
                stats.apply(buf);
            } else {
                stats.invert(buf);
            }
        }
        Dataset::new(n, t, obs, act, targets, meta)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::{Channel, Metadata};
    use proptest::prelude::*;

    /// Dense reference: mean and population std of one column, in f64.
    fn column_stats(rows: &[f32], dim: usize, c: usize) -> (f64, f64) {
        let col: Vec<f64> = rows.chunks_exact(dim).map(|r| f64::from(r[c])).collect();
        let m = col.iter().sum::<f64>() / col.len() as f64;
        let v = col.iter().map(|x| (x - m).powi(2)).sum::<f64>() / col.len() as f64;
        (m, v.sqrt())
    }

    proptest! {
        #[test]
        fn fit_matches_reference_and_round_trips(
            rows in proptest::collection::vec(-50.0f32..50.0, 3..60).prop_map(|mut v| { v.truncate(v.len() / 3 * 3); v }),
            offset in -1000.0f32..1000.0,
        ) {
            let rows: Vec<f32> = rows.iter().map(|x| x + offset).collect();
            let s = ChannelStats::fit(&rows, 3).unwrap();
            for c in 0..3 {
                let (m, sd) = column_stats(&rows, 3, c);
                prop_assert!((f64::from(s.mean[c]) - m).abs() <= 1e-4 * (1.0 + m.abs()));
                if sd > 0.0 {
                    prop_assert!((f64::from(s.std[c]) - sd).abs() <= 1e-4 * (1.0 + sd));
                } else {
                    prop_assert_eq!(s.std[c], 1.0);
                }
            }
            let mut x = rows.clone();
            s.apply(&mut x);
            s.invert(&mut x);
            for (a, b) in x.iter().zip(&rows) {
                prop_assert!((a - b).abs() <= 1e-3 * (1.0 + b.abs()));
            }
            let mut v: Vec<f32> = rows.iter().map(|x| x.abs() + 0.1).collect();
            let v0 = v.clone();
            s.apply_variance(&mut v);
            s.invert_variance(&mut v);
            for (a, b) in v.iter().zip(&v0) {
                prop_assert!((a - b).abs() <= 1e-4 * b.abs());
            }
        }
    }

    #[test]
    fn normalized_training_data_has_zero_mean_unit_std() {
        let obs: Vec<f32> = (0..40)
            .map(|k| (k as f32 * 0.7).sin() * 5.0 + 3.0)
            .collect();
        let act: Vec<f32> = (0..20).map(|k| k as f32).collect();
        let targets = obs.clone();
        let meta = Metadata::new(
            Channel::numbered("o", 2, ""),
            Channel::numbered("a", 1, ""),
            1.0,
            "t",
        );
        let d = Dataset::new(4, 5, obs, act, targets, meta).unwrap();
        let norm = Normalizer::fit(&d).unwrap();
        let z = norm.normalize(&d).unwrap();
        let s = ChannelStats::fit(z.obs(), 2).unwrap();
        for c in 0..2 {
            assert!(s.mean[c].abs() < 1e-5 && (s.std[c] - 1.0).abs() < 1e-5);
        }
        let back = norm.denormalize(&z).unwrap();
        for (a, b) in back.obs().iter().zip(d.obs()) {
            assert!((a - b).abs() < 1e-5);
        }
        let json = serde_json::to_string(&norm).unwrap();
        let again: Normalizer = serde_json::from_str(&json).unwrap();
        assert_eq!(again, norm);
        assert!(ChannelStats::fit(&[], 2).is_err());
        assert!(ChannelStats::fit(&[1.0, 2.0, 3.0], 2).is_err());
    }
}
