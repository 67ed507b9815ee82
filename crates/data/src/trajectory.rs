//! Variable-length trajectories and their cutting into fixed-length windows.
//!
//! A [`Trajectory`] is one log: `L ≥ 2` states `s_0 … s_{L−1}` and the `L − 1` actions between
//! them (action `a_t` acts between `s_t` and `s_{t+1}`, as in the Schunk `input.csv`). A
//! [`TrajectorySet`] holds many of them with shared [`Metadata`]. [`TrajectorySet::windows`] turns
//! them into a [`Dataset`]: a window of `T + 1` consecutive states starting at state `k · stride`
//! gives observations `s_{k..k+T}`, actions `a_{k..k+T}` and targets `s_{k+1..k+T+1}`.

use crate::dataset::{Dataset, Metadata, check_selection, select_columns};
use crate::error::{DataError, Result, invalid};

/// One logged trajectory: `len` states and `len − 1` actions, row-major `f32`.
#[derive(Clone, Debug, PartialEq)]
pub struct Trajectory {
    id: String,
    len: usize,
    states: Vec<f32>,
    actions: Vec<f32>,
}

impl Trajectory {
    /// A trajectory named `id` of `states` (`len × d_state`) and `actions` (`(len − 1) × d_act`).
    ///
    /// # Errors
    /// [`DataError::Shape`] if `states` is not a whole number of rows, [`DataError::TooShort`]
    /// for fewer than 2 states, [`DataError::LengthMismatch`] if the action rows are not one fewer
    /// than the state rows, [`DataError::NonFinite`] on NaN/inf.
    pub fn new(
        id: impl Into<String>,
        states: Vec<f32>,
        d_state: usize,
        actions: Vec<f32>,
        d_act: usize,
    ) -> Result<Self> {
        let id = id.into();
        if d_state == 0 {
            return Err(invalid("d_state", "at least one state channel"));
        }
        if states.len() % d_state != 0 {
            return Err(DataError::Shape {
                what: format!("trajectory {id}: states (rows × {d_state})"),
                expected: states.len().div_ceil(d_state) * d_state,
                got: states.len(),
            });
        }
        let len = states.len() / d_state;
        if len < 2 {
            return Err(DataError::TooShort {
                what: format!("trajectory {id}"),
                len,
                required: 2,
            });
        }
        let act_rows = if d_act == 0 {
            if !actions.is_empty() {
                return Err(invalid("d_act", "0 action channels but actions were given"));
            }
            len - 1
        } else {
            if actions.len() % d_act != 0 {
                return Err(DataError::Shape {
                    what: format!("trajectory {id}: actions (rows × {d_act})"),
                    expected: actions.len().div_ceil(d_act) * d_act,
                    got: actions.len(),
                });
            }
            actions.len() / d_act
        };
        if act_rows != len - 1 {
            return Err(DataError::LengthMismatch {
                what: format!("trajectory {id}"),
                obs: len,
                act: act_rows,
                expected: len - 1,
            });
        }
        for (what, buf, d) in [("states", &states, d_state), ("actions", &actions, d_act)] {
            if let Some(pos) = buf.iter().position(|v| !v.is_finite()) {
                return Err(DataError::NonFinite {
                    what: format!("trajectory {id}: {what}"),
                    location: format!("row {}, channel {}", pos / d, pos % d),
                    value: f64::from(buf[pos]),
                });
            }
        }
        Ok(Self {
            id,
            len,
            states,
            actions,
        })
    }

    /// Name of the trajectory (e.g. the folder it was read from).
    pub fn id(&self) -> &str {
        &self.id
    }

    /// Number of states `L`.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Always `false`: a trajectory has at least two states.
    pub fn is_empty(&self) -> bool {
        false
    }

    /// States, `L × d_state` row-major.
    pub fn states(&self) -> &[f32] {
        &self.states
    }

