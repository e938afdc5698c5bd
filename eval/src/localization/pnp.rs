//! Camera localisation in a LiDAR map (docs/architecture.md, "Localisation metrics"): from a perturbed prior of
//! `camera_from_map`, render the map's depth at the prior, match the camera side against the
//! rendered side, lift the rendered side's keypoints to their 3-D map points through the
//! projection's index map, solve PnP with RANSAC and refine, and iterate by re-rendering at
//! the estimate.
//!
//! The map frame is the frame's first LiDAR: a single scan is used as it is, and in map mode the
//! neighbouring scans are moved into it with the ground-truth poses.

use image::GrayImage;
use nalgebra::{Isometry3, Point2, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use opencv::calib3d;
use opencv::core::{Mat, Point2f, Point3f, TermCriteria, Vector, CV_64F};
use opencv::prelude::*;

use commonrep_data::densify::densify_depth;
use commonrep_data::neighbours::{median_nearest_distance, VoxelGrid};
use commonrep_data::pointcloud::point_xyz;
use commonrep_data::preprocess::{canny_edges, encode_depth, CannyParams, DepthEncoding};
use commonrep_data::sampler::SplitMix64;
use commonrep_data::{project_scans, Camera, DepthRange, ImageF32, LidarScan, PointCloud};
use commonrep_data::{Projection, Sequence};

use crate::evaluation::pairs::nearest_filled;
use crate::localization::align::{
    band_pass, best_rotation, climbs, grid_positions, levels, lift_samples, Alignment, Freedom,
    GridSearch, Level, PriorReach, Sample,
};
use crate::localization::ground::{level, GroundMount};
use crate::matching::{detect_with, match_features, Detector, DetectorSettings, Features};
use crate::{EvalError, Result};
use commonrep_train::data::network_depth;

/// Fewer correspondences than this are a failure before PnP is tried (PnP's minimal set is 4;
/// RANSAC needs a margin to tell a pose from noise).
pub const MIN_CORRESPONDENCES: usize = 6;
/// PnP RANSAC inlier threshold, pixels at the network size (the matching's RANSAC threshold).
pub const PNP_REPROJECTION_PX: f32 = 3.0;
const PNP_RANSAC_ITERATIONS: i32 = 1000;
const PNP_CONFIDENCE: f64 = 0.999;
const REFINE_MAX_ITERATIONS: i32 = 50;
const REFINE_EPSILON: f64 = 1e-10;
/// A frame counts as localised within these (CMRNet's thresholds of interest).
pub const WITHIN_TRANSLATION_M: f64 = 0.5;
/// The rotation bound of a localised frame, degrees ([`PoseError::within`]).
pub const WITHIN_ROTATION_DEG: f64 = 2.0;
/// The ground-truth correspondence check samples the rendered depth every this many pixels.
const GROUND_TRUTH_STRIDE: u32 = 3;

/// How the correspondences between the camera image and the rendered map are found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Method {
    /// CR of the image against the CR of the rendered depth (the method).
    Cr,
    /// Grey image against the raw rendered depth, no learning.
    GreyVsDepth,
    /// Canny of the image against Canny of the rendered depth, no learning.
    EdgesVsDepthEdges,
    /// Every sampled rendered pixel lifted and projected with the true pose: what PnP and the
    /// geometry achieve with perfect matches (a check of the pipeline, not a method).
    GroundTruth,
}

impl Method {
    /// Every method, in report order.
    pub const ALL: [Method; 4] = [
        Method::Cr,
        Method::GreyVsDepth,
        Method::EdgesVsDepthEdges,
        Method::GroundTruth,
    ];

    /// The method's key in `report.json` and `frames.csv`.
    pub fn key(&self) -> &'static str {
        match self {
            Method::Cr => "cr",
            Method::GreyVsDepth => "grey_vs_depth",
            Method::EdgesVsDepthEdges => "edges_vs_depth_edges",
            Method::GroundTruth => "ground_truth_correspondences",
        }
    }

    /// A figure legend's name.
    pub fn short_label(&self) -> &'static str {
        match self {
            Method::Cr => "CR",
            Method::GreyVsDepth => "grey vs. depth",
            Method::EdgesVsDepthEdges => "Canny vs. depth edges",
            Method::GroundTruth => "ground-truth check",
        }
    }

    /// The method's label in the report tables.
    pub fn label(&self) -> &'static str {
        match self {
            Method::Cr => "image CR vs. rendered depth CR",
            Method::GreyVsDepth => "baseline: grey image vs. rendered raw depth",
            Method::EdgesVsDepthEdges => "baseline: Canny(image) vs. rendered depth edges",
            Method::GroundTruth => "check: ground-truth correspondences",
        }
    }
}

/// Translation and rotation error of a pose estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseError {
    /// Distance between the estimated and the true camera centre, metres.
    pub translation_m: f64,
    /// Angle of the rotation between the estimated and the true camera, degrees.
    pub rotation_deg: f64,
    /// The estimated camera centre in the true camera's axes (right, down, forward), metres:
    /// which way a translation error points.
    pub translation_camera_m: Vector3<f64>,
    /// The rotation from the true to the estimated camera as a rotation vector in the true
    /// camera's axes, degrees: about right (pitch), down (heading) and forward (roll).
    pub rotation_camera_deg: Vector3<f64>,
}

impl PoseError {
    /// Whether the error is under both [`WITHIN_TRANSLATION_M`] and [`WITHIN_ROTATION_DEG`].
    pub fn within(&self) -> bool {
        self.translation_m < WITHIN_TRANSLATION_M && self.rotation_deg < WITHIN_ROTATION_DEG
    }
}

/// The error of `camera_from_map_estimate` against the truth.
pub fn pose_error(
    camera_from_map_true: &Isometry3<f64>,
    camera_from_map_estimate: &Isometry3<f64>,
) -> PoseError {
    // true_camera_from_estimated_camera: its translation is the estimated centre seen from the
    // true camera.
    let e = camera_from_map_true * camera_from_map_estimate.inverse();
    PoseError {
        translation_m: e.translation.vector.norm(),
        rotation_deg: e.rotation.angle().to_degrees(),
        translation_camera_m: e.translation.vector,
        rotation_camera_deg: e.rotation.scaled_axis().map(f64::to_degrees),
    }
}

