//! A pool of buffers in size classes, so a warmed-up training step allocates nothing, even when
//! its tensors' sizes vary from step to step (the encoders on the observed rows only).

use mts3_kernels::Real;

/// Lengths up to this many elements have a class of their own; above, each power-of-two octave
/// is split into [`SUB_CLASSES`] classes, so a buffer is at most 1/8 larger than asked for.
const EXACT_UP_TO: usize = 1024;
/// Classes per octave above [`EXACT_UP_TO`].
const SUB_CLASSES: u32 = 8;

/// The size class of a request for `len` elements: the smallest class length ≥ `len`.
fn class_for_request(len: usize) -> usize {
    if len <= EXACT_UP_TO {
        return len;
    }
    let step = class_step(len);
    len.div_ceil(step).saturating_mul(step)
}

/// The class a buffer of capacity `cap` can serve: the largest class length ≤ `cap`.
fn class_for_capacity(cap: usize) -> usize {
    if cap <= EXACT_UP_TO {
        return cap;
    }
    let step = class_step(cap);
    cap / step * step
}

/// Spacing of the classes in the octave of `len` (> [`EXACT_UP_TO`]).
fn class_step(len: usize) -> usize {
    let octave = usize::BITS - 1 - len.leading_zeros();
    1usize << octave.saturating_sub(SUB_CLASSES.trailing_zeros())
}

/// Recycles `Vec<T>` buffers by size class. After a few warm-up steps every request is served
/// from the pool: the buckets and their stacks keep their capacity across
/// [`crate::Tape::reset`], and a request takes a buffer of its class whatever its exact length,
/// so the number of buckets stays small (a few dozen) however the sizes vary.
///
/// Few distinct classes occur in a model, so a linear scan beats hashing.
#[derive(Debug, Default)]
pub struct Pool<T> {
    buckets: Vec<(usize, Vec<Vec<T>>)>,
}

impl<T: Real> Pool<T> {
    /// An empty pool.
    pub fn new() -> Self {
        Self {
            buckets: Vec::new(),
        }
    }

    /// The capacity a fresh buffer of `len` elements is allocated with (its size class, at most
    /// 1/8 above `len`): what a memory check must count for a large buffer, since an
    /// address-space limit counts the capacity, not the length.
    pub fn capacity_for(len: usize) -> usize {
        class_for_request(len)
    }

    /// A buffer of length `len` with unspecified (stale but initialised) contents.
    pub fn take(&mut self, len: usize) -> Vec<T> {
        let class = class_for_request(len);
        if let Some((_, stack)) = self.buckets.iter_mut().find(|(c, _)| *c == class)
            && let Some(mut v) = stack.pop()
        {
            // Capacity ≥ class ≥ len: no reallocation; only a longer length writes zeros.
            v.resize(len, T::zero());
            return v;
        }
        let mut v = Vec::with_capacity(class);
        v.resize(len, T::zero());
        v
    }

    /// A buffer of length `len` filled with zeros.
    pub fn take_zeroed(&mut self, len: usize) -> Vec<T> {
        let mut v = self.take(len);
        v.iter_mut().for_each(|x| *x = T::zero());
        v
    }

    /// Returns a buffer for reuse.
    pub fn give(&mut self, v: Vec<T>) {
        let class = class_for_capacity(v.capacity());
        if class == 0 {
            return;
        }
        if let Some((_, stack)) = self.buckets.iter_mut().find(|(c, _)| *c == class) {
            stack.push(v);
        } else {
            self.buckets.push((class, vec![v]));
        }
    }

    /// Number of buffers currently held.
    pub fn held(&self) -> usize {
        self.buckets.iter().map(|(_, s)| s.len()).sum()
    }

    /// Number of size classes the pool has seen.
    pub fn classes(&self) -> usize {
        self.buckets.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn classes_cover_every_length_with_at_most_an_eighth_to_spare() {
        for len in (1..5000).chain([65_536, 65_537, 1 << 20, (1 << 20) + 1, 3_000_017]) {
            let c = class_for_request(len);
            assert!(c >= len && c <= len + len / 8, "len {len}: class {c}");
            // A buffer allocated for the class serves it again, and no larger class.
            assert_eq!(class_for_capacity(c), c, "len {len}");
            assert!(class_for_request(c) == c, "len {len}");
        }
        assert_eq!(class_for_request(1024), 1024);
        assert_eq!(class_for_request(1025), 1152);
    }

    #[test]
    fn varying_lengths_reuse_a_few_buffers() {
        let mut pool = Pool::<f32>::new();
        // Lengths that vary from step to step, as the observed rows of a micro-batch do.
        for step in 0..200usize {
            let len = 50_000 + (step * 7919) % 9000;
            let a = pool.take(len);
            assert_eq!(a.len(), len);
            let b = pool.take_zeroed(len / 2);
            assert!(b.iter().all(|&x| x == 0.0));
            pool.give(a);
            pool.give(b);
        }
        assert!(pool.classes() <= 8, "{} classes", pool.classes());
        assert!(pool.held() <= 16, "{} buffers held", pool.held());
        // A foreign buffer of odd capacity serves the class below it.
        pool.give(Vec::with_capacity(70_001));
        let v = pool.take(class_for_capacity(70_001));
        assert!(v.capacity() >= 70_001 - 70_001 / 8);
    }
}
