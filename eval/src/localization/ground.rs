//! The road under a vehicle's camera: a camera bolted to a car keeps its height above the road
//! and its tilt against it, so a map's ground plane fixes three of a prior's six degrees of
//! freedom (height, pitch and roll) before any image is looked at.
//!
//! The mount (the camera's height above the ground plane and the plane's normal in camera
//! coordinates) is measured on the own scans of the frames a run trained on; a prior is then
//! levelled: the map's ground plane is fitted in front of the prior camera and the prior is
//! rotated (about a horizontal axis, so its heading stays) and moved (along the normal, so its
//! position on the road stays) until the plane sits where the mount says. Measured on the three
//! KITTI drives (docs/results.md, "The ground step"), the mount varies by about 1 cm and a few
//! tenths of a degree from frame to frame, so levelling leaves the search the lateral and
//! forward position and the heading.

use nalgebra::{Isometry3, Matrix3, Point3, Translation3, Unit, UnitQuaternion, Vector3};

use commonrep_data::pointcloud::point_xyz;
use commonrep_data::sampler::SplitMix64;
use commonrep_data::{PointCloud, Sequence};

use crate::report::median;
use crate::Result;

/// A box in front of a camera (x right, y down, z forward), where the road under the lane
/// ahead is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundRegion {
    /// Distance ahead along the optical axis, metres: nearer the road leaves the view of a
    /// bonnet-level LiDAR, farther the scan lines thin out.
    pub ahead_m: [f64; 2],
    /// Lateral half-width, metres.
    pub half_width_m: f64,
    /// Depth below the camera (along y), metres.
    pub below_m: [f64; 2],
}

/// Where the mount is measured, in the true camera frame of a training frame: one lane's width
/// ahead, so that the road's camber beyond the lane does not tilt the fit.
pub const LANE_REGION: GroundRegion = GroundRegion {
    ahead_m: [4.0, 14.0],
    half_width_m: 1.5,
    below_m: [0.5, 3.5],
};

/// Where a prior's first fit looks: the prior may be off by metres and degrees, so wider and
/// from above the camera's height to far below it.
pub const PRIOR_REGION: GroundRegion = GroundRegion {
    ahead_m: [4.0, 14.0],
    half_width_m: 3.0,
    below_m: [-1.5, 5.0],
};

/// Plane candidates drawn by RANSAC.
pub const RANSAC_ROUNDS: usize = 200;
/// A point within this distance of a plane supports it, metres (a scan's range noise is about
/// 2 cm).
pub const INLIER_M: f64 = 0.05;
/// A ground plane's normal lies within this angle of the camera's up (-y), degrees: walls and
/// car sides are never the ground.
pub const MAX_TILT_DEG: f64 = 25.0;
/// Fewer supporting points than this give no plane.
pub const MIN_INLIERS: usize = 100;
/// Frames per training source the mount is measured on, at most (spread evenly).
pub const MOUNT_FRAMES_PER_SOURCE: usize = 40;

/// A plane in a camera's frame: its points `p` satisfy `normal . p = -height_m`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundPlane {
    /// Unit normal pointing from the ground towards the camera (about -y).
    pub normal: Unit<Vector3<f64>>,
    /// The camera's distance above the plane, metres.
    pub height_m: f64,
    /// Points supporting the plane.
    pub inliers: usize,
}

impl GroundPlane {
    /// The plane's lean towards the optical axis (positive: the ground rises ahead as the
    /// camera sees it, i.e. the camera pitches down), degrees.
    pub fn pitch_deg(&self) -> f64 {
        (-self.normal.z).atan2(-self.normal.y).to_degrees()
    }

    /// The plane's lean sideways (positive: the ground rises to the camera's right), degrees.
    pub fn roll_deg(&self) -> f64 {
        (-self.normal.x).atan2(-self.normal.y).to_degrees()
    }
}

/// The camera's mount on the road: the ground plane as the camera sees it, the median of the
/// frames it was measured on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundMount {
    /// The plane (its `inliers`: the frames measured).
    pub plane: GroundPlane,
    /// Frames tried.
    pub frames_tried: usize,
}

