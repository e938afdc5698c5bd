//! Synthetic street scenes (docs/architecture.md, "Synthetic streets"): the embedded default data set. A procedural
//! street is ray cast into camera images and HDL-64E-like LiDAR scans along a driven trajectory
//! and written in KITTI raw layout with ground-truth poses, deterministically for a seed.

pub mod appearance;
pub mod geometry;
pub mod render;
pub mod scene;

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Point2, Translation3, UnitQuaternion, Vector3};
use rayon::prelude::*;

use crate::calib::format_pose;
use crate::camera::{Camera, Fisheye, Pinhole};
use crate::error::{DataError, Result};
use crate::image_io::{
    check_new_folder, parent_dir, rgb_png_bytes, write_atomic, write_folder_atomic,
};
use crate::sampler::SplitMix64;
pub use appearance::Appearance;
use render::{
    lidar_from_camera, render_camera, scan_lidar, vehicle_from_lidar, Trajectory, LIDAR_HEIGHT,
};
use scene::{Scene, STREET_MARGIN_AHEAD, STREET_MARGIN_BEHIND};

/// Frames per second of the recording, as KITTI's.
pub const FRAME_RATE_HZ: f64 = 10.0;
/// Network sizes are multiples of 2^levels; the generator insists on 16 (4 levels).
pub const SIZE_MULTIPLE: u32 = 16;
/// KITTI's rectified focal length at its 1242-pixel width: the synthetic camera keeps KITTI's
/// horizontal field of view at any size.
const KITTI_FX: f64 = 721.5377;
const KITTI_WIDTH: f64 = 1242.0;

/// The camera model the generator renders with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SynthCamera {
    /// A pinhole with KITTI's horizontal field of view, written with KITTI raw calibration files.
    Pinhole,
    /// A Kannala-Brandt fisheye of about 190 degrees across the width, described by manifests only.
    Fisheye,
}

impl std::str::FromStr for SynthCamera {
    type Err = DataError;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "pinhole" => Ok(SynthCamera::Pinhole),
            "fisheye" => Ok(SynthCamera::Fisheye),
            _ => Err(DataError::UnknownChoice {
                what: "camera model",
                value: s.into(),
                choices: "pinhole or fisheye",
            }),
        }
    }
}

/// The kind of scene generated; streets are the only one so far.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SceneKind {
    /// A straight street with buildings, furniture and parked cars.
    #[default]
    Street,
}

impl std::str::FromStr for SceneKind {
    type Err = DataError;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "street" => Ok(SceneKind::Street),
            _ => Err(DataError::UnknownChoice {
                what: "scene kind",
                value: s.into(),
                choices: "street",
            }),
        }
    }
}

/// Settings of a synthetic data set; [`SynthConfig::validate`] checks them.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthConfig {
    /// Frames per drive, at most [`MAX_FRAMES_PER_DRIVE`].
    pub frames: usize,
    /// Seed of the whole data set: the same config writes the same files.
    pub seed: u64,
    /// Image width, pixels; a multiple of [`SIZE_MULTIPLE`].
    pub width: u32,
    /// Image height, pixels; a multiple of [`SIZE_MULTIPLE`].
    pub height: u32,
    /// The camera model.
    pub camera: SynthCamera,
    /// Number of drives, each its own street, at most [`MAX_DRIVES`].
    pub drives: usize,
    /// How much of what the camera sees varies.
    pub appearance: Appearance,
    /// Scan only the LiDAR columns the camera can see (plus a margin): about a quarter of the
    /// rays and bytes of a full revolution, for large pretraining sets.
    pub crop_scans: bool,
}

/// The most frames one synthetic drive may have (100 000: almost 3 hours at 10 Hz).
pub const MAX_FRAMES_PER_DRIVE: usize = 100_000;
/// The most drives one synthetic data set may have.
pub const MAX_DRIVES: usize = 10_000;

/// Degrees of LiDAR azimuth kept beyond the camera's half field of view when cropping scans.
const CROP_MARGIN_DEG: f64 = 10.0;

