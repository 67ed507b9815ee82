//! Mini-batches: a seeded shuffling [`BatchSampler`] over sequence indices and a [`Batch`] that
//! gathers those sequences into **time-major** buffers.
//!
//! Time-major (`T × B × D`) because the model's recurrences walk over `t`: step `t` of the whole
//! batch, [`Batch::obs_step`], is then one contiguous row-major `B × D` block — the batch-major
//! layout the belief kernels take — and no step needs a copy or an allocation.

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::dataset::Dataset;
use crate::error::{DataError, Result, invalid};

/// Seeded order of sequence indices, cut into batches; the last batch holds the remainder (any
/// size from 1 to `batch_size`), so every sequence is used once per epoch.
#[derive(Clone, Debug)]
pub struct BatchSampler {
    order: Vec<usize>,
    batch_size: usize,
    shuffle: bool,
    rng: ChaCha8Rng,
}

impl BatchSampler {
    /// A sampler over `n` sequences. With `shuffle`, each [`epoch`](Self::epoch) draws a new
    /// permutation from the stream fixed by `seed`; without, batches are in index order.
    ///
    /// # Errors
    /// [`DataError::Empty`] for `n == 0`, [`DataError::InvalidParam`] for `batch_size == 0`.
    pub fn new(n: usize, batch_size: usize, shuffle: bool, seed: u64) -> Result<Self> {
        if n == 0 {
            return Err(DataError::Empty {
                what: "dataset to batch (0 sequences)".into(),
            });
        }
        if batch_size == 0 {
            return Err(invalid("batch_size", "must be ≥ 1"));
        }
        Ok(Self {
            order: (0..n).collect(),
            batch_size,
            shuffle,
            rng: ChaCha8Rng::seed_from_u64(seed),
        })
    }

    /// Number of batches per epoch, `⌈n / batch_size⌉`.
    pub fn n_batches(&self) -> usize {
        self.order.len().div_ceil(self.batch_size)
    }

    /// The batches of the next epoch, each a slice of sequence indices.
    pub fn epoch(&mut self) -> std::slice::Chunks<'_, usize> {
        if self.shuffle {
            self.order.shuffle(&mut self.rng);
        }
        self.order.chunks(self.batch_size)
    }

    /// The current order of the sequence indices: each epoch shuffles the previous epoch's
    /// order, so together with [`rng_state`](Self::rng_state) it fixes every later epoch.
    pub fn order(&self) -> &[usize] {
        &self.order
    }

    /// The position of the shuffling stream, to continue it later with
    /// [`restore`](Self::restore).
    pub fn rng_state(&self) -> RngState {
        RngState::of(&self.rng)
    }

    /// Continues a sampler from a saved [`order`](Self::order) and
    /// [`rng_state`](Self::rng_state): the following epochs are those the saved sampler would
    /// have drawn.
    ///
    /// # Errors
    /// [`DataError::InvalidParam`] when `order` is not a permutation of this sampler's
    /// `0..n` (a state taken on another dataset).
    pub fn restore(&mut self, order: &[usize], rng: &RngState) -> Result<()> {
        let n = self.order.len();
        let mut seen = vec![false; n];
        if order.len() != n
            || !order
                .iter()
                .all(|&i| i < n && !std::mem::replace(&mut seen[i], true))
        {
            return Err(invalid(
                "order",
                format!(
                    "a saved order of {} indices is not a permutation of the {n} sequences",
                    order.len()
                ),
            ));
        }
        self.order.copy_from_slice(order);
        self.rng = rng.to_rng();
        Ok(())
    }
}

/// The exact position of a ChaCha8 stream (seed, stream, word position), serialisable, so a
/// sampler can be continued in another process with the same numbers.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct RngState {
    /// The 32-byte key.
    pub seed: [u8; 32],
    /// The stream (nonce).
    pub stream: u64,
    /// Words (32 bits) of the stream consumed so far.
    pub word_pos: u128,
}

impl RngState {
    pub(crate) fn of(rng: &ChaCha8Rng) -> Self {
        Self {
            seed: rng.get_seed(),
            stream: rng.get_stream(),
            word_pos: rng.get_word_pos(),
        }
    }

