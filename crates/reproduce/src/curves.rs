//! `mts3 curves`: learning curves at equal wall-clock. Each run trained with
//! `mts3 train --curve MINUTES,…` holds `curve.csv`, the test scores of its best model so far at
//! those training times; this module reads them, groups the seeds of each model under its label,
//! and writes one figure (test RMSE, NLL and 90 % coverage against training minutes and against
//! epochs) and one table (mean ± std over the seeds at chosen minutes).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use mts3_run::error::{Error, Result};
use mts3_run::run::{CURVE_FILE, CURVE_HEADER};

use crate::tables::{sig, sig_n};

/// The table's point "end" (`mts3 curves --at 1,5,end`): each run's last curve point. A run that
/// converged (patience) or trained all its epochs writes its final model at every later point
/// it was asked for, so with points past its end this is its converged model.
pub const END: f64 = f64::INFINITY;

/// One line of `curve.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct CurvePoint {
    /// Training seconds (the point asked for; the epoch that crossed it ended there or soon
    /// after).
    pub training_s: f64,
    /// The last epoch trained (from 1, as metrics.csv).
    pub epoch: usize,
    /// The best epoch so far, whose parameters were scored.
    pub selected_epoch: usize,
    /// Test RMSE in the data's units, pooled over channels.
    pub rmse: f64,
    /// Test RMSE of normalized values.
    pub rmse_normalized: Option<f64>,
    /// Test NLL of normalized values.
    pub nll: Option<f64>,
    /// Coverage of the central 90 % interval.
    pub coverage_90: Option<f64>,
    /// Horizon step where the forecast left the rollout bounds (scores cover the steps before).
    pub diverged_at: Option<usize>,
}

/// The curve of run folder `dir` (its `curve.csv`).
///
/// # Errors
/// [`Error::Io`] for a missing file, [`Error::RunFolder`] naming the file and line for a
/// header or value that is not `mts3 train --curve`'s.
pub fn read_curve(dir: &Path) -> Result<Vec<CurvePoint>> {
    let path = dir.join(CURVE_FILE);
    let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
    let bad = |line: usize, reason: String| Error::RunFolder {
        path: path.clone(),
        reason: format!("line {line}: {reason}"),
    };
    let mut lines = text.lines();
    if lines.next() != Some(CURVE_HEADER) {
        return Err(bad(1, format!("the header is not `{CURVE_HEADER}`")));
    }
    let mut points = Vec::new();
    for (i, line) in lines.enumerate() {
        let n = i + 2;
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != 8 {
            return Err(bad(n, format!("{} fields, expected 8", f.len())));
        }
        let num = |k: usize| -> Result<f64> {
            f[k].parse::<f64>()
                .map_err(|_| bad(n, format!("`{}` is not a number", f[k])))
        };
        let opt = |k: usize| -> Result<Option<f64>> {
            if f[k].is_empty() {
                Ok(None)
            } else {
                num(k).map(Some)
            }
        };
        let int = |k: usize| -> Result<usize> {
            f[k].parse::<usize>()
                .map_err(|_| bad(n, format!("`{}` is not a count", f[k])))
        };
        points.push(CurvePoint {
            training_s: num(0)?,
            epoch: int(1)?,
            selected_epoch: int(2)?,
            rmse: num(3)?,
            rmse_normalized: opt(4)?,
            nll: opt(5)?,
            coverage_90: opt(6)?,
            diverged_at: if f[7].is_empty() { None } else { Some(int(7)?) },
        });
    }
    Ok(points)
}

/// One model's curves: its label and one curve per seed.
#[derive(Debug, Clone)]
pub struct CurveGroup {
    /// Legend label.
    pub label: String,
    /// The run folders, one per seed.
    pub runs: Vec<PathBuf>,
    /// Their curves, in the order of `runs`.
    pub curves: Vec<Vec<CurvePoint>>,
}

impl CurveGroup {
    /// Reads the curve of every run of `runs`.
    ///
    /// # Errors
    /// As [`read_curve`]; [`Error::Usage`] without runs.
    pub fn read(label: &str, runs: Vec<PathBuf>) -> Result<Self> {
        if runs.is_empty() {
            return Err(Error::Usage(format!("`{label}`: no run folders")));
        }
        let curves = runs.iter().map(|d| read_curve(d)).collect::<Result<_>>()?;
        Ok(Self {
            label: label.to_string(),
            runs,
            curves,
        })
    }

