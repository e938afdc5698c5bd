//! Feature matching through OpenCV (docs/architecture.md, "Evaluation metrics"): ORB (500 features) or SIFT (defaults),
//! brute-force matching with cross-check (Hamming / L2), and RANSAC with a 3 px threshold under a
//! homography or a fundamental matrix. The CR and baseline rows may use [`DetectorSettings`]
//! other than OpenCV's defaults; the image-vs-image row always keeps the defaults.

use image::GrayImage;
use opencv::calib3d;
use opencv::core::{DMatch, KeyPoint, Mat, Point2f, Vector, NORM_HAMMING, NORM_L2};
use opencv::features2d::{BFMatcher, ORB, SIFT};
use opencv::prelude::*;

use crate::cv::gray_to_mat;
use crate::Result;

/// RANSAC inlier threshold in pixels.
pub const RANSAC_THRESHOLD_PX: f64 = 3.0;
const FUNDAMENTAL_CONFIDENCE: f64 = 0.99;
const FUNDAMENTAL_MAX_ITERS: i32 = 2000;

/// A feature detector with its descriptor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Detector {
    /// ORB with OpenCV's defaults (500 features), binary descriptors matched by Hamming distance.
    Orb,
    /// SIFT with OpenCV's defaults, float descriptors matched by L2 distance.
    Sift,
    /// ORB's keypoints (the row's settings) described by a run's learned descriptor head
    /// (`commonrep descriptors`), matched by mutual nearest neighbour in L2: only the CR rows,
    /// and only for a run that has a head.
    Learned,
}

/// `orb` or `sift`, as the commands take them.
impl std::str::FromStr for Detector {
    type Err = crate::EvalError;
    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "orb" => Ok(Detector::Orb),
            "sift" => Ok(Detector::Sift),
            _ => Err(crate::EvalError::UnknownChoice {
                what: "detector",
                value: s.into(),
                choices: "orb or sift",
            }),
        }
    }
}

impl Detector {
    /// The detector's name in reports (`ORB`, `SIFT`).
    pub fn name(&self) -> &'static str {
        match self {
            Detector::Orb => "ORB",
            Detector::Sift => "SIFT",
            Detector::Learned => "learned",
        }
    }
}

/// OpenCV's ORB feature budget.
pub const ORB_DEFAULT_FEATURES: usize = 500;
/// OpenCV's SIFT contrast threshold.
pub const SIFT_DEFAULT_CONTRAST_THRESHOLD: f64 = 0.04;
/// OpenCV's ORB patch size, which is also its default edge threshold (the border, in pixels of
/// each pyramid level, where ORB finds no keypoints).
pub const ORB_DEFAULT_PATCH_SIZE: usize = 31;
/// The range of ORB patch sizes a setting may ask for: below 7 pixels a BRIEF test pair has
/// almost no room, past 63 a 144-pixel-high frame has no row left for a keypoint.
pub const ORB_PATCH_SIZES: std::ops::RangeInclusive<usize> = 7..=63;
/// The most ORB features a setting may ask for: past this the cross-checked brute-force matcher
/// (quadratic in the features) dominates an evaluation for no measurable gain.
pub const ORB_MAX_FEATURES: usize = 20_000;

/// The detector settings that may differ from OpenCV's defaults. CRs are soft, low-contrast
/// images: SIFT's default contrast threshold drops most of their extrema, ORB's budget of 500
/// is spent on the strongest corners wherever they are, and ORB's 31-pixel border keeps its
/// keypoints out of 62 of a 144-pixel-high frame's rows (at the finest level; more at coarser
/// ones), where the kerb and the lower outlines of cars lie. Every other setting stays OpenCV's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectorSettings {
    /// ORB's feature budget (`nfeatures`).
    pub orb_features: usize,
    /// SIFT's contrast threshold (`contrastThreshold`), on intensities in [0, 1].
    pub sift_contrast_threshold: f64,
    /// ORB's patch size (`patchSize`, the side of the patch its descriptor samples), which
    /// also sets its border (`edgeThreshold`), as OpenCV's defaults (31, 31) are equal.
    pub orb_patch_size: usize,
}

impl Default for DetectorSettings {
    /// OpenCV's defaults.
    fn default() -> Self {
        DetectorSettings {
            orb_features: ORB_DEFAULT_FEATURES,
            sift_contrast_threshold: SIFT_DEFAULT_CONTRAST_THRESHOLD,
            orb_patch_size: ORB_DEFAULT_PATCH_SIZE,
        }
    }
}

impl DetectorSettings {
    /// Whether these are OpenCV's defaults.
    pub fn is_default(&self) -> bool {
        *self == DetectorSettings::default()
    }

