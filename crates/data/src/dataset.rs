//! [`Dataset`]: N fixed-length sequences of observations, actions and targets, ready for a model.
//!
//! # Layout
//! Three contiguous, row-major `f32` buffers, sequence-major then step-major:
//! - `obs`:     `N × T × D_obs`, element `(i, t, d)` at `(i * T + t) * D_obs + d`;
//! - `act`:     `N × T × D_act`, the action applied at step `t` (between `o_t` and `o_{t+1}`);
//! - `targets`: `N × T × D_obs`, what the model predicts at step `t` — normally `o_{t+1}`.
//!
//! So a batch of sequences is a plain slice copy, and step `t` of a batch is `B × D` contiguous
//! once gathered (see [`crate::batch`]).
//!
//! # Variable-length data
//! Logged trajectories have different lengths (the Schunk arm: 234 to 1088 states). They live in a
//! [`crate::TrajectorySet`] (one [`crate::Trajectory`] per log, any length ≥ 2 states), and are cut
//! into the fixed-length windows of a `Dataset` by [`crate::TrajectorySet::windows`]: a window of
//! `T + 1` consecutive states gives `T` observations, the `T` actions between them and `T` targets.
//! Simulators that produce equal-length episodes may build a `Dataset` directly with
//! [`Dataset::new`].

use serde::{Deserialize, Serialize};

use crate::error::{DataError, Result, invalid};

/// One named channel of observations or actions, with its physical unit.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Channel {
    /// Name, e.g. `"angle_1"`.
    pub name: String,
    /// Unit, e.g. `"rad"`, `"N m"`; `""` when unknown or dimensionless (and when a file leaves
    /// it out).
    #[serde(default)]
    pub unit: String,
}

impl Channel {
    /// A channel called `name` measured in `unit`.
    pub fn new(name: impl Into<String>, unit: impl Into<String>) -> Self {
        Self {
            name: name.into(),
            unit: unit.into(),
        }
    }

    /// `name [unit]`, or `name` without a unit: how tables and plots label the channel.
    pub fn label(&self) -> String {
        if self.unit.is_empty() {
            self.name.clone()
        } else {
            format!("{} [{}]", self.name, self.unit)
        }
    }

    /// `count` channels `prefix_0 … prefix_{count-1}` with one unit, for data without names.
    pub fn numbered(prefix: &str, count: usize, unit: &str) -> Vec<Self> {
        (0..count)
            .map(|i| Self::new(format!("{prefix}_{i}"), unit))
            .collect()
    }
}

/// What describes the numbers: channel names and units, sampling rate, provenance.
///
/// The observation channels also describe the targets (targets are next observations).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Metadata {
    /// Observation (and target) channels; their count is `D_obs`.
    pub obs_channels: Vec<Channel>,
    /// Action channels; their count is `D_act` (may be 0 for autonomous systems).
    pub act_channels: Vec<Channel>,
    /// Sampling rate of the steps, in Hz (finite, > 0).
    pub rate_hz: f64,
    /// Where the data came from: file path, simulator name and seed, … Free text.
    pub provenance: String,
}

impl Metadata {
    /// Metadata from its four parts.
    pub fn new(
        obs_channels: Vec<Channel>,
        act_channels: Vec<Channel>,
        rate_hz: f64,
        provenance: impl Into<String>,
    ) -> Self {
        Self {
            obs_channels,
            act_channels,
            rate_hz,
            provenance: provenance.into(),
        }
    }

    /// Observation dimension `D_obs`.
    pub fn obs_dim(&self) -> usize {
        self.obs_channels.len()
    }

    /// Action dimension `D_act`.
    pub fn act_dim(&self) -> usize {
        self.act_channels.len()
    }

    pub(crate) fn check(&self) -> Result<()> {
        if self.obs_channels.is_empty() {
            return Err(invalid("obs_channels", "at least one observation channel"));
        }
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0) {
            return Err(invalid(
                "rate_hz",
                format!("must be finite and > 0, got {}", self.rate_hz),
            ));
        }
        Ok(())
    }
}

/// `N` sequences × `T` steps of observations, actions and targets (see the module docs for the
/// layout). Immutable once built; every constructor validates shapes and finiteness.
#[derive(Clone, Debug, PartialEq)]
pub struct Dataset {
    n: usize,
    t: usize,
    obs: Vec<f32>,
    act: Vec<f32>,
    targets: Vec<f32>,
    meta: Metadata,
}

