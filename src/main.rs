//! The commonrep command line: parses arguments and calls the library crates.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};

use commonrep_data::camera::parse_size;
use commonrep_data::image_io::{colorize_depth, overlay_depth, save_depth_png16, save_rgb};
use commonrep_data::synth::{generate, SynthConfig};
use commonrep_data::{project_scans, Camera, DepthRange, NetworkView, Sequence};
use commonrep_eval::evaluation::command::{evaluate_run, EvalOptions};
use commonrep_eval::localization::command::{
    localize_run, LocalizeOptions, DEFAULT_MAX_ROTATION_DEG, DEFAULT_MAX_TRANSLATION_M,
};
use commonrep_eval::matching::Detector;
use commonrep_train::config::DataSource as RunSource;
use commonrep_train::data::open_source;
use commonrep_train::inference::Run;
use commonrep_train::{train, Backend, TrainConfig, TrainOptions};

#[derive(Parser)]
#[command(
    name = "commonrep",
    version,
    about = "A common representation of camera images and LiDAR point clouds",
    after_help = "Example (the demo's steps; `make demo` runs them all):\n  commonrep synth --out out/synth\n  commonrep train --config configs/quickstart.toml --out runs/quickstart\n  commonrep eval --run runs/quickstart --out out/report\n  commonrep localize --run runs/quickstart --out out/localize\n\nDocs: README.md and docs/manual.md"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Describe a dataset: frames, image size, intrinsics, extrinsics, points per scan.
    #[command(
        after_help = "Example:\n  commonrep info --kitti-raw out/demo/synth/synth_drive_0000"
    )]
    Info {
        #[command(flatten)]
        data: DataArgs,
    },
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
}

/// Another data set than the run's own (optional; at most one source).
#[derive(Args)]
struct DataOverrideArgs {
    #[command(flatten)]
    source: DataSource,
    /// Camera index of the override (KITTI default 2, manifest default 0).
    #[arg(long, requires = "DataSource")]
    camera: Option<usize>,
    /// Undistort a manifest's fisheye camera into a virtual pinhole.
    #[arg(long, requires = "manifest")]
    undistort: bool,
}

impl DataOverrideArgs {
    fn source(&self) -> Option<RunSource> {
        self.source.run_source(self.camera, self.undistort)
    }
}

#[derive(Args)]
struct LocalizeArgs {
    #[arg(long)]
    run: PathBuf,
    #[command(flatten)]
    data: DataOverrideArgs,
    /// Test frames START..END (default: the run's validation split).
    #[arg(long)]
    range: Option<String>,
    /// Localise at most the first N test frames (default: all).
    #[arg(long)]
    frames: Option<usize>,
    /// Prior translation error limit per axis, metres.
    #[arg(long, default_value_t = DEFAULT_MAX_TRANSLATION_M)]
    max_translation: f64,
    /// Prior rotation error limit per axis (roll, pitch, yaw), degrees.
    #[arg(long, default_value_t = DEFAULT_MAX_ROTATION_DEG)]
    max_rotation: f64,
    /// Rounds of render, match and PnP from the current estimate.
    #[arg(long, default_value_t = 3)]
    iterations: usize,
    /// orb or sift.
    #[arg(long, default_value = "orb")]
    detector: String,
    /// Seed of the prior perturbations.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Map mode: merge the scans of N frames on each side with the ground-truth poses.
    #[arg(long, default_value_t = 0)]
    map_radius: usize,
    /// Plausibility gate: reject PnP answers farther from the prior than this many times the
    /// farthest prior (sqrt(3) times the per-axis bounds); 0 switches the gate off.
    #[arg(long, default_value_t = commonrep_eval::localization::command::DEFAULT_GATE_FACTOR)]
    gate_factor: f64,
    /// Lift rendered keypoints through the densified rendered depth, with a measured pixel
    /// within N px (0: the nearest filled pixel within 2 px).
    #[arg(long, default_value_t = 0)]
    lift_radius: u32,
    /// Plausibility gate: reject PnP answers with fewer inliers.
    #[arg(long, default_value_t = commonrep_eval::localization::command::DEFAULT_GATE_MIN_INLIERS)]
    gate_min_inliers: usize,
    #[arg(long, default_value = "flex")]
    backend: String,
    /// Report folder (must not exist, or be empty).
    #[arg(long)]
    out: PathBuf,
}