/// Draws a perturbation `true_camera_from_prior_camera`: a translation uniform in
/// `[-max_translation, max_translation]` m per camera axis and a rotation with roll, pitch and
/// yaw uniform in `[-max_rotation_deg, max_rotation_deg]` (docs/architecture.md, "Localisation metrics").
pub fn draw_perturbation(
    rng: &mut SplitMix64,
    max_translation: f64,
    max_rotation_deg: f64,
) -> Isometry3<f64> {
    let mut axis = |limit: f64| rng.uniform(-limit, limit);
    let t = Vector3::new(
        axis(max_translation),
        axis(max_translation),
        axis(max_translation),
    );
    let r = max_rotation_deg.to_radians();
    let (roll, pitch, yaw) = (axis(r), axis(r), axis(r));
    Isometry3::from_parts(
        Translation3::from(t),
        UnitQuaternion::from_euler_angles(roll, pitch, yaw),
    )
}

/// The prior `camera_from_map` of a perturbation drawn by [`draw_perturbation`].
pub fn perturbed_prior(
    camera_from_map_true: &Isometry3<f64>,
    true_camera_from_prior_camera: &Isometry3<f64>,
) -> Isometry3<f64> {
    true_camera_from_prior_camera.inverse() * camera_from_map_true
}

/// The 3-D map around one frame and the true pose of the frame's camera in it.
#[derive(Debug, Clone)]
pub struct LocalMap {
    /// Points in the map frame (the frame's first LiDAR).
    pub cloud: PointCloud,
    /// The true pose of the frame's camera: the first LiDAR's `camera_from_lidar`.
    pub camera_from_map: Isometry3<f64>,
    /// Scans merged into the map.
    pub scans: usize,
    /// How well the neighbouring scans agree with the frame's own (map mode): the median
    /// distance from their points to the nearest point of the own scan, within
    /// `MAP_AGREEMENT_RADIUS` (farther counts as the radius).
    pub agreement_m: Option<f64>,
}

/// Why a map without the frame's own scans needs neighbours: the refusal of `localize` and of
/// [`build_map`] alike.
pub const EMPTY_MAP_WHY: &str = "leaves an empty map: it needs a map radius of at least 1";

/// Search radius of the map agreement measure (m).
pub const MAP_AGREEMENT_RADIUS: f64 = 1.0;
/// Points of the neighbouring scans sampled for the agreement measure.
const MAP_AGREEMENT_SAMPLES: usize = 4000;

/// The map of frame `frame` of `seq`: its own scans (`radius` 0), or the scans of the frames
/// within `radius` of it moved into its map frame with the ground-truth poses; without the
/// frame's own scans when `own_scans` is false (a map made at other times, as a prior map is).
pub fn build_map(seq: &Sequence, frame: usize, radius: usize, own_scans: bool) -> Result<LocalMap> {
    let first = seq.lidars.first().ok_or_else(|| EvalError::NoLidar {
        sequence: seq.name.clone(),
    })?;
    let camera_from_map = first.camera_from_lidar;
    let map_from_camera = camera_from_map.inverse();
    let frames = if radius == 0 {
        frame..frame + 1
    } else {
        frame.saturating_sub(radius)..(frame + radius + 1).min(seq.frames.len())
    };
    let pose = |j: usize| {
        seq.frames[j]
            .world_from_camera
            .ok_or_else(|| EvalError::MissingPose {
                data: seq.source.clone(),
                frame: j,
            })
    };
    let world_from_camera = if radius == 0 {
        Isometry3::identity()
    } else {
        pose(frame)?
    };
    let mut points = Vec::new();
    let mut own = Vec::new();
    let mut scans = 0;
    for j in frames {
        // camera_i_from_camera_j: identity for the frame itself.
        let camera_from_other = if j == frame {
            Isometry3::identity()
        } else {
            world_from_camera.inverse() * pose(j)?
        };
        for (cloud, mount) in seq.load_clouds(j)?.iter().zip(&seq.lidars) {
            let map_from_lidar = map_from_camera * camera_from_other * mount.camera_from_lidar;
            let start = points.len();
            points.extend(cloud.points.iter().map(|p| {
                let q = map_from_lidar * point_xyz(p);
                [q.x as f32, q.y as f32, q.z as f32, p[3]]
            }));
            if j == frame {
                own.push(start..points.len());
            }
            scans += 1;
        }
    }
    let agreement_m = (radius > 0).then(|| map_agreement(&points, &own)).flatten();
    if !own_scans {
        // The own scans were loaded for the agreement measure only; they are contiguous.
        if let (Some(first), Some(last)) = (own.first(), own.last()) {
            points.drain(first.start..last.end);
        }
        scans -= own.len();
        if points.is_empty() {
            return Err(EvalError::Option {
                option: "map_without_own_scan",
                why: EMPTY_MAP_WHY.into(),
            });
        }
    }
    Ok(LocalMap {
        cloud: PointCloud { points },
        camera_from_map,
        scans,
        agreement_m,
    })
}

/// The median distance from the other scans' points (`points` outside `own`) to the own scans.
fn map_agreement(points: &[[f32; 4]], own: &[std::ops::Range<usize>]) -> Option<f64> {
    let is_own = |i: usize| own.iter().any(|r| r.contains(&i));
    let grid = VoxelGrid::new(
        own.iter()
            .flat_map(|r| points[r.clone()].iter().map(point_xyz)),
        MAP_AGREEMENT_RADIUS,
    );
    let others = points.len() - own.iter().map(|r| r.len()).sum::<usize>();
    let step = (others / MAP_AGREEMENT_SAMPLES).max(1);
    let queries: Vec<Point3<f64>> = (0..points.len())
        .filter(|&i| !is_own(i))
        .step_by(step)
        .map(|i| point_xyz(&points[i]))
        .collect();
    median_nearest_distance(&grid, &queries)
}

