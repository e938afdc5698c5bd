//! The CR generator of paper fig. 5 / docs/architecture.md, "Samples, networks and losses": `levels` encoder blocks (conv -> [batch
//! norm] -> ReLU -> max-pool 2x2), `levels` decoder blocks (upsample x2 -> [U-Net skip concat] ->
//! conv -> [batch norm] -> ReLU), and a 1x1 convolution with a sigmoid: one channel in [0, 1],
//! the input's size.
//!
//! With `transposed_convolution` a learnable 2x2 stride-2 transposed convolution replaces the
//! nearest-neighbour upsampling; the convolution after it stays, so U-Net skips join the same way
//! in both variants.
//!
//! With a backbone (the image generator under `model.image_backbone`, see `backbone`) a
//! MobileNetV2 encoder and its decoder replace the levels; the 1x1 head and sigmoid stay.

use burn::nn::conv::{Conv2d, Conv2dConfig, ConvTranspose2d, ConvTranspose2dConfig};
use burn::nn::interpolate::{Interpolate2d, Interpolate2dConfig, InterpolateMode};
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, InstanceNorm, InstanceNormConfig, PaddingConfig2d};
use burn::prelude::*;
use burn::tensor::activation::{relu, sigmoid};
use serde::{Deserialize, Serialize};

use crate::backbone::{MobileNetUNet, BACKBONE_OUTPUT_CHANNELS, BACKBONE_SIZE_MULTIPLE};

/// The generator's settings, read straight from a config's `[model]` table: a serde struct
/// rather than Burn's `Config` derive, because Burn's derived `Deserialize` requires every field
/// while configs and checkpoints written before a field existed must keep loading with its
/// default (and unknown keys must still be rejected).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeneratorConfig {
    /// Channels per level, e.g. `[16, 32, 64, 128]`; the level count is their number.
    pub channels: Vec<usize>,
    /// Side of every convolution kernel in the blocks, pixels (the paper's 3 by default).
    #[serde(default = "default_kernel_size")]
    pub kernel_size: usize,
    /// Batch norm after every convolution of the blocks (off in the paper).
    #[serde(default)]
    pub batch_norm: bool,
    /// U-Net skips: each decoder block also gets the encoder features of its resolution.
    #[serde(default)]
    pub skip_connections: bool,
    /// A learnable 2x2 stride-2 transposed convolution instead of nearest-neighbour upsampling.
    #[serde(default)]
    pub transposed_convolution: bool,
    /// Convolutions (each with its batch norm and ReLU) in every encoder and decoder block; the
    /// paper's generator has one. A second one per level widens each level's receptive field at
    /// the same resolution.
    #[serde(default = "default_convolutions_per_level")]
    pub convolutions_per_level: usize,
    /// The first this many encoder levels normalise each convolution's output per image and
    /// channel (instance norm, with a learned scale and shift) instead of by batch statistics:
    /// IBN-Net's "instance norm in the shallow layers" (Pan et al., ECCV 2018), which removes
    /// contrast and brightness differences between domains (synthetic and real streets, one
    /// drive and another) where a network sees them first. 0: the paper's networks.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub instance_norm_levels: usize,
    /// A pretrainable encoder-decoder in place of the levels above (the image generator only:
    /// set from `model.image_backbone`, never read from `[model]` itself, which configures both
    /// generators).
    #[serde(skip)]
    pub backbone: Option<ImageBackbone>,
}

/// An encoder-decoder with published ImageNet weights, for the image generator
/// (`model.image_backbone`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ImageBackbone {
    /// MobileNetV2's first 13 blocks with a U-Net decoder ([`MobileNetUNet`]).
    #[serde(rename = "mobilenet_v2")]
    MobileNetV2,
}

fn is_zero(v: &usize) -> bool {
    *v == 0
}

/// The paper's kernel.
pub const DEFAULT_KERNEL_SIZE: usize = 3;

fn default_kernel_size() -> usize {
    DEFAULT_KERNEL_SIZE
}

