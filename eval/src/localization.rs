//! `commonrep localize`: a trained run localises the test frames' cameras in their LiDAR maps
//! from perturbed priors, with the CR and the no-learning baselines, and writes a report folder
//! (Markdown, JSON, per-frame CSV, figures) that appears whole or not at all.

use std::fmt::Write as _;
use std::path::Path;

use image::{Rgb, RgbImage};
use nalgebra::Isometry3;

use commonrep_data::image_io::{check_new_folder, overlay_depth, save_rgb, write_folder_atomic};
use commonrep_data::preprocess::DepthEncoding;
use commonrep_data::sampler::SplitMix64;
use commonrep_data::{DepthRange, FrameRange, ImageF32};
use commonrep_train::config::DataSource;
use commonrep_train::data::{network_camera, open_source, prepare};
use commonrep_train::inference::Run;
use commonrep_train::plot::line;
use commonrep_train::Backend;

use crate::localize::{
    build_map, draw_perturbation, localize_frame, perturbed_prior, render, Failure,
    FrameLocalization, Lifting, LocalizeInput, Method, PlausibilityGate, WITHIN_ROTATION_DEG,
    WITHIN_TRANSLATION_M,
};
use crate::matching::Detector;
use crate::pipeline::{commit, grey_rgb, test_data, TestSplit};
use crate::report::{mean, median};
use crate::{EvalError, Result};

/// DESIGN section 7's default perturbation limits, per axis.
pub const DEFAULT_MAX_TRANSLATION_M: f64 = 2.0;
pub const DEFAULT_MAX_ROTATION_DEG: f64 = 10.0;

#[derive(Debug, Clone)]
pub struct LocalizeOptions {
    /// Test frames (default: the run's validation split).
    pub range: Option<FrameRange>,
    /// Localise only the first N test frames; `None`: all.
    pub frames: Option<usize>,
    /// Another data source than the run's (same camera model and size expected).
    pub data: Option<DataSource>,
    pub max_translation: f64,
    pub max_rotation_deg: f64,
    /// Rounds of render, match, PnP (at least 1).
    pub iterations: usize,
    pub detector: Detector,
    pub seed: u64,
    /// Map mode: merge the scans of this many frames on each side (needs poses); 0: the
    /// frame's own scan.
    pub map_radius: usize,
    pub backend: Backend,
    /// The plausibility gate's margin over the priors' reach (0: no gate).
    pub gate_factor: f64,
    pub gate_min_inliers: usize,
    pub lifting: Lifting,
}

/// The gate's default margin over the farthest prior.
pub const DEFAULT_GATE_FACTOR: f64 = 1.25;
/// The gate's default least number of PnP inliers.
pub const DEFAULT_GATE_MIN_INLIERS: usize = 10;

impl Default for LocalizeOptions {
    fn default() -> Self {
        LocalizeOptions {
            range: None,
            frames: None,
            data: None,
            max_translation: DEFAULT_MAX_TRANSLATION_M,
            max_rotation_deg: DEFAULT_MAX_ROTATION_DEG,
            iterations: 3,
            detector: Detector::Orb,
            seed: 0,
            map_radius: 0,
            backend: Backend::Flex,
            gate_factor: DEFAULT_GATE_FACTOR,
            gate_min_inliers: DEFAULT_GATE_MIN_INLIERS,
            lifting: Lifting::Nearest,
        }
    }
}

/// One method at one stage (0: the prior, k: after iteration k), over the frames.
#[derive(Debug, Clone, PartialEq)]
pub struct StageSummary {
    pub method: Method,
    pub stage: usize,
    pub frames: usize,
    pub localised: usize,
    pub too_few_matches: usize,
    pub pnp_failed: usize,
    /// PnP answers the plausibility gate rejected.
    pub rejected: usize,
    pub translation_median: Option<f64>,
    pub translation_mean: Option<f64>,
    pub rotation_median: Option<f64>,
    pub rotation_mean: Option<f64>,
    /// Share of all frames (failures count as outside) within 0.5 m and 2 degrees.
    pub share_within: f64,
}