/// The map's depth and index map seen from `camera_from_map`.
pub fn render(
    camera: &Camera,
    map: &LocalMap,
    camera_from_map: &Isometry3<f64>,
    range: &DepthRange,
) -> Result<Projection> {
    let scan = LidarScan {
        cloud: &map.cloud,
        camera_from_lidar: *camera_from_map,
    };
    Ok(project_scans(camera, &[scan], range)?)
}

/// The map point behind a keypoint of a rendered view: the point that filled the keypoint's
/// pixel, else the nearest filled pixel's within 2 px ([`nearest_filled`]).
pub fn lift(projection: &Projection, map: &LocalMap, x: f32, y: f32) -> Option<Point3<f64>> {
    let (w, h) = (projection.depth.width, projection.depth.height);
    let (px, py) = nearest_filled(w, h, x, y, |px, py| projection.point_at(px, py).is_some())?;
    let p = map.cloud.points[projection.point_at(px, py)?.point];
    Some(point_xyz(&p))
}

/// Lifts a rendered keypoint through the densified rendered depth: a keypoint on its own
/// measured pixel takes that map point (as [`lift`]); one between scan lines, with a measured
/// pixel within `radius_px` (Chebyshev), is back-projected along its own ray at the densified
/// depth and carried into the map frame with the render pose, so a match on a CR edge next to
/// a sparse scan line still becomes a correspondence. `None` without measured support.
#[allow(clippy::too_many_arguments)]
pub fn lift_densified(
    camera: &Camera,
    projection: &Projection,
    dense: &ImageF32,
    map: &LocalMap,
    camera_from_map: &Isometry3<f64>,
    x: f32,
    y: f32,
    radius_px: u32,
) -> Option<Point3<f64>> {
    let (w, h) = (
        projection.depth.width as i64,
        projection.depth.height as i64,
    );
    let (px, py) = (x.round() as i64, y.round() as i64);
    if px < 0 || py < 0 || px >= w || py >= h {
        return None;
    }
    if let Some(hit) = projection.point_at(px as u32, py as u32) {
        return Some(point_xyz(&map.cloud.points[hit.point]));
    }
    let r = radius_px as i64;
    let supported = ((py - r).max(0)..=(py + r).min(h - 1)).any(|yy| {
        ((px - r).max(0)..=(px + r).min(w - 1))
            .any(|xx| projection.point_at(xx as u32, yy as u32).is_some())
    });
    let z = dense.get(px as u32, py as u32);
    if !supported || z <= 0.0 {
        return None;
    }
    let p = camera
        .unproject(&Point2::new(x as f64, y as f64), z as f64)
        .ok()?;
    Some(camera_from_map.inverse() * p)
}

/// How rendered keypoints become map points.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Lifting {
    /// The map point of the keypoint's pixel or of the nearest filled one within 2 px.
    Nearest,
    /// Through the densified rendered depth, with measured support within this many px.
    Densified {
        /// The radius of the measured support, pixels (Chebyshev distance).
        radius_px: u32,
    },
}

impl Lifting {
    /// `radius_px` 0 is the nearest filled pixel, anything else the densified lifting with
    /// measured support within that radius.
    pub fn from_radius(radius_px: u32) -> Lifting {
        match radius_px {
            0 => Lifting::Nearest,
            radius_px => Lifting::Densified { radius_px },
        }
    }
}

/// The depth generator of a run: encoded depth in, CR out.
pub type DepthGenerator<'a> = &'a dyn Fn(&ImageF32) -> Result<ImageF32>;

/// A camera-image pixel and the map point it shows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Correspondence {
    /// The image point, pixels at the network size.
    pub image: Point2<f64>,
    /// The map point, metres in the map frame.
    pub map: Point3<f64>,
}

/// Ground-truth correspondences: rendered pixels on a grid, lifted like keypoints, paired with
/// their projection under the true pose.
pub fn ground_truth_correspondences(
    camera: &Camera,
    projection: &Projection,
    map: &LocalMap,
) -> Vec<Correspondence> {
    let mut out = Vec::new();
    let (w, h) = (projection.depth.width, projection.depth.height);
    for y in (0..h).step_by(GROUND_TRUTH_STRIDE as usize) {
        for x in (0..w).step_by(GROUND_TRUTH_STRIDE as usize) {
            let Some(p) = lift(projection, map, x as f32, y as f32) else {
                continue;
            };
            let Ok(uv) = camera.project(&(map.camera_from_map * p)) else {
                continue;
            };
            if camera.pixel(&uv).is_ok() {
                out.push(Correspondence { image: uv, map: p });
            }
        }
    }
    out
}

/// Matches from the camera-side image (query) to the rendered side, each lifted to its map
/// point; matches whose rendered keypoint has no point nearby are dropped. Returns the number
/// of matches and the correspondences.
#[allow(clippy::too_many_arguments)]
pub fn matched_correspondences(
    detector: Detector,
    settings: &DetectorSettings,
    image_features: &Features,
    rendered: &GrayImage,
    camera: &Camera,
    projection: &Projection,
    map: &LocalMap,
    camera_from_map: &Isometry3<f64>,
    lifting: Lifting,
) -> Result<(usize, Vec<Correspondence>)> {
    let rendered_features = detect_with(detector, settings, rendered)?;
    let (_, matches) = match_features(detector, image_features, &rendered_features)?;
    let dense = match lifting {
        Lifting::Densified { .. } => Some(densify_depth(&projection.depth)),
        Lifting::Nearest => None,
    };
    let correspondences = matches
        .iter()
        .filter_map(|m| {
            let (x, y) = (m.second.0, m.second.1);
            let p = match (lifting, &dense) {
                (Lifting::Densified { radius_px }, Some(dense)) => lift_densified(
                    camera,
                    projection,
                    dense,
                    map,
                    camera_from_map,
                    x,
                    y,
                    radius_px,
                ),
                _ => lift(projection, map, x, y),
            }?;
            Some(Correspondence {
                image: Point2::new(m.first.0 as f64, m.first.1 as f64),
                map: p,
            })
        })
        .collect();
    Ok((matches.len(), correspondences))
}

/// A PnP solution and how many correspondences agreed with it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PnpSolution {
    /// The refined pose.
    pub camera_from_map: Isometry3<f64>,
    /// RANSAC inliers of the pose.
    pub inliers: usize,
}

