//! Unit tests of the networks and losses on the flex backend, small tensors.

use burn::prelude::*;

use crate::loss::distance;
use crate::*;

/// The backend's random generator is one per process, and tests run in parallel: every test
/// that draws from it (random inputs, initial weights) holds this lock, so that a seeded test
/// gets the same draws however the others are scheduled.
static RANDOM_DRAWS: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn random_draws() -> std::sync::MutexGuard<'static, ()> {
    RANDOM_DRAWS
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

fn device() -> Device {
    Device::flex()
}

fn tensor(values: Vec<f32>, shape: [usize; 4], device: &Device) -> Tensor<4> {
    Tensor::<4>::from_data(TensorData::new(values, shape), device)
}

/// Random values uniform in [0, hi).
fn uniform(shape: [usize; 4], hi: f64, device: &Device) -> Tensor<4> {
    Tensor::<4>::random(shape, burn::tensor::Distribution::Uniform(0.0, hi), device)
}

fn scalar(t: Tensor<1>) -> f32 {
    t.into_scalar::<f32>()
}

fn values(t: Tensor<4>) -> Vec<f32> {
    t.try_into_vec_as::<f32>().unwrap()
}

#[test]
fn shapes_for_every_level_count_and_option() {
    let _draws = random_draws();
    let dev = device();
    for levels in 1..=4 {
        let channels: Vec<usize> = (0..levels).map(|i| 4 << i).collect();
        for (bn, skip, transposed, convolutions) in [
            (false, false, false, 1),
            (true, false, false, 1),
            (false, true, false, 1),
            (false, false, true, 1),
            (true, true, true, 1),
            (true, true, false, 2),
        ] {
            let config = GeneratorConfig {
                batch_norm: bn,
                skip_connections: skip,
                transposed_convolution: transposed,
                convolutions_per_level: convolutions,
                ..GeneratorConfig::new(channels.clone())
            };
            let g = config.init(&dev);
            let m = config.size_multiple();
            let (h, w) = (2 * m, 3 * m);
            let input = uniform([2, 1, h, w], 1.0, &dev);
            let out = g.forward(input);
            assert_eq!(
                out.dims(),
                [2, 1, h, w],
                "levels {levels} bn {bn} skip {skip} transposed {transposed}"
            );
            let v = values(out);
            assert!(v.iter().all(|x| (0.0..=1.0).contains(x) && x.is_finite()));
        }
    }
}

#[test]
fn distance_norms_by_hand() {
    let dev = device();
    // Two samples of 2x2 pixels.
    let a = tensor(
        vec![0.0, 0.5, 1.0, 0.0, 1.0, 1.0, 1.0, 1.0],
        [2, 1, 2, 2],
        &dev,
    );
    let b = tensor(
        vec![0.0, 0.0, 0.0, 0.0, 0.5, 0.5, 0.5, 0.5],
        [2, 1, 2, 2],
        &dev,
    );
    let l1 = distance(a.clone(), b.clone(), Norm::L1Mean)
        .try_into_vec_as::<f32>()
        .unwrap();
    assert_eq!(l1, vec![0.375, 0.5]);
    let l1s = distance(a.clone(), b.clone(), Norm::L1Sum)
        .try_into_vec_as::<f32>()
        .unwrap();
    assert_eq!(l1s, vec![1.5, 2.0]);
    let l2 = distance(a, b, Norm::L2Mean)
        .try_into_vec_as::<f32>()
        .unwrap();
    assert_eq!(l2, vec![0.3125, 0.25]);
}

