//! Central finite-difference checks of hand-written backwards, in `f64`.
//!
//! Every operation and layer of the crate is tested with [`check_gradients`]: the analytic
//! gradient from [`Tape::backward`] of a scalar function is compared, element by element, with
//! (f(θ + h) − f(θ − h)) / 2h for every input element and every parameter element.

use crate::error::{NnError, Result};
use crate::params::{ParamId, ParamStore};
use crate::tape::{Tape, Var};
use crate::tensor::Tensor;

/// Step and tolerance of a check.
#[derive(Clone, Copy, Debug)]
pub struct GradCheckConfig {
    /// Finite-difference step h.
    pub step: f64,
    /// Largest accepted scaled error |analytic − numeric| / max(1, |analytic|, |numeric|).
    pub tol: f64,
}

impl Default for GradCheckConfig {
    fn default() -> Self {
        Self {
            step: 1e-6,
            tol: 1e-6,
        }
    }
}

/// Outcome of a check.
#[derive(Clone, Debug)]
pub struct GradCheckReport {
    /// Largest scaled error found.
    pub max_err: f64,
    /// Where it was found, e.g. `"input 1 [3]"` or `"param w [0]"`.
    pub worst: String,
    /// Number of scalars compared.
    pub checked: usize,
    /// Whether `max_err <= tol`.
    pub passed: bool,
}

fn eval<F>(store: &ParamStore<f64>, inputs: &[Tensor<f64>], f: &mut F) -> Result<f64>
where
    F: FnMut(&mut Tape<f64>, &ParamStore<f64>, &[Var]) -> Result<Var>,
{
    let mut tape = Tape::new();
    let vars = inputs
        .iter()
        .map(|t| tape.leaf(t, false))
        .collect::<Result<Vec<_>>>()?;
    let loss = f(&mut tape, store, &vars)?;
    let v = tape.value(loss)?;
    if v.shape() != (1, 1) {
        return Err(NnError::NotScalar {
            rows: v.rows(),
            cols: v.cols(),
        });
    }
    Ok(v.as_slice()[0])
}

/// Compares the tape's gradient of the scalar `f(tape, store, inputs)` with central differences,
/// with respect to every element of every input and of every parameter in `store`.
///
/// `f` must be deterministic. `store`'s gradients are overwritten; its values are restored.
pub fn check_gradients<F>(
    store: &mut ParamStore<f64>,
    inputs: &[Tensor<f64>],
    mut f: F,
    cfg: GradCheckConfig,
) -> Result<GradCheckReport>
where
    F: FnMut(&mut Tape<f64>, &ParamStore<f64>, &[Var]) -> Result<Var>,
{
    // Analytic.
    let mut tape = Tape::new();
    let vars = inputs
        .iter()
        .map(|t| tape.leaf(t, true))
        .collect::<Result<Vec<_>>>()?;
    let loss = f(&mut tape, store, &vars)?;
    tape.backward(loss)?;
    store.zero_grad();
    tape.accumulate_param_grads(store)?;
    let input_grads: Vec<Tensor<f64>> = vars
        .iter()
        .zip(inputs)
        .map(|(&v, t)| {
            tape.grad(v)
                .map(|g| g.to_tensor())
                .unwrap_or_else(|| Tensor::zeros(t.rows(), t.cols()))
        })
        .collect();

    let mut report = GradCheckReport {
        max_err: 0.0,
        worst: String::new(),
        checked: 0,
        passed: true,
    };
    let note = |report: &mut GradCheckReport, a: f64, n: f64, wher: &dyn Fn() -> String| {
        let err = (a - n).abs() / 1f64.max(a.abs()).max(n.abs());
        report.checked += 1;
        if err > report.max_err || err.is_nan() {
            report.max_err = if err.is_nan() { f64::INFINITY } else { err };
            report.worst = format!("{} (analytic {a:e}, numeric {n:e})", wher());
        }
    };
    let h = cfg.step;
    let mut xs = inputs.to_vec();
    for k in 0..xs.len() {
        for e in 0..xs[k].as_slice().len() {
            let orig = xs[k].as_slice()[e];
            xs[k].as_mut_slice()[e] = orig + h;
            let fp = eval(store, &xs, &mut f)?;
            xs[k].as_mut_slice()[e] = orig - h;
            let fm = eval(store, &xs, &mut f)?;
            xs[k].as_mut_slice()[e] = orig;
            note(
                &mut report,
                input_grads[k].as_slice()[e],
                (fp - fm) / (2.0 * h),
                &|| format!("input {k} [{e}]"),
            );
        }
    }
    let ids: Vec<ParamId> = store.ids().collect();
    for id in ids {
        let analytic = store.grad(id)?.clone();
        for e in 0..analytic.as_slice().len() {
            let orig = store.value(id)?.as_slice()[e];
            store.value_mut(id)?.as_mut_slice()[e] = orig + h;
            let fp = eval(store, inputs, &mut f)?;
            store.value_mut(id)?.as_mut_slice()[e] = orig - h;
            let fm = eval(store, inputs, &mut f)?;
            store.value_mut(id)?.as_mut_slice()[e] = orig;
            let name = store.name(id)?.to_string();
            note(
                &mut report,
                analytic.as_slice()[e],
                (fp - fm) / (2.0 * h),
                &|| format!("param {name} [{e}]"),
            );
        }
    }
    report.passed = report.max_err <= cfg.tol;
    Ok(report)
}

/// [`check_gradients`] that fails with a message naming the worst element (for tests).
pub fn assert_gradients<F>(
    store: &mut ParamStore<f64>,
    inputs: &[Tensor<f64>],
    f: F,
    cfg: GradCheckConfig,
) -> Result<()>
where
    F: FnMut(&mut Tape<f64>, &ParamStore<f64>, &[Var]) -> Result<Var>,
{
    let r = check_gradients(store, inputs, f, cfg)?;
    if r.checked == 0 {
        return Err(NnError::Empty {
            what: "gradient check with nothing to check",
        });
    }
    if !r.passed {
        return Err(NnError::CustomOp {
            op: "gradcheck",
            detail: format!(
                "max scaled error {:e} > {:e} at {}",
                r.max_err, cfg.tol, r.worst
            ),
        });
    }
    Ok(())
}
