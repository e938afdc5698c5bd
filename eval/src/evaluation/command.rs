//! `commonrep eval`: a trained run on the test frames, every row with both detectors, written
//! as a report folder that appears whole or not at all.

use std::path::{Path, PathBuf};

use image::RgbImage;
use opencv::prelude::*;

use commonrep_data::image_io::{check_new_folder, colorize_depth, save_rgb, write_folder_atomic};
use commonrep_data::view::network_depth;
use commonrep_data::{FrameRange, ImageF32};
use commonrep_train::config::{DataSource, DepthCr, ImageCr, LocalMapConfig, ModelConfig};
use commonrep_train::data::{network_camera, open_source, prepare};
use commonrep_train::descriptors::{DescriptorMap, LearnedDescriptors};
use commonrep_train::inference::{Run, INFER_BATCH};
use commonrep_train::plot::{captioned_grid, titled};
use commonrep_train::Backend;

use crate::evaluation::pairs::{
    evaluate_pairs, one_sensor_edges, EvalFrame, LearnedFeatures, LearnedSide, PairResult, Row,
};
use crate::evaluation::report::{json_rows, markdown_table, pairs_csv, summarise, RowSummary};
use crate::matching::{detect_with, match_features, Detector, DetectorSettings};
use crate::report::{report_json, run_sentence};
use crate::ridges::cr_ridges;
use crate::run_data::{commit, grey_rgb, test_data, TestSplit};
use crate::{EvalError, Result};

/// How many pairs to evaluate: at most N (the first of the test frames) or all, written `N` or
/// `all`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PairLimit(pub Option<usize>);

impl std::str::FromStr for PairLimit {
    type Err = EvalError;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "all" => Ok(PairLimit(None)),
            n => n
                .parse()
                .map(|n| PairLimit(Some(n)))
                .map_err(|_| EvalError::Option {
                    option: "pairs",
                    why: format!("`{n}` is not a number or `all`"),
                }),
        }
    }
}

/// Settings of `commonrep eval`.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// At most this many pairs (the first of the split); `None`: all.
    pub pairs: Option<usize>,
    /// Frame gap k of the t vs t+k rows.
    pub gap: usize,
    /// The backend the CRs are computed on.
    pub backend: Backend,
    /// The test frames; default: the run's validation split.
    pub frames: Option<FrameRange>,
    /// CR panels to draw.
    pub panels: usize,
    /// Another data source than the run's (same camera model and size expected).
    pub data: Option<DataSource>,
    /// Score the run on the frames of its training source with this index instead (the fit to
    /// what it trained on, next to the held-out figures).
    pub training_source: Option<usize>,
    /// Detector settings of the CR, baseline and control rows (the image-vs-image row keeps
    /// OpenCV's defaults).
    pub detector_settings: DetectorSettings,
    /// Another depth input than the run's: score the image against these local maps (a run
    /// trained on own scans against the maps it would localise in, or the reverse).
    pub local_map: Option<LocalMapConfig>,
    /// Also match each CR against the frame's training target (diagnostic rows: the target is
    /// made with the true calibration).
    pub target_checks: bool,
    /// Also match each CR against the other sensor's own softened edges (no learning on that
    /// side).
    pub one_side_fixed: bool,
    /// Test-time adaptation: replace the networks' batch norm statistics by those of the test
    /// frames' own inputs (each sensor on its own, no pairing, no weight change) before scoring.
    pub adapt_batch_norm: bool,
    /// Further runs whose CRs are averaged with the run's (an ensemble of independently
    /// trained networks; inputs prepared alike).
    pub ensemble: Vec<PathBuf>,
    /// Test-time flip averaging: each CR is the mean of the CR and the mirrored CR of the
    /// mirrored input.
    pub flip_average: bool,
    /// Each CR thinned to its crests above this fraction of its 99.5th percentile and redrawn
    /// with the training target's profile before the detectors ([`crate::ridges`]); `None`:
    /// the CRs as the networks draw them.
    pub cr_ridges: Option<f32>,
    /// Score the CRs passed through the run's CR refiner (`commonrep descriptors --patch`)
    /// instead of the CRs as drawn, on every CR row and the control; the learned column is
    /// left out (the descriptor head describes the CRs as drawn).
    pub refined: bool,
}

impl Default for EvalOptions {
    fn default() -> Self {
        EvalOptions {
            pairs: Some(100),
            gap: 1,
            backend: Backend::Flex,
            frames: None,
            panels: 3,
            data: None,
            training_source: None,
            detector_settings: DetectorSettings::default(),
            local_map: None,
            target_checks: false,
            one_side_fixed: false,
            adapt_batch_norm: false,
            ensemble: Vec::new(),
            flip_average: false,
            cr_ridges: None,
            refined: false,
        }
    }
}

