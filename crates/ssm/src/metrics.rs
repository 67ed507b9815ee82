//! Evaluation metrics of probabilistic multi-step predictions (SPEC §7).