#[test]
fn double_siamese_loss_by_hand() {
    let dev = device();
    let px = |v: [f32; 2]| tensor(vec![v[0], v[0], v[1], v[1]], [2, 1, 1, 2], &dev);
    // Per sample (2 pixels, constant per sample): k11 = [0.2, 0.6], k12 = [0.4, 0.6],
    // k21 = [0.1, 0.6], k22 = [0.4, 0.9], delta = [0.3, 0.1].
    let (k11, k12, k21, k22) = (
        px([0.2, 0.6]),
        px([0.4, 0.6]),
        px([0.1, 0.6]),
        px([0.4, 0.9]),
    );
    let delta = Tensor::<1>::from_floats([0.3, 0.1], &dev);
    let l = double_siamese_loss(k11, k12, k21, k22, delta, Norm::L1Mean);
    let close = |a: f32, b: f32| (a - b).abs() < 1e-6;
    // ||k11-k21|| = [0.1, 0.0] -> 0.05; ||k12-k22|| = [0.0, 0.3] -> 0.15
    assert!(close(scalar(l.cross_1.clone()), 0.05));
    assert!(close(scalar(l.cross_2.clone()), 0.15));
    // | ||k11-k12|| - delta | = |[0.2, 0.0] - [0.3, 0.1]| = [0.1, 0.1] -> 0.1
    assert!(close(scalar(l.image_pair.clone()), 0.1));
    // | ||k21-k22|| - delta | = |[0.3, 0.3] - [0.3, 0.1]| = [0.0, 0.2] -> 0.1
    assert!(close(scalar(l.depth_pair.clone()), 0.1));
    assert!(close(scalar(l.total), 0.4));
}

#[test]
fn losses_are_zero_where_they_must_be() {
    let dev = device();
    let k = tensor(vec![0.3, 0.7, 0.1, 0.9], [1, 1, 2, 2], &dev);
    // Identical CRs everywhere and delta 0: every Double Siamese term is 0.
    let l = double_siamese_loss(
        k.clone(),
        k.clone(),
        k.clone(),
        k.clone(),
        Tensor::<1>::from_floats([0.0], &dev),
        Norm::L1Mean,
    );
    assert_eq!(scalar(l.total), 0.0);
    // Both CRs equal to the edge image: Common Edges loss 0.
    let e = common_edges_loss(k.clone(), k.clone(), k, Norm::L2Mean);
    assert_eq!(scalar(e.total), 0.0);
}

#[test]
fn common_edges_loss_by_hand() {
    let dev = device();
    let k1 = tensor(vec![1.0, 0.0, 0.0, 0.0], [1, 1, 2, 2], &dev);
    let k2 = tensor(vec![0.5, 0.5, 0.0, 0.0], [1, 1, 2, 2], &dev);
    let edges = tensor(vec![1.0, 1.0, 0.0, 0.0], [1, 1, 2, 2], &dev);
    let l = common_edges_loss(k1, k2, edges, Norm::L1Mean);
    assert!((scalar(l.cross) - 0.25).abs() < 1e-6);
    assert!((scalar(l.image_edge) - 0.25).abs() < 1e-6);
    assert!((scalar(l.depth_edge) - 0.25).abs() < 1e-6);
    assert!((scalar(l.total) - 0.75).abs() < 1e-6);
}

/// An 8x8 map of `edge`'s values with pixel `at` set to `value`.
fn one_pixel_changed(edge: &[f32], at: usize, value: f32, dev: &Device) -> Tensor<4> {
    let mut p = edge.to_vec();
    p[at] = value;
    tensor(p, [1, 1, 8, 8], dev)
}