impl Default for SynthConfig {
    fn default() -> Self {
        SynthConfig {
            frames: 40,
            seed: 0,
            width: 496,
            height: 144,
            camera: SynthCamera::Pinhole,
            drives: 1,
            appearance: Appearance::Plain,
            crop_scans: false,
        }
    }
}

impl SynthConfig {
    /// Checks every setting, naming the first out of range (a [`DataError::Synth`]).
    pub fn validate(&self) -> Result<()> {
        let bad = |option, why: String| Err(DataError::Synth { option, why });
        if self.frames == 0 {
            return bad("frames", "must be at least 1".into());
        }
        if self.drives == 0 {
            return bad("drives", "must be at least 1".into());
        }
        // A street is as long as its drive, and poses and manifests hold every frame: the
        // counts are bounded before anything is allocated from them.
        if self.frames > MAX_FRAMES_PER_DRIVE {
            return bad(
                "frames",
                format!(
                    "{} exceeds the limit of {MAX_FRAMES_PER_DRIVE} frames per drive",
                    self.frames
                ),
            );
        }
        if self.drives > MAX_DRIVES {
            return bad(
                "drives",
                format!("{} exceeds the limit of {MAX_DRIVES} drives", self.drives),
            );
        }
        if self.width == 0
            || self.height == 0
            || !self.width.is_multiple_of(SIZE_MULTIPLE)
            || !self.height.is_multiple_of(SIZE_MULTIPLE)
        {
            return bad(
                "size",
                format!(
                    "{}x{} is not a multiple of {SIZE_MULTIPLE} in both directions",
                    self.width, self.height
                ),
            );
        }
        if let Some(why) = crate::camera::image_size_problem(self.width as u64, self.height as u64)
        {
            return bad("size", why);
        }
        Ok(())
    }

    /// The camera the generator renders with.
    pub fn camera_model(&self) -> Camera {
        let (w, h) = (self.width as f64, self.height as f64);
        // KITTI's principal point sits slightly left of and above the centre.
        let (cx, cy) = (0.49 * w, 0.46 * h);
        match self.camera {
            SynthCamera::Pinhole => {
                let f = KITTI_FX * w / KITTI_WIDTH;
                Camera::Pinhole(Pinhole::new(f, f, cx, cy, self.width, self.height))
            }
            SynthCamera::Fisheye => {
                // About 190 degrees across the width, a mild Kannala-Brandt polynomial.
                let k = [0.02, -0.004, 0.0008, 0.0];
                let half = 95f64.to_radians();
                let theta_d = half
                    * (1.0 + half.powi(2) * (k[0] + half.powi(2) * (k[1] + half.powi(2) * k[2])));
                let f = (w / 2.0) / theta_d;
                Camera::Fisheye(Fisheye {
                    intrinsics: Pinhole::new(f, f, cx, cy, self.width, self.height),
                    k,
                })
            }
        }
    }

    fn drive_seed(&self, drive: usize) -> u64 {
        let mut r = SplitMix64::new(self.seed);
        for _ in 0..=drive {
            r.next_u64();
        }
        r.next_u64()
    }
}

/// What `generate` wrote.
#[derive(Debug, Clone)]
pub struct SynthSummary {
    /// The data set's folder.
    pub root: PathBuf,
    /// The drive folders.
    pub drives: Vec<PathBuf>,
    /// Frames per drive.
    pub frames: usize,
    /// Mean number of LiDAR points per scan.
    pub points_per_scan: f64,
}

/// How many drive folders a summary lists by name.
const LISTED_DRIVES: usize = 5;

impl std::fmt::Display for SynthSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} drive(s) x {} frames in {}, {:.0} points per scan",
            self.drives.len(),
            self.frames,
            self.root.display(),
            self.points_per_scan
        )?;
        for d in self.drives.iter().take(LISTED_DRIVES) {
            write!(f, "\n  {}", d.display())?;
        }
        if self.drives.len() > LISTED_DRIVES {
            write!(f, "\n  ... and {} more", self.drives.len() - LISTED_DRIVES)?;
        }
        Ok(())
    }
}

