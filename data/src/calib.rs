//! Calibration files: KITTI raw (`calib_cam_to_cam.txt`, `calib_velo_to_cam.txt`) and KITTI
//! odometry (`calib.txt`, `poses/NN.txt`).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix3, Matrix3x4, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::camera::Pinhole;
use crate::error::{DataError, Result};

/// How far from orthonormal a calibration rotation may be. KITTI prints 7 significant digits, so
/// its rotations are off by about 1e-7; anything beyond this tolerance is a broken file.
const ROTATION_TOLERANCE: f64 = 1e-4;

/// A `key: v1 v2 ...` calibration file, values kept as text until asked for.
pub struct KeyValueFile {
    path: PathBuf,
    entries: HashMap<String, (usize, String)>,
}

impl KeyValueFile {
    /// Reads and parses a `key: values` file.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| DataError::io(path, e))?;
        Self::parse(path, &text)
    }

    /// Parses the text of a `key: values` file; `path` only names the file in errors.
    pub fn parse(path: &Path, text: &str) -> Result<Self> {
        let mut entries = HashMap::new();
        for (i, line) in text.lines().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            let (key, value) = line
                .split_once(':')
                .ok_or_else(|| DataError::parse(path, i + 1, "expected `key: values`"))?;
            entries.insert(key.trim().to_string(), (i + 1, value.trim().to_string()));
        }
        Ok(KeyValueFile {
            path: path.to_path_buf(),
            entries,
        })
    }

    /// The file's path, as named in errors.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Whether the file has an entry `key`.
    pub fn has(&self, key: &str) -> bool {
        self.entries.contains_key(key)
    }

    /// The numbers under `key`, which must be exactly `n` of them.
    pub fn numbers(&self, key: &str, n: usize) -> Result<Vec<f64>> {
        let (line, value) = self.entries.get(key).ok_or_else(|| DataError::MissingKey {
            path: self.path.clone(),
            key: key.to_string(),
        })?;
        let values = parse_numbers(&self.path, *line, value)?;
        if values.len() != n {
            return Err(DataError::parse(
                &self.path,
                *line,
                format!("`{key}` has {} values, expected {n}", values.len()),
            ));
        }
        Ok(values)
    }

    /// The 9 numbers under `key` as a row-major 3x3 matrix.
    pub fn matrix3(&self, key: &str) -> Result<Matrix3<f64>> {
        Ok(Matrix3::from_row_slice(&self.numbers(key, 9)?))
    }

    /// The 12 numbers under `key` as a row-major 3x4 matrix.
    pub fn matrix3x4(&self, key: &str) -> Result<Matrix3x4<f64>> {
        Ok(Matrix3x4::from_row_slice(&self.numbers(key, 12)?))
    }

    /// The 3 numbers under `key` as a vector.
    pub fn vector3(&self, key: &str) -> Result<Vector3<f64>> {
        Ok(Vector3::from_row_slice(&self.numbers(key, 3)?))
    }
}

/// Parses whitespace-separated finite numbers.
pub(crate) fn parse_numbers(path: &Path, line: usize, text: &str) -> Result<Vec<f64>> {
    text.split_whitespace()
        .map(|w| match w.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => Err(DataError::parse(
                path,
                line,
                format!("`{w}` is not a finite number"),
            )),
        })
        .collect()
}

/// A rigid transform from a rotation matrix and a translation, after checking that the matrix
/// is a rotation (to calibration precision) and snapping it to the nearest exact one.
pub fn isometry_from_rt(
    path: &Path,
    what: &str,
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
) -> Result<Isometry3<f64>> {
    let off = (r.transpose() * r - Matrix3::identity()).abs().max();
    if off > ROTATION_TOLERANCE || r.determinant() <= 0.0 {
        return Err(DataError::invalid(
            path,
            format!(
                "{what} is not a rotation matrix (|R^T R - I| = {off:.2e}, det = {:.4})",
                r.determinant()
            ),
        ));
    }
    let rotation = Rotation3::from_matrix_eps(r, 1e-15, 100, Rotation3::identity());
    Ok(Isometry3::from_parts(
        Translation3::from(*t),
        UnitQuaternion::from_rotation_matrix(&rotation),
    ))
}

/// A rigid transform from a row-major 3x4 `[R | t]`.
pub fn isometry_from_3x4(path: &Path, what: &str, m: &Matrix3x4<f64>) -> Result<Isometry3<f64>> {
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let t: Vector3<f64> = m.column(3).into_owned();
    isometry_from_rt(path, what, &r, &t)
}

