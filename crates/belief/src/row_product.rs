//! Batch-1 products over a matrix packed once: [`RowProduct`].

use faer::Accum;

use crate::error::{Result, check_len};
use mts3_kernels::Real;

/// Elements per packing unit: one 64-byte cache line of f32 (two of f64). Panel widths and the
/// dot products' rows are whole units, so no vector load of a weight straddles two lines.
const LINE: usize = 16;

/// Outputs per panel (the last panel of a product has 16, 32, 48 or 64).
const PANEL: usize = 64;

/// One packing unit, aligned to a cache line.
#[derive(Debug, Clone, Copy)]
#[repr(C, align(64))]
struct Line<T>([T; LINE]);

/// Values that start on a cache line.
#[derive(Debug, Clone)]
struct Aligned<T> {
    lines: Vec<Line<T>>,
    len: usize,
}

impl<T: Real> Aligned<T> {
    fn zeroed(len: usize) -> Self {
        Self {
            lines: vec![Line([T::zero(); LINE]); len.div_ceil(LINE)],
            len,
        }
    }

    #[inline(always)]
    fn as_slice(&self) -> &[T] {
        const { assert!(size_of::<Line<T>>() == LINE * size_of::<T>()) };
        // SAFETY: `Line<T>` is `repr(C)` around `[T; LINE]` and, as asserted above, its
        // alignment adds no padding, so the lines are `lines.len() · LINE ≥ len` contiguous,
        // initialised values of `T`.
        unsafe { std::slice::from_raw_parts(self.lines.as_ptr().cast::<T>(), self.len) }
    }

    fn as_mut_slice(&mut self) -> &mut [T] {
        const { assert!(size_of::<Line<T>>() == LINE * size_of::<T>()) };
        // SAFETY: as in `as_slice`; `&mut self` makes the borrow unique.
        unsafe { std::slice::from_raw_parts_mut(self.lines.as_mut_ptr().cast::<T>(), self.len) }
    }
}

fn round_up(n: usize, k: usize) -> usize {
    n.div_ceil(k) * k
}

/// A matrix `W` (`input × output`) packed for batch-1 products `y = b + xᵀ W`.
///
/// The products of the streaming filter's row kernels ([`crate::RowTransition`]) and of its
/// network layers.
///
/// At one row a faer product costs more in call overhead than in arithmetic, and a plain
/// row loop loads and stores `y` once per few inputs. A [`RowProduct`] stores `W` in panels of
/// 64 outputs, each panel's rows contiguous and every row starting on a cache line, and
/// accumulates a panel's outputs in registers over all the inputs: one vector load of weights
/// and one multiply–add per vector of outputs, `y` written once. Narrow products (fewer than
/// 16 outputs, such as a decoder's `D` outputs) are stored output-major instead and
/// computed as dot products in sixteen partial sums, which do not wait on one another as one
/// panel register's chain would.
///
/// Every output's sum runs over the inputs in order (panels) or in the same sixteen partial sums
/// (dots), whatever the vector width, so a caller compiled for AVX2 and one compiled for AVX-512
/// get the same bits. [`Self::apply`] rounds each multiply–add twice (a product and a sum),
/// [`Self::apply_fused`] once (`Real::fma`), on every instruction set (the FMA rule of
/// `mts3_kernels::simd`): which one a caller uses decides its numbers, the instruction set only
/// its speed. The fused one is one instruction in code compiled with FMA
/// (`mts3_kernels::Isa::run`) and a call to the C library's software `fma` elsewhere.
///
/// ```
/// use faer::Accum;
/// use mts3_belief::RowProduct;
///
/// # fn main() -> Result<(), mts3_belief::BeliefError> {
/// // W = [[1, 2, 3], [4, 5, 6]] input-major: two inputs, three outputs.
/// let w = RowProduct::<f64>::from_input_major(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], 2, 3)?
///     .with_bias(&[0.5, 0.5, 0.5])?;
/// let mut y = [0.0; 3];
/// w.apply(&[1.0, 10.0], None, &mut y, Accum::Replace);
/// assert_eq!(y, [41.5, 52.5, 63.5]);
/// // The first input is zero (as after a ReLU): list the others, and only they are read.
/// w.apply(&[0.0, 10.0], Some(&[1]), &mut y, Accum::Replace);
/// assert_eq!(y, [40.5, 50.5, 60.5]);
/// # Ok(())
/// # }
/// ```
#[derive(Debug, Clone)]
pub struct RowProduct<T> {
    input: usize,
    output: usize,
    /// `output ≥ LINE`: panels of [`PANEL`] outputs, the outputs padded with zero weights to
    /// whole units, each panel `input` rows of its width. Otherwise output-major rows, each
    /// padded to whole units.
    w: Aligned<T>,
    /// Bias padded with zeros like the outputs; absent means zero.
    bias: Option<Vec<T>>,
}

