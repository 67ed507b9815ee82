//! What a simulator produces: its rate and the meaning of every channel.

pub use mts3_data::Channel;

/// Static description of a simulator's output.
#[derive(Debug, Clone, PartialEq)]
pub struct Spec {
    /// Registry name, e.g. `"maze2d"`.
    pub name: &'static str,
    /// Output (logging) rate in Hz; one step of a trajectory lasts `1 / rate_hz` seconds.
    pub rate_hz: f64,
    /// Internal integration steps per output step (the integrator runs at `rate_hz * substeps`).
    pub substeps: usize,
    /// Observation channels, in order.
    pub observations: Vec<Channel>,
    /// Action channels, in order. Action `t` acts between observations `t` and `t + 1`.
    pub actions: Vec<Channel>,
    /// Hidden, slowly changing condition channels (ground truth, never part of the observation).
    pub conditions: Vec<Channel>,
    /// One-line human description with provenance.
    pub description: String,
}

impl Spec {
    /// Number of observation channels.
    pub fn obs_dim(&self) -> usize {
        self.observations.len()
    }
    /// Number of action channels.
    pub fn act_dim(&self) -> usize {
        self.actions.len()
    }
    /// Number of hidden condition channels.
    pub fn cond_dim(&self) -> usize {
        self.conditions.len()
    }
}

/// Builds a channel list from `(name, unit)` pairs.
pub(crate) fn channels(list: &[(&str, &str)]) -> Vec<Channel> {
    list.iter().map(|(n, u)| Channel::new(*n, *u)).collect()
}
