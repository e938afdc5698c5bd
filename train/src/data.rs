//! Training data: frames of the configured sources prepared once at the network size (grey
//! image, encoded depth, Canny edges) into the on-disk cache (`cache`), and batches read from
//! it for a step deterministically (the batch of step `s` depends only on the seed and `s`,
//! which makes resuming exact without saving sampler state).

use std::path::{Path, PathBuf};

use rayon::prelude::*;

use commonrep_data::camera::ImageSize;
use commonrep_data::image_io::rgb_to_gray;
use commonrep_data::preprocess::{canny_edges, chebyshev_distance, encode_depth};
use commonrep_data::sampler::{PairSampler, PairSamplerConfig, SplitMix64};
use commonrep_data::synth::{drive_name, generate, SynthConfig};
use commonrep_data::targets::edge_target;
use commonrep_data::{
    project_scans, DepthRange, FrameRange, ImageF32, LidarScan, NetworkView, Sequence,
};

use crate::augment::{Augmentation, Resample};
use crate::cache::{prepare_cached, FrameSet};
use crate::config::{Appearance, AugmentConfig, DataConfig, DataSource, SourceSplit, TargetDepth};
use crate::error::{Result, TrainError};
use crate::inference::NetworkInput;

/// One frame as the networks see it.
#[derive(Debug, Clone)]
pub struct PreparedFrame {
    /// The grey camera image at the network size, in [0, 1].
    pub image: ImageF32,
    /// The colour camera image at the network size, red, green and blue planes in [0, 1], when
    /// the image network takes colour (`data.colour`); the grey image is made from it.
    pub colour: Option<[ImageF32; 3]>,
    /// The network's depth input (encoded).
    pub depth: ImageF32,
    /// The Common Edges target (the paper: the image's Canny edges).
    pub edges: ImageF32,
    /// Metric depth (camera z) at the network size as projected (not densified), for the
    /// ground truth of evaluation.
    pub metric_depth: commonrep_data::DepthMap,
    /// The camera's pose in the world, where the source has poses.
    pub world_from_camera: Option<nalgebra::Isometry3<f64>>,
}

impl PreparedFrame {
    /// What the image network takes of this frame: its colour planes when it was prepared
    /// with colour (`data.colour`), else its grey image.
    pub fn camera_input(&self) -> &dyn NetworkInput {
        match &self.colour {
            Some(planes) => planes,
            None => &self.image,
        }
    }
}

/// Opens the configured data source (generating synthetic data into its cache when missing);
/// a synthetic source of several drives opens its first.
pub fn open_source(source: &DataSource) -> Result<Sequence> {
    let mut sequences = open_sequences(source, 1)?;
    Ok(sequences.remove(0))
}

/// Opens up to `limit` sequences of the source: every drive of a synthetic source, the one
/// sequence of any other.
fn open_sequences(source: &DataSource, limit: usize) -> Result<Vec<Sequence>> {
    match source {
        DataSource::Synthetic {
            frames,
            seed,
            image_size,
            cache_dir,
            drives,
            appearance,
            crop_scans,
        } => {
            let ImageSize { width, height } = *image_size;
            let config = SynthConfig {
                frames: *frames,
                seed: *seed,
                width,
                height,
                drives: *drives,
                appearance: *appearance,
                crop_scans: *crop_scans,
                ..SynthConfig::default()
            };
            config.validate()?;
            let dir = synthetic_cache(cache_dir, &config);
            let last = drive_name(config.drives - 1);
            if !dir.join(last).join("poses.txt").is_file() {
                std::fs::create_dir_all(cache_dir).map_err(|e| TrainError::io(cache_dir, e))?;
                generate(&dir, &config)?;
            }
            (0..config.drives.min(limit))
                .map(|k| Ok(Sequence::kitti_raw(&dir.join(drive_name(k)), 2)?))
                .collect()
        }
        DataSource::KittiRaw { drive, camera } => Ok(vec![Sequence::kitti_raw(drive, *camera)?]),
        DataSource::KittiOdometry { sequence, camera } => {
            Ok(vec![Sequence::kitti_odometry(sequence, *camera)?])
        }
        DataSource::Manifest { path, camera, .. } => Ok(vec![Sequence::manifest(path, *camera)?]),
    }
}