/// A rectified camera from its projection matrix `P = K [I | t]`: K, and the translation `t`
/// that carries the rectified camera-0 frame into this camera's frame.
fn rectified_camera(
    path: &Path,
    what: &str,
    p: &Matrix3x4<f64>,
    width: u32,
    height: u32,
) -> Result<(Pinhole, Vector3<f64>)> {
    let k: Matrix3<f64> = p.fixed_view::<3, 3>(0, 0).into_owned();
    let is_pinhole_k = k[(0, 1)] == 0.0
        && k[(1, 0)] == 0.0
        && k[(2, 0)] == 0.0
        && k[(2, 1)] == 0.0
        && k[(2, 2)] == 1.0;
    if !is_pinhole_k || k[(0, 0)] <= 0.0 || k[(1, 1)] <= 0.0 {
        return Err(DataError::invalid(
            path,
            format!("{what} does not hold a pinhole K (expected [fx 0 cx; 0 fy cy; 0 0 1])"),
        ));
    }
    let k_inv = k
        .try_inverse()
        .ok_or_else(|| DataError::invalid(path, format!("{what}: K is singular")))?;
    let t = k_inv * p.column(3);
    // Finite entries can still overflow here (a tiny focal length under a huge offset).
    if !t.iter().all(|v| v.is_finite()) {
        return Err(DataError::invalid(
            path,
            format!("{what}: the camera's offset K^-1 p4 is not finite (values out of range)"),
        ));
    }
    Ok((
        Pinhole::new(k[(0, 0)], k[(1, 1)], k[(0, 2)], k[(1, 2)], width, height),
        t,
    ))
}

/// `t`, if every entry is finite: finite calibration values can still sum or multiply to
/// infinity, which would silently poison every projection.
fn finite_transform(path: &Path, what: &str, t: Isometry3<f64>) -> Result<Isometry3<f64>> {
    if t.to_homogeneous().iter().all(|v| v.is_finite()) {
        Ok(t)
    } else {
        Err(DataError::invalid(
            path,
            format!("{what} is not finite (calibration values out of range)"),
        ))
    }
}

/// The calibration of one KITTI raw recording day, exactly as in the files.
#[derive(Debug, Clone)]
pub struct KittiRawCalibration {
    /// The `calib_cam_to_cam.txt` this was read from (named in errors).
    pub cam_to_cam_path: PathBuf,
    /// The `calib_velo_to_cam.txt` this was read from (named in errors).
    pub velo_to_cam_path: PathBuf,
    /// `P_rect_0c` for c = 0..3.
    pub p_rect: [Matrix3x4<f64>; 4],
    /// `S_rect_0c`: rectified image size.
    pub s_rect: [(u32, u32); 4],
    /// `R_rect_00`: the rectifying rotation of camera 0.
    pub r_rect_00: Matrix3<f64>,
    /// Velodyne to (unrectified) camera 0: `R`, `T`.
    pub velo_r: Matrix3<f64>,
    /// `T`: the Velodyne-to-camera-0 translation, metres.
    pub velo_t: Vector3<f64>,
}

fn image_size(file: &KeyValueFile, key: &str) -> Result<(u32, u32)> {
    let s = file.numbers(key, 2)?;
    let ok = |v: f64| v >= 1.0 && v.fract() == 0.0 && v <= u32::MAX as f64;
    if !ok(s[0]) || !ok(s[1]) {
        return Err(DataError::invalid(
            file.path(),
            format!("`{key}` is not an image size: {} {}", s[0], s[1]),
        ));
    }
    let (w, h) = (s[0] as u32, s[1] as u32);
    if let Some(why) = crate::camera::image_size_problem(w as u64, h as u64) {
        return Err(DataError::invalid(file.path(), format!("`{key}`: {why}")));
    }
    Ok((w, h))
}

impl KittiRawCalibration {
    /// Reads `calib_cam_to_cam.txt` and `calib_velo_to_cam.txt` from a recording-day folder.
    pub fn load(calib_dir: &Path) -> Result<Self> {
        let cam_to_cam_path = calib_dir.join("calib_cam_to_cam.txt");
        let velo_to_cam_path = calib_dir.join("calib_velo_to_cam.txt");
        let c2c = KeyValueFile::load(&cam_to_cam_path)?;
        let v2c = KeyValueFile::load(&velo_to_cam_path)?;
        Self::from_files(&c2c, &v2c)
    }