fn mat_vec3(v: &Vector3<f64>) -> Result<Mat> {
    Ok(Mat::from_slice(&[v.x, v.y, v.z])?.try_clone()?)
}

fn vec3_mat(m: &Mat) -> Result<Vector3<f64>> {
    if m.total() != 3 || m.typ() != CV_64F {
        return Err(EvalError::Mat(format!(
            "PnP returned a vector of {} elements, type {}",
            m.total(),
            m.typ()
        )));
    }
    let d = m.data_typed::<f64>()?;
    Ok(Vector3::new(d[0], d[1], d[2]))
}

/// PnP with RANSAC (OpenCV `solvePnPRansac`, starting from `guess`), then Levenberg-Marquardt
/// refinement on the inliers. A typed [`PnpFailure`] when there are fewer than
/// [`MIN_CORRESPONDENCES`], RANSAC finds no pose, fewer inliers than that agree, the refinement
/// leaves non-finite values, or the pose puts an inlier behind the camera.
///
/// Image points go through the camera model to the pinhole with the same K, so fisheye network
/// views work as well as pinhole ones.
pub fn solve_pnp(
    camera: &Camera,
    correspondences: &[Correspondence],
    guess: &Isometry3<f64>,
) -> Result<Result<PnpSolution, PnpFailure>> {
    let k = camera.intrinsics();
    let mut object = Vector::<Point3f>::new();
    let mut image = Vector::<Point2f>::new();
    for c in correspondences {
        let Ok(ray) = camera.unproject(&c.image, 1.0) else {
            continue;
        };
        image.push(Point2f::new(
            (k.fx * ray.x + k.cx) as f32,
            (k.fy * ray.y + k.cy) as f32,
        ));
        object.push(Point3f::new(c.map.x as f32, c.map.y as f32, c.map.z as f32));
    }
    if object.len() < MIN_CORRESPONDENCES {
        return Ok(Err(PnpFailure::TooFewCorrespondences {
            usable: object.len(),
        }));
    }
    let k_mat = Mat::from_slice_2d(&[[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]])?;
    let no_distortion = Mat::default();
    let mut rvec = mat_vec3(&guess.rotation.scaled_axis())?;
    let mut tvec = mat_vec3(&guess.translation.vector)?;
    let mut inliers = Mat::default();
    let found = calib3d::solve_pnp_ransac(
        &object,
        &image,
        &k_mat,
        &no_distortion,
        &mut rvec,
        &mut tvec,
        true,
        PNP_RANSAC_ITERATIONS,
        PNP_REPROJECTION_PX,
        PNP_CONFIDENCE,
        &mut inliers,
        calib3d::SOLVEPNP_ITERATIVE,
    )?;
    let inlier_idx: Vec<usize> = if inliers.empty() {
        Vec::new()
    } else {
        inliers
            .data_typed::<i32>()?
            .iter()
            .map(|&i| i as usize)
            .collect()
    };
    if !found {
        return Ok(Err(PnpFailure::NoConsensus));
    }
    if inlier_idx.len() < MIN_CORRESPONDENCES {
        return Ok(Err(PnpFailure::TooFewInliers {
            inliers: inlier_idx.len(),
        }));
    }
    let obj_in: Vector<Point3f> = inlier_idx
        .iter()
        .filter_map(|&i| object.get(i).ok())
        .collect();
    let img_in: Vector<Point2f> = inlier_idx
        .iter()
        .filter_map(|&i| image.get(i).ok())
        .collect();
    calib3d::solve_pnp_refine_lm(
        &obj_in,
        &img_in,
        &k_mat,
        &no_distortion,
        &mut rvec,
        &mut tvec,
        TermCriteria::new(
            opencv::core::TermCriteria_COUNT + opencv::core::TermCriteria_EPS,
            REFINE_MAX_ITERATIONS,
            REFINE_EPSILON,
        )?,
    )?;
    let (r, t) = (vec3_mat(&rvec)?, vec3_mat(&tvec)?);
    if !r.iter().chain(t.iter()).all(|v| v.is_finite()) {
        return Ok(Err(PnpFailure::NotFinite));
    }
    let camera_from_map = Isometry3::from_parts(
        Translation3::from(t),
        UnitQuaternion::from_rotation_matrix(&Rotation3::new(r)),
    );
    // A pose that puts its own inliers behind the camera is a degenerate fit, not a pose.
    let in_front = obj_in
        .iter()
        .all(|p| (camera_from_map * Point3::new(p.x as f64, p.y as f64, p.z as f64)).z > 0.0);
    Ok(if in_front {
        Ok(PnpSolution {
            camera_from_map,
            inliers: inlier_idx.len(),
        })
    } else {
        Err(PnpFailure::BehindCamera {
            inliers: inlier_idx.len(),
        })
    })
}

/// Why PnP gave no pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PnpFailure {
    /// Fewer than [`MIN_CORRESPONDENCES`] correspondences the camera model can unproject.
    TooFewCorrespondences {
        /// Correspondences the camera model could unproject.
        usable: usize,
    },
    /// RANSAC found no pose at all.
    NoConsensus,
    /// RANSAC's best pose is supported by fewer than [`MIN_CORRESPONDENCES`] inliers.
    TooFewInliers {
        /// RANSAC inliers of the best pose.
        inliers: usize,
    },
    /// The refinement left a non-finite rotation or translation.
    NotFinite,
    /// The refined pose puts some of its own inliers behind the camera: a degenerate fit.
    BehindCamera {
        /// RANSAC inliers of the pose.
        inliers: usize,
    },
}

impl PnpFailure {
    /// The causes' keys in `report.json` and `frames.csv`, in [`Self::index`] order.
    pub const KEYS: [&'static str; 5] = [
        "too_few_correspondences",
        "no_consensus",
        "too_few_inliers",
        "not_finite",
        "behind_camera",
    ];

    /// The cause's position in [`Self::KEYS`].
    pub fn index(&self) -> usize {
        match self {
            PnpFailure::TooFewCorrespondences { .. } => 0,
            PnpFailure::NoConsensus => 1,
            PnpFailure::TooFewInliers { .. } => 2,
            PnpFailure::NotFinite => 3,
            PnpFailure::BehindCamera { .. } => 4,
        }
    }

