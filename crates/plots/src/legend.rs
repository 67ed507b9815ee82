//! One legend per figure, in rows under the title, so it never covers data.

use plotters::coord::Shift;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::figure::{Draw, FAMILY, text_size};

/// Font size of legend labels, px.
const FONT_PX: f64 = 17.0;
/// Height of one legend row, px.
pub(crate) const ROW_PX: u32 = 30;
/// Swatch length and the gaps after it and after each label, px.
const SWATCH_PX: i32 = 34;
const GAP_PX: i32 = 8;
const ITEM_GAP_PX: i32 = 30;

/// How an entry is drawn.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Swatch {
    /// A solid line.
    Line(RGBColor),
    /// A dashed line.
    Dashed(RGBColor),
    /// A filled patch (bands, shaded regions).
    Patch(RGBAColor),
}

/// One legend entry.
#[derive(Clone, Debug)]
pub(crate) struct Item {
    pub(crate) label: String,
    pub(crate) swatch: Swatch,
}

fn item_width(item: &Item) -> i32 {
    SWATCH_PX + GAP_PX + text_size(&item.label, FONT_PX).0 as i32
}

/// The items of each row when at most `width` px are available (greedy wrap).
fn rows(items: &[Item], width: u32) -> Vec<&[Item]> {
    let mut out = Vec::new();
    let mut start = 0;
    let mut used = 0;
    for (i, item) in items.iter().enumerate() {
        let w = item_width(item) + if i > start { ITEM_GAP_PX } else { 0 };
        if i > start && used + w > width as i32 {
            out.push(&items[start..i]);
            start = i;
            used = item_width(item);
        } else {
            used += w;
        }
    }
    if start < items.len() {
        out.push(&items[start..]);
    }
    out
}

/// Height the legend needs in a figure `width` px wide.
pub(crate) fn height(items: &[Item], width: u32) -> u32 {
    rows(items, width.saturating_sub(40)).len() as u32 * ROW_PX
}

/// Draws the legend centred in `area`, row by row.
pub(crate) fn draw<DB: DrawingBackend>(items: &[Item], area: &DrawingArea<DB, Shift>) -> Draw {
    let (w, _) = area.dim_in_pixel();
    let font = (FAMILY, FONT_PX)
        .into_font()
        .color(&BLACK)
        .pos(Pos::new(HPos::Left, VPos::Center));
    for (r, row) in rows(items, w.saturating_sub(40)).iter().enumerate() {
        let total: i32 =
            row.iter().map(item_width).sum::<i32>() + ITEM_GAP_PX * (row.len() as i32 - 1).max(0);
        let mut x = (w as i32 - total) / 2;
        let y = r as i32 * ROW_PX as i32 + ROW_PX as i32 / 2;
        for item in row.iter() {
            match item.swatch {
                Swatch::Line(c) => {
                    area.draw(&PathElement::new(
                        vec![(x, y), (x + SWATCH_PX, y)],
                        c.stroke_width(3),
                    ))?;
                }
                Swatch::Dashed(c) => {
                    area.draw(&DashedPathElement::new(
                        vec![(x, y), (x + SWATCH_PX, y)],
                        8,
                        5,
                        c.stroke_width(3),
                    ))?;
                }
                Swatch::Patch(c) => {
                    area.draw(&Rectangle::new(
                        [(x, y - 8), (x + SWATCH_PX, y + 8)],
                        c.filled(),
                    ))?;
                }
            }
            area.draw(&Text::new(
                item.label.clone(),
                (x + SWATCH_PX + GAP_PX, y),
                font.clone(),
            ))?;
            x += item_width(item) + ITEM_GAP_PX;
        }
    }
    Ok(())
}
