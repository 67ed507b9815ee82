//! Plots one Schunk arm trajectory (angles and torques against time) for `docs/datasets.md`.
//!
//! ```sh
//! MTS3_SCHUNK_DIR=../shared/data/schunk-arm \
//!   cargo run -p mts3-data --example plot_schunk -- docs/schunk-measurement_1.png
//! ```
//! Text needs a TrueType font: `MTS3_FONT` (default: DejaVu Sans of Debian / Ubuntu).

use std::error::Error;

use mts3_data::{load_schunk, schunk_dir};
use plotters::prelude::*;

const ID: &str = "measurement_1";

fn main() -> Result<(), Box<dyn Error>> {
    let out = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "schunk-measurement_1.png".into());
    let font = std::env::var("MTS3_FONT")
        .unwrap_or_else(|_| "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf".into());
    let bytes: &'static [u8] = Box::leak(
        std::fs::read(&font)
            .map_err(|e| format!("font {font}: {e} (set MTS3_FONT)"))?
            .into_boxed_slice(),
    );
    plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
        .map_err(|_| format!("font {font} is not a TrueType/OpenType font"))?;

    let set = load_schunk(schunk_dir(None)?)?;
    let i = set.position(ID).ok_or("no measurement_1")?;
    let tr = &set.trajectories()[i];
    let meta = set.metadata();
    let dt = 1.0 / meta.rate_hz;
    let (ds, da) = (meta.obs_dim(), meta.act_dim());

    let root = BitMapBackend::new(&out, (1000, 720)).into_drawing_area();
    root.fill(&WHITE)?;
    let (top, bottom) = root.split_vertically(360);
    let panels: [(_, &str, usize, &[f32], usize); 2] = [
        (top, "joint angle [rad]", ds, tr.states(), 0),
        (bottom, "motor torque", da, tr.actions(), 0),
    ];
    for (area, label, dim, buf, first) in panels {
        let rows = buf.len() / dim;
        let (lo, hi) = buf
            .chunks_exact(dim)
            .flat_map(|r| r[first..first + 6].iter().copied())
            .fold((f32::MAX, f32::MIN), |(a, b), v| (a.min(v), b.max(v)));
        let pad = 0.05 * (hi - lo).max(1e-3);
        let t_end = rows as f64 * dt;
        let mut chart = ChartBuilder::on(&area)
            .caption(
                format!("Schunk arm, {ID}: {label} (250 Hz, {} states)", tr.len()),
                ("sans-serif", 20),
            )
            .margin(10)
            .x_label_area_size(35)
            .y_label_area_size(55)
            .build_cartesian_2d(0.0..t_end, (lo - pad) as f64..(hi + pad) as f64)?;
        chart
            .configure_mesh()
            .x_desc("time [s]")
            .y_desc(label)
            .label_style(("sans-serif", 14))
            .draw()?;
        for c in 0..6 {
            let color = Palette99::pick(c).to_rgba();
            let name = if dim == ds {
                meta.obs_channels[first + c].name.clone()
            } else {
                meta.act_channels[first + c].name.clone()
            };
            chart
                .draw_series(LineSeries::new(
                    buf.chunks_exact(dim)
                        .enumerate()
                        .map(|(r, row)| (r as f64 * dt, f64::from(row[first + c]))),
                    color.stroke_width(2),
                ))?
                .label(name)
                .legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 18, y)], color.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 13))
            .draw()?;
    }
    root.present()?;
    println!("wrote {out}");
    Ok(())
}
