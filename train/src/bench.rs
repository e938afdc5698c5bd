//! `commonrep bench`: training-step and inference throughput of a config's network on a
//! backend, on random inputs (the timing does not depend on content): training steps at the
//! size training uses (the crop when cropping), inference at the network size.

use std::time::Instant;

use burn::prelude::*;
use burn::tensor::Distribution;

use crate::backend::Backend;
use crate::config::TrainConfig;
use crate::data::{EdgeBatch, PairBatch};
use crate::error::Result;
use crate::inference::INFER_BATCH;
use crate::network::{Batch, Network};
use crate::training::optimizer;

/// What `commonrep bench` measures: throughput of one config's network on one backend.
#[derive(Debug, Clone)]
pub struct BenchResult {
    /// The backend measured.
    pub backend: Backend,
    /// Network input width, pixels (the inference size).
    pub width: u32,
    /// Network input height, pixels (the inference size).
    pub height: u32,
    /// The size of the training batches (the crop when cropping).
    pub train_width: usize,
    /// Their height, pixels.
    pub train_height: usize,
    /// The generator's channels per level (`model.channels`).
    pub channels: Vec<usize>,
    /// Samples per training step (`training.batch_size`).
    pub batch: usize,
    /// Training throughput over the timed steps, samples (pairs) per second.
    pub train_pairs_per_s: f64,
    /// Time of the image generator on one network-size image, without autodiff, milliseconds.
    pub infer_ms_per_image: f64,
    /// The same per image when [`INFER_BATCH`] images go through in one pass (as the
    /// evaluation computes its CRs), milliseconds.
    pub infer_batched_ms_per_image: f64,
}

impl BenchResult {
    /// The result as one JSON object, as `commonrep bench` prints it.
    pub fn to_json(&self) -> String {
        format!(
            "{{\"backend\": \"{}\", \"width\": {}, \"height\": {}, \"channels\": {:?}, \"batch\": {}, \"train_pairs_per_s\": {:.2}, \"infer_ms_per_image\": {:.3}, \"infer_batch\": {INFER_BATCH}, \"infer_batched_ms_per_image\": {:.3}, \"train_width\": {}, \"train_height\": {}}}",
            self.backend, self.width, self.height, self.channels, self.batch, self.train_pairs_per_s, self.infer_ms_per_image, self.infer_batched_ms_per_image, self.train_width, self.train_height
        )
    }
}

const WARMUP: usize = 2;

fn random(n: usize, seed: u64) -> Vec<f32> {
    let mut r = commonrep_data::sampler::SplitMix64::new(seed);
    (0..n).map(|_| r.next_f64() as f32).collect()
}

/// A random batch of the config's kind and size.
pub fn random_batch(config: &TrainConfig) -> Batch {
    let b = config.training.batch_size;
    let (h, w) = config.train_size();
    let n = b * h * w;
    if config.model.architecture == commonrep_model::Architecture::CommonEdges {
        Batch::Edges(EdgeBatch {
            image: random(n, 1),
            colour: if config.data.colour {
                random(3 * n, 6)
            } else {
                Vec::new()
            },
            depth: random(n, 2),
            edges: random(n, 3),
            // CRs made from a sensor's own edges are made with the batch on the CPU; the
            // benchmark times the networks.
            image_gate: Vec::new(),
            depth_cr: Vec::new(),
            size: b,
        })
    } else {
        Batch::Pairs(PairBatch {
            image_1: random(n, 1),
            image_2: random(n, 2),
            depth_1: random(n, 3),
            depth_2: random(n, 4),
            delta: random(b, 5),
            size: b,
        })
    }
}

/// Times `steps` training steps and as many image-generator inferences on random inputs, each
/// after two untimed warm-up runs.
pub fn bench(config: &TrainConfig, backend: Backend, steps: usize) -> Result<BenchResult> {
    backend.run(|| bench_on_this_thread(config, backend, steps))
}

fn bench_on_this_thread(
    config: &TrainConfig,
    backend: Backend,
    steps: usize,
) -> Result<BenchResult> {
    let device = backend.device().autodiff();
    device.seed(config.training.seed);
    let (h, w) = config.train_size();
    let norm = config.loss;
    let mut net = Network::init(&config.model, &device);
    let mut optim = optimizer(config);
    let batch = random_batch(config);
    let mut timed = 0.0;
    for i in 0..WARMUP + steps.max(1) {
        let t = Instant::now();
        let (next, terms) = net.step(
            &batch,
            (h, w),
            norm,
            config.optimizer.learning_rate,
            config.model.backbone_lr_factor(),
            &mut optim,
            &device,
        )?;
        net = next;
        // The loss read-back synchronises the device, so the time covers the whole step.
        let _ = terms.total;
        if i >= WARMUP {
            timed += t.elapsed().as_secs_f64();
        }
    }
    let train_pairs_per_s = (steps.max(1) * config.training.batch_size) as f64 / timed;
    let valid = net.valid();
    let inner = device.without_autodiff();
    let (image, _) = valid.generators();
    let (height, width) = (config.data.height as usize, config.data.width as usize);
    // A colour run's image network takes the three planes, as in evaluation.
    let planes = if config.data.colour { 3 } else { 1 };
    let ms_per_image = |images: usize| {
        let x = Tensor::<4>::random(
            [images, planes, height, width],
            Distribution::Uniform(0.0, 1.0),
            &inner,
        );
        let mut infer = 0.0;
        for i in 0..WARMUP + steps.max(1) {
            let t = Instant::now();
            let out = image.forward(x.clone());
            let _ = out.into_data();
            if i >= WARMUP {
                infer += t.elapsed().as_secs_f64();
            }
        }
        1000.0 * infer / (steps.max(1) * images) as f64
    };
    let infer_ms_per_image = ms_per_image(1);
    let infer_batched_ms_per_image = ms_per_image(INFER_BATCH);
    Ok(BenchResult {
        backend,
        width: config.data.width,
        height: config.data.height,
        train_width: w,
        train_height: h,
        channels: config.model.generator.channels.clone(),
        batch: config.training.batch_size,
        train_pairs_per_s,
        infer_ms_per_image,
        infer_batched_ms_per_image,
    })
}
