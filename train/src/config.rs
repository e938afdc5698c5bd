//! The training config: one TOML file holds everything a run needs. Unknown keys and impossible
//! values are errors that name the key; `--set key.path=value` overrides are applied to the
//! parsed TOML before it is checked, so the resolved config is what gets validated and saved.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

pub use commonrep_data::camera::ImageSize;
pub use commonrep_data::preprocess::DepthEncoding;
pub use commonrep_data::synth::Appearance;
pub use commonrep_data::targets::EdgeTarget;
pub use commonrep_data::FrameRange;
pub use commonrep_model::{
    Architecture, CrossDirection, EdgeLoss, GeneratorConfig, ImageBackbone, Norm,
};

use crate::error::{Result, TrainError};

/// A whole training config, one TOML file (see the module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// `[data]`: sources, splits and frame preparation.
    pub data: DataConfig,
    /// `[model]`: the architecture and the generator.
    pub model: ModelConfig,
    /// `[loss]`: the norm and the Common Edges terms.
    pub loss: LossConfig,
    /// `[optimizer]`: Adam and the learning-rate schedule.
    pub optimizer: OptimizerConfig,
    /// `[training]`: batches, steps, intervals, seed and run folder.
    pub training: TrainingConfig,
}

/// Where frames come from, and the splits: either one `source` with `train_frames` and
/// `validation_frames`, or lists `[[data.train]]` and `[[data.validation]]` of sources with
/// their own frame ranges (several drives or sequences, of any kinds).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataConfig {
    /// The one source of a one-source config (with `train_frames` and `validation_frames`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<DataSource>,
    /// Network input size, multiples of 2^levels.
    pub width: u32,
    /// Network input height, a multiple of 2^levels.
    pub height: u32,
    /// Frame ranges `START..END` of `source`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub train_frames: Option<FrameRange>,
    /// Validation frames `START..END` of `source`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub validation_frames: Option<FrameRange>,
    /// Where prepared frames are cached on disk (keyed by everything that affects them).
    #[serde(default = "default_prepared_cache")]
    pub prepared_cache: PathBuf,
    /// How the network's depth input is encoded: `linear` (the default) or `inverse`.
    #[serde(default)]
    pub depth_encoding: DepthEncoding,
    /// Points nearer than this are not projected, metres; also the `inverse` encoding's scale.
    #[serde(default = "default_min_depth")]
    pub min_depth: f32,
    /// Points beyond this are not projected, metres; also the `linear` encoding's scale.
    #[serde(default = "default_max_depth")]
    pub max_depth: f32,
    /// Double Siamese pair sampling.
    #[serde(default)]
    pub sampler: SamplerConfig,
    /// Canny settings of the edge targets.
    #[serde(default)]
    pub canny: CannyConfig,
    /// Densify the projected depth (Ku et al. 2018) before the network sees it, in training,
    /// evaluation and localisation alike.
    #[serde(default)]
    pub densify: bool,
    /// Give the image network the colour image (three channels) instead of the grey one. Only
    /// an image backbone takes it (its ImageNet weights were trained on colour); the Canny
    /// edges of the target, the gates and the baselines stay grey.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub colour: bool,
    /// The Common Edges target.
    #[serde(default)]
    pub target: TargetConfig,
    /// The depth input as a local map of neighbouring scans instead of the frame's own.
    #[serde(default, skip_serializing_if = "LocalMapConfig::is_own_scan")]
    pub local_map: LocalMapConfig,
    /// Training-time augmentation of Common Edges samples.
    #[serde(default)]
    pub augment: AugmentConfig,
    /// The training splits of a config that lists its sources (`[[data.train]]`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub train: Vec<SourceSplit>,
    /// The validation splits of a config that lists its sources (`[[data.validation]]`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub validation: Vec<SourceSplit>,
}

/// The Common Edges training target (data crate `targets`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TargetConfig {
    /// `canny` (the paper), `depth`, `common` or `union`.
    pub kind: EdgeTarget,
    /// Relative depth step of a discontinuity.
    pub depth_step: f32,
    /// Pixels between a common Canny edge and its depth discontinuity.
    pub common_radius: u32,
    /// Gaussian softening of the target (px), 0 for binary.
    pub soft_sigma: f32,
    /// Which depth the target's discontinuities are found in: the depth network's input
    /// (`input`, densified when `data.densify` is on) or the projected scans as they are
    /// (`projected`).
    #[serde(skip_serializing_if = "TargetDepth::is_input")]
    pub depth: TargetDepth,
}

/// Which depth the target's discontinuities are found in (`data.target.depth`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TargetDepth {
    /// The depth network's input: the densified depth when `data.densify` is on.
    #[default]
    Input,
    /// The projected scans, also when the network's input is densified: a densified input
    /// with the target the sparse depth gives (the same as `input` without densification).
    /// Densification moves discontinuities where its fill guesses, and its target holds
    /// about twice the edges (docs/results.md), so the two are separate choices.
    Projected,
}

impl TargetDepth {
    fn is_input(&self) -> bool {
        *self == TargetDepth::Input
    }
}

