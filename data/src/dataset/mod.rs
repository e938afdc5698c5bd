//! Datasets: a KITTI raw drive, a KITTI odometry sequence, and a manifest-described recording,
//! all loaded into one `Sequence` (camera, LiDAR mounts, frame records) so everything downstream
//! is format-agnostic. Loading checks that every frame's files exist, so a missing frame is
//! reported at once, by name, not halfway through a training run.

use std::path::{Path, PathBuf};

use image::RgbImage;
use nalgebra::{Isometry3, Matrix3, Quaternion, UnitQuaternion, Vector3};
use serde::Deserialize;

use crate::calib::{isometry_from_rt, load_poses, KittiOdometryCalibration, KittiRawCalibration};
use crate::camera::{Camera, Fisheye, Pinhole};
use crate::error::{DataError, Result};
use crate::image_io::load_rgb;
use crate::oxts::{load_velo_from_imu, OxtsTrack, IMU_TO_VELO_FILE};
use crate::pointcloud::PointCloud;
use crate::projection::LidarScan;

/// A LiDAR and where it sits relative to the camera.
#[derive(Debug, Clone, PartialEq)]
pub struct LidarMount {
    /// The LiDAR's name (`velodyne` for KITTI, the manifest's otherwise).
    pub name: String,
    /// Maps this LiDAR's points into the camera frame.
    pub camera_from_lidar: Isometry3<f64>,
}

/// The files of one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameRecord {
    /// Seconds (KITTI raw: seconds of the day).
    pub timestamp: Option<f64>,
    /// The camera image.
    pub image: PathBuf,
    /// One point-cloud file per LiDAR, in `Sequence::lidars` order.
    pub clouds: Vec<PathBuf>,
    /// The camera's pose, when the sequence has poses.
    pub world_from_camera: Option<Isometry3<f64>>,
}

/// One recording seen through one camera.
#[derive(Debug, Clone)]
pub struct Sequence {
    /// The sequence's name: its drive or sequence folder, or the manifest's `name`.
    pub name: String,
    /// The folder or file it was loaded from.
    pub source: PathBuf,
    /// The camera, at the images' full size.
    pub camera: Camera,
    /// The LiDARs, in the order of each frame's `clouds`.
    pub lidars: Vec<LidarMount>,
    /// One record per frame, indexed by frame number.
    pub frames: Vec<FrameRecord>,
    /// Where the frames' `world_from_camera` came from.
    pub pose_source: PoseSource,
}

/// Where a sequence's poses came from.
#[derive(Debug, Clone, PartialEq)]
pub enum PoseSource {
    /// No poses.
    None,
    /// A pose file (KITTI odometry `poses/NN.txt`, or `poses.txt` of a drive written by `synth`).
    File(PathBuf),
    /// KITTI raw OXTS GPS/IMU records, converted as the devkit does, through this IMU-to-Velodyne
    /// calibration.
    Oxts {
        /// The `oxts/data` folder of the records.
        dir: PathBuf,
        /// The `calib_imu_to_velo.txt` used.
        imu_to_velo: PathBuf,
    },
    /// The manifest's `world_from_camera` entries.
    Manifest,
}

impl std::fmt::Display for PoseSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PoseSource::None => write!(f, "none"),
            PoseSource::File(p) => write!(f, "pose file {}", p.display()),
            PoseSource::Oxts { dir, imu_to_velo } => write!(
                f,
                "OXTS records {} (KITTI devkit conversion) through {}",
                dir.display(),
                imu_to_velo.display()
            ),
            PoseSource::Manifest => write!(f, "manifest world_from_camera"),
        }
    }
}

/// A half-open range of frame indices, written `START..END` (`START..` for "to the end"), in
/// configs and on the command line alike.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct FrameRange {
    /// First frame index, counting from 0.
    pub start: usize,
    /// One past the last frame index; `None` for the end of the sequence.
    pub end: Option<usize>,
}

impl std::str::FromStr for FrameRange {
    type Err = DataError;
    fn from_str(text: &str) -> Result<Self> {
        let bad = || DataError::FrameRange {
            text: text.into(),
            why: "is not START..END",
        };
        let (a, b) = text.split_once("..").ok_or_else(bad)?;
        let start = if a.trim().is_empty() {
            0
        } else {
            a.trim().parse().map_err(|_| bad())?
        };
        let end = if b.trim().is_empty() {
            None
        } else {
            Some(b.trim().parse().map_err(|_| bad())?)
        };
        if end.is_some_and(|e| e <= start) {
            return Err(DataError::FrameRange {
                text: text.into(),
                why: "is empty",
            });
        }
        Ok(FrameRange { start, end })
    }
}