/// One localised frame: its index and every method's result.
#[derive(Debug, Clone)]
pub struct FrameResult {
    pub frame: usize,
    pub map_points: usize,
    pub map_scans: usize,
    /// Median distance from the neighbouring scans to the frame's own scan (map mode), m.
    pub map_agreement_m: Option<f64>,
    pub results: Vec<FrameLocalization>,
}

pub struct LocalizeReport {
    pub frames: Vec<FrameResult>,
    pub summaries: Vec<StageSummary>,
    pub markdown: String,
}

/// Summaries of every method and stage (the prior once, under the first method's results).
pub fn summarise(frames: &[FrameResult], iterations: usize) -> Vec<StageSummary> {
    let mut out = Vec::new();
    for method in Method::ALL {
        let results: Vec<&FrameLocalization> = frames
            .iter()
            .flat_map(|f| f.results.iter().filter(|r| r.method == method))
            .collect();
        if results.is_empty() {
            continue;
        }
        for stage in 0..=iterations {
            let errors: Vec<_> = results
                .iter()
                .filter_map(|r| r.error_after(stage))
                .collect();
            let failures: Vec<Failure> = results
                .iter()
                .filter_map(|r| r.failure_after(stage))
                .collect();
            let t: Vec<f64> = errors.iter().map(|e| e.translation_m).collect();
            let r: Vec<f64> = errors.iter().map(|e| e.rotation_deg).collect();
            out.push(StageSummary {
                method,
                stage,
                frames: results.len(),
                localised: errors.len(),
                too_few_matches: failures
                    .iter()
                    .filter(|&&f| f == Failure::TooFewMatches)
                    .count(),
                pnp_failed: failures
                    .iter()
                    .filter(|&&f| f == Failure::PnpFailed)
                    .count(),
                rejected: failures
                    .iter()
                    .filter(|&&f| f == Failure::Implausible)
                    .count(),
                translation_mean: mean(t.iter().copied()),
                translation_median: median(t),
                rotation_mean: mean(r.iter().copied()),
                rotation_median: median(r),
                share_within: errors.iter().filter(|e| e.within()).count() as f64
                    / results.len() as f64,
            });
        }
    }
    out
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "-".into(), |v| format!("{v:.digits$}"))
}

/// The summary table: the prior once, then every method after each iteration.
pub fn markdown_table(summaries: &[StageSummary]) -> String {
    let mut s = String::from(
        "| method | after | localised | failures (too few matches / PnP / gate) | translation median / mean (m) | rotation median / mean (deg) | within 0.5 m and 2 deg |\n\
         |---|---|---|---|---|---|---|\n",
    );
    let mut prior_written = false;
    for r in summaries {
        if r.stage == 0 {
            if prior_written {
                continue;
            }
            prior_written = true;
        }
        let (label, after) = if r.stage == 0 {
            ("prior (no correction)", "-".to_string())
        } else {
            (r.method.label(), format!("iteration {}", r.stage))
        };
        let _ = writeln!(
            s,
            "| {label} | {after} | {} of {} | {} / {} / {} | {} / {} | {} / {} | {:.0} % |",
            r.localised,
            r.frames,
            r.too_few_matches,
            r.pnp_failed,
            r.rejected,
            opt(r.translation_median, 3),
            opt(r.translation_mean, 3),
            opt(r.rotation_median, 2),
            opt(r.rotation_mean, 2),
            100.0 * r.share_within
        );
    }
    s
}

pub fn frames_csv(frames: &[FrameResult]) -> String {
    let mut s = String::from(
        "frame,method,after_iteration,translation_error_m,rotation_error_deg,matches,correspondences,pnp_inliers,pose_taken,failure\n",
    );
    for f in frames {
        for r in &f.results {
            let _ = writeln!(
                s,
                "{},{},0,{:.6},{:.6},,,,,",
                f.frame,
                r.method.key(),
                r.prior_error.translation_m,
                r.prior_error.rotation_deg
            );
            for (k, it) in r.iterations.iter().enumerate() {
                let (t, rot) = it.error.map_or((String::new(), String::new()), |e| {
                    (
                        format!("{:.6}", e.translation_m),
                        format!("{:.6}", e.rotation_deg),
                    )
                });
                let _ = writeln!(
                    s,
                    "{},{},{},{t},{rot},{},{},{},{},{}",
                    f.frame,
                    r.method.key(),
                    k + 1,
                    it.matches,
                    it.correspondences,
                    it.inliers,
                    it.taken,
                    it.failure.map_or("", |f| f.key())
                );
            }
        }
    }
    s
}

