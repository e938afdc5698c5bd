//! The evaluation of docs/architecture.md, "Evaluation metrics": pairs of test frames, every row with ORB and SIFT,
//! matches, RANSAC, descriptor distances, reprojection and ground-truth errors.

use image::GrayImage;
use nalgebra::{Isometry3, Point2};

use commonrep_data::preprocess::{canny_edges, CannyParams};
use commonrep_data::targets::{soft_canny, soft_depth_edges, EdgeTargetParams};
use commonrep_data::{Camera, DepthMap, ImageF32};

use rayon::prelude::*;

use crate::matching::{
    detect_with, match_features, mutual_nearest, ransac, Detector, DetectorSettings, Geometry,
    Match,
};
use crate::Result;

/// Ground-truth errors under this many pixels count as correct matches.
pub const CORRECT_PX: f64 = 3.0;
/// A keypoint whose own depth pixel is empty takes the nearest filled one within this radius.
pub const DEPTH_SEARCH_PX: i64 = 2;

/// The rows of the report, in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Row {
    /// grey(t) vs grey(t+k): the paper's reference row.
    ImageVsImage,
    /// CR of image(t) vs CR of depth(t+k): the paper's row.
    CrVsCr,
    /// CR of image(t) vs CR of depth(t): the localisation case, pixel-aligned.
    CrVsCrSameFrame,
    /// grey(t) vs the raw depth image(t), no learning.
    GreyVsDepth,
    /// Canny(image t) vs Canny(depth t), no learning.
    EdgesVsDepthEdges,
    /// CR of image(t) vs CR of depth(far frame), scored with the identity ground truth of the
    /// same-frame row: what fixed-pattern artefacts alone (borders, padding bands, a constant
    /// sky) score. Every CR row must clearly beat it.
    Control,
    /// CR of image(t) vs the training target of frame t (made with the true calibration, so a
    /// diagnostic, opt-in): how much of what the target holds the image network draws.
    ImageCrVsTarget,
    /// CR of depth(t) vs the training target of frame t: the same for the depth network; the
    /// pair of them says which side fails on frames it never saw.
    DepthCrVsTarget,
    /// The image's own softened Canny edges (no learning, no depth) vs. CR of depth(t): a
    /// learned depth side against a fixed image side (opt-in).
    ImageEdgesVsDepthCr,
    /// CR of image(t) vs. the softened depth discontinuities of depth(t) (no learning, no
    /// image): a learned image side against a fixed depth side (opt-in).
    ImageCrVsDepthEdges,
}

impl Row {
    /// Every row, in report order.
    pub const ALL: [Row; 6] = [
        Row::ImageVsImage,
        Row::CrVsCr,
        Row::CrVsCrSameFrame,
        Row::GreyVsDepth,
        Row::EdgesVsDepthEdges,
        Row::Control,
    ];

    /// The opt-in diagnostic rows against the training target (`eval --target-checks`).
    pub const TARGET_CHECKS: [Row; 2] = [Row::ImageCrVsTarget, Row::DepthCrVsTarget];

    /// The opt-in rows that keep one side unlearned (`eval --one-side-fixed`).
    pub const ONE_SIDE_FIXED: [Row; 2] = [Row::ImageEdgesVsDepthCr, Row::ImageCrVsDepthEdges];

    /// Every row the report may hold, in report order.
    pub fn every() -> impl Iterator<Item = Row> {
        Row::ALL
            .into_iter()
            .chain(Row::TARGET_CHECKS)
            .chain(Row::ONE_SIDE_FIXED)
    }

    /// The row's label in the report tables.
    pub fn label(&self) -> &'static str {
        match self {
            Row::ImageVsImage => "image vs. image (t, t+k)",
            Row::CrVsCr => "image CR vs. depth map CR (t, t+k)",
            Row::CrVsCrSameFrame => "image CR vs. depth map CR (t, t)",
            Row::GreyVsDepth => "baseline: grey image vs. raw depth (t, t)",
            Row::EdgesVsDepthEdges => "baseline: Canny(image) vs. depth edges (t, t)",
            Row::Control => "control: image CR (t) vs. depth map CR of a far frame, identity truth",
            Row::ImageCrVsTarget => "check: image CR vs. the training target (t, t)",
            Row::DepthCrVsTarget => "check: depth map CR vs. the training target (t, t)",
            Row::ImageEdgesVsDepthCr => "one side fixed: soft Canny(image) vs. depth map CR (t, t)",
            Row::ImageCrVsDepthEdges => "one side fixed: image CR vs. soft depth edges (t, t)",
        }
    }

    /// The row's key in `report.json` and `pairs.csv`.
    pub fn key(&self) -> &'static str {
        match self {
            Row::ImageVsImage => "image_vs_image",
            Row::CrVsCr => "cr_vs_cr",
            Row::CrVsCrSameFrame => "cr_vs_cr_same_frame",
            Row::GreyVsDepth => "grey_vs_depth",
            Row::EdgesVsDepthEdges => "edges_vs_depth_edges",
            Row::Control => "control_far_frame",
            Row::ImageCrVsTarget => "image_cr_vs_target",
            Row::DepthCrVsTarget => "depth_cr_vs_target",
            Row::ImageEdgesVsDepthCr => "image_edges_vs_depth_cr",
            Row::ImageCrVsDepthEdges => "image_cr_vs_depth_edges",
        }
    }

    /// Whether the two sides come from different frames.
    pub fn across_frames(&self) -> bool {
        matches!(self, Row::ImageVsImage | Row::CrVsCr)
    }
}