    /// Actions, `(L − 1) × d_act` row-major.
    pub fn actions(&self) -> &[f32] {
        &self.actions
    }

    /// State dimension.
    pub fn state_dim(&self) -> usize {
        self.states.len() / self.len
    }

    /// Action dimension.
    pub fn act_dim(&self) -> usize {
        self.actions.len() / (self.len - 1)
    }

    /// Number of windows of `T + 1` states at `stride`: `⌊(L − T − 1) / stride⌋ + 1`, or 0 when
    /// `L < T + 1`.
    pub fn n_windows(&self, seq_len: usize, stride: usize) -> usize {
        if self.len < seq_len + 1 || stride == 0 {
            0
        } else {
            (self.len - seq_len - 1) / stride + 1
        }
    }
}

/// Many [`Trajectory`]s of any lengths with shared channels, rate and provenance.
///
/// `meta.obs_channels` names the state channels, `meta.act_channels` the action channels.
#[derive(Clone, Debug, PartialEq)]
pub struct TrajectorySet {
    trajectories: Vec<Trajectory>,
    meta: Metadata,
}

/// Where window `i` of a [`TrajectorySet::windows`] dataset came from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct WindowOrigin {
    /// Index of the trajectory in the set.
    pub trajectory: usize,
    /// Index of the window's first state in that trajectory.
    pub start: usize,
}

impl TrajectorySet {
    /// A set of trajectories; every one must have `meta`'s state and action dimensions.
    ///
    /// # Errors
    /// [`DataError::Empty`] for no trajectories, [`DataError::Shape`] if a trajectory's dimensions
    /// differ from `meta`'s, [`DataError::InvalidParam`] for bad `meta`.
    pub fn new(trajectories: Vec<Trajectory>, meta: Metadata) -> Result<Self> {
        meta.check()?;
        if trajectories.is_empty() {
            return Err(DataError::Empty {
                what: "trajectory set".into(),
            });
        }
        for tr in &trajectories {
            if tr.state_dim() != meta.obs_dim() || tr.act_dim() != meta.act_dim() {
                return Err(DataError::Shape {
                    what: format!(
                        "trajectory {}: channels (states + actions) vs metadata",
                        tr.id
                    ),
                    expected: meta.obs_dim() + meta.act_dim(),
                    got: tr.state_dim() + tr.act_dim(),
                });
            }
        }
        Ok(Self { trajectories, meta })
    }

    /// The trajectories, in order.
    pub fn trajectories(&self) -> &[Trajectory] {
        &self.trajectories
    }

    /// Number of trajectories.
    pub fn len(&self) -> usize {
        self.trajectories.len()
    }

    /// Always `false`: a set holds at least one trajectory.
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Channels, rate and provenance.
    pub fn metadata(&self) -> &Metadata {
        &self.meta
    }

    /// Index of the trajectory called `id`, if any.
    pub fn position(&self, id: &str) -> Option<usize> {
        self.trajectories.iter().position(|t| t.id == id)
    }

    /// The trajectories at `indices`, in that order, as a new set (`what` names it in errors).
    ///
    /// # Errors
    /// [`DataError::Empty`] if `indices` is empty, [`DataError::InvalidParam`] if out of range.
    pub fn subset(&self, indices: &[usize], what: &str) -> Result<Self> {
        if indices.is_empty() {
            return Err(DataError::Empty {
                what: what.to_owned(),
            });
        }
        if let Some(&bad) = indices.iter().find(|&&i| i >= self.len()) {
            return Err(invalid(
                "indices",
                format!(
                    "trajectory {bad} out of range ({} trajectories)",
                    self.len()
                ),
            ));
        }
        Ok(Self {
            trajectories: indices
                .iter()
                .map(|&i| self.trajectories[i].clone())
                .collect(),
            meta: self.meta.clone(),
        })
    }