    /// Rejects values OpenCV would reject or that make no sense, naming the setting.
    pub fn check(&self) -> Result<()> {
        if !(1..=ORB_MAX_FEATURES).contains(&self.orb_features) {
            return Err(crate::EvalError::Option {
                option: "orb_features",
                why: format!(
                    "must be between 1 and {ORB_MAX_FEATURES}, got {}",
                    self.orb_features
                ),
            });
        }
        if !ORB_PATCH_SIZES.contains(&self.orb_patch_size) {
            return Err(crate::EvalError::Option {
                option: "orb_patch_size",
                why: format!(
                    "must be between {} and {}, got {}",
                    ORB_PATCH_SIZES.start(),
                    ORB_PATCH_SIZES.end(),
                    self.orb_patch_size
                ),
            });
        }
        let c = self.sift_contrast_threshold;
        if !(c.is_finite() && c > 0.0 && c < 1.0) {
            return Err(crate::EvalError::Option {
                option: "sift_contrast_threshold",
                why: format!("must be above 0 and below 1, got {c}"),
            });
        }
        Ok(())
    }
}

impl std::fmt::Display for DetectorSettings {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "ORB {} features, ORB patch size {}, SIFT contrast threshold {}",
            self.orb_features, self.orb_patch_size, self.sift_contrast_threshold
        )
    }
}

/// Keypoints and their descriptors in one image.
pub struct Features {
    /// The keypoints, positions in pixels.
    pub keypoints: Vector<KeyPoint>,
    /// One descriptor row per keypoint.
    pub descriptors: Mat,
}

impl Features {
    /// Number of keypoints.
    pub fn len(&self) -> usize {
        self.keypoints.len()
    }

    /// Whether no keypoint was found.
    pub fn is_empty(&self) -> bool {
        self.keypoints.is_empty()
    }
}

/// Detects keypoints in `image` and computes their descriptors, with OpenCV's default settings.
pub fn detect(detector: Detector, image: &GrayImage) -> Result<Features> {
    detect_with(detector, &DetectorSettings::default(), image)
}

/// Detects keypoints in `image` and computes their descriptors, with `settings` (OpenCV's
/// defaults for everything they do not name).
pub fn detect_with(
    detector: Detector,
    settings: &DetectorSettings,
    image: &GrayImage,
) -> Result<Features> {
    settings.check()?;
    let mat = gray_to_mat(image)?;
    let mut keypoints = Vector::<KeyPoint>::new();
    let mut descriptors = Mat::default();
    let no_mask = Mat::default();
    match detector {
        Detector::Orb => {
            // OpenCV's defaults but for the budget and the patch (checked above to fit an i32).
            let patch = settings.orb_patch_size as i32;
            let mut orb = ORB::create(
                settings.orb_features as i32,
                1.2,
                8,
                patch,
                0,
                2,
                opencv::features2d::ORB_ScoreType::HARRIS_SCORE,
                patch,
                20,
            )?;
            orb.detect_and_compute_def(&mat, &no_mask, &mut keypoints, &mut descriptors)?
        }
        Detector::Sift => {
            let mut sift = SIFT::create(0, 3, settings.sift_contrast_threshold, 10.0, 1.6)?;
            sift.detect_and_compute_def(&mat, &no_mask, &mut keypoints, &mut descriptors)?
        }
        Detector::Learned => {
            return Err(crate::EvalError::Option {
                option: "detector",
                why: "learned descriptors come from a run's descriptor head, not from an image"
                    .into(),
            })
        }
    }
    Ok(Features {
        keypoints,
        descriptors,
    })
}

/// One cross-checked match: keypoint positions in the first and second image, and the
/// descriptor distance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Match {
    /// Keypoint in the first (query) image, (x, y) pixels.
    pub first: (f32, f32),
    /// Keypoint in the second image, (x, y) pixels.
    pub second: (f32, f32),
    /// Descriptor distance (Hamming for ORB, L2 for SIFT).
    pub distance: f32,
}

/// Brute-force matching with cross-check; `first` is the query image.
pub fn match_features(
    detector: Detector,
    first: &Features,
    second: &Features,
) -> Result<(Vector<DMatch>, Vec<Match>)> {
    if first.is_empty() || second.is_empty() {
        return Ok((Vector::new(), Vec::new()));
    }
    let norm = match detector {
        Detector::Orb => NORM_HAMMING,
        Detector::Sift | Detector::Learned => NORM_L2,
    };
    let matcher = BFMatcher::create(norm, true)?;
    let mut dmatches = Vector::<DMatch>::new();
    matcher.train_match_def(&first.descriptors, &second.descriptors, &mut dmatches)?;
    let mut matches = Vec::with_capacity(dmatches.len());
    for m in dmatches.iter() {
        let a = first.keypoints.get(m.query_idx as usize)?.pt();
        let b = second.keypoints.get(m.train_idx as usize)?.pt();
        matches.push(Match {
            first: (a.x, a.y),
            second: (b.x, b.y),
            distance: m.distance,
        });
    }
    Ok((dmatches, matches))
}

