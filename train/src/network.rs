//! The network of a run: either architecture, built from the config, with one training step and
//! one evaluation of the loss for each.

use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use burn::store::RecordError;

use commonrep_model::{
    common_edges_loss_with, double_siamese_loss, Architecture, CommonEdges, CommonEdgesConfig,
    DoubleSiamese, DoubleSiameseConfig,
};

use crate::config::{LossConfig, ModelConfig};
use crate::data::{EdgeBatch, PairBatch};
use crate::error::{Result, TrainError};

/// The network of a run, of either architecture.
#[derive(Debug, Clone)]
pub enum Network {
    /// Double Siamese: trained on frame pairs.
    DoubleSiamese(DoubleSiamese),
    /// Common Edges: trained to regress an edge target.
    CommonEdges(CommonEdges),
}

/// A batch of either kind.
pub enum Batch {
    /// Frame pairs, for Double Siamese.
    Pairs(PairBatch),
    /// Single samples with edge targets, for Common Edges.
    Edges(EdgeBatch),
}

/// Loss terms of one evaluation, named for the metrics log.
#[derive(Debug, Clone, PartialEq)]
pub struct LossTerms {
    /// The total loss, the one optimised.
    pub total: f32,
    /// Each term with its name (`Architecture::term_names`), in the order of `metrics.csv`.
    pub terms: Vec<(&'static str, f32)>,
}

fn images(data: &[f32], n: usize, h: usize, w: usize, device: &Device) -> Tensor<4> {
    Tensor::<4>::from_data(TensorData::new(data.to_vec(), [n, 1, h, w]), device)
}

/// Reads the total and the terms back in one transfer (one device sync per step, which
/// matters on wgpu), keeping the total as a graph for `backward`. A failed read-back is an
/// error, so no made-up number reaches `metrics.csv`.
fn read_terms(
    architecture: Architecture,
    total: Tensor<1>,
    terms: Vec<Tensor<1>>,
) -> Result<(Tensor<1>, LossTerms)> {
    let all = Tensor::cat(terms.into_iter().chain([total.clone()]).collect(), 0);
    let values = all
        .try_into_vec_as::<f32>()
        .map_err(|e| TrainError::Device(format!("reading the loss back: {e:?}")))?;
    let names = architecture.term_names();
    let total_value = *values.get(names.len()).ok_or_else(|| {
        TrainError::Device(format!(
            "the loss read back holds {} values, {} expected",
            values.len(),
            names.len() + 1
        ))
    })?;
    let terms = names.iter().copied().zip(values).collect();
    Ok((
        total,
        LossTerms {
            total: total_value,
            terms,
        },
    ))
}

impl Network {
    /// A fresh network of the config's architecture, its weights drawn now from the device's seed.
    pub fn init(m: &ModelConfig, device: &Device) -> Network {
        let g = m.generator.clone();
        let backbone = m.image_backbone_kind();
        let net = match m.architecture {
            Architecture::CommonEdges => Network::CommonEdges(
                CommonEdgesConfig::new(g).init_with_image_backbone(backbone, device),
            ),
            Architecture::DoubleSiamese => Network::DoubleSiamese(
                DoubleSiameseConfig::new(g).init_with_image_backbone(backbone, device),
            ),
        };
        // Parameters initialise lazily at first use; draw them now, in a fixed order, so the
        // seed alone decides the weights.
        let _ = net.to_bytes();
        net
    }

    /// The weights as Burn record bytes (a checkpoint's `model.bpk`).
    pub fn to_bytes(&self) -> std::result::Result<Vec<u8>, RecordError> {
        let bytes = match self {
            Network::DoubleSiamese(m) => m.clone().into_record().into_bytes()?,
            Network::CommonEdges(m) => m.clone().into_record().into_bytes()?,
        };
        Ok(bytes.to_vec())
    }

