//! Scoring: one pass over the scored values of a forecast (or a point prediction) that sums
//! squared errors, NLL, CRPS and interval hits per horizon step, then pools them, per bin and
//! per channel.

use crate::bins::Bin;
use crate::config::MetricsConfig;
use crate::error::{MetricsError, Result, check_len, invalid};
use crate::forecast::{DataUnits, Forecast};
use crate::gaussian::{gaussian_crps, gaussian_nll};
use crate::layout::{Layout, Scored};
use crate::report::{BinScores, Diverged, Report, Scores};

/// Sums of one group of scored values.
#[derive(Clone, Debug, Default)]
struct Acc {
    steps: usize,
    values: usize,
    sq_err: f64,
    /// Squared errors of the normalized values.
    sq_err_norm: f64,
    nll: f64,
    crps: f64,
    crps_norm: f64,
    hits: Vec<usize>,
    /// Per channel: squared errors, denormalized and normalized (empty for pooled sums that do
    /// not keep them).
    chan_sq: Vec<f64>,
    chan_sq_norm: Vec<f64>,
}

impl Acc {
    fn new(levels: usize, channels: usize) -> Self {
        Self {
            hits: vec![0; levels],
            chan_sq: vec![0.0; channels],
            chan_sq_norm: vec![0.0; channels],
            ..Self::default()
        }
    }

    fn add(&mut self, other: &Self) {
        self.steps += other.steps;
        self.values += other.values;
        self.sq_err += other.sq_err;
        self.sq_err_norm += other.sq_err_norm;
        self.nll += other.nll;
        self.crps += other.crps;
        self.crps_norm += other.crps_norm;
        for (a, b) in self.hits.iter_mut().zip(&other.hits) {
            *a += b;
        }
        for (a, b) in self.chan_sq.iter_mut().zip(&other.chan_sq) {
            *a += b;
        }
        for (a, b) in self.chan_sq_norm.iter_mut().zip(&other.chan_sq_norm) {
            *a += b;
        }
    }

    /// RMSE of each channel, denormalized and normalized; empty when nothing is scored.
    fn channel_rmse(&self) -> (Vec<f64>, Vec<f64>) {
        if self.steps == 0 {
            return (Vec::new(), Vec::new());
        }
        let rmse = |sq: &[f64]| sq.iter().map(|&s| (s / self.steps as f64).sqrt()).collect();
        (rmse(&self.chan_sq), rmse(&self.chan_sq_norm))
    }

    fn scores(&self, probabilistic: bool) -> Option<Scores> {
        if self.steps == 0 {
            return None;
        }
        let values = self.values as f64;
        Some(Scores {
            steps: self.steps,
            values: self.values,
            rmse: (self.sq_err / values).sqrt(),
            rmse_normalized: Some((self.sq_err_norm / values).sqrt()),
            nll: probabilistic.then(|| self.nll / self.steps as f64),
            coverage: probabilistic.then(|| self.hits.iter().map(|&h| h as f64 / values).collect()),
            crps: probabilistic.then(|| self.crps / values),
            crps_normalized: probabilistic.then(|| self.crps_norm / values),
        })
    }
}

/// Per-channel `(mean, s)` in `f64` for denormalizing, checked.
fn denorm_stats(
    stats: Option<DataUnits<'_>>,
    channels: usize,
    std_epsilon: f64,
) -> Result<Vec<(f64, f64)>> {
    let Some(stats) = stats else {
        return Ok(vec![(0.0, 1.0); channels]);
    };
    check_len("normalizer mean", stats.mean.len(), channels)?;
    check_len("normalizer std", stats.std.len(), channels)?;
    stats
        .mean
        .iter()
        .zip(stats.std)
        .enumerate()
        .map(|(d, (&m, &s))| {
            let s = f64::from(s) + std_epsilon;
            if !(m.is_finite() && s.is_finite() && s > 0.0) {
                return Err(invalid(
                    "stats",
                    format!("channel {d}: need finite mean and std > 0, got mean {m}, std {s}"),
                ));
            }
            Ok((f64::from(m), s))
        })
        .collect()
}

