//! Training curves and side-by-side charts (`plot_curves`, `plot_charts`): what they draw, and
//! bad input as typed errors.

use mts3_plots::{Chart, Curve, plot_charts, plot_curves};

use crate::support::*;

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