    /// The cause's key, one of [`Self::KEYS`].
    pub fn key(&self) -> &'static str {
        Self::KEYS[self.index()]
    }
}

/// How many correspondences `camera_from_map` projects within [`PNP_REPROJECTION_PX`] of their
/// image point.
pub fn supporting(
    camera: &Camera,
    correspondences: &[Correspondence],
    camera_from_map: &Isometry3<f64>,
) -> usize {
    let threshold = PNP_REPROJECTION_PX as f64;
    correspondences
        .iter()
        .filter(|c| {
            camera
                .project(&(camera_from_map * c.map))
                .is_ok_and(|uv| (uv - c.image).norm() < threshold)
        })
        .count()
}

/// Why an iteration gave no pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Failure {
    /// Fewer than [`MIN_CORRESPONDENCES`] matches could be lifted to map points.
    TooFewMatches,
    /// PnP gave no pose; the cause is kept.
    PnpFailed(PnpFailure),
    /// PnP answered, but the plausibility gate rejected the answer (too far from the prior, or
    /// explained by too few inliers).
    Implausible,
}

impl Failure {
    /// PnP's reason, when PnP was what failed.
    pub fn pnp_cause(&self) -> Option<PnpFailure> {
        match self {
            Failure::PnpFailed(cause) => Some(*cause),
            _ => None,
        }
    }

    /// The failure's key in `frames.csv`.
    pub fn key(&self) -> &'static str {
        match self {
            Failure::TooFewMatches => "too_few_matches",
            Failure::PnpFailed(_) => "pnp_failed",
            Failure::Implausible => "rejected_by_gate",
        }
    }
}

/// What a PnP answer must satisfy to count: six wrong correspondences can agree on a wrong pose
/// within a few pixels, so an answer farther from the prior than the prior can be wrong (with
/// a margin), or supported by few inliers, is a failure, never a success.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlausibilityGate {
    /// Largest distance between the prior's and the answer's camera centres (m).
    pub max_translation_m: f64,
    /// Largest angle between the prior's and the answer's orientations (degrees).
    pub max_rotation_deg: f64,
    /// Fewest PnP inliers an answer needs.
    pub min_inliers: usize,
}

impl PlausibilityGate {
    /// The gate for priors drawn per axis within `max_translation` m and `max_rotation_deg`:
    /// the farthest such prior lies `sqrt(3)` times the per-axis bound away (translation; about
    /// that for small rotations), times `factor`.
    pub fn for_priors(
        max_translation: f64,
        max_rotation_deg: f64,
        factor: f64,
        min_inliers: usize,
    ) -> Self {
        PlausibilityGate {
            max_translation_m: factor * 3f64.sqrt() * max_translation,
            max_rotation_deg: factor * 3f64.sqrt() * max_rotation_deg,
            min_inliers,
        }
    }

    /// Whether PnP's `answer`, with its `inliers`, passes the gate when compared with the `prior`.
    pub fn admits(&self, prior: &Isometry3<f64>, answer: &Isometry3<f64>, inliers: usize) -> bool {
        inliers >= self.min_inliers && self.admits_pose(prior, answer)
    }

    /// Whether `answer` lies within the gate's reach of the `prior` (the test of a direct
    /// alignment's answer, which has no inliers to count).
    pub fn admits_pose(&self, prior: &Isometry3<f64>, answer: &Isometry3<f64>) -> bool {
        let e = pose_error(prior, answer);
        e.translation_m <= self.max_translation_m && e.rotation_deg <= self.max_rotation_deg
    }
}

/// One iteration: match at the current estimate, solve, move the estimate.
#[derive(Debug, Clone, PartialEq)]
pub struct Iteration {
    /// Cross-checked matches (for the ground-truth check, its correspondences).
    pub matches: usize,
    /// Matches lifted to map points.
    pub correspondences: usize,
    /// Correspondences that the true pose projects within the PnP threshold of their image
    /// point: how many right ones PnP had to find (a diagnostic; the method never sees it).
    pub correct: usize,
    /// PnP inliers of this iteration's answer (0 without one).
    pub inliers: usize,
    /// Why this iteration gave no pose; the estimate then stays where it was (as it does when
    /// the new pose explains fewer of all iterations' correspondences than the current one).
    pub failure: Option<Failure>,
    /// Whether this iteration's PnP pose became the estimate.
    pub taken: bool,
    /// The estimate after this iteration; `None` while no iteration has succeeded.
    pub estimate: Option<Isometry3<f64>>,
    /// The estimate's error against the truth; `None` while no iteration has succeeded.
    pub error: Option<PoseError>,
    /// Direct alignment only: the NCC at the starting pose, at the answer and at the truth.
    pub alignment_score: Option<AlignmentScores>,
}

/// The scores of one direct alignment, all on the same samples and the sharpest level.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AlignmentScores {
    /// At the pose the iteration started from (`None`: too few samples in view there).
    pub start: Option<f64>,
    /// At the answer.
    pub answer: f64,
    /// At the true pose, a diagnostic the method never sees: a truth that scores higher than
    /// the answer means the search missed the optimum; a lower one, that the score itself
    /// prefers a wrong pose.
    pub truth: Option<f64>,
}

