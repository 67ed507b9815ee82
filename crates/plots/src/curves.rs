//! Line charts with optional ±std bands: RMSE or NLL versus horizon for several models, training
//! and validation curves per epoch. Several charts can share one figure and one legend.

use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::coord::combinators::BindKeyPoints;
use plotters::prelude::*;

use crate::error::Result;
use crate::figure::{
    Draw, FAMILY, Figure, PAD, TAB10, draw_header, figure_size, output_paths, plot_error, render,
};
use crate::legend::{Item, Swatch};
use crate::ticks::{LinearLabels, log_label, nice_step};

/// Curve colours by first appearance of a label, so a model keeps its colour in every chart
/// of a figure.
const PALETTE: [RGBColor; 10] = TAB10;

/// Curves with at most this many points also get a marker at each point (horizons, seeds).
const MARKERS_UP_TO: usize = 40;

/// One line of a chart.
#[derive(Clone, Copy, Debug)]
pub struct Curve<'a> {
    /// Legend label; curves of the same label in one figure share a colour. Empty: no legend entry.
    pub label: &'a str,
    /// Abscissae (e.g. horizon in seconds, epoch), all finite; drawn in the given order.
    pub x: &'a [f64],
    /// Values, one per `x`.
    pub y: &'a [f64],
    /// Optional half-width of a shaded band around `y` (e.g. the std across seeds), one per `x`,
    /// non-negative; a non-finite value leaves a gap in the band only.
    pub band: Option<&'a [f64]>,
}

/// One chart of [`plot_charts`].
#[derive(Clone, Copy, Debug)]
pub struct Chart<'a> {
    /// Caption above the chart (may be empty).
    pub title: &'a str,
    /// X axis label, e.g. `"horizon [s]"`.
    pub x_label: &'a str,
    /// Y axis label, e.g. `"RMSE [rad]"`.
    pub y_label: &'a str,
    /// The lines.
    pub curves: &'a [Curve<'a>],
    /// Logarithmic y axis (every finite value and band edge `y + band` must then be positive).
    pub log_y: bool,
}

