//! The losses of docs/architecture.md, "Samples, networks and losses". `||a - b||` is a per-sample distance over pixels, averaged
//! over the batch; with the default `l1_mean` it is the Manhattan distance divided by the pixel
//! count, so it lives in [0, 1] like the Chebyshev `delta`.

use burn::prelude::*;
use serde::{Deserialize, Serialize};

/// The image-comparison norm (config `loss.norm`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Norm {
    /// Mean absolute difference over pixels (default).
    #[default]
    L1Mean,
    /// Sum of absolute differences over pixels.
    L1Sum,
    /// Mean squared difference over pixels.
    L2Mean,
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
    /// The loss minimised: the sum of the four terms.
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

/// The Double Siamese loss of a batch: CRs `k1x` of the images and `k2x` of the depth maps of
/// pair member x, `delta` per pair (shape `[batch]`), distances by `norm`.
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
    /// The loss minimised: `cross_weight * cross + image_edge + depth_edge`.
    pub total: Tensor<1>,
    /// `||k1 - k2||`.
    pub cross: Tensor<1>,
    /// `||k1 - edge||`.
    pub image_edge: Tensor<1>,
    /// `||k2 - edge||`.
    pub depth_edge: Tensor<1>,
}

/// The paper's Common Edges loss: CRs `k1` (image) and `k2` (depth) against the edge target,
/// every term by `norm`, the cross term unweighted.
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

/// How the Common Edges edge terms compare a CR with the edge target (config `loss.edge_loss`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EdgeLoss {
    /// The paper: the configured `Norm`.
    #[default]
    Norm,
    /// Class-balanced binary cross-entropy (HED, Xie and Tu 2015), with the class weights
    /// rescaled to a mean of 1 per pixel: unscaled, the edge terms' gradients are about p(1-p)
    /// times the cross term's, and the cross term then holds both networks at one constant.
    BalancedBce,
    /// The Dice loss, one minus the soft Dice coefficient (Milletari et al. 2016), per sample:
    /// a false edge costs as much as a missed one relative to the target's edges, where the
    /// balanced BCE weighs a missed edge pixel about `(1 - b) / b` times a false one (19 times
    /// at 5 % edges), so that the networks draw thick bands and texture.
    Dice,
    /// Dice plus the balanced BCE, equally weighted: crisp boundaries from the Dice term with
    /// the BCE's per-pixel gradient (Deng et al., "Learning to predict crisp boundaries",
    /// ECCV 2018).
    DiceBce,
    /// The Tversky loss (Salehi et al. 2017), a Dice that weighs false edges
    /// [`TVERSKY_FALSE_EDGE_WEIGHT`] and missed ones the rest: it asks for more precision
    /// than Dice, so fewer texture edges that the other sensor cannot see.
    Tversky,
}

/// The Tversky loss's weight on false edges (missed edges weigh one minus it; 0.5 is the
/// Dice coefficient with linear sums).
pub const TVERSKY_FALSE_EDGE_WEIGHT: f32 = 0.7;

/// Keeps the Dice coefficient defined on an empty target and an all-zero prediction.
const DICE_EPSILON: f32 = 1.0;

/// Per-sample Dice loss of `pred` in [0, 1] against a soft `target` in [0, 1]:
/// `1 - (2 sum(p y) + e) / (sum(p^2) + sum(y^2) + e)` with `e = DICE_EPSILON` (so a sample
/// without edges whose prediction is empty costs 0). Shape `[batch]`.
pub fn dice_loss(pred: Tensor<4>, target: Tensor<4>) -> Tensor<1> {
    let n = pred.dims()[0];
    let p = pred.reshape([n as i32, -1]);
    let y = target.reshape([n as i32, -1]);
    let overlap = (p.clone() * y.clone()).sum_dim(1) * 2.0 + DICE_EPSILON;
    let size = (p.clone() * p).sum_dim(1) + (y.clone() * y).sum_dim(1) + DICE_EPSILON;
    (overlap / size).neg().add_scalar(1.0).reshape([n])
}