    /// The calibration from parsed `calib_cam_to_cam.txt` and `calib_velo_to_cam.txt`.
    pub fn from_files(c2c: &KeyValueFile, v2c: &KeyValueFile) -> Result<Self> {
        let cam_to_cam_path = c2c.path().to_path_buf();
        let velo_to_cam_path = v2c.path().to_path_buf();
        let mut p_rect = [Matrix3x4::zeros(); 4];
        let mut s_rect = [(0, 0); 4];
        for c in 0..4 {
            p_rect[c] = c2c.matrix3x4(&format!("P_rect_0{c}"))?;
            s_rect[c] = image_size(c2c, &format!("S_rect_0{c}"))?;
        }
        Ok(KittiRawCalibration {
            p_rect,
            s_rect,
            r_rect_00: c2c.matrix3("R_rect_00")?,
            velo_r: v2c.matrix3("R")?,
            velo_t: v2c.vector3("T")?,
            cam_to_cam_path,
            velo_to_cam_path,
        })
    }

    fn check_camera(&self, camera: usize) -> Result<()> {
        if camera > 3 {
            return Err(DataError::KittiCamera { camera });
        }
        Ok(())
    }

    /// The rectified pinhole camera `c` at full resolution: `K = P_rect_0c[:, :3]`.
    pub fn camera(&self, camera: usize) -> Result<Pinhole> {
        self.check_camera(camera)?;
        let (w, h) = self.s_rect[camera];
        let what = format!("P_rect_0{camera}");
        Ok(rectified_camera(&self.cam_to_cam_path, &what, &self.p_rect[camera], w, h)?.0)
    }

    /// `camera_from_lidar = [I | K^-1 P_rect_0c[:, 3]] * R_rect_00 * velo_to_cam` (docs/architecture.md, "Conventions").
    pub fn camera_from_lidar(&self, camera: usize) -> Result<Isometry3<f64>> {
        self.check_camera(camera)?;
        let (w, h) = self.s_rect[camera];
        let what = format!("P_rect_0{camera}");
        let (_, t) = rectified_camera(&self.cam_to_cam_path, &what, &self.p_rect[camera], w, h)?;
        let rect = isometry_from_rt(
            &self.cam_to_cam_path,
            "R_rect_00",
            &self.r_rect_00,
            &Vector3::zeros(),
        )?;
        let velo = isometry_from_rt(&self.velo_to_cam_path, "R", &self.velo_r, &self.velo_t)?;
        finite_transform(
            &self.velo_to_cam_path,
            &format!("camera_from_lidar of camera {camera}"),
            Translation3::from(t) * rect * velo,
        )
    }
}

/// The calibration of one KITTI odometry sequence (`calib.txt`).
#[derive(Debug, Clone)]
pub struct KittiOdometryCalibration {
    /// The `calib.txt` this was read from (named in errors).
    pub path: PathBuf,
    /// `P0..P3`.
    pub p: [Matrix3x4<f64>; 4],
    /// `Tr`: Velodyne to rectified camera 0.
    pub tr: Matrix3x4<f64>,
}

impl KittiOdometryCalibration {
    /// Reads and parses a sequence's `calib.txt`.
    pub fn load(path: &Path) -> Result<Self> {
        Self::from_file(&KeyValueFile::load(path)?)
    }

    /// The calibration from a parsed `calib.txt`.
    pub fn from_file(file: &KeyValueFile) -> Result<Self> {
        let path = file.path();
        let mut p = [Matrix3x4::zeros(); 4];
        for (c, m) in p.iter_mut().enumerate() {
            *m = file.matrix3x4(&format!("P{c}"))?;
        }
        // Older releases name the Velodyne extrinsics `Tr_velo_to_cam`.
        let tr = if file.has("Tr") || !file.has("Tr_velo_to_cam") {
            file.matrix3x4("Tr")?
        } else {
            file.matrix3x4("Tr_velo_to_cam")?
        };
        Ok(KittiOdometryCalibration {
            path: path.to_path_buf(),
            p,
            tr,
        })
    }

