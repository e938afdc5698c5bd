//! The command line's arguments: clap parses every value into the type of the crate that owns
//! it (`Backend`, `Detector`, `FrameRange`, `ImageSize`, `PairLimit`, ...) once, and each
//! command's arguments turn into that command's library options here. The libraries name an
//! option as their option structs do; `eval_error` and `data_error` name the flag instead.

use std::path::PathBuf;

use anyhow::anyhow;
use clap::{Args, Parser, Subcommand};

use commonrep_data::camera::ImageSize;
use commonrep_data::synth::{Appearance, SceneKind, SynthCamera, SynthConfig};
use commonrep_data::{DataError, FrameRange};
use commonrep_eval::evaluation::command::{EvalOptions, PairLimit};
use commonrep_eval::localization::align::{DEFAULT_BLURS_PX, GRID_CLIMBS};
use commonrep_eval::localization::command::{
    default_jobs, LocalizeOptions, DEFAULT_GATE_FACTOR, DEFAULT_GATE_MIN_INLIERS,
    DEFAULT_MAX_ROTATION_DEG, DEFAULT_MAX_TRANSLATION_M,
};
use commonrep_eval::localization::pnp::{Lifting, Solver};
use commonrep_eval::matching::{
    Detector, DetectorSettings, ORB_DEFAULT_FEATURES, ORB_DEFAULT_PATCH_SIZE,
    SIFT_DEFAULT_CONTRAST_THRESHOLD,
};
use commonrep_eval::EvalError;
use commonrep_train::config::DataSource as RunSource;
use commonrep_train::descriptors::{DescriptorTraining, PatchSampling};
use commonrep_train::Backend;

#[derive(Parser)]
#[command(
    name = "commonrep",
    version,
    about = "A common representation of camera images and LiDAR point clouds",
    after_help = "Example (the demo's steps; `make demo` runs them all):\n  commonrep synth --out out/synth\n  commonrep train --config configs/quickstart.toml --out runs/quickstart\n  commonrep eval --run runs/quickstart --out out/report\n  commonrep localize --run runs/quickstart --out out/localize\n\nDocs: README.md and docs/manual.md"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// Describe a dataset: frames, image size, intrinsics, extrinsics, points per scan.
    #[command(
        after_help = "Example:\n  commonrep info --kitti-raw out/demo/synth/synth_drive_0000"
    )]
    Info(DataArgs),
    /// Project a frame's point clouds into a depth map at a network size.
    #[command(
        after_help = "Example:\n  commonrep project --kitti-raw out/demo/synth/synth_drive_0000 --frame 10 --out depth.png --overlay overlay.png"
    )]
    Project(ProjectArgs),
    /// Generate a synthetic street data set (KITTI raw layout with poses).
    #[command(after_help = "Example:\n  commonrep synth --out out/synth --frames 40 --seed 0")]
    Synth(SynthArgs),
    /// Train a network from a TOML config.
    #[command(
        after_help = "Example:\n  commonrep train --config configs/quickstart.toml --out runs/quickstart"
    )]
    Train(TrainArgs),
    /// The CR of one image or one projected scan, with a trained run.
    #[command(
        after_help = "Example:\n  commonrep infer --run weights/synth_pretrain_kitti --image frame.png --out cr.png"
    )]
    Infer(InferArgs),
    /// Training-step and inference throughput of a config's network, as one JSON line.
    #[command(after_help = "Example:\n  commonrep bench --config configs/quickstart.toml")]
    Bench(BenchArgs),
    /// Evaluate a trained run: ORB/SIFT matching across modalities, report and figures.
    #[command(after_help = "Example:\n  commonrep eval --run runs/quickstart --out out/report")]
    Eval(EvalArgs),
    /// Localise cameras in their LiDAR maps from perturbed priors: CR matching, PnP, report.
    #[command(
        after_help = "Example:\n  commonrep localize --run runs/quickstart --map-radius 1 --out out/localize"
    )]
    Localize(LocalizeArgs),
    /// Train a learned descriptor head on a run's CRs (the networks fixed), saved into the run
    /// as `descriptors/`; `eval` then adds a `learned` column to the CR rows. With `--patch`,
    /// a CR refiner instead, saved as `refiner/` and scored by `eval --refined`.
    #[command(after_help = "Example:\n  commonrep descriptors --run runs/quickstart --steps 300")]
    Descriptors(DescriptorArgs),
}