/// The drive folder name of drive `k`.
pub fn drive_name(k: usize) -> String {
    format!("synth_drive_{k:04}")
}

/// One generated drive in memory-independent form: its scene, trajectory and sensor rig.
pub struct Drive {
    /// The street.
    pub scene: Scene,
    /// The vehicle's path along it.
    pub trajectory: Trajectory,
    /// The camera rendered with.
    pub camera: Camera,
    /// The rig's calibration: maps LiDAR-frame points into the camera frame.
    pub camera_from_lidar: Isometry3<f64>,
    /// The rig on the vehicle: KITTI's height, or with randomised appearance a height, pitch
    /// and roll of its own per drive (a loaded car, another vehicle). The calibration
    /// (`camera_from_lidar`) is the same for every drive.
    pub vehicle_from_lidar: Isometry3<f64>,
    /// Half the LiDAR azimuth scanned when cropping scans, in degrees.
    pub scan_half_azimuth_deg: Option<f64>,
}

/// The LiDAR's half azimuth the camera sees: the widest ray through the middle row.
fn camera_half_azimuth_deg(camera: &Camera) -> f64 {
    let k = camera.intrinsics();
    [0.0, k.width as f64 - 1.0]
        .iter()
        .filter_map(|&u| {
            let ray = match camera {
                Camera::Pinhole(p) => p.unproject(&Point2::new(u, k.cy), 1.0).coords,
                Camera::Fisheye(f) => f.unproject_ray(&Point2::new(u, k.cy)).ok()?,
            };
            Some(ray.x.abs().atan2(ray.z).to_degrees())
        })
        .fold(0.0, f64::max)
}

impl Drive {
    /// Drive `drive` of a data set: its scene, path and rig, all drawn from the config's seed.
    pub fn new(config: &SynthConfig, drive: usize) -> Drive {
        let seed = config.drive_seed(drive);
        let mut rng = SplitMix64::new(seed);
        let trajectory = Trajectory {
            speed: rng.uniform(7.0, 11.0),
            lane_y: -scene::LANE_WIDTH as f64 / 2.0,
            weave_amplitude: rng.uniform(0.1, 0.35),
            weave_period: rng.uniform(6.0, 12.0),
        };
        let length = trajectory.speed * config.frames as f64 / FRAME_RATE_HZ;
        let vehicle_from_lidar = match config.appearance {
            Appearance::Plain => vehicle_from_lidar(),
            Appearance::Randomised => {
                let height = LIDAR_HEIGHT + rng.uniform(-0.15, 0.15);
                let pitch = rng.uniform(-1.5, 1.5).to_radians();
                let roll = rng.uniform(-0.5, 0.5).to_radians();
                Isometry3::from_parts(
                    Translation3::new(0.0, 0.0, height),
                    UnitQuaternion::from_axis_angle(&Vector3::y_axis(), pitch)
                        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), roll),
                )
            }
        };
        let scene = Scene::street(
            seed,
            -STREET_MARGIN_BEHIND,
            length as f32 + STREET_MARGIN_AHEAD,
            config.appearance,
        );
        let camera = config.camera_model();
        let scan_half_azimuth_deg = config
            .crop_scans
            .then(|| (camera_half_azimuth_deg(&camera) + CROP_MARGIN_DEG).min(180.0));
        Drive {
            scene,
            trajectory,
            camera,
            camera_from_lidar: lidar_from_camera().inverse(),
            vehicle_from_lidar,
            scan_half_azimuth_deg,
        }
    }

    /// The LiDAR's pose at `frame`.
    pub fn world_from_lidar(&self, frame: usize) -> Isometry3<f64> {
        self.trajectory
            .world_from_vehicle(frame as f64 / FRAME_RATE_HZ)
            * self.vehicle_from_lidar
    }

    /// The camera's pose at `frame`.
    pub fn world_from_camera(&self, frame: usize) -> Isometry3<f64> {
        self.world_from_lidar(frame) * self.camera_from_lidar.inverse()
    }
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> DataError + '_ {
    move |e| DataError::io(path, e)
}