/// Everything a frame's localisation needs besides the method.
pub struct LocalizeInput<'a> {
    /// The camera of the network view.
    pub camera: &'a Camera,
    /// The camera image at the network size.
    pub grey: &'a ImageF32,
    /// The frame's map, with the true pose.
    pub map: &'a LocalMap,
    /// Depth range of the rendering and of the encoding, as the run's.
    pub range: DepthRange,
    /// Depth encoding of the network input, as the run's.
    pub encoding: DepthEncoding,
    /// Densify the rendered depth before encoding it, as the run's training did.
    pub densify: bool,
    /// Rejects implausible PnP answers (`None`: every answer counts).
    pub gate: Option<PlausibilityGate>,
    /// How matched rendered keypoints become map points.
    pub lifting: Lifting,
    /// Canny settings of the edge baseline, as the run's.
    pub canny: CannyParams,
    /// The feature detector.
    pub detector: Detector,
    /// Its settings.
    pub detector_settings: DetectorSettings,
    /// The image CR (needed by [`Method::Cr`]).
    pub cr_image: Option<&'a ImageF32>,
    /// The depth generator (needed by [`Method::Cr`]): encoded depth in, CR out.
    pub depth_cr: Option<DepthGenerator<'a>>,
    /// How each iteration turns the two sides into a pose.
    pub solver: Solver,
    /// How far the priors were drawn from the truth: the reach of direct alignment's grid
    /// search.
    pub reach: PriorReach,
    /// Direct alignment renders the map this many pixels beyond each side of the view, so that
    /// the points a rotated prior misses are still there to align (the depth generator must
    /// accept the wider size).
    pub render_margin_px: u32,
    /// Where the search starts when not at the prior: the prior levelled onto the map's
    /// ground ([`crate::localization::ground`]); the gate still measures from the prior.
    pub levelled_prior: Option<Isometry3<f64>>,
    /// What re-levelling an estimate onto the ground needs (with the ground step; used by
    /// direct alignment's `relevel`).
    pub ground_refit: Option<GroundRefit<'a>>,
}

/// The camera's mount and a seed for the ground fits of one frame: enough to level any pose of
/// the frame onto its map's ground ([`level`]).
#[derive(Debug, Clone, Copy)]
pub struct GroundRefit<'a> {
    /// The camera's mount on the road, measured on the run's training frames.
    pub mount: &'a GroundMount,
    /// Seeds the RANSAC of each re-levelling (with the iteration mixed in).
    pub seed: u64,
}

/// How an iteration turns the camera side and the rendered side into a pose.
#[derive(Debug, Clone, PartialEq)]
pub enum Solver {
    /// Keypoints matched between the two sides, lifted to map points, PnP with RANSAC.
    Pnp,
    /// Direct alignment of the lifted rendered side to the camera side ([`crate::localization::align`]),
    /// through this blur schedule (pixels, coarse to fine).
    Align {
        /// Camera-side blurs, pixels at the network size, coarse to fine.
        blurs_px: Vec<f32>,
        /// Before the first climb, score a grid of poses over the priors' reach
        /// ([`LocalizeInput::reach`]) on a map rendered [`LocalizeInput::render_margin_px`]
        /// beyond the view, and climb from the best few.
        grid_search: bool,
        /// How many of the grid's best poses climb and are followed as hypotheses.
        grid_climbs: usize,
        /// At most one of the grid's climbs per position ([`GridSearch::spread`]).
        grid_spread: bool,
        /// Score the grid's positions on the map rendered at each ([`GridSearch::rendered`]).
        grid_render: bool,
        /// From a prior levelled onto the ground ([`LocalizeInput::levelled_prior`]), climb
        /// over the heading and the position along the road only ([`Freedom::OnGround`]).
        hold_ground: bool,
        /// With `hold_ground`, climb over the roll as well ([`Freedom::OnGroundWithRoll`]).
        free_roll: bool,
        /// With `hold_ground`, level each later iteration's start onto the map's ground under
        /// it again ([`LocalizeInput::ground_refit`]): the first fit was made under the prior,
        /// off to the side by up to the priors' reach.
        relevel: bool,
    },
}

/// The localisation of one frame with one method from `prior`.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameLocalization {
    /// The method.
    pub method: Method,
    /// The prior's error against the truth.
    pub prior_error: PoseError,
    /// Every iteration, in order.
    pub iterations: Vec<Iteration>,
}

impl FrameLocalization {
    /// The error after iteration `k` (1-based; 0 is the prior), `None` while not localised.
    pub fn error_after(&self, k: usize) -> Option<PoseError> {
        if k == 0 {
            Some(self.prior_error)
        } else {
            self.iterations.get(k - 1).and_then(|i| i.error)
        }
    }

    /// The first iteration's failure when no iteration up to `k` succeeded.
    pub fn failure_after(&self, k: usize) -> Option<Failure> {
        if k == 0 || self.error_after(k).is_some() {
            return None;
        }
        self.iterations.first().and_then(|i| i.failure)
    }
}

fn missing(what: &'static str) -> EvalError {
    EvalError::MethodInput { method: "CR", what }
}

/// The rendered side of `method` for a rendering: the depth as the network sees it, encoded,
/// then the depth CR, its Canny edges, or the encoded depth itself.
fn rendered_side(
    input: &LocalizeInput,
    method: Method,
    projection: &Projection,
) -> Result<ImageF32> {
    let seen = network_depth(&projection.depth, input.densify);
    let encoded = encode_depth(&seen, input.encoding, &input.range);
    Ok(match method {
        Method::Cr => {
            let generate = input.depth_cr.ok_or_else(|| missing("a depth generator"))?;
            generate(&encoded)?
        }
        Method::EdgesVsDepthEdges => canny_edges(&encoded, &input.canny),
        _ => encoded,
    })
}

/// One round of direct alignment from a pose: how many samples were lifted from the map
/// rendered there (with the input's margin), the alignments found, best first (several with a
/// grid search: the climbs from the grid's best poses), and the true pose's score on the same
/// samples and sharpest level (a diagnostic).
struct AlignRound {
    samples: usize,
    alignments: Vec<Alignment>,
    truth_score: Option<f64>,
}

/// The map rendered at `pose` with the input's margin: the method's rendered side and the
/// samples lifted from it.
fn rendered_samples(
    input: &LocalizeInput,
    method: Method,
    pose: &Isometry3<f64>,
) -> Result<(ImageF32, Vec<Sample>)> {
    let margin = input.render_margin_px;
    let wide_camera = input.camera.with_margin(margin, margin);
    let wide = render(&wide_camera, input.map, pose, &input.range)?;
    let rendered = rendered_side(input, method, &wide)?;
    Ok((rendered, lift_samples(&wide_camera, &wide, input.map, pose)))
}

/// The poses the search may visit: those the gate (if any) admits around `prior`.
fn admissible_from<'a>(
    input: &'a LocalizeInput,
    prior: &'a Isometry3<f64>,
) -> impl Fn(&Isometry3<f64>) -> bool + 'a {
    move |pose| input.gate.is_none_or(|g| g.admits_pose(prior, pose))
}

