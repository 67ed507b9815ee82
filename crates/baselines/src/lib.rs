//! The paper's baselines (Shaj et al., NeurIPS 2023, §5 and appendix E), each a
//! [`mts3_train::Forecaster`] trained by the same trainer as MTS3 and asked the same long-horizon
//! question (`mts3_train::predict`).
//!
//! Every baseline is configured like MTS3 — an unchecked config, `check()`, a checked config —
//! and names a window `H` ([`mts3_train::Forecaster::window`]): the unit of its imputation masks
//! and of the evaluation context, so that models compared are trained and scored alike.
//!
//! | kind | type | module |
//! |---|---|---|
//! | `"lstm"`, `"gru"` | [`RecurrentForecaster`] | [`recurrent`] |
//! | `"rkn"` | [`Rkn`] (locally linear transition, `mts3_belief::locally_linear`) | [`rkn`] |
//! | `"hip-rssm"` | [`HipRssm`] (the RKN conditioned on a task inferred by the set update) | [`rkn`] |
//! | `"ar-transformer"` | [`ArTransformer`] | [`transformer`] |
//! | `"multi-transformer"` | [`MultiTransformer`] | [`transformer`] |
//! | hold-last (no training) | [`hold_last_observation`] | [`hold_last`] |

pub mod hold_last;
pub mod recurrent;
pub mod rkn;
pub mod transformer;
pub mod window;

pub use hold_last::hold_last_observation;
pub use recurrent::{CheckedRecurrentConfig, RecurrentConfig, RecurrentForecaster};
pub use rkn::{CheckedRknConfig, HipRssm, HipRssmConfig, Rkn, RknConfig};
pub use transformer::{
    ArTransformer, ArTransformerConfig, MultiTransformer, MultiTransformerConfig,
};
pub use window::Window;