/// KITTI raw calibration files holding the synthetic rig: `P_rect_0c = K [I | 0]`,
/// `R_rect_00 = I`, and `velo_to_cam = camera_from_lidar`.
fn calibration_files(k: &Pinhole, camera_from_lidar: &Isometry3<f64>) -> (String, String) {
    let p = format!(
        "{:e} 0 {:e} 0 0 {:e} {:e} 0 0 0 1 0",
        k.fx, k.cx, k.fy, k.cy
    );
    let mut c2c = String::from("calib_time: synthetic (commonrep synth)\ncorner_dist: 0\n");
    for c in 0..4 {
        c2c += &format!("S_rect_0{c}: {} {}\nP_rect_0{c}: {p}\n", k.width, k.height);
    }
    c2c += "R_rect_00: 1 0 0 0 1 0 0 0 1\n";
    let m = camera_from_lidar.to_homogeneous();
    let r: Vec<String> = (0..3)
        .flat_map(|i| (0..3).map(move |j| (i, j)))
        .map(|(i, j)| format!("{:.15e}", m[(i, j)]))
        .collect();
    let t: Vec<String> = (0..3).map(|i| format!("{:.15e}", m[(i, 3)])).collect();
    let v2c = format!(
        "calib_time: synthetic (commonrep synth)\nR: {}\nT: {}\ndelta_f: 0 0\ndelta_c: 0 0\n",
        r.join(" "),
        t.join(" ")
    );
    (c2c, v2c)
}

/// A manifest describing a drive (the only way to describe a fisheye rig, which KITTI's
/// calibration files cannot hold).
fn manifest_text(config: &SynthConfig, drive: &Drive, name: &str) -> String {
    let k = drive.camera.intrinsics();
    let mut s = format!("name = \"{name}\"\n\n[[camera]]\n");
    match &drive.camera {
        Camera::Pinhole(_) => s += "model = \"pinhole\"\n",
        Camera::Fisheye(f) => {
            s += &format!(
                "model = \"fisheye\"\ndistortion = [{:e}, {:e}, {:e}, {:e}]\n",
                f.k[0], f.k[1], f.k[2], f.k[3]
            )
        }
    }
    s += &format!(
        "width = {}\nheight = {}\nfx = {:e}\nfy = {:e}\ncx = {:e}\ncy = {:e}\n\n",
        k.width, k.height, k.fx, k.fy, k.cx, k.cy
    );
    let transform = |iso: &Isometry3<f64>| {
        let q = iso.rotation.quaternion();
        let t = iso.translation.vector;
        format!(
            "{{ translation = [{:e}, {:e}, {:e}], quaternion = [{:e}, {:e}, {:e}, {:e}] }}",
            t.x, t.y, t.z, q.w, q.i, q.j, q.k
        )
    };
    s += &format!(
        "[[lidar]]\nname = \"velodyne\"\ncamera_from_lidar = {}\n",
        transform(&drive.camera_from_lidar)
    );
    for f in 0..config.frames {
        s += &format!(
            "\n[[frame]]\ntimestamp = {:.3}\nimages = [\"image_02/data/{f:010}.png\"]\nclouds = [\"velodyne_points/data/{f:010}.bin\"]\nworld_from_camera = {}\n",
            f as f64 / FRAME_RATE_HZ,
            transform(&drive.world_from_camera(f))
        );
    }
    s
}

/// KITTI raw timestamps, starting at noon of an arbitrary day.
fn timestamps(frames: usize) -> String {
    (0..frames)
        .map(|f| {
            let t = 12.0 * 3600.0 + f as f64 / FRAME_RATE_HZ;
            let (h, rem) = ((t / 3600.0).floor(), t % 3600.0);
            let (m, s) = ((rem / 60.0).floor(), rem % 60.0);
            format!("2000-01-01 {:02}:{:02}:{:012.9}\n", h as u32, m as u32, s)
        })
        .collect()
}

