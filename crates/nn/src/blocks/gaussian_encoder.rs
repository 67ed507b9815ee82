//! [`GaussianEncoder`]: Linear → ReLU → a mean head and a variance head.

use rand::Rng;

use super::VAR_FLOOR;
use crate::{Linear, ParamStore, Result, RowIndex, Tape, Var};
use mts3_kernels::Real;

/// Linear → ReLU → two heads: a mean and a variance (`softplus + VAR_FLOOR`).
#[derive(Debug, Clone)]
pub struct GaussianEncoder {
    /// Hidden layer.
    pub hidden: Linear,
    /// Mean head.
    pub mean: Linear,
    /// Variance head (before softplus).
    pub var: Linear,
}

impl GaussianEncoder {
    /// Registers `{name}.hidden`, `{name}.mean`, `{name}.var` (in that order, each with
    /// [`Linear::new`]'s init) for `input → hidden → out`.
    pub fn new<T: Real>(
        store: &mut ParamStore<T>,
        name: &str,
        (input, hidden, out): (usize, usize, usize),
        rng: &mut impl Rng,
    ) -> Result<Self> {
        Ok(Self {
            hidden: Linear::new(store, &format!("{name}.hidden"), input, hidden, true, rng)?,
            mean: Linear::new(store, &format!("{name}.mean"), hidden, out, true, rng)?,
            var: Linear::new(store, &format!("{name}.var"), hidden, out, true, rng)?,
        })
    }

    /// `(mean, variance)` of `x` (`N × input`).
    pub fn forward<T: Real>(
        &self,
        tape: &mut Tape<T>,
        store: &ParamStore<T>,
        x: Var,
    ) -> Result<(Var, Var)> {
        // Linear + ReLU as one op: one pass over the hidden layer instead of three.
        let h = self.hidden.forward_relu(tape, store, x)?;
        let mean = self.mean.forward(tape, store, h)?;
        let v = self.var.forward(tape, store, h)?;
        let var = tape.softplus(v, VAR_FLOOR)?;
        Ok((mean, var))
    }

    /// [`forward`](Self::forward) on the rows `rows` of `x` only, the other rows of both outputs
    /// zero (`None`: every row). A filter that reads an encoding only where the step is
    /// observed gets the same results, and the encoder's work shrinks by the fraction of
    /// missing steps.
    pub fn forward_rows<T: Real>(
        &self,
        tape: &mut Tape<T>,
        store: &ParamStore<T>,
        x: Var,
        rows: Option<&RowIndex>,
    ) -> Result<(Var, Var)> {
        let Some(rows) = rows else {
            return self.forward(tape, store, x);
        };
        let x = tape.gather_rows(x, rows)?;
        let (mean, var) = self.forward(tape, store, x)?;
        Ok((
            tape.scatter_rows(mean, rows)?,
            tape.scatter_rows(var, rows)?,
        ))
    }
}
