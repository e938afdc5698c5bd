//! The MobileNetV2 image backbone against PyTorch: the fixture `tests/fixtures/mobilenet_v2_head.pt`
//! holds the stem and first three inverted residuals (one without expansion, one of stride 2,
//! one residual) with random weights and batch-norm statistics in PyTorch's legacy
//! serialization, and `mobilenet_v2_head_features.f32` the features PyTorch 2.16 computed from
//! them in eval mode for the input of [`fixture_input`] (docs/results.md, "ImageNet features",
//! says how they were made); `mobilenet_v2_stem_wrong_shape.pt` its stem with one tensor of
//! another shape.

use std::path::{Path, PathBuf};

use burn::prelude::*;
use commonrep_model::MobileNetV2;
use commonrep_train::pretrained::load_mobilenet_v2;
use commonrep_train::{Network, TrainConfig};

use crate::helpers::max_difference;

const FIXTURE_BLOCKS: usize = 3;
const H: usize = 20;
const W: usize = 28;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

/// The fixture's input `[1, 3, 20, 28]`, as the script that made it computes it.
fn fixture_input() -> Vec<f32> {
    let mut x = Vec::with_capacity(3 * H * W);
    for c in 0..3 {
        for y in 0..H {
            for xx in 0..W {
                let (yf, xf) = (y as f64, xx as f64);
                x.push(match c {
                    0 => (0.3 * xf + 0.2 * yf).sin() as f32,
                    1 => (0.25 * yf - 0.1 * xf).cos() as f32,
                    _ => (((xx * 7 + y * 3) % 11) as f64 / 5.0 - 1.0) as f32,
                });
            }
        }
    }
    x
}

fn reference_features() -> Vec<f32> {
    std::fs::read(fixture("mobilenet_v2_head_features.f32"))
        .unwrap()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect()
}

#[test]
fn mobilenet_v2_features_match_pytorch_on_its_own_weights() {
    let device = Device::flex();
    let mut encoder = MobileNetV2::new(FIXTURE_BLOCKS, &device);
    load_mobilenet_v2(&mut encoder, &fixture("mobilenet_v2_head.pt")).unwrap();
    let encoder = encoder.valid();
    let input = Tensor::<4>::from_data(TensorData::new(fixture_input(), [1, 3, H, W]), &device);
    let ours: Vec<f32> = encoder
        .features(input)
        .into_iter()
        .flat_map(|t| t.into_data().try_to_vec::<f32>().unwrap())
        .collect();
    let reference = reference_features();
    // Stem 32x10x14, block 1 16x10x14, blocks 2 and 3 24x5x7.
    assert_eq!(ours.len(), 32 * 140 + 16 * 140 + 2 * 24 * 35);
    assert_eq!(ours.len(), reference.len());
    let scale = reference.iter().fold(0f32, |m, v| m.max(v.abs()));
    assert!(scale > 1.0, "the reference features are not trivial");
    let diff = max_difference(&ours, &reference);
    assert!(diff < 1e-4 * scale, "max difference {diff} (scale {scale})");
}

#[test]
fn a_file_without_every_layer_is_an_error_naming_it() {
    let device = Device::flex();
    let path = fixture("mobilenet_v2_head.pt");
    let mut encoder = MobileNetV2::new(FIXTURE_BLOCKS + 1, &device);
    let message = load_mobilenet_v2(&mut encoder, &path)
        .unwrap_err()
        .to_string();
    assert!(message.contains("mobilenet_v2_head.pt"), "{message}");
    assert!(message.contains("blocks.3"), "{message}");
}

#[test]
fn a_tensor_of_another_shape_is_an_error_naming_the_file_and_the_tensor() {
    // `mobilenet_v2_stem_wrong_shape.pt`: the stem of the fixture above (legacy serialization,
    // PyTorch 2.16) with its convolution's weight replaced by one of 5x5 taps.
    let device = Device::flex();
    let path = fixture("mobilenet_v2_stem_wrong_shape.pt");
    let mut encoder = MobileNetV2::new(0, &device);
    let message = load_mobilenet_v2(&mut encoder, &path)
        .unwrap_err()
        .to_string();
    assert!(
        message.contains("mobilenet_v2_stem_wrong_shape.pt"),
        "{message}"
    );
    assert!(message.contains("do not fit"), "{message}");
    assert!(message.contains("stem.conv"), "{message}");
}