impl Default for TargetConfig {
    fn default() -> Self {
        let d = commonrep_data::targets::EdgeTargetParams::default();
        TargetConfig {
            kind: d.kind,
            depth_step: d.depth_step,
            common_radius: d.common_radius,
            soft_sigma: d.soft_sigma,
            depth: TargetDepth::Input,
        }
    }
}

impl TargetConfig {
    /// The data crate's edge-target parameters.
    pub fn params(&self) -> commonrep_data::targets::EdgeTargetParams {
        commonrep_data::targets::EdgeTargetParams {
            kind: self.kind,
            depth_step: self.depth_step,
            common_radius: self.common_radius,
            soft_sigma: self.soft_sigma,
        }
    }
}

/// The largest `data.local_map.radius`: each frame's map loads `2 radius + 1` scans.
pub const MAX_LOCAL_MAP_RADIUS: usize = 8;

/// Where each frame's depth input comes from: its own scans (the default, radius 0), or a local
/// map, the scans of the frames within `radius` moved into its camera with the poses, as a
/// LiDAR map is seen by a camera localised in it (`commonrep localize --map-radius`). A depth
/// network trained on such maps sees, in training, the kind of depth it is given when
/// localising; evaluation then scores the image against the map seen from the true pose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LocalMapConfig {
    /// Frames on each side whose scans join the map (0: the frame's own scans only).
    pub radius: usize,
    /// Whether the frame's own scans are part of its map (false: a map made at other times).
    pub own_scan: bool,
}

impl Default for LocalMapConfig {
    fn default() -> Self {
        LocalMapConfig {
            radius: 0,
            own_scan: true,
        }
    }
}

impl LocalMapConfig {
    /// The default: the frame's own scans, as the paper trains.
    pub fn is_own_scan(&self) -> bool {
        *self == LocalMapConfig::default()
    }

    /// What is wrong with these settings, as `(key below data.local_map, why)`.
    pub fn problem(&self) -> Option<(&'static str, String)> {
        if self.radius > MAX_LOCAL_MAP_RADIUS {
            return Some((
                "radius",
                format!("{} is more than {MAX_LOCAL_MAP_RADIUS}", self.radius),
            ));
        }
        if self.radius == 0 && !self.own_scan {
            return Some((
                "own_scan",
                "false leaves an empty map: it needs a radius of at least 1".into(),
            ));
        }
        None
    }

    /// The depth input in words, for reports.
    pub fn describe(&self) -> String {
        match (self.radius, self.own_scan) {
            (0, _) => "each frame's own scans".into(),
            (r, true) => {
                format!("local maps of the scans within {r} frames, the own scan included")
            }
            (r, false) => {
                format!("local maps of the scans within {r} frames, without the own scan")
            }
        }
    }
}

/// Augmentation of Common Edges training samples; validation and evaluation stay full-size and
/// untouched. The networks are fully convolutional, so they train on crops and run on frames.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AugmentConfig {
    /// Random crops `[width, height]` (multiples of 2^levels, at most the network size).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub crop: Option<[u32; 2]>,
    /// Mirror image, depth and target together with probability 0.5.
    #[serde(default)]
    pub flip: bool,
    /// Image gain uniform in `1 +- brightness` and offset in `+- brightness / 2` (0: off).
    #[serde(default)]
    pub brightness: f32,
    /// Zoom `[min, max]` (both at least 1): each sample is cut from a window `1 / zoom` of the
    /// crop's size and magnified to it, as a longer focal length would see it: image and
    /// target resampled bilinearly, a sparse depth map's returns moved to their magnified
    /// pixels (so it gets sparser, as the same scan would be through that lens), a densified
    /// one sampled at the nearest pixel. Needs `crop`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub zoom: Option<[f32; 2]>,
    /// Image gamma: intensities raised to `(1 + gamma)^u`, `u` uniform in [-1, 1] (0: off).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub gamma: f32,
    /// Gaussian sensor noise of this standard deviation on the image, intensities in [0, 1]
    /// (0: off).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub noise: f32,
    /// Probability that a sample's image gets a cast shadow (a random, soft-edged region
    /// darkened to 30-70 % of its light) that its depth and target do not show: image edges
    /// the image network must learn are no depth edges (0: off).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub shadows: f32,
}

fn is_zero(v: &f32) -> bool {
    *v == 0.0
}

/// The largest zoom `data.augment.zoom` accepts: beyond it a 128 px crop is cut from a window
/// of under 32 px.
pub const MAX_ZOOM: f32 = 4.0;

impl AugmentConfig {
    /// Whether any augmentation is on.
    pub fn is_active(&self) -> bool {
        self.crop.is_some()
            || self.flip
            || self.brightness > 0.0
            || self.zoom.is_some()
            || self.gamma > 0.0
            || self.noise > 0.0
            || self.shadows > 0.0
    }
}

/// One source and the frames of it that a split uses.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SourceSplit {
    /// The source.
    pub source: DataSource,
    /// `START..END` (`START..` to the end).
    #[serde(default = "default_all_frames")]
    pub frames: FrameRange,
    /// This split's share of the training draws, in (0, 1], spread over its frames; splits
    /// without one share what is left by frames, and without any share every frame is equally
    /// likely (so 112 real frames can take half of each batch beside 10000 synthetic ones).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub share: Option<f64>,
}