#[allow(clippy::too_many_arguments)]
fn align_round(
    input: &LocalizeInput,
    method: Method,
    side: &ImageF32,
    prior: &Isometry3<f64>,
    current: &Isometry3<f64>,
    schedule: &[f32],
    grid: Option<&GridSearch>,
    freedom: Freedom,
) -> Result<AlignRound> {
    let (rendered, samples) = rendered_samples(input, method, current)?;
    let admissible = admissible_from(input, prior);
    let levels = levels(side, &rendered, &samples, schedule);
    let alignments = climbs(
        input.camera,
        &samples,
        &levels,
        current,
        grid,
        freedom,
        &admissible,
    );
    let truth = &input.map.camera_from_map;
    Ok(AlignRound {
        samples: samples.len(),
        alignments,
        truth_score: levels
            .last()
            .and_then(|l| l.score(input.camera, &samples, truth)),
    })
}

/// The estimate after one alignment `a` (or none) from `current`, recorded as an iteration;
/// `localised` says whether any earlier iteration gave an estimate, and is updated.
fn align_iteration(
    input: &LocalizeInput,
    prior: &Isometry3<f64>,
    round: &AlignRound,
    a: Option<&Alignment>,
    current: &mut Isometry3<f64>,
    localised: &mut bool,
) -> Iteration {
    let truth = &input.map.camera_from_map;
    let mut taken = false;
    let failure = match a {
        None => Some(Failure::TooFewMatches),
        // The search only visits admissible poses; the gate is asked again so that no accepted
        // pose lies beyond it whatever the optimiser does.
        Some(a)
            if input
                .gate
                .is_some_and(|g| !g.admits_pose(prior, &a.camera_from_map)) =>
        {
            Some(Failure::Implausible)
        }
        Some(a) => {
            // The same samples scored at the start and at the answer on the sharpest level: an
            // answer that agrees less than its start is not taken, and the start, the
            // best-scoring pose the search knows, stays the estimate.
            if a.start_score.is_none_or(|s| a.score >= s) {
                *current = a.camera_from_map;
                taken = true;
            }
            *localised = true;
            None
        }
    };
    Iteration {
        matches: round.samples,
        correspondences: a.map_or(0, |a| a.in_view),
        correct: 0,
        inliers: 0,
        failure,
        taken,
        estimate: localised.then_some(*current),
        error: localised.then(|| pose_error(truth, current)),
        alignment_score: a.map(|a| AlignmentScores {
            start: a.start_score,
            answer: a.score,
            truth: round.truth_score,
        }),
    }
}

/// Direct alignment's iterations from `start` (the prior, or the prior levelled onto the
/// ground), within the gate's reach of `prior`. Each later iteration re-renders at the estimate
/// and runs the finer half of the schedule (the coarse levels, whose blur biases the optimum,
/// would only move a near answer away again). With the grid search, every climb of the first
/// iteration is a hypothesis followed through the later iterations, and the one whose estimate
/// scores best at the end, on the map rendered at that estimate, is the answer: scored from
/// the prior's rendering, wrong poses can agree better than the truth (the report's truth
/// column shows it), while a rendering at the pose itself compares like with like.
#[allow(clippy::too_many_arguments)]
fn align_iterations(
    input: &LocalizeInput,
    method: Method,
    side: &ImageF32,
    prior: &Isometry3<f64>,
    start: &Isometry3<f64>,
    iterations: usize,
    blurs_px: &[f32],
    grid: Option<GridSearch>,
    freedom: Freedom,
    refit: Option<GroundRefit>,
) -> Result<Vec<Iteration>> {
    let finer = &blurs_px[blurs_px.len() / 2..];
    // Each first round with the pose it started from: one from the start (its climbs the
    // hypotheses), or with a rendered grid one from each of the grid's best poses and the start.
    let firsts: Vec<(Isometry3<f64>, AlignRound)> = match grid {
        Some(g) if g.rendered => {
            let mut firsts = Vec::new();
            for from in rendered_grid_starts(input, method, side, prior, start, &g, blurs_px)? {
                let round =
                    align_round(input, method, side, prior, &from, blurs_px, None, freedom)?;
                firsts.push((from, round));
            }
            firsts
        }
        _ => vec![(
            *start,
            align_round(
                input,
                method,
                side,
                prior,
                start,
                blurs_px,
                grid.as_ref(),
                freedom,
            )?,
        )],
    };
    let mut hypotheses: Vec<(&Isometry3<f64>, &AlignRound, Option<&Alignment>)> = Vec::new();
    for (from, round) in &firsts {
        if round.alignments.is_empty() {
            hypotheses.push((from, round, None));
        }
        hypotheses.extend(round.alignments.iter().map(|a| (from, round, Some(a))));
    }
    let mut best: Option<(f64, Vec<Iteration>)> = None;
    for (from, first, a) in hypotheses {
        let mut current = *from;
        let mut localised = false;
        let mut out = vec![align_iteration(
            input,
            prior,
            first,
            a,
            &mut current,
            &mut localised,
        )];
        for k in 1..iterations {
            if let Some(refit) = refit {
                // Levelled where the estimate now stands, the ground fit sees the lane under
                // the camera; a pose the gate would refuse is not started from.
                let mut rng = SplitMix64::new(refit.seed ^ k as u64);
                if let Some(l) = level(&current, &input.map.cloud, refit.mount, &mut rng) {
                    if admissible_from(input, prior)(&l.camera_from_map) {
                        current = l.camera_from_map;
                    }
                }
            }
            let round = align_round(input, method, side, prior, &current, finer, None, freedom)?;
            let a = round.alignments.first();
            out.push(align_iteration(
                input,
                prior,
                &round,
                a,
                &mut current,
                &mut localised,
            ));
        }
        // The score of the final estimate on the last rendering: the answer's if it was
        // taken, else the start's (the estimate stayed there).
        let last = out.last().and_then(|it| it.alignment_score);
        let end = last.map_or(NO_SCORE_RANK, |s| {
            s.start.map_or(s.answer, |start| start.max(s.answer))
        });
        if best.as_ref().is_none_or(|(b, _)| end > *b) {
            best = Some((end, out));
        }
    }
    Ok(best.map(|(_, out)| out).unwrap_or_default())
}