/// One frame as the evaluation needs it, all at the network size.
#[derive(Debug, Clone)]
pub struct EvalFrame {
    /// The frame's index in the sequence.
    pub index: usize,
    /// The grey camera image, [0, 1].
    pub grey: ImageF32,
    /// The depth input of the network (encoded, [0, 1]).
    pub depth_input: ImageF32,
    /// Metric depth (camera z), for lifting keypoints.
    pub depth: DepthMap,
    /// The CR of the camera image.
    pub cr_image: ImageF32,
    /// The CR of the depth input.
    pub cr_depth: ImageF32,
    /// The training target of the frame (for the opt-in target checks).
    pub target: ImageF32,
    /// The image's Canny edges softened as the target is (for the one-side-fixed rows).
    pub image_edges: ImageF32,
    /// The depth discontinuities of the network's depth, softened as the target is.
    pub depth_edges: ImageF32,
    /// The camera's pose, where the data has poses (the t vs t+k ground truth needs it).
    pub world_from_camera: Option<Isometry3<f64>>,
    /// ORB's keypoints of each CR with the run's learned descriptors, where the run has a
    /// descriptor head.
    pub learned: Option<LearnedFeatures>,
}

/// Keypoints of one CR with a learned descriptor each.
#[derive(Debug, Clone, PartialEq)]
pub struct LearnedSide {
    /// Keypoint positions, (x, y) pixels.
    pub keypoints: Vec<(f32, f32)>,
    /// One descriptor of `dimension` values per keypoint, row-major.
    pub descriptors: Vec<f32>,
    /// Length of a descriptor.
    pub dimension: usize,
}

/// The learned features of a frame's two CRs.
#[derive(Debug, Clone, PartialEq)]
pub struct LearnedFeatures {
    /// Of the image CR.
    pub image: LearnedSide,
    /// Of the depth CR.
    pub depth: LearnedSide,
}

/// The metrics of one row and detector on one pair.
#[derive(Debug, Clone, PartialEq)]
pub struct PairResult {
    /// Index of frame t.
    pub first: usize,
    /// Index of the other side's frame: t+k, t itself for same-frame rows, the far frame for the
    /// control.
    pub second: usize,
    /// The row.
    pub row: Row,
    /// The detector.
    pub detector: Detector,
    /// Keypoints found on the first and on the second side.
    pub keypoints: (usize, usize),
    /// Cross-checked matches.
    pub matches: usize,
    /// RANSAC inliers among the matches.
    pub inliers: usize,
    /// Mean descriptor distance of the matches, `None` without matches.
    pub mean_descriptor_distance: Option<f64>,
    /// Mean reprojection error over the RANSAC inliers under the fitted model, pixels.
    pub reprojection_error: Option<f64>,
    /// Ground-truth error of every match where it is known, pixels.
    pub gt_errors: Vec<f64>,
}

impl PairResult {
    /// Matches with a ground-truth error under [`CORRECT_PX`].
    pub fn correct(&self) -> usize {
        self.gt_errors.iter().filter(|&&e| e < CORRECT_PX).count()
    }
}

/// Each sensor's own edges, softened and thresholded as the training target (`target`) is but
/// made from one sensor alone: the grey image's Canny edges, and the depth discontinuities of
/// `depth` (the network's depth, densified where the run densifies). The one-side-fixed rows
/// match each CR against the other sensor's.
pub fn one_sensor_edges(
    grey: &ImageF32,
    depth: &DepthMap,
    canny: &CannyParams,
    target: &EdgeTargetParams,
) -> (ImageF32, ImageF32) {
    (
        soft_canny(grey, canny, target.soft_sigma),
        soft_depth_edges(depth, target.depth_step, target.soft_sigma),
    )
}