impl DataConfig {
    fn splits(&self, frames: &Option<FrameRange>, list: &[SourceSplit]) -> Vec<SourceSplit> {
        match (&self.source, frames) {
            (Some(source), Some(frames)) => vec![SourceSplit {
                source: source.clone(),
                frames: *frames,
                share: None,
            }],
            _ => list.to_vec(),
        }
    }

    /// The training sources with their frame ranges.
    pub fn train_splits(&self) -> Vec<SourceSplit> {
        self.splits(&self.train_frames, &self.train)
    }

    /// The validation sources with their frame ranges.
    pub fn validation_splits(&self) -> Vec<SourceSplit> {
        self.splits(&self.validation_frames, &self.validation)
    }
}

/// A source of frames, its kind named by `kind` in the TOML (`synthetic`, `kitti_raw`,
/// `kitti_odometry`, `manifest`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, tag = "kind", rename_all = "snake_case")]
pub enum DataSource {
    /// Generated by the synthetic street generator into `cache_dir` (reused when it exists and
    /// matches). `frames` per drive; every drive is its own sequence for training (pairs stay
    /// within a drive), evaluation reads drive 0.
    Synthetic {
        /// Frames per drive.
        frames: usize,
        /// Seed of the data set.
        seed: u64,
        /// Camera image size, `WIDTHxHEIGHT` pixels (default 496x144).
        #[serde(default = "default_synth_size")]
        image_size: ImageSize,
        /// Folder that holds the generated data set, in a subfolder named by every parameter.
        cache_dir: PathBuf,
        /// Number of drives, each its own street (default 1).
        #[serde(default = "default_synth_drives")]
        drives: usize,
        /// How much of what the camera sees varies: `plain` (the default) or `randomised`.
        #[serde(default)]
        appearance: Appearance,
        /// Scan only the LiDAR columns the camera can see (about a quarter of the rays).
        #[serde(default)]
        crop_scans: bool,
    },
    /// A KITTI raw drive.
    KittiRaw {
        /// The drive folder (`<date>/<drive>/`, calibration in `<date>/`).
        drive: PathBuf,
        /// The camera, 0-3 (default 2).
        #[serde(default = "default_kitti_camera")]
        camera: usize,
    },
    /// A KITTI odometry sequence.
    KittiOdometry {
        /// The sequence folder (`sequences/NN/`).
        sequence: PathBuf,
        /// The camera, 0-3 (default 2).
        #[serde(default = "default_kitti_camera")]
        camera: usize,
    },
    /// A recording described by a manifest file.
    Manifest {
        /// The manifest file.
        path: PathBuf,
        /// The camera, by its index in the manifest (default 0).
        #[serde(default)]
        camera: usize,
        /// Remap a fisheye camera into a virtual pinhole with its own K before the network sees it
        /// (default off; ignored for pinhole cameras).
        #[serde(default)]
        undistort: bool,
    },
}

/// Double Siamese pair sampling (`[data.sampler]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SamplerConfig {
    /// Probability that a pair is similar, in [0, 1] (default 0.5).
    pub p_similar: f64,
    /// `[lo, hi]`: a similar partner is `lo` to `hi` frames away, inclusive (default [1, 3]).
    pub similar_window: [usize; 2],
    /// A dissimilar partner is at least this many frames away in the same sequence (default 20).
    pub dissimilar_gap: usize,
    /// For the validation split, which may be too short for `dissimilar_gap` (defaults to it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub validation_dissimilar_gap: Option<usize>,
    /// Box-downsampling factor of the images before their Chebyshev distance `delta` (default 8;
    /// 1 is the paper's per-pixel distance).
    pub chebyshev_downsample: u32,
}

impl Default for SamplerConfig {
    fn default() -> Self {
        SamplerConfig {
            p_similar: 0.5,
            similar_window: [1, 3],
            dissimilar_gap: 20,
            validation_dissimilar_gap: None,
            chebyshev_downsample: 8,
        }
    }
}

/// Canny edge detection of the targets (`[data.canny]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CannyConfig {
    /// Lower hysteresis threshold, grey levels 0-255 (default 50).
    pub low: f32,
    /// Upper hysteresis threshold, grey levels 0-255 (default 150).
    pub high: f32,
    /// Gaussian pre-blur sigma, pixels; 0 for none (the default).
    pub blur_sigma: f32,
}

impl CannyConfig {
    /// The data crate's Canny parameters.
    pub fn params(&self) -> commonrep_data::preprocess::CannyParams {
        commonrep_data::preprocess::CannyParams {
            low: self.low,
            high: self.high,
            blur_sigma: self.blur_sigma,
        }
    }
}

impl Default for CannyConfig {
    fn default() -> Self {
        CannyConfig {
            low: 50.0,
            high: 150.0,
            blur_sigma: 0.0,
        }
    }
}