/// Where the data comes from: at most one source (commands that need one say so when none is
/// given; `eval` and `localize` take it as an override of the run's data).
#[derive(Args)]
#[group(required = false, multiple = false)]
pub struct DataSource {
    /// A KITTI raw drive folder (`<date>/<drive>`; calibration files in `<date>/`).
    #[arg(long, value_name = "DRIVE_DIR")]
    pub kitti_raw: Option<PathBuf>,
    /// A KITTI odometry sequence folder (`sequences/NN`).
    #[arg(long, value_name = "SEQ_DIR")]
    pub kitti_odometry: Option<PathBuf>,
    /// A dataset manifest (TOML).
    #[arg(long, value_name = "FILE")]
    pub manifest: Option<PathBuf>,
}

impl DataSource {
    /// The folder or file given, whichever flag named it.
    pub fn path(&self) -> Option<&std::path::Path> {
        (self.kitti_raw.as_deref())
            .or(self.kitti_odometry.as_deref())
            .or(self.manifest.as_deref())
    }

    /// The chosen source with its camera (KITTI default 2, manifest default 0); `None` when no
    /// source was given.
    pub fn run_source(&self, camera: Option<usize>, undistort: bool) -> Option<RunSource> {
        if let Some(drive) = &self.kitti_raw {
            Some(RunSource::KittiRaw {
                drive: drive.clone(),
                camera: camera.unwrap_or(2),
            })
        } else if let Some(sequence) = &self.kitti_odometry {
            Some(RunSource::KittiOdometry {
                sequence: sequence.clone(),
                camera: camera.unwrap_or(2),
            })
        } else {
            self.manifest.as_ref().map(|path| RunSource::Manifest {
                path: path.clone(),
                camera: camera.unwrap_or(0),
                undistort,
            })
        }
    }
}

#[derive(Args)]
pub struct DataArgs {
    #[command(flatten)]
    pub source: DataSource,
    /// Camera index (KITTI: 0-3, default 2; manifest: position in [[camera]], default 0).
    #[arg(long)]
    pub camera: Option<usize>,
}

/// Another data set than the run's own (optional; at most one source). Its frames default to
/// all of them.
#[derive(Args)]
pub struct DataOverrideArgs {
    #[command(flatten)]
    pub source: DataSource,
    /// Camera index of the override (KITTI default 2, manifest default 0).
    #[arg(long, requires = "DataSource")]
    pub camera: Option<usize>,
    /// Undistort a manifest's fisheye camera into a virtual pinhole.
    #[arg(long, requires = "manifest")]
    pub undistort: bool,
}

impl DataOverrideArgs {
    pub fn source(&self) -> Option<RunSource> {
        self.source.run_source(self.camera, self.undistort)
    }
}

#[derive(Args)]
pub struct ProjectArgs {
    #[command(flatten)]
    pub data: DataArgs,
    /// Frame index.
    #[arg(long, default_value_t = 0)]
    pub frame: usize,
    /// Network size WxH (the image is scaled and centre-cropped to it).
    #[arg(long, default_value = "496x144")]
    pub size: ImageSize,
    /// Output depth map (16-bit PNG, depth_m = value / 256, 0 = none).
    #[arg(long)]
    pub out: PathBuf,
    /// Also write the points over the camera image.
    #[arg(long)]
    pub overlay: Option<PathBuf>,
    /// Also write the colour-mapped depth map.
    #[arg(long)]
    pub colour: Option<PathBuf>,
    /// Undistort a fisheye camera into a virtual pinhole first.
    #[arg(long)]
    pub undistort: bool,
    /// Densify the projected depth (Ku et al. 2018, as `data.densify` does for the networks).
    #[arg(long)]
    pub densify: bool,
    #[arg(long, default_value_t = commonrep_data::projection::DEFAULT_MIN_DEPTH)]
    pub min_depth: f32,
    #[arg(long, default_value_t = commonrep_data::projection::DEFAULT_MAX_DEPTH)]
    pub max_depth: f32,
}