/// Checks that `buf` holds only finite numbers; names the first offender as sequence/step/channel.
pub(crate) fn check_finite_seq(what: &str, buf: &[f32], t: usize, d: usize) -> Result<()> {
    if let Some(pos) = buf.iter().position(|v| !v.is_finite()) {
        let (row, ch) = (pos / d.max(1), pos % d.max(1));
        return Err(DataError::NonFinite {
            what: what.to_owned(),
            location: format!(
                "sequence {}, step {}, channel {ch}",
                row / t.max(1),
                row % t.max(1)
            ),
            value: f64::from(buf[pos]),
        });
    }
    Ok(())
}

impl Dataset {
    /// Builds a dataset of `n_sequences × seq_len` steps from its three buffers (layout in the
    /// module docs). `D_obs` and `D_act` are the channel counts of `meta`.
    ///
    /// # Errors
    /// [`DataError::Empty`] if `n_sequences` or `seq_len` is 0, [`DataError::Shape`] if a buffer
    /// has the wrong length, [`DataError::NonFinite`] on NaN/inf, [`DataError::InvalidParam`] if
    /// `meta` has no observation channel or a rate that is not finite and positive.
    pub fn new(
        n_sequences: usize,
        seq_len: usize,
        obs: Vec<f32>,
        act: Vec<f32>,
        targets: Vec<f32>,
        meta: Metadata,
    ) -> Result<Self> {
        meta.check()?;
        if n_sequences == 0 {
            return Err(DataError::Empty {
                what: "dataset (0 sequences)".into(),
            });
        }
        if seq_len == 0 {
            return Err(DataError::Empty {
                what: "dataset (sequences of 0 steps)".into(),
            });
        }
        let (d_obs, d_act) = (meta.obs_dim(), meta.act_dim());
        let steps = n_sequences * seq_len;
        for (what, buf, d) in [
            ("observations", &obs, d_obs),
            ("actions", &act, d_act),
            ("targets", &targets, d_obs),
        ] {
            if buf.len() != steps * d {
                return Err(DataError::Shape {
                    what: format!("{what} ({n_sequences} × {seq_len} × {d})"),
                    expected: steps * d,
                    got: buf.len(),
                });
            }
            check_finite_seq(what, buf, seq_len, d)?;
        }
        Ok(Self {
            n: n_sequences,
            t: seq_len,
            obs,
            act,
            targets,
            meta,
        })
    }

    /// Number of sequences `N`.
    pub fn n_sequences(&self) -> usize {
        self.n
    }

    /// Steps per sequence `T`.
    pub fn seq_len(&self) -> usize {
        self.t
    }

    /// Observation dimension `D_obs` (also the target dimension).
    pub fn obs_dim(&self) -> usize {
        self.meta.obs_dim()
    }

    /// Action dimension `D_act`.
    pub fn act_dim(&self) -> usize {
        self.meta.act_dim()
    }

    /// All observations, `N × T × D_obs` row-major.
    pub fn obs(&self) -> &[f32] {
        &self.obs
    }

    /// All actions, `N × T × D_act` row-major.
    pub fn act(&self) -> &[f32] {
        &self.act
    }

    /// All targets (next observations), `N × T × D_obs` row-major.
    pub fn targets(&self) -> &[f32] {
        &self.targets
    }

    /// Observations of sequence `i`, `T × D_obs`. Panics if `i >= N` (a programming error, not a
    /// data error).
    pub fn sequence_obs(&self, i: usize) -> &[f32] {
        let len = self.t * self.obs_dim();
        &self.obs[i * len..(i + 1) * len]
    }

    /// Actions of sequence `i`, `T × D_act`. Panics if `i >= N`.
    pub fn sequence_act(&self, i: usize) -> &[f32] {
        let len = self.t * self.act_dim();
        &self.act[i * len..(i + 1) * len]
    }

    /// Targets of sequence `i`, `T × D_obs`. Panics if `i >= N`.
    pub fn sequence_targets(&self, i: usize) -> &[f32] {
        let len = self.t * self.obs_dim();
        &self.targets[i * len..(i + 1) * len]
    }

    /// Channel names, units, rate and provenance.
    pub fn metadata(&self) -> &Metadata {
        &self.meta
    }

    /// Observation (and target) channels.
    pub fn obs_channels(&self) -> &[Channel] {
        &self.meta.obs_channels
    }

    /// Action channels.
    pub fn act_channels(&self) -> &[Channel] {
        &self.meta.act_channels
    }

    /// Sampling rate in Hz.
    pub fn rate_hz(&self) -> f64 {
        self.meta.rate_hz
    }

