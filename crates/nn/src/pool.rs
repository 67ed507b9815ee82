//! A pool of buffers keyed by length, so a warmed-up training step allocates nothing.

use crate::float::Float;

/// Recycles `Vec<T>` buffers by exact length. After one warm-up step every request is served
/// from the pool: the buckets and their stacks keep their capacity across [`crate::Tape::reset`].
///
/// Few distinct sizes occur in a model (a dozen or so), so a linear scan beats hashing.
#[derive(Debug, Default)]
pub struct Pool<T> {
    buckets: Vec<(usize, Vec<Vec<T>>)>,
}

impl<T: Float> Pool<T> {
    /// An empty pool.
    pub fn new() -> Self {
        Self {
            buckets: Vec::new(),
        }
    }

    /// A buffer of length `len` with unspecified (stale but initialised) contents.
    pub fn take(&mut self, len: usize) -> Vec<T> {
        if let Some((_, stack)) = self.buckets.iter_mut().find(|(l, _)| *l == len)
            && let Some(v) = stack.pop()
        {
            return v;
        }
        vec![T::ZERO; len]
    }

    /// A buffer of length `len` filled with zeros.
    pub fn take_zeroed(&mut self, len: usize) -> Vec<T> {
        let mut v = self.take(len);
        v.iter_mut().for_each(|x| *x = T::ZERO);
        v
    }

    /// Returns a buffer for reuse.
    pub fn give(&mut self, v: Vec<T>) {
        let len = v.len();
        if let Some((_, stack)) = self.buckets.iter_mut().find(|(l, _)| *l == len) {
            stack.push(v);
        } else {
            self.buckets.push((len, vec![v]));
        }
    }

    /// Number of buffers currently held.
    pub fn held(&self) -> usize {
        self.buckets.iter().map(|(_, s)| s.len()).sum()
    }
}