/// The cache folder of one synthetic data set; its name holds every parameter, so a changed
/// config never reuses stale frames (the plain single-drive sets keep their earlier names).
pub fn synthetic_cache(cache_dir: &Path, config: &SynthConfig) -> PathBuf {
    let mut name = format!(
        "synth-{}f-seed{}-{}x{}",
        config.frames, config.seed, config.width, config.height
    );
    if config.drives != 1 {
        name += &format!("-{}drives", config.drives);
    }
    if config.appearance != Appearance::Plain {
        name += &format!("-{}", config.appearance);
    }
    if config.crop_scans {
        name += "-cropped";
    }
    cache_dir.join(name)
}

/// Whether the network view undistorts the source's camera (only a manifest source with
/// `undistort = true`).
pub fn undistort(source: &DataSource) -> bool {
    matches!(
        source,
        DataSource::Manifest {
            undistort: true,
            ..
        }
    )
}

/// The camera of the network's view of `seq` (read from `source`).
pub fn network_camera(
    seq: &Sequence,
    config: &DataConfig,
    source: &DataSource,
) -> Result<commonrep_data::Camera> {
    Ok(NetworkView::new(&seq.camera, undistort(source), config.width, config.height)?.camera)
}

/// Everything besides the input files that changes a prepared frame (part of its cache key).
/// The target is written as it was when its kind was a string, so caches prepared before the
/// config became typed stay valid.
fn preparation_settings(config: &DataConfig, source: &DataSource) -> String {
    let t = &config.target;
    let target = format!(
        "TargetConfig {{ kind: {:?}, depth_step: {:?}, common_radius: {:?}, soft_sigma: {:?} }}",
        t.kind.key(),
        t.depth_step,
        t.common_radius,
        t.soft_sigma
    );
    // The own-scan default adds nothing, so that caches made before local maps stay valid.
    let map = &config.local_map;
    let local_map = if map.is_own_scan() {
        String::new()
    } else {
        format!(" local map radius {} own scan {}", map.radius, map.own_scan)
    };
    // Colour and the projected target depth are appended only when on, so that older caches
    // stay valid.
    let colour = if config.colour { " colour" } else { "" };
    let target_depth = match t.depth {
        TargetDepth::Input => "",
        TargetDepth::Projected => " target depth projected",
    };
    format!(
        "{}x{} depth {} {}..{} m densify {} canny {:?} target {} undistort {}{local_map}{colour}{target_depth}",
        config.width,
        config.height,
        config.depth_encoding,
        config.min_depth,
        config.max_depth,
        config.densify,
        config.canny,
        target,
        undistort(source)
    )
}

pub use commonrep_data::view::network_depth;

/// A frame preparer for one split of one source.
fn preparer(
    config: &DataConfig,
    source: &DataSource,
    seq: &Sequence,
) -> Result<impl Fn(&Sequence, usize) -> Result<PreparedFrame> + Sync> {
    let view = NetworkView::new(&seq.camera, undistort(source), config.width, config.height)?;
    let depth_range = DepthRange::new(config.min_depth, config.max_depth)?;
    let encoding = config.depth_encoding;
    let canny = config.canny.params();
    let target = config.target.params();
    let target_from_projection = config.target.depth == TargetDepth::Projected;
    let densify = config.densify;
    let map = config.local_map.clone();
    let colour = config.colour;
    Ok(move |split: &Sequence, i: usize| -> Result<PreparedFrame> {
        let rgb = view.image(&split.load_image(i)?)?;
        let image = ImageF32::from_gray8(&rgb_to_gray(&rgb));
        let colour = colour.then(|| ImageF32::planes_of_rgb8(&rgb));
        // Radius 0 with the own scan is the frame's own scans through their mounts exactly.
        let clouds = split.local_map_clouds(i, map.radius, map.own_scan)?;
        let scans: Vec<LidarScan> = clouds
            .iter()
            .map(|(cloud, camera_from_lidar)| LidarScan {
                cloud,
                camera_from_lidar: *camera_from_lidar,
            })
            .collect();
        let projection = project_scans(&view.camera, &scans, &depth_range)?;
        let seen = network_depth(&projection.depth, densify);
        let depth = encode_depth(&seen, encoding, &depth_range);
        let target_depth = if target_from_projection {
            &projection.depth
        } else {
            &seen
        };
        let edges = edge_target(&canny_edges(&image, &canny), target_depth, &target);
        Ok(PreparedFrame {
            image,
            colour,
            depth,
            edges,
            metric_depth: projection.depth,
            world_from_camera: split.frames[i].world_from_camera,
        })
    })
}

