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

/// The gradient of a convolution's input on `backend`: `sum(conv2d(x, w) * r)` for fixed `x`,
/// `w` and `r`, differentiated by Burn's autodiff.
fn conv_input_gradient(
    backend: Backend,
    kernel: usize,
    options: burn::tensor::ops::ConvOptions<2>,
) -> Vec<f32> {
    let device = backend.device().autodiff();
    let (c_in, c_out, h, w) = (3, 5, 9, 11);
    let values = |n: usize, k: usize| -> Vec<f32> {
        (0..n)
            .map(|i| (((i * k) % 97) as f32 / 48.0) - 1.0)
            .collect()
    };
    let x = Tensor::<4>::from_data(
        TensorData::new(values(2 * c_in * h * w, 31), [2, c_in, h, w]),
        &device,
    )
    .require_grad();
    let weight = Tensor::<4>::from_data(
        TensorData::new(
            values(c_out * c_in * kernel * kernel, 17),
            [c_out, c_in, kernel, kernel],
        ),
        &device,
    );
    let y = burn::tensor::module::conv2d(x.clone(), weight, None, options);
    let r = Tensor::<4>::from_data(
        TensorData::new(values(y.shape().num_elements(), 13), y.shape()),
        &device,
    );
    let grads = (y * r).sum().backward();
    x.grad(&grads).unwrap().try_into_vec_as::<f32>().unwrap()
}

#[test]
fn flex_convolution_input_gradients_match_ndarray() {
    use burn::tensor::ops::ConvOptions;
    // The gradients that training takes through every convolution, on both CPU backends'
    // own convolution kernels (flex: direct transposed-convolution loops; ndarray: its own),
    // for the padding, dilation and stride cases a network can configure.
    for (kernel, options) in [
        (3, ConvOptions::new([1, 1], [1, 1], [1, 1], 1)),
        (3, ConvOptions::new([1, 1], [0, 0], [1, 1], 1)),
        (3, ConvOptions::new([1, 1], [2, 2], [2, 2], 1)),
        (1, ConvOptions::new([1, 1], [0, 0], [1, 1], 1)),
        (3, ConvOptions::new([2, 2], [1, 1], [1, 1], 1)),
        (3, ConvOptions::new([1, 1], [3, 3], [1, 1], 1)),
    ] {
        let flex = conv_input_gradient(Backend::Flex, kernel, options.clone());
        let ndarray = conv_input_gradient(Backend::Ndarray, kernel, options.clone());
        assert_eq!(flex.len(), ndarray.len());
        assert!(flex.iter().any(|v| v.abs() > 1e-3), "{options:?}");
        let d = max_difference(&flex, &ndarray);
        assert!(d < 1e-4, "{kernel}x{kernel} {options:?}: {d}");
    }
}
