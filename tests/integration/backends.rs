//! Backend parity: the same weights give the same CR on flex, ndarray and wgpu (wgpu runs on
//! Mesa's lavapipe software Vulkan driver on machines without a GPU).

use burn::prelude::*;

use commonrep_train::config::{Architecture, GeneratorConfig, ModelConfig};
use commonrep_train::{Backend, Network};

fn model(batch_norm: bool, skip: bool) -> ModelConfig {
    ModelConfig {
        architecture: Architecture::DoubleSiamese,
        generator: GeneratorConfig {
            batch_norm,
            skip_connections: skip,
            transposed_convolution: skip,
            convolutions_per_level: if skip { 2 } else { 1 },
            ..GeneratorConfig::new(vec![4, 8, 16])
        },
    }
}

/// The image and depth CR of a fixed input on `backend`, with the weights in `bytes`.
fn crs(backend: Backend, config: &ModelConfig, bytes: &[u8]) -> (Vec<f32>, Vec<f32>) {
    let device = backend.device();
    let net = Network::init(config, &device)
        .load_bytes(bytes.to_vec())
        .unwrap()
        .valid();
    let (h, w) = (16, 24);
    let input: Vec<f32> = (0..h * w)
        .map(|i| ((i * 37) % 101) as f32 / 100.0)
        .collect();
    let x = Tensor::<4>::from_data(TensorData::new(input, [1, 1, h, w]), &device);
    let (image, depth) = net.generators();
    (
        image.forward(x.clone()).try_into_vec_as::<f32>().unwrap(),
        depth.forward(x).try_into_vec_as::<f32>().unwrap(),
    )
}

fn max_difference(a: &[f32], b: &[f32]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn flex_ndarray_and_wgpu_agree_on_the_same_weights() {
    for (bn, skip) in [(false, false), (true, true)] {
        let config = model(bn, skip);
        let device = Backend::Flex.device();
        device.seed(5);
        let bytes = Network::init(&config, &device).to_bytes().unwrap();
        let reference = crs(Backend::Flex, &config, &bytes);
        assert!(
            reference
                .0
                .iter()
                .any(|v| (v - reference.0[0]).abs() > 1e-6),
            "constant CR: a useless comparison"
        );
        for backend in [Backend::Ndarray, Backend::Wgpu] {
            let other = crs(backend, &config, &bytes);
            let d =
                max_difference(&reference.0, &other.0).max(max_difference(&reference.1, &other.1));
            assert!(
                d <= 1e-4,
                "{backend} differs from flex by {d} (batch norm {bn}, skips {skip})"
            );
        }
    }
}