impl FrameRange {
    /// Every frame.
    pub const ALL: FrameRange = FrameRange {
        start: 0,
        end: None,
    };
}

impl TryFrom<String> for FrameRange {
    type Error = DataError;
    fn try_from(text: String) -> Result<Self> {
        text.parse()
    }
}

impl From<FrameRange> for String {
    fn from(range: FrameRange) -> String {
        range.to_string()
    }
}

impl std::fmt::Display for FrameRange {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.end {
            Some(e) => write!(f, "{}..{}", self.start, e),
            None => write!(f, "{}..", self.start),
        }
    }
}

/// What `commonrep info` prints of a sequence: source, frames, camera and K, every LiDAR's
/// `camera_from_lidar`, timestamps, poses and the camera's path.
impl std::fmt::Display for Sequence {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "sequence: {} ({})", self.name, self.source.display())?;
        writeln!(f, "frames: {}", self.len())?;
        writeln!(f, "camera: {}", self.camera)?;
        let k = self.camera.intrinsics().k_matrix();
        writeln!(f, "K:")?;
        for r in 0..3 {
            writeln!(
                f,
                "  {:12.6} {:12.6} {:12.6}",
                k[(r, 0)],
                k[(r, 1)],
                k[(r, 2)]
            )?;
        }
        for mount in &self.lidars {
            writeln!(f, "lidar {}: camera_from_lidar:", mount.name)?;
            let m = mount.camera_from_lidar.to_homogeneous();
            for r in 0..4 {
                writeln!(
                    f,
                    "  {:12.8} {:12.8} {:12.8} {:12.6}",
                    m[(r, 0)],
                    m[(r, 1)],
                    m[(r, 2)],
                    m[(r, 3)]
                )?;
            }
        }
        let timed = self.frames.iter().filter(|r| r.timestamp.is_some()).count();
        let posed = self
            .frames
            .iter()
            .filter(|r| r.world_from_camera.is_some())
            .count();
        let n = self.len();
        writeln!(
            f,
            "timestamps: {timed} of {n} frames; poses: {posed} of {n}"
        )?;
        write!(f, "pose source: {}", self.pose_source)?;
        if let (Some(first), Some(last)) = (
            self.frames.first().and_then(|r| r.world_from_camera),
            self.frames.last().and_then(|r| r.world_from_camera),
        ) {
            let path: f64 = self
                .frames
                .windows(2)
                .filter_map(|w| Some((w[0].world_from_camera?, w[1].world_from_camera?)))
                .map(|(a, b)| (b.translation.vector - a.translation.vector).norm())
                .sum();
            write!(
                f,
                "\ncamera path: {path:.2} m, first to last frame {:.2} m",
                (last.translation.vector - first.translation.vector).norm()
            )?;
        }
        Ok(())
    }
}

pub(crate) fn sorted_files(dir: &Path, extension: &str) -> Result<Vec<PathBuf>> {
    let entries = std::fs::read_dir(dir).map_err(|e| DataError::io(dir, e))?;
    let mut files = Vec::new();
    for entry in entries {
        let path = entry.map_err(|e| DataError::io(dir, e))?.path();
        if path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case(extension))
        {
            files.push(path);
        }
    }
    files.sort();
    Ok(files)
}

/// The partner file of `image` (same stem) in `dir`, which must exist.
fn partner(image: &Path, dir: &Path, extension: &str) -> Result<PathBuf> {
    let stem = image.file_stem().unwrap_or_default();
    let path = dir.join(stem).with_extension(extension);
    if !path.is_file() {
        return Err(DataError::invalid(
            &path,
            format!("missing point cloud for image {}", image.display()),
        ));
    }
    Ok(path)
}

/// One frame per image, each with the same-named `.bin` scan of `velo_dir` (KITTI layouts).
fn frames_with_scans(images: Vec<PathBuf>, velo_dir: &Path) -> Result<Vec<FrameRecord>> {
    images
        .into_iter()
        .map(|image| {
            let cloud = partner(&image, velo_dir, "bin")?;
            Ok(FrameRecord {
                timestamp: None,
                image,
                clouds: vec![cloud],
                world_from_camera: None,
            })
        })
        .collect()
}