/// Scores the Gaussian `forecast` against `target` over the `scored` pairs.
///
/// `forecast` and `target` are normalized, time-major `T × N × D` (see the [crate docs](crate));
/// `stats` (the normalizer's target statistics) denormalizes for RMSE and CRPS — `None` scores
/// them in the units given. Values at unscored pairs are not read. One pass over the scored
/// values, `O(T·N·D·(1 + levels))`.
///
/// # Errors
/// [`MetricsError::Shape`] if a buffer, the mask or `stats` disagrees with the layout;
/// [`MetricsError::NonFinite`] for NaN/inf in a scored mean, variance or target;
/// [`MetricsError::NonPositiveVariance`] for a scored variance ≤ 0;
/// [`MetricsError::InvalidParam`] for non-finite statistics or a std ≤ 0.
pub fn evaluate(
    forecast: &Forecast,
    target: &[f32],
    scored: &Scored,
    stats: Option<DataUnits<'_>>,
    config: &MetricsConfig,
) -> Result<Report> {
    let var = Some(forecast.var.as_slice());
    // A forecast that left the rollout bounds is scored on the steps before the first that did
    // (whatever `scored` says), and its report says so.
    let (cut, diverged) = match forecast.first_divergence() {
        None => (None, None),
        Some(first) => {
            let mut cut = scored.clone();
            cut.unscore_from(first.step);
            let diverged = Diverged {
                first: first.clone(),
                horizon_step: first.step.saturating_sub(scored.origin) + 1,
                sequences: forecast.diverged.len(),
            };
            (Some(cut), Some(diverged))
        }
    };
    let mut report = score(
        forecast.layout,
        &forecast.mean,
        var,
        target,
        cut.as_ref().unwrap_or(scored),
        stats,
        config,
        diverged.as_ref().map(|d| d.horizon_step),
    )?;
    report.diverged = diverged;
    Ok(report)
}

/// Scores a point prediction (`mean` only, e.g. the hold-last baseline of `mts3-baselines`) like
/// [`evaluate`]: only the RMSE; the probabilistic entries of [`Scores`] are `None`.
///
/// # Errors
/// As [`evaluate`].
pub fn evaluate_point(
    layout: Layout,
    mean: &[f32],
    target: &[f32],
    scored: &Scored,
    stats: Option<DataUnits<'_>>,
    config: &MetricsConfig,
) -> Result<Report> {
    score(layout, mean, None, target, scored, stats, config, None)
}

/// The mean NLL per scored step (summed over channels) of `forecast` at `target`, each variance
/// plus `var_epsilon`: [`Scores::nll`] of [`evaluate`]'s pooled scores without the other
/// metrics, for validation after every training epoch.
///
/// One sum over the scored values in `(t, n, d)` order, the order the training loop's
/// validation has always used. Values are not checked: NaN or a zero variance gives a NaN or
/// infinite mean, which model selection passes over.
///
/// # Errors
/// [`MetricsError::Shape`] if `target` or the mask disagrees with the forecast's layout.
pub fn mean_nll(
    forecast: &Forecast,
    target: &[f32],
    scored: &Scored,
    var_epsilon: f64,
) -> Result<f64> {
    let layout = forecast.layout;
    check_len("targets", target.len(), layout.len())?;
    check_len("forecast means", forecast.mean.len(), layout.len())?;
    check_len("forecast variances", forecast.var.len(), layout.len())?;
    check_scored(layout, scored)?;
    let (mut total, mut count) = (0.0f64, 0usize);
    for values in scored_values(layout, scored) {
        for d in values {
            let v = f64::from(forecast.var[d]) + var_epsilon;
            total += gaussian_nll(f64::from(target[d]), f64::from(forecast.mean[d]), v);
        }
        count += 1;
    }
    Ok(total / count as f64)
}

