//! Contiguous, row-major, batch-major 2-D tensors and their borrowed views.

use crate::error::{NnError, Result};
use mts3_kernels::Real;

/// An owned `rows × cols` matrix stored row-major: row `i` is `data[i*cols..(i+1)*cols]`.
/// Batch-major: one row per sample, so a batch of feature vectors is one contiguous block.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Tensor<T> {
    rows: usize,
    cols: usize,
    data: Vec<T>,
}

/// A borrowed `rows × cols` row-major view (cheap to copy).
#[derive(Clone, Copy, Debug)]
pub struct TensorRef<'a, T> {
    rows: usize,
    cols: usize,
    data: &'a [T],
}

impl<T: Real> Tensor<T> {
    /// Wraps `data` (row-major) as a `rows × cols` tensor.
    pub fn new(rows: usize, cols: usize, data: Vec<T>) -> Result<Self> {
        if data.len() != rows * cols {
            return Err(NnError::BufferLength {
                rows,
                cols,
                len: data.len(),
            });
        }
        Ok(Self { rows, cols, data })
    }

    /// Copies a row-major slice.
    pub fn from_slice(rows: usize, cols: usize, data: &[T]) -> Result<Self> {
        Self::new(rows, cols, data.to_vec())
    }

    /// All zeros.
    pub fn zeros(rows: usize, cols: usize) -> Self {
        Self {
            rows,
            cols,
            data: vec![T::zero(); rows * cols],
        }
    }

    /// Element `(i, j)` is `f(i, j)`.
    pub fn from_fn(rows: usize, cols: usize, mut f: impl FnMut(usize, usize) -> T) -> Self {
        let mut data = Vec::with_capacity(rows * cols);
        for i in 0..rows {
            for j in 0..cols {
                data.push(f(i, j));
            }
        }
        Self { rows, cols, data }
    }

    /// A 1×1 tensor.
    pub fn scalar(v: T) -> Self {
        Self {
            rows: 1,
            cols: 1,
            data: vec![v],
        }
    }

    pub(crate) fn from_parts_unchecked(rows: usize, cols: usize, data: Vec<T>) -> Self {
        debug_assert_eq!(data.len(), rows * cols);
        Self { rows, cols, data }
    }

    pub(crate) fn into_data(self) -> Vec<T> {
        self.data
    }

    /// Number of rows (the batch dimension).
    pub fn rows(&self) -> usize {
        self.rows
    }
    /// Number of columns (the feature dimension).
    pub fn cols(&self) -> usize {
        self.cols
    }
    /// `(rows, cols)`.
    pub fn shape(&self) -> (usize, usize) {
        (self.rows, self.cols)
    }
    /// Row-major data.
    pub fn as_slice(&self) -> &[T] {
        &self.data
    }
    /// Row-major data, mutable.
    pub fn as_mut_slice(&mut self) -> &mut [T] {
        &mut self.data
    }
    /// Element `(i, j)`; `None` when out of range.
    pub fn get(&self, i: usize, j: usize) -> Option<T> {
        (i < self.rows && j < self.cols).then(|| self.data[i * self.cols + j])
    }
    /// Row `i` as a slice.
    pub fn row(&self, i: usize) -> &[T] {
        &self.data[i * self.cols..(i + 1) * self.cols]
    }
    /// A borrowed view of the whole tensor.
    pub fn view(&self) -> TensorRef<'_, T> {
        TensorRef {
            rows: self.rows,
            cols: self.cols,
            data: &self.data,
        }
    }
    /// `true` when every element is finite.
    pub fn is_finite(&self) -> bool {
        T::all_finite(&self.data)
    }
    /// The value as a single scalar when the tensor is 1×1.
    pub fn item(&self) -> Option<T> {
        (self.data.len() == 1).then(|| self.data[0])
    }
    /// Converts every element to another float type.
    pub fn cast<U: Real>(&self) -> Tensor<U> {
        Tensor {
            rows: self.rows,
            cols: self.cols,
            data: self.data.iter().map(|v| U::from_f64(v.to_f64())).collect(),
        }
    }
    /// Largest absolute difference to `other` (∞ if the shapes differ).
    pub fn max_abs_diff(&self, other: &Self) -> f64 {
        if self.shape() != other.shape() {
            return f64::INFINITY;
        }
        self.data
            .iter()
            .zip(&other.data)
            .map(|(a, b)| (a.to_f64() - b.to_f64()).abs())
            .fold(0.0, f64::max)
    }
}

impl<'a, T: Real> TensorRef<'a, T> {
    /// Views a row-major slice as `rows × cols`.
    pub fn new(rows: usize, cols: usize, data: &'a [T]) -> Result<Self> {
        if data.len() != rows * cols {
            return Err(NnError::BufferLength {
                rows,
                cols,
                len: data.len(),
            });
        }
        Ok(Self { rows, cols, data })
    }
    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.rows
    }
    /// Number of columns.
    pub fn cols(&self) -> usize {
        self.cols
    }
    /// `(rows, cols)`.
    pub fn shape(&self) -> (usize, usize) {
        (self.rows, self.cols)
    }
    /// Row-major data.
    pub fn as_slice(&self) -> &'a [T] {
        self.data
    }
    /// Rows `start..start+len` as a view (no copy); `None` when out of range.
    pub fn rows_range(&self, start: usize, len: usize) -> Option<Self> {
        (start + len <= self.rows).then(|| Self {
            rows: len,
            cols: self.cols,
            data: &self.data[start * self.cols..(start + len) * self.cols],
        })
    }
    /// Copies into an owned tensor.
    pub fn to_tensor(&self) -> Tensor<T> {
        Tensor {
            rows: self.rows,
            cols: self.cols,
            data: self.data.to_vec(),
        }
    }
    /// As a faer matrix view (row-major strides).
    pub fn mat(&self) -> faer::MatRef<'a, T> {
        faer::MatRef::from_row_major_slice(self.data, self.rows, self.cols)
    }
}