#[derive(Args)]
struct EvalArgs {
    #[arg(long)]
    run: PathBuf,
    /// Test frames START..END (default: the run's validation split).
    #[arg(long)]
    frames: Option<String>,
    /// At most this many pairs (the first of the test frames); `all` for every pair.
    #[arg(long, default_value = "100")]
    pairs: String,
    /// Frame gap k of the t vs t+k rows.
    #[arg(long, default_value_t = 1)]
    gap: usize,
    #[command(flatten)]
    data: DataOverrideArgs,
    /// Test on the frames of the run's training source K (0 = the first) instead of its
    /// validation split: how well it fits what it trained on, next to the held-out figures.
    #[arg(long, value_name = "K")]
    training_source: Option<usize>,
    #[arg(long, default_value = "flex")]
    backend: String,
    /// Report folder (must not exist, or be empty).
    #[arg(long)]
    out: PathBuf,
}

#[derive(Args)]
struct TrainArgs {
    #[arg(long)]
    config: PathBuf,
    /// flex (default), ndarray or wgpu.
    #[arg(long, default_value = "flex")]
    backend: String,
    /// Override a config value, e.g. --set training.steps=20 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    overrides: Vec<String>,
    /// Run directory (overrides training.output_dir).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue the run in the output directory from its last checkpoint.
    #[arg(long)]
    resume: bool,
}

#[derive(Args)]
struct InferArgs {
    #[arg(long)]
    run: PathBuf,
    /// A camera image (any size; fitted to the network size).
    #[arg(long, conflicts_with = "kitti_raw")]
    image: Option<PathBuf>,
    /// A KITTI raw drive whose frame's scan is projected and run through the depth generator.
    #[arg(long, value_name = "DRIVE_DIR")]
    kitti_raw: Option<PathBuf>,
    #[arg(long, default_value_t = 0)]
    frame: usize,
    #[arg(long, default_value_t = 2)]
    camera: usize,
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value = "flex")]
    backend: String,
}

#[derive(Args)]
struct BenchArgs {
    #[arg(long)]
    config: PathBuf,
    #[arg(long, default_value = "flex")]
    backend: String,
    /// Timed steps (after a warm-up of 2).
    #[arg(long, default_value_t = 5)]
    steps: usize,
    #[arg(long = "set", value_name = "KEY=VALUE")]
    overrides: Vec<String>,
}

#[derive(Args)]
struct SynthArgs {
    /// Output folder (must not exist, or be empty).
    #[arg(long)]
    out: PathBuf,
    /// Frames per drive (10 Hz).
    #[arg(long, default_value_t = 40)]
    frames: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Image size WxH, multiples of 16.
    #[arg(long, default_value = "496x144")]
    size: String,
    /// Camera model: pinhole (KITTI-like) or fisheye (Kannala-Brandt; described by the drive's
    /// manifest.toml only, as KITTI calibration files cannot hold it).
    #[arg(long, default_value = "pinhole")]
    camera: String,
    /// Number of drives (different streets), e.g. one for a test split.
    #[arg(long, default_value_t = 1)]
    drives: usize,
    /// Scene kind; only `street` exists.
    #[arg(long, default_value = "street")]
    scene: String,
    /// `plain` (the original streets) or `randomised` (random textures, paint, furniture,
    /// lighting, camera response and rig pose per drive and object; for pretraining).
    #[arg(long, default_value = "plain")]
    appearance: String,
    /// Scan only the LiDAR columns the camera sees (about a quarter of the rays and bytes).
    #[arg(long)]
    crop_scans: bool,
}