/// The index ranges of the channels of every scored `(t, n)` of `layout`, in time-major order
/// (the order the pooled sums add them in).
fn scored_values(
    layout: Layout,
    scored: &Scored,
) -> impl Iterator<Item = std::ops::Range<usize>> + '_ {
    let (n_len, d_len) = (layout.sequences, layout.channels);
    (scored.origin..layout.steps)
        .flat_map(move |t| (0..n_len).map(move |n| (t, n)))
        .filter(move |&(t, n)| scored.mask[t * n_len + n])
        .map(move |(t, n)| {
            let base = layout.index(t, n, 0);
            base..base + d_len
        })
}

/// [`mean_nll`] and the fraction of the same scored values inside their central
/// 90 % interval (`|y − μ| ≤ z₀.₉₀ · √(σ² + ε)`, z from
/// [`central_interval_z`](crate::gaussian::central_interval_z)): what training reports per
/// epoch on the validation split. The NLL is [`mean_nll`]'s to the bit.
///
/// # Errors
/// As [`mean_nll`].
pub fn mean_nll_and_coverage_90(
    forecast: &Forecast,
    target: &[f32],
    scored: &Scored,
    var_epsilon: f64,
) -> Result<(f64, f64)> {
    let z = crate::gaussian::central_interval_z(0.90)?;
    let nll = mean_nll(forecast, target, scored, var_epsilon)?;
    let (mut inside, mut values) = (0usize, 0usize);
    for d in scored_values(forecast.layout, scored).flatten() {
        let sd = (f64::from(forecast.var[d]) + var_epsilon).sqrt();
        if (f64::from(target[d]) - f64::from(forecast.mean[d])).abs() <= z * sd {
            inside += 1;
        }
        values += 1;
    }
    Ok((nll, inside as f64 / values.max(1) as f64))
}

fn check_scored(layout: Layout, scored: &Scored) -> Result<()> {
    check_len(
        "scored mask (T × N)",
        scored.mask.len(),
        layout.steps * layout.sequences,
    )?;
    if scored.steps != layout.steps {
        return Err(MetricsError::Shape {
            what: "scored mask steps",
            expected: layout.steps,
            got: scored.steps,
        });
    }
    Ok(())
}

fn score(
    layout: Layout,
    mean: &[f32],
    var: Option<&[f32]>,
    target: &[f32],
    scored: &Scored,
    stats: Option<DataUnits<'_>>,
    config: &MetricsConfig,
    unscored_from: Option<usize>,
) -> Result<Report> {
    let d_len = layout.channels;
    check_len("predicted means", mean.len(), layout.len())?;
    if let Some(var) = var {
        check_len("predicted variances", var.len(), layout.len())?;
    }
    check_len("targets", target.len(), layout.len())?;
    check_scored(layout, scored)?;
    let params = &config.params;
    let scale = denorm_stats(stats, d_len, params.std_epsilon)?;
    let eps = params.var_epsilon;
    let z = &config.z;
    let probabilistic = var.is_some();

    let per_step = accumulate_steps(layout, mean, var, target, scored, &scale, eps, z)?;

    let mut pooled = Acc::new(z.len(), d_len);
    for acc in &per_step {
        pooled.add(acc);
    }
    let bins = bin_scores(
        &per_step,
        &params.bins,
        z.len(),
        d_len,
        probabilistic,
        unscored_from,
    );
    let (rmse_per_channel, rmse_per_channel_normalized) = pooled.channel_rmse();
    // A scored set is never empty as built; only a forecast that left the rollout bounds at its
    // first predicted step leaves nothing, and then the report says so (`diverged`).
    let pooled = match (pooled.scores(probabilistic), unscored_from) {
        (Some(p), _) => p,
        (None, Some(_)) => Scores::nothing(),
        (None, None) if scored.count() == 0 => Scores::nothing(),
        (None, None) => {
            return Err(MetricsError::Empty {
                what: "scored set".into(),
            });
        }
    };
    Ok(Report {
        layout,
        origin: scored.origin,
        denormalized: stats.is_some(),
        params: params.clone(),
        coverage_z: z.clone(),
        pooled,
        rmse_per_channel,
        rmse_per_channel_normalized,
        per_step: per_step.iter().map(|a| a.scores(probabilistic)).collect(),
        bins,
        diverged: None,
    })
}

