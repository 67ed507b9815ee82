//! `mts3 training-curves`: what happens inside training, per epoch, for several models. Every
//! run folder's `metrics.csv` holds, per epoch, the training loss, the validation NLL and the
//! gradient's global norm before the clip (mean and largest over the epoch's steps) with the
//! share of steps the clip cut; this module reads them, groups the seeds of each model under its
//! label, and draws them against epochs (mean ± std over the seeds), with the clip of each
//! model's config as a line on the gradient-norm chart.

use std::path::{Path, PathBuf};

use mts3_run::error::{Error, Result};
use mts3_run::run::{CONFIG_FILE, METRICS_FILE, METRICS_HEADER};

use crate::curves::mean_std;

/// `metrics.csv`'s columns, in order (`METRICS_HEADER`); a file written before the gradient
/// norms has the first five only, one written before the learning rate the first eight.
fn columns() -> Vec<&'static str> {
    METRICS_HEADER.split(',').collect()
}

/// One row of `metrics.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct EpochRow {
    /// The epoch, from 1.
    pub epoch: usize,
    /// Training loss (the masked NLL) of the epoch.
    pub train_nll: f64,
    /// Validation NLL under the long-horizon protocol.
    pub val_nll: f64,
    /// Mean global gradient norm before the clip over the epoch's steps (`None`: not recorded).
    pub grad_norm_mean: Option<f64>,
    /// Share of the epoch's steps whose gradient the clip cut.
    pub clipped: Option<f64>,
}

/// The epochs of run folder `dir` (its `metrics.csv`).
///
/// # Errors
/// [`Error::Io`] for a missing file, [`Error::RunFolder`] naming the file and line for a
/// header or value that is not `mts3 train`'s.
pub fn read_metrics(dir: &Path) -> Result<Vec<EpochRow>> {
    let path = dir.join(METRICS_FILE);
    let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
    let bad = |line: usize, reason: String| Error::RunFolder {
        path: path.clone(),
        reason: format!("line {line}: {reason}"),
    };
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let width = header.len();
    let columns = columns();
    if !matches!(width, 5 | 8 | 9) || header[..] != columns[..width] {
        return Err(bad(1, format!("the header is not `{METRICS_HEADER}`")));
    }
    let mut rows = Vec::new();
    for (i, line) in lines.enumerate() {
        let n = i + 2;
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != width {
            return Err(bad(n, format!("{} fields, expected {width}", f.len())));
        }
        let num = |k: usize| -> Result<f64> {
            f[k].parse::<f64>()
                .map_err(|_| bad(n, format!("{}: `{}` is not a number", columns[k], f[k])))
        };
        let epoch = f[0]
            .parse::<usize>()
            .map_err(|_| bad(n, format!("epoch: `{}` is not a count", f[0])))?;
        rows.push(EpochRow {
            epoch,
            train_nll: num(1)?,
            val_nll: num(2)?,
            grad_norm_mean: if width >= 8 { Some(num(5)?) } else { None },
            clipped: if width >= 8 { Some(num(7)?) } else { None },
        });
    }
    Ok(rows)
}

/// `[train] clip_norm` of run folder `dir`'s `config.toml` (`None` where the file has none).
///
/// # Errors
/// [`Error::Io`] for a missing file, [`Error::RunFolder`] for one that is not TOML or whose
/// clip is not a positive number.
fn read_clip(dir: &Path) -> Result<Option<f64>> {
    let path = dir.join(CONFIG_FILE);
    let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
    let bad = |reason: String| Error::RunFolder {
        path: path.clone(),
        reason,
    };
    let value: toml::Table = text.parse().map_err(|e| bad(format!("not TOML: {e}")))?;
    let Some(clip) = value.get("train").and_then(|t| t.get("clip_norm")) else {
        return Ok(None);
    };
    match clip
        .as_float()
        .or_else(|| clip.as_integer().map(|i| i as f64))
    {
        Some(c) if c.is_finite() && c > 0.0 => Ok(Some(c)),
        _ => Err(bad(format!(
            "[train] clip_norm = {clip}: not a positive number"
        ))),
    }
}

