//! LiDAR-to-camera projection: points through `camera_from_lidar` and a camera model into a depth
//! map (z-buffer, nearest wins) and an index map (which 3-D point filled each pixel).
//!
//! Depth is the camera-frame `z` (KITTI depth-completion convention). The pinhole path is the hot
//! loop of training-data preparation and localisation, so it folds K and the transform into one
//! 3x4 matrix in `f32`; the fisheye path goes through the general camera model.

use nalgebra::{Isometry3, Matrix3x4, Point3};

use crate::camera::{Camera, Rejection};
use crate::error::{DataError, Result};
use crate::pointcloud::PointCloud;
use crate::raster::DepthMap;

/// Default depth limits of docs/architecture.md, "Conventions".
pub const DEFAULT_MIN_DEPTH: f32 = 1.0;
/// Default farthest accepted camera-frame depth, metres.
pub const DEFAULT_MAX_DEPTH: f32 = 80.0;

/// The index-map value of a pixel no point filled.
pub const NO_POINT: u32 = u32::MAX;

/// Accepted camera-frame depths, `min_depth <= z <= max_depth`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthRange {
    /// Nearest accepted depth, metres.
    pub min_depth: f32,
    /// Farthest accepted depth, metres.
    pub max_depth: f32,
}

impl Default for DepthRange {
    fn default() -> Self {
        DepthRange {
            min_depth: DEFAULT_MIN_DEPTH,
            max_depth: DEFAULT_MAX_DEPTH,
        }
    }
}

impl DepthRange {
    /// A range after checking `0 < min_depth < max_depth`, with `max_depth` finite (metres).
    pub fn new(min_depth: f32, max_depth: f32) -> Result<Self> {
        if !(min_depth > 0.0 && max_depth > min_depth && max_depth.is_finite()) {
            return Err(DataError::DepthRange {
                min_depth,
                max_depth,
            });
        }
        Ok(DepthRange {
            min_depth,
            max_depth,
        })
    }

    fn check(&self, z: f64) -> Result<(), Rejection> {
        if z <= 0.0 {
            Err(Rejection::BehindCamera)
        } else if z < self.min_depth as f64 {
            Err(Rejection::TooNear)
        } else if z > self.max_depth as f64 {
            Err(Rejection::TooFar)
        } else {
            Ok(())
        }
    }
}

/// One LiDAR's scan and its extrinsics.
#[derive(Debug, Clone, Copy)]
pub struct LidarScan<'a> {
    /// The scan, in LiDAR coordinates.
    pub cloud: &'a PointCloud,
    /// Maps this LiDAR's points into the camera frame.
    pub camera_from_lidar: Isometry3<f64>,
}

/// What happened to the points of a projection.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ProjectionStats {
    /// Points that won their pixel.
    pub filled: usize,
    /// Points that landed on a pixel a nearer point holds.
    pub occluded: usize,
    /// Points rejected as [`Rejection::BehindCamera`].
    pub behind_camera: usize,
    /// Points rejected as [`Rejection::TooNear`].
    pub too_near: usize,
    /// Points rejected as [`Rejection::TooFar`].
    pub too_far: usize,
    /// Points rejected as [`Rejection::OutsideImage`].
    pub outside_image: usize,
    /// Points rejected as [`Rejection::NotInvertible`].
    pub not_invertible: usize,
}

impl ProjectionStats {
    fn reject(&mut self, why: Rejection) {
        match why {
            Rejection::BehindCamera => self.behind_camera += 1,
            Rejection::TooNear => self.too_near += 1,
            Rejection::TooFar => self.too_far += 1,
            Rejection::OutsideImage => self.outside_image += 1,
            Rejection::NotInvertible => self.not_invertible += 1,
        }
    }
}

/// Which point of which LiDAR filled a pixel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PointRef {
    /// Index of the scan (LiDAR) in the projected slice.
    pub lidar: usize,
    /// Index of the point within that scan's cloud.
    pub point: usize,
}

