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
fn the_backbones_upsampling_is_burns_bilinear_interpolation() {
    use burn::tensor::module::interpolate;
    use burn::tensor::ops::{InterpolateMode, InterpolateOptions};
    use commonrep_model::backbone::upsample2x_bilinear;
    let device = Device::flex();
    for [n, c, h, w] in [[2, 3, 5, 7], [1, 2, 1, 4], [1, 1, 6, 1], [2, 4, 8, 16]] {
        let values: Vec<f32> = (0..n * c * h * w)
            .map(|i| ((i * 37) % 101) as f32 / 50.0 - 1.0)
            .collect();
        let x = Tensor::<4>::from_data(TensorData::new(values, [n, c, h, w]), &device);
        let ours = upsample2x_bilinear(x.clone());
        let burns = interpolate(
            x,
            InterpolateOptions::new(InterpolateMode::Bilinear)
                .with_align_corners(false)
                .with_output_size([2 * h, 2 * w]),
        );
        assert_eq!(ours.dims(), [n, c, 2 * h, 2 * w]);
        let d = max_difference(
            &ours.try_into_vec_as::<f32>().unwrap(),
            &burns.try_into_vec_as::<f32>().unwrap(),
        );
        assert!(d < 1e-6, "{:?}: {d}", [n, c, h, w]);
    }
}

#[test]
fn the_backbones_upsampling_has_the_same_gradient_on_every_backend() {
    // Burn's bilinear `interpolate` has no backward pass on ndarray and wgpu; this one is made
    // of operations that every backend differentiates. Its gradient is fixed by its weights
    // (3/4 and 1/4, borders repeated), here checked against a hand sum on flex too.
    use commonrep_model::backbone::upsample2x_bilinear;
    use commonrep_train::Backend;
    let (h, w) = (3, 4);
    let gradient = |backend: Backend| {
        let device = backend.device().autodiff();
        let values: Vec<f32> = (0..h * w).map(|i| i as f32).collect();
        let x =
            Tensor::<4>::from_data(TensorData::new(values, [1, 1, h, w]), &device).require_grad();
        let r: Vec<f32> = (0..4 * h * w).map(|i| (i % 5) as f32 - 2.0).collect();
        let r = Tensor::<4>::from_data(TensorData::new(r, [1, 1, 2 * h, 2 * w]), &device);
        let grads = (upsample2x_bilinear(x.clone()) * r).sum().backward();
        x.grad(&grads).unwrap().try_into_vec_as::<f32>().unwrap()
    };
    // By hand: output (2i + a, 2j + b) takes input row i + (a ? 1 : -1) and column likewise at
    // a quarter, clamped to the border.
    let weight = |o: usize, len: usize, i: usize| -> f32 {
        let (near, far) = (
            o / 2,
            if o % 2 == 1 {
                (o / 2 + 1).min(len - 1)
            } else {
                (o / 2).saturating_sub(1)
            },
        );
        0.75 * f32::from(u8::from(near == i)) + 0.25 * f32::from(u8::from(far == i))
    };
    let mut by_hand = vec![0.0f32; h * w];
    for (k, g) in by_hand.iter_mut().enumerate() {
        let (i, j) = (k / w, k % w);
        for oy in 0..2 * h {
            for ox in 0..2 * w {
                let r = ((oy * 2 * w + ox) % 5) as f32 - 2.0;
                *g += r * weight(oy, h, i) * weight(ox, w, j);
            }
        }
    }
    for backend in [Backend::Flex, Backend::Ndarray, Backend::Wgpu] {
        let d = max_difference(&gradient(backend), &by_hand);
        assert!(d < 1e-5, "{backend}: {d}");
    }
}