    /// Loads weights saved by `to_bytes`; an architecture mismatch is an error, not a panic.
    pub fn load_bytes(self, bytes: Vec<u8>) -> std::result::Result<Network, RecordError> {
        let record =
            burn::store::ModuleRecord::from_bytes(burn::tensor::Bytes::from_bytes_vec(bytes))?;
        Ok(match self {
            Network::DoubleSiamese(m) => Network::DoubleSiamese(m.try_load_record(record)?),
            Network::CommonEdges(m) => Network::CommonEdges(m.try_load_record(record)?),
        })
    }

    /// The same network for inference: no autodiff, batch norm on running statistics.
    pub fn valid(&self) -> Network {
        match self {
            Network::DoubleSiamese(m) => Network::DoubleSiamese(m.valid()),
            Network::CommonEdges(m) => Network::CommonEdges(m.valid()),
        }
    }

    /// Whether the generators have batch norm (whose statistics
    /// [`recalibrate_batch_norm`](Self::recalibrate_batch_norm) replaces).
    pub fn has_batch_norm(&self) -> bool {
        let (image, depth) = self.generators();
        image.has_batch_norm() || depth.has_batch_norm()
    }

    /// Both generators' batch norm statistics recomputed, the image generator's from
    /// `image_batches` and the depth generator's from `depth_batches` (each sensor on its own:
    /// no pairing between them is used), in inference mode.
    pub fn recalibrate_batch_norm(
        self,
        image_batches: impl IntoIterator<Item = Tensor<4>>,
        depth_batches: impl IntoIterator<Item = Tensor<4>>,
    ) -> Network {
        match self {
            Network::DoubleSiamese(mut m) => {
                m.image = m.image.recalibrate_batch_norm(image_batches);
                m.depth = m.depth.recalibrate_batch_norm(depth_batches);
                Network::DoubleSiamese(m)
            }
            Network::CommonEdges(mut m) => {
                m.image = m.image.recalibrate_batch_norm(image_batches);
                m.depth = m.depth.recalibrate_batch_norm(depth_batches);
                Network::CommonEdges(m)
            }
        }
    }

    /// The network with the image generator's backbone encoder read from the PyTorch file
    /// `weights` (a network without a backbone is an error).
    pub fn with_image_encoder_weights(mut self, weights: &std::path::Path) -> Result<Network> {
        let image = match &mut self {
            Network::DoubleSiamese(m) => &mut m.image,
            Network::CommonEdges(m) => &mut m.image,
        };
        let backbone = image.backbone_mut().ok_or_else(|| {
            TrainError::Config("`model.image_backbone.weights` without a backbone".into())
        })?;
        crate::pretrained::load_mobilenet_v2(&mut backbone.encoder, weights)?;
        Ok(self)
    }

    /// The network with `source`'s depth generator in place of its own (both of one
    /// architecture; the generators' settings are the caller's to check).
    pub fn with_depth_generator_of(self, source: Network) -> Result<Network> {
        match (self, source) {
            (Network::DoubleSiamese(mut m), Network::DoubleSiamese(s)) => {
                m.depth = s.depth;
                Ok(Network::DoubleSiamese(m))
            }
            (Network::CommonEdges(mut m), Network::CommonEdges(s)) => {
                m.depth = s.depth;
                Ok(Network::CommonEdges(m))
            }
            _ => Err(TrainError::Model(
                "the depth generator of the other architecture".into(),
            )),
        }
    }

    /// The image and depth generators.
    pub fn generators(&self) -> (&commonrep_model::Generator, &commonrep_model::Generator) {
        match self {
            Network::DoubleSiamese(m) => (&m.image, &m.depth),
            Network::CommonEdges(m) => (&m.image, &m.depth),
        }
    }