    /// The points at `minutes` of every seed that reached it (a seed whose run ended before
    /// has none there), or at [`END`] each seed's last point: where its training ended.
    fn at(&self, minutes: f64) -> Vec<&CurvePoint> {
        self.curves
            .iter()
            .filter_map(|c| {
                if minutes == END {
                    return c.last();
                }
                c.iter()
                    .find(|p| (p.training_s - minutes * 60.0).abs() < 1e-6)
            })
            .collect()
    }

    /// The training minutes at which every seed has a point, ascending.
    fn shared_minutes(&self) -> Vec<f64> {
        let Some(first) = self.curves.first() else {
            return Vec::new();
        };
        first
            .iter()
            .map(|p| p.training_s / 60.0)
            .filter(|&m| self.at(m).len() == self.curves.len())
            .collect()
    }
}

/// Mean and sample standard deviation (0 for one value); `None` for none.
pub(crate) fn mean_std(v: &[f64]) -> Option<(f64, f64)> {
    if v.is_empty() {
        return None;
    }
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = if v.len() > 1 {
        v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    Some((mean, var.sqrt()))
}

fn cell(v: &[f64]) -> String {
    match mean_std(v) {
        None => "–".into(),
        Some((m, _)) if v.len() == 1 => sig(m),
        Some((m, s)) => format!("{} ± {}", sig(m), sig_n(s, 2)),
    }
}

/// The table: one row per model and point of `minutes` ([`END`]: each run's last point, "end"),
/// with the test RMSE, NLL and 90 % coverage as mean ± std over the seeds that reached the point
/// and whose forecast held, the epochs trained by then, and how many seeds diverged.
pub fn curve_table(groups: &[CurveGroup], minutes: &[f64], rmse_unit: &str) -> String {
    let minutes_cell = |m: f64| {
        if m == END {
            "end".to_string()
        } else {
            sig_n(m, 3)
        }
    };
    let mut s = format!(
        "| model | minutes | seeds | epochs | RMSE{rmse_unit} | NLL | cov 90 % | diverged |\n\
         |---|---:|---:|---:|---:|---:|---:|---:|\n"
    );
    for g in groups {
        for &m in minutes {
            let at = g.at(m);
            if at.is_empty() {
                let _ = writeln!(
                    s,
                    "| {} | {} | 0 | – | – | – | – | – |",
                    g.label,
                    minutes_cell(m)
                );
                continue;
            }
            let held: Vec<&&CurvePoint> = at.iter().filter(|p| p.diverged_at.is_none()).collect();
            let pick = |f: &dyn Fn(&CurvePoint) -> Option<f64>| -> Vec<f64> {
                held.iter().filter_map(|p| f(p)).collect()
            };
            let epochs: Vec<f64> = at.iter().map(|p| p.epoch as f64).collect();
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} | {} of {} |",
                g.label,
                minutes_cell(m),
                at.len(),
                mean_std(&epochs).map_or("–".into(), |(e, _)| format!("{e:.0}")),
                cell(&pick(&|p| Some(p.rmse))),
                cell(&pick(&|p| p.nll)),
                cell(&pick(&|p| p.coverage_90)),
                at.len() - held.len(),
                at.len(),
            );
        }
    }
    s
}