fn json_summaries(summaries: &[StageSummary]) -> serde_json::Value {
    serde_json::Value::Array(
        summaries
            .iter()
            .map(|r| {
                serde_json::json!({
                    "method": r.method.key(),
                    "after_iteration": r.stage,
                    "frames": r.frames,
                    "localised": r.localised,
                    "too_few_matches": r.too_few_matches,
                    "pnp_failed": r.pnp_failed,
                    "rejected_by_gate": r.rejected,
                    "translation_median_m": r.translation_median,
                    "translation_mean_m": r.translation_mean,
                    "rotation_median_deg": r.rotation_median,
                    "rotation_mean_deg": r.rotation_mean,
                    "share_within_0_5m_2deg": r.share_within,
                })
            })
            .collect(),
    )
}

const FIGURE_PANEL: (u32, u32) = (360, 240);
const FIGURE_MARGIN: f32 = 24.0;
const PRIOR_COLOUR: Rgb<u8> = Rgb([150, 150, 150]);
const AXIS_COLOUR: Rgb<u8> = Rgb([60, 60, 60]);

fn method_colour(method: Method) -> Rgb<u8> {
    match method {
        Method::Cr => Rgb([40, 90, 200]),
        Method::GreyVsDepth => Rgb([240, 130, 20]),
        Method::EdgesVsDepthEdges => Rgb([30, 160, 60]),
        Method::GroundTruth => Rgb([150, 40, 160]),
    }
}

/// One cumulative-distribution panel: the share of frames (y, 0..1) with an error up to x
/// (0..`max`); frames without an estimate never arrive, so a curve ends below 1 by the share
/// of failures.
fn cdf_panel(img: &mut RgbImage, x_offset: u32, series: &[(Vec<f64>, usize, Rgb<u8>)], max: f64) {
    let (w, h) = (FIGURE_PANEL.0 as f32, FIGURE_PANEL.1 as f32);
    let ox = x_offset as f32;
    let (x0, y0, x1, y1) = (
        ox + FIGURE_MARGIN,
        h - FIGURE_MARGIN,
        ox + w - FIGURE_MARGIN / 2.0,
        FIGURE_MARGIN / 2.0,
    );
    line(img, (x0, y0), (x1, y0), AXIS_COLOUR);
    line(img, (x0, y0), (x0, y1), AXIS_COLOUR);
    for k in 0..=10 {
        let x = x0 + (x1 - x0) * k as f32 / 10.0;
        let y = y0 - (y0 - y1) * k as f32 / 10.0;
        line(img, (x, y0), (x, y0 + 4.0), AXIS_COLOUR);
        line(img, (x0 - 4.0, y), (x0, y), AXIS_COLOUR);
    }
    for (values, total, colour) in series {
        let mut v = values.clone();
        v.sort_by(f64::total_cmp);
        let to_px = |e: f64, share: f64| {
            (
                x0 + (x1 - x0) * (e.min(max) / max) as f32,
                y0 - (y0 - y1) * share as f32,
            )
        };
        let mut last = to_px(0.0, 0.0);
        for (i, e) in v.iter().enumerate() {
            let step = to_px(*e, i as f64 / *total as f64);
            let up = to_px(*e, (i + 1) as f64 / *total as f64);
            line(img, last, step, *colour);
            line(img, step, up, *colour);
            last = up;
        }
        line(
            img,
            last,
            to_px(max, v.len() as f64 / *total as f64),
            *colour,
        );
    }
}