    /// The loss of a batch, as a graph (for `backward`) and as numbers.
    fn loss(
        &self,
        batch: &Batch,
        (h, w): (usize, usize),
        loss: LossConfig,
        device: &Device,
    ) -> Result<(Tensor<1>, LossTerms)> {
        let norm = loss.norm;
        match (self, batch) {
            (Network::DoubleSiamese(m), Batch::Pairs(b)) => {
                let n = b.size;
                let out = m.forward(
                    images(&b.image_1, n, h, w, device),
                    images(&b.image_2, n, h, w, device),
                    images(&b.depth_1, n, h, w, device),
                    images(&b.depth_2, n, h, w, device),
                );
                let delta = Tensor::<1>::from_data(TensorData::new(b.delta.clone(), [n]), device);
                let l = double_siamese_loss(out.k11, out.k12, out.k21, out.k22, delta, norm);
                read_terms(
                    Architecture::DoubleSiamese,
                    l.total,
                    vec![l.cross_1, l.cross_2, l.image_pair, l.depth_pair],
                )
            }
            (Network::CommonEdges(m), Batch::Edges(b)) => {
                let n = b.size;
                let image_input = if b.colour.is_empty() {
                    images(&b.image, n, h, w, device)
                } else {
                    let planes = TensorData::new(b.colour.clone(), [n, 3, h, w]);
                    Tensor::<4>::from_data(planes, device)
                };
                let k1 = m.image.forward(image_input);
                let k1 = if b.image_gate.is_empty() {
                    k1
                } else {
                    k1 * images(&b.image_gate, n, h, w, device)
                };
                // A depth CR made of the depth's own edges has no network to run or train.
                let k2 = if b.depth_cr.is_empty() {
                    m.depth.forward(images(&b.depth, n, h, w, device))
                } else {
                    images(&b.depth_cr, n, h, w, device)
                };
                let l = common_edges_loss_with(
                    k1,
                    k2,
                    images(&b.edges, n, h, w, device),
                    norm,
                    loss.edge_loss,
                    loss.cross_weight,
                    loss.cross_direction,
                );
                read_terms(
                    Architecture::CommonEdges,
                    l.total,
                    vec![l.cross, l.image_edge, l.depth_edge],
                )
            }
            _ => Err(TrainError::Model(
                "a batch of the other architecture's kind".into(),
            )),
        }
    }

    /// The loss without training (validation); `self` should come from `valid()`.
    pub fn evaluate(
        &self,
        batch: &Batch,
        size: (usize, usize),
        loss: LossConfig,
        device: &Device,
    ) -> Result<LossTerms> {
        Ok(self.loss(batch, size, loss, device)?.1)
    }

    /// One optimiser step on a batch; the image generator's pretrainable encoder, when there
    /// is one, steps at `lr * backbone_lr_factor`.
    #[allow(clippy::too_many_arguments)]
    pub fn step(
        self,
        batch: &Batch,
        size: (usize, usize),
        loss: LossConfig,
        lr: f64,
        backbone_lr_factor: f64,
        optim: &mut ModuleOptimizer,
        device: &Device,
    ) -> Result<(Network, LossTerms)> {
        let (loss, terms) = self.loss(batch, size, loss, device)?;
        let mut grads = loss.backward();
        // Adam's steps do not scale with the gradient, so a slower encoder needs a step of its
        // own: its gradients are taken out first, the rest step at the full rate.
        let encoder = self
            .generators()
            .0
            .backbone()
            .map(|b| GradientsParams::from_module(&mut grads, &b.encoder));
        let encoder_lr = lr * backbone_lr_factor;
        let net = match self {
            Network::DoubleSiamese(m) => {
                Network::DoubleSiamese(step_module(optim, m, grads, lr, encoder, encoder_lr))
            }
            Network::CommonEdges(m) => {
                Network::CommonEdges(step_module(optim, m, grads, lr, encoder, encoder_lr))
            }
        };
        Ok((net, terms))
    }
}

/// Steps `m` on `grads` at `lr`, then the encoder's gradients (already taken out of `grads`)
/// at `encoder_lr`.
fn step_module<M: Module>(
    optim: &mut ModuleOptimizer,
    m: M,
    grads: burn::tensor::Gradients,
    lr: f64,
    encoder: Option<GradientsParams>,
    encoder_lr: f64,
) -> M {
    let g = GradientsParams::from_grads(grads, &m);
    let m = optim.step(lr, m, g);
    match encoder {
        Some(e) => optim.step(encoder_lr, m, e),
        None => m,
    }
}