/// The figure `STEM.png` / `STEM.svg`: test RMSE (log axis), NLL and 90 % coverage against
/// training minutes (top) and against epochs (bottom), the mean over the seeds with a ±std band,
/// at the points every seed of a model reached.
///
/// # Errors
/// [`Error::Plot`] where the figure cannot be drawn or written.
pub fn plot_learning_curves(
    title: &str,
    groups: &[CurveGroup],
    rmse_label: &str,
    stem: &Path,
) -> Result<[PathBuf; 2]> {
    struct Series {
        label: String,
        minutes: Vec<f64>,
        epochs: Vec<f64>,
        y: [Vec<f64>; 3],
        band: [Vec<f64>; 3],
    }
    let series: Vec<Series> = groups
        .iter()
        .map(|g| {
            let minutes = g.shared_minutes();
            let mut s = Series {
                label: g.label.clone(),
                epochs: Vec::new(),
                minutes: minutes.clone(),
                y: Default::default(),
                band: Default::default(),
            };
            for &m in &minutes {
                let at = g.at(m);
                let e: Vec<f64> = at.iter().map(|p| p.epoch as f64).collect();
                s.epochs.push(mean_std(&e).map_or(f64::NAN, |(m, _)| m));
                let held: Vec<&&CurvePoint> =
                    at.iter().filter(|p| p.diverged_at.is_none()).collect();
                let metrics: [Vec<f64>; 3] = [
                    held.iter().map(|p| p.rmse).collect(),
                    held.iter().filter_map(|p| p.nll).collect(),
                    held.iter().filter_map(|p| p.coverage_90).collect(),
                ];
                for (k, v) in metrics.iter().enumerate() {
                    let (mean, std) = mean_std(v).unwrap_or((f64::NAN, f64::NAN));
                    s.y[k].push(mean);
                    s.band[k].push(std);
                }
            }
            s
        })
        .filter(|s| !s.minutes.is_empty())
        .collect();
    if series.is_empty() {
        return Err(Error::Plot {
            path: stem.to_path_buf(),
            reason: "no curve has a point every seed reached".into(),
        });
    }
    let names = [rmse_label, "test NLL", "test 90 % coverage"];
    let curves = |x: &dyn Fn(&Series) -> &[f64], k: usize| -> Vec<mts3_plots::Curve<'_>> {
        series
            .iter()
            .map(|s| mts3_plots::Curve {
                label: &s.label,
                x: x(s),
                y: &s.y[k],
                band: Some(&s.band[k]),
            })
            .collect()
    };
    let by_minutes: Vec<Vec<mts3_plots::Curve<'_>>> =
        (0..3).map(|k| curves(&|s| &s.minutes, k)).collect();
    let by_epochs: Vec<Vec<mts3_plots::Curve<'_>>> =
        (0..3).map(|k| curves(&|s| &s.epochs, k)).collect();
    let mut charts = Vec::new();
    for (rows, x_label) in [(&by_minutes, "training [min]"), (&by_epochs, "epochs")] {
        for (k, c) in rows.iter().enumerate() {
            charts.push(mts3_plots::Chart {
                title: "",
                x_label,
                y_label: names[k],
                curves: c,
                log_y: k == 0,
            });
        }
    }
    mts3_plots::plot_charts(title, &charts, stem).map_err(|e| Error::Plot {
        path: stem.to_path_buf(),
        reason: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn group(label: &str, curves: Vec<Vec<CurvePoint>>) -> CurveGroup {
        CurveGroup {
            label: label.into(),
            runs: vec![PathBuf::new(); curves.len()],
            curves,
        }
    }

    fn point(minutes: f64, epoch: usize, rmse: f64, diverged: bool) -> CurvePoint {
        CurvePoint {
            training_s: minutes * 60.0,
            epoch,
            selected_epoch: epoch,
            rmse,
            rmse_normalized: Some(rmse),
            nll: Some(-rmse),
            coverage_90: Some(0.9),
            diverged_at: diverged.then_some(3),
        }
    }

    #[test]
    fn the_table_takes_mean_and_std_over_the_seeds_that_held() {
        let g = group(
            "GRU",
            vec![
                vec![point(1.0, 9, 0.2, false), point(5.0, 49, 0.1, false)],
                vec![point(1.0, 11, 0.4, false), point(5.0, 51, 0.3, true)],
            ],
        );
        let t = curve_table(&[g], &[1.0, 5.0, 25.0], "");
        // Seeds 0.2 and 0.4: mean 0.3, sample std 0.1414; epochs 9 and 11 → 10.
        assert!(t.contains("| GRU | 1.00 | 2 | 10 | 0.3000 ± 0.14 |"), "{t}");
        // At 5 minutes one seed diverged: the other alone, and "1 of 2".
        assert!(t.contains("| GRU | 5.00 | 2 | 50 | 0.1000 |"), "{t}");
        assert!(t.contains("| 1 of 2 |"), "{t}");
        assert!(t.contains("| GRU | 25.0 | 0 | – |"), "{t}");
    }

    #[test]
    fn a_curve_file_round_trips_and_bad_lines_are_named() {
        let dir = std::env::temp_dir().join(format!("mts3-curves-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(CURVE_FILE);
        std::fs::write(
            &path,
            format!("{CURVE_HEADER}\n60,9,8,0.25,0.5,-3.5,0.91,\n300,40,40,0.2,0.4,-4,0.9,17\n"),
        )
        .unwrap();
        let c = read_curve(&dir).unwrap();
        assert_eq!(c.len(), 2);
        assert_eq!(c[0].selected_epoch, 8);
        assert_eq!(c[0].diverged_at, None);
        assert_eq!(c[1].diverged_at, Some(17));
        std::fs::write(&path, format!("{CURVE_HEADER}\n60,9,8,x,0.5,-3.5,0.91,\n")).unwrap();
        let e = read_curve(&dir).unwrap_err().to_string();
        assert!(e.contains("line 2") && e.contains("`x`"), "{e}");
        std::fs::write(&path, "epoch,train_nll\n").unwrap();
        let e = read_curve(&dir).unwrap_err().to_string();
        assert!(e.contains("line 1"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
