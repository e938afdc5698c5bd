//! Synthetic data generation throughput: frames per second (camera image + LiDAR scan + files)
//! at 496x144, all cores: the plain streets with full scans, and the pretraining set's kind
//! (randomised appearance, scans cropped to the camera's view).

// criterion's `criterion_group!` and `criterion_main!` generate public functions without docs.
#![allow(missing_docs)]

use criterion::{criterion_group, criterion_main, Criterion, Throughput};

use commonrep_data::synth::{generate, Appearance, SynthConfig};

const FRAMES: usize = 20;

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("synth");
    group.sample_size(10);
    group.throughput(Throughput::Elements(FRAMES as u64));
    let plain = SynthConfig {
        frames: FRAMES,
        seed: 1,
        ..SynthConfig::default()
    };
    let pretraining = SynthConfig {
        appearance: Appearance::Randomised,
        crop_scans: true,
        ..plain.clone()
    };
    for (name, config) in [
        ("plain_full_scans", plain),
        ("randomised_cropped", pretraining),
    ] {
        group.bench_function(format!("{FRAMES}_frames_496x144_{name}"), |b| {
            b.iter_with_setup(
                || tempfile::tempdir().expect("temp dir"),
                |dir| generate(&dir.path().join("s"), &config).expect("generates"),
            )
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
