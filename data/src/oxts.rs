//! KITTI raw OXTS GPS/IMU records (`oxts/data/NNNNNNNNNN.txt`, 30 values a line, described in
//! `oxts/dataformat.txt`) and the poses the KITTI raw devkit derives from them
//! (`convertOxtsToPose.m`): a Mercator projection of latitude and longitude with the scale of
//! the first record's latitude, the altitude as height, and the IMU's roll, pitch and yaw; the
//! world frame is the first record's IMU frame.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::calib::{parse_numbers, KeyValueFile};
use crate::error::{DataError, Result};

/// Values per OXTS line (lat, lon, alt, roll, pitch, yaw, vn, ve, vf, vl, vu, ax, ..., velmode,
/// orimode).
pub const OXTS_VALUES: usize = 30;
/// The WGS84 equatorial radius the devkit's Mercator projection uses (m).
pub const EARTH_RADIUS: f64 = 6_378_137.0;
/// The calibration file that holds the IMU-to-Velodyne extrinsics, beside the others.
pub const IMU_TO_VELO_FILE: &str = "calib_imu_to_velo.txt";

/// One OXTS record: latitude and longitude in degrees, roll, pitch and yaw in radians, velocities
/// in m/s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OxtsRecord {
    /// Latitude, degrees.
    pub lat: f64,
    /// Longitude, degrees.
    pub lon: f64,
    /// Altitude, metres.
    pub alt: f64,
    /// Roll, radians (0 level, positive left side up).
    pub roll: f64,
    /// Pitch, radians (0 level, positive front down).
    pub pitch: f64,
    /// Heading, radians (0 east, positive anticlockwise).
    pub yaw: f64,
    /// Forward velocity, parallel to the earth's surface.
    pub vf: f64,
    /// Leftward velocity, parallel to the earth's surface.
    pub vl: f64,
    /// Upward velocity.
    pub vu: f64,
}

impl OxtsRecord {
    /// Parses one line of 30 finite numbers (the file's path and line number name any error).
    pub fn parse(path: &Path, line: usize, text: &str) -> Result<Self> {
        let v = parse_numbers(path, line, text)?;
        if v.len() != OXTS_VALUES {
            return Err(DataError::parse(
                path,
                line,
                format!("{} values, an OXTS record has {OXTS_VALUES}", v.len()),
            ));
        }
        if !(-90.0..=90.0).contains(&v[0]) || !(-180.0..=180.0).contains(&v[1]) {
            return Err(DataError::parse(
                path,
                line,
                format!("latitude {} / longitude {} out of range", v[0], v[1]),
            ));
        }
        Ok(OxtsRecord {
            lat: v[0],
            lon: v[1],
            alt: v[2],
            roll: v[3],
            pitch: v[4],
            yaw: v[5],
            vf: v[8],
            vl: v[9],
            vu: v[10],
        })
    }

    /// Reads a one-record file (a KITTI raw `oxts/data/*.txt`).
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| DataError::io(path, e))?;
        Self::parse_file(path, &text)
    }

    /// Parses the text of a one-record file; `path` only names the file in errors.
    pub fn parse_file(path: &Path, text: &str) -> Result<Self> {
        let mut lines = text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty());
        let (i, line) = lines
            .next()
            .ok_or_else(|| DataError::invalid(path, "empty OXTS file, expected one record"))?;
        if let Some((j, _)) = lines.next() {
            return Err(DataError::parse(
                path,
                j + 1,
                "more than one OXTS record in the file",
            ));
        }
        Self::parse(path, i + 1, line)
    }

    /// The IMU's orientation in the local east-north-up frame: `Rz(yaw) Ry(pitch) Rx(roll)`.
    pub fn rotation(&self) -> Rotation3<f64> {
        Rotation3::from_axis_angle(&Vector3::z_axis(), self.yaw)
            * Rotation3::from_axis_angle(&Vector3::y_axis(), self.pitch)
            * Rotation3::from_axis_angle(&Vector3::x_axis(), self.roll)
    }

    /// The speed over ground the record states (m/s).
    pub fn speed(&self) -> f64 {
        (self.vf * self.vf + self.vl * self.vl + self.vu * self.vu).sqrt()
    }
}

/// The devkit's Mercator scale for the first record's latitude.
pub fn mercator_scale(lat_deg: f64) -> f64 {
    lat_deg.to_radians().cos()
}

/// The devkit's `latlonToMercator`: metres east and north.
pub fn mercator(lat_deg: f64, lon_deg: f64, scale: f64) -> (f64, f64) {
    let x = scale * lon_deg.to_radians() * EARTH_RADIUS;
    let y = scale * EARTH_RADIUS * ((90.0 + lat_deg).to_radians() / 2.0).tan().ln();
    (x, y)
}

/// `world_from_imu` of every record, the world being the first record's IMU frame.
pub fn world_from_imu(records: &[OxtsRecord]) -> Vec<Isometry3<f64>> {
    let Some(first) = records.first() else {
        return Vec::new();
    };
    let scale = mercator_scale(first.lat);
    let enu_from_imu = |r: &OxtsRecord| {
        let (x, y) = mercator(r.lat, r.lon, scale);
        Isometry3::from_parts(
            Translation3::new(x, y, r.alt),
            UnitQuaternion::from_rotation_matrix(&r.rotation()),
        )
    };
    let imu0_from_enu = enu_from_imu(first).inverse();
    records
        .iter()
        .map(|r| imu0_from_enu * enu_from_imu(r))
        .collect()
}