fn default_convolutions_per_level() -> usize {
    1
}

/// What follows each convolution of a level before its ReLU.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum LevelNorm {
    None,
    Batch,
    Instance,
}

/// Convolution, optional batch or instance norm, ReLU.
#[derive(Module, Debug)]
pub struct ConvLayer {
    conv: Conv2d,
    norm: Option<BatchNorm>,
    /// Apart from `norm` so that the weight names of batch-norm networks stay as they were.
    instance: Option<InstanceNorm>,
}

impl ConvLayer {
    fn new(input: usize, output: usize, kernel: usize, norm: LevelNorm, device: &Device) -> Self {
        ConvLayer {
            conv: Conv2dConfig::new([input, output], [kernel, kernel])
                .with_padding(PaddingConfig2d::Same)
                .init(device),
            norm: (norm == LevelNorm::Batch).then(|| BatchNormConfig::new(output).init(device)),
            instance: (norm == LevelNorm::Instance)
                .then(|| InstanceNormConfig::new(output).init(device)),
        }
    }

    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        conv_norm_relu(&self.conv, self.norm.as_ref(), self.instance.as_ref(), x)
    }
}

/// Convolution, batch or instance norm when present, ReLU: one layer, wherever its fields sit.
fn conv_norm_relu(
    conv: &Conv2d,
    norm: Option<&BatchNorm>,
    instance: Option<&InstanceNorm>,
    x: Tensor<4>,
) -> Tensor<4> {
    let x = conv.forward(x);
    let x = match norm {
        Some(n) => n.forward(x),
        None => x,
    };
    relu(match instance {
        Some(n) => n.forward(x),
        None => x,
    })
}

/// The convolutions of one level. The first layer's fields sit in the block itself so that the
/// weight names of one-convolution networks (`encoder.0.conv.weight`, ...) stay those of the
/// weights written before `convolutions_per_level` existed; further layers are `more`.
#[derive(Module, Debug)]
pub struct ConvBlock {
    conv: Conv2d,
    norm: Option<BatchNorm>,
    instance: Option<InstanceNorm>,
    more: Vec<ConvLayer>,
}

impl ConvBlock {
    fn new(
        input: usize,
        output: usize,
        norm: LevelNorm,
        k: usize,
        per_level: usize,
        device: &Device,
    ) -> Self {
        let ConvLayer {
            conv,
            norm: batch,
            instance,
        } = ConvLayer::new(input, output, k, norm, device);
        let more = (1..per_level)
            .map(|_| ConvLayer::new(output, output, k, norm, device))
            .collect();
        ConvBlock {
            conv,
            norm: batch,
            instance,
            more,
        }
    }

    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let x = conv_norm_relu(&self.conv, self.norm.as_ref(), self.instance.as_ref(), x);
        self.more.iter().fold(x, |x, layer| layer.forward(x))
    }
}

/// One decoder level: x2 upsampling (nearest or transposed convolution), the skip when the
/// generator has skips, then a [`ConvBlock`].
#[derive(Module, Debug)]
pub struct DecoderBlock {
    /// Present in the transposed-convolution variant.
    upsample: Option<ConvTranspose2d>,
    block: ConvBlock,
}

/// The CR generator (see the module docs): `[batch, 1, H, W]` in, a one-channel CR of the same
/// size in [0, 1] out.
#[derive(Module, Debug)]
pub struct Generator {
    encoder: Vec<ConvBlock>,
    /// Deepest level first.
    decoder: Vec<DecoderBlock>,
    head: Conv2d,
    pool: MaxPool2d,
    nearest: Interpolate2d,
    skip_connections: bool,
    /// Present instead of `encoder` and `decoder` when the config names a backbone.
    backbone: Option<MobileNetUNet>,
}