impl<T: Real> RowProduct<T> {
    /// Packs the input-major `w` (`w[i · output + o]`), no bias.
    pub fn from_input_major(w: &[T], input: usize, output: usize) -> Result<Self> {
        check_len("row product weights", w.len(), input * output)?;
        Ok(Self::pack(input, output, |i, o| w[i * output + o]))
    }

    /// Packs the output-major `w` (`w[o · input + i]`, a PyTorch `Linear` weight), no bias.
    pub fn from_output_major(w: &[T], input: usize, output: usize) -> Result<Self> {
        check_len("row product weights", w.len(), input * output)?;
        Ok(Self::pack(input, output, |i, o| w[o * input + i]))
    }

    /// Adds the bias `b` (`output` values) to every product.
    pub fn with_bias(mut self, b: &[T]) -> Result<Self> {
        check_len("row product bias", b.len(), self.output)?;
        let mut bias = b.to_vec();
        bias.resize(self.padded(), T::zero());
        self.bias = Some(bias);
        Ok(self)
    }

    fn panels(output: usize) -> bool {
        output >= LINE
    }

    fn padded(&self) -> usize {
        if Self::panels(self.output) {
            round_up(self.output, LINE)
        } else {
            self.output
        }
    }

    fn pack(input: usize, output: usize, at: impl Fn(usize, usize) -> T) -> Self {
        let w = if Self::panels(output) {
            let padded = round_up(output, LINE);
            let mut w = Aligned::zeroed(input * padded);
            let dst = w.as_mut_slice();
            let mut off = 0;
            for start in (0..padded).step_by(PANEL) {
                let width = (padded - start).min(PANEL);
                for i in 0..input {
                    for j in 0..width.min(output - start) {
                        dst[off + i * width + j] = at(i, start + j);
                    }
                }
                off += input * width;
            }
            w
        } else {
            let stride = round_up(input, LINE);
            let mut w = Aligned::zeroed(output * stride);
            for (o, row) in w.as_mut_slice().chunks_exact_mut(stride).enumerate() {
                for (i, v) in row[..input].iter_mut().enumerate() {
                    *v = at(i, o);
                }
            }
            w
        };
        Self {
            input,
            output,
            w,
            bias: None,
        }
    }

    /// Number of inputs (rows of `W`).
    pub fn input(&self) -> usize {
        self.input
    }

    /// Number of outputs (columns of `W`).
    pub fn output(&self) -> usize {
        self.output
    }

    /// Multiply–adds of one dense product, `input · output`.
    pub fn macs(&self) -> usize {
        self.input * self.output
    }

    /// Lists the indices of the non-zero values of `x` in `idx` (at least `x.len()` long) and
    /// returns how many there are: the `nz` of [`Self::apply`] for an input that comes out of a
    /// ReLU. Branch-free, so the skip costs no mispredicted branches.
    #[inline(always)]
    pub fn nonzeros(x: &[T], idx: &mut [u32]) -> usize {
        let mut n = 0;
        for (i, &v) in x.iter().enumerate() {
            idx[n] = i as u32;
            n += usize::from(v != T::zero());
        }
        n
    }

    /// `y = b + Σ_i x_i W[i, ..]` (`Accum::Replace`) or `y += b + Σ_i x_i W[i, ..]`
    /// (`Accum::Add`). `nz`, if given, lists the inputs that may be non-zero (see
    /// [`Self::nonzeros`]); the panels skip the others, which must be zero, so the result is the
    /// same bits as without `nz`. `x` has at least [`Self::input`] values, `y` exactly
    /// [`Self::output`]; an index in `nz` beyond the inputs panics. Each multiply–add is a
    /// product and a sum, each rounded; [`Self::apply_fused`] rounds it once.
    #[inline(always)]
    pub fn apply(&self, x: &[T], nz: Option<&[u32]>, y: &mut [T], accum: Accum) {
        self.apply_with::<false>(x, nz, y, accum);
    }

    /// [`Self::apply`] with each multiply–add rounded once (`Real::fma`), on every instruction
    /// set.
    #[inline(always)]
    pub fn apply_fused(&self, x: &[T], nz: Option<&[u32]>, y: &mut [T], accum: Accum) {
        self.apply_with::<true>(x, nz, y, accum);
    }