    /// Time between steps in seconds, `1 / rate_hz`.
    pub fn dt(&self) -> f64 {
        1.0 / self.meta.rate_hz
    }

    /// Provenance text.
    pub fn provenance(&self) -> &str {
        &self.meta.provenance
    }

    /// Replaces the provenance text (e.g. to append a processing step).
    pub fn with_provenance(mut self, provenance: impl Into<String>) -> Self {
        self.meta.provenance = provenance.into();
        self
    }

    /// Renames the channels (a user's names and units for data that has none, or a model's for
    /// the data it scores); the numbers stay as they are.
    ///
    /// # Errors
    /// [`DataError::Shape`] when a list has another count than the data's channels.
    pub fn with_channels(mut self, obs: Vec<Channel>, act: Vec<Channel>) -> Result<Self> {
        for (what, given, want) in [
            ("observation channels", obs.len(), self.obs_dim()),
            ("action channels", act.len(), self.act_dim()),
        ] {
            if given != want {
                return Err(DataError::Shape {
                    what: what.to_owned(),
                    expected: want,
                    got: given,
                });
            }
        }
        self.meta.obs_channels = obs;
        self.meta.act_channels = act;
        Ok(self)
    }

    /// Takes the dataset apart: `(obs, act, targets, meta)`.
    pub fn into_parts(self) -> (Vec<f32>, Vec<f32>, Vec<f32>, Metadata) {
        (self.obs, self.act, self.targets, self.meta)
    }

    /// The sequences at `indices`, in that order (repeats allowed), as a new dataset.
    ///
    /// # Errors
    /// [`DataError::Empty`] if `indices` is empty, [`DataError::InvalidParam`] if an index is out
    /// of range.
    pub fn subset(&self, indices: &[usize]) -> Result<Self> {
        if indices.is_empty() {
            return Err(DataError::Empty {
                what: "subset (no indices)".into(),
            });
        }
        if let Some(&bad) = indices.iter().find(|&&i| i >= self.n) {
            return Err(invalid(
                "indices",
                format!("sequence {bad} out of range (N = {})", self.n),
            ));
        }
        let gather = |buf: &[f32], d: usize| {
            let len = self.t * d;
            let mut out = Vec::with_capacity(indices.len() * len);
            for &i in indices {
                out.extend_from_slice(&buf[i * len..(i + 1) * len]);
            }
            out
        };
        Ok(Self {
            n: indices.len(),
            t: self.t,
            obs: gather(&self.obs, self.obs_dim()),
            act: gather(&self.act, self.act_dim()),
            targets: gather(&self.targets, self.obs_dim()),
            meta: self.meta.clone(),
        })
    }

    /// Keeps only the observation channels `channels` (in that order) in observations and targets,
    /// e.g. observe the angles and hide the velocities. Actions are unchanged.
    ///
    /// # Errors
    /// [`DataError::InvalidParam`] if `channels` is empty, repeats a channel or is out of range.
    pub fn select_obs_channels(&self, channels: &[usize]) -> Result<Self> {
        check_selection("channels", channels, self.obs_dim())?;
        let pick = |buf: &[f32]| select_columns(buf, self.obs_dim(), channels);
        Ok(Self {
            n: self.n,
            t: self.t,
            obs: pick(&self.obs),
            act: self.act.clone(),
            targets: pick(&self.targets),
            meta: Metadata {
                obs_channels: channels
                    .iter()
                    .map(|&c| self.meta.obs_channels[c].clone())
                    .collect(),
                ..self.meta.clone()
            },
        })
    }

    /// Concatenates datasets with equal `T` and channels (the first one's metadata is kept).
    ///
    /// # Errors
    /// [`DataError::Empty`] for no datasets, [`DataError::InvalidParam`] on differing `T` or
    /// channels.
    pub fn concat(parts: &[Dataset]) -> Result<Self> {
        let first = parts.first().ok_or_else(|| DataError::Empty {
            what: "list of datasets to concatenate".into(),
        })?;
        let mut out = first.clone();
        for p in &parts[1..] {
            if p.t != first.t
                || p.meta.obs_channels != first.meta.obs_channels
                || p.meta.act_channels != first.meta.act_channels
            {
                return Err(invalid(
                    "parts",
                    "datasets to concatenate differ in sequence length or channels",
                ));
            }
            out.n += p.n;
            out.obs.extend_from_slice(&p.obs);
            out.act.extend_from_slice(&p.act);
            out.targets.extend_from_slice(&p.targets);
        }
        Ok(out)
    }
}

