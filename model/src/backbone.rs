//! An image generator whose encoder is MobileNetV2 (Sandler et al., CVPR 2018), so that it can
//! start from ImageNet weights (docs/results.md, "ImageNet features"): 112 real training frames
//! are too few to learn which image edges are object outlines, and features learnt on a million
//! photographs say it better than any edge detector tried here.
//!
//! The encoder's layers and their order are those of the common PyTorch MobileNetV2 (stem
//! `features.0`, inverted-residual blocks `features.1..`), so that its weights load one to one
//! (the train crate reads them); only the first [`MOBILENET_V2_BLOCKS`] blocks are used, to
//! stride 16. The grey input is given to all three colour channels, normalised as ImageNet's
//! training was, and upsampled [`INPUT_UPSAMPLING`] times first, so that the stride-2 features
//! sit at the network's own resolution. A U-Net decoder (3x3 convolution, batch norm, ReLU per
//! level, bilinear upsampling, skips from strides 8, 4 and 2 of the upsampled input) brings the
//! result back to the input's size.

use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d};
use burn::prelude::*;
use burn::tensor::activation::{relu, relu6};

/// MobileNetV2's inverted-residual settings (expansion `t`, channels `c`, repeats `n`, stride
/// `s` of the first repeat), paper table 2.
pub const MOBILENET_V2_SETTINGS: [(usize, usize, usize, usize); 7] = [
    (1, 16, 1, 1),
    (6, 24, 2, 2),
    (6, 32, 3, 2),
    (6, 64, 4, 2),
    (6, 96, 3, 1),
    (6, 160, 3, 2),
    (6, 320, 1, 1),
];

/// Channels of MobileNetV2's stem (`features.0`).
pub const MOBILENET_V2_STEM_CHANNELS: usize = 32;

/// The blocks the image generator keeps: through the 96-channel stage, stride 16 of its input.
/// Deeper blocks see regions larger than a 128-pixel training crop.
pub const MOBILENET_V2_BLOCKS: usize = 13;

/// How many times the grey image is upsampled before the encoder.
pub const INPUT_UPSAMPLING: usize = 2;
// The upsampling is [`upsample2x_bilinear`], by exactly 2.
const _: () = assert!(INPUT_UPSAMPLING == 2);

/// ImageNet's per-channel mean and standard deviation (RGB), which the weights expect.
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// See [`IMAGENET_MEAN`].
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// The blocks (1-based, as `features.N`) whose outputs the decoder takes: strides 2, 4, 8, 16.
const SKIP_BLOCKS: [usize; 4] = [1, 3, 6, 13];
/// Decoder channels, deepest level first.
const DECODER_CHANNELS: [usize; 4] = [64, 48, 32, 32];
/// Channels the decoder hands to the generator's 1x1 head.
pub const BACKBONE_OUTPUT_CHANNELS: usize = DECODER_CHANNELS[3];

/// Convolution without bias and its batch norm (PyTorch's `Conv2d(bias=False)`, `BatchNorm2d`).
#[derive(Module, Debug)]
pub struct ConvNorm {
    /// The convolution.
    pub conv: Conv2d,
    /// Its batch norm.
    pub norm: BatchNorm,
}

impl ConvNorm {
    fn new(
        input: usize,
        output: usize,
        kernel: usize,
        stride: usize,
        groups: usize,
        device: &Device,
    ) -> Self {
        let pad = kernel / 2;
        ConvNorm {
            conv: Conv2dConfig::new([input, output], [kernel, kernel])
                .with_stride([stride, stride])
                .with_padding(PaddingConfig2d::Explicit(pad, pad, pad, pad))
                .with_groups(groups)
                .with_bias(false)
                .init(device),
            norm: BatchNormConfig::new(output).init(device),
        }
    }

    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.norm.forward(self.conv.forward(x))
    }
}

/// MobileNetV2's inverted residual: 1x1 expansion (absent when `t = 1`), 3x3 depthwise, 1x1
/// linear projection, and the input added back when shapes allow.
#[derive(Module, Debug)]
pub struct InvertedResidual {
    /// The 1x1 expansion to `t` times the channels, with ReLU6; absent when `t = 1`.
    pub expand: Option<ConvNorm>,
    /// The 3x3 depthwise convolution, with ReLU6.
    pub depthwise: ConvNorm,
    /// The 1x1 linear projection.
    pub project: ConvNorm,
    residual: bool,
}