impl GeneratorConfig {
    /// The paper's generator with these channels: 3x3 kernels, one convolution per level, no
    /// batch norm, skips or transposed convolutions.
    pub fn new(channels: Vec<usize>) -> Self {
        GeneratorConfig {
            channels,
            kernel_size: DEFAULT_KERNEL_SIZE,
            batch_norm: false,
            skip_connections: false,
            transposed_convolution: false,
            convolutions_per_level: 1,
            instance_norm_levels: 0,
            backbone: None,
        }
    }

    /// The normalisation of encoder level `level` (`None` for the decoder).
    fn level_norm(&self, encoder_level: Option<usize>) -> LevelNorm {
        match encoder_level {
            Some(i) if i < self.instance_norm_levels => LevelNorm::Instance,
            _ if self.batch_norm => LevelNorm::Batch,
            _ => LevelNorm::None,
        }
    }

    fn block(
        &self,
        input: usize,
        output: usize,
        encoder_level: Option<usize>,
        device: &Device,
    ) -> ConvBlock {
        ConvBlock::new(
            input,
            output,
            self.level_norm(encoder_level),
            self.kernel_size,
            self.convolutions_per_level,
            device,
        )
    }

    /// Number of encoder (and decoder) levels: the length of `channels`.
    pub fn levels(&self) -> usize {
        self.channels.len()
    }

    /// Input sizes must be multiples of this.
    pub fn size_multiple(&self) -> usize {
        match self.backbone {
            Some(ImageBackbone::MobileNetV2) => BACKBONE_SIZE_MULTIPLE,
            None => 1 << self.levels(),
        }
    }

    /// The same settings with `backbone` in place of the levels.
    pub fn with_backbone(&self, backbone: Option<ImageBackbone>) -> Self {
        GeneratorConfig {
            backbone,
            ..self.clone()
        }
    }

    /// A generator of these settings on `device`, freshly initialised.
    pub fn init(&self, device: &Device) -> Generator {
        if let Some(ImageBackbone::MobileNetV2) = self.backbone {
            return Generator {
                encoder: Vec::new(),
                decoder: Vec::new(),
                head: Conv2dConfig::new([BACKBONE_OUTPUT_CHANNELS, 1], [1, 1]).init(device),
                pool: MaxPool2dConfig::new([2, 2]).init(),
                nearest: nearest_x2(),
                skip_connections: false,
                backbone: Some(MobileNetUNet::new(device)),
            };
        }
        let ch = &self.channels;
        let encoder = (0..ch.len())
            .map(|i| self.block(if i == 0 { 1 } else { ch[i - 1] }, ch[i], Some(i), device))
            .collect();
        // Decoder block j brings ch[j] channels from resolution 1/2^(j+1) to 1/2^j and hands
        // ch[j-1] (ch[0] for the last) to the next block.
        let decoder = (0..ch.len())
            .rev()
            .map(|j| {
                let output = if j == 0 { ch[0] } else { ch[j - 1] };
                let input = if self.skip_connections {
                    2 * ch[j]
                } else {
                    ch[j]
                };
                DecoderBlock {
                    upsample: self.transposed_convolution.then(|| {
                        ConvTranspose2dConfig::new([ch[j], ch[j]], [2, 2])
                            .with_stride([2, 2])
                            .init(device)
                    }),
                    block: self.block(input, output, None, device),
                }
            })
            .collect();
        Generator {
            encoder,
            decoder,
            head: Conv2dConfig::new([ch[0], 1], [1, 1]).init(device),
            pool: MaxPool2dConfig::new([2, 2]).init(),
            nearest: nearest_x2(),
            skip_connections: self.skip_connections,
            backbone: None,
        }
    }
}

fn nearest_x2() -> Interpolate2d {
    Interpolate2dConfig::new()
        .with_scale_factor(Some([2.0, 2.0]))
        .with_mode(InterpolateMode::Nearest)
        .init()
}

