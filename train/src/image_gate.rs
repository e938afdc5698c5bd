//! The gate of a Canny-gated image CR (`model.image_cr = "canny_gated"`): the image's own soft
//! Canny edges, which the image network's output multiplies, in training and in inference alike.

use commonrep_data::preprocess::CannyParams;
use commonrep_data::targets::soft_canny;
use commonrep_data::ImageF32;

use crate::config::{ImageCr, TrainConfig};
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

    /// The gates of grey samples of `width` x `height` laid end to end in `images` (a batch).
    pub fn of_samples(&self, images: &[f32], width: usize, height: usize) -> Result<Vec<f32>> {
        let pixels = width * height;
        if pixels == 0 || !images.len().is_multiple_of(pixels) {
            return Err(TrainError::Model(format!(
                "{} values are no whole number of {width}x{height} samples",
                images.len()
            )));
        }
        let mut gates = Vec::with_capacity(images.len());
        for sample in images.chunks_exact(pixels) {
            let grey = ImageF32::from_vec(width as u32, height as u32, sample.to_vec())?;
            gates.extend_from_slice(&self.of_image(&grey).data);
        }
        Ok(gates)
    }
}