/// What [`evaluate_run`] wrote into the report folder, for the caller to print.
pub struct EvalReport {
    /// The test sequence's folder or manifest and its frames.
    pub data: PathBuf,
    /// The test frame range.
    pub frames: FrameRange,
    /// Every row per detector, aggregated over the pairs.
    pub rows: Vec<RowSummary>,
    /// Every row and detector on every pair.
    pub results: Vec<PairResult>,
    /// Pairs evaluated.
    pub pairs: usize,
    /// The text of `report.md`.
    pub markdown: String,
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> EvalError + '_ {
    move |e| EvalError::Io {
        path: path.to_path_buf(),
        source: e,
    }
}

/// Input image, colour-mapped depth, CR from the image, CR from the depth (paper fig. 6), each
/// at least 496 pixels wide under a caption.
fn panel(frame: &EvalFrame, max_depth: f32) -> Result<RgbImage> {
    let tiles = [
        (
            grey_rgb(&frame.grey),
            format!("frame {}: camera image (grey)", frame.index),
        ),
        (
            colorize_depth(&frame.depth, max_depth),
            format!("projected LiDAR depth (0 to {max_depth} m, black: no return)"),
        ),
        (
            grey_rgb(&frame.cr_image),
            "CR of the camera image".to_string(),
        ),
        (
            grey_rgb(&frame.cr_depth),
            "CR of the LiDAR depth".to_string(),
        ),
    ];
    Ok(captioned_grid(&tiles, 2)?)
}

/// The matches of a row on a pair drawn side by side (paper fig. 7).
fn match_drawing(
    detector: Detector,
    settings: &DetectorSettings,
    a: &image::GrayImage,
    b: &image::GrayImage,
) -> Result<(RgbImage, usize)> {
    let (fa, fb) = (
        detect_with(detector, settings, a)?,
        detect_with(detector, settings, b)?,
    );
    let (dmatches, _) = match_features(detector, &fa, &fb)?;
    let mut out = opencv::core::Mat::default();
    let (ma, mb) = (crate::cv::gray_to_mat(a)?, crate::cv::gray_to_mat(b)?);
    opencv::features2d::draw_matches_def(
        &ma,
        &fa.keypoints,
        &mb,
        &fb.keypoints,
        &dmatches,
        &mut out,
    )?;
    let (w, h) = (out.cols() as u32, out.rows() as u32);
    // OpenCV draws in BGR.
    let bytes = out.data_bytes()?;
    let rgb: Vec<u8> = bytes
        .chunks_exact(3)
        .flat_map(|p| [p[2], p[1], p[0]])
        .collect();
    let drawing = RgbImage::from_raw(w, h, rgb)
        .ok_or_else(|| EvalError::Mat("match drawing has an unexpected layout".into()))?;
    Ok((drawing, dmatches.len()))
}

/// The report's words on how each CR is made: the run's networks alone, or averaged over an
/// ensemble and/or mirrored inputs, and thinned to its ridges (`ridges`: the fraction and the
/// target's softening sigma).
fn cr_sentence(
    ensemble: &[String],
    flip_average: bool,
    ridges: Option<(f32, f32)>,
    refiner: Option<&LearnedDescriptors>,
    model: &ModelConfig,
) -> String {
    let mut how = if ensemble.is_empty() {
        "CRs: the run's networks".to_string()
    } else {
        format!(
            "CRs: the mean of {} runs' networks (this run and {})",
            ensemble.len() + 1,
            ensemble.join(", ")
        )
    };
    if flip_average {
        how.push_str(", each averaged with its mirrored input's mirrored CR");
    }
    if model.image_cr == ImageCr::CannyGated {
        how.push_str("; the image CR gates the image's own soft Canny edges (`model.image_cr`)");
    }
    if model.depth_cr == DepthCr::DepthEdges {
        how.push_str(
            "; the depth CR is the depth input's own soft discontinuities, no network (`model.depth_cr`)",
        );
    }
    if let Some((fraction, sigma)) = ridges {
        how.push_str(&format!(
            "; each CR thinned to its crests above {fraction} of its {} quantile and redrawn with the target's profile (sigma {sigma} px) before the detectors",
            crate::ridges::RIDGE_REFERENCE_QUANTILE
        ));
    }
    if let Some(r) = refiner {
        how.push_str(&format!(
            "; each CR then passed through the run's {} and stretched from its {} to its {} quantile onto [0, 1] before the detectors (`eval --refined`)",
            r.record,
            commonrep_train::descriptors::REFINED_LOW_QUANTILE,
            commonrep_train::descriptors::REFINED_HIGH_QUANTILE
        ));
    }
    how
}

