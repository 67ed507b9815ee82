//! The "hold the last observation" baseline, the reference every forecast is compared with: it
//! needs no training, and `mts3 eval` reports it beside every model.

use mts3_metrics::{Layout, MetricsError, Result};

fn check_len(what: &'static str, got: usize, expected: usize) -> Result<()> {
    if got == expected {
        Ok(())
    } else {
        Err(MetricsError::Shape {
            what,
            expected,
            got,
        })
    }
}

/// observed value `o_s`, `s ≤ t` with `observed[s · N + n]` — with targets `o_{t+1}` this is the
/// persistence forecast, and over a masked horizon it holds the last context observation.
///
/// `obs` is time-major `T × N × D` (`layout`), `observed` is `T × N`. Returns means in the same
/// layout, to be scored with [`mts3_metrics::evaluate_point`]. Values at unobserved steps are not read.
///
/// # Errors
/// [`MetricsError::Shape`] for buffers that disagree with `layout`, [`MetricsError::NonFinite`]
/// for NaN/inf in an observed value, [`MetricsError::NoObservation`] for a step before a
/// sequence's first observation.
pub fn hold_last_observation(layout: Layout, obs: &[f32], observed: &[bool]) -> Result<Vec<f32>> {
    let (t_len, n_len, d_len) = (layout.steps(), layout.sequences(), layout.channels());
    check_len("observations", obs.len(), layout.len())?;
    check_len("observed mask (T × N)", observed.len(), t_len * n_len)?;
    let mut out = vec![0.0f32; layout.len()];
    let mut last: Vec<Option<usize>> = vec![None; n_len];
    for t in 0..t_len {
        for n in 0..n_len {
            let row = layout.index(t, n, 0);
            if observed[t * n_len + n] {
                let values = &obs[row..row + d_len];
                if let Some(d) = values.iter().position(|v| !v.is_finite()) {
                    return Err(MetricsError::NonFinite {
                        what: "observations",
                        step: t,
                        sequence: n,
                        channel: d,
                        value: f64::from(values[d]),
                    });
                }
                last[n] = Some(t);
            }
            let s = last[n].ok_or(MetricsError::NoObservation {
                sequence: n,
                step: t,
            })?;
            let src = layout.index(s, n, 0);
            out[row..row + d_len].copy_from_slice(&obs[src..src + d_len]);
        }
    }
    Ok(out)
}
