//! Learned descriptors over a trained run's CRs (issue 11, item 5; docs/manual.md,
//! "Learned descriptors"): the run's networks stay fixed, a small Siamese head
//! ([`commonrep_model::DescriptorHead`]) learns a descriptor per CR pixel from the identity
//! ground truth of same-frame pairs of the run's training frames, and is saved into the run
//! folder as `descriptors/`, where `commonrep eval` finds it and adds a `learned` column.
//!
//! A step draws crops of the image CR and depth CR of training frames (the same window of one
//! frame for both sides, mirrored together), anchors in each crop where either CR draws
//! something, and pulls the two sides' descriptors of each anchor together against every other
//! anchor of the batch (symmetric InfoNCE). Anchors of one frame within a few pixels of each
//! other are left out of each other's negatives. Every step's crops are a function of (seed,
//! step) alone.

use std::path::{Path, PathBuf};

use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use serde::{Deserialize, Serialize};

use commonrep_data::image_io::write_folder_atomic;
use commonrep_data::preprocess::reflect;
use commonrep_data::raster::quantile;
use commonrep_data::sampler::SplitMix64;
use commonrep_data::{FrameRange, ImageF32};
use commonrep_model::{centred_unit_rows, info_nce_loss, DescriptorHead, DescriptorHeadConfig};

use crate::data::{open_source, prepare};
use crate::error::{Result, TrainError};
use crate::inference::Run;
use crate::Backend;

/// The folder of a run that holds its descriptor head.
pub const DESCRIPTOR_DIR: &str = "descriptors";
/// The folder of a run that holds its CR refiner (a head of one dimension trained on patches,
/// [`PatchSampling`]); same files as [`DESCRIPTOR_DIR`].
pub const REFINER_DIR: &str = "refiner";
/// The head's weights (Burn record bytes) in [`DESCRIPTOR_DIR`].
pub const HEAD_FILE: &str = "head.bpk";
/// The settings the head was trained with, and what the training did, in [`DESCRIPTOR_DIR`].
pub const SETTINGS_FILE: &str = "descriptors.json";
/// The loss of every step, in [`DESCRIPTOR_DIR`].
pub const LOSS_FILE: &str = "loss.csv";

/// An anchor's weight is this plus the larger of its two CR values: anchors go mostly where
/// the CRs draw (where the detectors put their keypoints), some anywhere.
const ANCHOR_FLOOR: f32 = 0.05;
/// The most anchors one step may draw in all (`batch_size * anchors`): the exclusion mask and
/// the logits are square in it (4096 anchors: two 64 MiB matrices).
pub const MAX_ANCHORS_PER_STEP: usize = 4096;
/// Bounds on the head's size, so that a setting cannot ask for an unbounded allocation.
pub const MAX_HEAD_WIDTH: usize = 512;
/// See [`MAX_HEAD_WIDTH`].
pub const MAX_HEAD_LAYERS: usize = 16;
/// See [`MAX_HEAD_WIDTH`]: a dilation past this reaches beyond any crop.
pub const MAX_DILATION: usize = 256;
/// Steps between progress lines.
const PROGRESS_INTERVAL: usize = 50;
/// Bounds on a refiner's patch: samples per side and pixels between samples.
pub const MAX_PATCH_SIDE: usize = 15;
/// See [`MAX_PATCH_SIDE`].
pub const MAX_PATCH_STRIDE: usize = 8;
/// A refined CR is its refiner's output stretched from this quantile of the CR's values to
/// [`REFINED_HIGH_QUANTILE`]'s onto [0, 1], so that the 8-bit detectors see its full range
/// whatever scale the refiner's output has (its training is blind to scale).
pub const REFINED_LOW_QUANTILE: f32 = 0.01;
/// See [`REFINED_LOW_QUANTILE`].
pub const REFINED_HIGH_QUANTILE: f32 = 0.99;

/// How a CR refiner describes an anchor: by the `side` x `side` values of its one-channel
/// output around it, `stride` pixels apart, centred and scaled to unit length. Where the
/// descriptor head gives each pixel a vector that only a learned matcher can read, a refiner
/// learns a one-channel image whose patches match across the two CRs, which is what ORB's
/// intensity tests and SIFT's gradients compare.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct PatchSampling {
    /// Samples along each side of the patch (odd, so that the anchor is its centre).
    pub side: usize,
    /// Pixels between neighbouring samples.
    pub stride: usize,
}

impl PatchSampling {
    /// Pixels from the patch's centre to its outermost samples.
    pub fn reach(&self) -> usize {
        self.side / 2 * self.stride
    }
}

/// How a descriptor head is trained (`commonrep descriptors`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DescriptorTraining {
    /// The head's layers and descriptor length.
    pub head: DescriptorHeadConfig,
    /// Optimiser steps.
    pub steps: usize,
    /// Crops per step.
    pub batch_size: usize,
    /// Side of the square crops, pixels.
    pub crop: usize,
    /// Anchors drawn per crop.
    pub anchors: usize,
    /// InfoNCE temperature: cosines are divided by it.
    pub temperature: f32,
    /// Adam's learning rate (constant).
    pub learning_rate: f64,
    /// Anchors of one frame at most this far apart (pixels) are not each other's negatives.
    pub exclusion_px: f32,
    /// At most this many frames of each training source (its first ones).
    pub max_frames: usize,
    /// Each crop of each CR is raised to a power of its own, `exp(u)` with `u` uniform in
    /// `[-jitter, jitter]` (0: off), so that the head does not rely on how bright a line of
    /// one CR is against the other's. A record written before the setting existed had none.
    #[serde(default)]
    pub jitter: f32,
    /// Train a CR refiner instead of a descriptor head: the head's one-dimensional output is
    /// described by patches of it ([`PatchSampling`]). `None` (the default): a descriptor
    /// head.
    #[serde(default)]
    pub patch: Option<PatchSampling>,
    /// Seed of the head's initial weights and of every step's crops.
    pub seed: u64,
}