#[derive(Args)]
pub struct SynthArgs {
    /// Output folder (must not exist, or be empty).
    #[arg(long)]
    pub out: PathBuf,
    /// Frames per drive (10 Hz).
    #[arg(long, default_value_t = 40)]
    pub frames: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Image size WxH, multiples of 16.
    #[arg(long, default_value = "496x144")]
    pub size: ImageSize,
    /// Camera model: pinhole (KITTI-like) or fisheye (Kannala-Brandt; described by the drive's
    /// manifest.toml only, as KITTI calibration files cannot hold it).
    #[arg(long, default_value = "pinhole")]
    pub camera: SynthCamera,
    /// Number of drives (different streets), e.g. one for a test split.
    #[arg(long, default_value_t = 1)]
    pub drives: usize,
    /// Scene kind; only `street` exists.
    #[arg(long, default_value = "street")]
    pub scene: SceneKind,
    /// `plain` (the original streets) or `randomised` (random textures, paint, furniture,
    /// lighting, camera response and rig pose per drive and object; for pretraining).
    #[arg(long, default_value = "plain")]
    pub appearance: Appearance,
    /// Scan only the LiDAR columns the camera sees (about a quarter of the rays and bytes).
    #[arg(long)]
    pub crop_scans: bool,
}

impl SynthArgs {
    pub fn config(&self) -> SynthConfig {
        let SceneKind::Street = self.scene;
        SynthConfig {
            frames: self.frames,
            seed: self.seed,
            width: self.size.width,
            height: self.size.height,
            camera: self.camera,
            drives: self.drives,
            appearance: self.appearance,
            crop_scans: self.crop_scans,
        }
    }
}

#[derive(Args)]
pub struct TrainArgs {
    #[arg(long)]
    pub config: PathBuf,
    /// flex (default), ndarray or wgpu.
    #[arg(long, default_value = "flex")]
    pub backend: Backend,
    /// Override a config value, e.g. --set training.steps=20 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Run directory (overrides training.output_dir).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Continue the run in the output directory from its last checkpoint.
    #[arg(long)]
    pub resume: bool,
}

#[derive(Args)]
pub struct InferArgs {
    #[arg(long)]
    pub run: PathBuf,
    /// A camera image (any size; fitted to the network size).
    #[arg(long, conflicts_with = "DataSource")]
    pub image: Option<PathBuf>,
    /// Or a data set whose frame's scans are projected and run through the depth generator.
    #[command(flatten)]
    pub data: DataArgs,
    #[arg(long, default_value_t = 0)]
    pub frame: usize,
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value = "flex")]
    pub backend: Backend,
}

#[derive(Args)]
pub struct DescriptorArgs {
    /// The trained run whose CRs the head learns to describe (and where it is saved).
    #[arg(long)]
    pub run: PathBuf,
    /// Optimiser steps.
    #[arg(long, default_value_t = DescriptorTraining::default().steps)]
    pub steps: usize,
    /// Crops per step.
    #[arg(long, default_value_t = DescriptorTraining::default().batch_size)]
    pub batch_size: usize,
    /// Side of the square crops, pixels.
    #[arg(long, default_value_t = DescriptorTraining::default().crop)]
    pub crop: usize,
    /// Anchors per crop.
    #[arg(long, default_value_t = DescriptorTraining::default().anchors)]
    pub anchors: usize,
    /// Descriptor length [default: 32, or 1 for a refiner (`--patch`)].
    #[arg(long)]
    pub dimension: Option<usize>,
    /// The dilation of each hidden 3x3 layer of the head (its context is 1 + 2 x their sum
    /// pixels).
    #[arg(long, value_delimiter = ',', default_values_t = DescriptorTraining::default().head.dilations)]
    pub dilations: Vec<usize>,
    /// InfoNCE temperature.
    #[arg(long, default_value_t = DescriptorTraining::default().temperature)]
    pub temperature: f32,
    /// Adam's learning rate.
    #[arg(long, default_value_t = DescriptorTraining::default().learning_rate)]
    pub learning_rate: f64,
    /// At most this many frames of each training source.
    #[arg(long, default_value_t = DescriptorTraining::default().max_frames)]
    pub max_frames: usize,
    /// Each CR crop raised to exp(u), u uniform in [-J, J] (0: off).
    #[arg(long, default_value_t = DescriptorTraining::default().jitter)]
    pub jitter: f32,
    /// Train a CR refiner instead (saved as `refiner/`; `eval --refined` scores its refined
    /// CRs with ORB and SIFT): a one-channel head whose patches of SIDE x SIDE samples match
    /// across the two CRs.
    #[arg(long, value_name = "SIDE")]
    pub patch: Option<usize>,
    /// Pixels between a refiner's patch samples.
    #[arg(long, default_value_t = 2, requires = "patch")]
    pub patch_stride: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long, default_value = "flex")]
    pub backend: Backend,
}

