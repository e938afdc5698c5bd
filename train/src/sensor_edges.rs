//! CRs made with a sensor's own edges, in training and in inference alike: the gate of a
//! Canny-gated image CR (`model.image_cr = "canny_gated"`), the image's soft Canny edges that
//! the image network's output multiplies; and the depth CR that is the depth input's soft
//! discontinuities (`model.depth_cr = "depth_edges"`), with no network.

use commonrep_data::preprocess::{decode_depth, CannyParams, DepthEncoding};
use commonrep_data::targets::{soft_canny, soft_depth_edges};
use commonrep_data::{DepthRange, ImageF32};

use crate::config::{DepthCr, ImageCr, TrainConfig};
use crate::error::{Result, TrainError};

/// The soft Canny edges of the network's grey input, made with the run's Canny settings and
/// softened as its target is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageGate {
    canny: CannyParams,
    soft_sigma: f32,
}

impl ImageGate {
    /// The run's gate, if its image CR is gated.
    pub fn of(config: &TrainConfig) -> Option<ImageGate> {
        (config.model.image_cr == ImageCr::CannyGated).then(|| ImageGate {
            canny: config.data.canny.params(),
            soft_sigma: config.data.target.soft_sigma,
        })
    }

    /// The gate of one grey input.
    pub fn of_image(&self, grey: &ImageF32) -> ImageF32 {
        soft_canny(grey, &self.canny, self.soft_sigma)
    }

    /// The gates of grey samples of `width` x `height` laid end to end (a batch).
    pub fn of_samples(&self, images: &[f32], width: usize, height: usize) -> Result<Vec<f32>> {
        per_sample(images, width, height, |grey| self.of_image(grey))
    }
}

/// The depth CR made from the network's encoded depth input alone: decoded to metres, its
/// discontinuities found as the target's are and softened as the target is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthEdges {
    encoding: DepthEncoding,
    range: DepthRange,
    depth_step: f32,
    soft_sigma: f32,
}

impl DepthEdges {
    /// The run's depth-edge CR, if its depth CR is made so.
    pub fn of(config: &TrainConfig) -> Result<Option<DepthEdges>> {
        if config.model.depth_cr != DepthCr::DepthEdges {
            return Ok(None);
        }
        let d = &config.data;
        Ok(Some(DepthEdges {
            encoding: d.depth_encoding,
            range: DepthRange::new(d.min_depth, d.max_depth)?,
            depth_step: d.target.depth_step,
            soft_sigma: d.target.soft_sigma,
        }))
    }

    /// The CR of one encoded depth input.
    pub fn of_depth(&self, encoded: &ImageF32) -> ImageF32 {
        let depth = decode_depth(encoded, self.encoding, &self.range);
        soft_depth_edges(&depth, self.depth_step, self.soft_sigma)
    }

    /// The CRs of encoded depth samples of `width` x `height` laid end to end (a batch).
    pub fn of_samples(&self, depths: &[f32], width: usize, height: usize) -> Result<Vec<f32>> {
        per_sample(depths, width, height, |depth| self.of_depth(depth))
    }
}

/// `make` applied to each `width` x `height` sample of a batch, the results end to end.
fn per_sample(
    samples: &[f32],
    width: usize,
    height: usize,
    make: impl Fn(&ImageF32) -> ImageF32,
) -> Result<Vec<f32>> {
    let pixels = width * height;
    if pixels == 0 || !samples.len().is_multiple_of(pixels) {
        return Err(TrainError::Model(format!(
            "{} values are no whole number of {width}x{height} samples",
            samples.len()
        )));
    }
    let mut out = Vec::with_capacity(samples.len());
    for sample in samples.chunks_exact(pixels) {
        let one = ImageF32::from_vec(width as u32, height as u32, sample.to_vec())?;
        out.extend_from_slice(&make(&one).data);
    }
    Ok(out)
}
