//! The quickstart network's convolutions one by one (issue 13: where a training step's time
//! goes), on flex: the forward pass alone, and the forward pass with both gradients (input and
//! weight), at the layer shapes of `configs/quickstart.toml` (batch 8, 160x80, channels
//! [16, 32, 64, 128] with U-Net skips). PyTorch's figures for the same shapes are in
//! docs/performance.md.

// criterion's `criterion_group!` and `criterion_main!` generate public functions without docs.
#![allow(missing_docs)]

use burn::nn::conv::Conv2dConfig;
use burn::nn::PaddingConfig2d;
use burn::prelude::*;
use burn::tensor::Distribution;
use criterion::{criterion_group, criterion_main, Criterion};

/// (input channels, output channels, height, width) of each 3x3 convolution, encoder first.
const LAYERS: [(usize, usize, usize, usize); 8] = [
    (1, 16, 80, 160),
    (16, 32, 40, 80),
    (32, 64, 20, 40),
    (64, 128, 10, 20),
    (256, 64, 10, 20),
    (128, 32, 20, 40),
    (64, 16, 40, 80),
    (32, 16, 80, 160),
];
const BATCH: usize = 8;

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("conv_layer");
    group.sample_size(10);
    let device = Device::flex();
    let autodiff = device.clone().autodiff();
    for (ci, co, h, w) in LAYERS {
        let label = format!("{ci}to{co}_{w}x{h}");
        let conv = Conv2dConfig::new([ci, co], [3, 3])
            .with_padding(PaddingConfig2d::Same)
            .init(&device);
        let x = Tensor::<4>::random([BATCH, ci, h, w], Distribution::Default, &device);
        group.bench_function(format!("{label}_forward"), |b| {
            b.iter(|| conv.forward(x.clone()).into_data())
        });
        let conv = Conv2dConfig::new([ci, co], [3, 3])
            .with_padding(PaddingConfig2d::Same)
            .init(&autodiff);
        // The first layer's input is the image, which needs no gradient in training.
        let x = Tensor::<4>::random([BATCH, ci, h, w], Distribution::Default, &autodiff);
        let x = if ci > 1 { x.require_grad() } else { x };
        let r = Tensor::<4>::random([BATCH, co, h, w], Distribution::Default, &autodiff);
        group.bench_function(format!("{label}_forward_backward"), |b| {
            b.iter(|| {
                let grads = (conv.forward(x.clone()) * r.clone()).sum().backward();
                conv.weight.grad(&grads).map(|g| g.into_data())
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
