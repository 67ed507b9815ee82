//! One figure rendered twice (SVG into a string, PNG into an RGB buffer), then written atomically.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;

use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::legend::{self, Item};
use super::text::CrispText;
use crate::error::{PlotError, Result};

/// DejaVu Sans 2.37 subset (see `assets/DejaVuSans-LICENSE.txt` for its origin and licence).
pub(crate) static FONT: &[u8] = include_bytes!("../assets/DejaVuSans-subset.ttf");

/// The family every text of the figures uses; registered once with the bundled font.
pub(crate) const FAMILY: &str = "sans-serif";

/// Registers the bundled font for [`FAMILY`] once; `false` if plotters rejects it.
fn font_ready() -> bool {
    static READY: OnceLock<bool> = OnceLock::new();
    *READY.get_or_init(|| plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).is_ok())
}

/// Why drawing failed, as plotters' message (its error type differs per backend).
#[derive(Debug)]
pub(crate) struct DrawError(pub(crate) String);

impl<E: std::error::Error + Send + Sync> From<DrawingAreaErrorKind<E>> for DrawError {
    fn from(e: DrawingAreaErrorKind<E>) -> Self {
        Self(e.to_string())
    }
}

/// The result of drawing onto one backend.
pub(crate) type Draw = std::result::Result<(), DrawError>;

/// A validated figure that can draw itself onto any plotters backend.
pub(crate) trait Figure {
    /// Width and height in pixels (the SVG's user units are the same pixels).
    fn size(&self) -> (u32, u32);
    /// Draws everything onto `root`, which is white already.
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Draw;
}

/// `STEM.png` and `STEM.svg`; the extension is appended, so a stem like `fig.v2` keeps its dot.
pub(crate) fn output_paths(stem: &Path) -> Result<[PathBuf; 2]> {
    if stem.file_name().is_none_or(|n| n.is_empty()) {
        return Err(plot_error(stem, "the stem has no file name"));
    }
    let with = |ext: &str| {
        let mut s = OsString::from(stem.as_os_str());
        s.push(ext);
        PathBuf::from(s)
    };
    Ok([with(".png"), with(".svg")])
}

/// A [`PlotError`] for `path`.
pub(crate) fn plot_error(path: &Path, reason: impl Into<String>) -> PlotError {
    PlotError {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// Renders `fig` to PNG and SVG in memory, then writes `STEM.png` and `STEM.svg`.
pub(crate) fn render(fig: &impl Figure, stem: &Path) -> Result<[PathBuf; 2]> {
    let [png_path, svg_path] = output_paths(stem)?;
    if !font_ready() {
        return Err(plot_error(
            &png_path,
            "the bundled font is not a valid TrueType font",
        ));
    }
    let (w, h) = fig.size();

    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (w, h)).into_drawing_area();
        draw_all(fig, &root).map_err(|e| plot_error(&svg_path, e.0))?;
    }

    let mut rgb = vec![0u8; w as usize * h as usize * 3];
    {
        let root = CrispText(BitMapBackend::with_buffer(&mut rgb, (w, h))).into_drawing_area();
        draw_all(fig, &root).map_err(|e| plot_error(&png_path, e.0))?;
    }
    let png = encode_png(&rgb, w, h).map_err(|e| plot_error(&png_path, e.to_string()))?;

    write(&png_path, &png)?;
    write(&svg_path, svg.as_bytes())?;
    Ok([png_path, svg_path])
}

fn draw_all<DB: DrawingBackend>(fig: &impl Figure, root: &DrawingArea<DB, Shift>) -> Draw {
    root.fill(&WHITE)?;
    fig.draw(root)?;
    root.present()?;
    Ok(())
}

/// 8-bit RGB PNG of a row-major buffer.
fn encode_png(rgb: &[u8], w: u32, h: u32) -> std::result::Result<Vec<u8>, png::EncodingError> {
    let mut out = Vec::new();
    let mut enc = png::Encoder::new(&mut out, w, h);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut writer = enc.write_header()?;
    writer.write_image_data(rgb)?;
    writer.finish()?;
    Ok(out)
}

/// Writes atomically (`mts3_data::atomic`); an I/O failure becomes a [`PlotError`] naming the
/// file.
fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    mts3_data::atomic::write_atomic(path, bytes).map_err(|e| plot_error(path, e.to_string()))
}

/// Width and height of `text` at `size` px in the bundled font (for layout before drawing).
pub(crate) fn text_size(text: &str, size: f64) -> (u32, u32) {
    if !font_ready() || text.is_empty() {
        return (0, 0);
    }
    // A layout failure only affects spacing; fall back to an average glyph width.
    (FAMILY, size).into_font().box_size(text).unwrap_or((
        (text.chars().count() as f64 * size * 0.6) as u32,
        size as u32,
    ))
}

/// matplotlib's `tab10` colours, the palette of every figure.
pub(crate) const TAB10: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// Margin around a figure's parts, pixels.
pub(crate) const PAD: u32 = 10;
/// Height of a figure's title band, pixels.
pub(crate) const TITLE_PX: u32 = 48;

/// Size of a figure `width` wide with a title, `legend` and `rows` panels of `panel_h` pixels.
pub(crate) fn figure_size(width: u32, legend: &[Item], rows: usize, panel_h: u32) -> (u32, u32) {
    let legend_h = legend::height(legend, width);
    (
        width,
        TITLE_PX + legend_h + PAD + rows as u32 * panel_h + PAD,
    )
}

/// Draws the title and the legend at the top of `root` and returns the area left for the
/// panels (inside the figure's margins).
pub(crate) fn draw_header<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    legend: &[Item],
) -> std::result::Result<DrawingArea<DB, Shift>, DrawError> {
    let (w, _) = root.dim_in_pixel();
    let (head, rest) = root.split_vertically(TITLE_PX);
    head.draw(&Text::new(
        title.to_string(),
        (w as i32 / 2, TITLE_PX as i32 / 2 + 4),
        (FAMILY, 25.0)
            .into_font()
            .color(&BLACK)
            .pos(Pos::new(HPos::Center, VPos::Center)),
    ))?;
    let (legend_area, body) = rest.split_vertically(legend::height(legend, w) + PAD);
    legend::draw(legend, &legend_area)?;
    Ok(body.margin(0, PAD, PAD, PAD))
}