impl Default for DescriptorTraining {
    fn default() -> Self {
        DescriptorTraining {
            head: DescriptorHeadConfig::new(),
            steps: 600,
            batch_size: 8,
            crop: 64,
            anchors: 128,
            temperature: 0.1,
            learning_rate: 1e-3,
            exclusion_px: 4.0,
            max_frames: 200,
            jitter: 0.5,
            patch: None,
            seed: 0,
        }
    }
}

impl DescriptorTraining {
    /// Pixels of the frame read beyond each side of a crop (and of a whole CR when refined):
    /// a refiner's output is an image the detectors read everywhere, so none of its pixels may
    /// see the convolutions' zero padding, which would draw the same frame around every
    /// refined CR (fixed-pattern matches); the margin is the head's reach, reflected at the
    /// frame's borders. A descriptor head has none: it is read only at ORB's keypoints, which
    /// keep further from the border (ORB's edge threshold) than its reach.
    pub fn context_margin(&self) -> usize {
        match self.patch {
            Some(_) => self.head.dilations.iter().sum(),
            None => 0,
        }
    }

    /// Rejects settings that cannot train, naming the setting.
    pub fn check(&self) -> Result<()> {
        let bad = |key: &str, why: String| Err(TrainError::Config(format!("`{key}` {why}")));
        if self.steps == 0 {
            return bad("steps", "must be at least 1".into());
        }
        if self.batch_size == 0 {
            return bad("batch_size", "must be at least 1".into());
        }
        if self.crop < 8 {
            return bad(
                "crop",
                format!("must be at least 8 pixels, got {}", self.crop),
            );
        }
        if !(2..=1024).contains(&self.anchors) {
            return bad(
                "anchors",
                format!("must be between 2 and 1024, got {}", self.anchors),
            );
        }
        if self.batch_size.saturating_mul(self.anchors) > MAX_ANCHORS_PER_STEP {
            return bad(
                "batch_size",
                format!(
                    "times `anchors` must be at most {MAX_ANCHORS_PER_STEP}, got {} x {}",
                    self.batch_size, self.anchors
                ),
            );
        }
        if !(self.temperature.is_finite() && self.temperature > 0.0) {
            return bad(
                "temperature",
                format!("must be above 0, got {}", self.temperature),
            );
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return bad(
                "learning_rate",
                format!("must be above 0, got {}", self.learning_rate),
            );
        }
        if !(self.exclusion_px.is_finite() && self.exclusion_px >= 0.0) {
            return bad(
                "exclusion_px",
                format!("must be 0 or more, got {}", self.exclusion_px),
            );
        }
        if !(self.jitter.is_finite() && (0.0..=2.0).contains(&self.jitter)) {
            return bad(
                "jitter",
                format!("must be between 0 and 2, got {}", self.jitter),
            );
        }
        if self.max_frames == 0 {
            return bad("max_frames", "must be at least 1".into());
        }
        if let Some(p) = self.patch {
            if p.side % 2 == 0 || !(3..=MAX_PATCH_SIDE).contains(&p.side) {
                return bad(
                    "patch",
                    format!(
                        "needs an odd side of 3 to {MAX_PATCH_SIDE} samples, got {}",
                        p.side
                    ),
                );
            }
            if !(1..=MAX_PATCH_STRIDE).contains(&p.stride) {
                return bad(
                    "patch_stride",
                    format!(
                        "must be between 1 and {MAX_PATCH_STRIDE} pixels, got {}",
                        p.stride
                    ),
                );
            }
            if 2 * p.reach() >= self.crop {
                return bad(
                    "patch",
                    format!(
                        "of {} samples {} px apart spans {} px, more than the crop of {} px",
                        p.side,
                        p.stride,
                        2 * p.reach() + 1,
                        self.crop
                    ),
                );
            }
            if self.head.dimension != 1 {
                return bad(
                    "dimension",
                    format!(
                        "must be 1 for a refiner (`patch`): its one channel is the refined CR, got {}",
                        self.head.dimension
                    ),
                );
            }
        }
        let h = &self.head;
        if h.channels == 0 || h.dimension == 0 || h.dilations.contains(&0) {
            return bad(
                "head",
                "needs channels, a dimension and dilations of at least 1".into(),
            );
        }
        if h.channels > MAX_HEAD_WIDTH
            || h.dimension > MAX_HEAD_WIDTH
            || h.dilations.len() > MAX_HEAD_LAYERS
            || h.dilations.iter().any(|&d| d > MAX_DILATION)
        {
            return bad(
                "head",
                format!(
                    "allows at most {MAX_HEAD_WIDTH} channels and dimensions and {MAX_HEAD_LAYERS} layers of dilation at most {MAX_DILATION}, got {} channels, {} dimensions, dilations {:?}",
                    h.channels, h.dimension, h.dilations
                ),
            );
        }
        Ok(())
    }
}

/// What `descriptors.json` holds: the settings and what the training did.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DescriptorRecord {
    /// The settings of the training.
    pub training: DescriptorTraining,
    /// The image CR / depth CR pairs it drew from.
    pub frames: usize,
    /// The mean loss of the first and of the last [`PROGRESS_INTERVAL`] steps (or fewer).
    pub first_loss: f32,
    /// See `first_loss`.
    pub last_loss: f32,
    /// Wall-clock seconds of the steps (CRs of the training frames not counted).
    pub seconds: f64,
}