impl InvertedResidual {
    fn new(input: usize, output: usize, stride: usize, expansion: usize, device: &Device) -> Self {
        let hidden = input * expansion;
        InvertedResidual {
            expand: (expansion != 1).then(|| ConvNorm::new(input, hidden, 1, 1, 1, device)),
            depthwise: ConvNorm::new(hidden, hidden, 3, stride, hidden, device),
            project: ConvNorm::new(hidden, output, 1, 1, 1, device),
            residual: stride == 1 && input == output,
        }
    }

    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let y = match &self.expand {
            Some(e) => relu6(e.forward(x.clone())),
            None => x.clone(),
        };
        let y = self.project.forward(relu6(self.depthwise.forward(y)));
        if self.residual {
            x + y
        } else {
            y
        }
    }
}

/// MobileNetV2's feature layers: the stride-2 stem and the first `blocks` inverted residuals.
#[derive(Module, Debug)]
pub struct MobileNetV2 {
    /// `features.0`: 3x3 stride-2 convolution, batch norm, ReLU6.
    pub stem: ConvNorm,
    /// `features.1..`: the inverted residuals.
    pub blocks: Vec<InvertedResidual>,
}

/// The input and output channels, stride and expansion of every inverted residual, in order.
pub fn mobilenet_v2_block_shapes() -> Vec<(usize, usize, usize, usize)> {
    let mut shapes = Vec::new();
    let mut input = MOBILENET_V2_STEM_CHANNELS;
    for (t, c, n, s) in MOBILENET_V2_SETTINGS {
        for i in 0..n {
            shapes.push((input, c, if i == 0 { s } else { 1 }, t));
            input = c;
        }
    }
    shapes
}

impl MobileNetV2 {
    /// The stem and the first `blocks` inverted residuals (at most 17), freshly initialised.
    pub fn new(blocks: usize, device: &Device) -> Self {
        MobileNetV2 {
            stem: ConvNorm::new(3, MOBILENET_V2_STEM_CHANNELS, 3, 2, 1, device),
            blocks: mobilenet_v2_block_shapes()
                .into_iter()
                .take(blocks)
                .map(|(i, o, s, t)| InvertedResidual::new(i, o, s, t, device))
                .collect(),
        }
    }

    /// The output of every layer (the stem's first, then each block's), `[batch, 3, H, W]` in.
    pub fn features(&self, x: Tensor<4>) -> Vec<Tensor<4>> {
        let mut x = relu6(self.stem.forward(x));
        let mut outputs = Vec::with_capacity(self.blocks.len() + 1);
        outputs.push(x.clone());
        for block in &self.blocks {
            x = block.forward(x);
            outputs.push(x.clone());
        }
        outputs
    }

    /// Every batch norm, in layer order.
    pub fn batch_norms_mut(&mut self) -> Vec<&mut BatchNorm> {
        let mut norms = vec![&mut self.stem.norm];
        for b in &mut self.blocks {
            if let Some(e) = &mut b.expand {
                norms.push(&mut e.norm);
            }
            norms.push(&mut b.depthwise.norm);
            norms.push(&mut b.project.norm);
        }
        norms
    }
}

/// One decoder level: 3x3 convolution, batch norm, ReLU.
#[derive(Module, Debug)]
pub struct DecoderLayer {
    conv: Conv2d,
    norm: BatchNorm,
}

impl DecoderLayer {
    fn new(input: usize, output: usize, device: &Device) -> Self {
        DecoderLayer {
            conv: Conv2dConfig::new([input, output], [3, 3])
                .with_padding(PaddingConfig2d::Same)
                .with_bias(false)
                .init(device),
            norm: BatchNormConfig::new(output).init(device),
        }
    }

    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        relu(self.norm.forward(self.conv.forward(x)))
    }
}

/// The MobileNetV2 encoder with its U-Net decoder: `[batch, 1, H, W]` grey in,
/// [`BACKBONE_OUTPUT_CHANNELS`] feature maps of the same size out (the generator adds the head).
#[derive(Module, Debug)]
pub struct MobileNetUNet {
    /// The encoder, named as the PyTorch weights are laid out.
    pub encoder: MobileNetV2,
    /// Deepest level first.
    decoder: Vec<DecoderLayer>,
}