    /// Keeps state channels `states` and action channels `actions` (each in the given order),
    /// e.g. observe the 6 angles of the Schunk arm and hide its velocities.
    ///
    /// # Errors
    /// [`DataError::InvalidParam`] for an empty, repeated or out-of-range selection of states;
    /// an empty `actions` drops all actions.
    pub fn select_channels(&self, states: &[usize], actions: &[usize]) -> Result<Self> {
        check_selection("state channels", states, self.meta.obs_dim())?;
        if !actions.is_empty() {
            check_selection("action channels", actions, self.meta.act_dim())?;
        }
        let (ds, da) = (self.meta.obs_dim(), self.meta.act_dim());
        let trajectories = self
            .trajectories
            .iter()
            .map(|t| Trajectory {
                id: t.id.clone(),
                len: t.len,
                states: select_columns(&t.states, ds, states),
                actions: if actions.is_empty() {
                    Vec::new()
                } else {
                    select_columns(&t.actions, da, actions)
                },
            })
            .collect();
        let meta = Metadata {
            obs_channels: states
                .iter()
                .map(|&c| self.meta.obs_channels[c].clone())
                .collect(),
            act_channels: actions
                .iter()
                .map(|&c| self.meta.act_channels[c].clone())
                .collect(),
            ..self.meta.clone()
        };
        Ok(Self { trajectories, meta })
    }

    /// Origins of the windows [`windows`](Self::windows) cuts, in its order: trajectories in set
    /// order, windows within a trajectory in time order.
    pub fn window_origins(&self, seq_len: usize, stride: usize) -> Vec<WindowOrigin> {
        let mut out = Vec::new();
        for (i, tr) in self.trajectories.iter().enumerate() {
            for k in 0..tr.n_windows(seq_len, stride) {
                out.push(WindowOrigin {
                    trajectory: i,
                    start: k * stride,
                });
            }
        }
        out
    }