/// Prepares the frames of `range` of `seq` (opened from `source`) at the configured network
/// size, in parallel, in memory (for the few frames of an evaluation or a benchmark).
pub fn prepare(
    seq: &Sequence,
    config: &DataConfig,
    source: &DataSource,
    range: FrameRange,
) -> Result<Vec<PreparedFrame>> {
    let split = seq.split(range)?;
    let prepare_one = preparer(config, source, seq)?;
    (0..split.len())
        .into_par_iter()
        .map(|i| prepare_one(&split, i))
        .collect()
}

/// Prepares the frames of `splits` into the config's on-disk cache (reusing what is there) and
/// returns the set that batches read from.
pub fn prepare_splits(
    config: &DataConfig,
    splits: &[SourceSplit],
    progress: bool,
) -> Result<FrameSet> {
    let mut prepared = Vec::with_capacity(splits.len());
    for split in splits {
        let mut sequences = Vec::new();
        for seq in open_sequences(&split.source, usize::MAX)? {
            let prepare_one = preparer(config, &split.source, &seq)?;
            sequences.push(prepare_cached(
                &seq,
                split.frames,
                &preparation_settings(config, &split.source),
                &config.prepared_cache,
                progress,
                prepare_one,
            )?);
        }
        prepared.push((split.share, sequences));
    }
    FrameSet::new(prepared)
}

/// A Double Siamese batch as flat `[batch, 1, H, W]` arrays.
#[derive(Debug, Clone, PartialEq)]
pub struct PairBatch {
    /// Grey images of the pairs' first frames.
    pub image_1: Vec<f32>,
    /// Grey images of the pairs' second frames.
    pub image_2: Vec<f32>,
    /// Encoded depth of the pairs' first frames.
    pub depth_1: Vec<f32>,
    /// Encoded depth of the pairs' second frames.
    pub depth_2: Vec<f32>,
    /// The Chebyshev distance of each pair's grey images after box downsampling, one per pair.
    pub delta: Vec<f32>,
    /// Pairs in the batch.
    pub size: usize,
}

/// A Common Edges batch as flat `[batch, 1, H, W]` arrays.
#[derive(Debug, Clone, PartialEq)]
pub struct EdgeBatch {
    /// Grey images (brightness-jittered when augmenting).
    pub image: Vec<f32>,
    /// The colour images as `[batch, 3, H, W]` when the image network takes colour
    /// (`data.colour`; jittered as the grey ones are), else empty.
    pub colour: Vec<f32>,
    /// Encoded depth maps.
    pub depth: Vec<f32>,
    /// Edge targets.
    pub edges: Vec<f32>,
    /// The gates of a Canny-gated image CR, one per sample (`image_gate`); empty when the
    /// image CR is the network's output alone.
    pub image_gate: Vec<f32>,
    /// The depth CRs when they are the depth's own edges (`model.depth_cr`), one per sample;
    /// empty when the depth network makes them.
    pub depth_cr: Vec<f32>,
    /// Samples in the batch.
    pub size: usize,
}