/// The rendered grid search's starts ([`GridSearch::rendered`]): each grid position around
/// `start` is rendered, its rotations scored on the coarsest blur of `blurs_px` against the
/// samples lifted there, and the `grid.climbs` best positions' best poses are returned, best
/// first, then `start` itself. Poses beyond the gate around `prior` are never chosen.
#[allow(clippy::too_many_arguments)]
fn rendered_grid_starts(
    input: &LocalizeInput,
    method: Method,
    side: &ImageF32,
    prior: &Isometry3<f64>,
    start: &Isometry3<f64>,
    grid: &GridSearch,
    blurs_px: &[f32],
) -> Result<Vec<Isometry3<f64>>> {
    let admissible = admissible_from(input, prior);
    let mut scored = Vec::new();
    if let Some(&blur) = blurs_px.first() {
        // The camera side's band-pass is the same at every position: computed once.
        let camera_band = band_pass(side, blur);
        for position in grid_positions(input.camera, grid, start) {
            let (rendered, samples) = rendered_samples(input, method, &position)?;
            let coarse = Level::new(blur, camera_band.clone(), &rendered, &samples);
            if let Some(found) = best_rotation(
                input.camera,
                &samples,
                &coarse,
                &position,
                grid,
                &admissible,
            ) {
                scored.push(found);
            }
        }
    }
    scored.sort_by(|a, b| b.1.total_cmp(&a.1));
    let mut starts: Vec<Isometry3<f64>> = scored
        .into_iter()
        .take(grid.climbs)
        .map(|(pose, _)| pose)
        .collect();
    starts.push(*start);
    Ok(starts)
}

/// Ranks a hypothesis without any score below every NCC.
const NO_SCORE_RANK: f64 = -2.0;

/// Localises one frame: `iterations` rounds of render, match, lift, PnP, each starting from the
/// previous estimate (the first from the levelled prior when the input has one).
pub fn localize_frame(
    input: &LocalizeInput,
    method: Method,
    prior: &Isometry3<f64>,
    iterations: usize,
) -> Result<FrameLocalization> {
    let truth = &input.map.camera_from_map;
    let start = input.levelled_prior.unwrap_or(*prior);
    let camera_side = match method {
        Method::Cr => Some(
            input
                .cr_image
                .ok_or_else(|| missing("the image CR"))?
                .clone(),
        ),
        Method::GreyVsDepth => Some(input.grey.clone()),
        Method::EdgesVsDepthEdges => Some(canny_edges(input.grey, &input.canny)),
        Method::GroundTruth => None,
    };
    let image_features = match (&input.solver, &camera_side) {
        (Solver::Pnp, Some(side)) => Some(detect_with(
            input.detector,
            &input.detector_settings,
            &side.to_gray8(),
        )?),
        _ => None,
    };
    if let (
        Solver::Align {
            blurs_px,
            grid_search,
            grid_climbs,
            grid_spread,
            grid_render,
            hold_ground,
            free_roll,
            relevel,
        },
        Some(side),
    ) = (&input.solver, &camera_side)
    {
        let freedom = Freedom::of(*hold_ground && input.levelled_prior.is_some(), *free_roll);
        return Ok(FrameLocalization {
            method,
            prior_error: pose_error(truth, prior),
            iterations: align_iterations(
                input,
                method,
                side,
                prior,
                &start,
                iterations,
                blurs_px,
                grid_search.then_some(GridSearch {
                    reach: input.reach,
                    climbs: *grid_climbs,
                    levelled: input.levelled_prior.is_some(),
                    spread: *grid_spread,
                    rendered: *grid_render,
                }),
                freedom,
                input.ground_refit.filter(|_| *relevel && *hold_ground),
            )?,
        });
    }
    let mut current = start;
    let mut localised = false;
    let mut evidence: Vec<Correspondence> = Vec::new();
    let mut out = Vec::with_capacity(iterations);
    for _ in 0..iterations {
        let projection = render(input.camera, input.map, &current, &input.range)?;
        // Only the ground-truth check has no camera-side features.
        let (matches, correspondences) = match &image_features {
            None => {
                let c = ground_truth_correspondences(input.camera, &projection, input.map);
                (c.len(), c)
            }
            Some(features) => {
                let rendered = rendered_side(input, method, &projection)?;
                matched_correspondences(
                    input.detector,
                    &input.detector_settings,
                    features,
                    &rendered.to_gray8(),
                    input.camera,
                    &projection,
                    input.map,
                    &current,
                    input.lifting,
                )?
            }
        };
        let mut taken = false;
        let (failure, inliers) = if correspondences.len() < MIN_CORRESPONDENCES {
            (Some(Failure::TooFewMatches), 0)
        } else {
            match solve_pnp(input.camera, &correspondences, &current)? {
                Ok(s)
                    if input
                        .gate
                        .is_some_and(|g| !g.admits(prior, &s.camera_from_map, s.inliers)) =>
                {
                    (Some(Failure::Implausible), s.inliers)
                }
                Ok(s) => {
                    // A correspondence (image pixel, map point) holds whatever pose it was
                    // found from, so every iteration's are evidence for every pose: a
                    // re-estimate that explains fewer of all correspondences so far than the
                    // estimate it started from is a worse fit and is not taken.
                    evidence.extend_from_slice(&correspondences);
                    let support = |pose| supporting(input.camera, &evidence, pose);
                    if !localised || support(&s.camera_from_map) >= support(&current) {
                        current = s.camera_from_map;
                        taken = true;
                    }
                    localised = true;
                    (None, s.inliers)
                }
                Err(cause) => (Some(Failure::PnpFailed(cause)), 0),
            }
        };
        out.push(Iteration {
            matches,
            correspondences: correspondences.len(),
            correct: supporting(input.camera, &correspondences, truth),
            inliers,
            failure,
            taken,
            estimate: localised.then_some(current),
            error: localised.then(|| pose_error(truth, &current)),
            alignment_score: None,
        });
    }
    Ok(FrameLocalization {
        method,
        prior_error: pose_error(truth, prior),
        iterations: out,
    })
}