/// Mutual nearest neighbours in L2 between two sets of descriptors of length `dimension`
/// (row-major): `(i, j, distance)` where row `j` of `second` is the nearest to row `i` of
/// `first` and the reverse, in the order of `first`; ties go to the lower index, as in
/// OpenCV's cross-checked brute-force matcher.
pub fn mutual_nearest(first: &[f32], second: &[f32], dimension: usize) -> Vec<(usize, usize, f32)> {
    if dimension == 0 {
        return Vec::new();
    }
    let (a, b): (Vec<&[f32]>, Vec<&[f32]>) = (
        first.chunks_exact(dimension).collect(),
        second.chunks_exact(dimension).collect(),
    );
    if a.is_empty() || b.is_empty() {
        return Vec::new();
    }
    let d2 =
        |x: &[f32], y: &[f32]| -> f32 { x.iter().zip(y).map(|(p, q)| (p - q) * (p - q)).sum() };
    let nearest = |x: &[f32], set: &[&[f32]]| -> (usize, f32) {
        let mut best = (0, f32::INFINITY);
        for (j, y) in set.iter().enumerate() {
            let d = d2(x, y);
            if d < best.1 {
                best = (j, d);
            }
        }
        best
    };
    let back: Vec<usize> = b.iter().map(|y| nearest(y, &a).0).collect();
    a.iter()
        .enumerate()
        .filter_map(|(i, x)| {
            let (j, d) = nearest(x, &b);
            (back[j] == i).then(|| (i, j, d.sqrt()))
        })
        .collect()
}

/// The geometric model RANSAC fits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Geometry {
    /// The same view (or a planar / rotation-only change).
    Homography,
    /// Two views with real motion between them.
    Fundamental,
}

/// What RANSAC kept.
#[derive(Debug, Clone, PartialEq)]
pub struct RansacResult {
    /// Whether each match is an inlier, in the order of the matches.
    pub inliers: Vec<bool>,
    /// Mean reprojection error over the inliers under the fitted model (the paper's column):
    /// transfer error for a homography, distance to the epipolar line for a fundamental matrix.
    pub reprojection_error: Option<f64>,
}

fn points(matches: &[Match], first: bool) -> Vector<Point2f> {
    matches
        .iter()
        .map(|m| {
            let (x, y) = if first { m.first } else { m.second };
            Point2f::new(x, y)
        })
        .collect()
}

/// Fits the model with RANSAC; too few matches (4 for a homography, 8 for a fundamental
/// matrix) or a degenerate fit give no inliers.
pub fn ransac(matches: &[Match], geometry: Geometry) -> Result<RansacResult> {
    let needed = match geometry {
        Geometry::Homography => 4,
        Geometry::Fundamental => 8,
    };
    let none = RansacResult {
        inliers: vec![false; matches.len()],
        reprojection_error: None,
    };
    if matches.len() < needed {
        return Ok(none);
    }
    let (a, b) = (points(matches, true), points(matches, false));
    let mut mask = Mat::default();
    let model = match geometry {
        Geometry::Homography => {
            calib3d::find_homography(&a, &b, &mut mask, calib3d::RANSAC, RANSAC_THRESHOLD_PX)?
        }
        Geometry::Fundamental => calib3d::find_fundamental_mat(
            &a,
            &b,
            calib3d::FM_RANSAC,
            RANSAC_THRESHOLD_PX,
            FUNDAMENTAL_CONFIDENCE,
            FUNDAMENTAL_MAX_ITERS,
            &mut mask,
        )?,
    };
    if model.rows() != 3 || model.cols() != 3 || mask.empty() {
        return Ok(none);
    }
    let mut m = [[0f64; 3]; 3];
    for (r, row) in m.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = *model.at_2d::<f64>(r as i32, c as i32)?;
        }
    }
    let flags = mask.data_bytes()?;
    let inliers: Vec<bool> = flags.iter().map(|&f| f != 0).collect();
    let mut sum = 0.0;
    let mut n = 0usize;
    for (mt, &inlier) in matches.iter().zip(&inliers) {
        if !inlier {
            continue;
        }
        let (x, y) = (mt.first.0 as f64, mt.first.1 as f64);
        let (u, v) = (mt.second.0 as f64, mt.second.1 as f64);
        let l = [
            m[0][0] * x + m[0][1] * y + m[0][2],
            m[1][0] * x + m[1][1] * y + m[1][2],
            m[2][0] * x + m[2][1] * y + m[2][2],
        ];
        let e = match geometry {
            Geometry::Homography => ((l[0] / l[2] - u).powi(2) + (l[1] / l[2] - v).powi(2)).sqrt(),
            // l = F x is the epipolar line of x in the second image.
            Geometry::Fundamental => {
                (l[0] * u + l[1] * v + l[2]).abs() / (l[0] * l[0] + l[1] * l[1]).sqrt()
            }
        };
        if e.is_finite() {
            sum += e;
            n += 1;
        }
    }
    Ok(RansacResult {
        inliers,
        reprojection_error: (n > 0).then(|| sum / n as f64),
    })
}
