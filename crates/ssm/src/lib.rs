//! The trainable N-level MTS3 world model.

pub mod metrics;
