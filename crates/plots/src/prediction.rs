//! Long-horizon prediction figure (paper, appendix C, Fig. 7–9): one panel per channel with the
//! ground truth, the predicted mean, its ±2σ band and the observed context.

use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::decimate::decimate;
use crate::error::Result;
use crate::figure::{
    Draw, FAMILY, Figure, PAD, TAB10, draw_header, figure_size, output_paths, plot_error, render,
};
use crate::legend::{Item, Swatch};
use crate::ticks::LinearLabels;

/// Ground truth: black.
const TRUTH: RGBColor = RGBColor(0, 0, 0);
/// Predicted mean: blue (matplotlib's `tab:blue`), its band the same at a quarter opacity.
const MEAN: RGBColor = RGBColor(31, 119, 180);
const BAND: RGBAColor = RGBAColor(31, 119, 180, 0.25);
/// Observed context: a light grey shade and a grey line where prediction starts.
const CONTEXT: RGBAColor = RGBAColor(0, 0, 0, 0.08);
const CONTEXT_EDGE: RGBColor = RGBColor(110, 110, 110);
/// Baseline means, dashed, in this order (tab10 after blue, without its grey).
pub(crate) const BASELINES: [RGBColor; 8] = [
    TAB10[1], TAB10[2], TAB10[3], TAB10[4], TAB10[5], TAB10[6], TAB10[8], TAB10[9],
];

/// One trajectory's long-horizon prediction, in raw units, for [`plot_prediction`].
///
/// All series are `T × D` row-major (row `t` is step `t`, at time `t·dt`). Colours: truth black
/// `#000000`, mean blue `#1f77b4` with its ±2σ band in the same blue at 25 % opacity, the
/// observed context shaded grey, baselines dashed in `#ff7f0e`, `#2ca02c`, `#d62728`, … (then
/// repeating).
#[derive(Clone, Copy, Debug)]
pub struct PredictionPlot<'a> {
    /// Figure title.
    pub title: &'a str,
    /// One name per channel (`D` of them), with the unit if known, e.g. `"joint 1 [rad]"`.
    pub channel_names: &'a [String],
    /// Seconds per step; the x axis is time in seconds.
    pub dt: f64,
    /// Observed steps `0..context`, shaded as the context (`0` for none, at most `T`).
    pub context: usize,
    /// Ground truth, `T × D`.
    pub truth: &'a [f32],
    /// Predicted mean of each step, `T × D`.
    pub mean: &'a [f32],
    /// Predicted variance of each step, `T × D`, non-negative.
    pub var: &'a [f32],
    /// Other predicted means to compare with (e.g. hold-last, a one-level model): label and
    /// `T × D` means. At most a handful keeps the panels readable.
    pub baselines: &'a [(&'a str, &'a [f32])],
}

/// Draws `p` to `STEM.png` and `STEM.svg` and returns their paths.
///
/// Layout by channel count `D`: one column for up to 3 channels, then 2×2, 3×2, 4×2, 3×3 and
/// 4×3 grids for up to 12, and 4 columns beyond. Each panel's y range covers the truth and every
/// mean; the band may extend it by half that span on each side and is clipped beyond, so one
/// diverging variance does not flatten the lines. Non-finite values are gaps (see the
/// [module docs](super)).
///
/// # Errors
/// [`PlotError`](crate::PlotError) if there are no channels, fewer than 2 steps, a series
/// whose length is not `T·D`, `dt` not positive and finite, `context > T`, a negative variance,
/// a channel of a series without any finite value, or a file that cannot be written.
pub fn plot_prediction(p: &PredictionPlot<'_>, stem: &Path) -> Result<[PathBuf; 2]> {
    output_paths(stem)?;
    let fig = PredictionFigure::new(p).map_err(|reason| plot_error(stem, reason))?;
    render(&fig, stem)
}

/// Consecutive finite points.
type Run = Vec<(f64, f64)>;
/// Consecutive finite band points: time, lower and upper edge.
type BandRun = Vec<(f64, f64, f64)>;

/// One channel, ready to draw.
#[derive(Debug)]
struct Panel {
    name: String,
    y: (f64, f64),
    truth: Vec<Run>,
    mean: Vec<Run>,
    /// Lower and upper edge of each run of the band.
    band: Vec<(Run, Run)>,
    baselines: Vec<Vec<Run>>,
}

/// A validated [`PredictionPlot`] with its layout.
#[derive(Debug)]
struct PredictionFigure {
    title: String,
    panels: Vec<Panel>,
    rows: usize,
    cols: usize,
    panel: (u32, u32),
    t_end: f64,
    /// End of the shaded context, seconds (`None` without context).
    context_end: Option<f64>,
    legend: Vec<Item>,
}