/// Seed of the batch of `step` (validation uses a different stream).
fn step_seed(seed: u64, step: u64, stream: u64) -> u64 {
    let mut r = SplitMix64::new(seed ^ stream.wrapping_mul(0xA076_1D64_78BD_642F));
    r.next_u64() ^ step.wrapping_mul(0xE703_7ED1_A0B4_28DB)
}

/// The random stream of training batches.
pub const TRAIN_STREAM: u64 = 1;
/// The random stream of validation batches; validation `k` draws step `k`, so the batches are
/// the same at every validation.
pub const VALIDATION_STREAM: u64 = 2;

/// A Double Siamese batch of `batch` pairs for `step` of `stream`, each pair within one
/// sequence, `delta` computed after box downsampling by `chebyshev_downsample`.
pub fn pair_batch(
    frames: &FrameSet,
    sampler: &PairSamplerConfig,
    chebyshev_downsample: u32,
    batch: usize,
    seed: u64,
    step: u64,
    stream: u64,
) -> Result<PairBatch> {
    let mut s = PairSampler::with_draw(
        *sampler,
        frames.draw().clone(),
        step_seed(seed, step, stream),
    )?;
    let mut b = PairBatch {
        image_1: Vec::new(),
        image_2: Vec::new(),
        depth_1: Vec::new(),
        depth_2: Vec::new(),
        delta: Vec::new(),
        size: batch,
    };
    for _ in 0..batch {
        let pair = s.next_pair();
        let (f1, f2) = (frames.load(pair.first)?, frames.load(pair.second)?);
        b.image_1.extend_from_slice(&f1.image.data);
        b.image_2.extend_from_slice(&f2.image.data);
        b.depth_1.extend_from_slice(&f1.depth.data);
        b.depth_2.extend_from_slice(&f2.depth.data);
        b.delta.push(chebyshev_distance(
            &f1.image,
            &f2.image,
            chebyshev_downsample,
        )?);
    }
    Ok(b)
}

/// A Common Edges batch of `batch` samples; with `augment`, cropped, zoomed, flipped and
/// jittered (one geometry for image, depth and target, so they stay aligned; the photometric
/// jitter on the image only). `sparse_depth`: the depth maps are scans, not densified.
#[allow(clippy::too_many_arguments)]
pub fn edge_batch(
    frames: &FrameSet,
    batch: usize,
    seed: u64,
    step: u64,
    stream: u64,
    augment: Option<&AugmentConfig>,
    sparse_depth: bool,
) -> Result<EdgeBatch> {
    let mut r = SplitMix64::new(step_seed(seed, step, stream));
    let draw = frames.draw();
    if frames.is_empty() {
        return Err(TrainError::Config("no frames to draw a batch from".into()));
    }
    let mut b = EdgeBatch {
        image: Vec::new(),
        colour: Vec::new(),
        depth: Vec::new(),
        edges: Vec::new(),
        image_gate: Vec::new(),
        depth_cr: Vec::new(),
        size: batch,
    };
    for _ in 0..batch {
        let f = frames.load(draw.draw(&mut r))?;
        match augment {
            None => {
                b.image.extend_from_slice(&f.image.data);
                for plane in f.colour.iter().flatten() {
                    b.colour.extend_from_slice(&plane.data);
                }
                b.depth.extend_from_slice(&f.depth.data);
                b.edges.extend_from_slice(&f.edges.data);
            }
            Some(augment) => {
                let (w, h) = (f.image.width as usize, f.image.height as usize);
                let a = Augmentation::draw(&mut r, augment, w, h);
                a.cut_image(&f.image, &mut b.image)?;
                if let Some(colour) = &f.colour {
                    a.cut_colour(colour, &mut b.colour)?;
                }
                let depth = if sparse_depth {
                    Resample::Scatter
                } else {
                    Resample::Nearest
                };
                a.cut(&f.depth, &mut b.depth, depth)?;
                a.cut(&f.edges, &mut b.edges, Resample::Bilinear)?;
            }
        }
    }
    Ok(b)
}
