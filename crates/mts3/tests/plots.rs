//! The figures of `mts3::plot`: files written atomically, PNG and SVG of the promised size and
//! content, deterministic, and every bad input a typed error without a file left behind.

use std::path::{Path, PathBuf};

use mts3::Error;
use mts3::plot::{Chart, Curve, PredictionPlot, plot_charts, plot_curves, plot_prediction};

/// A fresh, empty folder for one test.
fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mts3-plots-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn files_in(d: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// Width, height and RGB pixels of a PNG.
fn decode_png(p: &Path) -> (u32, u32, Vec<u8>) {
    let decoder = png::Decoder::new(std::fs::File::open(p).unwrap());
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgb);
    assert_eq!(info.bit_depth, png::BitDepth::Eight);
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

fn count_rgb(px: &[u8], rgb: [u8; 3]) -> usize {
    px.chunks_exact(3).filter(|p| *p == rgb).count()
}

/// `width="W" height="H"` of the `<svg` element.
fn svg_size(svg: &str) -> (u32, u32) {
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
fn check_xml(svg: &str) -> String {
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
fn has_text(svg: &str, text: &str) -> bool {
    svg.contains(&format!(">\n{text}\n</text>")) || svg.contains(&format!(">{text}</text>"))
}

/// How many `<text>` elements of exactly `text` the SVG has.
fn count_text(svg: &str, text: &str) -> usize {
    svg.matches(&format!(">\n{text}\n</text>")).count()
        + svg.matches(&format!(">{text}</text>")).count()
}

/// `T × D` truth, mean, var and a baseline, smooth and distinct per channel.
fn series(t: usize, d: usize) -> [Vec<f32>; 4] {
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

fn names(d: usize) -> Vec<String> {
    (1..=d).map(|c| format!("joint {c} [rad]")).collect()
}

const TRUTH: [u8; 3] = [0, 0, 0];
const MEAN: [u8; 3] = [31, 119, 180];
const BASELINE: [u8; 3] = [255, 127, 14];

#[test]
fn prediction_figure_has_every_channel_and_element() {
    let out = dir("prediction");
    let mut heights = Vec::new();
    for d in [1, 5, 12] {
        let t = 120;
        let [truth, mean, var, hold] = series(t, d);
        let names = names(d);
        let title = format!("Test prediction <D = {d}> & more");
        let baselines: &[(&str, &[f32])] = &[("hold last", &hold)];
        let stem = out.join(format!("pred-d{d}"));
        let [png_path, svg_path] = plot_prediction(
            &PredictionPlot {
                title: &title,
                channel_names: &names,
                dt: 0.004,
                context: 40,
                truth: &truth,
                mean: &mean,
                var: &var,
                baselines,
            },
            &stem,
        )
        .unwrap();
        assert_eq!(png_path, out.join(format!("pred-d{d}.png")));
        assert_eq!(svg_path, out.join(format!("pred-d{d}.svg")));

        let svg = std::fs::read_to_string(&svg_path).unwrap();
        assert_eq!(check_xml(&svg), "svg");
        assert!(svg.contains("&lt;D = "), "the title is escaped");
        assert!(svg.contains(&format!("{d}&gt; &amp; more")));
        for n in &names {
            assert!(has_text(&svg, n), "channel name {n}");
        }
        assert!(svg.contains("<polyline") || svg.contains("<path"));
        assert!(svg.contains("<polygon"), "the band");
        for label in [
            "ground truth",
            "prediction mean",
            "observed context",
            "hold last",
        ] {
            assert!(svg.contains(label), "legend {label}");
        }

        let (w, h, px) = decode_png(&png_path);
        assert_eq!((w, h), svg_size(&svg), "PNG and SVG of the same size");
        assert!(count_rgb(&px, TRUTH) > 100, "truth line");
        assert!(count_rgb(&px, MEAN) > 100, "mean line");
        assert!(count_rgb(&px, BASELINE) > 50, "baseline line");
        let white = count_rgb(&px, [255, 255, 255]);
        assert!(
            white > px.len() / 3 / 4 && white < px.len() / 3,
            "mostly background"
        );
        heights.push(h);
    }
    assert!(
        heights[0] < heights[1] && heights[1] < heights[2],
        "{heights:?}"
    );
    // Only the figures: no temporary files are left.
    assert_eq!(
        files_in(&out),
        [
            "pred-d1.png",
            "pred-d1.svg",
            "pred-d12.png",
            "pred-d12.svg",
            "pred-d5.png",
            "pred-d5.svg"
        ]
    );
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn same_input_same_bytes() {
    let out = dir("deterministic");
    let [truth, mean, var, _] = series(80, 2);
    let names = names(2);
    let p = PredictionPlot {
        title: "repeat",
        channel_names: &names,
        dt: 0.01,
        context: 20,
        truth: &truth,
        mean: &mean,
        var: &var,
        baselines: &[],
    };
    let a = plot_prediction(&p, &out.join("a")).unwrap();
    let b = plot_prediction(&p, &out.join("b")).unwrap();
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(std::fs::read(x).unwrap(), std::fs::read(y).unwrap());
    }
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn non_finite_values_are_gaps_and_an_all_nan_channel_is_an_error() {
    let out = dir("gaps");
    let (t, d) = (100, 2);
    let [mut truth, mut mean, mut var, _] = series(t, d);
    for s in 30..40 {
        truth[s * d] = f32::NAN;
        mean[s * d + 1] = f32::INFINITY;
        var[s * d] = f32::NAN;
    }
    let names = names(d);
    let mut p = PredictionPlot {
        title: "gaps",
        channel_names: &names,
        dt: 0.01,
        context: 0,
        truth: &truth,
        mean: &mean,
        var: &var,
        baselines: &[],
    };
    let [png_path, svg_path] = plot_prediction(&p, &out.join("gaps")).unwrap();
    let (_, _, px) = decode_png(&png_path);
    assert!(count_rgb(&px, MEAN) > 100);
    let svg = std::fs::read_to_string(svg_path).unwrap();
    assert_eq!(check_xml(&svg), "svg");
    assert!(!svg.contains("NaN") && !svg.contains("inf"));
    assert!(
        !svg.contains("observed context"),
        "no context, no legend entry"
    );

    let mut dead = mean.clone();
    for s in 0..t {
        dead[s * d + 1] = f32::NAN;
    }
    p.mean = &dead;
    let err = plot_prediction(&p, &out.join("dead")).unwrap_err();
    match &err {
        Error::Plot { path, reason } => {
            assert_eq!(path, &out.join("dead"));
            assert!(
                reason.contains("joint 2 [rad]") && reason.contains("mean"),
                "{reason}"
            );
        }
        other => panic!("{other:?}"),
    }
    assert!(!out.join("dead.png").exists() && !out.join("dead.svg").exists());
    std::fs::remove_dir_all(&out).unwrap();
}

/// The reason of an [`Error::Plot`], or a panic naming what came instead.
fn reason<T: std::fmt::Debug>(r: mts3::Result<T>) -> String {
    match r {
        Err(Error::Plot { reason, .. }) => reason,
        other => panic!("expected a plot error, got {other:?}"),
    }
}

#[test]
fn bad_prediction_input_is_a_plot_error() {
    let out = dir("bad-prediction");
    let (t, d) = (50, 3);
    let [truth, mean, var, hold] = series(t, d);
    let names = names(d);
    let good = PredictionPlot {
        title: "bad",
        channel_names: &names,
        dt: 0.01,
        context: 10,
        truth: &truth,
        mean: &mean,
        var: &var,
        baselines: &[],
    };
    let stem = out.join("bad");
    let run = |p: PredictionPlot<'_>| reason(plot_prediction(&p, &stem));

    assert!(
        run(PredictionPlot {
            channel_names: &[],
            ..good
        })
        .contains("no channels")
    );
    assert!(
        run(PredictionPlot {
            truth: &truth[..truth.len() - 1],
            ..good
        })
        .contains("multiple")
    );
    assert!(
        run(PredictionPlot {
            truth: &truth[..d],
            mean: &mean[..d],
            var: &var[..d],
            ..good
        })
        .contains("at least 2")
    );
    assert!(
        run(PredictionPlot {
            mean: &mean[..d * 10],
            ..good
        })
        .contains("mean has 30 values")
    );
    assert!(
        run(PredictionPlot {
            var: &var[d..],
            ..good
        })
        .contains("var has")
    );
    let short: &[(&str, &[f32])] = &[("hold", &hold[..hold.len() - d])];
    assert!(
        run(PredictionPlot {
            baselines: short,
            ..good
        })
        .contains("baseline 'hold'")
    );
    for dt in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        assert!(
            run(PredictionPlot { dt, ..good }).contains("dt"),
            "dt = {dt}"
        );
    }
    assert!(
        run(PredictionPlot {
            context: t + 1,
            ..good
        })
        .contains("context")
    );
    let mut neg = var.clone();
    neg[7 * d + 2] = -1e-3;
    let r = run(PredictionPlot { var: &neg, ..good });
    assert!(
        r.contains("negative") && r.contains("step 7") && r.contains("joint 3"),
        "{r}"
    );
    let nan_truth = vec![f32::NAN; t * d];
    assert!(
        run(PredictionPlot {
            truth: &nan_truth,
            ..good
        })
        .contains("truth has no finite")
    );
    let inf_var = vec![f32::INFINITY; t * d];
    assert!(
        run(PredictionPlot {
            var: &inf_var,
            ..good
        })
        .contains("var has no finite")
    );
    assert!(
        files_in(&out).is_empty(),
        "no file for bad input: {:?}",
        files_in(&out)
    );

    // The full context and a baseline are fine.
    let ok: &[(&str, &[f32])] = &[("hold", &hold)];
    plot_prediction(
        &PredictionPlot {
            context: t,
            baselines: ok,
            ..good
        },
        &stem,
    )
    .unwrap();
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn unwritable_paths_are_plot_errors() {
    let out = dir("unwritable");
    let [truth, mean, var, _] = series(20, 1);
    let names = names(1);
    let p = PredictionPlot {
        title: "x",
        channel_names: &names,
        dt: 0.1,
        context: 5,
        truth: &truth,
        mean: &mean,
        var: &var,
        baselines: &[],
    };
    // A folder that does not exist, and a "folder" that is a file.
    let file = out.join("plain-file");
    std::fs::write(&file, b"x").unwrap();
    for stem in [out.join("missing").join("fig"), file.join("fig")] {
        match plot_prediction(&p, &stem).unwrap_err() {
            Error::Plot { path, reason } => {
                assert_eq!(path, PathBuf::from(format!("{}.png", stem.display())));
                assert!(!reason.is_empty());
            }
            other => panic!("{other:?}"),
        }
    }
    // A stem without a file name.
    assert!(reason(plot_prediction(&p, Path::new(""))).contains("file name"));
    assert!(reason(plot_prediction(&p, &out.join(".."))).contains("file name"));
    // A stem with a dot keeps it.
    let [png_path, _] = plot_prediction(&p, &out.join("fig.v2")).unwrap();
    assert_eq!(png_path, out.join("fig.v2.png"));
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn curves_and_side_by_side_charts() {
    let out = dir("curves");
    let h = [0.5, 1.0, 2.0, 4.0];
    let mts3_rmse = [0.01, 0.015, 0.02, 0.03];
    let rkn_rmse = [0.02, 0.04, 0.08, f64::NAN];
    let std = [0.001, 0.002, 0.002, 0.004];
    let mts3_nll = [-12.0, -11.0, -10.5, -9.0];
    let nll_std = [0.5; 4];
    let rkn_nll = [-9.0, -6.0, -2.0, 3.0];
    let rmse = [
        Curve {
            label: "MTS3",
            x: &h,
            y: &mts3_rmse,
            band: Some(&std),
        },
        Curve {
            label: "RKN",
            x: &h,
            y: &rkn_rmse,
            band: None,
        },
    ];
    let nll = [
        Curve {
            label: "RKN",
            x: &h,
            y: &rkn_nll,
            band: None,
        },
        Curve {
            label: "MTS3",
            x: &h,
            y: &mts3_nll,
            band: Some(&nll_std),
        },
    ];
    let [png_path, svg_path] = plot_curves(
        "RMSE vs horizon",
        "horizon [s]",
        "RMSE [rad]",
        &rmse,
        true,
        &out.join("rmse"),
    )
    .unwrap();
    let svg = std::fs::read_to_string(&svg_path).unwrap();
    assert_eq!(check_xml(&svg), "svg");
    for text in [
        "RMSE vs horizon",
        "horizon [s]",
        "RMSE [rad]",
        "MTS3",
        "RKN",
    ] {
        assert!(svg.contains(text), "{text}");
    }
    assert!(svg.contains("<polyline") || svg.contains("<path"));
    let (w, hgt, px) = decode_png(&png_path);
    assert_eq!((w, hgt), svg_size(&svg));
    assert!(count_rgb(&px, MEAN) > 100, "first label blue");
    assert!(count_rgb(&px, BASELINE) > 100, "second label orange");

    let [png2, svg2] = plot_charts(
        "RMSE | NLL",
        &[
            Chart {
                title: "RMSE",
                x_label: "horizon [s]",
                y_label: "RMSE",
                curves: &rmse,
                log_y: true,
            },
            Chart {
                title: "NLL",
                x_label: "horizon [s]",
                y_label: "NLL",
                curves: &nll,
                log_y: false,
            },
        ],
        &out.join("both"),
    )
    .unwrap();
    let svg2 = std::fs::read_to_string(&svg2).unwrap();
    assert_eq!(check_xml(&svg2), "svg");
    assert!(has_text(&svg2, "RMSE") && has_text(&svg2, "NLL"));
    // A label keeps its colour in every chart, and is listed once in the legend.
    assert_eq!(count_text(&svg2, "MTS3"), 1);
    let (w2, h2, px2) = decode_png(&png2);
    // MTS3's band is blue at 20 % on white in the right chart too, where it is the second curve.
    let right_band = px2
        .chunks_exact(3 * w2 as usize)
        .flat_map(|row| row[3 * (w2 as usize / 2)..].chunks_exact(3))
        .filter(|p| p[0].abs_diff(210) <= 2 && p[1].abs_diff(228) <= 2 && p[2].abs_diff(240) <= 2)
        .count();
    assert!(
        right_band > 100,
        "{right_band} band pixels in the NLL chart"
    );
    assert_eq!((w2, h2), svg_size(&svg2));
    assert!(
        w2 > w / 2 * 2 - 400,
        "two charts side by side are wide: {w2}"
    );
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn bad_curves_are_plot_errors() {
    let out = dir("bad-curves");
    let stem = out.join("c");
    let x = [1.0, 2.0, 3.0];
    let y = [1.0, 2.0, 3.0];
    let one = |c: Curve<'_>, log: bool| reason(plot_curves("t", "x", "y", &[c], log, &stem));
    let good = Curve {
        label: "a",
        x: &x,
        y: &y,
        band: None,
    };

    assert!(reason(plot_curves("t", "x", "y", &[], false, &stem)).contains("no curves"));
    assert!(reason(plot_charts("t", &[], &stem)).contains("no charts"));
    assert!(
        one(
            Curve {
                x: &[],
                y: &[],
                ..good
            },
            false
        )
        .contains("no points")
    );
    assert!(one(Curve { y: &y[..2], ..good }, false).contains("y has 2 values"));
    assert!(
        one(
            Curve {
                band: Some(&[0.1]),
                ..good
            },
            false
        )
        .contains("band has 1")
    );
    assert!(
        one(
            Curve {
                x: &[1.0, f64::NAN, 3.0],
                ..good
            },
            false
        )
        .contains("x[1]")
    );
    assert!(
        one(
            Curve {
                y: &[f64::NAN; 3],
                ..good
            },
            false
        )
        .contains("no finite y")
    );
    assert!(
        one(
            Curve {
                band: Some(&[0.1, -0.1, 0.1]),
                ..good
            },
            false
        )
        .contains("band[1]")
    );
    // A non-finite band is a gap in the band, not an error.
    plot_curves(
        "t",
        "x",
        "y",
        &[Curve {
            band: Some(&[0.1, f64::NAN, f64::INFINITY]),
            ..good
        }],
        false,
        &stem,
    )
    .unwrap();
    std::fs::remove_file(out.join("c.png")).unwrap();
    std::fs::remove_file(out.join("c.svg")).unwrap();
    let r = one(
        Curve {
            y: &[1.0, 0.0, 2.0],
            ..good
        },
        true,
    );
    assert!(r.contains("logarithmic") && r.contains("x = 2"), "{r}");
    assert!(files_in(&out).is_empty());

    // Non-finite y are gaps, a single point is fine, a band reaching below zero on a log axis is
    // clipped, and a band may be NaN where y is.
    plot_curves(
        "t",
        "x",
        "y",
        &[Curve {
            y: &[1.0, f64::NAN, 3.0],
            ..good
        }],
        false,
        &stem,
    )
    .unwrap();
    plot_curves(
        "t",
        "x",
        "y",
        &[Curve {
            x: &[2.0],
            y: &[5.0],
            band: None,
            ..good
        }],
        true,
        &stem,
    )
    .unwrap();
    let band = [2.0, f64::NAN, 0.5];
    let y_gap = [1.0, f64::NAN, 3.0];
    plot_curves(
        "t",
        "x",
        "y",
        &[Curve {
            y: &y_gap,
            band: Some(&band),
            ..good
        }],
        true,
        &stem,
    )
    .unwrap();
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn long_horizons_are_thinned_to_the_panel() {
    // 20 000 steps: a full-resolution SVG would hold 4 × 20 000 points; thinned to at most four
    // per pixel column of the 1200 px panel, it stays small while the lines stay visible.
    let out = dir("long");
    let t = 20_000;
    let [truth, mean, var, hold] = series(t, 1);
    let names = names(1);
    let baselines: &[(&str, &[f32])] = &[("hold", &hold)];
    let [png_path, svg_path] = plot_prediction(
        &PredictionPlot {
            title: "long",
            channel_names: &names,
            dt: 0.004,
            context: 1000,
            truth: &truth,
            mean: &mean,
            var: &var,
            baselines,
        },
        &out.join("long"),
    )
    .unwrap();
    let svg_bytes = std::fs::metadata(&svg_path).unwrap().len();
    assert!(svg_bytes < 400_000, "{svg_bytes} bytes");
    let (_, _, px) = decode_png(&png_path);
    assert!(count_rgb(&px, TRUTH) > 100 && count_rgb(&px, MEAN) > 100);
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn degenerate_ranges_still_draw() {
    // Constant series, zero variance, huge and tiny magnitudes: a figure, never a panic.
    let out = dir("degenerate");
    let names = names(1);
    let t = 50;
    let cases: [(f32, f32, f32); 4] = [
        (0.0, 0.0, 0.0),
        (1e20, 1e20, 1e30),
        (1e-12, 2e-12, 0.0),
        (-3.0, -3.0, 1e-30),
    ];
    for (k, (truth, mean, var)) in cases.into_iter().enumerate() {
        let truth = vec![truth; t];
        let mean = vec![mean; t];
        let var = vec![var; t];
        plot_prediction(
            &PredictionPlot {
                title: "degenerate",
                channel_names: &names,
                dt: 1e-3,
                context: 1,
                truth: &truth,
                mean: &mean,
                var: &var,
                baselines: &[],
            },
            &out.join(format!("p{k}")),
        )
        .unwrap();
    }
    for (k, (y, log)) in [
        (vec![5.0; 3], false),
        (vec![5.0; 3], true),
        (vec![1e-9, 1e9, 1.0], true),
        (vec![0.0, 1e-15, 0.0], false),
    ]
    .into_iter()
    .enumerate()
    {
        let x = [1.0, 2.0, 3.0];
        let c = [Curve {
            label: "c",
            x: &x,
            y: &y,
            band: None,
        }];
        plot_curves("degenerate", "x", "y", &c, log, &out.join(format!("c{k}"))).unwrap();
    }
    std::fs::remove_dir_all(&out).unwrap();
}