impl Generator {
    /// `[batch, 1, H, W]` in, `[batch, 1, H, W]` CR in [0, 1] out.
    pub fn forward(&self, input: Tensor<4>) -> Tensor<4> {
        if let Some(backbone) = &self.backbone {
            return sigmoid(self.head.forward(backbone.forward(input)));
        }
        let mut x = input;
        let mut skips = Vec::with_capacity(self.encoder.len());
        for block in &self.encoder {
            let features = block.forward(x);
            x = self.pool.forward(features.clone());
            skips.push(features);
        }
        for block in &self.decoder {
            x = match &block.upsample {
                Some(t) => t.forward(x),
                None => self.nearest.forward(x),
            };
            let skip = skips.pop().expect("one skip per level");
            if self.skip_connections {
                x = Tensor::cat(vec![x, skip], 1);
            }
            x = block.block.forward(x);
        }
        sigmoid(self.head.forward(x))
    }
}

impl Generator {
    /// Every batch norm of the generator.
    fn batch_norms_mut(&mut self) -> Vec<&mut BatchNorm> {
        let blocks = self
            .encoder
            .iter_mut()
            .chain(self.decoder.iter_mut().map(|d| &mut d.block));
        let mut norms = Vec::new();
        for block in blocks {
            norms.extend(block.norm.as_mut());
            norms.extend(block.more.iter_mut().filter_map(|l| l.norm.as_mut()));
        }
        if let Some(b) = &mut self.backbone {
            norms.extend(b.batch_norms_mut());
        }
        norms
    }

    /// The pretrainable encoder-decoder, when the generator has one.
    pub fn backbone(&self) -> Option<&MobileNetUNet> {
        self.backbone.as_ref()
    }

    /// See [`backbone`](Self::backbone).
    pub fn backbone_mut(&mut self) -> Option<&mut MobileNetUNet> {
        self.backbone.as_mut()
    }

    /// Whether the generator has batch norm layers, whose statistics
    /// [`recalibrate_batch_norm`](Self::recalibrate_batch_norm) can replace.
    pub fn has_batch_norm(&self) -> bool {
        self.backbone.is_some()
            || self
                .encoder
                .iter()
                .chain(self.decoder.iter().map(|d| &d.block))
                .any(|b| b.norm.is_some() || b.more.iter().any(|l| l.norm.is_some()))
    }

    /// The same weights with every batch norm's running statistics replaced by the mean over
    /// `batches` of each batch's statistics, weighted by batch size (the training's moving
    /// average replaced by an exact one), for inference.
    ///
    /// Each layer's statistics are those of its inputs when the layers before it normalise with
    /// the batch's own statistics, as in training. Batches must be on the generator's device;
    /// they are moved onto the autodiff backend here, where batch norm takes its training path.
    /// The generator comes back in inference mode ([`Module::valid`]); no weight changes.
    pub fn recalibrate_batch_norm(self, batches: impl IntoIterator<Item = Tensor<4>>) -> Generator {
        let mut g = self.train();
        let momenta: Vec<f64> = g.batch_norms_mut().iter().map(|n| n.momentum).collect();
        let mut seen = 0usize;
        for x in batches {
            let n = x.dims()[0];
            if n == 0 {
                continue;
            }
            seen += n;
            // A cumulative mean: the k-th batch enters with weight n_k / (n_1 + ... + n_k), so
            // the first one replaces the training's statistics whole.
            let momentum = n as f64 / seen as f64;
            for norm in g.batch_norms_mut() {
                norm.momentum = momentum;
            }
            drop(g.forward(x.autodiff()));
        }
        for (norm, momentum) in g.batch_norms_mut().into_iter().zip(momenta) {
            norm.momentum = momentum;
        }
        g.valid()
    }
}

impl Generator {
    /// The head's weights, for tests and diagnostics.
    pub fn head_weight_values(&self) -> Vec<f32> {
        self.head
            .weight
            .val()
            .try_into_vec_as::<f32>()
            .unwrap_or_default()
    }

    /// The gradient of the head's weights in `grads`, if the head took part.
    pub fn head_weight_grad(&self, grads: &burn::tensor::Gradients) -> Option<Vec<f32>> {
        self.head
            .weight
            .grad(grads)
            .and_then(|g| g.try_into_vec_as::<f32>().ok())
    }
}