/// Where the data comes from: at most one source (commands that need one say so when none is
/// given; `eval` and `localize` take it as an override of the run's data).
#[derive(Args)]
#[group(required = false, multiple = false)]
struct DataSource {
    /// A KITTI raw drive folder (`<date>/<drive>`; calibration files in `<date>/`).
    #[arg(long, value_name = "DRIVE_DIR")]
    kitti_raw: Option<PathBuf>,
    /// A KITTI odometry sequence folder (`sequences/NN`).
    #[arg(long, value_name = "SEQ_DIR")]
    kitti_odometry: Option<PathBuf>,
    /// A dataset manifest (TOML).
    #[arg(long, value_name = "FILE")]
    manifest: Option<PathBuf>,
}

#[derive(Args)]
struct DataArgs {
    #[command(flatten)]
    source: DataSource,
    /// Camera index (KITTI: 0-3, default 2; manifest: position in [[camera]], default 0).
    #[arg(long)]
    camera: Option<usize>,
}

impl DataSource {
    /// The chosen source with its camera (KITTI default 2, manifest default 0); `None` when no
    /// source was given.
    fn run_source(&self, camera: Option<usize>, undistort: bool) -> Option<RunSource> {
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

impl DataArgs {
    fn load(&self) -> Result<Sequence> {
        let Some(source) = self.source.run_source(self.camera, false) else {
            bail!("give one of --kitti-raw, --kitti-odometry, --manifest");
        };
        let path = (self.source.kitti_raw.as_deref())
            .or(self.source.kitti_odometry.as_deref())
            .or(self.source.manifest.as_deref())
            .unwrap_or(Path::new(""));
        open_source(&source).with_context(|| format!("loading the data set {}", path.display()))
    }
}

#[derive(Args)]
struct ProjectArgs {
    #[command(flatten)]
    data: DataArgs,
    /// Frame index.
    #[arg(long, default_value_t = 0)]
    frame: usize,
    /// Network size WxH (the image is scaled and centre-cropped to it).
    #[arg(long, default_value = "496x144")]
    size: String,
    /// Output depth map (16-bit PNG, depth_m = value / 256, 0 = none).
    #[arg(long)]
    out: PathBuf,
    /// Also write the points over the camera image.
    #[arg(long)]
    overlay: Option<PathBuf>,
    /// Also write the colour-mapped depth map.
    #[arg(long)]
    colour: Option<PathBuf>,
    /// Undistort a fisheye camera into a virtual pinhole first.
    #[arg(long)]
    undistort: bool,
    /// Densify the projected depth (Ku et al. 2018, as `data.densify` does for the networks).
    #[arg(long)]
    densify: bool,
    #[arg(long, default_value_t = commonrep_data::projection::DEFAULT_MIN_DEPTH)]
    min_depth: f32,
    #[arg(long, default_value_t = commonrep_data::projection::DEFAULT_MAX_DEPTH)]
    max_depth: f32,
}

fn describe_camera(camera: &Camera) -> String {
    let k = camera.intrinsics();
    let model = match camera {
        Camera::Pinhole(_) => "pinhole".to_string(),
        Camera::Fisheye(f) => format!("fisheye k = {:?}", f.k),
    };
    format!(
        "{}x{} {model}, fx {:.4} fy {:.4} cx {:.4} cy {:.4}",
        k.width, k.height, k.fx, k.fy, k.cx, k.cy
    )
}

fn info(args: &DataArgs) -> Result<()> {
    let seq = args.load()?;
    println!("sequence: {} ({})", seq.name, seq.source.display());
    println!("frames: {}", seq.len());
    println!("camera: {}", describe_camera(&seq.camera));
    let k = seq.camera.intrinsics().k_matrix();
    println!("K:");
    for r in 0..3 {
        println!("  {:12.6} {:12.6} {:12.6}", k[(r, 0)], k[(r, 1)], k[(r, 2)]);
    }
    let clouds = seq
        .load_clouds(0)
        .context("reading the first frame's point clouds")?;
    for (mount, cloud) in seq.lidars.iter().zip(&clouds) {
        println!("lidar {}: camera_from_lidar:", mount.name);
        let m = mount.camera_from_lidar.to_homogeneous();
        for r in 0..4 {
            println!(
                "  {:12.8} {:12.8} {:12.8} {:12.6}",
                m[(r, 0)],
                m[(r, 1)],
                m[(r, 2)],
                m[(r, 3)]
            );
        }
        println!("  points in frame 0: {}", cloud.len());
    }
    let timed = seq.frames.iter().filter(|f| f.timestamp.is_some()).count();
    let posed = seq
        .frames
        .iter()
        .filter(|f| f.world_from_camera.is_some())
        .count();
    println!(
        "timestamps: {timed} of {} frames; poses: {posed} of {}",
        seq.len(),
        seq.len()
    );
    println!("pose source: {}", seq.pose_source);
    if let (Some(first), Some(last)) = (
        seq.frames.first().and_then(|f| f.world_from_camera),
        seq.frames.last().and_then(|f| f.world_from_camera),
    ) {
        let path: f64 = seq
            .frames
            .windows(2)
            .filter_map(|w| Some((w[0].world_from_camera?, w[1].world_from_camera?)))
            .map(|(a, b)| (b.translation.vector - a.translation.vector).norm())
            .sum();
        println!(
            "camera path: {path:.2} m, first to last frame {:.2} m",
            (last.translation.vector - first.translation.vector).norm()
        );
    }
    Ok(())
}

fn check_output_dir(path: &Path) -> Result<()> {
    if let Some(dir) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        if !dir.is_dir() {
            bail!(
                "{}: output folder {} does not exist",
                path.display(),
                dir.display()
            );
        }
    }
    Ok(())
}

fn project(args: &ProjectArgs) -> Result<()> {
    // Check every output location before any work, so a bad path writes nothing.
    for path in std::iter::once(&args.out)
        .chain(&args.overlay)
        .chain(&args.colour)
    {
        check_output_dir(path)?;
    }
    let (w, h) = parse_size(&args.size)?;
    let range = DepthRange::new(args.min_depth, args.max_depth)?;
    let seq = args.data.load()?;
    let view = NetworkView::new(&seq.camera, args.undistort, w, h)?;
    let clouds = seq
        .load_clouds(args.frame)
        .with_context(|| format!("reading the point clouds of frame {}", args.frame))?;
    let projection = project_scans(&view.camera, &seq.scans(&clouds), &range)?;
    let depth = commonrep_train::data::network_depth(&projection.depth, args.densify);
    let overlay = match &args.overlay {
        Some(_) => {
            let image = seq
                .load_image(args.frame)
                .with_context(|| format!("reading the image of frame {}", args.frame))?;
            Some(overlay_depth(
                &view.image(&image)?,
                &depth,
                range.max_depth,
            )?)
        }
        None => None,
    };
    save_depth_png16(&args.out, &depth)?;
    if let (Some(path), Some(img)) = (&args.overlay, &overlay) {
        save_rgb(path, img)?;
    }
    if let Some(path) = &args.colour {
        save_rgb(path, &colorize_depth(&depth, range.max_depth))?;
    }
    let s = projection.stats;
    println!("intrinsics at {w}x{h}: {}", describe_camera(&view.camera));
    println!(
        "points: {} in {} scan(s); filled pixels: {} of {} ({:.1} %)",
        clouds.iter().map(|c| c.len()).sum::<usize>(),
        clouds.len(),
        s.filled,
        w * h,
        100.0 * s.filled as f64 / (w * h) as f64
    );
    if args.densify {
        let dense = depth.count_nonzero();
        println!(
            "densified: {dense} of {} pixels filled ({:.1} %), measured pixels kept",
            w * h,
            100.0 * dense as f64 / (w * h) as f64
        );
    }
    println!(
        "rejected: behind camera {}, nearer than {} m {}, beyond {} m {}, outside image {}, occluded {}",
        s.behind_camera, range.min_depth, s.too_near, range.max_depth, s.too_far, s.outside_image, s.occluded
    );
    println!("wrote {}", args.out.display());
    for p in args.overlay.iter().chain(&args.colour) {
        println!("wrote {}", p.display());
    }
    Ok(())
}

fn synth(args: &SynthArgs) -> Result<()> {
    if args.scene != "street" {
        bail!("--scene `{}`: the only scene kind is `street`", args.scene);
    }
    let (width, height) = parse_size(&args.size)?;
    let config = SynthConfig {
        frames: args.frames,
        seed: args.seed,
        width,
        height,
        camera: args.camera.parse()?,
        drives: args.drives,
        appearance: args.appearance.parse()?,
        crop_scans: args.crop_scans,
    };
    let start = std::time::Instant::now();
    let summary = generate(&args.out, &config)
        .with_context(|| format!("generating into {}", args.out.display()))?;
    let secs = start.elapsed().as_secs_f64();
    println!(
        "wrote {} drive(s) x {} frames to {} in {:.1} s ({:.1} frames/s), {:.0} points per scan",
        summary.drives.len(),
        summary.frames,
        summary.root.display(),
        secs,
        (summary.frames * summary.drives.len()) as f64 / secs,
        summary.points_per_scan
    );
    const LISTED: usize = 5;
    for d in summary.drives.iter().take(LISTED) {
        println!("  {}", d.display());
    }
    if summary.drives.len() > LISTED {
        println!("  ... and {} more", summary.drives.len() - LISTED);
    }
    Ok(())
}

fn load_config(path: &Path, overrides: &[String]) -> Result<TrainConfig> {
    TrainConfig::load(path, overrides).with_context(|| format!("reading config {}", path.display()))
}

fn train_command(args: &TrainArgs) -> Result<()> {
    let mut overrides = args.overrides.clone();
    if let Some(out) = &args.out {
        overrides.push(format!(
            "training.output_dir={}",
            toml_string(&out.display().to_string())
        ));
    }
    let config = load_config(&args.config, &overrides)?;
    let backend: Backend = args.backend.parse()?;
    let run_dir = config.training.output_dir.clone();
    let options = TrainOptions {
        backend,
        resume: args.resume,
        progress: true,
    };
    let summary = train(&config, &run_dir, &options)
        .with_context(|| format!("training into {}", run_dir.display()))?;
    if summary.steps == 0 {
        println!(
            "nothing to train: the run is complete at step {}",
            summary.first_step
        );
    } else {
        println!(
            "trained steps {}..{} in {:.1} s ({:.1} pairs/s on {backend}); final loss {:.5}{}",
            summary.first_step,
            summary.first_step + summary.steps,
            summary.seconds,
            summary.pairs_per_second,
            summary.final_loss,
            summary
                .validation_loss
                .map(|v| format!(", validation loss {v:.5}"))
                .unwrap_or_default()
        );
    }
    println!(
        "data: {} frames prepared or found in the cache in {:.1} s ({:.1} frames/s); {:.2} ms per batch read from the cache{}",
        summary.frames_prepared,
        summary.prepare_seconds,
        summary.frames_prepared as f64 / summary.prepare_seconds.max(1e-9),
        summary.batch_ms,
        summary
            .peak_resident_mib
            .map(|m| format!("; peak resident memory {m:.0} MiB"))
            .unwrap_or_default()
    );
    println!("run directory: {}", run_dir.display());
    Ok(())
}

/// A TOML basic string literal, so paths survive `--set` parsing.
fn toml_string(s: &str) -> String {
    toml::Value::String(s.to_string()).to_string()
}

fn infer_command(args: &InferArgs) -> Result<()> {
    check_output_dir(&args.out)?;
    let backend: Backend = args.backend.parse()?;
    let run = Run::open(&args.run, backend)
        .with_context(|| format!("opening run {}", args.run.display()))?;
    let cr = if let Some(path) = &args.image {
        let image = commonrep_data::image_io::load_rgb(path)?;
        run.image_cr(&image)?
    } else if let Some(drive) = &args.kitti_raw {
        let seq = Sequence::kitti_raw(drive, args.camera)
            .with_context(|| format!("loading KITTI raw drive {}", drive.display()))?;
        let d = &run.config.data;
        let view = NetworkView::new(&seq.camera, false, d.width, d.height)?;
        let clouds = seq.load_clouds(args.frame)?;
        let range = DepthRange::new(d.min_depth, d.max_depth)?;
        let projection = project_scans(&view.camera, &seq.scans(&clouds), &range)?;
        run.depth_cr(&projection.depth)?
    } else {
        bail!("give --image FILE or --kitti-raw DRIVE_DIR --frame N");
    };
    commonrep_data::image_io::save_gray(&args.out, &cr)?;
    println!("wrote {} ({}x{})", args.out.display(), cr.width, cr.height);
    Ok(())
}

fn bench_command(args: &BenchArgs) -> Result<()> {
    let config = load_config(&args.config, &args.overrides)?;
    let backend: Backend = args.backend.parse()?;
    let result = commonrep_train::bench::bench(&config, backend, args.steps)?;
    println!("{}", result.to_json());
    Ok(())
}

fn eval_command(args: &EvalArgs) -> Result<()> {
    let pairs = match args.pairs.as_str() {
        "all" => None,
        n => Some(
            n.parse::<usize>()
                .with_context(|| format!("--pairs `{n}` is not a number or `all`"))?,
        ),
    };
    let options = EvalOptions {
        pairs,
        gap: args.gap,
        backend: args.backend.parse()?,
        frames: args.frames.as_deref().map(str::parse).transpose()?,
        data: args.data.source(),
        training_source: args.training_source,
        ..EvalOptions::default()
    };
    let start = std::time::Instant::now();
    let report = evaluate_run(&args.run, &options, &args.out).with_context(|| {
        format!(
            "evaluating {} into {}",
            args.run.display(),
            args.out.display()
        )
    })?;
    println!("{}", report.markdown);
    println!(
        "evaluated {} pairs in {:.1} s; report: {}",
        report.pairs,
        start.elapsed().as_secs_f64(),
        args.out.join("report.md").display()
    );
    Ok(())
}

fn localize_command(args: &LocalizeArgs) -> Result<()> {
    let detector = match args.detector.as_str() {
        "orb" => Detector::Orb,
        "sift" => Detector::Sift,
        other => bail!("--detector `{other}`: expected orb or sift"),
    };
    let options = LocalizeOptions {
        range: args.range.as_deref().map(str::parse).transpose()?,
        frames: args.frames,
        data: args.data.source(),
        max_translation: args.max_translation,
        max_rotation_deg: args.max_rotation,
        iterations: args.iterations,
        detector,
        seed: args.seed,
        map_radius: args.map_radius,
        backend: args.backend.parse()?,
        gate_factor: args.gate_factor,
        gate_min_inliers: args.gate_min_inliers,
        lifting: if args.lift_radius == 0 {
            commonrep_eval::localization::pnp::Lifting::Nearest
        } else {
            commonrep_eval::localization::pnp::Lifting::Densified {
                radius_px: args.lift_radius,
            }
        },
    };
    let start = std::time::Instant::now();
    let report = localize_run(&args.run, &options, &args.out).with_context(|| {
        format!(
            "localising with {} into {}",
            args.run.display(),
            args.out.display()
        )
    })?;
    println!("{}", report.markdown);
    println!(
        "localised {} frames in {:.1} s; report: {}",
        report.frames.len(),
        start.elapsed().as_secs_f64(),
        args.out.join("report.md").display()
    );
    Ok(())
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    match &cli.command {
        Command::Info { data } => info(data),
        Command::Project(args) => project(args),
        Command::Synth(args) => synth(args),
        Command::Train(args) => train_command(args),
        Command::Infer(args) => infer_command(args),
        Command::Bench(args) => bench_command(args),
        Command::Eval(args) => eval_command(args),
        Command::Localize(args) => localize_command(args),
    }
}