/// Per-sample Tversky loss of `pred` in [0, 1] against a soft `target` in [0, 1]:
/// `1 - (tp + e) / (tp + a fp + (1 - a) fn + e)` with `tp = sum(p y)`, `fp = sum(p (1 - y))`,
/// `fn = sum((1 - p) y)`, `a = TVERSKY_FALSE_EDGE_WEIGHT` and `e = DICE_EPSILON`. Shape
/// `[batch]`.
pub fn tversky_loss(pred: Tensor<4>, target: Tensor<4>) -> Tensor<1> {
    let n = pred.dims()[0];
    let p = pred.reshape([n as i32, -1]);
    let y = target.reshape([n as i32, -1]);
    let tp = (p.clone() * y.clone()).sum_dim(1);
    let false_edges = (p.clone() * (y.clone().neg() + 1.0)).sum_dim(1);
    let missed = ((p.neg() + 1.0) * y).sum_dim(1);
    let a = TVERSKY_FALSE_EDGE_WEIGHT;
    let size = tp.clone() + false_edges * a + missed * (1.0 - a) + DICE_EPSILON;
    ((tp + DICE_EPSILON) / size)
        .neg()
        .add_scalar(1.0)
        .reshape([n])
}

/// Keeps `ln` finite on saturated sigmoid outputs.
const BCE_EPSILON: f32 = 1e-6;
/// Bounds the class weights of a target with (almost) no edges or no background.
const MIN_CLASS_SHARE: f32 = 1e-3;

/// Per-sample class-balanced BCE of `pred` in (0, 1) against a soft `target` in [0, 1]: with
/// `b` the target's mean (its edge share), edge pixels weigh `0.5 / b` and the rest
/// `0.5 / (1 - b)`, so the weights average 1 and both classes carry half the loss. Shape
/// `[batch]`.
pub fn balanced_bce(pred: Tensor<4>, target: Tensor<4>) -> Tensor<1> {
    let n = pred.dims()[0];
    let p = pred
        .reshape([n as i32, -1])
        .clamp(BCE_EPSILON, 1.0 - BCE_EPSILON);
    let y = target.reshape([n as i32, -1]);
    let share = y
        .clone()
        .mean_dim(1)
        .clamp(MIN_CLASS_SHARE, 1.0 - MIN_CLASS_SHARE);
    let w_pos = share.clone().recip() * 0.5;
    let w_neg = (share.neg() + 1.0).recip() * 0.5;
    let positive = y.clone() * p.clone().log() * w_pos;
    let negative = (y.neg() + 1.0) * (p.neg() + 1.0).log() * w_neg;
    (positive + negative).mean_dim(1).neg().reshape([n])
}

/// Which network the Common Edges cross term trains (config `loss.cross_direction`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CrossDirection {
    /// The paper: both CRs are pulled towards each other.
    #[default]
    Mutual,
    /// Only the image CR is pulled towards the depth CR, which is a fixed target for it (its
    /// gradient stops there): the depth network, which carries to new drives, teaches the image
    /// network, which does not, and a strong cross term cannot drag the depth CR towards image
    /// texture or both towards one constant.
    ImageFollowsDepth,
}

/// The Common Edges loss with a choice of edge term and a weight and direction on the cross
/// term.
pub fn common_edges_loss_with(
    k1: Tensor<4>,
    k2: Tensor<4>,
    edges: Tensor<4>,
    norm: Norm,
    edge_loss: EdgeLoss,
    cross_weight: f32,
    direction: CrossDirection,
) -> CommonEdgesLoss {
    let teacher = match direction {
        CrossDirection::Mutual => k2.clone(),
        CrossDirection::ImageFollowsDepth => k2.clone().detach(),
    };
    let cross = distance(k1.clone(), teacher, norm).mean();
    let edge = |k: Tensor<4>, e: Tensor<4>| match edge_loss {
        EdgeLoss::Norm => distance(k, e, norm).mean(),
        EdgeLoss::BalancedBce => balanced_bce(k, e).mean(),
        EdgeLoss::Dice => dice_loss(k, e).mean(),
        EdgeLoss::DiceBce => (dice_loss(k.clone(), e.clone()) + balanced_bce(k, e)).mean(),
        EdgeLoss::Tversky => tversky_loss(k, e).mean(),
    };
    let image_edge = edge(k1, edges.clone());
    let depth_edge = edge(k2, edges);
    let total = cross.clone() * cross_weight + image_edge.clone() + depth_edge.clone();
    CommonEdgesLoss {
        total,
        cross,
        image_edge,
        depth_edge,
    }
}
