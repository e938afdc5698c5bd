//! commonrep-model: the Burn modules of commonrep (docs/architecture.md, "Samples, networks and losses"). No file I/O here: the
//! train crate loads and saves.
//!
//! - `generator`: the CR generator (conv encoder, upsampling decoder, 1x1 + sigmoid head).
//! - `architecture`: Double Siamese (an image and a depth generator, each run on both pair
//!   members with one set of weights) and Common Edges.
//! - `backbone`: MobileNetV2's encoder with a U-Net decoder, an image generator that can start
//!   from ImageNet weights.
//! - `loss`: both losses, every term returned separately, with the configurable norm.
//! - `descriptor`: a learned descriptor head over the CRs and its contrastive loss.

pub mod architecture;
pub mod backbone;
pub mod descriptor;
pub mod generator;
pub mod loss;

pub use architecture::{
    Architecture, CommonEdges, CommonEdgesConfig, DoubleSiamese, DoubleSiameseConfig,
};
pub use backbone::{MobileNetUNet, MobileNetV2};
pub use descriptor::{centred_unit_rows, info_nce_loss, DescriptorHead, DescriptorHeadConfig};
pub use generator::{Generator, GeneratorConfig, ImageBackbone};
pub use loss::{
    balanced_bce, common_edges_loss, common_edges_loss_with, dice_loss, double_siamese_loss,
    tversky_loss, CommonEdgesLoss, CrossDirection, DoubleSiameseLoss, EdgeLoss, Norm,
    TVERSKY_FALSE_EDGE_WEIGHT,
};

#[cfg(test)]
mod tests;