impl DescriptorArgs {
    /// The training settings these flags ask for.
    pub fn settings(&self) -> DescriptorTraining {
        let defaults = DescriptorTraining::default();
        DescriptorTraining {
            head: defaults
                .head
                .clone()
                .with_dimension(self.dimension.unwrap_or(match self.patch {
                    Some(_) => 1,
                    None => defaults.head.dimension,
                }))
                .with_dilations(self.dilations.clone()),
            steps: self.steps,
            batch_size: self.batch_size,
            crop: self.crop,
            anchors: self.anchors,
            temperature: self.temperature,
            learning_rate: self.learning_rate,
            max_frames: self.max_frames,
            jitter: self.jitter,
            patch: self.patch.map(|side| PatchSampling {
                side,
                stride: self.patch_stride,
            }),
            seed: self.seed,
            ..defaults
        }
    }
}

#[derive(Args)]
pub struct BenchArgs {
    #[arg(long)]
    pub config: PathBuf,
    #[arg(long, default_value = "flex")]
    pub backend: Backend,
    /// Timed steps (after a warm-up of 2).
    #[arg(long, default_value_t = 5)]
    pub steps: usize,
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
}

#[derive(Args)]
pub struct EvalArgs {
    #[arg(long)]
    pub run: PathBuf,
    /// Test frames START..END (default: the run's validation split; with another data
    /// source, all its frames).
    #[arg(long)]
    pub frames: Option<FrameRange>,
    /// At most this many pairs (the first of the test frames); `all` for every pair.
    #[arg(long, default_value = "100")]
    pub pairs: PairLimit,
    /// Frame gap k of the t vs t+k rows.
    #[arg(long, default_value_t = 1)]
    pub gap: usize,
    #[command(flatten)]
    pub data: DataOverrideArgs,
    /// Test on the frames of the run's training source K (0 = the first) instead of its
    /// validation split: how well it fits what it trained on, next to the held-out figures.
    #[arg(long, value_name = "K")]
    pub training_source: Option<usize>,
    /// Score against local maps of the scans within R frames instead of the run's depth input
    /// (as `data.local_map.radius`; 0: the own scans).
    #[arg(long, value_name = "R")]
    pub local_map_radius: Option<usize>,
    /// With --local-map-radius: leave each frame's own scan out of its map.
    #[arg(long)]
    pub local_map_without_own_scan: bool,
    /// Also match each CR against the frame's training target (diagnostic rows, made with the
    /// true calibration): which network fails on frames it never saw.
    #[arg(long)]
    pub target_checks: bool,
    /// Also match each CR against the other sensor's own edges, softened as the target is (no
    /// learning on that side): the image's Canny edges, the depth's discontinuities.
    #[arg(long)]
    pub one_side_fixed: bool,
    /// Test-time adaptation: recompute the networks' batch norm statistics from the test
    /// frames' inputs (each sensor on its own; no pairing, no weight change) before scoring.
    #[arg(long)]
    pub adapt_batch_norm: bool,
    /// Average the CRs with those of another run (repeatable): an ensemble of independently
    /// trained networks whose inputs are prepared alike.
    #[arg(long, value_name = "RUN")]
    pub ensemble: Vec<PathBuf>,
    /// Average each CR with the mirrored CR of the mirrored input (test-time flip averaging).
    #[arg(long)]
    pub flip_average: bool,
    /// Thin each CR to its crests above this fraction of its 99.5th percentile and redraw them
    /// with the training target's profile before the detectors (every CR row and the control).
    #[arg(long, value_name = "FRACTION")]
    pub cr_ridges: Option<f32>,
    /// Score the CRs passed through the run's CR refiner (`commonrep descriptors --patch`) on
    /// every CR row and the control
    #[arg(long)]
    pub refined: bool,
    #[command(flatten)]
    pub detectors: DetectorArgs,
    #[arg(long, default_value = "flex")]
    pub backend: Backend,
    /// Report folder (must not exist, or be empty).
    #[arg(long)]
    pub out: PathBuf,
}

/// Detector settings of the CR, baseline and control rows (the image-vs-image row keeps
/// OpenCV's defaults).
#[derive(Args)]
pub struct DetectorArgs {
    /// ORB's feature budget on the CR, baseline and control rows.
    #[arg(long, default_value_t = ORB_DEFAULT_FEATURES)]
    pub orb_features: usize,
    /// SIFT's contrast threshold on the CR, baseline and control rows.
    #[arg(long, default_value_t = SIFT_DEFAULT_CONTRAST_THRESHOLD)]
    pub sift_contrast_threshold: f64,
    /// ORB's patch size on the CR, baseline and control rows; it also sets ORB's border (edge
    /// threshold), where it finds no keypoints.
    #[arg(long, default_value_t = ORB_DEFAULT_PATCH_SIZE)]
    pub orb_patch_size: usize,
}