/// Input sizes must be multiples of this: the encoder's stride 16 over the upsampled input.
pub const BACKBONE_SIZE_MULTIPLE: usize = 16 / INPUT_UPSAMPLING;

/// Bilinear upsampling by exactly 2 with half-pixel centres (`interpolate`'s bilinear mode
/// with `align_corners = false`: each output pixel is 3/4 of its nearer and 1/4 of its farther
/// input neighbour, the border repeated), made of slices, concatenations and weighted sums,
/// which every backend differentiates: Burn 0.22's ndarray and wgpu backends have no backward
/// pass of `interpolate`'s bilinear mode. Every upsampling of the network is by 2 (sizes are
/// multiples of [`BACKBONE_SIZE_MULTIPLE`]).
pub fn upsample2x_bilinear(x: Tensor<4>) -> Tensor<4> {
    upsample2x_along(upsample2x_along(x, 2), 3)
}

fn upsample2x_along(x: Tensor<4>, dim: usize) -> Tensor<4> {
    let dims = x.dims();
    let len = dims[dim];
    if len < 2 {
        return Tensor::cat(vec![x.clone(), x], dim);
    }
    let first = x.clone().narrow(dim, 0, 1);
    let last = x.clone().narrow(dim, len - 1, 1);
    let previous = Tensor::cat(vec![first, x.clone().narrow(dim, 0, len - 1)], dim);
    let next = Tensor::cat(vec![x.clone().narrow(dim, 1, len - 1), last], dim);
    let even = x.clone() * 0.75 + previous * 0.25;
    let odd = x * 0.75 + next * 0.25;
    let mut size = dims;
    size[dim] = 2 * len;
    // Output pixel 2i is input i's even value, 2i + 1 its odd one.
    Tensor::stack::<5>(vec![even, odd], dim + 1).reshape(size)
}

fn block_channels(block: usize) -> usize {
    mobilenet_v2_block_shapes()[block - 1].1
}

impl MobileNetUNet {
    /// A fresh network (the encoder's ImageNet weights are loaded by the train crate).
    pub fn new(device: &Device) -> Self {
        let mut decoder = Vec::with_capacity(DECODER_CHANNELS.len());
        let mut input = block_channels(SKIP_BLOCKS[3]);
        for (level, &output) in DECODER_CHANNELS.iter().enumerate() {
            decoder.push(DecoderLayer::new(input, output, device));
            if level + 1 < DECODER_CHANNELS.len() {
                input = output + block_channels(SKIP_BLOCKS[2 - level]);
            }
        }
        MobileNetUNet {
            encoder: MobileNetV2::new(MOBILENET_V2_BLOCKS, device),
            decoder,
        }
    }

    /// `[batch, 1, H, W]` grey or `[batch, 3, H, W]` colour (red, green, blue) in [0, 1] in,
    /// `[batch, BACKBONE_OUTPUT_CHANNELS, H, W]` out. Grey goes to all three of the encoder's
    /// input channels.
    pub fn forward(&self, image: Tensor<4>) -> Tensor<4> {
        let device = image.device();
        let mean = Tensor::<1>::from_floats(IMAGENET_MEAN, &device).reshape([1, 3, 1, 1]);
        let std = Tensor::<1>::from_floats(IMAGENET_STD, &device).reshape([1, 3, 1, 1]);
        // Grey is upsampled before its channels are made: the same values, a third of the work.
        let image = upsample2x_bilinear(image);
        let [n, c, h, w] = image.dims();
        let rgb = if c == 1 {
            image.expand([n, 3, h, w])
        } else {
            image
        };
        let rgb = (rgb - mean) / std;
        let features = self.encoder.features(rgb);
        let [s2, s4, s8, s16] = SKIP_BLOCKS.map(|b| features[b].clone());
        let mut x = self.decoder[0].forward(s16);
        for (layer, skip) in self.decoder[1..].iter().zip([s8, s4, s2]) {
            x = layer.forward(Tensor::cat(vec![upsample2x_bilinear(x), skip], 1));
        }
        // Stride 2 of the upsampled input is the input's own size.
        x
    }

    /// Every batch norm, encoder first.
    pub fn batch_norms_mut(&mut self) -> Vec<&mut BatchNorm> {
        let mut norms = self.encoder.batch_norms_mut();
        norms.extend(self.decoder.iter_mut().map(|d| &mut d.norm));
        norms
    }
}
