//! The prediction figure (`plot_prediction`): every channel and element drawn, the same bytes
//! for the same input, gaps for non-finite values, bad input and unwritable paths as typed
//! errors, long horizons thinned, degenerate ranges drawn.

use std::path::{Path, PathBuf};

use mts3_plots::PlotError;
use mts3_plots::{Curve, PredictionPlot, plot_curves, plot_prediction};

use crate::support::*;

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
    let PlotError { path, reason } = &err;
    assert_eq!(path, &out.join("dead"));
    assert!(
        reason.contains("joint 2 [rad]") && reason.contains("mean"),
        "{reason}"
    );
    assert!(!out.join("dead.png").exists() && !out.join("dead.svg").exists());
    std::fs::remove_dir_all(&out).unwrap();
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
        let PlotError { path, reason } = plot_prediction(&p, &stem).unwrap_err();
        assert_eq!(path, PathBuf::from(format!("{}.png", stem.display())));
        assert!(!reason.is_empty());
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