/// Error distributions before (grey) and after the last iteration (a colour per method):
/// translation on the left, rotation on the right, each from 0 to `figure_limit` of its axis.
fn error_figure(
    frames: &[FrameResult],
    iterations: usize,
    max_translation: f64,
    max_rotation: f64,
) -> RgbImage {
    let mut img = RgbImage::from_pixel(2 * FIGURE_PANEL.0, FIGURE_PANEL.1, Rgb([255, 255, 255]));
    let total = frames.len().max(1);
    let prior: Vec<_> = frames
        .iter()
        .filter_map(|f| f.results.first().map(|r| r.prior_error))
        .collect();
    let mut translation = vec![(
        prior.iter().map(|e| e.translation_m).collect::<Vec<_>>(),
        total,
        PRIOR_COLOUR,
    )];
    let mut rotation = vec![(
        prior.iter().map(|e| e.rotation_deg).collect::<Vec<_>>(),
        total,
        PRIOR_COLOUR,
    )];
    for method in Method::ALL {
        let errors: Vec<_> = frames
            .iter()
            .flat_map(|f| f.results.iter().filter(|r| r.method == method))
            .filter_map(|r| r.error_after(iterations))
            .collect();
        translation.push((
            errors.iter().map(|e| e.translation_m).collect(),
            total,
            method_colour(method),
        ));
        rotation.push((
            errors.iter().map(|e| e.rotation_deg).collect(),
            total,
            method_colour(method),
        ));
    }
    cdf_panel(&mut img, 0, &translation, max_translation);
    cdf_panel(&mut img, FIGURE_PANEL.0, &rotation, max_rotation);
    img
}

fn check_options(options: &LocalizeOptions) -> Result<()> {
    let bad = |m: String| Err(EvalError::Input(m));
    if options.iterations == 0 {
        return bad("--iterations must be at least 1".into());
    }
    if !(options.gate_factor.is_finite() && options.gate_factor >= 0.0) {
        return bad(format!(
            "--gate-factor {} must be a non-negative number (0: no gate)",
            options.gate_factor
        ));
    }
    if !(options.max_translation.is_finite() && options.max_translation >= 0.0) {
        return bad(format!(
            "--max-translation {} must be a non-negative number of metres",
            options.max_translation
        ));
    }
    if !(options.max_rotation_deg.is_finite() && (0.0..180.0).contains(&options.max_rotation_deg)) {
        return bad(format!(
            "--max-rotation {} must be in [0, 180) degrees",
            options.max_rotation_deg
        ));
    }
    if options.frames == Some(0) {
        return bad("--frames must be at least 1".into());
    }
    Ok(())
}

