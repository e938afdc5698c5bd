//! A learned descriptor head over the CRs (issue 11, item 5): a small fully convolutional
//! network that maps a one-channel CR to a unit-length descriptor per pixel, one set of weights
//! for the image CR and the depth CR alike (a Siamese head: it cannot tell the sides apart, so
//! what it learns to describe is what both CRs draw), trained contrastively on the identity
//! ground truth of same-frame pairs and matched by mutual nearest neighbour.
//!
//! Dilated 3x3 convolutions give the head the context of ORB's 31-pixel patch at full
//! resolution without pooling, so that a descriptor belongs to its pixel.

use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::PaddingConfig2d;
use burn::prelude::*;
use burn::tensor::activation::{log_softmax, relu};

/// Settings of a descriptor head.
#[derive(Config, Debug, PartialEq)]
pub struct DescriptorHeadConfig {
    /// Channels of each hidden layer.
    #[config(default = 32)]
    pub channels: usize,
    /// Length of a descriptor.
    #[config(default = 32)]
    pub dimension: usize,
    /// The dilation of each hidden 3x3 layer; the receptive field is 1 + 2 * their sum.
    #[config(default = "vec![1, 2, 4, 8]")]
    pub dilations: Vec<usize>,
}

/// The descriptor head: `[batch, 1, H, W]` CRs in, `[batch, dimension, H, W]` descriptors of
/// unit length out.
#[derive(Module, Debug)]
pub struct DescriptorHead {
    hidden: Vec<Conv2d>,
    out: Conv2d,
}

/// Keeps the normalisation finite where a descriptor is all zeros.
const NORM_EPSILON: f32 = 1e-6;

impl DescriptorHeadConfig {
    /// Pixels of context the head sees around a pixel (its receptive field's side).
    pub fn receptive_field(&self) -> usize {
        1 + 2 * self.dilations.iter().sum::<usize>()
    }

    /// A head of these settings on `device`, freshly initialised.
    pub fn init(&self, device: &Device) -> DescriptorHead {
        let hidden = self
            .dilations
            .iter()
            .enumerate()
            .map(|(i, &d)| {
                let input = if i == 0 { 1 } else { self.channels };
                Conv2dConfig::new([input, self.channels], [3, 3])
                    .with_dilation([d, d])
                    .with_padding(PaddingConfig2d::Explicit(d, d, d, d))
                    .init(device)
            })
            .collect();
        let last = if self.dilations.is_empty() {
            1
        } else {
            self.channels
        };
        DescriptorHead {
            hidden,
            out: Conv2dConfig::new([last, self.dimension], [1, 1]).init(device),
        }
    }
}

impl DescriptorHead {
    /// The head's output before the normalisation: `[batch, dimension, H, W]`. A head of one
    /// dimension used as a CR refiner (`commonrep descriptors --patch`) is read here, where its
    /// single value per pixel still carries sign and scale.
    pub fn raw(&self, cr: Tensor<4>) -> Tensor<4> {
        let x = self.hidden.iter().fold(cr, |x, conv| relu(conv.forward(x)));
        self.out.forward(x)
    }

    /// Unit-length descriptors of every pixel of `cr`.
    pub fn forward(&self, cr: Tensor<4>) -> Tensor<4> {
        let d = self.raw(cr);
        let norm = d.clone().square().sum_dim(1).sqrt().clamp_min(NORM_EPSILON);
        d / norm
    }
}

/// The symmetric InfoNCE loss of `n` descriptor pairs: row `i` of `first` (`[n, dimension]`,
/// unit length) should be nearer to row `i` of `second` than to any other row of `second`,
/// and the reverse. `excluded` (`[n, n]`, 1 or 0) marks pairs that are neither positive nor
/// negative (anchors within a few pixels of each other in one frame, which a descriptor cannot
/// and should not tell apart); its diagonal is ignored. Logits are cosines over `temperature`.
pub fn info_nce_loss(
    first: Tensor<2>,
    second: Tensor<2>,
    excluded: Tensor<2>,
    temperature: f32,
) -> Tensor<1> {
    let [n, _] = first.dims();
    let device = first.device();
    let eye = Tensor::<2>::eye(n, &device);
    // Excluded pairs fall out of the softmax; the positives stay whatever the mask says.
    let masked = excluded * (eye.clone().neg() + 1.0) * EXCLUDED_LOGIT;
    let logits = first.matmul(second.transpose()) / temperature + masked;
    let rows = (log_softmax(logits.clone(), 1) * eye.clone()).sum_dim(1);
    let cols = (log_softmax(logits, 0) * eye).sum_dim(0);
    (rows.mean() + cols.mean()).neg() / 2.0
}

/// Each row of `rows` (`[n, k]`) minus its mean and scaled to unit length: a patch of a
/// refined CR as a descriptor whose cosine with another is their normalised cross-correlation,
/// blind to the brightness and contrast of either side.
pub fn centred_unit_rows(rows: Tensor<2>) -> Tensor<2> {
    let centred = rows.clone() - rows.mean_dim(1);
    // Smooth at zero: a flat patch (a refiner that draws nothing there yet) must give a finite
    // gradient, where the square root's at 0 is infinite and turns the step into NaN.
    let norm =
        (centred.clone().square().sum_dim(1) + PATCH_NORM_EPSILON * PATCH_NORM_EPSILON).sqrt();
    centred / norm
}

/// A patch whose centred length is near or below this is treated as flat by
/// [`centred_unit_rows`].
const PATCH_NORM_EPSILON: f32 = 1e-3;

/// The logit offset that takes an excluded pair out of the softmax (its share becomes
/// exp(-1e4), zero in f32) while staying finite.
const EXCLUDED_LOGIT: f32 = -1.0e4;