/// Panel grid `(rows, cols)` for `d` channels: time series want wide panels, so columns grow
/// slowly.
fn grid(d: usize) -> (usize, usize) {
    match d {
        0..=3 => (d.max(1), 1),
        4 => (2, 2),
        5 | 6 => (3, 2),
        7 | 8 => (4, 2),
        9 => (3, 3),
        10..=12 => (4, 3),
        _ => (d.div_ceil(4), 4),
    }
}

/// Panel size in px for a grid.
fn panel_size(rows: usize, cols: usize) -> (u32, u32) {
    let w = match cols {
        1 => 1200,
        2 => 700,
        3 => 520,
        _ => 440,
    };
    let h = match rows {
        1 => 400,
        2 => 300,
        3 => 270,
        _ => 240,
    };
    (w, h)
}

/// Splits channel `c` of a `T × D` series into runs of finite values.
fn runs(series: &[f32], d: usize, c: usize, dt: f64) -> Vec<Run> {
    let mut out: Vec<Run> = Vec::new();
    let mut cur: Run = Vec::new();
    for (t, row) in series.chunks_exact(d).enumerate() {
        let v = row[c];
        if v.is_finite() {
            cur.push((t as f64 * dt, f64::from(v)));
        } else if !cur.is_empty() {
            out.push(std::mem::take(&mut cur));
        }
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out
}

fn check_len(what: &str, len: usize, want: usize, t: usize, d: usize) -> Result<(), String> {
    if len == want {
        Ok(())
    } else {
        Err(format!(
            "{what} has {len} values, truth has T × D = {t} × {d} = {want}"
        ))
    }
}

impl PredictionFigure {
    fn new(p: &PredictionPlot<'_>) -> Result<Self, String> {
        let (t, d) = check(p)?;
        let panels = p
            .channel_names
            .iter()
            .enumerate()
            .map(|(c, name)| Panel::of_channel(p, t, c, name))
            .collect::<Result<Vec<_>, _>>()?;
        let legend = legend(p);
        let (rows, cols) = grid(d);
        Ok(Self {
            title: p.title.to_string(),
            panels,
            rows,
            cols,
            panel: panel_size(rows, cols),
            t_end: (t - 1) as f64 * p.dt,
            context_end: (p.context > 0).then_some(p.context as f64 * p.dt),
            legend,
        })
    }

    fn width(&self) -> u32 {
        self.cols as u32 * self.panel.0 + 2 * PAD
    }
}

/// The prediction's shapes and values checked against its truth: `(T, D)`.
fn check(p: &PredictionPlot<'_>) -> Result<(usize, usize), String> {
    let d = p.channel_names.len();
    if d == 0 {
        return Err("no channels (channel_names is empty)".into());
    }
    if p.truth.len() % d != 0 {
        return Err(format!(
            "truth has {} values, not a multiple of the {d} channels",
            p.truth.len()
        ));
    }
    let t = p.truth.len() / d;
    if t < 2 {
        return Err(format!("{t} steps; a prediction plot needs at least 2"));
    }
    let n = t * d;
    check_len("mean", p.mean.len(), n, t, d)?;
    check_len("var", p.var.len(), n, t, d)?;
    for (label, m) in p.baselines {
        check_len(&format!("baseline '{label}'"), m.len(), n, t, d)?;
    }
    if !(p.dt.is_finite() && p.dt > 0.0) {
        return Err(format!("dt = {} s, must be positive and finite", p.dt));
    }
    if p.context > t {
        return Err(format!("context = {} exceeds the {t} steps", p.context));
    }
    if let Some(i) = p.var.iter().position(|v| *v < 0.0) {
        return Err(format!(
            "var is negative ({}) at step {}, channel '{}'",
            p.var[i],
            i / d,
            p.channel_names[i % d]
        ));
    }
    Ok((t, d))
}

impl Panel {
    /// Channel `c`'s panel: its series in runs of finite values, thinned to the panel's pixel
    /// columns once its y range is known; an error where a series has no finite value.
    fn of_channel(p: &PredictionPlot<'_>, t: usize, c: usize, name: &str) -> Result<Self, String> {
        let d = p.channel_names.len();
        let none = |what: &str| format!("channel '{name}': {what} has no finite value");
        let truth = runs(p.truth, d, c, p.dt);
        if truth.is_empty() {
            return Err(none("truth"));
        }
        let mean = runs(p.mean, d, c, p.dt);
        if mean.is_empty() {
            return Err(none("mean"));
        }
        if !p.var.iter().skip(c).step_by(d).any(|v| v.is_finite()) {
            return Err(none("var"));
        }
        let mut baselines = Vec::with_capacity(p.baselines.len());
        for (label, m) in p.baselines {
            let r = runs(m, d, c, p.dt);
            if r.is_empty() {
                return Err(none(&format!("baseline '{label}'")));
            }
            baselines.push(r);
        }
        let band = band_runs(p.mean, p.var, d, c, p.dt);
        let y = y_range(&truth, &mean, &baselines, &band);
        // Thin every series to the panel's pixel columns once the range is known.
        let x_end = (t - 1) as f64 * p.dt;
        let columns = panel_size(grid(d).0, grid(d).1).0;
        let thin = |runs: Vec<Run>| -> Vec<Run> {
            runs.iter()
                .map(|r| decimate(r, 0.0, x_end, columns))
                .collect()
        };
        let band = band
            .into_iter()
            .map(|r| {
                let edge = |pick: fn(&(f64, f64, f64)) -> f64| -> Run {
                    let pts: Run = r.iter().map(|b| (b.0, pick(b).clamp(y.0, y.1))).collect();
                    decimate(&pts, 0.0, x_end, columns)
                };
                (edge(|b| b.1), edge(|b| b.2))
            })
            .collect();
        Ok(Panel {
            name: name.to_owned(),
            y,
            truth: thin(truth),
            mean: thin(mean),
            band,
            baselines: baselines.into_iter().map(thin).collect(),
        })
    }
}

/// The legend's items: context, truth, mean, band, then each baseline.
fn legend(p: &PredictionPlot<'_>) -> Vec<Item> {
    let mut items = Vec::new();
    if p.context > 0 {
        items.push(Item {
            label: "observed context".into(),
            swatch: Swatch::Patch(RGBAColor(0, 0, 0, 0.15)),
        });
    }
    items.push(Item {
        label: "ground truth".into(),
        swatch: Swatch::Line(TRUTH),
    });
    items.push(Item {
        label: "prediction mean".into(),
        swatch: Swatch::Line(MEAN),
    });
    items.push(Item {
        label: "mean ± 2σ".into(),
        swatch: Swatch::Patch(BAND),
    });
    for (i, (label, _)) in p.baselines.iter().enumerate() {
        items.push(Item {
            label: (*label).to_string(),
            swatch: Swatch::Dashed(BASELINES[i % BASELINES.len()]),
        });
    }
    items
}

/// `mean ± 2σ` of channel `c` where both are finite, in runs.
fn band_runs(mean: &[f32], var: &[f32], d: usize, c: usize, dt: f64) -> Vec<BandRun> {
    let mut out: Vec<BandRun> = Vec::new();
    let mut cur: BandRun = Vec::new();
    for (t, (m, v)) in mean.chunks_exact(d).zip(var.chunks_exact(d)).enumerate() {
        let (m, v) = (f64::from(m[c]), f64::from(v[c]));
        let half = 2.0 * v.sqrt();
        if m.is_finite() && half.is_finite() {
            cur.push((t as f64 * dt, m - half, m + half));
        } else if !cur.is_empty() {
            out.push(std::mem::take(&mut cur));
        }
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out
}

/// The y range: truth and means padded by 5 %, widened for the band by at most half their span
/// on each side.
fn y_range(truth: &[Run], mean: &[Run], baselines: &[Vec<Run>], band: &[BandRun]) -> (f64, f64) {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    let lines = truth
        .iter()
        .chain(mean)
        .chain(baselines.iter().flatten())
        .flatten();
    for &(_, v) in lines {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    let span = if hi > lo {
        hi - lo
    } else {
        (hi.abs() * 0.1).max(1e-6)
    };
    let (mut blo, mut bhi) = (lo, hi);
    for &(_, l, h) in band.iter().flatten() {
        blo = blo.min(l);
        bhi = bhi.max(h);
    }
    let pad = 0.05 * span;
    (
        (lo - pad).min(blo.max(lo - 0.5 * span)),
        (hi + pad).max(bhi.min(hi + 0.5 * span)),
    )
}

impl Figure for PredictionFigure {
    fn size(&self) -> (u32, u32) {
        figure_size(self.width(), &self.legend, self.rows, self.panel.1)
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Draw {
        let body = draw_header(root, &self.title, &self.legend)?;
        let areas = body.split_evenly((self.rows, self.cols));
        for (i, (area, panel)) in areas.iter().zip(&self.panels).enumerate() {
            let bottom = i + self.cols >= self.panels.len();
            self.draw_panel(panel, area, bottom)?;
        }
        Ok(())
    }
}

impl PredictionFigure {
    fn draw_panel<DB: DrawingBackend>(
        &self,
        p: &Panel,
        area: &DrawingArea<DB, Shift>,
        bottom: bool,
    ) -> Draw {
        let (lo, hi) = p.y;
        let x_ticks = (self.panel.0 / 80).max(3) as usize;
        let y_ticks = (self.panel.1 / 55).clamp(3, 8) as usize;
        let x_labels = LinearLabels::new(0.0, self.t_end, x_ticks);
        let y_labels = LinearLabels::new(lo, hi, y_ticks);
        let x_fmt = |v: &f64| x_labels.label(*v);
        let y_fmt = |v: &f64| y_labels.label(*v);

        let mut chart = ChartBuilder::on(area)
            .caption(&p.name, (FAMILY, 18.0).into_font().color(&BLACK))
            .margin_top(4)
            .margin_bottom(4)
            .margin_left(4)
            .margin_right(24)
            .x_label_area_size(if bottom { 50 } else { 28 })
            .y_label_area_size(76)
            .build_cartesian_2d(0f64..self.t_end, lo..hi)?;
        let mut mesh = chart.configure_mesh();
        mesh.light_line_style(TRANSPARENT)
            .bold_line_style(RGBColor(228, 228, 228))
            .axis_style(RGBColor(90, 90, 90))
            .x_labels(x_ticks)
            .y_labels(y_ticks)
            .x_label_formatter(&x_fmt)
            .y_label_formatter(&y_fmt)
            .label_style((FAMILY, 15.0).into_font().color(&RGBColor(40, 40, 40)))
            .axis_desc_style((FAMILY, 16.0).into_font().color(&BLACK));
        if bottom {
            mesh.x_desc("time [s]");
        }
        mesh.draw()?;

        if let Some(end) = self.context_end {
            let end = end.min(self.t_end);
            chart.draw_series(std::iter::once(Rectangle::new(
                [(0.0, lo), (end, hi)],
                CONTEXT.filled(),
            )))?;
            chart.draw_series(LineSeries::new([(end, lo), (end, hi)], CONTEXT_EDGE))?;
        }
        for (lower, upper) in &p.band {
            let pts: Vec<(f64, f64)> = lower.iter().chain(upper.iter().rev()).copied().collect();
            chart.draw_series(std::iter::once(Polygon::new(pts, BAND.filled())))?;
        }
        for run in &p.truth {
            chart.draw_series(LineSeries::new(run.iter().copied(), TRUTH.stroke_width(2)))?;
        }
        for (k, runs) in p.baselines.iter().enumerate() {
            let color = BASELINES[k % BASELINES.len()];
            for run in runs {
                chart.draw_series(DashedLineSeries::new(
                    run.iter().copied(),
                    9,
                    6,
                    color.stroke_width(2),
                ))?;
            }
        }
        for run in &p.mean {
            chart.draw_series(LineSeries::new(run.iter().copied(), MEAN.stroke_width(2)))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_holds_every_channel_without_an_empty_row() {
        for d in 1..=20 {
            let (r, c) = grid(d);
            assert!(r * c >= d, "{d}: {r}×{c}");
            assert!((r - 1) * c < d, "{d}: {r}×{c} has an empty row");
        }
    }

    #[test]
    fn runs_break_at_non_finite_values() {
        let s = [1.0, f32::NAN, 2.0, 3.0, f32::INFINITY, 4.0];
        // D = 1.
        let r = runs(&s, 1, 0, 0.5);
        assert_eq!(
            r,
            vec![
                vec![(0.0, 1.0)],
                vec![(1.0, 2.0), (1.5, 3.0)],
                vec![(2.5, 4.0)]
            ]
        );
    }

    #[test]
    fn band_widens_the_range_by_at_most_half_the_span() {
        let truth = vec![vec![(0.0, 0.0), (1.0, 1.0)]];
        let band = vec![vec![(0.0, -100.0, 100.0)]];
        let (lo, hi) = y_range(&truth, &[], &[], &band);
        assert_eq!((lo, hi), (-0.5, 1.5));
        let band = vec![vec![(0.0, -0.2, 1.1)]];
        let (lo, hi) = y_range(&truth, &[], &[], &band);
        assert!((lo + 0.2).abs() < 1e-12 && (hi - 1.1).abs() < 1e-12);
    }
}
