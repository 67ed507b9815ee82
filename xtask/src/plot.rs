//! PNG plots of one simulated trajectory (plotters, bundled font: no system font lookup).

use std::path::Path;
use std::sync::Once;

use mts3_sim::{MEDIUM_MAZE, Trajectories};
use plotters::prelude::*;
use plotters::style::FontStyle;

type Res = Result<(), Box<dyn std::error::Error>>;

/// One small chart: its caption, its `(t, value)` points and its colour.
type Panel = (String, Vec<(f32, f32)>, RGBColor);

/// DejaVu Sans subset to ASCII (see `assets/DejaVuSans-LICENSE.txt`).
static FONT: &[u8] = include_bytes!("../assets/DejaVuSans-ASCII.ttf");

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The bytes are a valid TrueType font checked in with the repository.
        plotters::style::register_font("sans-serif", FontStyle::Normal, FONT)
            .unwrap_or_else(|_| panic!("bundled font is invalid"));
    });
}

/// Plots every observation, action and hidden-condition channel of trajectory `i` over time;
/// for Maze2D also the path through the maze.
pub(crate) fn trajectory(tr: &Trajectories, i: usize, png: &Path) -> Res {
    register_font();
    let spec = &tr.spec;
    let dt = tr.dt() as f32;
    let mut panels: Vec<Panel> = Vec::new();
    for (k, ch) in spec.observations.iter().enumerate() {
        let pts = (0..=tr.steps)
            .map(|t| (t as f32 * dt, tr.observation(i, t)[k]))
            .collect();
        panels.push((
            format!("obs {} [{}]", ch.name, ch.unit),
            pts,
            RGBColor(31, 119, 180),
        ));
    }
    for (k, ch) in spec.actions.iter().enumerate() {
        let pts = (0..tr.steps)
            .map(|t| (t as f32 * dt, tr.action(i, t)[k]))
            .collect();
        panels.push((
            format!("action {} [{}]", ch.name, ch.unit),
            pts,
            RGBColor(255, 127, 14),
        ));
    }
    for (k, ch) in spec.conditions.iter().enumerate() {
        let pts = (0..=tr.steps)
            .map(|t| (t as f32 * dt, tr.condition(i, t)[k]))
            .collect();
        panels.push((
            format!("hidden {} [{}]", ch.name, ch.unit),
            pts,
            RGBColor(44, 160, 44),
        ));
    }
    let maze = spec.name == "maze2d";
    let cols = 3;
    let rows = panels.len().div_ceil(cols);
    let (w, panel_h) = (1200u32, 170u32);
    let maze_h = if maze { 520 } else { 0 };
    let root =
        BitMapBackend::new(png, (w, 40 + maze_h + rows as u32 * panel_h)).into_drawing_area();
    root.fill(&WHITE)?;
    let title = format!(
        "{}: trajectory {i}, seed {}, {} steps at {} Hz",
        spec.name, tr.seed, tr.steps, spec.rate_hz
    );
    let (head, body) = root.split_vertically(40);
    head.titled(&title, ("sans-serif", 22))?;
    let body = if maze {
        let (top, rest) = body.split_vertically(maze_h);
        maze_path(tr, i, &top)?;
        rest
    } else {
        body
    };
    for (area, (name, pts, color)) in body.split_evenly((rows, cols)).iter().zip(&panels) {
        let (lo, hi) = pts
            .iter()
            .fold((f32::MAX, f32::MIN), |(a, b), p| (a.min(p.1), b.max(p.1)));
        let pad = ((hi - lo) * 0.05).max(1e-3);
        let t_end = pts.last().map_or(1.0, |p| p.0).max(dt);
        let mut chart = ChartBuilder::on(area)
            .caption(name, ("sans-serif", 14))
            .margin(6)
            .x_label_area_size(30)
            .y_label_area_size(48)
            .build_cartesian_2d(0f32..t_end, (lo - pad)..(hi + pad))?;
        chart
            .configure_mesh()
            .light_line_style(WHITE)
            .label_style(("sans-serif", 11))
            .x_desc("t [s]")
            .axis_desc_style(("sans-serif", 11))
            .draw()?;
        chart.draw_series(LineSeries::new(pts.iter().copied(), color))?;
    }
    root.present()?;
    Ok(())
}

/// The maze walls and the ball's path (x = row, y = column, as in D4RL).
fn maze_path<DB: DrawingBackend>(
    tr: &Trajectories,
    i: usize,
    area: &DrawingArea<DB, plotters::coord::Shift>,
) -> Res
where
    DB::ErrorType: 'static,
{
    let rows = MEDIUM_MAZE.len() as f32;
    let cols = MEDIUM_MAZE[0].len() as f32;
    let (w, _) = area.dim_in_pixel();
    let side = 500u32.min(w);
    let area = area.margin(5, 5, (w - side) as i32 / 2, (w - side) as i32 / 2);
    // Columns run left to right, rows top to bottom, like the layout text.
    let mut chart = ChartBuilder::on(&area)
        .caption(
            "path through the D4RL medium maze (start: circle)",
            ("sans-serif", 14),
        )
        .build_cartesian_2d(-0.5f32..cols - 0.5, (rows - 0.5)..-0.5f32)?;
    for (r, line) in MEDIUM_MAZE.iter().enumerate() {
        for (c, ch) in line.chars().enumerate() {
            if ch == '#' {
                let (x, y) = (c as f32, r as f32);
                chart.draw_series(std::iter::once(Rectangle::new(
                    [(x - 0.5, y - 0.5), (x + 0.5, y + 0.5)],
                    RGBColor(90, 90, 90).filled(),
                )))?;
            }
        }
    }
    let pts: Vec<(f32, f32)> = (0..=tr.steps)
        .map(|t| {
            let o = tr.observation(i, t);
            (o[1], o[0])
        })
        .collect();
    chart.draw_series(LineSeries::new(
        pts.iter().copied(),
        &RGBColor(31, 119, 180),
    ))?;
    chart.draw_series(std::iter::once(Circle::new(pts[0], 6, RED.filled())))?;
    Ok(())
}