    pub(crate) fn to_rng(&self) -> ChaCha8Rng {
        let mut rng = ChaCha8Rng::from_seed(self.seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(self.word_pos);
        rng
    }
}

/// `B` sequences gathered from a [`Dataset`], time-major: element `(t, b, d)` of the
/// observations is at `(t * B + b) * D_obs + d`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Batch {
    b: usize,
    t: usize,
    d_obs: usize,
    d_act: usize,
    obs: Vec<f32>,
    act: Vec<f32>,
    targets: Vec<f32>,
}

impl Batch {
    /// Gathers the sequences `indices` of `data`.
    ///
    /// # Errors
    /// [`DataError::Empty`] for no indices, [`DataError::InvalidParam`] for an index out of range.
    pub fn gather(data: &Dataset, indices: &[usize]) -> Result<Self> {
        let mut b = Self::default();
        b.gather_into(data, indices)?;
        Ok(b)
    }

    /// Like [`gather`](Self::gather) into `self`, reusing its buffers (no allocation once they are
    /// large enough).
    pub fn gather_into(&mut self, data: &Dataset, indices: &[usize]) -> Result<()> {
        if indices.is_empty() {
            return Err(DataError::Empty {
                what: "batch (no indices)".into(),
            });
        }
        if let Some(&bad) = indices.iter().find(|&&i| i >= data.n_sequences()) {
            return Err(invalid(
                "indices",
                format!("sequence {bad} out of range (N = {})", data.n_sequences()),
            ));
        }
        let (b, t, d_obs, d_act) = (
            indices.len(),
            data.seq_len(),
            data.obs_dim(),
            data.act_dim(),
        );
        *self = Self {
            b,
            t,
            d_obs,
            d_act,
            obs: std::mem::take(&mut self.obs),
            act: std::mem::take(&mut self.act),
            targets: std::mem::take(&mut self.targets),
        };
        let transpose = |dst: &mut Vec<f32>, src: &[f32], d: usize| {
            dst.resize(t * b * d, 0.0);
            if d == 0 {
                return;
            }
            // Output-ordered, with an element loop: a row is a few floats, where a `memcpy` call
            // per row costs more than the copy (benches/data.rs, 2 busy shared cores: 0.93–1.07 ms with
            // `copy_from_slice` per row, 0.49–0.80 ms like this).
            for (step, out) in dst.chunks_exact_mut(b * d).enumerate() {
                for (o, &i) in out.chunks_exact_mut(d).zip(indices) {
                    let at = (i * t + step) * d;
                    for (x, &v) in o.iter_mut().zip(&src[at..at + d]) {
                        *x = v;
                    }
                }
            }
        };
        transpose(&mut self.obs, data.obs(), d_obs);
        transpose(&mut self.act, data.act(), d_act);
        transpose(&mut self.targets, data.targets(), d_obs);
        Ok(())
    }

    /// Batch size `B`.
    pub fn batch(&self) -> usize {
        self.b
    }

    /// Steps `T`.
    pub fn seq_len(&self) -> usize {
        self.t
    }

    /// Observation dimension.
    pub fn obs_dim(&self) -> usize {
        self.d_obs
    }

    /// Action dimension.
    pub fn act_dim(&self) -> usize {
        self.d_act
    }

    /// Observations, `T × B × D_obs`.
    pub fn obs(&self) -> &[f32] {
        &self.obs
    }

    /// Actions, `T × B × D_act`.
    pub fn act(&self) -> &[f32] {
        &self.act
    }

    /// Targets, `T × B × D_obs`.
    pub fn targets(&self) -> &[f32] {
        &self.targets
    }

    /// Observations of step `t`, `B × D_obs`. Panics if `t >= T`.
    pub fn obs_step(&self, t: usize) -> &[f32] {
        let n = self.b * self.d_obs;
        &self.obs[t * n..(t + 1) * n]
    }

    /// Actions of step `t`, `B × D_act`. Panics if `t >= T`.
    pub fn act_step(&self, t: usize) -> &[f32] {
        let n = self.b * self.d_act;
        &self.act[t * n..(t + 1) * n]
    }

