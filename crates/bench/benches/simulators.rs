//! Throughput of every built-in simulator: one trajectory of 1000 output steps (10 s at 100 Hz,
//! 10 000 internal steps).
//!
//! `cargo bench -p mts3-bench --features bench --bench simulators -- --warm-up-time 1 --measurement-time 2` for a quick run.

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use mts3_sim::{SIMULATORS, by_name};

fn simulators(c: &mut Criterion) {
    let mut group = c.benchmark_group("simulate_1x1000");
    group.throughput(Throughput::Elements(1000));
    for name in SIMULATORS {
        let sim = by_name(name).expect("built-in simulator");
        group.bench_with_input(BenchmarkId::from_parameter(name), &sim, |b, sim| {
            b.iter(|| sim.simulate(1, 1000, 7).expect("simulate"))
        });
    }
    group.finish();
}

criterion_group!(benches, simulators);
criterion_main!(benches);