#[test]
fn a_file_that_is_not_a_pytorch_state_dict_is_an_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let device = Device::flex();
    for (name, bytes) in [
        ("garbage.pt", &b"not a pickle at all, just text"[..]),
        ("empty.pt", &b""[..]),
    ] {
        let path = dir.path().join(name);
        std::fs::write(&path, bytes).unwrap();
        let mut encoder = MobileNetV2::new(FIXTURE_BLOCKS, &device);
        let message = load_mobilenet_v2(&mut encoder, &path)
            .unwrap_err()
            .to_string();
        assert!(message.contains(name), "{message}");
    }
    let missing = dir.path().join("absent.pt");
    let mut encoder = MobileNetV2::new(FIXTURE_BLOCKS, &device);
    let message = load_mobilenet_v2(&mut encoder, &missing)
        .unwrap_err()
        .to_string();
    assert!(message.contains("absent.pt"), "{message}");
}

fn backbone_config(extra: &str) -> commonrep_train::Result<TrainConfig> {
    let text = format!(
        r#"
[data]
width = 64
height = 32
train_frames = "0..4"
validation_frames = "4..6"
[data.source]
kind = "synthetic"
frames = 6
seed = 1
cache_dir = "unused"
[model]
architecture = "common_edges"
channels = [4, 8]
batch_norm = true
[model.image_backbone]
kind = "mobilenet_v2"
{extra}
[loss]
norm = "l1_mean"
[optimizer]
learning_rate = 0.01
[training]
batch_size = 2
steps = 2
validation_interval = 2
validation_batches = 1
checkpoint_interval = 2
seed = 3
output_dir = "unused"
"#
    );
    TrainConfig::from_toml_str(&text, &[])
}

#[test]
fn the_backbone_image_generator_keeps_the_input_size_and_the_depth_generator_its_levels() {
    let config = backbone_config("").unwrap();
    let device = Device::flex();
    let net = Network::init(&config.model, &device);
    let (image, depth) = net.generators();
    assert!(image.backbone().is_some());
    assert!(depth.backbone().is_none());
    let input = Tensor::<4>::ones([2, 1, 32, 64], &device) * 0.5;
    let cr = image.forward(input.clone());
    assert_eq!(cr.dims(), [2, 1, 32, 64]);
    let values = cr.into_data().try_to_vec::<f32>().unwrap();
    assert!(values.iter().all(|v| (0.0..=1.0).contains(v)));
    assert_eq!(depth.forward(input).dims(), [2, 1, 32, 64]);
    // Weights of a network without the backbone do not fit.
    let mut plain = config.model.clone();
    plain.image_backbone = None;
    assert!(!config.model.same_networks(&plain));
}

#[test]
fn backbone_weights_that_do_not_cover_the_encoder_stop_the_network_with_the_file_named() {
    let config = backbone_config("").unwrap();
    let net = Network::init(&config.model, &Device::flex());
    let message = net
        .with_image_encoder_weights(&fixture("mobilenet_v2_head.pt"))
        .unwrap_err()
        .to_string();
    assert!(message.contains("mobilenet_v2_head.pt"), "{message}");
}

#[test]
fn a_bad_backbone_learning_rate_factor_is_rejected_with_its_key() {
    let message = backbone_config("learning_rate_factor = 0.0")
        .unwrap_err()
        .to_string();
    assert!(
        message.contains("model.image_backbone.learning_rate_factor"),
        "{message}"
    );
}

#[test]
fn the_backbone_is_refused_on_ndarray_and_wgpu_before_training_starts() {
    // Neither has a backward pass of bilinear upsampling (both panic mid-step); the check
    // names the key before anything is prepared or written.
    let config = backbone_config("").unwrap();
    for (backend, name) in [
        (commonrep_train::Backend::Ndarray, "ndarray"),
        (commonrep_train::Backend::Wgpu, "wgpu"),
    ] {
        let message = backend.check_trains(&config.model).unwrap_err().to_string();
        assert!(message.contains("model.image_backbone"), "{message}");
        assert!(message.contains(name), "{message}");
    }
    commonrep_train::Backend::Flex
        .check_trains(&config.model)
        .unwrap();
    let mut plain = config.model.clone();
    plain.image_backbone = None;
    commonrep_train::Backend::Ndarray
        .check_trains(&plain)
        .unwrap();
}

/// The ImageNet weights of `make imagenet-weights`, when fetched: every layer of the image
/// generator's encoder is in the file with its shape. Skipped without them (CI does not fetch).
#[test]
fn the_imagenet_weights_cover_the_image_generators_encoder_when_fetched() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/imagenet/mobilenet_v2.pt");
    if !path.exists() {
        eprintln!("skipped: {} absent (make imagenet-weights)", path.display());
        return;
    }
    let config = backbone_config("").unwrap();
    let device = Device::flex();
    let fresh = Network::init(&config.model, &device);
    let before = fresh.to_bytes().unwrap();
    let loaded = fresh.with_image_encoder_weights(&path).unwrap();
    assert_ne!(loaded.to_bytes().unwrap(), before);
}