/// The `[model]` table: the architecture and the model crate's generator settings, one flat
/// table as configs have always written it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "ModelTable")]
pub struct ModelConfig {
    /// `double_siamese` or `common_edges`.
    pub architecture: Architecture,
    /// What the image CR is made of: the image network's output (the paper), or that output
    /// gating the image's own soft Canny edges. It adds no weights, so a run may fine-tune
    /// with a gate from weights trained without one.
    #[serde(default, skip_serializing_if = "ImageCr::is_network")]
    pub image_cr: ImageCr,
    /// What the depth CR is: the depth network's output (the paper), or the depth's own
    /// discontinuities, softened as the target is, with no network at all.
    #[serde(default, skip_serializing_if = "DepthCr::is_network")]
    pub depth_cr: DepthCr,
    /// `[model.image_backbone]`: a pretrainable encoder-decoder for the image generator in
    /// place of the levels (the depth generator keeps them); none in the paper.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image_backbone: Option<ImageBackboneConfig>,
    /// The generator's settings: every other key of `[model]`.
    #[serde(flatten)]
    pub generator: GeneratorConfig,
}

/// The `[model.image_backbone]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImageBackboneConfig {
    /// The encoder-decoder: `mobilenet_v2`.
    pub kind: ImageBackbone,
    /// The encoder's pretrained weights, loaded when a run starts afresh (neither resumed nor
    /// `training.init_from`): a PyTorch state dict of MobileNetV2 (`features.N...` keys, as
    /// torchvision and most ports write them). Without it the encoder starts from random
    /// weights.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weights: Option<PathBuf>,
    /// The encoder's learning rate as a fraction of the schedule's (default 0.1), so that
    /// fine-tuning keeps what the pretrained weights know; the decoder and head take the full
    /// rate.
    #[serde(default = "default_backbone_lr_factor")]
    pub learning_rate_factor: f64,
}

fn default_backbone_lr_factor() -> f64 {
    0.1
}

impl ModelConfig {
    /// Whether weights trained for `other` fit these networks: the same architecture and
    /// generators (how the CRs are made from the generators' outputs has no weights).
    pub fn same_networks(&self, other: &ModelConfig) -> bool {
        self.same_depth_network(other) && self.image_backbone_kind() == other.image_backbone_kind()
    }

    /// Whether a depth generator trained for `other` fits this config's (`training.init_only
    /// = "depth"`): the same architecture and generator settings, whatever the image backbone.
    pub fn same_depth_network(&self, other: &ModelConfig) -> bool {
        self.architecture == other.architecture && self.generator == other.generator
    }

    /// The image generator's backbone, if any.
    pub fn image_backbone_kind(&self) -> Option<ImageBackbone> {
        self.image_backbone.as_ref().map(|b| b.kind)
    }

    /// The learning rate of the image backbone's encoder as a fraction of the schedule's (1
    /// without a backbone).
    pub fn backbone_lr_factor(&self) -> f64 {
        self.image_backbone
            .as_ref()
            .map_or(1.0, |b| b.learning_rate_factor)
    }
}

/// How the image CR is formed (`model.image_cr`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ImageCr {
    /// The image network's output (the paper).
    #[default]
    Network,
    /// The image network's output times the image's own Canny edges (`[data.canny]`), softened
    /// as the target is (`data.target.soft_sigma`). The common-edge target is such Canny edges
    /// where a depth discontinuity is near, so the network only has to say which of the image's
    /// edges are object outlines, a blurry region-scale decision an encoder-decoder makes well,
    /// while the edges' sharp position comes from the image itself. Common Edges only.
    CannyGated,
}

impl ImageCr {
    fn is_network(&self) -> bool {
        *self == ImageCr::Network
    }

    /// The config's name.
    pub fn key(&self) -> &'static str {
        match self {
            ImageCr::Network => "network",
            ImageCr::CannyGated => "canny_gated",
        }
    }
}

/// How the depth CR is formed (`model.depth_cr`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DepthCr {
    /// The depth network's output (the paper).
    #[default]
    Network,
    /// The depth discontinuities of the network's depth input (`data.target.depth_step`;
    /// densified when `data.densify` is on), softened by `data.target.soft_sigma`: no network.
    /// A depth network draws the discontinuities of a densified depth almost exactly
    /// (docs/results.md), so it is computed instead, and the image CR is trained to meet it
    /// (through the target and the cross term). Common Edges only.
    DepthEdges,
}

impl DepthCr {
    fn is_network(&self) -> bool {
        *self == DepthCr::Network
    }

    /// The config's name.
    pub fn key(&self) -> &'static str {
        match self {
            DepthCr::Network => "network",
            DepthCr::DepthEdges => "depth_edges",
        }
    }
}

/// serde cannot reject unknown keys of a struct with a flattened member, so the table is read
/// in two steps: `architecture`, `image_cr` and `depth_cr` (an error names the key), then
/// every other key as the generator's, which rejects unknown ones.
#[derive(Deserialize)]
struct ModelTable {
    architecture: Architecture,
    #[serde(default)]
    image_cr: ImageCr,
    #[serde(default)]
    depth_cr: DepthCr,
    #[serde(default)]
    image_backbone: Option<ImageBackboneConfig>,
    #[serde(flatten)]
    generator: toml::Table,
}