/// Draws one chart of `curves` to `STEM.png` and `STEM.svg` and returns their paths.
///
/// Colours follow the order of first appearance of the labels (blue, orange, green, …). Points
/// with a non-finite `y` are gaps (see the [module docs](super)); on a log axis the lower band
/// edge is clipped at the bottom of the chart where `y − band ≤ 0`.
///
/// # Errors
/// As [`plot_charts`].
pub fn plot_curves(
    title: &str,
    x_label: &str,
    y_label: &str,
    curves: &[Curve<'_>],
    log_y: bool,
    stem: &Path,
) -> Result<[PathBuf; 2]> {
    let chart = Chart {
        title: "",
        x_label,
        y_label,
        curves,
        log_y,
    };
    plot_charts(title, &[chart], stem)
}

/// Draws `charts` side by side (up to 3 per row) under one `title` and one shared legend, to
/// `STEM.png` and `STEM.svg`; e.g. RMSE | NLL versus horizon.
///
/// # Errors
/// [`PlotError`](crate::PlotError) if there is no chart, a chart without curves, a curve
/// with no point or no finite `y`, `y` or `band` of another length than `x`, a non-finite `x`,
/// a negative band where `y` is finite, a non-positive `y` on a log axis, or a file that cannot
/// be written.
pub fn plot_charts(title: &str, charts: &[Chart<'_>], stem: &Path) -> Result<[PathBuf; 2]> {
    output_paths(stem)?;
    let fig = ChartsFigure::new(title, charts).map_err(|reason| plot_error(stem, reason))?;
    render(&fig, stem)
}

/// One curve, ready to draw.
#[derive(Debug)]
struct Line {
    color: RGBColor,
    /// Runs of finite points.
    runs: Vec<Vec<(f64, f64)>>,
    /// Runs of `(x, lower, upper)`, clipped to the chart.
    band: Vec<Vec<(f64, f64, f64)>>,
    markers: bool,
}

#[derive(Debug)]
struct Panel {
    title: String,
    x_label: String,
    y_label: String,
    x: (f64, f64),
    y: (f64, f64),
    log_y: bool,
    lines: Vec<Line>,
}

#[derive(Debug)]
struct ChartsFigure {
    title: String,
    panels: Vec<Panel>,
    cols: usize,
    rows: usize,
    panel: (u32, u32),
    legend: Vec<Item>,
}

/// Pads `(lo, hi)` by 5 % (multiplicatively on a log axis); a single value gets a unit-ish range.
fn pad(lo: f64, hi: f64, log: bool) -> (f64, f64) {
    if log {
        let r = if hi > lo { (hi / lo).powf(0.05) } else { 2.0 };
        (lo / r, hi * r)
    } else {
        let span = if hi > lo {
            hi - lo
        } else {
            (hi.abs() * 0.2).max(1e-6) * 10.0
        };
        (lo - 0.05 * span, hi + 0.05 * span)
    }
}

fn check_curve(c: &Curve<'_>, log_y: bool) -> Result<(), String> {
    let name = format!("curve '{}'", c.label);
    if c.x.is_empty() {
        return Err(format!("{name} has no points"));
    }
    if c.y.len() != c.x.len() {
        return Err(format!(
            "{name}: y has {} values, x has {}",
            c.y.len(),
            c.x.len()
        ));
    }
    if let Some(b) = c.band
        && b.len() != c.x.len()
    {
        return Err(format!(
            "{name}: band has {} values, x has {}",
            b.len(),
            c.x.len()
        ));
    }
    if let Some(i) = c.x.iter().position(|v| !v.is_finite()) {
        return Err(format!("{name}: x[{i}] = {} is not finite", c.x[i]));
    }
    if !c.y.iter().any(|v| v.is_finite()) {
        return Err(format!("{name} has no finite y value"));
    }
    for (i, y) in c.y.iter().enumerate() {
        if !y.is_finite() {
            continue;
        }
        if log_y && *y <= 0.0 {
            return Err(format!(
                "{name}: y = {y} at x = {} on a logarithmic axis",
                c.x[i]
            ));
        }
        if let Some(b) = c.band
            && b[i] < 0.0
        {
            return Err(format!("{name}: band[{i}] = {} is negative", b[i]));
        }
    }
    Ok(())
}

impl ChartsFigure {
    fn new(title: &str, charts: &[Chart<'_>]) -> Result<Self, String> {
        if charts.is_empty() {
            return Err("no charts".into());
        }
        let mut labels: Vec<&str> = Vec::new();
        for (k, chart) in charts.iter().enumerate() {
            if chart.curves.is_empty() {
                return Err(format!("chart {k} ('{}') has no curves", chart.title));
            }
            for c in chart.curves {
                check_curve(c, chart.log_y)?;
                if !labels.contains(&c.label) {
                    labels.push(c.label);
                }
            }
        }
        let color_of = |label: &str| {
            let i = labels.iter().position(|l| *l == label).unwrap_or(0);
            PALETTE[i % PALETTE.len()]
        };

        let mut panels = Vec::with_capacity(charts.len());
        for chart in charts {
            let (mut xlo, mut xhi) = (f64::INFINITY, f64::NEG_INFINITY);
            let (mut ylo, mut yhi) = (f64::INFINITY, f64::NEG_INFINITY);
            for c in chart.curves {
                for (i, (&x, &y)) in c.x.iter().zip(c.y).enumerate() {
                    if !y.is_finite() {
                        continue;
                    }
                    let b = c.band.map_or(0.0, |b| b[i]);
                    let b = if b.is_finite() { b } else { 0.0 };
                    xlo = xlo.min(x);
                    xhi = xhi.max(x);
                    yhi = yhi.max(y + b);
                    // On a log axis a band reaching zero or below must not decide the range.
                    let low = if chart.log_y && y - b <= 0.0 {
                        y
                    } else {
                        y - b
                    };
                    ylo = ylo.min(low);
                }
            }
            // A little room at both ends so end markers are not cut in half.
            let x = if xhi > xlo {
                let m = 0.02 * (xhi - xlo);
                (xlo - m, xhi + m)
            } else {
                pad(xlo, xhi, false)
            };
            let y = pad(ylo, yhi, chart.log_y);
            let lines = chart
                .curves
                .iter()
                .map(|c| line(c, color_of(c.label), y))
                .collect();
            panels.push(Panel {
                title: chart.title.to_string(),
                x_label: chart.x_label.to_string(),
                y_label: chart.y_label.to_string(),
                x,
                y,
                log_y: chart.log_y,
                lines,
            });
        }

        let legend = labels
            .iter()
            .filter(|l| !l.is_empty())
            .map(|l| Item {
                label: (*l).to_string(),
                swatch: Swatch::Line(color_of(l)),
            })
            .collect();
        let cols = charts.len().min(3);
        let rows = charts.len().div_ceil(cols);
        let panel = if charts.len() == 1 {
            (960, 600)
        } else {
            (640, 480)
        };
        Ok(Self {
            title: title.to_string(),
            panels,
            cols,
            rows,
            panel,
            legend,
        })
    }
}

/// Runs of finite points of `c` and its band clipped to `y`.
fn line(c: &Curve<'_>, color: RGBColor, y: (f64, f64)) -> Line {
    /// Appends `p` to the last run, or starts a new run at a gap (`None`).
    fn extend<P>(runs: &mut Vec<Vec<P>>, p: Option<P>) {
        match (p, runs.last_mut()) {
            (Some(p), Some(r)) => r.push(p),
            (None, Some(r)) if !r.is_empty() => runs.push(Vec::new()),
            _ => {}
        }
    }
    let mut runs: Vec<Vec<(f64, f64)>> = vec![Vec::new()];
    let mut band: Vec<Vec<(f64, f64, f64)>> = vec![Vec::new()];
    for (i, (&xv, &yv)) in c.x.iter().zip(c.y).enumerate() {
        let finite = yv.is_finite();
        extend(&mut runs, finite.then_some((xv, yv)));
        let half = c.band.map(|b| b[i]).filter(|b| finite && b.is_finite());
        extend(
            &mut band,
            half.map(|b| (xv, (yv - b).clamp(y.0, y.1), (yv + b).clamp(y.0, y.1))),
        );
    }
    runs.retain(|r| !r.is_empty());
    band.retain(|r| !r.is_empty());
    let points: usize = runs.iter().map(Vec::len).sum();
    Line {
        color,
        runs,
        band,
        markers: points <= MARKERS_UP_TO,
    }
}

impl Figure for ChartsFigure {
    fn size(&self) -> (u32, u32) {
        figure_size(
            self.cols as u32 * self.panel.0 + 2 * PAD,
            &self.legend,
            self.rows,
            self.panel.1,
        )
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Draw {
        let body = draw_header(root, &self.title, &self.legend)?;
        for (area, panel) in body
            .split_evenly((self.rows, self.cols))
            .iter()
            .zip(&self.panels)
        {
            if panel.log_y {
                draw_log(panel, area)?;
            } else {
                draw_linear(panel, area)?;
            }
        }
        Ok(())
    }
}

fn builder<'a, 'b, DB: DrawingBackend>(
    p: &'b Panel,
    area: &'a DrawingArea<DB, Shift>,
) -> ChartBuilder<'a, 'b, DB> {
    let mut b = ChartBuilder::on(area);
    if !p.title.is_empty() {
        b.caption(&p.title, (FAMILY, 20.0).into_font().color(&BLACK));
    }
    b.margin_top(6)
        .margin_bottom(4)
        .margin_left(4)
        .margin_right(28)
        .x_label_area_size(56)
        .y_label_area_size(86);
    b
}

fn draw_linear<DB: DrawingBackend>(p: &Panel, area: &DrawingArea<DB, Shift>) -> Draw {
    let x_ticks = 8;
    let y_ticks = 7;
    let x_labels = LinearLabels::new(p.x.0, p.x.1, x_ticks);
    let y_labels = LinearLabels::new(p.y.0, p.y.1, y_ticks);
    let x_fmt = |v: &f64| x_labels.label(*v);
    let y_fmt = |v: &f64| y_labels.label(*v);
    let mut chart = builder(p, area).build_cartesian_2d(p.x.0..p.x.1, p.y.0..p.y.1)?;
    chart
        .configure_mesh()
        .light_line_style(TRANSPARENT)
        .bold_line_style(RGBColor(228, 228, 228))
        .axis_style(RGBColor(90, 90, 90))
        .x_labels(x_ticks)
        .y_labels(y_ticks)
        .x_label_formatter(&x_fmt)
        .y_label_formatter(&y_fmt)
        .label_style((FAMILY, 15.0).into_font().color(&RGBColor(40, 40, 40)))
        .axis_desc_style((FAMILY, 17.0).into_font().color(&BLACK))
        .x_desc(p.x_label.as_str())
        .y_desc(p.y_label.as_str())
        .draw()?;
    draw_lines(&mut chart, &p.lines)
}

fn draw_log<DB: DrawingBackend>(p: &Panel, area: &DrawingArea<DB, Shift>) -> Draw {
    let x_ticks = 8;
    let x_labels = LinearLabels::new(p.x.0, p.x.1, x_ticks);
    let x_fmt = |v: &f64| x_labels.label(*v);
    let ticks = log_ticks(p.y.0, p.y.1);
    let y_fmt = |v: &f64| log_label(*v);
    let mut chart = builder(p, area).build_cartesian_2d(
        p.x.0..p.x.1,
        (p.y.0..p.y.1).log_scale().with_key_points(ticks.clone()),
    )?;
    chart
        .configure_mesh()
        .light_line_style(TRANSPARENT)
        .bold_line_style(RGBColor(228, 228, 228))
        .axis_style(RGBColor(90, 90, 90))
        .x_labels(x_ticks)
        .y_labels(ticks.len())
        .x_label_formatter(&x_fmt)
        .y_label_formatter(&y_fmt)
        .label_style((FAMILY, 15.0).into_font().color(&RGBColor(40, 40, 40)))
        .axis_desc_style((FAMILY, 17.0).into_font().color(&BLACK))
        .x_desc(p.x_label.as_str())
        .y_desc(p.y_label.as_str())
        .draw()?;
    draw_lines(&mut chart, &p.lines)
}

/// Ticks of a log axis over `[lo, hi]`: the decades, with 2 and 5 (or every digit) between them
/// while there are few decades, and evenly spaced ticks if that leaves fewer than two.
pub(crate) fn log_ticks(lo: f64, hi: f64) -> Vec<f64> {
    let decades = (hi / lo).log10();
    let digits: &[f64] = if decades < 1.0 {
        &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]
    } else if decades < 3.5 {
        &[1.0, 2.0, 5.0]
    } else {
        &[1.0]
    };
    // Every other decade (or fewer) once there are many.
    let every = (decades / 8.0).ceil().max(1.0) as i32;
    let mut ticks = Vec::new();
    let first = lo.log10().floor() as i32;
    let last = hi.log10().ceil() as i32;
    for k in first..=last {
        if k.rem_euclid(every) != 0 {
            continue;
        }
        for m in digits {
            let v = m * 10f64.powi(k);
            if v >= lo && v <= hi {
                ticks.push(v);
            }
        }
    }
    if ticks.len() < 2 {
        let step = nice_step(lo, hi, 5);
        let mut v = (lo / step).ceil() * step;
        ticks.clear();
        while v <= hi {
            ticks.push(v);
            v += step;
        }
    }
    ticks
}

fn draw_lines<DB, CT>(chart: &mut ChartContext<'_, DB, CT>, lines: &[Line]) -> Draw
where
    DB: DrawingBackend,
    CT: CoordTranslate<From = (f64, f64)>,
{
    for l in lines {
        for run in &l.band {
            let pts: Vec<(f64, f64)> = run
                .iter()
                .map(|&(x, lo, _)| (x, lo))
                .chain(run.iter().rev().map(|&(x, _, hi)| (x, hi)))
                .collect();
            chart.draw_series(std::iter::once(Polygon::new(
                pts,
                l.color.mix(0.2).filled(),
            )))?;
        }
    }
    for l in lines {
        for run in &l.runs {
            chart.draw_series(LineSeries::new(
                run.iter().copied(),
                l.color.stroke_width(2),
            ))?;
            if l.markers {
                chart.draw_series(run.iter().map(|&p| Circle::new(p, 4, l.color.filled())))?;
            }
        }
    }
    Ok(())
}
