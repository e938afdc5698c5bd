//! Synthetic data generation throughput: frames per second (camera image + LiDAR scan + files)
//! at 496x144, all cores.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};

use commonrep_data::synth::{generate, SynthConfig};

const FRAMES: usize = 20;

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("synth");
    group.sample_size(10);
    group.throughput(Throughput::Elements(FRAMES as u64));
    let config = SynthConfig {
        frames: FRAMES,
        seed: 1,
        ..SynthConfig::default()
    };
    group.bench_function(format!("{FRAMES}_frames_496x144"), |b| {
        b.iter_with_setup(
            || tempfile::tempdir().expect("temp dir"),
            |dir| generate(&dir.path().join("s"), &config).expect("generates"),
        )
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