/// The report's sentence on the learned column, empty without a descriptor head.
fn learned_sentence(head: Option<&LearnedDescriptors>, run_dir: &Path) -> String {
    match head {
        None => String::new(),
        Some(h) => format!(
            " Learned: ORB's keypoints of each CR (the settings above) described by the run's {} ({}), matched by mutual nearest neighbour in L2; the CR rows and the control only.",
            h.record,
            commonrep_train::descriptors::descriptor_dir(run_dir).display()
        ),
    }
}

/// The report's sentence on the detector settings.
fn settings_sentence(settings: &DetectorSettings) -> String {
    if settings.is_default() {
        format!("Detectors: OpenCV's defaults on every row ({settings}).")
    } else {
        format!(
            "Detectors: {settings} on every CR, baseline and control row; OpenCV's defaults on the image-vs-image row."
        )
    }
}

/// ORB's keypoints of a CR (the CR rows' settings) with the learned descriptor of each, read
/// from the CR's descriptor map at the keypoint's pixel.
fn learned_side(
    cr: &ImageF32,
    map: &DescriptorMap,
    settings: &DetectorSettings,
) -> Result<LearnedSide> {
    let features = detect_with(Detector::Orb, settings, &cr.to_gray8())?;
    let mut keypoints = Vec::with_capacity(features.len());
    let mut descriptors = Vec::with_capacity(features.len() * map.dimension);
    for k in features.keypoints.iter() {
        let p = k.pt();
        keypoints.push((p.x, p.y));
        descriptors.extend(map.at(p.x, p.y));
    }
    Ok(LearnedSide {
        keypoints,
        descriptors,
        dimension: map.dimension,
    })
}

/// The CR pairs of one size passed through a CR refiner, each side as the other.
fn refined_crs(
    refiner: &LearnedDescriptors,
    crs: Vec<(ImageF32, ImageF32)>,
) -> Result<Vec<(ImageF32, ImageF32)>> {
    let images: Vec<&ImageF32> = crs.iter().map(|c| &c.0).collect();
    let depths: Vec<&ImageF32> = crs.iter().map(|c| &c.1).collect();
    Ok(refiner
        .refine(&images)?
        .into_iter()
        .zip(refiner.refine(&depths)?)
        .collect())
}

/// The learned features of CR pairs of one size, `None` each without a head.
fn learned_features(
    head: Option<&LearnedDescriptors>,
    crs: &[(ImageF32, ImageF32)],
    settings: &DetectorSettings,
) -> Result<Vec<Option<LearnedFeatures>>> {
    let Some(head) = head else {
        return Ok(vec![None; crs.len()]);
    };
    let images: Vec<&ImageF32> = crs.iter().map(|c| &c.0).collect();
    let depths: Vec<&ImageF32> = crs.iter().map(|c| &c.1).collect();
    let maps = head
        .describe(&images)?
        .into_iter()
        .zip(head.describe(&depths)?);
    crs.iter()
        .zip(maps)
        .map(|((image, depth), (image_map, depth_map))| {
            Ok(Some(LearnedFeatures {
                image: learned_side(image, &image_map, settings)?,
                depth: learned_side(depth, &depth_map, settings)?,
            }))
        })
        .collect()
}