/// KITTI raw timestamps (`2011-09-26 13:02:25.964389445`) as seconds of the day.
pub(crate) fn load_kitti_timestamps(path: &Path) -> Result<Vec<f64>> {
    let text = std::fs::read_to_string(path).map_err(|e| DataError::io(path, e))?;
    parse_kitti_timestamps(path, &text)
}

/// Parses the text of a KITTI raw `timestamps.txt`; `path` only names the file in errors.
pub fn parse_kitti_timestamps(path: &Path, text: &str) -> Result<Vec<f64>> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let bad = || DataError::parse(path, i + 1, format!("`{line}` is not a timestamp"));
        let time = line.split_whitespace().nth(1).ok_or_else(bad)?;
        let parts: Vec<&str> = time.split(':').collect();
        if parts.len() != 3 {
            return Err(bad());
        }
        let h: f64 = parts[0].parse().map_err(|_| bad())?;
        let m: f64 = parts[1].parse().map_err(|_| bad())?;
        let s: f64 = parts[2].parse().map_err(|_| bad())?;
        out.push(h * 3600.0 + m * 60.0 + s);
    }
    Ok(out)
}

/// Seconds per line, as in KITTI odometry's `times.txt`.
fn load_times(path: &Path) -> Result<Vec<f64>> {
    let text = std::fs::read_to_string(path).map_err(|e| DataError::io(path, e))?;
    parse_times(path, &text)
}

/// Parses the text of a KITTI odometry `times.txt`; `path` only names the file in errors.
pub fn parse_times(path: &Path, text: &str) -> Result<Vec<f64>> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let v = crate::calib::parse_numbers(path, i + 1, line)?;
        if v.len() != 1 {
            return Err(DataError::parse(
                path,
                i + 1,
                "expected one time in seconds",
            ));
        }
        out.push(v[0]);
    }
    Ok(out)
}

/// Reads a `poses.txt` of the reference camera's `world_from_camera`, one per frame, and gives
/// each frame `pose * reference_from_camera`: the pose of the camera the sequence reads.
fn attach_pose_file(
    frames: &mut [FrameRecord],
    path: PathBuf,
    reference_from_camera: &Isometry3<f64>,
) -> Result<PoseSource> {
    let poses = load_poses(&path)?;
    check_count(&path, "poses", poses.len(), frames.len())?;
    for (f, pose) in frames.iter_mut().zip(poses) {
        f.world_from_camera = Some(pose * reference_from_camera);
    }
    Ok(PoseSource::File(path))
}

pub(crate) fn check_count(path: &Path, what: &str, got: usize, frames: usize) -> Result<()> {
    if got != frames {
        return Err(DataError::invalid(
            path,
            format!("{got} {what}, but the sequence has {frames} frames"),
        ));
    }
    Ok(())
}