#[test]
fn dice_loss_by_hand_weighs_false_and_missed_edges_alike() {
    let dev = device();
    // Overlap 2 * 0.8 + 1 = 2.6 over sizes (0.64 + 0.01 + 0.09 + 0.25) + 1 + 1 = 2.99.
    let pred = tensor(vec![0.8, 0.1, 0.3, 0.5], [1, 1, 2, 2], &dev);
    let target = tensor(vec![1.0, 0.0, 0.0, 0.0], [1, 1, 2, 2], &dev);
    let got = scalar(dice_loss(pred, target.clone()));
    assert!((got - (1.0 - 2.6 / 2.99)).abs() < 1e-6, "{got}");
    // Against 8 edge pixels of 64, one false edge costs about what one missed edge costs; the
    // balanced BCE weighs the missed pixel (1 - b) / b = 7 times the false one at b = 1/8.
    let n = 64;
    let edge: Vec<f32> = (0..n).map(|i| if i < 8 { 1.0 } else { 0.0 }).collect();
    let with = |at: usize, value: f32| one_pixel_changed(&edge, at, value, &dev);
    let target = tensor(edge.clone(), [1, 1, 8, 8], &dev);
    let missed = scalar(dice_loss(with(0, 0.0), target.clone()));
    let false_edge = scalar(dice_loss(with(20, 1.0), target.clone()));
    assert!(missed > 0.0 && false_edge > 0.0);
    assert!(
        (missed - false_edge).abs() < 0.01,
        "{missed} vs {false_edge}"
    );
    let clamp = |v: f32| v.clamp(0.01, 0.99);
    let soft = |flip: usize, value: f32| {
        let mut p: Vec<f32> = edge.iter().map(|&v| clamp(v)).collect();
        p[flip] = clamp(value);
        tensor(p, [1, 1, 8, 8], &dev)
    };
    let bce_missed = scalar(balanced_bce(soft(0, 0.0), target.clone()));
    let bce_false = scalar(balanced_bce(soft(20, 1.0), target.clone()));
    assert!(bce_missed > 5.0 * bce_false, "{bce_missed} vs {bce_false}");
    // A perfect prediction costs 0, an empty one on an empty target too; it stays in [0, 1].
    assert!(scalar(dice_loss(target.clone(), target.clone())).abs() < 1e-6);
    let empty = tensor(vec![0.0; n], [1, 1, 8, 8], &dev);
    assert!(scalar(dice_loss(empty.clone(), empty.clone())).abs() < 1e-6);
    let l = scalar(dice_loss(empty, target.clone()));
    assert!((0.0..=1.0).contains(&l), "{l}");
    // Dice + BCE is the sum of the two terms.
    let k = with(20, 1.0);
    let l = common_edges_loss_with(
        k.clone(),
        k.clone(),
        target.clone(),
        Norm::L1Mean,
        EdgeLoss::DiceBce,
        0.0,
        CrossDirection::Mutual,
    );
    let sum = scalar(dice_loss(k.clone(), target.clone())) + scalar(balanced_bce(k, target));
    assert!((scalar(l.image_edge) - sum).abs() < 1e-5);
}

#[test]
fn tversky_loss_by_hand_charges_false_edges_more_than_missed_ones() {
    let dev = device();
    // tp = 0.8, fp = 0.1 + 0.3 + 0.5 = 0.9, fn = 0.2: 1 - 1.8 / (0.8 + 0.63 + 0.06 + 1).
    let pred = tensor(vec![0.8, 0.1, 0.3, 0.5], [1, 1, 2, 2], &dev);
    let target = tensor(vec![1.0, 0.0, 0.0, 0.0], [1, 1, 2, 2], &dev);
    let a = TVERSKY_FALSE_EDGE_WEIGHT;
    let expected = 1.0 - 1.8 / (0.8 + a * 0.9 + (1.0 - a) * 0.2 + 1.0);
    let got = scalar(tversky_loss(pred, target));
    assert!((got - expected).abs() < 1e-6, "{got} vs {expected}");
    // One false edge pixel costs more than one missed one, against 8 edge pixels of 64.
    let edge: Vec<f32> = (0..64).map(|i| if i < 8 { 1.0 } else { 0.0 }).collect();
    let with = |at: usize, value: f32| one_pixel_changed(&edge, at, value, &dev);
    let target = tensor(edge.clone(), [1, 1, 8, 8], &dev);
    let missed = scalar(tversky_loss(with(0, 0.0), target.clone()));
    let false_edge = scalar(tversky_loss(with(20, 1.0), target.clone()));
    assert!(false_edge > 1.5 * missed, "{false_edge} vs {missed}");
    assert!(scalar(tversky_loss(target.clone(), target.clone())).abs() < 1e-6);
    let empty = tensor(vec![0.0; 64], [1, 1, 8, 8], &dev);
    assert!(scalar(tversky_loss(empty.clone(), empty)).abs() < 1e-6);
}

