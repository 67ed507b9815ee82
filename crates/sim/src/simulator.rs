//! The interface every built-in simulator implements.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::error::{Result, SimError};
use crate::spec::Spec;
use crate::trajectories::{Trajectories, TrajectoryMut};

/// A deterministic, seeded trajectory generator.
///
/// Implementors write one trajectory at a time into preallocated buffers; [`Simulator::simulate`]
/// allocates once for the whole batch and derives one independent random stream per trajectory,
/// so trajectory `i` is the same whatever `n` is.
pub trait Simulator: std::fmt::Debug {
    /// Rate, channels and description.
    fn spec(&self) -> &Spec;

    /// Simulates trajectory number `index` with its own random stream `rng`.
    ///
    /// Returns [`SimError::NonFinite`] rather than writing NaN/inf.
    fn rollout(&self, index: usize, rng: &mut ChaCha8Rng, out: TrajectoryMut<'_>) -> Result<()>;

    /// Simulates `n` trajectories of `steps` steps from `seed`.
    fn simulate(&self, n: usize, steps: usize, seed: u64) -> Result<Trajectories> {
        self.simulate_with_progress(n, steps, seed, &mut |_| {})
    }

    /// Like [`Simulator::simulate`], calling `progress(i)` after trajectory `i` is done.
    fn simulate_with_progress(
        &self,
        n: usize,
        steps: usize,
        seed: u64,
        progress: &mut dyn FnMut(usize),
    ) -> Result<Trajectories> {
        let spec = self.spec();
        if n == 0 || steps == 0 {
            return Err(SimError::EmptyRequest {
                simulator: spec.name,
                trajectories: n,
                steps,
            });
        }
        let mut out = Trajectories::zeros(spec.clone(), seed, n, steps);
        let (d, a, c) = (spec.obs_dim(), spec.act_dim(), spec.cond_dim());
        let (lo, la, lc) = ((steps + 1) * d, steps * a, (steps + 1) * c);
        for i in 0..n {
            let mut rng = trajectory_rng(seed, i);
            let view = TrajectoryMut {
                observations: &mut out.observations[i * lo..(i + 1) * lo],
                actions: &mut out.actions[i * la..(i + 1) * la],
                conditions: &mut out.conditions[i * lc..(i + 1) * lc],
                steps,
            };
            self.rollout(i, &mut rng, view)?;
            progress(i);
        }
        Ok(out)
    }
}

/// The random stream of trajectory `index` under `seed`: one ChaCha8 key per seed, one stream
/// (nonce) per trajectory, so streams never overlap.
pub fn trajectory_rng(seed: u64, index: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(index as u64);
    rng
}
