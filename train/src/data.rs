//! Training data: frames of the configured source prepared once at the network size (grey
//! image, encoded depth, Canny edges) and kept in memory, and batches drawn from them for a
//! step deterministically (the batch of step `s` depends only on the seed and `s`, which makes
//! resuming exact without saving sampler state).

use std::path::{Path, PathBuf};

use rayon::prelude::*;

use commonrep_data::camera::parse_size;
use commonrep_data::image_io::rgb_to_gray;
use commonrep_data::preprocess::{canny_edges, chebyshev_distance, encode_depth, DepthEncoding};
use commonrep_data::sampler::{PairSampler, PairSamplerConfig, SplitMix64};
use commonrep_data::synth::{drive_name, generate, SynthConfig};
use commonrep_data::{project_scans, DepthRange, FrameRange, ImageF32, NetworkView, Sequence};

use crate::config::{DataConfig, DataSource};
use crate::error::{Result, TrainError};

/// One frame as the networks see it.
#[derive(Debug, Clone)]
pub struct PreparedFrame {
    pub image: ImageF32,
    /// The network's depth input (encoded).
    pub depth: ImageF32,
    pub edges: ImageF32,
    /// Metric depth (camera z) at the network size, for lifting keypoints in evaluation.
    pub metric_depth: commonrep_data::DepthMap,
    pub world_from_camera: Option<nalgebra::Isometry3<f64>>,
}

/// Opens the configured data source (generating synthetic data into its cache when missing).
pub fn open_source(source: &DataSource) -> Result<Sequence> {
    match source {
        DataSource::Synthetic {
            frames,
            seed,
            image_size,
            cache_dir,
        } => {
            let (width, height) = parse_size(image_size)?;
            let dir = synthetic_cache(cache_dir, *frames, *seed, width, height);
            if !dir.join(drive_name(0)).join("poses.txt").is_file() {
                let config = SynthConfig {
                    frames: *frames,
                    seed: *seed,
                    width,
                    height,
                    ..SynthConfig::default()
                };
                std::fs::create_dir_all(cache_dir).map_err(|e| TrainError::io(cache_dir, e))?;
                generate(&dir, &config)?;
            }
            Ok(Sequence::kitti_raw(&dir.join(drive_name(0)), 2)?)
        }
        DataSource::KittiRaw { drive, camera } => Ok(Sequence::kitti_raw(drive, *camera)?),
        DataSource::KittiOdometry { sequence, camera } => {
            Ok(Sequence::kitti_odometry(sequence, *camera)?)
        }
        DataSource::Manifest { path, camera, .. } => Ok(Sequence::manifest(path, *camera)?),
    }
}

/// The cache folder of one synthetic data set; its name holds every parameter, so a changed
/// config never reuses stale frames.
pub fn synthetic_cache(
    cache_dir: &Path,
    frames: usize,
    seed: u64,
    width: u32,
    height: u32,
) -> PathBuf {
    cache_dir.join(format!("synth-{frames}f-seed{seed}-{width}x{height}"))
}

pub fn undistort(source: &DataSource) -> bool {
    matches!(
        source,
        DataSource::Manifest {
            undistort: true,
            ..
        }
    )
}

/// The camera of the network's view of `seq`.
pub fn network_camera(seq: &Sequence, config: &DataConfig) -> Result<commonrep_data::Camera> {
    Ok(NetworkView::new(
        &seq.camera,
        undistort(&config.source),
        config.width,
        config.height,
    )?
    .camera)
}

/// Prepares the frames of `range` at the configured network size, in parallel.
pub fn prepare(
    seq: &Sequence,
    config: &DataConfig,
    range: FrameRange,
) -> Result<Vec<PreparedFrame>> {
    let split = seq.split(range)?;
    let view = NetworkView::new(
        &split.camera,
        undistort(&config.source),
        config.width,
        config.height,
    )?;
    let depth_range = DepthRange::new(config.min_depth, config.max_depth)?;
    let encoding: DepthEncoding = config.depth_encoding.parse()?;
    let canny = config.canny.params();
    (0..split.len())
        .into_par_iter()
        .map(|i| {
            let image = ImageF32::from_gray8(&rgb_to_gray(&view.image(&split.load_image(i)?)?));
            let clouds = split.load_clouds(i)?;
            let projection = project_scans(&view.camera, &split.scans(&clouds), &depth_range)?;
            let depth = encode_depth(&projection.depth, encoding, &depth_range);
            let edges = canny_edges(&image, &canny);
            Ok(PreparedFrame {
                image,
                depth,
                edges,
                metric_depth: projection.depth,
                world_from_camera: split.frames[i].world_from_camera,
            })
        })
        .collect()
}

/// A Double Siamese batch as flat `[batch, 1, H, W]` arrays.
#[derive(Debug, Clone, PartialEq)]
pub struct PairBatch {
    pub image_1: Vec<f32>,
    pub image_2: Vec<f32>,
    pub depth_1: Vec<f32>,
    pub depth_2: Vec<f32>,
    pub delta: Vec<f32>,
    pub size: usize,
}

/// A Common Edges batch as flat `[batch, 1, H, W]` arrays.
#[derive(Debug, Clone, PartialEq)]
pub struct EdgeBatch {
    pub image: Vec<f32>,
    pub depth: Vec<f32>,
    pub edges: Vec<f32>,
    pub size: usize,
}

/// Seed of the batch of `step` (validation uses a different stream).
fn step_seed(seed: u64, step: u64, stream: u64) -> u64 {
    let mut r = SplitMix64::new(seed ^ stream.wrapping_mul(0xA076_1D64_78BD_642F));
    r.next_u64() ^ step.wrapping_mul(0xE703_7ED1_A0B4_28DB)
}

pub const TRAIN_STREAM: u64 = 1;
pub const VALIDATION_STREAM: u64 = 2;

pub fn pair_batch(
    frames: &[PreparedFrame],
    sampler: &PairSamplerConfig,
    chebyshev_downsample: u32,
    batch: usize,
    seed: u64,
    step: u64,
    stream: u64,
) -> Result<PairBatch> {
    let mut s = PairSampler::new(*sampler, &[frames.len()], step_seed(seed, step, stream))?;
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
        let (f1, f2) = (&frames[pair.first.frame], &frames[pair.second.frame]);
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

pub fn edge_batch(
    frames: &[PreparedFrame],
    batch: usize,
    seed: u64,
    step: u64,
    stream: u64,
) -> EdgeBatch {
    let mut r = SplitMix64::new(step_seed(seed, step, stream));
    let mut b = EdgeBatch {
        image: Vec::new(),
        depth: Vec::new(),
        edges: Vec::new(),
        size: batch,
    };
    for _ in 0..batch {
        let f = &frames[r.below(frames.len())];
        b.image.extend_from_slice(&f.image.data);
        b.depth.extend_from_slice(&f.depth.data);
        b.edges.extend_from_slice(&f.edges.data);
    }
    b
}