impl TryFrom<ModelTable> for ModelConfig {
    type Error = String;
    fn try_from(table: ModelTable) -> std::result::Result<Self, String> {
        let generator = serde_path_to_error::deserialize(toml::Value::Table(table.generator))
            .map_err(|e| e.to_string())?;
        Ok(ModelConfig {
            architecture: table.architecture,
            image_cr: table.image_cr,
            depth_cr: table.depth_cr,
            image_backbone: table.image_backbone,
            generator,
        })
    }
}

impl std::fmt::Display for ModelConfig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let g = &self.generator;
        write!(
            f,
            "{} network with channels {:?} (kernel {}, batch norm {}, skips {}, transposed {}, {} convolution(s) per level{}{}{}{})",
            self.architecture,
            g.channels,
            g.kernel_size,
            g.batch_norm,
            g.skip_connections,
            g.transposed_convolution,
            g.convolutions_per_level,
            match g.instance_norm_levels {
                0 => String::new(),
                n => format!(", instance norm in the first {n} encoder level(s)"),
            },
            match self.image_cr {
                ImageCr::Network => "",
                ImageCr::CannyGated => ", the image CR gating the image's Canny edges",
            },
            match self.depth_cr {
                DepthCr::Network => "",
                DepthCr::DepthEdges => ", the depth CR the depth's own edges",
            },
            match self.image_backbone_kind() {
                None => "",
                Some(ImageBackbone::MobileNetV2) => {
                    ", the image generator MobileNetV2 with a U-Net decoder"
                }
            }
        )
    }
}

/// More would only slow the networks past what these CPUs can train.
pub const MAX_CONVOLUTIONS_PER_LEVEL: usize = 4;

/// The `[loss]` table.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossConfig {
    /// `l1_mean`, `l1_sum` or `l2_mean`.
    #[serde(default)]
    pub norm: Norm,
    /// Common Edges edge terms: `norm` (the paper), `balanced_bce`, `dice`, `dice_bce` or `tversky`.
    #[serde(default)]
    pub edge_loss: EdgeLoss,
    /// Weight of the Common Edges cross term (the paper: 1).
    #[serde(default = "default_cross_weight")]
    pub cross_weight: f32,
    /// Which network the cross term trains: `mutual` (the paper) or `image_follows_depth`.
    #[serde(default)]
    pub cross_direction: CrossDirection,
}

/// The `[optimizer]` table: Adam and the learning-rate schedule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OptimizerConfig {
    /// The learning rate (at the first step, under a schedule).
    pub learning_rate: f64,
    /// Adam's beta 1 (default 0.9).
    #[serde(default = "default_beta1")]
    pub beta1: f32,
    /// Adam's beta 2 (default 0.999).
    #[serde(default = "default_beta2")]
    pub beta2: f32,
    /// Weight decay, 0 for none (the default).
    #[serde(default)]
    pub weight_decay: f32,
    /// `constant` or `cosine` (to `learning_rate * final_lr_fraction` at the last step).
    #[serde(default)]
    pub schedule: Schedule,
    /// The cosine schedule's last learning rate as a fraction of `learning_rate`, in [0, 1]
    /// (default 0.1).
    #[serde(default = "default_final_fraction")]
    pub final_lr_fraction: f64,
}

/// The learning-rate schedule (`optimizer.schedule`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Schedule {
    /// `learning_rate` throughout.
    #[default]
    Constant,
    /// Half a cosine from `learning_rate` to `learning_rate * final_lr_fraction`.
    Cosine,
}

/// The `[training]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingConfig {
    /// Samples (pairs, for Double Siamese) per step.
    pub batch_size: usize,
    /// Steps of the whole run (a resume continues up to it).
    pub steps: usize,
    /// Validate every this many steps, and at the last.
    pub validation_interval: usize,
    /// Fixed validation batches averaged per validation.
    pub validation_batches: usize,
    /// Write a checkpoint every this many steps, and at the last.
    pub checkpoint_interval: usize,
    /// Seed of the initial weights and of every batch.
    pub seed: u64,
    /// The run folder (`commonrep train --out` overrides it).
    pub output_dir: PathBuf,
    /// Start from the weights of another run's checkpoint (fine-tuning); the networks must
    /// agree. The optimiser and schedule start afresh; resuming a fine-tuning run continues
    /// from its own checkpoint.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init_from: Option<PathBuf>,
    /// Take only this generator's weights from `init_from` (`"depth"`); the other starts as a
    /// fresh run's would, its backbone's pretrained weights included. The source's generator
    /// must have this config's settings; the rest of its `[model]` may differ (a run with an
    /// ImageNet image backbone can take the depth generator of a run without one).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init_only: Option<InitOnly>,
}

/// Which generator `training.init_only` takes from `training.init_from`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InitOnly {
    /// The depth generator.
    Depth,
}