/// `velo_from_imu` from `calib_imu_to_velo.txt` (`R`, `T`: a point in IMU coordinates to
/// Velodyne coordinates).
pub fn load_velo_from_imu(path: &Path) -> Result<Isometry3<f64>> {
    velo_from_imu(&KeyValueFile::load(path)?)
}

/// `velo_from_imu` from a parsed `calib_imu_to_velo.txt`.
pub fn velo_from_imu(file: &KeyValueFile) -> Result<Isometry3<f64>> {
    let r: Matrix3<f64> = file.matrix3("R")?;
    crate::calib::isometry_from_rt(file.path(), "R", &r, &file.vector3("T")?)
}

/// The OXTS records of a KITTI raw drive, one per frame, matched to the frames by file stem.
#[derive(Debug, Clone)]
pub struct OxtsTrack {
    /// The drive's `oxts/data` folder.
    pub dir: PathBuf,
    /// One record per frame, in frame order.
    pub records: Vec<OxtsRecord>,
    /// Seconds of the day from `oxts/timestamps.txt`, when present.
    pub timestamps: Option<Vec<f64>>,
}

impl OxtsTrack {
    /// The records `oxts/data/<stem>.txt` of every frame stem (image file names without
    /// extension), in that order; each must exist. `None` when the drive has no `oxts/data`.
    pub fn load(drive: &Path, stems: &[String]) -> Result<Option<Self>> {
        let dir = drive.join("oxts").join("data");
        if !dir.is_dir() {
            return Ok(None);
        }
        let files = crate::dataset::sorted_files(&dir, "txt")?;
        if files.len() != stems.len() {
            return Err(DataError::invalid(
                &dir,
                format!(
                    "{} OXTS records, but the drive has {} frames",
                    files.len(),
                    stems.len()
                ),
            ));
        }
        let records = stems
            .iter()
            .map(|stem| {
                let path = dir.join(format!("{stem}.txt"));
                if !path.is_file() {
                    return Err(DataError::invalid(
                        &path,
                        format!("missing OXTS record for frame {stem}"),
                    ));
                }
                OxtsRecord::load(&path)
            })
            .collect::<Result<Vec<_>>>()?;
        let ts_path = drive.join("oxts").join("timestamps.txt");
        let timestamps = if ts_path.is_file() {
            let ts = crate::dataset::load_kitti_timestamps(&ts_path)?;
            crate::dataset::check_count(&ts_path, "timestamps", ts.len(), stems.len())?;
            Some(ts)
        } else {
            None
        };
        Ok(Some(OxtsTrack {
            dir,
            records,
            timestamps,
        }))
    }

    /// `world_from_camera` of every frame for a camera with `camera_from_velo`, given the
    /// drive's `velo_from_imu`; the world is the first record's IMU frame (as the devkit's).
    pub fn world_from_camera(
        &self,
        velo_from_imu: &Isometry3<f64>,
        camera_from_velo: &Isometry3<f64>,
    ) -> Vec<Isometry3<f64>> {
        let imu_from_camera = velo_from_imu.inverse() * camera_from_velo.inverse();
        world_from_imu(&self.records)
            .into_iter()
            .map(|w| w * imu_from_camera)
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(lat: f64, lon: f64, alt: f64, yaw: f64) -> OxtsRecord {
        OxtsRecord {
            lat,
            lon,
            alt,
            roll: 0.0,
            pitch: 0.0,
            yaw,
            vf: 0.0,
            vl: 0.0,
            vu: 0.0,
        }
    }

    #[test]
    fn first_pose_is_identity_and_motion_is_metric() {
        // One arc second of latitude north: R pi / 648000 = 30.92 m on the devkit's sphere.
        let a = record(49.0, 8.4, 100.0, 0.0);
        let b = record(49.0 + 1.0 / 3600.0, 8.4, 101.0, 0.0);
        let poses = world_from_imu(&[a, b]);
        assert!(poses[0].translation.vector.norm() < 1e-9);
        let t = poses[1].translation.vector;
        // Facing east (yaw 0): north is the IMU's +y (left), up its +z.
        assert!(t.x.abs() < 1e-6, "{t}");
        assert!((t.y - 30.92).abs() < 0.01, "{t}");
        assert!((t.z - 1.0).abs() < 1e-9, "{t}");
    }

    #[test]
    fn yaw_turns_the_world_axes() {
        // Facing north (yaw 90 degrees), a step north is the first IMU's forward (+x).
        let yaw = std::f64::consts::FRAC_PI_2;
        let a = record(49.0, 8.4, 0.0, yaw);
        let b = record(49.0 + 1.0 / 3600.0, 8.4, 0.0, yaw);
        let t = world_from_imu(&[a, b])[1].translation.vector;
        assert!((t.x - 30.92).abs() < 0.01 && t.y.abs() < 1e-6, "{t}");
    }

    #[test]
    fn bad_records_are_named() {
        let p = Path::new("oxts/data/0000000003.txt");
        let e = OxtsRecord::parse(p, 1, "1 2 3").unwrap_err().to_string();
        assert!(e.contains("0000000003.txt: line 1: 3 values"), "{e}");
        let mut line = vec!["0"; 30];
        line[4] = "nan";
        let e = OxtsRecord::parse(p, 1, &line.join(" "))
            .unwrap_err()
            .to_string();
        assert!(e.contains("`nan`"), "{e}");
        line[4] = "0";
        line[0] = "123";
        let e = OxtsRecord::parse(p, 1, &line.join(" "))
            .unwrap_err()
            .to_string();
        assert!(e.contains("latitude 123"), "{e}");
    }
}