impl std::fmt::Display for DescriptorRecord {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let t = &self.training;
        match t.patch {
            Some(p) => write!(
                f,
                "CR refiner ({} px of context, patches of {}x{} samples {} px apart)",
                t.head.receptive_field(),
                p.side,
                p.side,
                p.stride
            )?,
            None => write!(
                f,
                "descriptor head ({} dims, {} px of context)",
                t.head.dimension,
                t.head.receptive_field()
            )?,
        }
        write!(
            f,
            ": {} steps of {} crops of {}x{} px, {} anchors each, from {} frames; loss {:.4} -> {:.4}; {:.0} s",
            t.steps,
            t.batch_size,
            t.crop,
            t.crop,
            t.anchors,
            self.frames,
            self.first_loss,
            self.last_loss,
            self.seconds
        )
    }
}

/// The image CR and depth CR of the first `max_frames` frames of each training source of `run`.
pub fn training_crs(run: &Run, max_frames: usize) -> Result<Vec<(ImageF32, ImageF32)>> {
    let data = &run.config.data;
    let mut out = Vec::new();
    for split in data.train_splits() {
        let seq = open_source(&split.source)?;
        let end = split.frames.end.unwrap_or(seq.len()).min(seq.len());
        let end = end.min(split.frames.start.saturating_add(max_frames));
        let range = FrameRange {
            start: split.frames.start,
            end: Some(end),
        };
        out.extend(run.frame_crs(&prepare(&seq, data, &split.source, range)?)?);
    }
    Ok(out)
}

/// One step's crops and anchors.
#[derive(Debug, Clone, PartialEq)]
pub struct AnchorBatch {
    /// Image CR crops, `[batch, 1, side, side]` flat, `side` the crop and a context margin on
    /// each side ([`DescriptorTraining::context_margin`]).
    pub image: Vec<f32>,
    /// Depth CR crops of the same windows.
    pub depth: Vec<f32>,
    /// Each anchor's pixel in the flat `[batch, side, side]` layout, inside the margin.
    pub pixels: Vec<i64>,
    /// Each anchor's frame and pixel in that frame (before the mirroring).
    pub origins: Vec<(usize, f32, f32)>,
}

/// The crops and anchors of step `step`: a pure function of the seed, the step and the CRs.
pub fn anchor_batch(
    crs: &[(ImageF32, ImageF32)],
    settings: &DescriptorTraining,
    step: usize,
) -> Result<AnchorBatch> {
    let Some((first, _)) = crs.first() else {
        return Err(TrainError::Config(
            "the run's training sources hold no frames to train descriptors on".into(),
        ));
    };
    let (w, h) = (first.width as usize, first.height as usize);
    let c = settings.crop;
    if c > w || c > h {
        return Err(TrainError::Config(format!(
            "`crop` of {c} px does not fit the run's {w}x{h} frames"
        )));
    }
    let m = settings.context_margin();
    let side = c + 2 * m;
    let mut r = SplitMix64::new(
        settings
            .seed
            .wrapping_mul(0x2545_F491_4F6C_DD1D)
            .wrapping_add(step as u64),
    );
    let n = settings.batch_size;
    let mut batch = AnchorBatch {
        image: Vec::with_capacity(n * side * side),
        depth: Vec::with_capacity(n * side * side),
        pixels: Vec::with_capacity(n * settings.anchors),
        origins: Vec::with_capacity(n * settings.anchors),
    };
    let mut weights = vec![0f32; c * c];
    for b in 0..n {
        let k = r.below(crs.len());
        let (x0, y0) = (r.below(w - c + 1), r.below(h - c + 1));
        let mirrored = r.below(2) == 1;
        let j = settings.jitter as f64;
        // Drawn only with jitter on, so that the crops of a run without it stay as they were.
        let (image_power, depth_power) = if j > 0.0 {
            (r.uniform(-j, j).exp() as f32, r.uniform(-j, j).exp() as f32)
        } else {
            (1.0, 1.0)
        };
        // Crop-and-margin coordinates to the frame's; the margin reads the frame beyond the
        // crop, reflected at the frame's borders.
        let frame_x = |x: usize| {
            let centred = x as isize - m as isize;
            let fx = if mirrored {
                (x0 + c - 1) as isize - centred
            } else {
                x0 as isize + centred
            };
            reflect(fx, w as isize) as u32
        };
        let frame_y = |y: usize| reflect((y0 + y) as isize - m as isize, h as isize) as u32;
        let (image, depth) = &crs[k];
        for y in 0..side {
            for x in 0..side {
                let (fx, fy) = (frame_x(x), frame_y(y));
                let (i, d) = (image.get(fx, fy), depth.get(fx, fy));
                let inside = (m..m + c).contains(&x) && (m..m + c).contains(&y);
                if inside {
                    weights[(y - m) * c + (x - m)] = ANCHOR_FLOOR + i.max(d).max(0.0);
                }
                if image_power == 1.0 {
                    batch.image.push(i);
                    batch.depth.push(d);
                } else {
                    batch.image.push(i.max(0.0).powf(image_power));
                    batch.depth.push(d.max(0.0).powf(depth_power));
                }
            }
        }
        let mut cumulative = Vec::with_capacity(c * c);
        let mut total = 0f64;
        for &wgt in &weights {
            total += wgt as f64;
            cumulative.push(total);
        }
        for _ in 0..settings.anchors {
            let u = r.next_f64() * total;
            let p = cumulative.partition_point(|&s| s <= u).min(c * c - 1);
            let (x, y) = (p % c, p / c);
            batch
                .pixels
                .push((b * side * side + (y + m) * side + x + m) as i64);
            batch
                .origins
                .push((k, frame_x(x + m) as f32, frame_y(y + m) as f32));
        }
    }
    Ok(batch)
}

/// The `[n, n]` exclusion mask of [`info_nce_loss`]: 1 where two anchors lie in one frame
/// within `radius` pixels.
pub fn exclusion_mask(origins: &[(usize, f32, f32)], radius: f32) -> Vec<f32> {
    let r2 = radius * radius;
    let mut mask = vec![0f32; origins.len() * origins.len()];
    for (i, a) in origins.iter().enumerate() {
        for (j, b) in origins.iter().enumerate() {
            if a.0 == b.0 && (a.1 - b.1).powi(2) + (a.2 - b.2).powi(2) <= r2 {
                mask[i * origins.len() + j] = 1.0;
            }
        }
    }
    mask
}

