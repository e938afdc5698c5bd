//! A trained run opened for inference: its config and weights on a chosen backend, and the CR
//! of an image or of a depth map.

use std::path::Path;

use burn::prelude::*;
use image::RgbImage;

use commonrep_data::image_io::rgb_to_gray;
use commonrep_data::preprocess::encode_depth;
use commonrep_data::raster::{fit_gray, fit_rgb};
use commonrep_data::{DepthMap, DepthRange, FitToSize, ImageF32};

use crate::backend::Backend;
use crate::checkpoint;
use crate::config::TrainConfig;
use crate::data::PreparedFrame;
use crate::error::{Result, TrainError};
use crate::network::Network;
use crate::sensor_edges::{DepthEdges, ImageGate};
use crate::training::CONFIG_FILE;

/// Frames per forward pass where many CRs are computed at once (the evaluation): enough to fill
/// both cores on the networks' deep, small levels, few enough that a 496x144 batch's
/// activations stay in the low hundreds of MB (335 MB peak for a whole evaluation).
pub const INFER_BATCH: usize = 8;

/// One sample of a network input, all planes of one size: a grey image or an encoded depth
/// map (one plane), or a colour image's red, green and blue planes (`data.colour`).
pub trait NetworkInput {
    /// The sample's planes, in channel order.
    fn planes(&self) -> &[ImageF32];
}

impl NetworkInput for ImageF32 {
    fn planes(&self) -> &[ImageF32] {
        std::slice::from_ref(self)
    }
}

impl NetworkInput for [ImageF32; 3] {
    fn planes(&self) -> &[ImageF32] {
        self
    }
}

/// A trained run opened for inference on one backend.
pub struct Run {
    /// The run's resolved config (its `config.toml`).
    pub config: TrainConfig,
    /// The checkpoint's network, in inference mode ([`Network::valid`]).
    pub network: Network,
    /// The backend's device, without autodiff.
    pub device: Device,
    /// The backend the device belongs to.
    pub backend: Backend,
    /// Further runs' networks whose CRs are averaged with this run's (an ensemble).
    members: Vec<Network>,
    /// Average each CR with the mirrored CR of the mirrored input (test-time flip averaging).
    flip_average: bool,
    /// The gate of a Canny-gated image CR (`model.image_cr`), which multiplies the image CRs.
    image_gate: Option<ImageGate>,
    /// The depth CR when it is the depth's own edges (`model.depth_cr`): no network.
    depth_edges: Option<DepthEdges>,
}

