//! What the figure tests share: fresh folders, PNG decoding, a small XML check of the SVG,
//! synthetic series and the colours of the lines.

use std::path::{Path, PathBuf};

use mts3_plots::PlotError;

/// A fresh, empty folder for one test.
pub(crate) fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mts3-plots-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

pub(crate) fn files_in(d: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// Width, height and RGB pixels of a PNG.
pub(crate) fn decode_png(p: &Path) -> (u32, u32, Vec<u8>) {
    let decoder = png::Decoder::new(std::fs::File::open(p).unwrap());
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgb);
    assert_eq!(info.bit_depth, png::BitDepth::Eight);
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

pub(crate) fn count_rgb(px: &[u8], rgb: [u8; 3]) -> usize {
    px.chunks_exact(3).filter(|p| *p == rgb).count()
}

/// `width="W" height="H"` of the `<svg` element.
pub(crate) fn svg_size(svg: &str) -> (u32, u32) {
    let head = &svg[svg.find("<svg").expect("an <svg element")..];
    let attr = |name: &str| -> u32 {
        let key = format!("{name}=\"");
        let at = head.find(&key).unwrap() + key.len();
        head[at..].split('"').next().unwrap().parse().unwrap()
    };
    (attr("width"), attr("height"))
}

/// Checks that `svg` is well-formed XML-ish text: every element closed in order, attributes
/// quoted, no stray `<` or `&` in text; returns the root element's name.
pub(crate) fn check_xml(svg: &str) -> String {
    let mut stack: Vec<String> = Vec::new();
    let mut root = None;
    let mut rest = svg;
    while let Some(open) = rest.find('<') {
        let text = &rest[..open];
        for (i, _) in text.match_indices('&') {
            let entity = &text[i..text[i..].find(';').map_or(text.len(), |e| i + e + 1)];
            assert!(
                ["&lt;", "&gt;", "&amp;", "&quot;", "&apos;"].contains(&entity),
                "bare & in text: {entity:?}"
            );
        }
        rest = &rest[open..];
        if rest.starts_with("<?") {
            rest = &rest[rest.find("?>").expect("closed declaration") + 2..];
            continue;
        }
        let close = rest.find('>').expect("closed tag");
        let tag = &rest[1..close];
        assert!(!tag.contains('<'), "nested < in {tag:?}");
        assert_eq!(
            tag.matches('"').count() % 2,
            0,
            "unbalanced quotes in {tag:?}"
        );
        if let Some(name) = tag.strip_prefix('/') {
            assert_eq!(
                stack.pop().as_deref(),
                Some(name.trim()),
                "mismatched </{name}>"
            );
        } else {
            let name = tag.split_whitespace().next().unwrap().trim_end_matches('/');
            if root.is_none() {
                root = Some(name.to_string());
            }
            if !tag.ends_with('/') {
                stack.push(name.to_string());
            }
        }
        rest = &rest[close + 1..];
    }
    assert!(stack.is_empty(), "unclosed: {stack:?}");
    assert!(rest.trim().is_empty());
    root.expect("a root element")
}

/// Whether the SVG has a `<text>` element of exactly `text` (plotters puts it on its own line).
pub(crate) fn has_text(svg: &str, text: &str) -> bool {
    svg.contains(&format!(">\n{text}\n</text>")) || svg.contains(&format!(">{text}</text>"))
}

/// How many `<text>` elements of exactly `text` the SVG has.
pub(crate) fn count_text(svg: &str, text: &str) -> usize {
    svg.matches(&format!(">\n{text}\n</text>")).count()
        + svg.matches(&format!(">{text}</text>")).count()
}

/// `T × D` truth, mean, var and a baseline, smooth and distinct per channel.
pub(crate) fn series(t: usize, d: usize) -> [Vec<f32>; 4] {
    let mut out = [
        vec![0f32; t * d],
        vec![0f32; t * d],
        vec![0f32; t * d],
        vec![0f32; t * d],
    ];
    for s in 0..t {
        for c in 0..d {
            let x = s as f32 * 0.05 + c as f32;
            out[0][s * d + c] = x.sin() * (1.0 + c as f32);
            out[1][s * d + c] = 0.9 * x.sin() * (1.0 + c as f32);
            out[2][s * d + c] = 0.01 + 0.001 * s as f32;
            out[3][s * d + c] = 0.5;
        }
    }
    out
}

pub(crate) fn names(d: usize) -> Vec<String> {
    (1..=d).map(|c| format!("joint {c} [rad]")).collect()
}

pub(crate) const TRUTH: [u8; 3] = [0, 0, 0];
pub(crate) const MEAN: [u8; 3] = [31, 119, 180];
pub(crate) const BASELINE: [u8; 3] = [255, 127, 14];

/// The reason of a [`PlotError`], or a panic naming what came instead.
pub(crate) fn reason<T: std::fmt::Debug>(r: mts3_plots::Result<T>) -> String {
    match r {
        Err(PlotError { reason, .. }) => reason,
        other => panic!("expected a plot error, got {other:?}"),
    }
}