/// The descriptors of `pixels` (flat `[batch, H, W]` indices) of `[batch, D, H, W]`
/// descriptors: `[anchors, D]`.
fn gather(descriptors: Tensor<4>, pixels: &[i64], device: &Device) -> Tensor<2> {
    let [b, d, h, w] = descriptors.dims();
    let rows = descriptors.permute([0, 2, 3, 1]).reshape([b * h * w, d]);
    let index =
        Tensor::<1, Int>::from_data(TensorData::new(pixels.to_vec(), [pixels.len()]), device);
    rows.select(0, index)
}

/// The flat `[batch, side, side]` indices of the patch samples of each anchor of `pixels`, row
/// by row, anchor after anchor, for crops of `crop` pixels inside a margin of `margin` (`side`
/// = `crop + 2 margin`); samples beyond the crop take its nearest pixel inside the margin.
pub fn patch_indices(pixels: &[i64], crop: usize, margin: usize, patch: PatchSampling) -> Vec<i64> {
    let (c, m) = (crop as i64, margin as i64);
    let s = c + 2 * m;
    let (side, stride, reach) = (patch.side as i64, patch.stride as i64, patch.reach() as i64);
    let mut out = Vec::with_capacity(pixels.len() * patch.side * patch.side);
    for &p in pixels {
        let (b, y, x) = (p / (s * s), p % (s * s) / s, p % s);
        for dy in 0..side {
            let yy = (y - reach + dy * stride).clamp(m, m + c - 1);
            for dx in 0..side {
                let xx = (x - reach + dx * stride).clamp(m, m + c - 1);
                out.push(b * s * s + yy * s + xx);
            }
        }
    }
    out
}

/// The `[anchors, D]` descriptors the loss compares: the head's unit descriptors at the
/// anchors, or a refiner's centred, unit-length patches around them.
fn anchor_descriptors(
    out: Tensor<4>,
    pixels: &[i64],
    settings: &DescriptorTraining,
    device: &Device,
) -> Tensor<2> {
    match settings.patch {
        None => gather(out, pixels, device),
        Some(patch) => {
            let k = patch.side * patch.side;
            let samples = gather(
                out,
                &patch_indices(pixels, settings.crop, settings.context_margin(), patch),
                device,
            );
            centred_unit_rows(samples.reshape([pixels.len(), k]))
        }
    }
}

/// The loss of one batch, as a graph.
fn batch_loss(
    head: &DescriptorHead,
    batch: &AnchorBatch,
    settings: &DescriptorTraining,
    device: &Device,
) -> Tensor<1> {
    let n = settings.batch_size;
    let side = settings.crop + 2 * settings.context_margin();
    let crops =
        |v: &[f32]| Tensor::<4>::from_data(TensorData::new(v.to_vec(), [n, 1, side, side]), device);
    // One pass for both sides: the head is shared.
    let input = Tensor::cat(vec![crops(&batch.image), crops(&batch.depth)], 0);
    let both = match settings.patch {
        None => head.forward(input),
        Some(_) => head.raw(input),
    };
    let image = both.clone().narrow(0, 0, n);
    let depth = both.narrow(0, n, n);
    let m = batch.pixels.len();
    let excluded = Tensor::<2>::from_data(
        TensorData::new(
            exclusion_mask(&batch.origins, settings.exclusion_px),
            [m, m],
        ),
        device,
    );
    info_nce_loss(
        anchor_descriptors(image, &batch.pixels, settings, device),
        anchor_descriptors(depth, &batch.pixels, settings, device),
        excluded,
        settings.temperature,
    )
}

/// The descriptor folder of a run.
pub fn descriptor_dir(run_dir: &Path) -> PathBuf {
    run_dir.join(DESCRIPTOR_DIR)
}

/// The CR refiner's folder of a run.
pub fn refiner_dir(run_dir: &Path) -> PathBuf {
    run_dir.join(REFINER_DIR)
}

/// Where training with `settings` writes its head: the refiner's folder with a patch, the
/// descriptor folder without.
pub fn head_dir(run_dir: &Path, settings: &DescriptorTraining) -> PathBuf {
    match settings.patch {
        Some(_) => refiner_dir(run_dir),
        None => descriptor_dir(run_dir),
    }
}

/// Trains a head of `settings` on `crs` (image CR, depth CR pairs of one size): the head and
/// the loss of every step.
pub fn fit_head(
    crs: &[(ImageF32, ImageF32)],
    settings: &DescriptorTraining,
    backend: Backend,
) -> Result<(DescriptorHead, Vec<f32>)> {
    // Fail on a crop that does not fit before any step.
    anchor_batch(crs, settings, 0)?;
    let device = backend.device().autodiff();
    device.seed(settings.seed);
    let head = settings.head.init(&device);
    let optim = AdamConfig::new().with_epsilon(1e-8).init();
    backend.run(|| -> Result<(DescriptorHead, Vec<f32>)> {
        let (mut head, mut optim): (DescriptorHead, ModuleOptimizer) = (head, optim);
        let mut losses = Vec::with_capacity(settings.steps);
        for step in 0..settings.steps {
            let batch = anchor_batch(crs, settings, step)?;
            let loss = batch_loss(&head, &batch, settings, &device);
            let value = loss
                .clone()
                .try_into_vec_as::<f32>()
                .map_err(|e| TrainError::Device(format!("reading the loss back: {e:?}")))?;
            let value = *value
                .first()
                .ok_or_else(|| TrainError::Device("the loss read back holds no value".into()))?;
            if !value.is_finite() {
                return Err(TrainError::Model(format!(
                    "the descriptor loss became {value} at step {step}"
                )));
            }
            losses.push(value);
            let grads = GradientsParams::from_grads(loss.backward(), &head);
            head = optim.step(settings.learning_rate, head, grads);
            if (step + 1) % PROGRESS_INTERVAL == 0 || step + 1 == settings.steps {
                eprintln!(
                    "descriptors: step {}/{} loss {value:.4}",
                    step + 1,
                    settings.steps
                );
            }
        }
        Ok((head, losses))
    })
}