    /// Camera `c` for images of `width` x `height` (the odometry calibration holds no size).
    pub fn camera(&self, camera: usize, width: u32, height: u32) -> Result<Pinhole> {
        if camera > 3 {
            return Err(DataError::KittiCamera { camera });
        }
        Ok(rectified_camera(
            &self.path,
            &format!("P{camera}"),
            &self.p[camera],
            width,
            height,
        )?
        .0)
    }

    /// `camera_from_lidar = [I | K^-1 P_c[:, 3]] * Tr`.
    pub fn camera_from_lidar(&self, camera: usize) -> Result<Isometry3<f64>> {
        if camera > 3 {
            return Err(DataError::KittiCamera { camera });
        }
        let (_, t) = rectified_camera(&self.path, &format!("P{camera}"), &self.p[camera], 1, 1)?;
        let tr = isometry_from_3x4(&self.path, "Tr", &self.tr)?;
        finite_transform(
            &self.path,
            &format!("camera_from_lidar of camera {camera}"),
            Translation3::from(t) * tr,
        )
    }
}

/// Reads a KITTI odometry pose file: one row-major 3x4 `world_from_camera` per line.
pub fn load_poses(path: &Path) -> Result<Vec<Isometry3<f64>>> {
    let text = std::fs::read_to_string(path).map_err(|e| DataError::io(path, e))?;
    parse_poses(path, &text)
}

/// Parses the text of a KITTI odometry pose file; `path` only names the file in errors.
pub fn parse_poses(path: &Path, text: &str) -> Result<Vec<Isometry3<f64>>> {
    let mut poses = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let v = parse_numbers(path, i + 1, line)?;
        if v.len() != 12 {
            return Err(DataError::parse(
                path,
                i + 1,
                format!("{} values, a pose has 12", v.len()),
            ));
        }
        let m = Matrix3x4::from_row_slice(&v);
        poses.push(isometry_from_3x4(
            path,
            &format!("pose on line {}", i + 1),
            &m,
        )?);
    }
    Ok(poses)
}

/// Formats a pose as a KITTI odometry pose line (row-major 3x4).
pub fn format_pose(pose: &Isometry3<f64>) -> String {
    let m = pose.to_homogeneous();
    let mut out = Vec::with_capacity(12);
    for r in 0..3 {
        for c in 0..4 {
            out.push(format!("{:.9e}", m[(r, c)]));
        }
    }
    out.join(" ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_key_and_bad_number_are_named() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("calib_cam_to_cam.txt"),
            "R_rect_00: 1 0 0 0 1 0 0 0 1\n",
        )
        .unwrap();
        std::fs::write(
            dir.path().join("calib_velo_to_cam.txt"),
            "R: 1 0 0 0 1 0 0 0 1\nT: 0 0 0\n",
        )
        .unwrap();
        let e = KittiRawCalibration::load(dir.path())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("calib_cam_to_cam.txt") && e.contains("`P_rect_00`"),
            "{e}"
        );

        let path = dir.path().join("calib.txt");
        std::fs::write(
            &path,
            "P0: 1 0 0 0 0 1 0 0 0 0 1 0\nP1: 1 0 0 0 0 1 0 0 0 0 1 zero\n",
        )
        .unwrap();
        let e = KittiOdometryCalibration::load(&path)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("calib.txt: line 2") && e.contains("`zero`"),
            "{e}"
        );
    }

    #[test]
    fn non_rotation_is_rejected() {
        let r = Matrix3::new(2.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0);
        let e = isometry_from_rt(Path::new("x.txt"), "R", &r, &Vector3::zeros()).unwrap_err();
        assert!(e.to_string().contains("not a rotation"));
    }

    #[test]
    fn pose_file_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("00.txt");
        let pose = Isometry3::new(
            Vector3::new(1.0, -2.0, 30.5),
            Vector3::new(0.01, 0.2, -0.03),
        );
        std::fs::write(
            &path,
            format!(
                "{}\n{}\n",
                format_pose(&Isometry3::identity()),
                format_pose(&pose)
            ),
        )
        .unwrap();
        let poses = load_poses(&path).unwrap();
        assert_eq!(poses.len(), 2);
        assert!(
            (poses[1].to_homogeneous() - pose.to_homogeneous())
                .abs()
                .max()
                < 1e-8
        );
        std::fs::write(&path, "1 0 0 0 0 1 0 0 0 0 1\n").unwrap();
        assert!(load_poses(&path)
            .unwrap_err()
            .to_string()
            .contains("line 1: 11 values"));
    }
}
