//! Backend parity: the same weights give the same CR on flex, ndarray and wgpu (wgpu runs on
//! Mesa's lavapipe software Vulkan driver on machines without a GPU).

use burn::prelude::*;

use commonrep_train::config::{Architecture, DepthCr, GeneratorConfig, ImageCr, ModelConfig};
use commonrep_train::{Backend, Network};

use crate::helpers::max_difference;

fn model(batch_norm: bool, skip: bool) -> ModelConfig {
    ModelConfig {
        architecture: Architecture::DoubleSiamese,
        image_cr: ImageCr::Network,
        depth_cr: DepthCr::Network,
        image_backbone: None,
        generator: GeneratorConfig {
            batch_norm,
            skip_connections: skip,
            transposed_convolution: skip,
            convolutions_per_level: if skip { 2 } else { 1 },
            instance_norm_levels: usize::from(skip),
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

/// One convolution of the parity test: channels in and out, kernel size, options, input size
/// (height, width).
struct ConvCase {
    channels: [usize; 2],
    kernel: [usize; 2],
    options: burn::tensor::ops::ConvOptions<2>,
    size: [usize; 2],
}

/// A convolution's output and its gradients on `backend`: `conv2d(x, w, b)`, and the gradients
/// of `sum(conv2d(x, w, b) * r)` for fixed `x`, `w`, `b` and `r` with respect to `x`, `w` and
/// `b`, differentiated by Burn's autodiff.
fn conv_output_and_gradients(backend: Backend, case: &ConvCase) -> [Vec<f32>; 4] {
    let device = backend.device().autodiff();
    let ([c_in, c_out], [kh, kw], [h, w]) = (case.channels, case.kernel, case.size);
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
    let groups = case.options.groups;
    let weight = Tensor::<4>::from_data(
        TensorData::new(
            values(c_out * c_in / groups * kh * kw, 17),
            [c_out, c_in / groups, kh, kw],
        ),
        &device,
    )
    .require_grad();
    let bias =
        Tensor::<1>::from_data(TensorData::new(values(c_out, 7), [c_out]), &device).require_grad();
    let y = burn::tensor::module::conv2d(
        x.clone(),
        weight.clone(),
        Some(bias.clone()),
        case.options.clone(),
    );
    let r = Tensor::<4>::from_data(
        TensorData::new(values(y.shape().num_elements(), 13), y.shape()),
        &device,
    );
    let output = y.clone().try_into_vec_as::<f32>().unwrap();
    let grads = (y * r).sum().backward();
    let gradient = |t: &Tensor<4>| t.grad(&grads).unwrap().try_into_vec_as::<f32>().unwrap();
    let bias_gradient = bias.grad(&grads).unwrap().try_into_vec_as::<f32>().unwrap();
    [output, gradient(&x), gradient(&weight), bias_gradient]
}

#[test]
fn flex_convolutions_and_their_gradients_match_ndarray() {
    use burn::tensor::ops::ConvOptions;
    // Every path of the patched flex convolutions (vendor/burn-flex/PATCH.md) with the kernel
    // this CPU runs (`flex_convolutions_match_ndarray_on_every_kernel` runs it on the others): the
    // direct multiply-adds of few input channels, the stacked panel of up to 32 channels, one
    // product per tap beyond, asymmetric and even-kernel padding, and the cases left to
    // burn-flex and Burn's defaults (stride, dilation, groups, padding of a kernel's size or
    // more; their weight gradients of at most 64 weights per output channel on the direct
    // weight gradient).
    let same = ConvOptions::new([1, 1], [1, 1], [1, 1], 1);
    const SMALL: [usize; 2] = [9, 11];
    let cases = [
        // A grid of many column tiles and blocks, and output rows past the last full tile of
        // rows (38 = 9 x 4 + 2 forward, 21 = 5 x 4 + 1 for the input gradient).
        ([21, 38], [3, 3], same.clone(), [37, 70]),
        ([3, 5], [3, 3], same.clone(), SMALL),
        ([40, 6], [3, 3], same.clone(), SMALL),
        ([6, 40], [3, 3], same.clone(), SMALL),
        (
            [12, 12],
            [3, 3],
            ConvOptions::new([1, 1], [0, 0], [1, 1], 1),
            SMALL,
        ),
        (
            [3, 5],
            [1, 1],
            ConvOptions::new([1, 1], [0, 0], [1, 1], 1),
            SMALL,
        ),
        (
            [5, 4],
            [2, 3],
            ConvOptions::new_with_padding([1, 1], [(0, 1), (1, 1)], [1, 1], 1),
            SMALL,
        ),
        (
            [3, 5],
            [3, 3],
            ConvOptions::new([1, 1], [2, 2], [2, 2], 1),
            SMALL,
        ),
        (
            [3, 5],
            [3, 3],
            ConvOptions::new([2, 2], [1, 1], [1, 1], 1),
            SMALL,
        ),
        (
            [3, 5],
            [3, 3],
            ConvOptions::new([1, 1], [3, 3], [1, 1], 1),
            SMALL,
        ),
        (
            [4, 6],
            [3, 3],
            ConvOptions::new([1, 1], [1, 1], [1, 1], 2),
            SMALL,
        ),
        // Depthwise (MobileNetV2), with rows of more than one 8-lane chunk of the direct
        // weight gradient: stride 1, and stride 2 with asymmetric padding.
        (
            [8, 8],
            [3, 3],
            ConvOptions::new([1, 1], [1, 1], [1, 1], 8),
            [19, 37],
        ),
        (
            [6, 6],
            [3, 3],
            ConvOptions::new_with_padding([2, 1], [(1, 0), (1, 1)], [1, 1], 6),
            [20, 23],
        ),
        // A 1x1 convolution over 600 channels (MobileNetV2 expands to 576).
        (
            [600, 5],
            [1, 1],
            ConvOptions::new([1, 1], [0, 0], [1, 1], 1),
            SMALL,
        ),
    ];
    for (channels, kernel, options, size) in cases {
        let case = ConvCase {
            channels,
            kernel,
            options,
            size,
        };
        assert_close_to_ndarray(
            &[
                "output",
                "input gradient",
                "weight gradient",
                "bias gradient",
            ],
            &conv_output_and_gradients(Backend::Flex, &case),
            &conv_output_and_gradients(Backend::Ndarray, &case),
            &format!(
                "{channels:?} channels, {kernel:?} kernel, {:?}",
                case.options
            ),
        );
    }
}

#[test]
fn flex_convolutions_match_ndarray_on_every_kernel() {
    // The patched burn-flex picks its convolution kernel once per process (AVX-512, AVX2 or
    // gemm, the widest the CPU has); `BURN_FLEX_CONV_KERNEL` narrows it, so the parity test runs
    // again in a child process per narrower kernel. A kernel the CPU lacks falls back to gemm.
    let exe = std::env::current_exe().expect("the test binary's path");
    for kernel in ["avx2", "gemm"] {
        let out = std::process::Command::new(&exe)
            .args([
                "--exact",
                "backends::flex_convolutions_and_their_gradients_match_ndarray",
                "--test-threads=1",
            ])
            .env("BURN_FLEX_CONV_KERNEL", kernel)
            .output()
            .expect("the test binary runs");
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success() && stdout.contains("1 passed"),
            "kernel {kernel}: {stdout}{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
}

/// Each of `flex`'s results (named by `names`) has `ndarray`'s length, is not all near zero, and
/// lies within 1e-5 of the largest magnitude of `ndarray`'s (at least 1).
fn assert_close_to_ndarray(names: &[&str], flex: &[Vec<f32>], ndarray: &[Vec<f32>], context: &str) {
    assert_eq!(flex.len(), names.len());
    for (what, (f, n)) in names.iter().zip(flex.iter().zip(ndarray)) {
        assert_eq!(f.len(), n.len(), "{what}, {context}");
        assert!(f.iter().any(|v| v.abs() > 1e-3), "{what}, {context}");
        let d = max_difference(f, n);
        let scale = n.iter().fold(1.0f32, |m, v| m.max(v.abs()));
        assert!(d <= 1e-5 * scale, "{what}, {context}: {d}");
    }
}

/// Batch normalisation in training mode on `backend`: the output, the batch's mean and
/// variance, the inference form's output with those statistics, and the gradients of
/// `sum(batch_norm_train(x) * r)` with respect to `x`, `gamma` and `beta`. The channels of `x`
/// sit at different offsets (up to 10 times their spread): a mean that is not subtracted
/// exactly would show.
/// Also returns its inputs `x`, `gamma`, `beta` and `r`.
fn batch_norm_train_and_gradients(
    backend: Backend,
    shape: [usize; 4],
) -> (Vec<Vec<f32>>, [Vec<f32>; 4]) {
    let device = backend.device().autodiff();
    let channels = shape[1];
    let plane = shape[2] * shape[3];
    let values = |n: usize, k: usize, offset: f32| -> Vec<f32> {
        (0..n)
            .map(|i| (((i * k) % 89) as f32 / 30.0) - 1.0 + offset)
            .collect()
    };
    let n = shape.iter().product();
    let x_values: Vec<f32> = values(n, 37, 0.5)
        .into_iter()
        .enumerate()
        .map(|(i, v)| v + 4.0 * ((i / plane) % channels) as f32)
        .collect();
    let inputs = [
        x_values,
        values(channels, 11, 1.5),
        values(channels, 5, 0.0),
        values(n, 13, 0.0),
    ];
    let x =
        Tensor::<4>::from_data(TensorData::new(inputs[0].clone(), shape), &device).require_grad();
    let gamma = Tensor::<1>::from_data(TensorData::new(inputs[1].clone(), [channels]), &device)
        .require_grad();
    let beta = Tensor::<1>::from_data(TensorData::new(inputs[2].clone(), [channels]), &device)
        .require_grad();
    let result =
        burn::tensor::module::batch_norm_train(x.clone(), gamma.clone(), beta.clone(), 1e-5);
    let inference = burn::tensor::module::batch_norm(
        x.clone().detach(),
        gamma.clone().detach(),
        beta.clone().detach(),
        result.mean.clone().detach(),
        result.variance.clone().detach(),
        1e-5,
    )
    .try_into_vec_as::<f32>()
    .unwrap();
    let r = Tensor::<4>::from_data(TensorData::new(inputs[3].clone(), shape), &device);
    let output = result.output.clone().try_into_vec_as::<f32>().unwrap();
    let mean = result.mean.try_into_vec_as::<f32>().unwrap();
    let variance = result.variance.try_into_vec_as::<f32>().unwrap();
    let grads = (result.output * r).sum().backward();
    let x_grad = x.grad(&grads).unwrap().try_into_vec_as::<f32>().unwrap();
    let gamma_grad = gamma
        .grad(&grads)
        .unwrap()
        .try_into_vec_as::<f32>()
        .unwrap();
    let beta_grad = beta.grad(&grads).unwrap().try_into_vec_as::<f32>().unwrap();
    (
        vec![
            output, mean, variance, inference, x_grad, gamma_grad, beta_grad,
        ],
        inputs,
    )
}

/// What [`batch_norm_train_and_gradients`] computes, in `f64` from the same `f32` inputs: an
/// independent reference for sums over thousands of values, where `f32` sums in any order drift
/// by more than the parity tolerance.
fn batch_norm_reference(shape: [usize; 4], inputs: &[Vec<f32>; 4]) -> Vec<Vec<f32>> {
    let [x, gamma, beta, r] = inputs;
    let [batch, channels, h, w] = shape;
    let plane = h * w;
    let count = (batch * plane) as f64;
    let index = |n: usize, c: usize, i: usize| (n * channels + c) * plane + i;
    let mut out = vec![
        vec![0.0f32; x.len()],
        vec![],
        vec![],
        vec![],
        vec![0.0f32; x.len()],
    ];
    let (mut gamma_grad, mut beta_grad) = (vec![], vec![]);
    for c in 0..channels {
        let each = || (0..batch).flat_map(move |n| (0..plane).map(move |i| index(n, c, i)));
        let mean = each().map(|k| x[k] as f64).sum::<f64>() / count;
        let variance = each().map(|k| (x[k] as f64 - mean).powi(2)).sum::<f64>() / count;
        let inv_std = 1.0 / (variance + 1e-5).sqrt();
        let normalised = |k: usize| (x[k] as f64 - mean) * inv_std;
        let dy_sum: f64 = each().map(|k| r[k] as f64).sum();
        let dy_normalised: f64 = each().map(|k| r[k] as f64 * normalised(k)).sum();
        let g = gamma[c] as f64;
        for k in each() {
            out[0][k] = (normalised(k) * g + beta[c] as f64) as f32;
            out[4][k] = (g
                * inv_std
                * (r[k] as f64 - dy_sum / count - normalised(k) * dy_normalised / count))
                as f32;
        }
        out[1].push(mean as f32);
        out[2].push(variance as f32);
        gamma_grad.push(dy_normalised as f32);
        beta_grad.push(dy_sum as f32);
    }
    out[3] = out[0].clone();
    out.push(gamma_grad);
    out.push(beta_grad);
    out
}

#[test]
fn flex_batch_norm_training_matches_ndarray() {
    // Batch normalisation and its gradients: ndarray takes them from Burn's default
    // composition, flex from the patch's fused loops (vendor/burn-flex/PATCH.md).
    const NAMES: [&str; 7] = [
        "output",
        "mean",
        "variance",
        "inference output",
        "input gradient",
        "gamma gradient",
        "beta gradient",
    ];
    for shape in [[2, 3, 4, 5], [3, 4, 8, 8], [1, 2, 1, 33]] {
        assert_close_to_ndarray(
            &NAMES,
            &batch_norm_train_and_gradients(Backend::Flex, shape).0,
            &batch_norm_train_and_gradients(Backend::Ndarray, shape).0,
            &format!("{shape:?}"),
        );
    }
    // Above the patch's parallel threshold, with planes of no multiple of its lanes: against
    // the f64 reference, and the same bits on one thread as on the pool's.
    let shape = [4, 6, 41, 47];
    let (flex, inputs) = batch_norm_train_and_gradients(Backend::Flex, shape);
    assert_close_to_ndarray(
        &NAMES,
        &flex,
        &batch_norm_reference(shape, &inputs),
        "f64 reference",
    );
    let on_one_thread = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("a thread pool")
        .install(|| batch_norm_train_and_gradients(Backend::Flex, shape).0);
    assert_eq!(flex, on_one_thread);
}

#[test]
fn flex_convolutions_do_not_depend_on_the_thread_count() {
    use burn::tensor::ops::ConvOptions;
    // Grids large enough for several blocks of the patched kernels, whose partial weight
    // gradients are summed: the same bits on one thread and on three, so that a run resumes
    // exactly on a machine with another core count; and a depthwise convolution of stride 2,
    // whose direct weight gradient runs over output channels in parallel.
    let same = ConvOptions::new([1, 1], [1, 1], [1, 1], 1);
    let depthwise = ConvOptions::new([2, 2], [1, 1], [1, 1], 32);
    for (channels, options) in [
        ([24, 40], same.clone()),
        ([40, 24], same),
        ([32, 32], depthwise),
    ] {
        let case = ConvCase {
            channels,
            kernel: [3, 3],
            options,
            size: [40, 48],
        };
        let on = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("a thread pool")
                .install(|| conv_output_and_gradients(Backend::Flex, &case))
        };
        assert_eq!(on(1), on(3), "{channels:?}");
    }
}

/// 2x2 max pooling's output, indices and input gradient on `backend`, for an input of distinct
/// values (ties may pick either index) of `size` (height, width).
fn max_pool_and_gradient(backend: Backend, size: [usize; 2], ceil_mode: bool) -> [Vec<f32>; 3] {
    let device = backend.device().autodiff();
    let [h, w] = size;
    let n = 2 * 3 * h * w;
    // A permutation of 0..n (n is not a multiple of 7919), so every value is distinct.
    let values: Vec<f32> = (0..n).map(|i| ((i * 7919) % n) as f32 / n as f32).collect();
    let x = Tensor::<4>::from_data(TensorData::new(values, [2, 3, h, w]), &device).require_grad();
    let options = burn::tensor::ops::MaxPoolOptions::new([2, 2])
        .with_stride([2, 2])
        .with_ceil_mode(ceil_mode);
    let (y, indices) = burn::tensor::module::max_pool2d_with_indices(x.clone(), options);
    let r_values: Vec<f32> = (0..y.shape().num_elements())
        .map(|i| (i % 5) as f32 - 2.0)
        .collect();
    let r = Tensor::<4>::from_data(TensorData::new(r_values, y.shape()), &device);
    let output = y.clone().try_into_vec_as::<f32>().unwrap();
    let indices = indices
        .into_data()
        .convert::<i64>()
        .try_to_vec::<i64>()
        .unwrap()
        .into_iter()
        .map(|i| i as f32)
        .collect();
    let grads = (y * r).sum().backward();
    let gradient = x.grad(&grads).unwrap().try_into_vec_as::<f32>().unwrap();
    [output, indices, gradient]
}

#[test]
fn flex_max_pooling_matches_ndarray() {
    // The patched 2x2 path (even and odd sizes: an odd last row or column is left out) and the
    // general kernel it falls back to (ceil mode with odd sizes keeps partial windows).
    for (size, ceil_mode) in [([8, 12], false), ([9, 11], false), ([9, 11], true)] {
        let flex = max_pool_and_gradient(Backend::Flex, size, ceil_mode);
        let ndarray = max_pool_and_gradient(Backend::Ndarray, size, ceil_mode);
        for (what, (f, n)) in ["output", "indices", "input gradient"]
            .iter()
            .zip(flex.iter().zip(&ndarray))
        {
            assert_eq!(f, n, "{what}, {size:?}, ceil mode {ceil_mode}");
        }
    }
}

/// A U-Net decoder's join: `x` upsampled 2x by nearest neighbour, concatenated with `skip` along
/// the channels, through a ReLU, weighted and summed, plus the sum of the skip's squares; the
/// output and the gradients of `x` and `skip`.
fn upsample_and_skip(
    backend: Backend,
    batch: usize,
    channels: usize,
    size: [usize; 2],
) -> [Vec<f32>; 3] {
    use burn::nn::interpolate::{Interpolate2dConfig, InterpolateMode};
    let device = backend.device().autodiff();
    let [h, w] = size;
    let ramp = |n: usize, k: usize| -> Vec<f32> {
        (0..n)
            .map(|i| ((i * k) % 1009) as f32 / 1009.0 - 0.5)
            .collect()
    };
    let x = Tensor::<4>::from_data(
        TensorData::new(ramp(batch * channels * h * w, 7), [batch, channels, h, w]),
        &device,
    )
    .require_grad();
    let skip_shape = [batch, channels + 1, 2 * h, 2 * w];
    let skip = Tensor::<4>::from_data(
        TensorData::new(ramp(skip_shape.iter().product(), 13), skip_shape),
        &device,
    )
    .require_grad();
    let nearest = Interpolate2dConfig::new()
        .with_scale_factor(Some([2.0, 2.0]))
        .with_mode(InterpolateMode::Nearest)
        .init();
    let joined = burn::tensor::activation::relu(Tensor::cat(
        vec![nearest.forward(x.clone()), skip.clone()],
        1,
    ));
    let r = Tensor::<4>::from_data(
        TensorData::new(ramp(joined.shape().num_elements(), 31), joined.shape()),
        &device,
    );
    let output = joined.clone().try_into_vec_as::<f32>().unwrap();
    // The skip is used twice, so its two gradients are summed.
    let grads = ((joined * r).sum() + (skip.clone() * skip.clone()).sum()).backward();
    [
        output,
        x.grad(&grads).unwrap().try_into_vec_as::<f32>().unwrap(),
        skip.grad(&grads).unwrap().try_into_vec_as::<f32>().unwrap(),
    ]
}

#[test]
fn flex_skip_concatenation_and_upsampling_match_ndarray() {
    // The patched concatenation (rows in parallel above burn-flex's threshold), the upsampling's
    // gradient read from the concatenation's gradient slice where it lies, ReLU and its gradient
    // in parallel, and the gradient sum in parallel from 256 K elements
    // (vendor/burn-flex/PATCH.md): the same copies and the same arithmetic on every element, so
    // the same bits. A small case runs on one thread, the large one in parallel.
    for (batch, channels, size) in [(2, 3, [5, 7]), (4, 16, [32, 40])] {
        let flex = upsample_and_skip(Backend::Flex, batch, channels, size);
        let ndarray = upsample_and_skip(Backend::Ndarray, batch, channels, size);
        for (what, (f, n)) in ["output", "gradient of x", "gradient of the skip"]
            .iter()
            .zip(flex.iter().zip(&ndarray))
        {
            assert_eq!(f, n, "{what}, batch {batch}, {channels} channels, {size:?}");
        }
    }
}

#[test]
fn backend_run_returns_the_result_and_passes_a_panic_on() {
    use rayon::prelude::*;
    // On flex the work runs on a thread of the pool while the others wait for work: nested
    // parallel work must still run (on every thread), and run completely.
    let sum = Backend::Flex.run(|| {
        assert!(rayon::current_thread_index().is_some(), "not on the pool");
        (0..100_000u64).into_par_iter().map(|i| i * i).sum::<u64>()
    });
    assert_eq!(sum, (0..100_000u64).map(|i| i * i).sum::<u64>());
    // Nested, as a training run that computes CRs would be.
    assert_eq!(Backend::Flex.run(|| Backend::Flex.run(|| 7)), 7);
    // Other backends run the work where they are called.
    assert_eq!(
        Backend::Wgpu.run(rayon::current_thread_index),
        rayon::current_thread_index()
    );
    // A panic reaches the caller, and the waiting threads stop (no hang).
    let caught = std::panic::catch_unwind(|| Backend::Flex.run(|| panic!("inside the work")));
    assert!(caught.is_err());
    assert_eq!(
        Backend::Flex.run(|| 1 + 1),
        2,
        "the pool works after a panic"
    );
}