/// Localises the test frames of `run_dir` and writes the report into `out` (absent or empty).
pub fn localize_run(
    run_dir: &Path,
    options: &LocalizeOptions,
    out: &Path,
) -> Result<LocalizeReport> {
    check_new_folder(out)?;
    check_options(options)?;
    let run = Run::open(run_dir, options.backend)?;
    let (data, source, range) = test_data(
        &run,
        TestSplit::Validation(options.data.as_ref()),
        options.range,
    )?;
    let seq = open_source(&source)?;
    let camera = network_camera(&seq, &data, &source)?;
    let available = seq.split(range)?.len();
    let count = options.frames.unwrap_or(available);
    if count > available {
        return Err(EvalError::Input(format!(
            "{available} test frames ({range}) in {}, {count} asked",
            seq.source.display()
        )));
    }
    let test = FrameRange {
        start: range.start,
        end: Some(range.start + count),
    };
    let prepared = prepare(&seq, &data, &source, test)?;
    let depth_range = DepthRange::new(data.min_depth, data.max_depth)?;
    let encoding: DepthEncoding = data.depth_encoding.parse()?;
    let canny = data.canny.params();
    let generate_depth = |d: &ImageF32| -> Result<ImageF32> { Ok(run.generate(d, false)?) };
    let gate = (options.gate_factor > 0.0).then(|| {
        PlausibilityGate::for_priors(
            options.max_translation,
            options.max_rotation_deg,
            options.gate_factor,
            options.gate_min_inliers,
        )
    });
    let mut rng = SplitMix64::new(options.seed);
    let mut frames = Vec::with_capacity(count);
    let mut figure_frame = None;
    for (i, p) in prepared.iter().enumerate() {
        let index = test.start + i;
        let map = build_map(&seq, index, options.map_radius)?;
        let perturbation =
            draw_perturbation(&mut rng, options.max_translation, options.max_rotation_deg);
        let prior = perturbed_prior(&map.camera_from_map, &perturbation);
        let cr_image = run.generate(&p.image, true)?;
        let input = LocalizeInput {
            camera: &camera,
            grey: &p.image,
            map: &map,
            range: depth_range,
            encoding,
            densify: data.densify,
            gate,
            lifting: options.lifting,
            canny,
            detector: options.detector,
            cr_image: Some(&cr_image),
            depth_cr: Some(&generate_depth),
        };
        let mut results = Vec::with_capacity(Method::ALL.len());
        for method in Method::ALL {
            results.push(localize_frame(&input, method, &prior, options.iterations)?);
        }
        if i == 0 {
            figure_frame = Some(localisation_panel(
                &camera,
                &map,
                &p.image,
                &prior,
                results[0]
                    .iterations
                    .last()
                    .and_then(|it| it.estimate)
                    .unwrap_or(prior),
                &depth_range,
            )?);
        }
        frames.push(FrameResult {
            frame: index,
            map_points: map.cloud.len(),
            map_scans: map.scans,
            map_agreement_m: map.agreement_m,
            results,
        });
    }
    let summaries = summarise(&frames, options.iterations);
    let commit = commit();
    let table = markdown_table(&summaries);
    let mean_points =
        frames.iter().map(|f| f.map_points).sum::<usize>() as f64 / frames.len().max(1) as f64;
    let agreements: Vec<f64> = frames.iter().filter_map(|f| f.map_agreement_m).collect();
    let mean_agreement = mean(agreements.iter().copied());
    let map_text = if options.map_radius == 0 {
        "each frame's own scan".to_string()
    } else {
        format!(
            "local maps of up to {} scans (frames within {} of the frame, merged with the ground-truth poses); \
             the neighbouring scans lie a median {} m from the frame's own scan (nearest point within {} m, farther counted as {} m; mean over frames)",
            2 * options.map_radius + 1,
            options.map_radius,
            mean_agreement.map_or("-".to_string(), |a| format!("{a:.3}")),
            crate::localize::MAP_AGREEMENT_RADIUS,
            crate::localize::MAP_AGREEMENT_RADIUS,
        )
    };
    let gate_text = match gate {
        Some(g) => format!(
            "Plausibility gate: a PnP answer more than {:.2} m or {:.1} deg from the prior, or with fewer than {} inliers, is rejected (a failure, \"gate\" column).",
            g.max_translation_m, g.max_rotation_deg, g.min_inliers
        ),
        None => "No plausibility gate: every PnP answer counts.".to_string(),
    };
    let lift_text = match options.lifting {
        Lifting::Nearest => "nearest filled pixel within 2 px".to_string(),
        Lifting::Densified { radius_px } => format!(
            "a keypoint's own map point, else back-projected at the densified rendered depth where a measured pixel lies within {radius_px} px"
        ),
    };
    let m = &run.config.model;
    let markdown = format!(
        "# commonrep localisation\n\n\
         Run `{}` ({} network, channels {:?}, {}x{}) on {} frames {test} of {}, backend {}. \
         Map: {map_text}, {mean_points:.0} points on average. \
         Priors: the true `camera_from_lidar` perturbed by a translation uniform in ±{} m and roll, pitch and yaw uniform in ±{} deg per axis (seed {}). \
         Each iteration renders the map at the current estimate, matches with {} (cross-checked), lifts the rendered keypoints to map points through the index map \
         ({lift_text}), and solves PnP with RANSAC (OpenCV solvePnPRansac, {} px, from the current estimate) and Levenberg-Marquardt refinement; \
         {} iterations. {gate_text}\n\n{table}\n\
         Translation error: distance between the estimated and the true camera centre; rotation error: angle of the rotation between them. \
         Medians and means are over the localised frames; a frame that has not been localised (too few matches lifted to map points, or no PnP pose) is counted as a failure, \
         and counts as outside the 0.5 m / 2 deg share. A later iteration that fails keeps the previous estimate. \
         The ground-truth-correspondence row pairs rendered pixels with their true projections: it measures the geometry, not a method.\n\n\
         Figures: `errors.png`, the share of frames (up) with an error up to x (right) for translation (left, 0 to {} m) and rotation (right, 0 to {} deg), \
         the prior in grey and after the last iteration the CR in blue, grey vs. depth in orange, Canny vs. depth edges in green, ground-truth correspondences in purple; \
         `localisation_panel.png`, the first frame's map rendered over its image at the prior (top), at the CR estimate (middle) and at the true pose (bottom).\n\n\
         Commit {commit}.\n",
        run_dir.display(),
        m.architecture,
        m.channels,
        data.width,
        data.height,
        frames.len(),
        seq.name,
        options.backend,
        options.max_translation,
        options.max_rotation_deg,
        options.seed,
        options.detector.name(),
        crate::localize::PNP_REPROJECTION_PX,
        options.iterations,
        figure_limit(options.max_translation),
        figure_limit(options.max_rotation_deg),
    );
    let json = serde_json::json!({
        "run": run_dir.display().to_string(),
        "commit": commit,
        "config": run.config.to_toml(),
        "data": seq.source.display().to_string(),
        "frames": test.to_string(),
        "max_translation_m": options.max_translation,
        "max_rotation_deg": options.max_rotation_deg,
        "iterations": options.iterations,
        "detector": options.detector.name(),
        "seed": options.seed,
        "map_radius": options.map_radius,
        "gate_factor": options.gate_factor,
        "gate_min_inliers": options.gate_min_inliers,
        "lifting": format!("{:?}", options.lifting),
        "map_points_mean": mean_points,
        "map_agreement_m_mean": mean_agreement,
        "backend": options.backend.to_string(),
        "within_translation_m": WITHIN_TRANSLATION_M,
        "within_rotation_deg": WITHIN_ROTATION_DEG,
        "summaries": json_summaries(&summaries),
    });
    let figure = error_figure(
        &frames,
        options.iterations,
        figure_limit(options.max_translation),
        figure_limit(options.max_rotation_deg),
    );
    write_folder_atomic(out, |tmp| -> Result<()> {
        crate::report::write_texts(tmp, &markdown, &json, "frames.csv", &frames_csv(&frames))?;
        save_rgb(&tmp.join("errors.png"), &figure)?;
        if let Some(panel) = &figure_frame {
            save_rgb(&tmp.join("localisation_panel.png"), panel)?;
        }
        Ok(())
    })?;
    Ok(LocalizeReport {
        frames,
        summaries,
        markdown,
    })
}

/// The x range of an error plot: the largest error a prior can have per axis, doubled so that
/// estimates worse than the prior stay visible (at least 1).
fn figure_limit(max_per_axis: f64) -> f64 {
    (2.0 * max_per_axis * 3f64.sqrt()).max(1.0).ceil()
}

/// The map rendered over the image at the prior, at the estimate and at the truth.
fn localisation_panel(
    camera: &commonrep_data::Camera,
    map: &crate::localize::LocalMap,
    grey: &ImageF32,
    prior: &Isometry3<f64>,
    estimate: Isometry3<f64>,
    range: &DepthRange,
) -> Result<RgbImage> {
    let base = grey_rgb(grey);
    let (w, h) = (base.width(), base.height());
    let mut out = RgbImage::from_pixel(w, 3 * h + 8, Rgb([255, 255, 255]));
    for (i, pose) in [*prior, estimate, map.camera_from_map].iter().enumerate() {
        let depth = render(camera, map, pose, range)?.depth;
        let tile = overlay_depth(&base, &depth, range.max_depth)?;
        image::imageops::replace(&mut out, &tile, 0, (i as u32 * (h + 4)) as i64);
    }
    Ok(out)
}