/// Whether two runs prepare their networks' inputs alike, so that their CRs of one frame can be
/// averaged: the first setting they differ in, with both values.
fn input_mismatch(a: &TrainConfig, b: &TrainConfig) -> Option<(&'static str, String, String)> {
    let (a, b) = (&a.data, &b.data);
    let keys: [(&'static str, String, String); 7] = [
        ("data.width", a.width.to_string(), b.width.to_string()),
        ("data.height", a.height.to_string(), b.height.to_string()),
        (
            "data.depth_encoding",
            format!("{:?}", a.depth_encoding),
            format!("{:?}", b.depth_encoding),
        ),
        (
            "data.min_depth",
            a.min_depth.to_string(),
            b.min_depth.to_string(),
        ),
        (
            "data.max_depth",
            a.max_depth.to_string(),
            b.max_depth.to_string(),
        ),
        ("data.densify", a.densify.to_string(), b.densify.to_string()),
        ("data.colour", a.colour.to_string(), b.colour.to_string()),
    ];
    keys.into_iter().find(|(_, x, y)| x != y)
}

impl Run {
    /// Opens a run directory: `config.toml` and the checkpoint's weights.
    pub fn open(run_dir: &Path, backend: Backend) -> Result<Run> {
        let config = TrainConfig::load(&run_dir.join(CONFIG_FILE), &[])?;
        let dir = checkpoint::find(run_dir).ok_or_else(|| TrainError::Checkpoint {
            path: run_dir.to_path_buf(),
            message: "no checkpoint (model weights) in this run directory".into(),
        })?;
        let device = backend.device();
        let template = Network::init(&config.model, &device);
        let (network, _) = checkpoint::load_network(&dir, &config.model, template)?;
        Ok(Run {
            image_gate: ImageGate::of(&config),
            depth_edges: DepthEdges::of(&config)?,
            config,
            network: network.valid(),
            device,
            backend,
            members: Vec::new(),
            flip_average: false,
        })
    }

    /// Adds another run's networks to an ensemble: every CR becomes the mean of the members'
    /// CRs. Its inputs must be prepared as this run's (size, depth encoding and range,
    /// densification); an error naming both runs otherwise.
    pub fn add_member(&mut self, run_dir: &Path) -> Result<()> {
        let other = Run::open(run_dir, self.backend)?;
        if let Some((key, mine, theirs)) = input_mismatch(&self.config, &other.config) {
            return Err(TrainError::Checkpoint {
                path: run_dir.to_path_buf(),
                message: format!(
                    "cannot join the ensemble: its {key} is {theirs}, the first run's is {mine}"
                ),
            });
        }
        let (mine, theirs) = (&self.config.model, &other.config.model);
        for (key, a, b) in [
            ("model.image_cr", mine.image_cr.key(), theirs.image_cr.key()),
            ("model.depth_cr", mine.depth_cr.key(), theirs.depth_cr.key()),
        ] {
            if a != b {
                return Err(TrainError::Checkpoint {
                    path: run_dir.to_path_buf(),
                    message: format!(
                        "cannot join the ensemble: its {key} is {b}, the first run's is {a}"
                    ),
                });
            }
        }
        if other.size_multiple() != self.size_multiple() {
            return Err(TrainError::Checkpoint {
                path: run_dir.to_path_buf(),
                message: format!(
                    "cannot join the ensemble: its networks take sides in multiples of {}, the \
                     first run's in multiples of {}",
                    other.size_multiple(),
                    self.size_multiple()
                ),
            });
        }
        self.members.push(other.network);
        Ok(())
    }

    /// Whether every network of the run (and of its ensemble) has batch norm.
    pub fn has_batch_norm(&self) -> bool {
        self.network.has_batch_norm() && self.members.iter().all(Network::has_batch_norm)
    }

    /// How many runs' networks make each CR (1 without an ensemble).
    pub fn ensemble_size(&self) -> usize {
        1 + self.members.len()
    }

    /// Test-time flip averaging: each CR becomes the mean of the network's CR and the mirrored
    /// CR of the mirrored input (the networks trained on mirrored crops).
    pub fn set_flip_average(&mut self, on: bool) {
        self.flip_average = on;
    }

    /// Whether CRs are flip-averaged.
    pub fn flip_average(&self) -> bool {
        self.flip_average
    }

    fn size(&self) -> (u32, u32) {
        (self.config.data.width, self.config.data.height)
    }

    /// Input sides must be multiples of this: 2^levels.
    pub fn size_multiple(&self) -> u32 {
        self.config.model.generator.size_multiple() as u32
    }

    /// Whether the image network takes colour images (`data.colour`) rather than grey ones.
    pub fn takes_colour(&self) -> bool {
        self.config.data.colour
    }

    /// The CR of an input: a camera image (`image_side`: grey, or colour planes for a run
    /// that [takes colour](Self::takes_colour)) or an encoded depth map.
    ///
    /// The networks are fully convolutional, so any size whose sides are multiples of
    /// 2^levels runs (localisation renders a map wider than the view); the training size is
    /// the one the weights were fitted at.
    pub fn generate<I: NetworkInput + ?Sized>(
        &self,
        input: &I,
        image_side: bool,
    ) -> Result<ImageF32> {
        let mut crs = self.generate_batch(&[input], image_side)?;
        crs.pop()
            .ok_or_else(|| TrainError::Model("the network gave no CR".into()))
    }

    /// The CRs of several inputs of one size in one forward pass (the evaluation's frames):
    /// the same CRs as one `generate` each, as the networks in inference mode treat every
    /// sample on its own, in fewer and larger products.
    pub fn generate_batch<I: NetworkInput + ?Sized>(
        &self,
        inputs: &[&I],
        image_side: bool,
    ) -> Result<Vec<ImageF32>> {
        if inputs.is_empty() {
            return Ok(Vec::new());
        }
        let (w, h) = self.check_inputs(inputs, image_side)?;
        if let (Some(edges), false) = (&self.depth_edges, image_side) {
            return Ok(inputs
                .iter()
                .map(|d| edges.of_depth(&d.planes()[0]))
                .collect());
        }
        let x = self.stack(inputs);
        let (w, h) = (w as usize, h as usize);
        let pixels = h * w;
        let gate = match (&self.image_gate, image_side) {
            (Some(gate), true) => {
                // One plane, as `check_inputs` ensures: the config gates grey images only.
                let gates: Vec<ImageF32> = inputs
                    .iter()
                    .map(|i| gate.of_image(&i.planes()[0]))
                    .collect();
                Some(self.stack(&gates.iter().collect::<Vec<_>>()))
            }
            _ => None,
        };
        let passes = self.ensemble_size() * if self.flip_average { 2 } else { 1 };
        let data = self.backend.run(|| {
            let cr_of = |network: &Network| {
                let (image, depth) = network.generators();
                let generator = if image_side { image } else { depth };
                let cr = generator.forward(x.clone());
                if self.flip_average {
                    cr + generator.forward(x.clone().flip([3])).flip([3])
                } else {
                    cr
                }
            };
            let total = self
                .members
                .iter()
                .fold(cr_of(&self.network), |total, member| total + cr_of(member));
            let mean = total / passes as f32;
            match gate {
                Some(gate) => mean * gate,
                None => mean,
            }
            .try_into_vec_as::<f32>()
            .map_err(|e| TrainError::Model(format!("{e:?}")))
        })?;
        data.chunks_exact(pixels)
            .map(|one| Ok(ImageF32::from_vec(w as u32, h as u32, one.to_vec())?))
            .collect()
    }

    /// Replaces the networks' batch norm statistics, the training's moving averages, by the
    /// exact statistics of these inputs: grey images for the image network, encoded depth maps
    /// for the depth network, each list of one size (test-time adaptation to new data; no
    /// weight changes, and the two sensors' inputs are not paired). An error if the networks
    /// have no batch norm or a list is empty.
    pub fn recalibrate_batch_norm<I: NetworkInput + ?Sized>(
        &mut self,
        images: &[&I],
        depths: &[&ImageF32],
    ) -> Result<()> {
        if !self.has_batch_norm() {
            return Err(TrainError::Model(
                "the run's networks have no batch norm whose statistics could be recalibrated"
                    .into(),
            ));
        }
        let image_batches = self.input_batches(images, true)?;
        let depth_batches = self.input_batches(depths, false)?;
        let (network, members) = (self.network.clone(), std::mem::take(&mut self.members));
        let recalibrated = self.backend.run(|| {
            let recalibrate =
                |n: Network| n.recalibrate_batch_norm(image_batches.clone(), depth_batches.clone());
            let members: Vec<Network> = members.into_iter().map(recalibrate).collect();
            (recalibrate(network), members)
        });
        (self.network, self.members) = recalibrated;
        Ok(())
    }

    /// Inputs of one size, at least one, as one `[n, planes, h, w]` tensor on the run's device.
    fn input_tensor<I: NetworkInput + ?Sized>(
        &self,
        inputs: &[&I],
        image_side: bool,
    ) -> Result<Tensor<4>> {
        self.check_inputs(inputs, image_side)?;
        Ok(self.stack(inputs))
    }

    /// The common size (width, height) of inputs the networks can take: at least one, all of
    /// one size, sides multiples of 2^levels, with the planes the side's network takes (three
    /// for the image side of a run that takes colour, else one).
    fn check_inputs<I: NetworkInput + ?Sized>(
        &self,
        inputs: &[&I],
        image_side: bool,
    ) -> Result<(u32, u32)> {
        if inputs.is_empty() {
            return Err(TrainError::Model("an empty batch of CR inputs".into()));
        }
        let wanted = if image_side && self.takes_colour() {
            3
        } else {
            1
        };
        let what = |n: usize| match n {
            1 => "one plane (grey or depth)",
            3 => "three colour planes",
            _ => "another number of planes",
        };
        if let Some(bad) = inputs.iter().find(|i| i.planes().len() != wanted) {
            return Err(TrainError::Model(format!(
                "the {} network takes {} (`data.colour = {}`), the input has {}",
                if image_side { "image" } else { "depth" },
                what(wanted),
                self.takes_colour(),
                what(bad.planes().len())
            )));
        }
        let planes: Vec<&ImageF32> = inputs.iter().flat_map(|i| i.planes()).collect();
        let first = planes[0];
        let (w, h) = (first.width, first.height);
        let multiple = self.size_multiple();
        if w == 0 || h == 0 || w % multiple != 0 || h % multiple != 0 {
            let (tw, th) = self.size();
            return Err(TrainError::Model(format!(
                "input is {w}x{h}: its sides must be multiples of 2^levels = {multiple} \
                 (the network was trained at {tw}x{th})"
            )));
        }
        if let Some(other) = planes.iter().find(|i| (i.width, i.height) != (w, h)) {
            return Err(TrainError::Model(format!(
                "a batch of CR inputs mixes {w}x{h} and {}x{}",
                other.width, other.height
            )));
        }
        Ok((w, h))
    }

    /// Inputs of one size and plane count, at least one (as
    /// [`check_inputs`](Self::check_inputs) ensures), as one `[n, planes, h, w]` tensor on the
    /// run's device.
    fn stack<I: NetworkInput + ?Sized>(&self, inputs: &[&I]) -> Tensor<4> {
        let first = &inputs[0].planes()[0];
        let (w, h) = (first.width as usize, first.height as usize);
        let c = inputs[0].planes().len();
        let mut data = Vec::with_capacity(w * h * c * inputs.len());
        for plane in inputs.iter().flat_map(|i| i.planes()) {
            data.extend_from_slice(&plane.data);
        }
        Tensor::<4>::from_data(TensorData::new(data, [inputs.len(), c, h, w]), &self.device)
    }

    /// Inputs of one size as tensors of at most [`INFER_BATCH`] samples.
    fn input_batches<I: NetworkInput + ?Sized>(
        &self,
        inputs: &[&I],
        image_side: bool,
    ) -> Result<Vec<Tensor<4>>> {
        if inputs.is_empty() {
            return Err(TrainError::Model(
                "no inputs to compute statistics from".into(),
            ));
        }
        inputs
            .chunks(INFER_BATCH)
            .map(|chunk| self.input_tensor(chunk, image_side))
            .collect()
    }

    /// The CR of a camera image of any size (grey, or colour for a run that takes colour,
    /// fitted to the network size; colour as training prepares it).
    pub fn image_cr(&self, image: &RgbImage) -> Result<ImageF32> {
        let (w, h) = self.size();
        let fit = FitToSize::new(image.width(), image.height(), w, h)?;
        if self.takes_colour() {
            return self.generate(&ImageF32::planes_of_rgb8(&fit_rgb(image, &fit)?), true);
        }
        let grey = fit_gray(&ImageF32::from_gray8(&rgb_to_gray(image)), &fit)?;
        self.generate(&grey, true)
    }

    /// The image CR and the depth CR of each prepared frame, in batches of [`INFER_BATCH`]
    /// frames (the evaluation's test frames, the descriptor head's training frames).
    pub fn frame_crs(&self, frames: &[PreparedFrame]) -> Result<Vec<(ImageF32, ImageF32)>> {
        let mut out = Vec::with_capacity(frames.len());
        for chunk in frames.chunks(INFER_BATCH) {
            let images: Vec<_> = chunk.iter().map(|p| p.camera_input()).collect();
            let depths: Vec<&ImageF32> = chunk.iter().map(|p| &p.depth).collect();
            let crs = self
                .generate_batch(&images, true)?
                .into_iter()
                .zip(self.generate_batch(&depths, false)?);
            out.extend(crs);
        }
        Ok(out)
    }

    /// The CR of a metric depth map already rendered at the network size.
    pub fn depth_cr(&self, depth: &DepthMap) -> Result<ImageF32> {
        let d = &self.config.data;
        let range = DepthRange::new(d.min_depth, d.max_depth)?;
        self.generate(&encode_depth(depth, d.depth_encoding, &range), false)
    }
}