/// Validates a channel selection: non-empty, in range, no repeats.
pub(crate) fn check_selection(name: &'static str, sel: &[usize], dim: usize) -> Result<()> {
    if sel.is_empty() {
        return Err(invalid(name, "select at least one channel"));
    }
    for (k, &c) in sel.iter().enumerate() {
        if c >= dim {
            return Err(invalid(
                name,
                format!("channel {c} out of range (there are {dim})"),
            ));
        }
        if sel[..k].contains(&c) {
            return Err(invalid(name, format!("channel {c} selected twice")));
        }
    }
    Ok(())
}

/// Picks columns `sel` of a row-major buffer with `dim` columns.
pub(crate) fn select_columns(buf: &[f32], dim: usize, sel: &[usize]) -> Vec<f32> {
    let rows = buf.len() / dim.max(1);
    let mut out = Vec::with_capacity(rows * sel.len());
    for row in buf.chunks_exact(dim) {
        out.extend(sel.iter().map(|&c| row[c]));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn meta(d_obs: usize, d_act: usize) -> Metadata {
        Metadata::new(
            Channel::numbered("o", d_obs, "m"),
            Channel::numbered("a", d_act, "N"),
            100.0,
            "test",
        )
    }

    fn small() -> Dataset {
        // 2 sequences × 3 steps, D_obs = 2, D_act = 1; values encode (i, t, d).
        let obs: Vec<f32> = (0..12).map(|k| k as f32).collect();
        let act: Vec<f32> = (0..6).map(|k| 100.0 + k as f32).collect();
        let targets: Vec<f32> = (0..12).map(|k| 200.0 + k as f32).collect();
        Dataset::new(2, 3, obs, act, targets, meta(2, 1)).unwrap()
    }

    #[test]
    fn accessors_follow_the_layout() {
        let d = small();
        assert_eq!(
            (d.n_sequences(), d.seq_len(), d.obs_dim(), d.act_dim()),
            (2, 3, 2, 1)
        );
        assert_eq!(d.sequence_obs(1), &[6.0, 7.0, 8.0, 9.0, 10.0, 11.0]);
        assert_eq!(d.sequence_act(1), &[103.0, 104.0, 105.0]);
        assert_eq!(d.sequence_targets(0)[5], 205.0);
        assert!((d.dt() - 0.01).abs() < 1e-15);
    }

    #[test]
    fn rejects_bad_shapes_and_values() {
        let m = meta(2, 1);
        let e = Dataset::new(2, 3, vec![0.0; 11], vec![0.0; 6], vec![0.0; 12], m.clone());
        assert!(matches!(
            e,
            Err(DataError::Shape {
                expected: 12,
                got: 11,
                ..
            })
        ));
        let mut obs = vec![0.0; 12];
        obs[9] = f32::NAN;
        let e = Dataset::new(2, 3, obs, vec![0.0; 6], vec![0.0; 12], m.clone()).unwrap_err();
        assert!(
            e.to_string().contains("sequence 1, step 1, channel 1"),
            "{e}"
        );
        let e = Dataset::new(0, 3, vec![], vec![], vec![], m.clone());
        assert!(matches!(e, Err(DataError::Empty { .. })));
        let mut bad = m;
        bad.rate_hz = 0.0;
        let e = Dataset::new(2, 3, vec![0.0; 12], vec![0.0; 6], vec![0.0; 12], bad);
        assert!(matches!(
            e,
            Err(DataError::InvalidParam {
                name: "rate_hz",
                ..
            })
        ));
    }

    #[test]
    fn subset_select_concat() {
        let d = small();
        let s = d.subset(&[1, 1]).unwrap();
        assert_eq!(s.sequence_obs(0), d.sequence_obs(1));
        assert_eq!(s.n_sequences(), 2);
        assert!(d.subset(&[2]).is_err());
        let o = d.select_obs_channels(&[1]).unwrap();
        assert_eq!(o.obs(), &[1.0, 3.0, 5.0, 7.0, 9.0, 11.0]);
        assert_eq!(o.targets()[0], 201.0);
        assert_eq!(o.obs_channels()[0].name, "o_1");
        assert!(d.select_obs_channels(&[0, 0]).is_err());
        assert!(d.select_obs_channels(&[]).is_err());
        let c = Dataset::concat(&[d.clone(), s]).unwrap();
        assert_eq!(c.n_sequences(), 4);
        assert_eq!(c.sequence_obs(3), d.sequence_obs(1));
    }
}