/// Trains a descriptor head (or, with a patch, a CR refiner) on `run_dir`'s CRs of its
/// training frames (the networks fixed) and writes it into `run_dir/descriptors` (or
/// `run_dir/refiner`), which must not exist yet (or be empty); the folder appears whole or not
/// at all.
pub fn train_descriptors(
    run_dir: &Path,
    settings: &DescriptorTraining,
    backend: Backend,
) -> Result<DescriptorRecord> {
    settings.check()?;
    let out = head_dir(run_dir, settings);
    if out.exists()
        && std::fs::read_dir(&out)
            .map_err(|e| TrainError::io(&out, e))?
            .next()
            .is_some()
    {
        return Err(TrainError::ConfigFile {
            path: out,
            message: format!(
                "the run already has a {}; remove this folder to train another",
                if settings.patch.is_some() {
                    "CR refiner"
                } else {
                    "descriptor head"
                }
            ),
        });
    }
    let run = Run::open(run_dir, backend)?;
    let crs = training_crs(&run, settings.max_frames)?;
    let start = std::time::Instant::now();
    let (head, losses) = fit_head(&crs, settings, backend)?;
    let window = PROGRESS_INTERVAL.min(losses.len());
    let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
    let record = DescriptorRecord {
        training: settings.clone(),
        frames: crs.len(),
        first_loss: mean(&losses[..window]),
        last_loss: mean(&losses[losses.len() - window..]),
        seconds: start.elapsed().as_secs_f64(),
    };
    let bytes = head
        .valid()
        .into_record()
        .into_bytes()
        .map_err(|e| TrainError::Checkpoint {
            path: out.join(HEAD_FILE),
            message: format!("serialising the descriptor head: {e:?}"),
        })?;
    let json = serde_json::to_string_pretty(&record)
        .map_err(|e| TrainError::Model(format!("writing {SETTINGS_FILE}: {e}")))?;
    let mut csv = String::from("step,loss\n");
    for (i, l) in losses.iter().enumerate() {
        csv += &format!("{},{l}\n", i + 1);
    }
    write_folder_atomic(&out, |tmp| -> Result<()> {
        for (name, content) in [
            (HEAD_FILE, bytes.to_vec()),
            (SETTINGS_FILE, json.into_bytes()),
            (LOSS_FILE, csv.into_bytes()),
        ] {
            let path = tmp.join(name);
            std::fs::write(&path, content).map_err(|e| TrainError::io(&path, e))?;
        }
        Ok(())
    })?;
    Ok(record)
}

/// A run's descriptor head, opened for inference.
pub struct LearnedDescriptors {
    /// What the head was trained with.
    pub record: DescriptorRecord,
    head: DescriptorHead,
    device: Device,
    backend: Backend,
}

/// The descriptors of every pixel of one CR, channel-major (`[dimension, height, width]`).
#[derive(Debug, Clone, PartialEq)]
pub struct DescriptorMap {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Length of a descriptor.
    pub dimension: usize,
    /// `dimension` planes of `width * height` values.
    pub data: Vec<f32>,
}

impl DescriptorMap {
    /// The descriptor of the pixel nearest to (x, y), clamped into the image.
    pub fn at(&self, x: f32, y: f32) -> Vec<f32> {
        let px = (x.round().max(0.0) as usize).min(self.width as usize - 1);
        let py = (y.round().max(0.0) as usize).min(self.height as usize - 1);
        let plane = self.width as usize * self.height as usize;
        let offset = py * self.width as usize + px;
        (0..self.dimension)
            .map(|k| self.data[k * plane + offset])
            .collect()
    }
}

impl LearnedDescriptors {
    /// The descriptor head of `run_dir`, `None` when the run has none.
    pub fn open(run_dir: &Path, backend: Backend) -> Result<Option<LearnedDescriptors>> {
        Self::open_dir(&descriptor_dir(run_dir), false, backend)
    }

    /// The CR refiner of `run_dir`, `None` when the run has none.
    pub fn open_refiner(run_dir: &Path, backend: Backend) -> Result<Option<LearnedDescriptors>> {
        Self::open_dir(&refiner_dir(run_dir), true, backend)
    }

    fn open_dir(dir: &Path, refiner: bool, backend: Backend) -> Result<Option<LearnedDescriptors>> {
        if !dir.exists() {
            return Ok(None);
        }
        let settings_path = dir.join(SETTINGS_FILE);
        let text = std::fs::read_to_string(&settings_path)
            .map_err(|e| TrainError::io(&settings_path, e))?;
        let record: DescriptorRecord =
            serde_json::from_str(&text).map_err(|e| TrainError::ConfigFile {
                path: settings_path.clone(),
                message: format!("not a descriptor head's settings: {e}"),
            })?;
        record
            .training
            .check()
            .map_err(|e| TrainError::ConfigFile {
                path: settings_path.clone(),
                message: e.to_string(),
            })?;
        if record.training.patch.is_some() != refiner {
            return Err(TrainError::ConfigFile {
                path: settings_path,
                message: if refiner {
                    "describes a descriptor head, not a CR refiner (no `patch`)".into()
                } else {
                    "describes a CR refiner (`patch`), not a descriptor head".into()
                },
            });
        }
        let head_path = dir.join(HEAD_FILE);
        let bytes = std::fs::read(&head_path).map_err(|e| TrainError::io(&head_path, e))?;
        let device = backend.device();
        let template = record.training.head.init(&device);
        let damaged = |e: burn::store::RecordError| TrainError::Checkpoint {
            path: head_path.clone(),
            message: format!("not the weights of the head {SETTINGS_FILE} describes: {e:?}"),
        };
        let loaded =
            burn::store::ModuleRecord::from_bytes(burn::tensor::Bytes::from_bytes_vec(bytes))
                .map_err(damaged)?;
        let head = template.try_load_record(loaded).map_err(damaged)?;
        Ok(Some(LearnedDescriptors {
            record,
            head,
            device,
            backend,
        }))
    }

