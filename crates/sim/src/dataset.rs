//! Conversion of simulated [`Trajectories`] into the `mts3-data` types the model consumes.

use mts3_data::{Dataset, Metadata, Trajectory, TrajectorySet};

use crate::error::{Result, SimError};
use crate::trajectories::Trajectories;

impl Trajectories {
    /// Channels, rate and provenance (simulator, seed, description) as `mts3-data` metadata.
    pub fn metadata(&self) -> Metadata {
        Metadata::new(
            self.spec.observations.clone(),
            self.spec.actions.clone(),
            self.spec.rate_hz,
            format!(
                "mts3-sim {} seed {} ({} trajectories x {} steps at {} Hz, integrated at {} Hz): {}",
                self.spec.name,
                self.seed,
                self.n,
                self.steps,
                self.spec.rate_hz,
                self.spec.rate_hz * self.spec.substeps as f64,
                self.spec.description
            ),
        )
    }

    /// One [`Dataset`] sequence per trajectory, `T = steps`: observations `o_0 … o_{T−1}`,
    /// actions `a_0 … a_{T−1}`, targets `o_1 … o_T`.
    pub fn to_dataset(&self) -> Result<Dataset> {
        let d = self.spec.obs_dim();
        let (t, len) = (self.steps, (self.steps + 1) * d);
        let mut obs = Vec::with_capacity(self.n * t * d);
        let mut targets = Vec::with_capacity(self.n * t * d);
        for i in 0..self.n {
            let o = &self.observations[i * len..(i + 1) * len];
            obs.extend_from_slice(&o[..t * d]);
            targets.extend_from_slice(&o[d..]);
        }
        Dataset::new(
            self.n,
            t,
            obs,
            self.actions.clone(),
            targets,
            self.metadata(),
        )
        .map_err(|source| SimError::Data {
            simulator: self.spec.name,
            source,
        })
    }

    /// The trajectories as a [`TrajectorySet`] (for trajectory-wise splits and windowing),
    /// named `<simulator>-<seed>-<index>`.
    pub fn to_trajectory_set(&self) -> Result<TrajectorySet> {
        let (d, a) = (self.spec.obs_dim(), self.spec.act_dim());
        let wrap = |source| SimError::Data {
            simulator: self.spec.name,
            source,
        };
        let trajectories = (0..self.n)
            .map(|i| {
                Trajectory::new(
                    format!("{}-{}-{i}", self.spec.name, self.seed),
                    self.observations_of(i).to_vec(),
                    d,
                    self.actions_of(i).to_vec(),
                    a,
                )
                .map_err(wrap)
            })
            .collect::<Result<Vec<_>>>()?;
        TrajectorySet::new(trajectories, self.metadata()).map_err(wrap)
    }
}

#[cfg(test)]
mod tests {
    use crate::{Simulator, SwitchingLdsParams};

    #[test]
    fn dataset_targets_are_next_observations() {
        let sim = SwitchingLdsParams::default().check().unwrap();
        let tr = sim.simulate(3, 50, 1).unwrap();
        let ds = tr.to_dataset().unwrap();
        assert_eq!(
            (ds.n_sequences(), ds.seq_len(), ds.obs_dim(), ds.act_dim()),
            (3, 50, 2, 2)
        );
        for i in 0..3 {
            for t in 0..50 {
                let d = 2;
                assert_eq!(
                    &ds.sequence_obs(i)[t * d..(t + 1) * d],
                    tr.observation(i, t)
                );
                assert_eq!(
                    &ds.sequence_targets(i)[t * d..(t + 1) * d],
                    tr.observation(i, t + 1)
                );
                assert_eq!(&ds.sequence_act(i)[t * 2..(t + 1) * 2], tr.action(i, t));
            }
        }
        assert_eq!(ds.rate_hz(), 100.0);
        assert!(ds.provenance().contains("switching-lds seed 1"));
        assert_eq!(ds.obs_channels()[0].name, "y0");
    }

    #[test]
    fn trajectory_set_windows_match_the_dataset() {
        let sim = SwitchingLdsParams::default().check().unwrap();
        let tr = sim.simulate(2, 40, 3).unwrap();
        let set = tr.to_trajectory_set().unwrap();
        assert_eq!(set.len(), 2);
        assert_eq!(set.trajectories()[1].len(), 41);
        // One window of the full length reproduces `to_dataset`.
        let (w, d) = (set.windows(40, 40).unwrap(), tr.to_dataset().unwrap());
        assert!(w.obs() == d.obs() && w.act() == d.act() && w.targets() == d.targets());
    }
}
