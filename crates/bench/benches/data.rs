//! Per-batch costs of the data path at the Schunk sizes (T = 450, H = 75, D_obs = D_act = 6).
//!
//! `cargo bench -p mts3-bench --features bench --bench data -- --warm-up-time 1 --measurement-time 2`

use criterion::{Criterion, criterion_group, criterion_main};
use mts3_data::{Batch, BatchSampler, Channel, Dataset, MaskSampler, Metadata, TrainMaskConfig};

fn schunk_sized(n: usize) -> Dataset {
    let (t, d) = (450, 6);
    let meta = Metadata::new(
        Channel::numbered("angle", d, "rad"),
        Channel::numbered("torque", d, "N m"),
        250.0,
        "bench",
    );
    let buf = |scale: f32| (0..n * t * d).map(|k| (k as f32 * scale).sin()).collect();
    Dataset::new(n, t, buf(0.01), buf(0.02), buf(0.03), meta).unwrap()
}

fn bench(c: &mut Criterion) {
    let data = schunk_sized(291);
    let mut sampler = BatchSampler::new(data.n_sequences(), 64, true, 0).unwrap();
    let idx: Vec<usize> = sampler.epoch().next().unwrap().to_vec();
    let mut batch = Batch::gather(&data, &idx).unwrap();
    c.bench_function("gather_into B=64 T=450 D=6+6", |b| {
        b.iter(|| batch.gather_into(&data, &idx).unwrap())
    });
    let mut masks = MaskSampler::new(TrainMaskConfig::paper(75).check().unwrap(), 0);
    let mut mask = masks.sample(64, 450, 0.75).unwrap();
    c.bench_function("mask sample_into B=64 T=450 H=75", |b| {
        b.iter(|| masks.sample_into(&mut mask, 0.75).unwrap())
    });
    c.bench_function("epoch of 291 sequences, batch 64", |b| {
        b.iter(|| sampler.epoch().map(<[usize]>::len).sum::<usize>())
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