    /// The head's output on CRs of one size in one pass, normalised (`raw` false) or not:
    /// the values of each CR's `[dimension, H, W]` in turn.
    fn outputs(&self, crs: &[&ImageF32], raw: bool) -> Result<(u32, u32, Vec<f32>)> {
        let Some(first) = crs.first() else {
            return Ok((0, 0, Vec::new()));
        };
        let (w, h) = (first.width, first.height);
        if let Some(other) = crs.iter().find(|c| (c.width, c.height) != (w, h)) {
            return Err(TrainError::Model(format!(
                "CRs of {w}x{h} and {}x{} px in one batch of descriptors",
                other.width, other.height
            )));
        }
        let mut data = Vec::with_capacity(crs.len() * (w * h) as usize);
        for c in crs {
            data.extend_from_slice(&c.data);
        }
        let input = Tensor::<4>::from_data(
            TensorData::new(data, [crs.len(), 1, h as usize, w as usize]),
            &self.device,
        );
        let values = self.backend.run(|| {
            let out = if raw {
                self.head.raw(input)
            } else {
                self.head.forward(input)
            };
            out.try_into_vec_as::<f32>()
                .map_err(|e| TrainError::Model(format!("{e:?}")))
        })?;
        Ok((w, h, values))
    }

    /// The descriptor maps of CRs of one size, in one pass.
    pub fn describe(&self, crs: &[&ImageF32]) -> Result<Vec<DescriptorMap>> {
        let dimension = self.record.training.head.dimension;
        let (w, h, values) = self.outputs(crs, false)?;
        let per_map = dimension * (w * h) as usize;
        Ok(values
            .chunks_exact(per_map.max(1))
            .map(|one| DescriptorMap {
                width: w,
                height: h,
                dimension,
                data: one.to_vec(),
            })
            .collect())
    }

    /// The refined CRs of CRs of one size (a refiner's one-channel output, stretched onto
    /// [0, 1] by [`stretch_to_unit`]).
    pub fn refine(&self, crs: &[&ImageF32]) -> Result<Vec<ImageF32>> {
        if self.record.training.patch.is_none() {
            return Err(TrainError::Model(
                "a descriptor head does not refine CRs; a refiner has a `patch`".into(),
            ));
        }
        let m = self.record.training.context_margin();
        let padded: Vec<ImageF32> = crs.iter().map(|c| c.reflect_padded(m)).collect();
        let (pw, ph, values) = self.outputs(&padded.iter().collect::<Vec<_>>(), true)?;
        values
            .chunks_exact(((pw * ph) as usize).max(1))
            .zip(crs)
            .map(|(one, cr)| {
                let (w, h) = (cr.width as usize, cr.height as usize);
                let inner: Vec<f32> = (0..h)
                    .flat_map(|y| {
                        let row = (y + m) * pw as usize + m;
                        one[row..row + w].iter().copied()
                    })
                    .collect();
                Ok(ImageF32::from_vec(
                    cr.width,
                    cr.height,
                    stretch_to_unit(&inner),
                )?)
            })
            .collect()
    }
}