/// One model's training: its label and one `metrics.csv` per seed.
#[derive(Debug, Clone)]
pub struct TrainingGroup {
    /// Legend label.
    pub label: String,
    /// The runs' epochs, one list per seed.
    pub runs: Vec<Vec<EpochRow>>,
    /// The gradient-norm clip of the runs (`None` if their configs do not say or disagree).
    pub clip: Option<f64>,
}

impl TrainingGroup {
    /// Reads `metrics.csv` and the clip of every run folder of `runs`.
    ///
    /// # Errors
    /// As [`read_metrics`]; [`Error::Usage`] without runs.
    pub fn read(label: &str, runs: &[PathBuf]) -> Result<Self> {
        if runs.is_empty() {
            return Err(Error::Usage(format!("`{label}`: no run folders")));
        }
        let rows = runs
            .iter()
            .map(|d| read_metrics(d))
            .collect::<Result<_>>()?;
        let clips = runs
            .iter()
            .map(|d| read_clip(d))
            .collect::<Result<Vec<_>>>()?;
        let clip = clips[0].filter(|c| clips.iter().all(|d| *d == Some(*c)));
        Ok(Self {
            label: label.to_string(),
            runs: rows,
            clip,
        })
    }

    /// Epochs `1..=n` every seed reached, `n` at most `until`.
    fn shared_epochs(&self, until: Option<usize>) -> usize {
        let n = self.runs.iter().map(Vec::len).min().unwrap_or(0);
        until.map_or(n, |u| n.min(u))
    }

    /// Mean and std over the seeds of `f` at each shared epoch (NaN where a seed lacks it).
    fn series(&self, n: usize, f: impl Fn(&EpochRow) -> Option<f64>) -> (Vec<f64>, Vec<f64>) {
        (0..n)
            .map(|e| {
                let v: Option<Vec<f64>> = self.runs.iter().map(|r| f(&r[e])).collect();
                v.and_then(|v| mean_std(&v)).unwrap_or((f64::NAN, f64::NAN))
            })
            .unzip()
    }
}

/// One model's curves of the four charts: mean and std over its seeds per epoch.
struct Series {
    label: String,
    x: Vec<f64>,
    y: [Vec<f64>; 4],
    band: [Vec<f64>; 4],
}

/// How far beyond the spread of a chart's middle 80 % of values its axis reaches, in units of
/// that spread.
const OUTLIER_SPANS: f64 = 3.0;

/// Leaves out, as gaps, the values of chart `k` more than [`OUTLIER_SPANS`] times the spread of
/// its middle 80 % beyond that range, and narrows the bands to it: one diverging epoch's loss
/// of 10⁷ would otherwise flatten every other curve to a line. Returns how many were left out.
fn leave_out_outliers(series: &mut [Series], k: usize) -> usize {
    let mut v: Vec<f64> = series
        .iter()
        .flat_map(|s| s.y[k].iter().copied())
        .filter(|y| y.is_finite())
        .collect();
    if v.len() < 10 {
        return 0;
    }
    v.sort_by(f64::total_cmp);
    let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    let (lo, hi) = (q(0.1), q(0.9));
    if hi <= lo {
        return 0;
    }
    let (min, max) = (
        lo - OUTLIER_SPANS * (hi - lo),
        hi + OUTLIER_SPANS * (hi - lo),
    );
    let mut left_out = 0;
    for s in series.iter_mut() {
        for (y, b) in s.y[k].iter_mut().zip(s.band[k].iter_mut()) {
            if !y.is_finite() {
                continue;
            }
            if *y < min || *y > max {
                (*y, *b) = (f64::NAN, f64::NAN);
                left_out += 1;
            } else if b.is_finite() {
                *b = b.min(max - *y).min(*y - min);
            }
        }
    }
    left_out
}