fn default_min_depth() -> f32 {
    commonrep_data::projection::DEFAULT_MIN_DEPTH
}
fn default_max_depth() -> f32 {
    commonrep_data::projection::DEFAULT_MAX_DEPTH
}
fn default_cross_weight() -> f32 {
    1.0
}
fn default_all_frames() -> FrameRange {
    FrameRange::ALL
}
fn default_prepared_cache() -> PathBuf {
    PathBuf::from("out/cache/prepared")
}
fn default_synth_size() -> ImageSize {
    ImageSize {
        width: 496,
        height: 144,
    }
}
fn default_synth_drives() -> usize {
    1
}
fn default_kitti_camera() -> usize {
    2
}
fn default_beta1() -> f32 {
    0.9
}
fn default_beta2() -> f32 {
    0.999
}
fn default_final_fraction() -> f64 {
    0.1
}

/// Applies `key.path=value` overrides to a parsed TOML table. The value is read as a TOML value
/// (`3`, `0.5`, `true`, `"text"`, `[16, 32]`) and, failing that, taken as a bare string.
pub fn apply_override(root: &mut toml::Table, spec: &str) -> Result<()> {
    let (path, value) = spec
        .split_once('=')
        .ok_or_else(|| TrainError::Config(format!("--set `{spec}` is not key.path=value")))?;
    let value = value.trim();
    let parsed: toml::Value = toml::from_str::<toml::Table>(&format!("v = {value}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(value.to_string()));
    let keys: Vec<&str> = path.trim().split('.').collect();
    let (last, parents) = keys
        .split_last()
        .ok_or_else(|| TrainError::Config(format!("--set `{spec}`: empty key")))?;
    let mut table = root;
    let mut i = 0;
    while i < parents.len() {
        let entry = table
            .entry(parents[i].to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        // A list of tables (`[[data.train]]`) is entered by an index: `data.train.0.frames`.
        let entry = if let toml::Value::Array(items) = entry {
            let list = keys[..=i].join(".");
            let index = parents
                .get(i + 1)
                .and_then(|n| n.parse::<usize>().ok())
                .ok_or_else(|| {
                    TrainError::Config(format!(
                        "--set `{spec}`: `{list}` is a list; name an element by its index, as `{list}.0`"
                    ))
                })?;
            i += 1;
            let len = items.len();
            items.get_mut(index).ok_or_else(|| {
                TrainError::Config(format!(
                    "--set `{spec}`: `{list}` has {len} elements, element {index} asked"
                ))
            })?
        } else {
            entry
        };
        table = entry.as_table_mut().ok_or_else(|| {
            TrainError::Config(format!(
                "--set `{spec}`: `{}` is not a table",
                keys[..=i].join(".")
            ))
        })?;
        i += 1;
    }
    table.insert(last.to_string(), parsed);
    Ok(())
}

impl SamplerConfig {
    /// The data crate's sampler settings, for training or validation pairs.
    pub fn pair_sampler(&self, validation: bool) -> commonrep_data::sampler::PairSamplerConfig {
        commonrep_data::sampler::PairSamplerConfig {
            p_similar: self.p_similar,
            similar_window: (self.similar_window[0], self.similar_window[1]),
            dissimilar_gap: if validation {
                self.validation_dissimilar_gap
                    .unwrap_or(self.dissimilar_gap)
            } else {
                self.dissimilar_gap
            },
        }
    }
}

/// What a checkpoint says about itself (`state.toml`; `checkpoint::CheckpointState`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointState {
    /// Steps completed.
    pub step: usize,
    /// The model the weights belong to; loading them into another is refused.
    pub model: ModelConfig,
}

impl CheckpointState {
    /// Parses the text of a checkpoint's `state.toml`; `path` names the file in errors.
    pub fn from_toml_str(path: &Path, text: &str) -> Result<Self> {
        toml::from_str(text).map_err(|e| TrainError::Checkpoint {
            path: path.to_path_buf(),
            message: e.to_string(),
        })
    }
}

impl TrainConfig {
    /// Reads a config file, applies overrides, and checks every value.
    pub fn load(path: &Path, overrides: &[String]) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| TrainError::io(path, e))?;
        Self::from_toml_str(&text, overrides).map_err(|e| match e {
            TrainError::Config(m) => TrainError::ConfigFile {
                path: path.to_path_buf(),
                message: m,
            },
            other => other,
        })
    }

    /// Parses a config from TOML text, applies overrides, and checks every value.
    pub fn from_toml_str(text: &str, overrides: &[String]) -> Result<Self> {
        let mut table: toml::Table =
            toml::from_str(text).map_err(|e| TrainError::Config(e.to_string()))?;
        for o in overrides {
            apply_override(&mut table, o)?;
        }
        let config: TrainConfig = serde_path_to_error::deserialize(toml::Value::Table(table))
            .map_err(|e| TrainError::Config(e.to_string()))?;
        config.validate()?;
        Ok(config)
    }

    /// The config as TOML, as a run folder's `config.toml` holds it.
    pub fn to_toml(&self) -> Result<String> {
        toml::to_string_pretty(self)
            .map_err(|e| TrainError::Config(format!("the config does not serialise: {e}")))
    }

    /// Checks every value; the error names the first bad key.
    pub fn validate(&self) -> Result<()> {
        let bad = |key: &str, why: String| Err(TrainError::Config(format!("`{key}`: {why}")));
        let m = &self.model.generator;
        if m.channels.is_empty() || m.channels.len() > 6 || m.channels.contains(&0) {
            return bad(
                "model.channels",
                "needs 1 to 6 positive channel counts".into(),
            );
        }
        if !(1..=MAX_CONVOLUTIONS_PER_LEVEL).contains(&m.convolutions_per_level) {
            return bad(
                "model.convolutions_per_level",
                format!(
                    "{} is not 1 to {MAX_CONVOLUTIONS_PER_LEVEL}",
                    m.convolutions_per_level
                ),
            );
        }
        if m.instance_norm_levels > m.channels.len() {
            return bad(
                "model.instance_norm_levels",
                format!(
                    "{} is more than the {} levels of `model.channels`",
                    m.instance_norm_levels,
                    m.channels.len()
                ),
            );
        }
        if self.training.init_only.is_some() && self.training.init_from.is_none() {
            return bad(
                "training.init_only",
                "needs `training.init_from`, the run to take the generator from".into(),
            );
        }
        if let Some(b) = &self.model.image_backbone {
            if !(b.learning_rate_factor > 0.0 && b.learning_rate_factor <= 10.0) {
                return bad(
                    "model.image_backbone.learning_rate_factor",
                    format!("{} is not in (0, 10]", b.learning_rate_factor),
                );
            }
        }
        if self.data.colour {
            let why = if self.model.image_backbone.is_none() {
                Some("only an image backbone (`[model.image_backbone]`) takes colour; the paper's generator takes grey")
            } else if self.model.architecture != Architecture::CommonEdges {
                Some("colour is built for the Common Edges architecture only")
            } else if self.model.image_cr == ImageCr::CannyGated {
                Some("a Canny-gated image CR gates grey edges; use `model.image_cr = \"network\"` with colour")
            } else {
                None
            };
            if let Some(why) = why {
                return bad("data.colour", why.into());
            }
        }
        if m.kernel_size.is_multiple_of(2) {
            return bad(
                "model.kernel_size",
                format!("{} is not an odd positive size", m.kernel_size),
            );
        }
        let multiple = 1u32 << m.channels.len();
        for (key, v) in [
            ("data.width", self.data.width),
            ("data.height", self.data.height),
        ] {
            if v == 0 || v % multiple != 0 {
                return bad(
                    key,
                    format!("{v} is not a positive multiple of 2^levels = {multiple}"),
                );
            }
            let limit = commonrep_data::camera::MAX_IMAGE_SIDE;
            if v > limit {
                return bad(
                    key,
                    format!("{v} exceeds the limit of {limit} pixels (MAX_IMAGE_SIDE)"),
                );
            }
        }
        if commonrep_data::DepthRange::new(self.data.min_depth, self.data.max_depth).is_err() {
            return bad("data.min_depth", "needs 0 < min_depth < max_depth".into());
        }
        let d = &self.data;
        let single =
            d.source.is_some() || d.train_frames.is_some() || d.validation_frames.is_some();
        let lists = !d.train.is_empty() || !d.validation.is_empty();
        if single && lists {
            return bad(
                "data.source",
                "give either `source` with `train_frames` and `validation_frames`, or `[[data.train]]` and `[[data.validation]]` lists, not both".into(),
            );
        }
        if single {
            for (key, present) in [
                ("data.source", d.source.is_some()),
                ("data.train_frames", d.train_frames.is_some()),
                ("data.validation_frames", d.validation_frames.is_some()),
            ] {
                if !present {
                    return bad(key, "missing (a one-source config needs `source`, `train_frames` and `validation_frames`)".into());
                }
            }
        }
        for (key, splits) in [
            ("data.train", d.train_splits()),
            ("data.validation", d.validation_splits()),
        ] {
            if splits.is_empty() {
                return bad(key, "no sources: give `source` with frame ranges, or at least one `[[data.train]]` and one `[[data.validation]]`".into());
            }
        }
        if d.validation.iter().any(|split| split.share.is_some()) {
            return bad(
                "data.validation.share",
                "shares weight the training draws; validation splits take none".into(),
            );
        }
        let shares: Vec<Option<f64>> = d.train.iter().map(|split| split.share).collect();
        if let Some((k, why)) = commonrep_data::sampler::share_problem(&shares) {
            return match k {
                Some(k) => bad(&format!("data.train.{k}.share"), why),
                None => bad("data.train.share", why),
            };
        }
        let t = &self.data.target;
        if !(t.depth_step > 0.0 && t.depth_step.is_finite()) {
            return bad(
                "data.target.depth_step",
                format!("{} is not positive", t.depth_step),
            );
        }
        if !(t.soft_sigma >= 0.0 && t.soft_sigma <= 10.0) {
            return bad(
                "data.target.soft_sigma",
                format!("{} is not in [0, 10]", t.soft_sigma),
            );
        }
        if t.common_radius > 16 {
            return bad(
                "data.target.common_radius",
                format!("{} is more than 16", t.common_radius),
            );
        }
        if !(self.loss.cross_weight >= 0.0 && self.loss.cross_weight.is_finite()) {
            return bad(
                "loss.cross_weight",
                format!("{} is not a non-negative number", self.loss.cross_weight),
            );
        }
        if let Some((key, why)) = self.data.local_map.problem() {
            return bad(
                match key {
                    "radius" => "data.local_map.radius",
                    _ => "data.local_map.own_scan",
                },
                why,
            );
        }
        for (key, name, made_otherwise) in [
            (
                "model.image_cr",
                self.model.image_cr.key(),
                self.model.image_cr != ImageCr::Network,
            ),
            (
                "model.depth_cr",
                self.model.depth_cr.key(),
                self.model.depth_cr != DepthCr::Network,
            ),
        ] {
            if made_otherwise && self.model.architecture != Architecture::CommonEdges {
                return bad(
                    key,
                    format!("`{name}` applies to `common_edges` networks only"),
                );
            }
        }
        let a = &self.data.augment;
        if a.is_active() && self.model.architecture != Architecture::CommonEdges {
            return bad(
                "data.augment",
                "augmentation applies to `common_edges` training only".into(),
            );
        }
        if let Some([cw, ch]) = a.crop {
            if cw == 0
                || ch == 0
                || cw % multiple != 0
                || ch % multiple != 0
                || cw > self.data.width
                || ch > self.data.height
            {
                return bad(
                    "data.augment.crop",
                    format!("[{cw}, {ch}] must be positive multiples of 2^levels = {multiple}, at most {}x{}", self.data.width, self.data.height),
                );
            }
        }
        if !(0.0..=0.5).contains(&a.brightness) {
            return bad(
                "data.augment.brightness",
                format!("{} is not in [0, 0.5]", a.brightness),
            );
        }
        if let Some([lo, hi]) = a.zoom {
            if a.crop.is_none() {
                return bad(
                    "data.augment.zoom",
                    "needs data.augment.crop: a zoomed sample is a magnified crop".into(),
                );
            }
            if !(1.0 <= lo && lo <= hi && hi <= MAX_ZOOM) {
                return bad(
                    "data.augment.zoom",
                    format!("[{lo}, {hi}] must satisfy 1 <= min <= max <= {MAX_ZOOM}"),
                );
            }
        }
        if !(0.0..=1.0).contains(&a.gamma) {
            return bad(
                "data.augment.gamma",
                format!("{} is not in [0, 1]", a.gamma),
            );
        }
        if !(0.0..=0.2).contains(&a.noise) {
            return bad(
                "data.augment.noise",
                format!("{} is not in [0, 0.2]", a.noise),
            );
        }
        if !(0.0..=1.0).contains(&a.shadows) {
            return bad(
                "data.augment.shadows",
                format!("{} is not a probability in [0, 1]", a.shadows),
            );
        }
        let s = &self.data.sampler;
        if !(0.0..=1.0).contains(&s.p_similar) {
            return bad(
                "data.sampler.p_similar",
                format!("{} is not in [0, 1]", s.p_similar),
            );
        }
        if s.similar_window[0] == 0 || s.similar_window[1] < s.similar_window[0] {
            return bad(
                "data.sampler.similar_window",
                format!("{:?} is not [lo, hi] with 1 <= lo <= hi", s.similar_window),
            );
        }
        if s.chebyshev_downsample == 0 {
            return bad(
                "data.sampler.chebyshev_downsample",
                "must be at least 1".into(),
            );
        }
        let o = &self.optimizer;
        if !(o.learning_rate > 0.0 && o.learning_rate.is_finite()) {
            return bad(
                "optimizer.learning_rate",
                format!("{} is not a positive number", o.learning_rate),
            );
        }
        if !(0.0..=1.0).contains(&o.final_lr_fraction) {
            return bad(
                "optimizer.final_lr_fraction",
                format!("{} is not in [0, 1]", o.final_lr_fraction),
            );
        }
        let t = &self.training;
        for (key, v) in [
            ("training.batch_size", t.batch_size),
            ("training.steps", t.steps),
            ("training.validation_interval", t.validation_interval),
            ("training.validation_batches", t.validation_batches),
            ("training.checkpoint_interval", t.checkpoint_interval),
        ] {
            if v == 0 {
                return bad(key, "must be at least 1".into());
            }
        }
        Ok(())
    }

    /// The (height, width) of training batches: the crop when cropping, else the network size.
    pub fn train_size(&self) -> (usize, usize) {
        match self.data.augment.crop {
            Some([w, h]) => (h as usize, w as usize),
            None => (self.data.height as usize, self.data.width as usize),
        }
    }

    /// Learning rate at `step` (0-based) of the schedule.
    pub fn learning_rate(&self, step: usize) -> f64 {
        let o = &self.optimizer;
        match o.schedule {
            Schedule::Cosine => {
                let progress = step as f64 / self.training.steps.max(1) as f64;
                let floor = o.learning_rate * o.final_lr_fraction;
                floor
                    + (o.learning_rate - floor)
                        * 0.5
                        * (1.0 + (std::f64::consts::PI * progress).cos())
            }
            Schedule::Constant => o.learning_rate,
        }
    }
}