/// Evaluates `run_dir` and writes the report into `out` (which must not exist or be empty).
pub fn evaluate_run(run_dir: &Path, options: &EvalOptions, out: &Path) -> Result<EvalReport> {
    check_new_folder(out)?;
    if options.gap == 0 {
        return Err(EvalError::Option {
            option: "gap",
            why: "must be at least 1".into(),
        });
    }
    options.detector_settings.check()?;
    if let Some(f) = options.cr_ridges {
        if !(f.is_finite() && f > 0.0 && f < 1.0) {
            return Err(EvalError::Option {
                option: "cr_ridges",
                why: format!("must be above 0 and below 1, got {f}"),
            });
        }
    }
    let mut run = Run::open(run_dir, options.backend)?;
    for member in &options.ensemble {
        run.add_member(member)?;
    }
    run.set_flip_average(options.flip_average);
    if options.adapt_batch_norm && !run.has_batch_norm() {
        return Err(EvalError::Option {
            option: "adapt_batch_norm",
            why: "needs networks with batch norm (`model.batch_norm = true`); this run's have none"
                .into(),
        });
    }
    let (split, split_label) = match (options.training_source, &options.data) {
        (Some(_), Some(_)) => return Err(EvalError::Conflict("training_source", "data")),
        (Some(k), None) => (
            TestSplit::Training(k),
            format!("training source {k}: frames the run trained on"),
        ),
        (None, Some(data)) => (
            TestSplit::Validation(Some(data)),
            "a data override".to_string(),
        ),
        (None, None) => (
            TestSplit::Validation(None),
            "the run's validation split".to_string(),
        ),
    };
    let (mut data, source, range) = test_data(&run, split, options.frames)?;
    if let Some(map) = &options.local_map {
        if let Some((key, why)) = map.problem() {
            return Err(match key {
                "radius" => EvalError::Option {
                    option: "local_map_radius",
                    why,
                },
                _ => EvalError::Option {
                    option: "local_map_without_own_scan",
                    why: "leaves an empty map: it needs a local map radius of at least 1".into(),
                },
            });
        }
        data.local_map = map.clone();
    }
    let depth_input = data.local_map.describe();
    let data = &data;
    let seq = open_source(&source)?;
    let camera = network_camera(&seq, data, &source)?;
    let prepared = prepare(&seq, data, &source, range)?;
    let available = prepared.len().saturating_sub(options.gap);
    // `pairs` is "at most N": a short split is evaluated whole, and the report says how many.
    let pairs = options.pairs.map_or(available, |n| n.min(available));
    if pairs == 0 {
        return Err(EvalError::NoPairs {
            frames: prepared.len(),
            range: range.to_string(),
            gap: options.gap,
        });
    }
    let batch_norm = if options.adapt_batch_norm {
        let images: Vec<_> = prepared.iter().map(|p| p.camera_input()).collect();
        let depths: Vec<&ImageF32> = prepared.iter().map(|p| &p.depth).collect();
        run.recalibrate_batch_norm(&images, &depths)?;
        format!(
            "recomputed from the inputs of these {} test frames, each sensor on its own (test-time adaptation)",
            prepared.len()
        )
    } else {
        "the run's, from training".to_string()
    };
    let ensemble: Vec<String> = options
        .ensemble
        .iter()
        .map(|p| p.display().to_string())
        .collect();
    let canny = data.canny.params();
    let target = data.target.params();
    let refiner = if options.refined {
        Some(
            LearnedDescriptors::open_refiner(run_dir, options.backend)?.ok_or_else(|| {
                EvalError::Option {
                    option: "refined",
                    why: format!(
                        "{} has no CR refiner; train one with `commonrep descriptors --run {} --patch 13 \
                         --dilations 1,2,4 --jitter 1.0` (docs/manual.md, \"CR refiner\")",
                        run_dir.display(),
                        run_dir.display()
                    ),
                }
            })?,
        )
    } else {
        None
    };
    let crs_made = cr_sentence(
        &ensemble,
        options.flip_average,
        options.cr_ridges.map(|f| (f, target.soft_sigma)),
        refiner.as_ref(),
        &run.config.model,
    );
    // The descriptor head describes the CRs as drawn, not refined ones.
    let head = match refiner {
        Some(_) => None,
        None => LearnedDescriptors::open(run_dir, options.backend)?,
    };
    let settings = &options.detector_settings;
    let mut frames = Vec::with_capacity(prepared.len());
    let mut prepared = prepared.into_iter().peekable();
    while prepared.peek().is_some() {
        let chunk: Vec<_> = prepared.by_ref().take(INFER_BATCH).collect();
        let crs: Vec<(ImageF32, ImageF32)> = run
            .frame_crs(&chunk)?
            .into_iter()
            .map(|(cr_image, cr_depth)| match options.cr_ridges {
                Some(f) => (
                    cr_ridges(&cr_image, f, target.soft_sigma),
                    cr_ridges(&cr_depth, f, target.soft_sigma),
                ),
                None => (cr_image, cr_depth),
            })
            .collect();
        let crs = match &refiner {
            Some(r) => refined_crs(r, crs)?,
            None => crs,
        };
        let learned = learned_features(head.as_ref(), &crs, settings)?;
        for ((p, (cr_image, cr_depth)), learned) in chunk.into_iter().zip(crs).zip(learned) {
            let seen = network_depth(&p.metric_depth, data.densify);
            let (image_edges, depth_edges) = one_sensor_edges(&p.image, &seen, &canny, &target);
            frames.push(EvalFrame {
                image_edges,
                depth_edges,
                index: range.start + frames.len(),
                cr_image,
                cr_depth,
                target: p.edges,
                grey: p.image,
                depth_input: p.depth,
                depth: p.metric_depth,
                world_from_camera: p.world_from_camera,
                learned,
            });
        }
    }
    let mut rows = Row::ALL.to_vec();
    if options.target_checks {
        rows.extend(Row::TARGET_CHECKS);
    }
    if options.one_side_fixed {
        rows.extend(Row::ONE_SIDE_FIXED);
    }
    let results = evaluate_pairs(
        &frames,
        pairs,
        options.gap,
        &rows,
        &camera,
        &canny,
        settings,
    )?;
    let rows = summarise(&results);
    let pairs_asked = match options.pairs {
        Some(n) if n > available => format!("{n} asked, {available} available"),
        Some(n) => format!("the first {n} of {available}"),
        None => format!("all {available}"),
    };
    let commit = commit();
    let table = markdown_table(&rows);
    let markdown = format!(
        "# commonrep evaluation\n\n{}, {pairs} pairs of frames t and t+{} ({pairs_asked}) from {} frames {range} ({split_label}), on {}; depth input: {depth_input}; batch norm statistics: {batch_norm}; {crs_made}.\n\n{table}\n\
         Distances are mean descriptor distances of the cross-checked matches divided by the image-vs-image row's (paper table 1). \
         Reprojection error: mean over RANSAC inliers under the fitted model (homography for t vs t, fundamental matrix for t vs t+k), 3 px threshold. \
         Ground-truth error: pixel distance for t vs t; for t vs t+k the depth-side keypoint lifted with its depth, moved with the relative pose and projected (only where poses are known). \
         Correct: ground-truth error under 3 px. {}{}\n\nCommit {}.\n",
        run_sentence(run_dir, &run.config),
        options.gap,
        seq.name,
        options.backend,
        settings_sentence(settings),
        learned_sentence(head.as_ref(), run_dir),
        commit
    );
    let json = report_json(
        run_dir,
        &run.config,
        &commit,
        &seq.source,
        &range.to_string(),
        &options.backend.to_string(),
        [
            ("split", split_label.clone().into()),
            ("pairs", pairs.into()),
            ("pairs_asked", options.pairs.into()),
            ("pairs_available", available.into()),
            ("gap", options.gap.into()),
            ("local_map_radius", data.local_map.radius.into()),
            ("local_map_own_scan", data.local_map.own_scan.into()),
            ("adapt_batch_norm", options.adapt_batch_norm.into()),
            ("ensemble", ensemble.into()),
            ("flip_average", options.flip_average.into()),
            ("cr_ridges", options.cr_ridges.into()),
            (
                "refiner",
                refiner
                    .as_ref()
                    .map(|r| serde_json::to_value(&r.record))
                    .transpose()
                    .map_err(|e| EvalError::Mat(format!("the refiner's record: {e}")))?
                    .into(),
            ),
            ("orb_features", settings.orb_features.into()),
            ("orb_patch_size", settings.orb_patch_size.into()),
            (
                "sift_contrast_threshold",
                settings.sift_contrast_threshold.into(),
            ),
            (
                "descriptor_head",
                head.as_ref()
                    .map(|h| serde_json::to_value(&h.record))
                    .transpose()
                    .map_err(|e| EvalError::Mat(format!("the descriptor head's record: {e}")))?
                    .into(),
            ),
            ("rows", json_rows(&rows)),
        ],
    )?;
    write_folder_atomic(out, |tmp| -> Result<()> {
        crate::report::write_texts(tmp, &markdown, &json, "pairs.csv", &pairs_csv(&results))?;
        for (i, f) in frames.iter().take(options.panels).enumerate() {
            save_rgb(
                &tmp.join(format!("cr_panel_{i}.png")),
                &panel(f, data.max_depth)?,
            )?;
        }
        let (a, b) = (&frames[0], &frames[options.gap]);
        for detector in [Detector::Orb, Detector::Sift] {
            let (img, n) = match_drawing(
                detector,
                settings,
                &a.cr_image.to_gray8(),
                &b.cr_depth.to_gray8(),
            )?;
            let title = format!(
                "{} on the CRs: image of frame {} (left), depth of frame {} (right): {n} cross-checked matches",
                detector.name(),
                a.index,
                b.index
            );
            let img = titled(&img, &title, a.cr_image.width)?;
            save_rgb(
                &tmp.join(format!("matches_{}.png", detector.name().to_lowercase())),
                &img,
            )?;
        }
        let curve = run_dir.join(commonrep_train::training::CURVE_FILE);
        if curve.is_file() {
            std::fs::copy(&curve, tmp.join("loss.png")).map_err(io(&curve))?;
        }
        Ok(())
    })?;
    Ok(EvalReport {
        data: seq.source.clone(),
        frames: range,
        rows,
        results,
        pairs,
        markdown,
    })
}