/// A depth map with its index map. Index values number the points of all scans in order (scan
/// 0's points first); `point_ref` turns one back into (scan, point).
#[derive(Debug, Clone)]
pub struct Projection {
    /// Camera-frame depth z of the winning point per pixel, metres; 0 where none.
    pub depth: DepthMap,
    /// Row-major, per pixel: the global index of the winning point, [`NO_POINT`] where none.
    pub index: Vec<u32>,
    /// First global index of each scan.
    pub scan_offsets: Vec<u32>,
    /// What happened to every projected point.
    pub stats: ProjectionStats,
}

impl Projection {
    /// The point that filled pixel (x, y), if any.
    pub fn point_at(&self, x: u32, y: u32) -> Option<PointRef> {
        let g = self.index[y as usize * self.depth.width as usize + x as usize];
        if g == NO_POINT {
            return None;
        }
        let lidar = self.scan_offsets.partition_point(|&o| o <= g) - 1;
        Some(PointRef {
            lidar,
            point: (g - self.scan_offsets[lidar]) as usize,
        })
    }
}

/// Projects one point: the pixel it fills and its depth, or why it does not.
pub fn project_point(
    camera: &Camera,
    camera_from_lidar: &Isometry3<f64>,
    point: &Point3<f64>,
    range: &DepthRange,
) -> Result<((u32, u32), f32), Rejection> {
    let p = camera_from_lidar * point;
    range.check(p.z)?;
    let uv = camera.project(&p)?;
    let pixel = camera.pixel(&uv)?;
    Ok((pixel, p.z as f32))
}

/// Projects several scans into one depth map and index map of `camera`'s size.
pub fn project_scans(
    camera: &Camera,
    scans: &[LidarScan],
    range: &DepthRange,
) -> Result<Projection> {
    let total: usize = scans.iter().map(|s| s.cloud.len()).sum();
    if total >= NO_POINT as usize {
        return Err(DataError::TooManyPoints { points: total });
    }
    let (w, h) = (camera.width(), camera.height());
    let pixels = w as usize * h as usize;
    let mut zb = ZBuffer {
        depth: vec![f32::INFINITY; pixels],
        index: vec![NO_POINT; pixels],
        stats: ProjectionStats::default(),
    };
    let mut scan_offsets = Vec::with_capacity(scans.len());
    let mut offset = 0u32;
    for scan in scans {
        scan_offsets.push(offset);
        match camera {
            Camera::Pinhole(_) => project_pinhole(camera, scan, range, offset, &mut zb),
            Camera::Fisheye(_) => project_general(camera, scan, range, offset, &mut zb),
        }
        offset += scan.cloud.len() as u32;
    }
    // One pass over the pixels: empty ones become 0 and filled ones are counted.
    let ZBuffer {
        depth: mut zbuf,
        index,
        mut stats,
    } = zb;
    let mut filled = 0;
    for z in &mut zbuf {
        let empty = *z == f32::INFINITY;
        filled += usize::from(!empty);
        *z = if empty { 0.0 } else { *z };
    }
    stats.filled = filled;
    stats.occluded = total
        - stats.filled
        - stats.behind_camera
        - stats.too_near
        - stats.too_far
        - stats.outside_image
        - stats.not_invertible;
    Ok(Projection {
        depth: DepthMap {
            width: w,
            height: h,
            data: zbuf,
        },
        index,
        scan_offsets,
        stats,
    })
}

/// The buffers being filled: nearest depth and its point per pixel, and the rejection counts.
struct ZBuffer {
    depth: Vec<f32>,
    index: Vec<u32>,
    stats: ProjectionStats,
}

impl ZBuffer {
    /// Keeps the point if it is nearer than what the pixel holds (the first of equals stays).
    #[inline]
    fn offer(&mut self, pixel: usize, z: f32, point: u32) {
        if z < self.depth[pixel] {
            self.depth[pixel] = z;
            self.index[pixel] = point;
        }
    }
}