#[test]
fn balanced_bce_by_hand() {
    let dev = device();
    // One edge pixel of four (share 0.25): it weighs 0.5 / 0.25 = 2, the others 0.5 / 0.75.
    let pred = tensor(vec![0.8, 0.1, 0.3, 0.5], [1, 1, 2, 2], &dev);
    let target = tensor(vec![1.0, 0.0, 0.0, 0.0], [1, 1, 2, 2], &dev);
    let expected =
        -(2.0 * 0.8f32.ln() + (0.5 / 0.75) * (0.9f32.ln() + 0.7f32.ln() + 0.5f32.ln())) / 4.0;
    let got = scalar(balanced_bce(pred.clone(), target.clone()));
    assert!((got - expected).abs() < 1e-5, "{got} vs {expected}");
    // The two classes carry equal total weight: a constant 0.5 output costs ln 2 whatever the
    // edge share, where plain BCE would reward predicting "no edge".
    for share in [1usize, 2, 3] {
        let t: Vec<f32> = (0..4).map(|i| if i < share { 1.0 } else { 0.0 }).collect();
        let half = tensor(vec![0.5; 4], [1, 1, 2, 2], &dev);
        let l = scalar(balanced_bce(half, tensor(t, [1, 1, 2, 2], &dev)));
        assert!((l - std::f32::consts::LN_2).abs() < 1e-5, "{l}");
    }
    // Saturated outputs stay finite; an empty target is bounded by the class-share floor.
    let saturated = tensor(vec![1.0, 0.0, 0.0, 1.0], [1, 1, 2, 2], &dev);
    assert!(scalar(balanced_bce(saturated.clone(), target)).is_finite());
    let empty = tensor(vec![0.0; 4], [1, 1, 2, 2], &dev);
    assert!(scalar(balanced_bce(saturated, empty)).is_finite());
    // The weighted cross term: weight 0 leaves only the edge terms.
    let k = tensor(vec![0.7, 0.2, 0.2, 0.2], [1, 1, 2, 2], &dev);
    let e = tensor(vec![1.0, 0.0, 0.0, 0.0], [1, 1, 2, 2], &dev);
    let l = common_edges_loss_with(
        pred,
        k,
        e,
        Norm::L1Mean,
        EdgeLoss::BalancedBce,
        0.0,
        CrossDirection::Mutual,
    );
    assert!((scalar(l.total) - scalar(l.image_edge) - scalar(l.depth_edge)).abs() < 1e-6);
    assert!(scalar(l.cross) > 0.0);
}

#[test]
fn a_second_convolution_per_level_adds_one_same_width_layer_per_block() {
    let _draws = random_draws();
    let dev = device();
    let channels = vec![4, 8, 16];
    let one = GeneratorConfig {
        batch_norm: true,
        ..GeneratorConfig::new(channels.clone())
    };
    let two = GeneratorConfig {
        convolutions_per_level: 2,
        ..one.clone()
    };
    // Per extra layer of width c: a 3x3 c->c convolution with bias, and batch norm's gamma,
    // beta and running mean and variance (Burn counts all four). Encoder blocks end at
    // c = channels[i]; decoder block j ends at channels[j - 1] (channels[0] for the last).
    let extra = |c: usize| 9 * c * c + c + 4 * c;
    let encoder: usize = channels.iter().map(|&c| extra(c)).sum();
    let decoder = extra(4) + extra(4) + extra(8);
    assert_eq!(
        two.init(&dev).num_params(),
        one.init(&dev).num_params() + encoder + decoder
    );
}

