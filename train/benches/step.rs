//! Training-step and inference benchmarks of the quickstart and paper networks on flex, on
//! random inputs of each config's size.

// criterion's `criterion_group!` and `criterion_main!` generate public functions without docs.
#![allow(missing_docs)]

use std::path::Path;

use burn::prelude::*;
use criterion::{criterion_group, criterion_main, Criterion, Throughput};

use commonrep_train::bench::random_batch;
use commonrep_train::training::optimizer;
use commonrep_train::{Backend, Network, TrainConfig};

fn config(name: &str) -> TrainConfig {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../configs")
        .join(name);
    TrainConfig::load(&path, &[]).expect("config loads")
}

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("network");
    group.sample_size(10);
    for name in ["quickstart.toml", "double_siamese_paper.toml"] {
        let cfg = config(name);
        let (h, w) = (cfg.data.height as usize, cfg.data.width as usize);
        let label = format!(
            "{}_{}x{}_batch{}",
            name.trim_end_matches(".toml"),
            w,
            h,
            cfg.training.batch_size
        );
        let device = Backend::Flex.device().autodiff();
        device.seed(0);
        let mut net = Some(Network::init(&cfg.model, &device));
        let mut optim = optimizer(&cfg);
        let batch = random_batch(&cfg);
        let norm = cfg.loss;
        group.throughput(Throughput::Elements(cfg.training.batch_size as u64));
        group.bench_function(format!("train_step/{label}"), |b| {
            b.iter(|| {
                let (next, terms) = net
                    .take()
                    .expect("network")
                    .step(&batch, (h, w), norm, 1e-3, 1.0, &mut optim, &device)
                    .expect("a training step on random data");
                net = Some(next);
                terms.total
            })
        });
        let valid = net.as_ref().expect("network").valid();
        let inner = device.clone().without_autodiff();
        let x = Tensor::<4>::zeros([1, 1, h, w], &inner);
        group.throughput(Throughput::Elements(1));
        group.bench_function(format!("infer/{label}"), |b| {
            b.iter(|| valid.generators().0.forward(x.clone()).into_data())
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