impl DetectorArgs {
    pub fn settings(&self) -> DetectorSettings {
        DetectorSettings {
            orb_features: self.orb_features,
            sift_contrast_threshold: self.sift_contrast_threshold,
            orb_patch_size: self.orb_patch_size,
        }
    }
}

impl EvalArgs {
    pub fn options(&self) -> EvalOptions {
        EvalOptions {
            pairs: self.pairs.0,
            gap: self.gap,
            backend: self.backend,
            frames: self.frames,
            data: self.data.source(),
            training_source: self.training_source,
            detector_settings: self.detectors.settings(),
            target_checks: self.target_checks,
            one_side_fixed: self.one_side_fixed,
            adapt_batch_norm: self.adapt_batch_norm,
            ensemble: self.ensemble.clone(),
            flip_average: self.flip_average,
            cr_ridges: self.cr_ridges,
            refined: self.refined,
            // The own-scan flag alone still asks for a map, so that it is refused, not ignored.
            local_map: (self.local_map_radius.is_some() || self.local_map_without_own_scan).then(
                || commonrep_train::config::LocalMapConfig {
                    radius: self.local_map_radius.unwrap_or(0),
                    own_scan: !self.local_map_without_own_scan,
                },
            ),
            ..EvalOptions::default()
        }
    }
}

#[derive(Args)]
pub struct LocalizeArgs {
    #[arg(long)]
    pub run: PathBuf,
    #[command(flatten)]
    pub data: DataOverrideArgs,
    /// Test frames START..END (default: the run's validation split; with another data
    /// source, all its frames).
    #[arg(long)]
    pub range: Option<FrameRange>,
    /// Localise at most the first N test frames (default: all).
    #[arg(long)]
    pub frames: Option<usize>,
    /// Prior translation error limit per axis, metres.
    #[arg(long, default_value_t = DEFAULT_MAX_TRANSLATION_M)]
    pub max_translation: f64,
    /// Prior rotation error limit per axis (roll, pitch, yaw), degrees.
    #[arg(long, default_value_t = DEFAULT_MAX_ROTATION_DEG)]
    pub max_rotation: f64,
    /// Rounds of render, match and PnP from the current estimate.
    #[arg(long, default_value_t = 3)]
    pub iterations: usize,
    /// orb or sift.
    #[arg(long, default_value = "orb")]
    pub detector: Detector,
    #[command(flatten)]
    pub detectors: DetectorArgs,
    /// Seed of the prior perturbations.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Map mode: merge the scans of N frames on each side with the ground-truth poses.
    #[arg(long, default_value_t = 0)]
    pub map_radius: usize,
    /// Map mode without the frame's own scan: the map holds only the neighbours' scans, as a
    /// map made at other times would.
    #[arg(long)]
    pub map_without_own_scan: bool,
    /// Plausibility gate: reject PnP answers farther from the prior than this many times the
    /// farthest prior (sqrt(3) times the per-axis bounds); 0 switches the gate off.
    #[arg(long, default_value_t = DEFAULT_GATE_FACTOR)]
    pub gate_factor: f64,
    /// Lift rendered keypoints through the densified rendered depth, with a measured pixel
    /// within N px (0: the nearest filled pixel within 2 px).
    #[arg(long, default_value_t = 0)]
    pub lift_radius: u32,
    /// Plausibility gate: reject PnP answers with fewer inliers.
    #[arg(long, default_value_t = DEFAULT_GATE_MIN_INLIERS)]
    pub gate_min_inliers: usize,
    /// pnp: keypoints matched between the two sides, lifted to map points, PnP with RANSAC;
    /// align: direct alignment of the lifted rendered side to the camera side, no keypoints.
    #[arg(long, value_enum, default_value_t = SolverName::Pnp)]
    pub solver: SolverName,
    /// Direct alignment: the camera side's Gaussian blurs, pixels, coarse to fine.
    #[arg(long, value_delimiter = ',', default_values_t = DEFAULT_BLURS_PX)]
    pub align_blurs: Vec<f32>,
    /// Direct alignment: before the first climb, score a grid of poses over the priors' reach
    /// on a map rendered beyond the view, and climb from the best few.
    #[arg(long)]
    pub align_grid_search: bool,
    /// Direct alignment's grid search: how many of the grid's best poses climb and are
    /// followed as hypotheses (besides the prior).
    #[arg(long, default_value_t = GRID_CLIMBS)]
    pub align_grid_climbs: usize,
    /// Direct alignment's grid search: at most one climb per position of the grid (its best
    /// rotation), so that the hypotheses start from different positions.
    #[arg(long)]
    pub align_grid_spread: bool,
    /// Direct alignment's grid search: score each position of the grid on the map rendered
    /// there (right parallax; one rendering and network pass per position) and climb from the
    /// best positions' own renderings.
    #[arg(long)]
    pub align_grid_render: bool,
    /// Level each prior onto the map's ground plane before any method starts, with the
    /// camera's height and tilt above the road measured on the run's training frames: height,
    /// pitch and roll come from the map, and the search keeps heading and position.
    #[arg(long)]
    pub ground_prior: bool,
    /// Direct alignment from a levelled prior (`--ground-prior`): climb over the heading and
    /// the position along the road only, keeping the ground's height, pitch and roll.
    #[arg(long)]
    pub align_hold_ground: bool,
    /// Direct alignment holding the ground (`--align-hold-ground`): climb over the roll as
    /// well, keeping only the levelled height and pitch.
    #[arg(long)]
    pub align_free_roll: bool,
    /// Direct alignment holding the ground: level each later iteration's start onto the map's
    /// ground where it stands (the first fit was made under the prior).
    #[arg(long)]
    pub align_relevel: bool,
    /// Frames localised side by side, one per thread, each with its own copy of the network
    /// (default: one per core; the results are the same for any number).
    #[arg(long)]
    pub jobs: Option<usize>,
    #[arg(long, default_value = "flex")]
    pub backend: Backend,
    /// Report folder (must not exist, or be empty).
    #[arg(long)]
    pub out: PathBuf,
}