#[test]
fn instance_norm_levels_replace_batch_norm_and_undo_the_input_contrast() {
    let _draws = random_draws();
    let dev = device();
    let bn = GeneratorConfig {
        batch_norm: true,
        skip_connections: true,
        ..GeneratorConfig::new(vec![4, 8, 16])
    };
    let ibn = GeneratorConfig {
        instance_norm_levels: 2,
        ..bn.clone()
    };
    // Instance norm's learned scale and shift (2 c) replace batch norm's scale, shift and two
    // running statistics (4 c) in encoder levels 0 and 1 (4 and 8 channels).
    assert_eq!(
        ibn.init(&dev).num_params() + 2 * 4 + 2 * 8,
        bn.init(&dev).num_params()
    );
    dev.seed(7);
    // How far a generator's CR moves when the input's contrast falls to 40 %, and whether the
    // CR has structure at all (a constant CR would prove nothing).
    let contrast_shift = |g: &Generator| {
        let (h, w) = (16, 24);
        let cr = |scale: f32| {
            let v: Vec<f32> = (0..h * w)
                .map(|i| scale * ((i * 37) % 101) as f32 / 100.0)
                .collect();
            values(g.forward(tensor(v, [1, 1, h, w], &dev)))
        };
        let (one, faint) = (cr(1.0), cr(0.4));
        assert!(
            one.iter().any(|v| (v - one[0]).abs() > 1e-4),
            "a constant CR"
        );
        one.iter()
            .zip(&faint)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max)
    };
    // The first convolution's output, normalised per image and channel, does not depend on the
    // input's contrast (up to the norm's epsilon): what IBN-Net relies on across domains.
    let worst = contrast_shift(&ibn.init(&dev));
    assert!(
        worst < 1e-3,
        "CR moved by {worst} with the input's contrast"
    );
    let moved = contrast_shift(&bn.init(&dev));
    assert!(
        moved > 1e-3,
        "batch norm's evaluation mode should see the contrast ({moved})"
    );
}

fn small_config() -> GeneratorConfig {
    GeneratorConfig::new(vec![4, 8])
}

#[test]
fn siamese_weights_are_shared_and_generators_are_not() {
    let _draws = random_draws();
    let dev = device().autodiff();
    dev.seed(3);
    let model = DoubleSiameseConfig::new(small_config()).init(&dev);
    let input = |hi: f64| uniform([1, 1, 8, 8], hi, &dev);
    // A loss that sees only the second member's image CR still reaches the image generator's
    // one set of weights; the depth generator gets nothing from it.
    let out = model.forward(input(1.0), input(0.5), input(1.0), input(0.5));
    let grads = out.k12.sum().backward();
    let head_grad = model
        .image
        .head_weight_grad(&grads)
        .expect("image head has a gradient");
    assert!(head_grad.iter().any(|g| *g != 0.0));
    assert!(model
        .depth
        .head_weight_grad(&grads)
        .is_none_or(|g| g.iter().all(|v| *v == 0.0)));
    // The same for the first member alone.
    let out = model.forward(input(1.0), input(0.5), input(1.0), input(0.5));
    let grads = out.k11.sum().backward();
    assert!(model
        .image
        .head_weight_grad(&grads)
        .expect("gradient")
        .iter()
        .any(|g| *g != 0.0));
    // Two generators, two sets of weights.
    assert_ne!(
        model.image.head_weight_values(),
        model.depth.head_weight_values()
    );
}

#[test]
fn the_cross_term_trains_both_networks_or_only_the_image_one() {
    let _draws = random_draws();
    let dev = device().autodiff();
    dev.seed(4);
    let model = CommonEdgesConfig::new(small_config()).init(&dev);
    let x = |hi: f64| uniform([2, 1, 8, 8], hi, &dev);
    let (image, depth, edges) = (x(1.0), x(0.5), x(1.0));
    let nonzero = |g: Option<Vec<f32>>| g.is_some_and(|g| g.iter().any(|v| *v != 0.0));
    let loss = |direction| {
        let (k1, k2) = model.forward(image.clone(), depth.clone());
        common_edges_loss_with(
            k1,
            k2,
            edges.clone(),
            Norm::L1Mean,
            EdgeLoss::BalancedBce,
            1.0,
            direction,
        )
    };
    for (direction, depth_learns) in [
        (CrossDirection::Mutual, true),
        (CrossDirection::ImageFollowsDepth, false),
    ] {
        // The cross term alone: what it teaches each network.
        let grads = loss(direction).cross.backward();
        assert!(
            nonzero(model.image.head_weight_grad(&grads)),
            "{direction:?}"
        );
        assert_eq!(
            nonzero(model.depth.head_weight_grad(&grads)),
            depth_learns,
            "{direction:?}"
        );
    }
    // The value of the term does not depend on the direction, only its gradient.
    assert_eq!(
        scalar(loss(CrossDirection::Mutual).total),
        scalar(loss(CrossDirection::ImageFollowsDepth).total)
    );
}

