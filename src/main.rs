//! The commonrep command line: parses arguments and calls the library crates.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};

use commonrep_data::camera::parse_size;
use commonrep_data::image_io::{colorize_depth, overlay_depth, save_depth_png16, save_rgb};
use commonrep_data::synth::{generate, SynthConfig};
use commonrep_data::{project_scans, Camera, DepthRange, NetworkView, Sequence};

#[derive(Parser)]
#[command(
    name = "commonrep",
    version,
    about = "A common representation of camera images and LiDAR point clouds"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Describe a dataset: frames, image size, intrinsics, extrinsics, points per scan.
    Info {
        #[command(flatten)]
        data: DataArgs,
    },
    /// Project a frame's point clouds into a depth map at a network size.
    Project(ProjectArgs),
    /// Generate a synthetic street data set (KITTI raw layout with poses).
    Synth(SynthArgs),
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
}

/// Where the data comes from; exactly one source.
#[derive(Args)]
#[group(required = true, multiple = false)]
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

impl DataArgs {
    fn load(&self) -> Result<Sequence> {
        let s = &self.source;
        let seq = if let Some(dir) = &s.kitti_raw {
            Sequence::kitti_raw(dir, self.camera.unwrap_or(2))
                .with_context(|| format!("loading KITTI raw drive {}", dir.display()))?
        } else if let Some(dir) = &s.kitti_odometry {
            Sequence::kitti_odometry(dir, self.camera.unwrap_or(2))
                .with_context(|| format!("loading KITTI odometry sequence {}", dir.display()))?
        } else if let Some(file) = &s.manifest {
            Sequence::manifest(file, self.camera.unwrap_or(0))
                .with_context(|| format!("loading manifest {}", file.display()))?
        } else {
            bail!("give one of --kitti-raw, --kitti-odometry, --manifest");
        };
        Ok(seq)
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
    let overlay = match &args.overlay {
        Some(_) => {
            let image = seq
                .load_image(args.frame)
                .with_context(|| format!("reading the image of frame {}", args.frame))?;
            Some(overlay_depth(
                &view.image(&image)?,
                &projection.depth,
                range.max_depth,
            )?)
        }
        None => None,
    };
    save_depth_png16(&args.out, &projection.depth)?;
    if let (Some(path), Some(img)) = (&args.overlay, &overlay) {
        save_rgb(path, img)?;
    }
    if let Some(path) = &args.colour {
        save_rgb(path, &colorize_depth(&projection.depth, range.max_depth))?;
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
    for d in &summary.drives {
        println!("  {}", d.display());
    }
    Ok(())
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    match &cli.command {
        Command::Info { data } => info(data),
        Command::Project(args) => project(args),
        Command::Synth(args) => synth(args),
    }
}