#[test]
fn the_backbone_trains_on_flex_ndarray_and_wgpu_alike() {
    // One training step from the same weights on the same batch: the loss before it agrees to
    // float rounding, the loss after it closely. (The whole network's input gradient differs
    // by about 1 % (relative L2) between flex and ndarray at 64x128, while every operation
    // alone agrees to 1e-5 and the encoder's agrees to 1e-5 up to its 12th block: rounding
    // carried through 13 batch-normalised blocks in training mode, or ReLU6 kinks taken on
    // either side; not pinned down further.)
    use commonrep_train::bench::random_batch;
    use commonrep_train::training::optimizer;
    use commonrep_train::Backend;
    let config = backbone_config("").unwrap();
    let init = Backend::Flex.device();
    init.seed(7);
    let bytes = Network::init(&config.model, &init).to_bytes().unwrap();
    let batch = random_batch(&config);
    let size = config.train_size();
    let losses = |backend: Backend| -> [f32; 2] {
        let device = backend.device().autodiff();
        let mut net = Network::init(&config.model, &device)
            .load_bytes(bytes.clone())
            .unwrap();
        let mut optim = optimizer(&config);
        let mut out = [0.0; 2];
        for loss in &mut out {
            let (next, terms) = net
                .step(&batch, size, config.loss, 1e-3, 0.1, &mut optim, &device)
                .unwrap();
            net = next;
            *loss = terms.total;
        }
        out
    };
    let flex = losses(Backend::Flex);
    assert!(flex.iter().all(|l| l.is_finite()) && flex[1] != flex[0]);
    for backend in [Backend::Ndarray, Backend::Wgpu] {
        let other = losses(backend);
        assert!(
            (other[0] - flex[0]).abs() < 1e-4,
            "{backend}: {other:?} against flex {flex:?}"
        );
        assert!(
            (other[1] - flex[1]).abs() < 1e-2 * flex[1].abs(),
            "{backend}: {other:?} against flex {flex:?}"
        );
    }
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

#[test]
fn colour_is_refused_where_no_network_takes_it_with_its_key() {
    let colour = |model: &str| {
        let text = backbone_config("").unwrap();
        let mut config = text.clone();
        config.data.colour = true;
        match model {
            "plain" => config.model.image_backbone = None,
            "gated" => config.model.image_cr = commonrep_train::config::ImageCr::CannyGated,
            _ => {}
        }
        config.validate()
    };
    assert!(colour("backbone").is_ok());
    for model in ["plain", "gated"] {
        let message = colour(model).unwrap_err().to_string();
        assert!(message.contains("`data.colour`"), "{model}: {message}");
    }
}

#[test]
fn three_equal_colour_planes_give_the_grey_images_cr_and_colour_changes_it() {
    let config = backbone_config("").unwrap();
    let device = Device::flex();
    device.seed(5);
    let net = Network::init(&config.model, &device);
    let (image, _) = net.generators();
    let (h, w) = (32, 64);
    let grey: Vec<f32> = (0..h * w)
        .map(|i| ((i * 37) % 101) as f32 / 100.0)
        .collect();
    let cr_of = |planes: Vec<f32>| {
        let c = planes.len() / (h * w);
        let input = Tensor::<4>::from_data(TensorData::new(planes, [1, c, h, w]), &device);
        image
            .forward(input)
            .into_data()
            .try_to_vec::<f32>()
            .unwrap()
    };
    let of_grey = cr_of(grey.clone());
    let of_equal = cr_of([grey.clone(), grey.clone(), grey.clone()].concat());
    let worst = max_difference(&of_grey, &of_equal);
    assert!(worst < 1e-6, "off by {worst}");
    let tinted: Vec<f32> = [
        grey.clone(),
        grey.iter().map(|v| 1.0 - v).collect(),
        grey.clone(),
    ]
    .concat();
    let of_tinted = cr_of(tinted);
    assert!(max_difference(&of_grey, &of_tinted) > 1e-3);
}

#[test]
fn a_colour_run_prepares_trains_evaluates_and_infers_in_colour() {
    use crate::helpers::{assert_ok, report_cli, tiny_config, train_cli};
    use commonrep_data::image_io::rgb_to_gray;
    use commonrep_data::ImageF32;
    use commonrep_train::inference::Run;
    use commonrep_train::Backend;
    let dir = tempfile::tempdir().unwrap();
    let config = tiny_config(dir.path(), "common_edges", 2);
    let mut text = std::fs::read_to_string(&config).unwrap();
    text += "\n[model.image_backbone]\nkind = \"mobilenet_v2\"\n";
    let text = text.replacen("[data]\n", "[data]\ncolour = true\n", 1);
    std::fs::write(&config, &text).unwrap();

    // Prepared frames carry the fitted colour image, and their grey image is made from it.
    let parsed = TrainConfig::load(&config, &[]).unwrap();
    let source = parsed.data.train_splits()[0].source.clone();
    let seq = commonrep_train::data::open_source(&source).unwrap();
    let frames = commonrep_train::data::prepare(
        &seq,
        &parsed.data,
        &source,
        commonrep_data::FrameRange {
            start: 0,
            end: Some(2),
        },
    )
    .unwrap();
    for f in &frames {
        let planes = f.colour.as_ref().expect("colour planes");
        let rgb = image::RgbImage::from_fn(64, 32, |x, y| {
            let i = (y * 64 + x) as usize;
            image::Rgb(std::array::from_fn(|c| {
                (planes[c].data[i] * 255.0).round() as u8
            }))
        });
        assert_eq!(ImageF32::from_gray8(&rgb_to_gray(&rgb)), f.image);
        assert!(
            planes[0].data != planes[2].data,
            "a synthetic street has colour"
        );
    }

    let run = dir.path().join("colour");
    assert_ok(&train_cli(&config, &run, &[]));
    assert_ok(&report_cli(
        "eval",
        &run,
        &dir.path().join("eval"),
        &["--pairs", "2"],
    ));
    let localised = dir.path().join("localize");
    let args = ["--frames", "1", "--iterations", "1", "--map-radius", "1"];
    assert_ok(&report_cli("localize", &run, &localised, &args));
    assert!(localised.join("report.json").is_file());
    let opened = Run::open(&run, Backend::Flex).unwrap();
    assert!(opened.takes_colour());
    let cr = opened.generate(frames[0].camera_input(), true).unwrap();
    assert_eq!((cr.width, cr.height), (64, 32));
    let message = opened
        .generate(&frames[0].image, true)
        .unwrap_err()
        .to_string();
    assert!(message.contains("three colour planes"), "{message}");
    // A camera image of another size is fitted in colour as training prepares it.
    let camera = image::RgbImage::from_fn(128, 64, |x, y| {
        image::Rgb([(2 * x) as u8, (4 * y) as u8, 90])
    });
    let of_camera = opened.image_cr(&camera).unwrap();
    assert_eq!((of_camera.width, of_camera.height), (64, 32));
}