#[test]
fn common_edges_generators_are_independent() {
    let _draws = random_draws();
    let dev = device().autodiff();
    let model = CommonEdgesConfig::new(small_config()).init(&dev);
    let x = uniform([1, 1, 8, 8], 1.0, &dev);
    let (k1, _k2) = model.forward(x.clone(), x);
    let grads = k1.sum().backward();
    assert!(model.image.head_weight_grad(&grads).is_some());
    assert!(model
        .depth
        .head_weight_grad(&grads)
        .is_none_or(|g| g.iter().all(|v| *v == 0.0)));
}

#[test]
fn batch_norm_recalibration_replaces_the_statistics_with_those_of_the_inputs() {
    let _draws = random_draws();
    let dev = device();
    let config = GeneratorConfig {
        batch_norm: true,
        skip_connections: true,
        convolutions_per_level: 2,
        ..GeneratorConfig::new(vec![4, 8])
    };
    let fresh = config.init(&dev).valid();
    // Far from the fresh statistics (mean 0, variance 1), as a new sensor's inputs would be.
    let x = uniform([4, 1, 16, 16], 5.0, &dev);
    let other = uniform([2, 1, 16, 16], 100.0, &dev);
    let weights = fresh.head_weight_values();

    // One batch: inference on the recalibrated statistics is the training path's batch
    // normalisation of that batch, layer after layer (up to the running variance's n / (n - 1)).
    let once = fresh.clone().recalibrate_batch_norm([x.clone()]);
    let batch_path = values(
        fresh
            .clone()
            .train()
            .forward(x.clone().autodiff())
            .without_autodiff(),
    );
    let recalibrated = values(once.forward(x.clone()));
    let stale = values(fresh.forward(x.clone()));
    let gap = |a: &[f32], b: &[f32]| {
        a.iter()
            .zip(b)
            .map(|(p, q)| (p - q).abs())
            .fold(0.0, f32::max)
    };
    assert!(
        gap(&recalibrated, &batch_path) < 1e-2,
        "{}",
        gap(&recalibrated, &batch_path)
    );
    assert!(
        gap(&stale, &batch_path) > 0.1,
        "the fresh statistics already fit: {}",
        gap(&stale, &batch_path)
    );

    // The statistics are replaced whole, not averaged into the old ones: starting from
    // statistics of other data gives the same bits.
    let halves = || [x.clone().narrow(0, 0, 2), x.clone().narrow(0, 2, 2)];
    let from_fresh = values(
        fresh
            .clone()
            .recalibrate_batch_norm(halves())
            .forward(x.clone()),
    );
    let from_other = fresh
        .clone()
        .recalibrate_batch_norm([other])
        .recalibrate_batch_norm(halves());
    assert_eq!(from_fresh, values(from_other.forward(x.clone())));
    // Inference mode, weights untouched: a second forward pass changes nothing.
    assert_eq!(from_fresh, values(from_other.forward(x.clone())));
    assert_eq!(from_other.head_weight_values(), weights);

    // Without batch norm there is nothing to recalibrate.
    assert!(!GeneratorConfig::new(vec![4, 8]).init(&dev).has_batch_norm());
    assert!(from_other.has_batch_norm());
}

fn rows(values: Vec<f32>, n: usize, d: usize, device: &Device) -> Tensor<2> {
    Tensor::<2>::from_data(TensorData::new(values, [n, d]), device)
}