/// The pinhole hot loop: `K [R | t]` as one `f32` 3x4 matrix, so a point costs 9 multiply-adds,
/// one division and a compare. The depth (camera z) is the third row, as K's is `[0 0 1]`.
fn project_pinhole(
    camera: &Camera,
    scan: &LidarScan,
    range: &DepthRange,
    offset: u32,
    zb: &mut ZBuffer,
) {
    let k = camera.intrinsics();
    let rt = scan.camera_from_lidar.to_homogeneous();
    let m: Matrix3x4<f64> = k.k_matrix() * rt.fixed_view::<3, 4>(0, 0);
    let m: [[f32; 4]; 3] = std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)] as f32));
    let (w, h) = (k.width as usize, k.height as usize);
    // A coordinate rounds into the image exactly when it lies in [-0.5, size - 0.5).
    let (umax, vmax) = (w as f32 - 0.5, h as f32 - 0.5);
    let (zmin, zmax) = (range.min_depth, range.max_depth);
    for (i, p) in scan.cloud.points.iter().enumerate() {
        let z = m[2][0] * p[0] + m[2][1] * p[1] + m[2][2] * p[2] + m[2][3];
        if !(z >= zmin && z <= zmax) {
            zb.stats.reject(if z <= 0.0 {
                Rejection::BehindCamera
            } else if z < zmin {
                Rejection::TooNear
            } else {
                Rejection::TooFar
            });
            continue;
        }
        let inv = 1.0 / z;
        let u = (m[0][0] * p[0] + m[0][1] * p[1] + m[0][2] * p[2] + m[0][3]) * inv;
        let v = (m[1][0] * p[0] + m[1][1] * p[1] + m[1][2] * p[2] + m[1][3]) * inv;
        if !(u >= -0.5 && u < umax && v >= -0.5 && v < vmax) {
            zb.stats.outside_image += 1;
            continue;
        }
        // u + 0.5 >= 0, so truncation is floor, and floor(u + 0.5) is round(u).
        let pixel = (v + 0.5) as usize * w + (u + 0.5) as usize;
        zb.offer(pixel, z, offset + i as u32);
    }
}

