//! The two architectures of the paper: Double Siamese Networks and Common Edges. Each has an
//! image generator and a depth generator that share no weights.

use burn::prelude::*;
use serde::{Deserialize, Serialize};

use crate::generator::{Generator, GeneratorConfig, ImageBackbone};

/// Which of the paper's two architectures a network is (config `model.architecture`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Architecture {
    /// Double Siamese Networks: pairs of frames, Chebyshev-distance pair terms.
    DoubleSiamese,
    /// Common Edges: one frame, edge targets.
    CommonEdges,
}

impl Architecture {
    /// The name configs use.
    pub fn key(&self) -> &'static str {
        match self {
            Architecture::DoubleSiamese => "double_siamese",
            Architecture::CommonEdges => "common_edges",
        }
    }

    /// The names of the loss terms, in log order.
    pub fn term_names(&self) -> &'static [&'static str] {
        match self {
            Architecture::CommonEdges => &["cross", "image_edge", "depth_edge"],
            Architecture::DoubleSiamese => &["cross_1", "cross_2", "image_pair", "depth_pair"],
        }
    }
}

impl std::fmt::Display for Architecture {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.key())
    }
}

/// Settings of a Double Siamese network.
#[derive(Config, Debug)]
pub struct DoubleSiameseConfig {
    /// Settings of both generators (each gets weights of its own).
    pub generator: GeneratorConfig,
}

/// The Double Siamese network: an image and a depth generator, each run on both pair
/// members with one set of weights.
#[derive(Module, Debug)]
pub struct DoubleSiamese {
    /// Computes the CRs `k1x` of grey camera images.
    pub image: Generator,
    /// Computes the CRs `k2x` of encoded depth maps.
    pub depth: Generator,
}

/// The four CRs of a Double Siamese pair: `k1x` from images, `k2x` from depth maps, x = member.
pub struct SiameseOutput {
    /// CR of member 1's image, `[batch, 1, H, W]` in [0, 1].
    pub k11: Tensor<4>,
    /// CR of member 2's image, `[batch, 1, H, W]` in [0, 1].
    pub k12: Tensor<4>,
    /// CR of member 1's depth map, `[batch, 1, H, W]` in [0, 1].
    pub k21: Tensor<4>,
    /// CR of member 2's depth map, `[batch, 1, H, W]` in [0, 1].
    pub k22: Tensor<4>,
}

impl DoubleSiameseConfig {
    /// The network on `device`, its two generators initialised independently.
    pub fn init(&self, device: &Device) -> DoubleSiamese {
        self.init_with_image_backbone(None, device)
    }

    /// The network with `backbone` as the image generator's encoder-decoder.
    pub fn init_with_image_backbone(
        &self,
        backbone: Option<ImageBackbone>,
        device: &Device,
    ) -> DoubleSiamese {
        DoubleSiamese {
            image: self.generator.with_backbone(backbone).init(device),
            depth: self.generator.init(device),
        }
    }
}

/// Runs `generator` on both members in one forward over the concatenated batch: the same
/// weights see both, which is what makes the pair Siamese.
fn siamese(generator: &Generator, first: Tensor<4>, second: Tensor<4>) -> (Tensor<4>, Tensor<4>) {
    let n = first.dims()[0];
    let both = generator.forward(Tensor::cat(vec![first, second], 0));
    (both.clone().narrow(0, 0, n), both.narrow(0, n, n))
}

impl DoubleSiamese {
    /// The four CRs of a batch of pairs; every input `[batch, 1, H, W]` in [0, 1].
    pub fn forward(
        &self,
        image_1: Tensor<4>,
        image_2: Tensor<4>,
        depth_1: Tensor<4>,
        depth_2: Tensor<4>,
    ) -> SiameseOutput {
        let (k11, k12) = siamese(&self.image, image_1, image_2);
        let (k21, k22) = siamese(&self.depth, depth_1, depth_2);
        SiameseOutput { k11, k12, k21, k22 }
    }
}

/// Settings of a Common Edges network.
#[derive(Config, Debug)]
pub struct CommonEdgesConfig {
    /// Settings of both generators (each gets weights of its own).
    pub generator: GeneratorConfig,
}

/// The Common Edges network: an image and a depth generator trained towards one edge target.
#[derive(Module, Debug)]
pub struct CommonEdges {
    /// Computes the CR `k1` of a grey camera image.
    pub image: Generator,
    /// Computes the CR `k2` of an encoded depth map.
    pub depth: Generator,
}

impl CommonEdgesConfig {
    /// The network on `device`, its two generators initialised independently.
    pub fn init(&self, device: &Device) -> CommonEdges {
        self.init_with_image_backbone(None, device)
    }

    /// The network with `backbone` as the image generator's encoder-decoder (the depth
    /// generator keeps the configured levels).
    pub fn init_with_image_backbone(
        &self,
        backbone: Option<ImageBackbone>,
        device: &Device,
    ) -> CommonEdges {
        CommonEdges {
            image: self.generator.with_backbone(backbone).init(device),
            depth: self.generator.init(device),
        }
    }
}

impl CommonEdges {
    /// `(k1, k2)`: the CR of the image and of the depth map.
    pub fn forward(&self, image: Tensor<4>, depth: Tensor<4>) -> (Tensor<4>, Tensor<4>) {
        (self.image.forward(image), self.depth.forward(depth))
    }
}