/// The ground plane among `points` (camera frame) inside `region`: RANSAC over plane
/// candidates within [`MAX_TILT_DEG`] of up, refined by least squares on the inliers; `None`
/// with fewer than [`MIN_INLIERS`] supporting points.
pub fn fit_ground(
    points: impl Iterator<Item = Point3<f64>>,
    region: &GroundRegion,
    rng: &mut SplitMix64,
) -> Option<GroundPlane> {
    let inside: Vec<Point3<f64>> = points
        .filter(|p| {
            p.z >= region.ahead_m[0]
                && p.z <= region.ahead_m[1]
                && p.x.abs() <= region.half_width_m
                && p.y >= region.below_m[0]
                && p.y <= region.below_m[1]
        })
        .collect();
    if inside.len() < MIN_INLIERS {
        return None;
    }
    let up = Vector3::new(0.0, -1.0, 0.0);
    let min_cos = MAX_TILT_DEG.to_radians().cos();
    let support = |n: &Vector3<f64>, offset: f64| {
        inside
            .iter()
            .filter(|p| (n.dot(&p.coords) - offset).abs() < INLIER_M)
            .count()
    };
    let mut best: Option<(usize, Vector3<f64>, f64)> = None;
    for _ in 0..RANSAC_ROUNDS {
        let a = inside[rng.below(inside.len())];
        let b = inside[rng.below(inside.len())];
        let c = inside[rng.below(inside.len())];
        let Some(n) = (b - a).cross(&(c - a)).try_normalize(1e-9) else {
            continue;
        };
        let n = if n.dot(&up) < 0.0 { -n } else { n };
        if n.dot(&up) < min_cos {
            continue;
        }
        let offset = n.dot(&a.coords);
        let count = support(&n, offset);
        if best.as_ref().is_none_or(|(c, _, _)| count > *c) {
            best = Some((count, n, offset));
        }
    }
    let (_, mut n, mut offset) = best?;
    // Two rounds of least squares: the RANSAC plane's inliers, then the refined plane's.
    let mut count = 0;
    for _ in 0..2 {
        let inliers: Vec<&Point3<f64>> = inside
            .iter()
            .filter(|p| (n.dot(&p.coords) - offset).abs() < INLIER_M)
            .collect();
        count = inliers.len();
        if count < MIN_INLIERS {
            return None;
        }
        let centre = inliers.iter().map(|p| p.coords).sum::<Vector3<f64>>() / count as f64;
        let scatter = inliers.iter().fold(Matrix3::zeros(), |m, p| {
            let d = p.coords - centre;
            m + d * d.transpose()
        });
        let eigen = scatter.symmetric_eigen();
        let smallest = eigen.eigenvalues.imin();
        let refined = eigen.eigenvectors.column(smallest).into_owned();
        n = if refined.dot(&up) < 0.0 {
            -refined
        } else {
            refined
        };
        if n.dot(&up) < min_cos {
            return None;
        }
        offset = n.dot(&centre);
    }
    Some(GroundPlane {
        normal: Unit::new_normalize(n),
        height_m: -offset,
        inliers: count,
    })
}

/// The mount from the planes fitted in frames' own camera frames: the median height and the
/// median normal (per component, renormalised); `None` without a plane.
pub fn mount_from_planes(planes: &[GroundPlane], frames_tried: usize) -> Option<GroundMount> {
    let component = |i: usize| median(planes.iter().map(|p| p.normal[i]).collect());
    let normal = Vector3::new(component(0)?, component(1)?, component(2)?);
    Some(GroundMount {
        plane: GroundPlane {
            normal: Unit::try_new(normal, 1e-9)?,
            height_m: median(planes.iter().map(|p| p.height_m).collect())?,
            inliers: planes.len(),
        },
        frames_tried,
    })
}

/// The pose change that moves a camera which sees the ground as `seen` to one that sees it as
/// the `mount` does: the shortest rotation between the normals (its axis is horizontal, so the
/// heading stays) and a move along the normal (so the position on the road stays).
pub fn levelling(seen: &GroundPlane, mount: &GroundPlane) -> Isometry3<f64> {
    let rotation = UnitQuaternion::rotation_between_axis(&seen.normal, &mount.normal)
        .unwrap_or_else(UnitQuaternion::identity);
    let shift = mount.normal.into_inner() * (seen.height_m - mount.height_m);
    Isometry3::from_parts(Translation3::from(shift), rotation)
}

/// A prior levelled onto the map's ground.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Levelled {
    /// The levelled `camera_from_map`.
    pub camera_from_map: Isometry3<f64>,
    /// The plane of the last fit, in the prior camera's frame of that fit.
    pub plane: GroundPlane,
}

/// Levels `camera_from_map` onto the ground of `map` (points in the map frame): a first fit in
/// the wide [`PRIOR_REGION`], then a second in [`LANE_REGION`] of the once-levelled camera;
/// `None` when either finds no plane (the prior then stays as it is).
pub fn level(
    camera_from_map: &Isometry3<f64>,
    map: &PointCloud,
    mount: &GroundMount,
    rng: &mut SplitMix64,
) -> Option<Levelled> {
    let mut current = *camera_from_map;
    let mut plane = None;
    for region in [&PRIOR_REGION, &LANE_REGION] {
        let seen = fit_ground(
            map.points.iter().map(|p| current * point_xyz(p)),
            region,
            rng,
        )?;
        current = levelling(&seen, &mount.plane) * current;
        plane = Some(seen);
    }
    Some(Levelled {
        camera_from_map: current,
        plane: plane?,
    })
}

/// The ground planes of `frames` of `seq`, each fitted in [`LANE_REGION`] of the frame's own
/// scans carried into its camera frame (frames without a plane are left out).
pub fn frame_planes(
    seq: &Sequence,
    frames: &[usize],
    rng: &mut SplitMix64,
) -> Result<Vec<GroundPlane>> {
    let mut planes = Vec::with_capacity(frames.len());
    for &j in frames {
        let clouds = seq.load_clouds(j)?;
        let points = clouds.iter().zip(&seq.lidars).flat_map(|(cloud, lidar)| {
            cloud
                .points
                .iter()
                .map(move |p| lidar.camera_from_lidar * point_xyz(p))
        });
        if let Some(plane) = fit_ground(points, &LANE_REGION, rng) {
            planes.push(plane);
        }
    }
    Ok(planes)
}

/// [`MOUNT_FRAMES_PER_SOURCE`] frame indices spread evenly over `0..count` (all of them when
/// fewer).
pub fn spread_frames(count: usize) -> Vec<usize> {
    if count <= MOUNT_FRAMES_PER_SOURCE {
        return (0..count).collect();
    }
    (0..MOUNT_FRAMES_PER_SOURCE)
        .map(|i| i * count / MOUNT_FRAMES_PER_SOURCE)
        .collect()
}