/// A [0, 1] image as 8-bit grey, as the detectors take it.
pub fn to_u8(image: &ImageF32) -> GrayImage {
    image.to_gray8()
}

/// The two images a row compares.
fn sides(row: Row, t: &EvalFrame, tk: &EvalFrame, canny: &CannyParams) -> (GrayImage, GrayImage) {
    match row {
        Row::ImageVsImage => (to_u8(&t.grey), to_u8(&tk.grey)),
        Row::CrVsCr => (to_u8(&t.cr_image), to_u8(&tk.cr_depth)),
        Row::CrVsCrSameFrame => (to_u8(&t.cr_image), to_u8(&t.cr_depth)),
        Row::GreyVsDepth => (to_u8(&t.grey), to_u8(&t.depth_input)),
        Row::EdgesVsDepthEdges => (
            to_u8(&canny_edges(&t.grey, canny)),
            to_u8(&canny_edges(&t.depth_input, canny)),
        ),
        // `tk` is the far frame here (see `evaluate_pairs`).
        Row::Control => (to_u8(&t.cr_image), to_u8(&tk.cr_depth)),
        Row::ImageCrVsTarget => (to_u8(&t.cr_image), to_u8(&t.target)),
        Row::DepthCrVsTarget => (to_u8(&t.cr_depth), to_u8(&t.target)),
        Row::ImageEdgesVsDepthCr => (to_u8(&t.image_edges), to_u8(&t.cr_depth)),
        Row::ImageCrVsDepthEdges => (to_u8(&t.cr_image), to_u8(&t.depth_edges)),
    }
}

/// The learned features a row compares: the CR rows and the control only (the head describes
/// CRs), `None` for the others.
fn learned_sides<'a>(
    row: Row,
    t: &'a EvalFrame,
    tk: &'a EvalFrame,
) -> Option<(&'a LearnedSide, &'a LearnedSide)> {
    let (a, b) = (t.learned.as_ref()?, tk.learned.as_ref()?);
    match row {
        // `tk` is the far frame for the control (see `evaluate_pairs`).
        Row::CrVsCr | Row::Control => Some((&a.image, &b.depth)),
        Row::CrVsCrSameFrame => Some((&a.image, &a.depth)),
        _ => None,
    }
}

/// The pixel nearest to (x, y) within `DEPTH_SEARCH_PX` (its own rounded pixel first) for which
/// `filled` holds; on ties the first in row order. Keypoints on a sparse LiDAR image often sit
/// between returns, so both ground truth and localisation look around them this way.
pub fn nearest_filled(
    width: u32,
    height: u32,
    x: f32,
    y: f32,
    filled: impl Fn(u32, u32) -> bool,
) -> Option<(u32, u32)> {
    let (cx, cy) = (x.round() as i64, y.round() as i64);
    let mut best: Option<(i64, (u32, u32))> = None;
    for dy in -DEPTH_SEARCH_PX..=DEPTH_SEARCH_PX {
        for dx in -DEPTH_SEARCH_PX..=DEPTH_SEARCH_PX {
            let (px, py) = (cx + dx, cy + dy);
            if px < 0 || py < 0 || px >= width as i64 || py >= height as i64 {
                continue;
            }
            let r = dx * dx + dy * dy;
            if best.is_none_or(|(br, _)| r < br) && filled(px as u32, py as u32) {
                best = Some((r, (px as u32, py as u32)));
            }
        }
    }
    best.map(|(_, p)| p)
}

/// Depth at a keypoint: its own pixel, else the nearest filled one within `DEPTH_SEARCH_PX`.
pub fn depth_at(depth: &DepthMap, x: f32, y: f32) -> Option<f32> {
    nearest_filled(depth.width, depth.height, x, y, |px, py| {
        depth.get(px, py) > 0.0
    })
    .map(|(px, py)| depth.get(px, py))
}

/// Ground-truth error of each match: same frame, the pixel distance; across frames with poses,
/// the second keypoint lifted with its depth, moved into the first frame and projected.
pub fn gt_errors(
    row: Row,
    matches: &[Match],
    t: &EvalFrame,
    tk: &EvalFrame,
    camera: &Camera,
) -> Vec<f64> {
    if !row.across_frames() {
        return matches
            .iter()
            .map(|m| {
                (((m.first.0 - m.second.0) as f64).powi(2)
                    + ((m.first.1 - m.second.1) as f64).powi(2))
                .sqrt()
            })
            .collect();
    }
    let (Some(a), Some(b)) = (t.world_from_camera, tk.world_from_camera) else {
        return Vec::new();
    };
    let first_from_second = a.inverse() * b;
    matches
        .iter()
        .filter_map(|m| {
            let z = depth_at(&tk.depth, m.second.0, m.second.1)?;
            let p = camera
                .unproject(&Point2::new(m.second.0 as f64, m.second.1 as f64), z as f64)
                .ok()?;
            let uv = camera.project(&(first_from_second * p)).ok()?;
            Some(((uv.x - m.first.0 as f64).powi(2) + (uv.y - m.first.1 as f64).powi(2)).sqrt())
        })
        .collect()
}