/// The figure `STEM.png` / `STEM.svg`: training loss, validation NLL, the gradient norm before
/// the clip (log axis, with each model's clip as a flat line) and the share of steps clipped,
/// against epochs 1 to `until` (or as far as every seed of a model trained), mean over the seeds
/// with a ±std band. Runs written before the gradient norms leave those two charts without them.
/// On the loss and validation charts, means far outside the rest (a diverging epoch) are left
/// out as gaps, and the chart's caption says how many; the gradient
/// norm's log axis shows them.
///
/// # Errors
/// [`Error::Usage`] for `until` 0; [`Error::Plot`] where no model has an epoch, no model has
/// gradient norms, or the figure cannot be drawn or written.
pub fn plot_training_curves(
    title: &str,
    groups: &[TrainingGroup],
    until: Option<usize>,
    stem: &Path,
) -> Result<[PathBuf; 2]> {
    if until == Some(0) {
        return Err(Error::Usage("--epochs 0: give at least one epoch".into()));
    }
    let mut series: Vec<Series> = groups
        .iter()
        .map(|g| {
            let n = g.shared_epochs(until);
            let parts = [
                g.series(n, |r| Some(r.train_nll)),
                g.series(n, |r| Some(r.val_nll)),
                g.series(n, |r| r.grad_norm_mean),
                g.series(n, |r| r.clipped),
            ];
            let (y, band): (Vec<_>, Vec<_>) = parts.into_iter().unzip();
            Series {
                label: g.label.clone(),
                x: (1..=n).map(|e| e as f64).collect(),
                y: y.try_into().expect("four charts"),
                band: band.try_into().expect("four charts"),
            }
        })
        .filter(|s| !s.x.is_empty())
        .collect();
    let plot_error = |reason: &str| Error::Plot {
        path: stem.to_path_buf(),
        reason: reason.into(),
    };
    if series.is_empty() {
        return Err(plot_error("no run has a finished epoch"));
    }
    let left_out: Vec<String> = (0..2)
        .map(|k| match leave_out_outliers(&mut series, k) {
            0 => String::new(),
            n => format!("{n} mean values far beyond the axis left out"),
        })
        .collect();
    // A chart needs one finite point per curve: a model without gradient norms (metrics.csv
    // of an older version) is left out of the last two charts, not drawn as a gap.
    let has = |s: &Series, k: usize| s.y[k].iter().any(|v| v.is_finite());
    if !series.iter().any(|s| has(s, 2)) {
        return Err(plot_error(
            "no run's metrics.csv has gradient norms (written before them)",
        ));
    }
    let clip_labels: Vec<(String, f64, f64)> = {
        let last = series.iter().map(|s| s.x.len()).max().unwrap_or(1) as f64;
        let mut clips: Vec<f64> = groups.iter().filter_map(|g| g.clip).collect();
        clips.sort_by(f64::total_cmp);
        clips.dedup();
        clips
            .into_iter()
            .map(|c| (format!("clip ({c})"), c, last))
            .collect()
    };
    let clip_x: Vec<Vec<f64>> = clip_labels.iter().map(|(_, _, l)| vec![1.0, *l]).collect();
    let clip_y: Vec<Vec<f64>> = clip_labels.iter().map(|(_, c, _)| vec![*c, *c]).collect();
    let charts_curves: Vec<Vec<mts3_plots::Curve<'_>>> = (0..4)
        .map(|k| {
            let mut c: Vec<mts3_plots::Curve<'_>> = series
                .iter()
                .filter(|s| has(s, k))
                .map(|s| mts3_plots::Curve {
                    label: &s.label,
                    x: &s.x,
                    y: &s.y[k],
                    band: Some(&s.band[k]),
                })
                .collect();
            if k == 2 {
                for (i, (label, _, _)) in clip_labels.iter().enumerate() {
                    c.push(mts3_plots::Curve {
                        label,
                        x: &clip_x[i],
                        y: &clip_y[i],
                        band: None,
                    });
                }
            }
            c
        })
        .collect();
    let names = [
        "training loss (masked NLL)",
        "validation NLL",
        "gradient norm before the clip (mean)",
        "share of steps clipped",
    ];
    let charts: Vec<mts3_plots::Chart<'_>> = charts_curves
        .iter()
        .enumerate()
        .filter(|(_, c)| !c.is_empty())
        .map(|(k, c)| mts3_plots::Chart {
            title: left_out.get(k).map_or("", String::as_str),
            x_label: "epoch",
            y_label: names[k],
            curves: c,
            log_y: k == 2,
        })
        .collect();
    mts3_plots::plot_charts(title, &charts, stem).map_err(|e| Error::Plot {
        path: stem.to_path_buf(),
        reason: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn folder(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("mts3-training-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn metrics_files_of_both_versions_are_read_and_bad_lines_named() {
        let dir = folder("read");
        let path = dir.join(METRICS_FILE);
        std::fs::write(
            &path,
            format!(
                "{}\n1,7.5,6.2,0.98,2.600,49.9,124.8,1,0.003\n2,5.5,4,0.9,5.1,23.6,59.2,0.5,0.0015\n",
                METRICS_HEADER
            ),
        )
        .unwrap();
        let rows = read_metrics(&dir).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[1].epoch, 2);
        assert_eq!(rows[1].grad_norm_mean, Some(23.6));
        assert_eq!(rows[1].clipped, Some(0.5));
        // Before the learning rate: eight columns.
        std::fs::write(
            &path,
            format!(
                "{}\n1,7.5,6.2,0.98,2.600,49.9,124.8,1\n",
                columns()[..8].join(",")
            ),
        )
        .unwrap();
        let rows = read_metrics(&dir).unwrap();
        assert_eq!(
            (rows[0].grad_norm_mean, rows[0].clipped),
            (Some(49.9), Some(1.0))
        );
        // Before the gradient norms: five columns, no norms.
        std::fs::write(
            &path,
            format!("{}\n0,7.5,6.2,0.98,2.600\n", columns()[..5].join(",")),
        )
        .unwrap();
        let rows = read_metrics(&dir).unwrap();
        assert_eq!((rows[0].epoch, rows[0].grad_norm_mean), (0, None));
        std::fs::write(
            &path,
            format!("{}\n1,7.5,x,0.98,2.6\n", columns()[..5].join(",")),
        )
        .unwrap();
        let e = read_metrics(&dir).unwrap_err().to_string();
        assert!(e.contains("line 2") && e.contains("val_nll: `x`"), "{e}");
        std::fs::write(
            &path,
            format!("{}\n1,7.5,6,0.98\n", columns()[..5].join(",")),
        )
        .unwrap();
        let e = read_metrics(&dir).unwrap_err().to_string();
        assert!(
            e.contains("line 2") && e.contains("4 fields, expected 5"),
            "{e}"
        );
        std::fs::write(&path, "epoch,train_nll\n").unwrap();
        let e = read_metrics(&dir).unwrap_err().to_string();
        assert!(e.contains("line 1") && e.contains("header"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_clip_is_read_from_the_config_and_bad_ones_are_refused() {
        let dir = folder("clip");
        let path = dir.join(CONFIG_FILE);
        std::fs::write(&path, "[train]\nlr = 0.003\nclip_norm = 5.0\n").unwrap();
        assert_eq!(read_clip(&dir).unwrap(), Some(5.0));
        std::fs::write(&path, "[train]\nclip_norm = 10\n").unwrap();
        assert_eq!(read_clip(&dir).unwrap(), Some(10.0));
        std::fs::write(&path, "[train]\nlr = 0.003\n").unwrap();
        assert_eq!(read_clip(&dir).unwrap(), None);
        std::fs::write(&path, "[train]\nclip_norm = -1.0\n").unwrap();
        let e = read_clip(&dir).unwrap_err().to_string();
        assert!(e.contains("clip_norm = -1.0"), "{e}");
        std::fs::write(&path, "[train\n").unwrap();
        assert!(
            read_clip(&dir)
                .unwrap_err()
                .to_string()
                .contains("not TOML")
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    fn rows(norms: &[f64]) -> Vec<EpochRow> {
        norms
            .iter()
            .enumerate()
            .map(|(i, &g)| EpochRow {
                epoch: i + 1,
                train_nll: -(i as f64),
                val_nll: 1.0,
                grad_norm_mean: Some(g),
                clipped: Some(if g > 5.0 { 1.0 } else { 0.0 }),
            })
            .collect()
    }

    #[test]
    fn a_diverging_epoch_is_left_out_and_the_rest_kept() {
        let y: Vec<f64> = (0..20).map(|e| 10.0 - e as f64 * 0.5).collect();
        let mut spiked = y.clone();
        spiked[3] = 1e7;
        // Chart 0 has the spike, chart 1 none.
        let s = |y0: Vec<f64>| Series {
            label: String::new(),
            x: (1..=20).map(f64::from).collect(),
            band: [vec![1e9; 20], vec![0.1; 20], vec![], vec![]],
            y: [y0, y.clone(), vec![], vec![]],
        };
        let mut series = vec![s(spiked), s(y.clone())];
        assert_eq!(leave_out_outliers(&mut series, 0), 1);
        assert!(series[0].y[0][3].is_nan() && series[0].band[0][3].is_nan());
        for e in (0..20).filter(|&e| e != 3) {
            assert_eq!(series[0].y[0][e], y[e]);
            assert_eq!(series[1].y[0][e], y[e]);
            // The bands of 10⁹ end inside the axis (the values' spread of about 8, seven times).
            let b = series[1].band[0][e];
            assert!((0.0..60.0).contains(&b), "{b}");
        }
        // Nothing far out: nothing left out, the bands as they were.
        assert_eq!(leave_out_outliers(&mut series, 1), 0);
        assert!(series[1].band[1].iter().all(|&b| b == 0.1));
    }

    #[test]
    fn the_series_are_the_seeds_mean_and_std_over_the_epochs_all_reached() {
        let g = TrainingGroup {
            label: "MTS3".into(),
            runs: vec![rows(&[2.0, 4.0, 8.0]), rows(&[4.0, 8.0])],
            clip: Some(5.0),
        };
        assert_eq!(g.shared_epochs(None), 2);
        assert_eq!(g.shared_epochs(Some(1)), 1);
        let (mean, std) = g.series(2, |r| r.grad_norm_mean);
        assert_eq!(mean, vec![3.0, 6.0]);
        assert!((std[1] - 8f64.sqrt()).abs() < 1e-12, "{std:?}");
        let dir = folder("plot");
        let stem = dir.join("training");
        let [png, svg] =
            plot_training_curves("t", std::slice::from_ref(&g), Some(10), &stem).unwrap();
        assert!(png.is_file() && svg.is_file());
        let svg_text = std::fs::read_to_string(&svg).unwrap();
        assert!(svg_text.contains("clip (5)"), "the clip is in the legend");
        let e = plot_training_curves("t", std::slice::from_ref(&g), Some(0), &stem).unwrap_err();
        assert!(e.to_string().contains("--epochs 0"), "{e}");
        // Without any gradient norm there is nothing to show of them.
        let mut old = g;
        for r in &mut old.runs {
            for e in r {
                e.grad_norm_mean = None;
                e.clipped = None;
            }
        }
        let e = plot_training_curves("t", &[old], None, &stem)
            .unwrap_err()
            .to_string();
        assert!(e.contains("no run's metrics.csv has gradient norms"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