/// Every scored step's sums, one [`Acc`] per step of the horizon: errors in data units (through
/// `scale`, each channel's mean and std) and normalized, and, with variances, NLL, CRPS and the
/// hits of each interval of `z`. A non-finite value or a variance ≤ 0 is an error naming it.
fn accumulate_steps(
    layout: Layout,
    mean: &[f32],
    var: Option<&[f32]>,
    target: &[f32],
    scored: &Scored,
    scale: &[(f64, f64)],
    eps: f64,
    z: &[f64],
) -> Result<Vec<Acc>> {
    let horizon = scored.horizon_len();
    let (t_len, n_len, d_len) = (layout.steps, layout.sequences, layout.channels);
    let mut per_step: Vec<Acc> = (0..horizon).map(|_| Acc::new(z.len(), d_len)).collect();

    let read = |what: &'static str, buf: &[f32], t: usize, n: usize, d: usize| -> Result<f64> {
        let v = buf[layout.index(t, n, d)];
        if v.is_finite() {
            Ok(f64::from(v))
        } else {
            Err(MetricsError::NonFinite {
                what,
                step: t,
                sequence: n,
                channel: d,
                value: f64::from(v),
            })
        }
    };

    for t in scored.origin..t_len {
        let acc = &mut per_step[t - scored.origin];
        for n in 0..n_len {
            if !scored.mask[t * n_len + n] {
                continue;
            }
            acc.steps += 1;
            acc.values += d_len;
            for d in 0..d_len {
                let y = read("targets", target, t, n, d)?;
                let mu = read("predicted means", mean, t, n, d)?;
                let (m, s) = scale[d];
                // Denormalize both, as the paper does, rather than scale the difference.
                let e = (mu * s + m) - (y * s + m);
                acc.sq_err += e * e;
                acc.chan_sq[d] += e * e;
                let e_norm = mu - y;
                acc.sq_err_norm += e_norm * e_norm;
                acc.chan_sq_norm[d] += e_norm * e_norm;
                if let Some(var) = var {
                    let v = read("predicted variances", var, t, n, d)?;
                    if v <= 0.0 {
                        return Err(MetricsError::NonPositiveVariance {
                            step: t,
                            sequence: n,
                            channel: d,
                            value: v,
                        });
                    }
                    let v = v + eps;
                    let sigma = v.sqrt();
                    acc.nll += gaussian_nll(y, mu, v);
                    let crps = gaussian_crps(y, mu, sigma);
                    acc.crps += s * crps;
                    acc.crps_norm += crps;
                    let err = (y - mu).abs();
                    for (hit, &zk) in acc.hits.iter_mut().zip(z) {
                        if err <= zk * sigma {
                            *hit += 1;
                        }
                    }
                }
            }
        }
    }

    Ok(per_step)
}

/// The scores of each horizon bin of `bins`, pooled from the per-step sums; none for a bin
/// that reaches horizon step `unscored_from` (a diverged forecast's first unscored step).
fn bin_scores(
    per_step: &[Acc],
    bins: &[Bin],
    coverage_levels: usize,
    channels: usize,
    probabilistic: bool,
    unscored_from: Option<usize>,
) -> Vec<BinScores> {
    let horizon = per_step.len();
    bins.iter()
        .map(|&bin| {
            let mut acc = Acc::new(coverage_levels, channels);
            let end = bin.last.min(horizon);
            for h in bin.first..=end {
                acc.add(&per_step[h - 1]);
            }
            if unscored_from.is_some_and(|h| bin.last >= h) {
                return BinScores {
                    bin,
                    scores: None,
                    rmse_per_channel: Vec::new(),
                    rmse_per_channel_normalized: Vec::new(),
                };
            }
            let (rmse_per_channel, rmse_per_channel_normalized) = acc.channel_rmse();
            BinScores {
                bin,
                scores: acc.scores(probabilistic),
                rmse_per_channel,
                rmse_per_channel_normalized,
            }
        })
        .collect()
}