impl Row {
    /// The detector settings of this row: `settings` for the CR, baseline and control rows,
    /// OpenCV's defaults for the image-vs-image reference row.
    pub fn detector_settings(&self, settings: &DetectorSettings) -> DetectorSettings {
        match self {
            Row::ImageVsImage => DetectorSettings::default(),
            _ => *settings,
        }
    }
}

/// Evaluates one row with one detector on a pair; `settings` apply to every row but the
/// image-vs-image one ([`Row::detector_settings`]).
#[allow(clippy::too_many_arguments)]
pub fn evaluate_pair(
    row: Row,
    detector: Detector,
    settings: &DetectorSettings,
    t: &EvalFrame,
    tk: &EvalFrame,
    camera: &Camera,
    canny: &CannyParams,
) -> Result<PairResult> {
    let (keypoints, matches) = if detector == Detector::Learned {
        let (a, b) = learned_sides(row, t, tk).ok_or(crate::EvalError::Option {
            option: "detector",
            why: format!(
                "learned descriptors need a run with a descriptor head and a CR row, not `{}`",
                row.key()
            ),
        })?;
        let matches = mutual_nearest(&a.descriptors, &b.descriptors, a.dimension)
            .into_iter()
            .map(|(i, j, distance)| Match {
                first: a.keypoints[i],
                second: b.keypoints[j],
                distance,
            })
            .collect();
        ((a.keypoints.len(), b.keypoints.len()), matches)
    } else {
        let (a, b) = sides(row, t, tk, canny);
        let settings = row.detector_settings(settings);
        let (fa, fb) = (
            detect_with(detector, &settings, &a)?,
            detect_with(detector, &settings, &b)?,
        );
        ((fa.len(), fb.len()), match_features(detector, &fa, &fb)?.1)
    };
    let geometry = if row.across_frames() {
        Geometry::Fundamental
    } else {
        Geometry::Homography
    };
    let r = ransac(&matches, geometry)?;
    let mean_descriptor_distance = (!matches.is_empty())
        .then(|| matches.iter().map(|m| m.distance as f64).sum::<f64>() / matches.len() as f64);
    Ok(PairResult {
        first: t.index,
        second: if row.across_frames() || row == Row::Control {
            tk.index
        } else {
            t.index
        },
        row,
        detector,
        keypoints,
        matches: matches.len(),
        inliers: r.inliers.iter().filter(|&&i| i).count(),
        mean_descriptor_distance,
        reprojection_error: r.reprojection_error,
        gt_errors: gt_errors(row, &matches, t, tk, camera),
    })
}

/// The control row's partner of frame `t` among `n` test frames: half the split away (wrapping),
/// so that the two views share no content but the fixed patterns of the sensor set-up.
pub fn control_partner(t: usize, n: usize) -> usize {
    (t + n / 2) % n.max(1)
}

/// Every row of `rows` with ORB and SIFT, and the CR rows with the learned descriptors where
/// the frames have them, on the pairs (t, t + gap) for t below `pairs`, in
/// that order (pair, detector, row); pairs run in parallel.
#[allow(clippy::too_many_arguments)]
pub fn evaluate_pairs(
    frames: &[EvalFrame],
    pairs: usize,
    gap: usize,
    rows: &[Row],
    camera: &Camera,
    canny: &CannyParams,
    settings: &DetectorSettings,
) -> Result<Vec<PairResult>> {
    let per_pair: Vec<Vec<PairResult>> = (0..pairs)
        .into_par_iter()
        .map(|t| {
            let (a, b) = (&frames[t], &frames[t + gap]);
            let far = &frames[control_partner(t, frames.len())];
            let mut out = Vec::with_capacity(2 * rows.len());
            for detector in [Detector::Orb, Detector::Sift, Detector::Learned] {
                for &row in rows {
                    let b = if row == Row::Control { far } else { b };
                    if detector == Detector::Learned && learned_sides(row, a, b).is_none() {
                        continue;
                    }
                    out.push(evaluate_pair(row, detector, settings, a, b, camera, canny)?);
                }
            }
            Ok(out)
        })
        .collect::<Result<_>>()?;
    Ok(per_pair.into_iter().flatten().collect())
}