#[test]
fn descriptor_head_keeps_the_size_and_gives_unit_descriptors() {
    let _draws = random_draws();
    let dev = device();
    dev.seed(7);
    let config = DescriptorHeadConfig::new();
    assert_eq!(config.receptive_field(), 31);
    let head = config.init(&dev);
    let out = head.forward(uniform([2, 1, 20, 24], 1.0, &dev));
    assert_eq!(out.dims(), [2, 32, 20, 24]);
    let norms = values(out.square().sum_dim(1).sqrt());
    assert_eq!(norms.len(), 2 * 20 * 24);
    for n in norms {
        assert!((n - 1.0).abs() < 1e-4, "descriptor norm {n}");
    }
}

#[test]
fn centred_unit_rows_by_hand() {
    let dev = device();
    // (1, 2, 3) centres to (-1, 0, 1), of length sqrt(2); (5, 5, 5) centres to zeros and stays
    // there instead of dividing by zero; an affine change of a row leaves it as it was.
    let got = centred_unit_rows(rows(
        vec![1.0, 2.0, 3.0, 5.0, 5.0, 5.0, 10.0, 30.0, 50.0],
        3,
        3,
        &dev,
    ))
    .try_into_vec_as::<f32>()
    .unwrap();
    let h = 0.5f32.sqrt();
    let expected = [-h, 0.0, h, 0.0, 0.0, 0.0, -h, 0.0, h];
    for (g, e) in got.iter().zip(expected) {
        assert!((g - e).abs() < 1e-6, "{got:?}");
    }
    // A flat patch has a finite gradient (a refiner drawing nothing there yet must not turn
    // its training step into NaN).
    let ad = device().autodiff();
    let flat = Tensor::<2>::from_data(TensorData::new(vec![0.5f32; 6], [2, 3]), &ad).require_grad();
    let weights = Tensor::<2>::from_data(
        TensorData::new(vec![1.0f32, -2.0, 3.0, 0.5, 0.0, -1.0], [2, 3]),
        &ad,
    );
    let grads = (centred_unit_rows(flat.clone()) * weights).sum().backward();
    let g = flat
        .grad(&grads)
        .expect("a gradient")
        .try_into_vec_as::<f32>()
        .unwrap();
    assert!(g.iter().all(|v| v.is_finite()), "{g:?}");
    // A head of one dimension normalises its raw output to its sign: the raw output is what a
    // refiner reads.
    dev.seed(3);
    let head = DescriptorHeadConfig::new()
        .with_dimension(1)
        .with_dilations(vec![1, 2])
        .init(&dev);
    let input = uniform([1, 1, 9, 9], 1.0, &dev);
    let raw = values(head.raw(input.clone()));
    let unit = values(head.forward(input));
    assert_eq!(raw.len(), 81);
    for (r, u) in raw.iter().zip(&unit) {
        assert!(r.abs() > 1e-5 && (u - r.signum()).abs() < 1e-4, "{r} {u}");
    }
}

#[test]
fn info_nce_by_hand() {
    let dev = device();
    // Two orthogonal unit descriptors, each side the same: positives have cosine 1, negatives
    // 0, so each softmax row is (e^(1/t), 1) / (e^(1/t) + 1).
    let a = rows(vec![1.0, 0.0, 0.0, 1.0], 2, 2, &dev);
    let none = rows(vec![0.0; 4], 2, 2, &dev);
    let t = 0.5f32;
    let expected = ((1.0 / t).exp() + 1.0).ln() - 1.0 / t;
    let got = scalar(info_nce_loss(a.clone(), a.clone(), none.clone(), t));
    assert!((got - expected).abs() < 1e-5, "{got} vs {expected}");
    // Swapped partners: the positives have cosine 0 and the loss grows.
    let b = rows(vec![0.0, 1.0, 1.0, 0.0], 2, 2, &dev);
    let swapped = scalar(info_nce_loss(a.clone(), b, none, t));
    assert!((swapped - (((1.0 / t).exp() + 1.0).ln())).abs() < 1e-5);
    // Excluding the only negatives leaves the positive alone in each softmax: zero loss.
    let excluded = rows(vec![1.0, 1.0, 1.0, 1.0], 2, 2, &dev);
    let alone = scalar(info_nce_loss(a.clone(), a, excluded, t));
    assert!(alone.abs() < 1e-6, "{alone}");
}