    /// The two above: `FMA` says whether a multiply–add rounds once.
    #[inline(always)]
    fn apply_with<const FMA: bool>(&self, x: &[T], nz: Option<&[u32]>, y: &mut [T], accum: Accum) {
        let x = &x[..self.input];
        debug_assert_eq!(y.len(), self.output);
        let w = self.w.as_slice();
        let bias = self.bias.as_deref();
        if !Self::panels(self.output) {
            let stride = round_up(self.input, LINE);
            for (o, (yo, row)) in y.iter_mut().zip(w.chunks_exact(stride)).enumerate() {
                // A dot product reads every input: a zero adds nothing, and the partial sums
                // run faster than a gather of the listed ones.
                let mut v = dot::<T, FMA>(&row[..self.input], x);
                if let Some(b) = bias {
                    v = b[o] + v;
                }
                *yo = match accum {
                    Accum::Replace => v,
                    Accum::Add => *yo + v,
                };
            }
            return;
        }
        let padded = self.padded();
        let mut off = 0;
        for start in (0..padded).step_by(PANEL) {
            let width = (padded - start).min(PANEL);
            let ys = &mut y[start..(start + width).min(self.output)];
            let ws = &w[off..off + self.input * width];
            let bs = bias.map(|b| &b[start..start + width]);
            match width {
                PANEL => panel::<T, PANEL, FMA>(ws, x, nz, bs, ys, accum),
                48 => panel::<T, 48, FMA>(ws, x, nz, bs, ys, accum),
                32 => panel::<T, 32, FMA>(ws, x, nz, bs, ys, accum),
                _ => panel::<T, LINE, FMA>(ws, x, nz, bs, ys, accum),
            }
            off += self.input * width;
        }
    }
}

/// `acc + x·w`, rounded once (`FMA`) or twice.
#[inline(always)]
fn mac<T: Real, const FMA: bool>(acc: T, x: T, w: T) -> T {
    if FMA { x.fma(w, acc) } else { acc + x * w }
}

/// `acc += x · row` for one panel row. A function, not a closure: a closure is not
/// `#[inline(always)]`, and compiled outside the caller's instruction set it would run the
/// baseline copy (its FMA a call to the software routine).
#[inline(always)]
fn add_row<T: Real, const P: usize, const FMA: bool>(acc: &mut [T; P], x: T, row: &[T]) {
    let row: &[T; P] = row.try_into().expect("a panel row has P weights");
    for j in 0..P {
        acc[j] = mac::<T, FMA>(acc[j], x, row[j]);
    }
}

/// One panel of `P` outputs over its input-major rows `w` (`len(x) × P`).
#[inline(always)]
fn panel<T: Real, const P: usize, const FMA: bool>(
    w: &[T],
    x: &[T],
    nz: Option<&[u32]>,
    bias: Option<&[T]>,
    y: &mut [T],
    accum: Accum,
) {
    let n = y.len();
    let mut acc = [T::zero(); P];
    if let Accum::Add = accum {
        acc[..n].copy_from_slice(y);
    }
    if let Some(b) = bias {
        for (a, &b) in acc.iter_mut().zip(b) {
            *a = match accum {
                Accum::Replace => b,
                Accum::Add => *a + b,
            };
        }
    }
    match nz {
        None => {
            for (row, &xi) in w.chunks_exact(P).zip(x) {
                add_row::<T, P, FMA>(&mut acc, xi, row);
            }
        }
        Some(nz) => {
            for &i in nz {
                let i = i as usize;
                add_row::<T, P, FMA>(&mut acc, x[i], &w[i * P..(i + 1) * P]);
            }
        }
    }
    y.copy_from_slice(&acc[..n]);
}

/// `Σ_i a_i b_i` in [`LINE`] partial sums, summed pairwise at the end: the same order for
/// every vector width.
#[inline(always)]
fn dot<T: Real, const FMA: bool>(a: &[T], b: &[T]) -> T {
    let mut acc = [T::zero(); LINE];
    let (ca, cb) = (a.chunks_exact(LINE), b.chunks_exact(LINE));
    let mut tail = T::zero();
    for (&x, &y) in ca.remainder().iter().zip(cb.remainder()) {
        tail = mac::<T, FMA>(tail, x, y);
    }
    for (x, y) in ca.zip(cb) {
        for l in 0..LINE {
            acc[l] = mac::<T, FMA>(acc[l], x[l], y[l]);
        }
    }
    let mut n = LINE;
    while n > 1 {
        n /= 2;
        for l in 0..n {
            acc[l] += acc[l + n];
        }
    }
    acc[0] + tail
}