    /// Targets of step `t`, `B × D_obs`. Panics if `t >= T`.
    pub fn target_step(&self, t: usize) -> &[f32] {
        let n = self.b * self.d_obs;
        &self.targets[t * n..(t + 1) * n]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::{Channel, Metadata};

    fn data(n: usize, t: usize) -> Dataset {
        // obs (i, s, d) = 100 i + 10 s + d, D_obs = 2, D_act = 1.
        let obs = (0..n)
            .flat_map(|i| {
                (0..t).flat_map(move |s| (0..2).map(move |d| (100 * i + 10 * s + d) as f32))
            })
            .collect();
        let act = (0..n * t).map(|k| -(k as f32)).collect();
        let targets = (0..n * t * 2).map(|k| k as f32 * 0.5).collect();
        let meta = Metadata::new(
            Channel::numbered("o", 2, ""),
            Channel::numbered("a", 1, ""),
            1.0,
            "t",
        );
        Dataset::new(n, t, obs, act, targets, meta).unwrap()
    }

    #[test]
    fn gather_is_a_transpose_of_the_dataset() {
        let d = data(5, 4);
        let idx = [3, 0, 4];
        let b = Batch::gather(&d, &idx).unwrap();
        for (j, &i) in idx.iter().enumerate() {
            for s in 0..4 {
                for c in 0..2 {
                    assert_eq!(b.obs_step(s)[j * 2 + c], d.sequence_obs(i)[s * 2 + c]);
                    assert_eq!(
                        b.target_step(s)[j * 2 + c],
                        d.sequence_targets(i)[s * 2 + c]
                    );
                }
                assert_eq!(b.act_step(s)[j], d.sequence_act(i)[s]);
            }
        }
        let mut again = Batch::gather(&d, &[1]).unwrap();
        again.gather_into(&d, &idx).unwrap();
        assert_eq!(again, b);
        assert!(Batch::gather(&d, &[]).is_err());
        assert!(Batch::gather(&d, &[5]).is_err());
    }

    #[test]
    fn sampler_covers_every_sequence_once_with_a_remainder_batch() {
        for (n, bs) in [(7, 3), (6, 3), (1, 4), (9, 8)] {
            let mut s = BatchSampler::new(n, bs, true, 11).unwrap();
            for _ in 0..3 {
                let batches: Vec<Vec<usize>> = s.epoch().map(<[usize]>::to_vec).collect();
                assert_eq!(batches.len(), n.div_ceil(bs));
                assert!(batches.iter().all(|b| !b.is_empty() && b.len() <= bs));
                let mut all: Vec<usize> = batches.concat();
                all.sort_unstable();
                assert_eq!(all, (0..n).collect::<Vec<_>>());
            }
        }
        // The last batch of 9 sequences by 8 holds exactly one, and gathering it works.
        let d = data(9, 2);
        let mut s = BatchSampler::new(9, 8, true, 0).unwrap();
        let last = s.epoch().last().unwrap().to_vec();
        assert_eq!(last.len(), 1);
        assert_eq!(Batch::gather(&d, &last).unwrap().batch(), 1);
    }

    #[test]
    fn sampler_is_reproducible_and_seed_dependent() {
        let run = |seed| {
            let mut s = BatchSampler::new(50, 7, true, seed).unwrap();
            (0..2)
                .flat_map(|_| s.epoch().flatten().copied().collect::<Vec<_>>())
                .collect::<Vec<_>>()
        };
        assert_eq!(run(5), run(5));
        assert_ne!(run(5), run(6));
        let mut plain = BatchSampler::new(5, 2, false, 0).unwrap();
        assert_eq!(
            plain.epoch().flatten().copied().collect::<Vec<_>>(),
            [0, 1, 2, 3, 4]
        );
        assert!(BatchSampler::new(0, 2, true, 0).is_err());
        assert!(BatchSampler::new(3, 0, true, 0).is_err());
    }

    #[test]
    fn a_restored_sampler_continues_the_same_epochs() {
        let mut a = BatchSampler::new(23, 4, true, 9).unwrap();
        let _ = a.epoch().count();
        let (order, rng) = (a.order().to_vec(), a.rng_state());
        // Through JSON, as a training state travels.
        let rng: RngState = serde_json::from_str(&serde_json::to_string(&rng).unwrap()).unwrap();
        let mut b = BatchSampler::new(23, 4, true, 0).unwrap();
        b.restore(&order, &rng).unwrap();
        for _ in 0..3 {
            let ea: Vec<usize> = a.epoch().flatten().copied().collect();
            let eb: Vec<usize> = b.epoch().flatten().copied().collect();
            assert_eq!(ea, eb);
        }
        assert!(b.restore(&order[1..], &rng).is_err());
        let mut dup = order.clone();
        dup[0] = dup[1];
        assert!(b.restore(&dup, &rng).is_err());
        let mut out = order.clone();
        out[0] = 23;
        assert!(b.restore(&out, &rng).is_err());
    }
}