/// The pose solvers of `commonrep localize`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SolverName {
    Pnp,
    Align,
}

impl LocalizeArgs {
    pub fn options(&self) -> LocalizeOptions {
        LocalizeOptions {
            range: self.range,
            frames: self.frames,
            data: self.data.source(),
            max_translation: self.max_translation,
            max_rotation_deg: self.max_rotation,
            iterations: self.iterations,
            detector: self.detector,
            detector_settings: self.detectors.settings(),
            seed: self.seed,
            map_radius: self.map_radius,
            map_without_own_scan: self.map_without_own_scan,
            backend: self.backend,
            gate_factor: self.gate_factor,
            gate_min_inliers: self.gate_min_inliers,
            lifting: Lifting::from_radius(self.lift_radius),
            solver: match self.solver {
                SolverName::Pnp => Solver::Pnp,
                SolverName::Align => Solver::Align {
                    blurs_px: self.align_blurs.clone(),
                    grid_search: self.align_grid_search,
                    grid_climbs: self.align_grid_climbs,
                    grid_spread: self.align_grid_spread,
                    grid_render: self.align_grid_render,
                    hold_ground: self.align_hold_ground,
                    free_roll: self.align_free_roll,
                    relevel: self.align_relevel,
                },
            },
            ground_prior: self.ground_prior,
            jobs: self.jobs.unwrap_or_else(default_jobs),
        }
    }
}

/// The command-line flag of a library option.
fn flag(option: &str) -> String {
    match option {
        "max_rotation_deg" => "--max-rotation".into(),
        "data" => "--kitti-raw, --kitti-odometry or --manifest".into(),
        option => format!("--{}", option.replace('_', "-")),
    }
}

/// An eval-crate error in the command line's words: options become the flags that set them.
pub fn eval_error(e: EvalError) -> anyhow::Error {
    match e {
        EvalError::Option { option, why } => anyhow!("{} {why}", flag(option)),
        EvalError::Conflict(a, b) => anyhow!("give either {} or {}, not both", flag(a), flag(b)),
        EvalError::NoTrainingSource { index, count } => anyhow!(
            "--training-source {index}: the run trains on {count} source(s), numbered from 0"
        ),
        EvalError::TrainingSourceRange => anyhow!(
            "--training-source evaluates exactly the frames the run trained on; drop --frames"
        ),
        EvalError::SeveralValidationSources { count } => anyhow!(
            "the run validates on {count} sources; name the test data with {} (and its frames)",
            flag("data")
        ),
        other => other.into(),
    }
}

pub fn data_error(e: DataError) -> anyhow::Error {
    match e {
        DataError::Synth { option, why } => anyhow!("{} {why}", flag(option)),
        other => other.into(),
    }
}