/// Any camera model, in `f64`, point by point through `project_point`.
fn project_general(
    camera: &Camera,
    scan: &LidarScan,
    range: &DepthRange,
    offset: u32,
    zb: &mut ZBuffer,
) {
    let w = camera.width() as usize;
    for (i, p) in scan.cloud.points.iter().enumerate() {
        let point = crate::pointcloud::point_xyz(p);
        match project_point(camera, &scan.camera_from_lidar, &point, range) {
            Ok(((u, v), z)) => zb.offer(v as usize * w + u as usize, z, offset + i as u32),
            Err(why) => zb.stats.reject(why),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{Fisheye, Pinhole};
    use nalgebra::{Translation3, UnitQuaternion};

    fn camera() -> Camera {
        // 10x8 image, f = 10, principal point at the centre pixel (4.5 would be between pixels).
        Camera::Pinhole(Pinhole::new(10.0, 10.0, 4.0, 3.0, 10, 8))
    }

    fn cloud(points: &[[f32; 3]]) -> PointCloud {
        PointCloud {
            points: points.iter().map(|p| [p[0], p[1], p[2], 0.0]).collect(),
        }
    }

    /// LiDAR x forward, y left, z up; camera x right, y down, z forward.
    fn camera_from_lidar() -> Isometry3<f64> {
        let r = nalgebra::Matrix3::new(0.0, -1.0, 0.0, 0.0, 0.0, -1.0, 1.0, 0.0, 0.0);
        Isometry3::from_parts(Translation3::identity(), UnitQuaternion::from_matrix(&r))
    }

    #[test]
    fn hand_computed_pixels_rejections_and_zbuffer() {
        let points = [
            [10.0, 0.0, 0.0],  // straight ahead: principal point (4, 3), depth 10
            [10.0, -2.0, 1.0], // 2 m right, 1 m up at 10 m: (4 + 2, 3 - 1) = (6, 2)
            [-5.0, 0.0, 0.0],  // behind
            [0.5, 0.0, 0.0],   // in front but nearer than 1 m
            [90.0, 0.0, 0.0],  // beyond 80 m
            [10.0, 10.0, 0.0], // 10 m left at 10 m: u = 4 - 10, outside
            [5.0, 0.0, 0.0],   // same pixel as the first, nearer: wins
            [20.0, 0.0, 0.0],  // same pixel, farther: loses
        ];
        let c = cloud(&points);
        let scan = LidarScan {
            cloud: &c,
            camera_from_lidar: camera_from_lidar(),
        };
        let proj = project_scans(&camera(), &[scan], &DepthRange::default()).unwrap();
        assert_eq!(proj.depth.get(4, 3), 5.0);
        assert_eq!(proj.point_at(4, 3), Some(PointRef { lidar: 0, point: 6 }));
        assert_eq!(proj.depth.get(6, 2), 10.0);
        assert_eq!(proj.point_at(6, 2), Some(PointRef { lidar: 0, point: 1 }));
        assert_eq!(proj.depth.count_nonzero(), 2);
        assert_eq!(proj.point_at(0, 0), None);
        let s = proj.stats;
        assert_eq!(
            (
                s.filled,
                s.occluded,
                s.behind_camera,
                s.too_near,
                s.too_far,
                s.outside_image
            ),
            (2, 2, 1, 1, 1, 1)
        );
        // The single-point API gives the same answers and the reasons.
        let cam = camera();
        let r = DepthRange::default();
        let one = |p: [f64; 3]| project_point(&cam, &camera_from_lidar(), &Point3::from(p), &r);
        assert_eq!(one([10.0, -2.0, 1.0]), Ok(((6, 2), 10.0)));
        assert_eq!(one([-5.0, 0.0, 0.0]), Err(Rejection::BehindCamera));
        assert_eq!(one([0.5, 0.0, 0.0]), Err(Rejection::TooNear));
        assert_eq!(one([90.0, 0.0, 0.0]), Err(Rejection::TooFar));
        assert_eq!(one([10.0, 10.0, 0.0]), Err(Rejection::OutsideImage));
    }

    #[test]
    fn several_lidars_merge_and_index() {
        let a = cloud(&[[10.0, 0.0, 0.0]]);
        let b = cloud(&[[30.0, 0.0, 0.0], [9.0, 0.0, 0.0]]);
        // Scan b comes from a LiDAR mounted 1 m further back: its points are 1 m deeper.
        let back = Isometry3::from_parts(Translation3::new(0.0, 0.0, -1.0), Default::default())
            * camera_from_lidar();
        let scans = [
            LidarScan {
                cloud: &a,
                camera_from_lidar: camera_from_lidar(),
            },
            LidarScan {
                cloud: &b,
                camera_from_lidar: back,
            },
        ];
        let proj = project_scans(&camera(), &scans, &DepthRange::default()).unwrap();
        assert_eq!(proj.depth.get(4, 3), 8.0);
        assert_eq!(proj.point_at(4, 3), Some(PointRef { lidar: 1, point: 1 }));
        assert_eq!(proj.scan_offsets, vec![0, 1]);
        assert_eq!(proj.stats.occluded, 2);
    }

    #[test]
    fn fisheye_path_agrees_with_pinhole_when_undistorted() {
        // With k = 0 a fisheye is the equidistant model: a point on the axis still lands on the
        // principal point, and the general path's depth equals the pinhole path's.
        let k = Pinhole::new(10.0, 10.0, 4.0, 3.0, 10, 8);
        let fish = Camera::Fisheye(Fisheye {
            intrinsics: k,
            k: [0.0; 4],
        });
        let c = cloud(&[[10.0, 0.0, 0.0], [12.0, 0.0, 0.0]]);
        let scan = LidarScan {
            cloud: &c,
            camera_from_lidar: camera_from_lidar(),
        };
        let proj = project_scans(&fish, &[scan], &DepthRange::default()).unwrap();
        assert_eq!(proj.depth.get(4, 3), 10.0);
        assert_eq!(proj.stats.occluded, 1);
    }

    #[test]
    fn bad_range_is_an_error() {
        assert!(DepthRange::new(0.0, 80.0).is_err());
        assert!(DepthRange::new(5.0, 2.0).is_err());
        assert!(DepthRange::new(1.0, 80.0).is_ok());
    }
}