    /// Cuts every trajectory into windows of `seq_len + 1` states at `stride` (module docs);
    /// trajectories shorter than `seq_len + 1` states give no window.
    ///
    /// # Errors
    /// [`DataError::InvalidParam`] for `seq_len == 0` or `stride == 0`; [`DataError::TooShort`]
    /// if no trajectory is long enough for a single window.
    pub fn windows(&self, seq_len: usize, stride: usize) -> Result<Dataset> {
        if seq_len == 0 {
            return Err(invalid("seq_len", "must be ≥ 1"));
        }
        if stride == 0 {
            return Err(invalid("stride", "must be ≥ 1"));
        }
        let origins = self.window_origins(seq_len, stride);
        if origins.is_empty() {
            let longest = self.trajectories.iter().map(|t| t.len).max().unwrap_or(0);
            return Err(DataError::TooShort {
                what: format!(
                    "every trajectory of {} is too short for windows of {} states; the longest (in states)",
                    self.meta.provenance,
                    seq_len + 1
                ),
                len: longest,
                required: seq_len + 1,
            });
        }
        let (ds, da) = (self.meta.obs_dim(), self.meta.act_dim());
        let n = origins.len();
        // Overlapping windows copy the data many times over: reserved fallibly.
        let reserve = |values: usize, what: &str| {
            crate::error::try_with_capacity(n.saturating_mul(seq_len).saturating_mul(values), what)
        };
        let mut obs = reserve(ds, "the windows' observations")?;
        let mut act = reserve(da, "the windows' actions")?;
        let mut targets = reserve(ds, "the windows' targets")?;
        for o in &origins {
            let tr = &self.trajectories[o.trajectory];
            let s = o.start;
            obs.extend_from_slice(&tr.states[s * ds..(s + seq_len) * ds]);
            targets.extend_from_slice(&tr.states[(s + 1) * ds..(s + seq_len + 1) * ds]);
            act.extend_from_slice(&tr.actions[s * da..(s + seq_len) * da]);
        }
        let meta = Metadata {
            provenance: format!(
                "{}; windows of T = {seq_len} steps, stride {stride}",
                self.meta.provenance
            ),
            ..self.meta.clone()
        };
        Dataset::new(n, seq_len, obs, act, targets, meta)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::Channel;

    fn meta() -> Metadata {
        Metadata::new(
            Channel::numbered("s", 2, ""),
            Channel::numbered("a", 1, ""),
            10.0,
            "unit",
        )
    }

    /// Trajectory whose state row r is (r, -r) and action row r is 0.5 + r.
    fn ramp(id: &str, len: usize) -> Trajectory {
        let states = (0..len).flat_map(|r| [r as f32, -(r as f32)]).collect();
        let actions = (0..len - 1).map(|r| 0.5 + r as f32).collect();
        Trajectory::new(id, states, 2, actions, 1).unwrap()
    }

    #[test]
    fn trajectory_validation() {
        assert!(matches!(
            Trajectory::new("x", vec![0.0; 5], 2, vec![0.0; 1], 1),
            Err(DataError::Shape { .. })
        ));
        assert!(matches!(
            Trajectory::new("x", vec![0.0; 2], 2, vec![], 1),
            Err(DataError::TooShort { .. })
        ));
        assert!(matches!(
            Trajectory::new("x", vec![0.0; 6], 2, vec![0.0; 3], 1),
            Err(DataError::LengthMismatch {
                obs: 3,
                act: 3,
                expected: 2,
                ..
            })
        ));
        let e = Trajectory::new("x", vec![0.0, 1.0, f32::INFINITY, 0.0], 2, vec![0.0], 1);
        assert!(e.unwrap_err().to_string().contains("row 1, channel 0"));
    }

    #[test]
    fn windows_cut_states_actions_targets() {
        let set =
            TrajectorySet::new(vec![ramp("a", 10), ramp("b", 4), ramp("c", 7)], meta()).unwrap();
        // T = 3 (4 states), stride 2: a → starts 0,2,4,6 ; b → 0 ; c → 0,2.
        let d = set.windows(3, 2).unwrap();
        assert_eq!(d.n_sequences(), 7);
        let origins = set.window_origins(3, 2);
        assert_eq!(
            origins[3],
            WindowOrigin {
                trajectory: 0,
                start: 6
            }
        );
        assert_eq!(
            origins[6],
            WindowOrigin {
                trajectory: 2,
                start: 2
            }
        );
        // Window 3 = trajectory a from state 6.
        assert_eq!(d.sequence_obs(3), &[6.0, -6.0, 7.0, -7.0, 8.0, -8.0]);
        assert_eq!(d.sequence_targets(3), &[7.0, -7.0, 8.0, -8.0, 9.0, -9.0]);
        assert_eq!(d.sequence_act(3), &[6.5, 7.5, 8.5]);
        assert!(matches!(
            set.windows(10, 1),
            Err(DataError::TooShort {
                len: 10,
                required: 11,
                ..
            })
        ));
        assert!(set.windows(3, 0).is_err());
    }

    #[test]
    fn select_and_subset() {
        let set = TrajectorySet::new(vec![ramp("a", 5), ramp("b", 6)], meta()).unwrap();
        let s = set.select_channels(&[1], &[]).unwrap();
        assert_eq!(s.metadata().act_dim(), 0);
        assert_eq!(s.trajectories()[0].states(), &[0.0, -1.0, -2.0, -3.0, -4.0]);
        let w = s.windows(2, 1).unwrap();
        assert_eq!(w.act_dim(), 0);
        assert_eq!(w.n_sequences(), 3 + 4);
        let sub = set.subset(&[1], "test split").unwrap();
        assert_eq!(sub.trajectories()[0].id(), "b");
        assert!(matches!(
            set.subset(&[], "test split"),
            Err(DataError::Empty { .. })
        ));
        assert_eq!(set.position("b"), Some(1));
    }
}
