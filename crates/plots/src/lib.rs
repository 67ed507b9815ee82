//! Figures of predictions and metrics, written as PNG and SVG side by side.
//!
//! Plain data in, files out, no training code involved, so the `mts3` program, the demo and
//! `cargo xtask reproduce` draw the same figures:
//!
//! - [`plot_prediction`]: long-horizon predictions like the paper's appendix C figures (Fig. 7–9):
//!   one panel per channel, ground truth, predicted mean with a ±2σ band, the observed context
//!   shaded, optional baseline means dashed;
//! - [`plot_curves`] / [`plot_charts`]: lines with optional ±std bands, e.g. RMSE and NLL versus
//!   horizon for several models (paper Fig. 4, Table 1) or training and validation NLL per epoch;
//!   [`plot_charts`] puts several charts side by side with one shared legend.
//!
//! Every call writes `STEM.png` and `STEM.svg` and returns their paths. Both figures are rendered
//! in memory first and then written with `mts3_data::atomic::write_atomic`, so a failed call leaves
//! no half-written file. The parent folder must exist.
//!
//! # Non-finite values
//! A NaN or ±inf value is a gap: the point is left out and the line (or band) is broken there, so
//! a masked observation or a diverged step is visible rather than silently bridged. A series
//! without a single finite value, a negative variance or band, shapes that do not fit, an empty
//! input and an unwritable path are [`PlotError`] errors, never panics.
//!
//! # Text
//! Text is drawn with the bundled DejaVu Sans subset (`assets/DejaVuSans-subset.ttf`, licence
//! beside it): printable ASCII, Greek letters, `° ± ² ³ µ · × – — … − √ ∞ ≈ ≤ ≥` and super- and
//! subscript digits. Other characters in titles or channel names are drawn as empty boxes in the
//! PNG (the SVG leaves fonts to the viewer).
//!
//! # Cost
//! Rendering and writing both files takes 11–73 ms per figure in release builds (12 panels of
//! 2500 steps with a baseline: 44–73 ms, 721 KB PNG, 660 KB SVG), measured on the 2-core
//! development machine under load with
//! `cargo run -p mts3-plots --release --example plots -- /tmp/plots`, which prints each time. Series
//! longer than four points per pixel column are thinned first (first, lowest, highest and last
//! point of each column), so a 20 000-step horizon gives a 102 KB SVG (test
//! `long_horizons_are_thinned_to_the_panel`).
//!
//! # Example
//! ```
//! use mts3_plots::{Curve, PredictionPlot, plot_curves, plot_prediction};
//!
//! let dir = std::env::temp_dir().join(format!("mts3-plot-doc-{}", std::process::id()));
//! std::fs::create_dir_all(&dir)?;
//! // Two channels over 100 steps of 0.01 s; the first 30 steps observed.
//! let (t, d) = (100, 2);
//! let truth: Vec<f32> = (0..t * d).map(|i| ((i / d) as f32 * 0.1 + (i % d) as f32).sin()).collect();
//! let mean: Vec<f32> = truth.iter().map(|v| v * 0.9).collect();
//! let var = vec![0.01f32; t * d];
//! let names = ["q1 [rad]".to_string(), "q2 [rad]".to_string()];
//! let [png, svg] = plot_prediction(
//!     &PredictionPlot {
//!         title: "MTS3, test trajectory 0",
//!         channel_names: &names,
//!         dt: 0.01,
//!         context: 30,
//!         truth: &truth,
//!         mean: &mean,
//!         var: &var,
//!         baselines: &[],
//!     },
//!     &dir.join("prediction"),
//! )?;
//! assert!(png.exists() && svg.exists());
//!
//! let horizon = [0.5, 1.0, 2.0];
//! let rmse = [0.01, 0.02, 0.04];
//! let curves = [Curve { label: "MTS3", x: &horizon, y: &rmse, band: None }];
//! plot_curves("RMSE vs horizon", "horizon [s]", "RMSE [rad]", &curves, false, &dir.join("rmse"))?;
//! # std::fs::remove_dir_all(&dir).ok();
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

mod curves;
mod decimate;
mod error;
mod figure;
mod legend;
mod prediction;
mod text;
mod ticks;

pub use curves::{Chart, Curve, plot_charts, plot_curves};
pub use error::{PlotError, Result};
pub use prediction::{PredictionPlot, plot_prediction};