/// `values` mapped linearly from their [`REFINED_LOW_QUANTILE`] to their
/// [`REFINED_HIGH_QUANTILE`] onto [0, 1] and clamped there; all zeros where the two quantiles
/// meet (a flat output, or one with no finite value, has nothing to stretch).
pub fn stretch_to_unit(values: &[f32]) -> Vec<f32> {
    let (low, high) = (
        quantile(values, REFINED_LOW_QUANTILE),
        quantile(values, REFINED_HIGH_QUANTILE),
    );
    if high - low <= f32::EPSILON * high.abs().max(low.abs()).max(1.0) {
        return vec![0.0; values.len()];
    }
    values
        .iter()
        .map(|&v| {
            if v.is_finite() {
                ((v - low) / (high - low)).clamp(0.0, 1.0)
            } else {
                0.0
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A CR pair whose pixels say where they are: image `x + 1000 y`, depth its negative.
    fn marked(w: u32, h: u32) -> (ImageF32, ImageF32) {
        let image: Vec<f32> = (0..w * h)
            .map(|p| (p % w + 1000 * (p / w)) as f32)
            .collect();
        let depth = image.iter().map(|v| -v).collect();
        (
            ImageF32::from_vec(w, h, image).unwrap(),
            ImageF32::from_vec(w, h, depth).unwrap(),
        )
    }

    #[test]
    fn crops_keep_the_two_crs_aligned_and_anchors_point_at_their_pixels() {
        let crs = vec![marked(40, 20), marked(40, 20)];
        let settings = DescriptorTraining {
            batch_size: 6,
            crop: 12,
            anchors: 9,
            jitter: 0.0,
            ..DescriptorTraining::default()
        };
        let mut mirrored = 0;
        for step in 0..4 {
            let b = anchor_batch(&crs, &settings, step).unwrap();
            assert_eq!(b, anchor_batch(&crs, &settings, step).unwrap());
            assert_eq!(b.image.len(), 6 * 12 * 12);
            for (i, d) in b.image.iter().zip(&b.depth) {
                assert_eq!(*d, -i);
            }
            for crop in b.image.chunks_exact(12 * 12) {
                // Along a crop row the x mark moves by one pixel, either way.
                let step_x = crop[1] - crop[0];
                assert!(step_x == 1.0 || step_x == -1.0, "{step_x}");
                mirrored += (step_x < 0.0) as usize;
                assert_eq!(crop[12] - crop[0], 1000.0);
            }
            for (&p, &(k, x, y)) in b.pixels.iter().zip(&b.origins) {
                assert!(k < 2);
                assert_eq!(b.image[p as usize], x + 1000.0 * y);
            }
        }
        assert!(
            mirrored > 0 && mirrored < 24,
            "{mirrored} of 24 crops mirrored"
        );
    }

    #[test]
    fn jitter_raises_each_crop_of_each_cr_to_a_power_of_its_own() {
        // Values in (0, 1): pixel p of 40x20 at (p + 1) / 801.
        let plain: Vec<f32> = (0..800).map(|p| (p + 1) as f32 / 801.0).collect();
        let cr = ImageF32::from_vec(40, 20, plain).unwrap();
        let crs = vec![(cr.clone(), cr)];
        let settings = DescriptorTraining {
            batch_size: 4,
            crop: 10,
            anchors: 4,
            jitter: 0.5,
            ..DescriptorTraining::default()
        };
        let b = anchor_batch(&crs, &settings, 3).unwrap();
        let mut powers = Vec::new();
        for (image, depth) in b.image.chunks_exact(100).zip(b.depth.chunks_exact(100)) {
            // Both sides are powers of one window: log(image) / log(depth) is one constant.
            let ratio = image[0].ln() / depth[0].ln();
            for (i, d) in image.iter().zip(depth) {
                assert!((i.ln() / d.ln() - ratio).abs() < 1e-3 * ratio.abs().max(1.0));
            }
            powers.push(ratio);
        }
        assert!(powers.iter().any(|r| (r - 1.0).abs() > 0.05), "{powers:?}");
        let e = DescriptorTraining {
            jitter: -1.0,
            ..DescriptorTraining::default()
        }
        .check()
        .unwrap_err()
        .to_string();
        assert!(e.contains("`jitter`"), "{e}");
    }

    #[test]
    fn a_crop_larger_than_the_frames_is_refused() {
        let crs = vec![marked(40, 20)];
        let settings = DescriptorTraining {
            crop: 24,
            ..DescriptorTraining::default()
        };
        let e = anchor_batch(&crs, &settings, 0).unwrap_err().to_string();
        assert!(
            e.contains("`crop` of 24 px does not fit the run's 40x20 frames"),
            "{e}"
        );
        assert!(anchor_batch(&[], &settings, 0).is_err());
    }

    #[test]
    fn exclusion_mask_by_hand() {
        let origins = [(0, 0.0, 0.0), (0, 3.0, 4.0), (1, 0.0, 0.0), (0, 6.0, 8.0)];
        let mask = exclusion_mask(&origins, 5.0);
        #[rustfmt::skip]
        let expected = [
            1.0, 1.0, 0.0, 0.0,
            1.0, 1.0, 0.0, 1.0,
            0.0, 0.0, 1.0, 0.0,
            0.0, 1.0, 0.0, 1.0,
        ];
        assert_eq!(mask, expected);
    }

    #[test]
    fn settings_that_cannot_train_are_refused_by_name() {
        for (bad, key) in [
            (
                DescriptorTraining {
                    steps: 0,
                    ..DescriptorTraining::default()
                },
                "`steps`",
            ),
            (
                DescriptorTraining {
                    temperature: 0.0,
                    ..DescriptorTraining::default()
                },
                "`temperature`",
            ),
            (
                DescriptorTraining {
                    anchors: 1,
                    ..DescriptorTraining::default()
                },
                "`anchors`",
            ),
            (
                DescriptorTraining {
                    batch_size: 1 << 40,
                    ..DescriptorTraining::default()
                },
                "`batch_size` times `anchors` must be at most 4096",
            ),
            (
                DescriptorTraining {
                    head: DescriptorHeadConfig::new().with_dimension(1 << 30),
                    ..DescriptorTraining::default()
                },
                "`head` allows at most 512 channels and dimensions",
            ),
            (
                DescriptorTraining {
                    head: DescriptorHeadConfig::new().with_dimension(1),
                    patch: Some(PatchSampling { side: 8, stride: 2 }),
                    ..DescriptorTraining::default()
                },
                "`patch` needs an odd side",
            ),
            (
                DescriptorTraining {
                    head: DescriptorHeadConfig::new().with_dimension(1),
                    patch: Some(PatchSampling { side: 9, stride: 0 }),
                    ..DescriptorTraining::default()
                },
                "`patch_stride`",
            ),
            (
                DescriptorTraining {
                    head: DescriptorHeadConfig::new().with_dimension(1),
                    patch: Some(PatchSampling {
                        side: 15,
                        stride: 5,
                    }),
                    ..DescriptorTraining::default()
                },
                "spans 71 px, more than the crop of 64 px",
            ),
            (
                DescriptorTraining {
                    patch: Some(PatchSampling { side: 9, stride: 2 }),
                    ..DescriptorTraining::default()
                },
                "`dimension` must be 1 for a refiner",
            ),
        ] {
            let e = bad.check().unwrap_err().to_string();
            assert!(e.contains(key), "{e}");
        }
        DescriptorTraining::default().check().unwrap();
        DescriptorTraining {
            head: DescriptorHeadConfig::new().with_dimension(1),
            patch: Some(PatchSampling { side: 9, stride: 2 }),
            ..DescriptorTraining::default()
        }
        .check()
        .unwrap();
    }

    #[test]
    fn patch_samples_by_hand_clamped_into_the_crop() {
        // Crop 5x5, batch 2: the anchor at (x 2, y 1) of the second crop (index 25 + 7) with
        // 3x3 samples 2 px apart reaches rows -1, 1, 3 (row -1 clamps to 0) and columns 0, 2, 4.
        let patch = PatchSampling { side: 3, stride: 2 };
        assert_eq!(patch.reach(), 2);
        let got = patch_indices(&[25 + 7], 5, 0, patch);
        let at = |x: i64, y: i64| 25 + 5 * y + x;
        assert_eq!(
            got,
            vec![
                at(0, 0),
                at(2, 0),
                at(4, 0),
                at(0, 1),
                at(2, 1),
                at(4, 1),
                at(0, 3),
                at(2, 3),
                at(4, 3)
            ]
        );
        // Two anchors give their samples one after the other.
        assert_eq!(patch_indices(&[0, 24], 5, 0, patch).len(), 18);
        // Inside a margin of 1 (crops of 7x7) the same anchor, now at (3, 2), clamps to the
        // crop's rows and columns 1..=5.
        let got = patch_indices(&[49 + 2 * 7 + 3], 5, 1, patch);
        let at = |x: i64, y: i64| 49 + 7 * y + x;
        assert_eq!(got[..3], [at(1, 1), at(3, 1), at(5, 1)]);
        assert_eq!(got[6..], [at(1, 4), at(3, 4), at(5, 4)]);
    }

    #[test]
    fn a_refiners_crops_carry_the_frame_beyond_them_and_anchors_stay_inside() {
        let crs = vec![marked(40, 20)];
        let settings = DescriptorTraining {
            head: DescriptorHeadConfig::new()
                .with_dimension(1)
                .with_dilations(vec![1, 2]),
            patch: Some(PatchSampling { side: 3, stride: 1 }),
            batch_size: 4,
            crop: 12,
            anchors: 20,
            jitter: 0.0,
            ..DescriptorTraining::default()
        };
        settings.check().unwrap();
        let m = settings.context_margin();
        assert_eq!(m, 3);
        let side = 12 + 2 * m;
        let b = anchor_batch(&crs, &settings, 1).unwrap();
        assert_eq!(b.image.len(), 4 * side * side);
        for crop in b.image.chunks_exact(side * side) {
            // Every value of the crop and its margin is a frame pixel's mark (reflected beyond
            // the frame), and consecutive rows are one frame row apart.
            for v in crop {
                let (x, y) = (*v as i64 % 1000, *v as i64 / 1000);
                assert!((0..40).contains(&x) && (0..20).contains(&y), "{v}");
            }
            assert_eq!((crop[side] - crop[0]).abs(), 1000.0);
        }
        for (&p, &(_, ox, oy)) in b.pixels.iter().zip(&b.origins) {
            // Anchors stay inside the margin and point at their origin's mark.
            let q = p as usize % (side * side);
            let (x, y) = (q % side, q / side);
            assert!((m..m + 12).contains(&x) && (m..m + 12).contains(&y));
            assert_eq!(b.image[p as usize], ox + 1000.0 * oy);
        }
    }

    #[test]
    fn a_refiner_learns_patches_that_match_across_two_textured_crs() {
        // Two CRs of one texture, the depth side at a different contrast: a refiner blind to
        // the padding can only lower its loss by drawing patches that tell anchors apart.
        let (w, h) = (48u32, 32u32);
        let texture: Vec<f32> = (0..w * h)
            .map(|p| {
                let (x, y) = ((p % w) as f32, (p / w) as f32);
                0.5 + 0.25 * (0.7 * x + 0.3 * y).sin() * (0.4 * y - 0.2 * x).cos()
            })
            .collect();
        let depth = texture.iter().map(|v| v * v).collect();
        let crs = vec![(
            ImageF32::from_vec(w, h, texture).unwrap(),
            ImageF32::from_vec(w, h, depth).unwrap(),
        )];
        let settings = DescriptorTraining {
            head: DescriptorHeadConfig::new()
                .with_channels(8)
                .with_dimension(1)
                .with_dilations(vec![1, 2]),
            patch: Some(PatchSampling { side: 3, stride: 2 }),
            steps: 60,
            batch_size: 2,
            crop: 16,
            anchors: 24,
            jitter: 0.0,
            ..DescriptorTraining::default()
        };
        let (_, losses) = fit_head(&crs, &settings, Backend::Flex).unwrap();
        let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
        let (first, last) = (mean(&losses[..10]), mean(&losses[50..]));
        assert!(last < 0.9 * first, "loss {first} -> {last}");
    }

    #[test]
    fn stretch_to_unit_by_hand() {
        // 0..=100: the 1st and 99th percentiles are 1 and 99; values beyond them clamp.
        let values: Vec<f32> = (0..=100).map(|v| v as f32).collect();
        let got = stretch_to_unit(&values);
        assert_eq!(got[0], 0.0);
        assert_eq!(got[1], 0.0);
        assert!((got[50] - 49.0 / 98.0).abs() < 1e-6);
        assert_eq!(got[99], 1.0);
        assert_eq!(got[100], 1.0);
        // A flat output has nothing to stretch; a non-finite value becomes 0.
        assert_eq!(stretch_to_unit(&[3.0; 4]), vec![0.0; 4]);
        let mut with_nan = values.clone();
        with_nan[7] = f32::NAN;
        assert_eq!(stretch_to_unit(&with_nan)[7], 0.0);
    }

    #[test]
    fn a_descriptor_map_reads_the_nearest_pixel_clamped() {
        // Two planes of 3x2: plane k holds 10 k + pixel index.
        let data = (0..2)
            .flat_map(|k| (0..6).map(move |p| (10 * k + p) as f32))
            .collect();
        let map = DescriptorMap {
            width: 3,
            height: 2,
            dimension: 2,
            data,
        };
        assert_eq!(map.at(1.0, 1.0), vec![4.0, 14.0]);
        assert_eq!(map.at(1.6, 0.4), vec![2.0, 12.0]);
        assert_eq!(map.at(-3.0, 9.0), vec![3.0, 13.0]);
    }
}