impl Sequence {
    /// Number of frames.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Whether the sequence has no frames.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// A KITTI raw drive (`<date>/<drive>/`, calibration in `<date>/`) seen through camera
    /// `camera` (0-3). Loads `<drive>/poses.txt` (world_from_camera of camera 2, one 3x4 per
    /// line, as our synthetic drives write it) and `image_0c/timestamps.txt` when present.
    pub fn kitti_raw(drive: &Path, camera: usize) -> Result<Self> {
        let calib_dir = drive.parent().unwrap_or(Path::new("."));
        let calib_dir = if calib_dir.as_os_str().is_empty() {
            Path::new(".")
        } else {
            calib_dir
        };
        let calib = KittiRawCalibration::load(calib_dir)?;
        let pinhole = calib.camera(camera)?;
        let camera_from_lidar = calib.camera_from_lidar(camera)?;
        let image_dir = drive.join(format!("image_0{camera}")).join("data");
        let velo_dir = drive.join("velodyne_points").join("data");
        let images = sorted_files(&image_dir, "png")?;
        if images.is_empty() {
            return Err(DataError::invalid(&image_dir, "no PNG images"));
        }
        let mut frames = frames_with_scans(images, &velo_dir)?;
        let ts_path = drive
            .join(format!("image_0{camera}"))
            .join("timestamps.txt");
        if ts_path.is_file() {
            let ts = load_kitti_timestamps(&ts_path)?;
            check_count(&ts_path, "timestamps", ts.len(), frames.len())?;
            for (f, t) in frames.iter_mut().zip(ts) {
                f.timestamp = Some(t);
            }
        }
        let poses_path = drive.join("poses.txt");
        let mut pose_source = PoseSource::None;
        if poses_path.is_file() {
            // world_from_camera_c = world_from_camera_2 * camera2_from_lidar * lidar_from_camera_c
            let cam2_from_cam = calib.camera_from_lidar(2)? * camera_from_lidar.inverse();
            pose_source = attach_pose_file(&mut frames, poses_path, &cam2_from_cam)?;
        } else {
            let stems: Vec<String> = frames
                .iter()
                .map(|f| {
                    f.image
                        .file_stem()
                        .unwrap_or_default()
                        .to_string_lossy()
                        .into_owned()
                })
                .collect();
            if let Some(track) = OxtsTrack::load(drive, &stems)? {
                let imu_to_velo = calib_dir.join(IMU_TO_VELO_FILE);
                if !imu_to_velo.is_file() {
                    return Err(DataError::invalid(
                        &imu_to_velo,
                        format!(
                            "missing: the drive has OXTS records ({}), and their poses need the IMU-to-Velodyne calibration",
                            track.dir.display()
                        ),
                    ));
                }
                let velo_from_imu = load_velo_from_imu(&imu_to_velo)?;
                let poses = track.world_from_camera(&velo_from_imu, &camera_from_lidar);
                for (f, pose) in frames.iter_mut().zip(poses) {
                    f.world_from_camera = Some(pose);
                }
                if let Some(ts) = track.timestamps.as_ref().filter(|_| !ts_path.is_file()) {
                    // No camera timestamps (the KITTI sample): the synchronised OXTS ones.
                    for (f, t) in frames.iter_mut().zip(ts) {
                        f.timestamp = Some(*t);
                    }
                }
                pose_source = PoseSource::Oxts {
                    dir: track.dir,
                    imu_to_velo,
                };
            }
        }
        let name = drive
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| drive.display().to_string());
        Ok(Sequence {
            name,
            source: drive.to_path_buf(),
            camera: Camera::Pinhole(pinhole),
            lidars: vec![LidarMount {
                name: "velodyne".into(),
                camera_from_lidar,
            }],
            frames,
            pose_source,
        })
    }

    /// A KITTI odometry sequence (`sequences/NN/`), camera `camera` (0-3). Poses come from
    /// `../../poses/NN.txt` when present (KITTI gives world_from_camera of camera 0).
    pub fn kitti_odometry(sequence: &Path, camera: usize) -> Result<Self> {
        let calib = KittiOdometryCalibration::load(&sequence.join("calib.txt"))?;
        let image_dir = sequence.join(format!("image_{camera}"));
        let velo_dir = sequence.join("velodyne");
        let images = sorted_files(&image_dir, "png")?;
        let first = images
            .first()
            .ok_or_else(|| DataError::invalid(&image_dir, "no PNG images"))?;
        let (w, h) = image::image_dimensions(first).map_err(|source| DataError::Image {
            path: first.clone(),
            source,
        })?;
        if let Some(why) = crate::camera::image_size_problem(w as u64, h as u64) {
            return Err(DataError::invalid(first, format!("image header: {why}")));
        }
        let pinhole = calib.camera(camera, w, h)?;
        let camera_from_lidar = calib.camera_from_lidar(camera)?;
        let mut frames = frames_with_scans(images, &velo_dir)?;
        let times_path = sequence.join("times.txt");
        if times_path.is_file() {
            let ts = load_times(&times_path)?;
            check_count(&times_path, "times", ts.len(), frames.len())?;
            for (f, t) in frames.iter_mut().zip(ts) {
                f.timestamp = Some(t);
            }
        }
        let name = sequence
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let poses_path = sequence
            .parent()
            .and_then(Path::parent)
            .map(|root| root.join("poses").join(format!("{name}.txt")));
        let mut pose_source = PoseSource::None;
        if let Some(poses_path) = poses_path.filter(|p| p.is_file()) {
            let cam0_from_cam = calib.camera_from_lidar(0)? * camera_from_lidar.inverse();
            pose_source = attach_pose_file(&mut frames, poses_path, &cam0_from_cam)?;
        }
        Ok(Sequence {
            name,
            source: sequence.to_path_buf(),
            camera: Camera::Pinhole(pinhole),
            lidars: vec![LidarMount {
                name: "velodyne".into(),
                camera_from_lidar,
            }],
            frames,
            pose_source,
        })
    }

    /// A recording described by a manifest (see `manifest` module docs and the README), camera
    /// `camera` by index.
    pub fn manifest(path: &Path, camera: usize) -> Result<Self> {
        manifest::load(path, camera)
    }

    /// The frames in `range`, as a sequence of their own (for train / validation / test splits).
    pub fn split(&self, range: FrameRange) -> Result<Sequence> {
        let end = range.end.unwrap_or(self.frames.len());
        if end > self.frames.len() || range.start >= end {
            return Err(DataError::invalid(
                &self.source,
                format!(
                    "frame range {range} does not fit the {} frames",
                    self.frames.len()
                ),
            ));
        }
        Ok(Sequence {
            frames: self.frames[range.start..end].to_vec(),
            ..self.clone()
        })
    }

    fn record(&self, frame: usize) -> Result<&FrameRecord> {
        self.frames.get(frame).ok_or_else(|| {
            DataError::invalid(
                &self.source,
                format!(
                    "frame {frame} does not exist ({} frames)",
                    self.frames.len()
                ),
            )
        })
    }

    /// The frame's camera image; its size must be the camera's.
    pub fn load_image(&self, frame: usize) -> Result<RgbImage> {
        let record = self.record(frame)?;
        let image = load_rgb(&record.image)?;
        let (w, h) = (self.camera.width(), self.camera.height());
        if (image.width(), image.height()) != (w, h) {
            return Err(DataError::invalid(
                &record.image,
                format!(
                    "image is {}x{}, the calibration says {w}x{h}",
                    image.width(),
                    image.height()
                ),
            ));
        }
        Ok(image)
    }

    /// The frame's point clouds, one per LiDAR.
    pub fn load_clouds(&self, frame: usize) -> Result<Vec<PointCloud>> {
        self.record(frame)?
            .clouds
            .iter()
            .map(|p| PointCloud::load(p))
            .collect()
    }

    /// A local map seen from `frame`: the clouds of the frames within `radius` of it (those
    /// that exist), without the frame's own when `own_scan` is false, each with the transform
    /// that carries its points into `frame`'s camera through the poses (`camera_from_lidar`
    /// of the frame's camera). An error names the source when a pose is missing or nothing is
    /// left.
    pub fn local_map_clouds(
        &self,
        frame: usize,
        radius: usize,
        own_scan: bool,
    ) -> Result<Vec<(PointCloud, Isometry3<f64>)>> {
        let pose = |j: usize| {
            self.record(j)?.world_from_camera.ok_or_else(|| {
                DataError::invalid(
                    &self.source,
                    format!("frame {j} has no pose, and a local map needs the poses"),
                )
            })
        };
        let first = frame.saturating_sub(radius);
        let end = frame
            .saturating_add(radius)
            .saturating_add(1)
            .min(self.frames.len());
        // The frame's own scans need no pose (and get the mounts' transforms exactly).
        let camera_from_world = if radius == 0 {
            Isometry3::identity()
        } else {
            pose(frame)?.inverse()
        };
        let mut out = Vec::new();
        for j in (first..end).filter(|&j| own_scan || j != frame) {
            let camera_from_other = if j == frame {
                Isometry3::identity()
            } else {
                camera_from_world * pose(j)?
            };
            for (cloud, mount) in self.load_clouds(j)?.into_iter().zip(&self.lidars) {
                out.push((cloud, camera_from_other * mount.camera_from_lidar));
            }
        }
        if out.is_empty() {
            return Err(DataError::invalid(
                &self.source,
                format!("the local map of frame {frame} (radius {radius}, own scan {own_scan}) holds no scan"),
            ));
        }
        Ok(out)
    }

    /// The clouds paired with their mounts, ready for `project_scans`.
    pub fn scans<'a>(&self, clouds: &'a [PointCloud]) -> Vec<LidarScan<'a>> {
        clouds
            .iter()
            .zip(&self.lidars)
            .map(|(cloud, mount)| LidarScan {
                cloud,
                camera_from_lidar: mount.camera_from_lidar,
            })
            .collect()
    }
}

pub mod manifest;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_ranges() {
        assert_eq!(
            "0..30".parse::<FrameRange>().unwrap(),
            FrameRange {
                start: 0,
                end: Some(30)
            }
        );
        assert_eq!(
            "30..".parse::<FrameRange>().unwrap(),
            FrameRange {
                start: 30,
                end: None
            }
        );
        assert!("5..5".parse::<FrameRange>().is_err());
        assert!("a..b".parse::<FrameRange>().is_err());
        assert!("7".parse::<FrameRange>().is_err());
    }
}