/// Renders and writes one frame of a drive.
fn write_frame(drive: &Drive, drive_dir: &Path, frame: usize, salt: u64) -> Result<usize> {
    let frame_salt = salt ^ (frame as u64).wrapping_mul(0x9E37_79B9);
    let (image, _) = render_camera(
        &drive.scene,
        &drive.camera,
        &drive.world_from_camera(frame),
        frame_salt,
    );
    let scan = scan_lidar(
        &drive.scene,
        &drive.world_from_lidar(frame),
        frame_salt ^ 0x11D4,
        drive.scan_half_azimuth_deg,
    );
    // Plain writes: the whole data set lives in a temp folder that is renamed into place at the
    // end, so per-file atomicity (and its fsyncs) would buy nothing.
    let image_path = drive_dir.join(format!("image_02/data/{frame:010}.png"));
    std::fs::write(&image_path, rgb_png_bytes(&image_path, &image)?).map_err(io(&image_path))?;
    let scan_path = drive_dir.join(format!("velodyne_points/data/{frame:010}.bin"));
    std::fs::write(&scan_path, scan.to_kitti_bin_bytes()).map_err(io(&scan_path))?;
    Ok(scan.len())
}

/// Generates the data set into `out`, which must not exist or be empty. Everything is written
/// into a sibling temp folder first and renamed into place at the end, so a failure leaves
/// nothing behind.
pub fn generate(out: &Path, config: &SynthConfig) -> Result<SynthSummary> {
    config.validate()?;
    check_new_folder(out)?;
    let parent = parent_dir(out);
    if !parent.is_dir() {
        return Err(DataError::invalid(
            out,
            format!("parent folder {} does not exist", parent.display()),
        ));
    }
    let mut summary = write_folder_atomic(out, |tmp| write_all(tmp, config))?;
    summary.root = out.to_path_buf();
    summary.drives = (0..config.drives)
        .map(|k| out.join(drive_name(k)))
        .collect();
    Ok(summary)
}

fn write_all(root: &Path, config: &SynthConfig) -> Result<SynthSummary> {
    let mut total_points = 0usize;
    for k in 0..config.drives {
        let drive = Drive::new(config, k);
        let dir = root.join(drive_name(k));
        for sub in ["image_02/data", "velodyne_points/data"] {
            let d = dir.join(sub);
            std::fs::create_dir_all(&d).map_err(io(&d))?;
        }
        if k == 0 {
            if let Camera::Pinhole(p) = &drive.camera {
                let (c2c, v2c) = calibration_files(p, &drive.camera_from_lidar);
                write_atomic(&root.join("calib_cam_to_cam.txt"), c2c.as_bytes())?;
                write_atomic(&root.join("calib_velo_to_cam.txt"), v2c.as_bytes())?;
            }
        }
        let poses: String = (0..config.frames)
            .map(|f| format_pose(&drive.world_from_camera(f)) + "\n")
            .collect();
        write_atomic(&dir.join("poses.txt"), poses.as_bytes())?;
        write_atomic(
            &dir.join("image_02/timestamps.txt"),
            timestamps(config.frames).as_bytes(),
        )?;
        write_atomic(
            &dir.join("manifest.toml"),
            manifest_text(config, &drive, &drive_name(k)).as_bytes(),
        )?;
        let salt = config.drive_seed(k);
        // Frames in parallel, each rendered on one thread: no shared state, so the files do not
        // depend on the schedule.
        let counts: Vec<usize> = (0..config.frames)
            .into_par_iter()
            .map(|f| write_frame(&drive, &dir, f, salt))
            .collect::<Result<_>>()?;
        total_points += counts.iter().sum::<usize>();
    }
    Ok(SynthSummary {
        root: root.to_path_buf(),
        drives: Vec::new(),
        frames: config.frames,
        points_per_scan: total_points as f64 / (config.frames * config.drives) as f64,
    })
}
