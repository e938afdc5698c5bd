//! The losses of DESIGN section 4. `||a - b||` is a per-sample distance over pixels, averaged
//! over the batch; with the default `l1_mean` it is the Manhattan distance divided by the pixel
//! count, so it lives in [0, 1] like the Chebyshev `delta`.

use burn::prelude::*;

/// The image-comparison norm.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Norm {
    /// Mean absolute difference over pixels (default).
    L1Mean,
    /// Sum of absolute differences over pixels.
    L1Sum,
    /// Mean squared difference over pixels.
    L2Mean,
}

impl std::str::FromStr for Norm {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "l1_mean" => Ok(Norm::L1Mean),
            "l1_sum" => Ok(Norm::L1Sum),
            "l2_mean" => Ok(Norm::L2Mean),
            _ => Err(format!(
                "norm `{s}` is not `l1_mean`, `l1_sum` or `l2_mean`"
            )),
        }
    }
}

/// Per-sample `||a - b||`: shape `[batch]`.
pub fn distance(a: Tensor<4>, b: Tensor<4>, norm: Norm) -> Tensor<1> {
    let n = a.dims()[0];
    let d = (a - b).reshape([n as i32, -1]);
    let per_sample = match norm {
        Norm::L1Mean => d.abs().mean_dim(1),
        Norm::L1Sum => d.abs().sum_dim(1),
        Norm::L2Mean => d.square().mean_dim(1),
    };
    per_sample.reshape([n])
}

/// The Double Siamese loss and its four terms (each a batch mean, shape `[1]`).
pub struct DoubleSiameseLoss {
    pub total: Tensor<1>,
    /// `||k11 - k21||`: image and depth CR of member 1 agree.
    pub cross_1: Tensor<1>,
    /// `||k12 - k22||`: the same for member 2.
    pub cross_2: Tensor<1>,
    /// `| ||k11 - k12|| - delta |`: image CRs differ as much as the images do.
    pub image_pair: Tensor<1>,
    /// `| ||k21 - k22|| - delta |`: depth CRs differ as much as the images do.
    pub depth_pair: Tensor<1>,
}

pub fn double_siamese_loss(
    k11: Tensor<4>,
    k12: Tensor<4>,
    k21: Tensor<4>,
    k22: Tensor<4>,
    delta: Tensor<1>,
    norm: Norm,
) -> DoubleSiameseLoss {
    let cross_1 = distance(k11.clone(), k21.clone(), norm).mean();
    let cross_2 = distance(k12.clone(), k22.clone(), norm).mean();
    let image_pair = (distance(k11, k12, norm) - delta.clone()).abs().mean();
    let depth_pair = (distance(k21, k22, norm) - delta).abs().mean();
    let total = cross_1.clone() + cross_2.clone() + image_pair.clone() + depth_pair.clone();
    DoubleSiameseLoss {
        total,
        cross_1,
        cross_2,
        image_pair,
        depth_pair,
    }
}

/// The Common Edges loss and its three terms.
pub struct CommonEdgesLoss {
    pub total: Tensor<1>,
    /// `||k1 - k2||`.
    pub cross: Tensor<1>,
    /// `||k1 - edge||`.
    pub image_edge: Tensor<1>,
    /// `||k2 - edge||`.
    pub depth_edge: Tensor<1>,
}

pub fn common_edges_loss(
    k1: Tensor<4>,
    k2: Tensor<4>,
    edges: Tensor<4>,
    norm: Norm,
) -> CommonEdgesLoss {
    let cross = distance(k1.clone(), k2.clone(), norm).mean();
    let image_edge = distance(k1, edges.clone(), norm).mean();
    let depth_edge = distance(k2, edges, norm).mean();
    let total = cross.clone() + image_edge.clone() + depth_edge.clone();
    CommonEdgesLoss {
        total,
        cross,
        image_edge,
        depth_edge,
    }
}
