//! The localisation report: every method and stage summarised over the frames, the tables,
//! `frames.csv`, `report.json`, the error CDFs and the panel, and the prose of `report.md`.

use std::fmt::Write as _;
use std::path::Path;

use image::{Rgb, RgbImage};
use nalgebra::Isometry3;

use commonrep_data::image_io::{overlay_depth, save_rgb, write_atomic, write_folder_atomic};
use commonrep_data::{DepthRange, FrameRange, ImageF32, Sequence};
use commonrep_train::plot::{captioned_grid, charts_figure, Chart, Series};
use commonrep_train::TrainConfig;

use crate::localization::align::Freedom;
use crate::localization::command::LocalizeOptions;
use crate::localization::ground::{GroundMount, INLIER_M};
use crate::localization::pnp::{
    pose_error, render, AlignmentScores, Failure, FrameLocalization, Iteration, Lifting, Method,
    PlausibilityGate, PnpFailure, PoseError, Solver, WITHIN_ROTATION_DEG, WITHIN_TRANSLATION_M,
};
use crate::report::{mean, median, opt, report_json, run_sentence};
use crate::run_data::{commit, grey_rgb};
use crate::Result;

/// One method at one stage (0: the prior, k: after iteration k), over the frames.
#[derive(Debug, Clone, PartialEq)]
pub struct StageSummary {
    /// The method.
    pub method: Method,
    /// 0 for the prior, k after iteration k.
    pub stage: usize,
    /// Frames the method was run on (failures included).
    pub frames: usize,
    /// Frames with an estimate at this stage.
    pub localised: usize,
    /// Frames without an estimate whose first iteration lifted too few matches.
    pub too_few_matches: usize,
    /// PnP answers the plausibility gate rejected.
    pub rejected: usize,
    /// The PnP failures by cause, in the order of [`PnpFailure::KEYS`].
    pub pnp_causes: [usize; PnpFailure::KEYS.len()],
    /// Median translation error over the localised frames, metres.
    pub translation_median: Option<f64>,
    /// Mean translation error over the localised frames, metres.
    pub translation_mean: Option<f64>,
    /// Median rotation error over the localised frames, degrees.
    pub rotation_median: Option<f64>,
    /// Mean rotation error over the localised frames, degrees.
    pub rotation_mean: Option<f64>,
    /// Share of all frames (failures count as outside) within 0.5 m and 2 degrees.
    pub share_within: f64,
    /// Per-frame means of this iteration's matches, lifted correspondences, correct ones (the
    /// true pose within 3 px) and PnP inliers; `None` for the prior.
    pub stages: Option<[f64; 4]>,
}

/// One localised frame: its index and every method's result.
#[derive(Debug, Clone)]
pub struct FrameResult {
    /// The frame's index in the sequence.
    pub frame: usize,
    /// Points in the frame's map.
    pub map_points: usize,
    /// Scans merged into the frame's map.
    pub map_scans: usize,
    /// Median distance from the neighbouring scans to the frame's own scan (map mode), m.
    pub map_agreement_m: Option<f64>,
    /// The ground step (`None`: not run).
    pub ground: Option<GroundStart>,
    /// One localisation per method, in [`Method::ALL`] order.
    pub results: Vec<FrameLocalization>,
}

/// The ground step of one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundStart {
    /// The levelled prior's error against the truth and the ground points supporting its last
    /// fit; `None` when no ground plane was found (every method starts from the prior).
    pub levelled: Option<(PoseError, usize)>,
}

/// The header of [`axis_columns`]: an error along and about the true camera's axes.
const AXIS_HEADER: &str =
    "error_right_m,error_down_m,error_forward_m,error_pitch_deg,error_heading_deg,error_roll_deg";

/// An error's components along and about the true camera's axes ([`PoseError`]), or empty
/// columns without an error.
fn axis_columns(e: Option<&PoseError>) -> String {
    match e {
        Some(e) => {
            let t = e.translation_camera_m;
            let r = e.rotation_camera_deg;
            format!(
                "{:.6},{:.6},{:.6},{:.6},{:.6},{:.6}",
                t.x, t.y, t.z, r.x, r.y, r.z
            )
        }
        None => ",,,,,".into(),
    }
}

/// The report's words for what direct alignment climbs over with `freedom`, and whether a
/// held ground is levelled again at each later iteration's start.
fn climbed_increments(freedom: Freedom, relevel: bool) -> String {
    let (moved, held) = match freedom {
        Freedom::Full => return "the six pose increments".into(),
        Freedom::OnGround => (
            "the heading and the position along the road",
            "height, pitch and roll",
        ),
        Freedom::OnGroundWithRoll => (
            "the heading, the roll and the position along the road",
            "height and pitch",
        ),
    };
    if relevel {
        format!(
            "{moved} (the {held} held from the prior levelled onto the ground, and each later iteration's start levelled again where it stands)"
        )
    } else {
        format!("{moved} (the levelled prior's {held} held)")
    }
}

/// `ground.csv`: per frame, whether its prior was levelled, the levelled prior's error (also
/// per camera axis) and the ground points of the last fit.
pub fn ground_csv(frames: &[FrameResult]) -> String {
    let mut s = format!(
        "frame,levelled,translation_error_m,rotation_error_deg,ground_inliers,{AXIS_HEADER}\n"
    );
    for f in frames {
        match f.ground.and_then(|g| g.levelled) {
            Some((e, inliers)) => {
                let _ = writeln!(
                    s,
                    "{},true,{:.6},{:.6},{inliers},{}",
                    f.frame,
                    e.translation_m,
                    e.rotation_deg,
                    axis_columns(Some(&e))
                );
            }
            None => {
                let _ = writeln!(s, "{},false,,,,{}", f.frame, axis_columns(None));
            }
        }
    }
    s
}

/// The ground step over the frames: how many were levelled, the levelled priors' median
/// errors (m, degrees) and their share within 0.5 m / 2 degrees of all frames.
pub fn ground_summary(frames: &[FrameResult]) -> (usize, Option<f64>, Option<f64>, f64) {
    let errors: Vec<PoseError> = frames
        .iter()
        .filter_map(|f| f.ground.and_then(|g| g.levelled))
        .map(|(e, _)| e)
        .collect();
    let within = errors.iter().filter(|e| e.within()).count();
    (
        errors.len(),
        median(errors.iter().map(|e| e.translation_m).collect()),
        median(errors.iter().map(|e| e.rotation_deg).collect()),
        within as f64 / frames.len().max(1) as f64,
    )
}

impl StageSummary {
    /// All PnP failures, whatever their cause.
    pub fn pnp_failed(&self) -> usize {
        self.pnp_causes.iter().sum()
    }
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
                rejected: failures
                    .iter()
                    .filter(|&&f| f == Failure::Implausible)
                    .count(),
                pnp_causes: pnp_causes(&failures),
                translation_mean: mean(t.iter().copied()),
                translation_median: median(t),
                rotation_mean: mean(r.iter().copied()),
                rotation_median: median(r),
                share_within: errors.iter().filter(|e| e.within()).count() as f64
                    / results.len() as f64,
                stages: stage_means(&results, stage),
            });
        }
    }
    out
}

fn pnp_causes(failures: &[Failure]) -> [usize; PnpFailure::KEYS.len()] {
    let mut counts = [0; PnpFailure::KEYS.len()];
    for cause in failures.iter().filter_map(Failure::pnp_cause) {
        counts[cause.index()] += 1;
    }
    counts
}

fn stage_means(results: &[&FrameLocalization], stage: usize) -> Option<[f64; 4]> {
    let its: Vec<_> = results
        .iter()
        .filter_map(|r| r.iterations.get(stage.checked_sub(1)?))
        .collect();
    if its.is_empty() {
        return None;
    }
    let m =
        |f: fn(&&Iteration) -> usize| its.iter().map(f).sum::<usize>() as f64 / its.len() as f64;
    Some([
        m(|i| i.matches),
        m(|i| i.correspondences),
        m(|i| i.correct),
        m(|i| i.inliers),
    ])
}

/// The PnP failures of the last iteration by cause, per method.
pub fn pnp_causes_table(summaries: &[StageSummary], iterations: usize) -> String {
    let mut s = format!(
        "| method | PnP failures after iteration {iterations} | {} |\n|---|---|{}\n",
        PnpFailure::KEYS.join(" | ").replace('_', " "),
        "---|".repeat(PnpFailure::KEYS.len())
    );
    for r in summaries.iter().filter(|r| r.stage == iterations) {
        let causes: Vec<String> = r.pnp_causes.iter().map(|n| n.to_string()).collect();
        let _ = writeln!(
            s,
            "| {} | {} | {} |",
            r.method.label(),
            r.pnp_failed(),
            causes.join(" | ")
        );
    }
    s
}

/// What each stage keeps, per frame: matches, lifted correspondences, correct ones, inliers.
pub fn stages_table(summaries: &[StageSummary]) -> String {
    let mut s = String::from(
        "| method | after | matches | lifted correspondences | correct (true pose within 3 px) | PnP inliers |\n\
         |---|---|---|---|---|---|\n",
    );
    for r in summaries {
        if let Some([matches, lifted, correct, inliers]) = r.stages {
            let _ = writeln!(
                s,
                "| {} | iteration {} | {matches:.1} | {lifted:.1} | {correct:.1} | {inliers:.1} |",
                r.method.label(),
                r.stage
            );
        }
    }
    s
}

/// Direct alignment's stages, per method and iteration (means over the frames): samples lifted
/// from the rendered side, samples in view at the answer, NCC at the start and at the answer
/// (on the sharpest level), and how many answers became the estimate.
pub fn alignment_table(frames: &[FrameResult], iterations: usize) -> String {
    let mut s = String::from(
        "| method | after | samples lifted | in view at the answer | NCC at the start | NCC at the answer | NCC at the true pose | answers scoring below the truth | answers taken |\n\
         |---|---|---|---|---|---|---|---|---|\n",
    );
    for method in Method::ALL {
        for k in 0..iterations {
            let its: Vec<&Iteration> = frames
                .iter()
                .flat_map(|f| f.results.iter().filter(|r| r.method == method))
                .filter_map(|r| r.iterations.get(k))
                .collect();
            let scored: Vec<AlignmentScores> =
                its.iter().filter_map(|i| i.alignment_score).collect();
            if scored.is_empty() {
                continue;
            }
            let n = its.len().max(1) as f64;
            let _ = writeln!(
                s,
                "| {} | iteration {} | {:.0} | {:.0} | {} | {:.3} | {} | {} of {} | {} of {} |",
                method.label(),
                k + 1,
                its.iter().map(|i| i.matches).sum::<usize>() as f64 / n,
                its.iter().map(|i| i.correspondences).sum::<usize>() as f64 / n,
                opt(mean(scored.iter().filter_map(|a| a.start)), 3),
                mean(scored.iter().map(|a| a.answer)).unwrap_or(f64::NAN),
                opt(mean(scored.iter().filter_map(|a| a.truth)), 3),
                scored
                    .iter()
                    .filter(|a| a.truth.is_some_and(|t| t > a.answer))
                    .count(),
                scored.len(),
                its.iter().filter(|i| i.taken).count(),
                its.len()
            );
        }
    }
    s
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
            r.pnp_failed(),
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

/// `frames.csv`: per frame and method, a line for the prior and one per iteration.
pub fn frames_csv(frames: &[FrameResult]) -> String {
    let mut s = String::from(
        "frame,method,after_iteration,translation_error_m,rotation_error_deg,matches,correspondences,correct_correspondences,pnp_inliers,pose_taken,failure,pnp_cause,ncc_start,ncc_answer,ncc_truth,",
    );
    s.push_str(AXIS_HEADER);
    s.push('\n');
    for f in frames {
        for r in &f.results {
            let _ = writeln!(
                s,
                "{},{},0,{:.6},{:.6},,,,,,,,,,,{}",
                f.frame,
                r.method.key(),
                r.prior_error.translation_m,
                r.prior_error.rotation_deg,
                axis_columns(Some(&r.prior_error))
            );
            for (k, it) in r.iterations.iter().enumerate() {
                let (t, rot) = it.error.map_or((String::new(), String::new()), |e| {
                    (
                        format!("{:.6}", e.translation_m),
                        format!("{:.6}", e.rotation_deg),
                    )
                });
                let value = |v: Option<f64>| v.map_or(String::new(), |v| format!("{v:.6}"));
                let (ncc_start, ncc_answer, ncc_truth) = it
                    .alignment_score
                    .map_or((String::new(), String::new(), String::new()), |a| {
                        (value(a.start), value(Some(a.answer)), value(a.truth))
                    });
                let _ = writeln!(
                    s,
                    "{},{},{},{t},{rot},{},{},{},{},{},{},{},{ncc_start},{ncc_answer},{ncc_truth},{}",
                    f.frame,
                    r.method.key(),
                    k + 1,
                    it.matches,
                    it.correspondences,
                    it.correct,
                    it.inliers,
                    it.taken,
                    it.failure.map_or("", |f| f.key()),
                    it.failure
                        .and_then(|f| f.pnp_cause())
                        .map_or("", |c| c.key()),
                    axis_columns(it.error.as_ref())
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
                    "pnp_failed": r.pnp_failed(),
                    "rejected_by_gate": r.rejected,
                    "pnp_failures_by_cause": PnpFailure::KEYS
                        .iter()
                        .zip(r.pnp_causes)
                        .map(|(k, n)| (k.to_string(), serde_json::json!(n)))
                        .collect::<serde_json::Map<_, _>>(),
                    "translation_median_m": r.translation_median,
                    "translation_mean_m": r.translation_mean,
                    "rotation_median_deg": r.rotation_median,
                    "rotation_mean_deg": r.rotation_mean,
                    "share_within_0_5m_2deg": r.share_within,
                    "per_frame_matches": r.stages.map(|m| m[0]),
                    "per_frame_correspondences": r.stages.map(|m| m[1]),
                    "per_frame_correct_correspondences": r.stages.map(|m| m[2]),
                    "per_frame_pnp_inliers": r.stages.map(|m| m[3]),
                })
            })
            .collect(),
    )
}

/// A panel of the error figure: title, unit, x range and the error it plots.
type ErrorAxis = (&'static str, &'static str, f64, fn(&PoseError) -> f64);

const FIGURE_PANEL: (u32, u32) = (560, 400);
const PRIOR_COLOUR: Rgb<u8> = Rgb([150, 150, 150]);

fn method_colour(method: Method) -> Rgb<u8> {
    match method {
        Method::Cr => Rgb([40, 90, 200]),
        Method::GreyVsDepth => Rgb([240, 130, 20]),
        Method::EdgesVsDepthEdges => Rgb([30, 160, 60]),
        Method::GroundTruth => Rgb([150, 40, 160]),
    }
}

/// The staircase of a cumulative distribution: the share of all `total` frames (0..1) with an
/// error up to x (0..`max`). Frames without an estimate never arrive, so a curve ends below 1
/// by the share of failures.
fn cdf_points(values: &[f64], total: usize, max: f64) -> Vec<(f64, f64)> {
    let mut v: Vec<f64> = values.iter().map(|e| e.min(max)).collect();
    v.sort_by(f64::total_cmp);
    let total = total.max(1) as f64;
    let mut points = vec![(0.0, 0.0)];
    for (i, e) in v.iter().enumerate() {
        points.push((*e, i as f64 / total));
        points.push((*e, (i + 1) as f64 / total));
    }
    points.push((max, v.len() as f64 / total));
    points
}

/// Error distributions before (grey) and after the last iteration (a colour per method):
/// translation on the left, rotation on the right, each from 0 to `figure_limit` of its axis.
fn error_figure(
    frames: &[FrameResult],
    iterations: usize,
    max_translation: f64,
    max_rotation: f64,
) -> Result<RgbImage> {
    let total = frames.len();
    let prior: Vec<_> = frames
        .iter()
        .filter_map(|f| f.results.first().map(|r| r.prior_error))
        .collect();
    let mut charts = Vec::new();
    let axes: [ErrorAxis; 2] = [
        (
            "Translation",
            "translation error (m)",
            max_translation,
            |e| e.translation_m,
        ),
        ("Rotation", "rotation error (deg)", max_rotation, |e| {
            e.rotation_deg
        }),
    ];
    for (name, axis, max, pick) in axes {
        let prior_values: Vec<f64> = prior.iter().map(pick).collect();
        let mut series = vec![Series {
            label: "prior (no correction)".into(),
            colour: PRIOR_COLOUR,
            points: cdf_points(&prior_values, total, max),
        }];
        for method in Method::ALL {
            let errors: Vec<f64> = frames
                .iter()
                .flat_map(|f| f.results.iter().filter(|r| r.method == method))
                .filter_map(|r| r.error_after(iterations))
                .map(|e| pick(&e))
                .collect();
            series.push(Series {
                label: format!("{} ({} of {total})", method.short_label(), errors.len()),
                colour: method_colour(method),
                points: cdf_points(&errors, total, max),
            });
        }
        charts.push(Chart {
            title: format!("{name} error after iteration {iterations}, {total} frames"),
            x_label: axis.into(),
            y_label: "share of frames with at most this error".into(),
            x_range: 0.0..max,
            y_range: 0.0..1.02,
            series,
        });
    }
    Ok(charts_figure(&charts, FIGURE_PANEL)?)
}

/// What the report says about the run and the test, besides the results.
pub struct ReportInputs<'a> {
    /// The run folder.
    pub run_dir: &'a Path,
    /// The run's config.
    pub config: &'a TrainConfig,
    /// The test sequence.
    pub sequence: &'a Sequence,
    /// The frames localised.
    pub test: FrameRange,
    /// The command's settings.
    pub options: &'a LocalizeOptions,
    /// The plausibility gate, if any.
    pub gate: Option<PlausibilityGate>,
    /// How far beyond the view direct alignment rendered the map, pixels.
    pub render_margin_px: u32,
    /// The camera's mount on the road, when the ground step ran.
    pub mount: Option<&'a GroundMount>,
}

/// Writes the report folder `out` (whole or not at all) and returns its Markdown.
pub fn write_report(
    out: &Path,
    inputs: &ReportInputs,
    frames: &[FrameResult],
    summaries: &[StageSummary],
    panel: Option<&RgbImage>,
) -> Result<String> {
    let ReportInputs {
        run_dir,
        config,
        sequence: seq,
        test,
        options,
        gate,
        render_margin_px,
        mount,
    } = *inputs;
    let commit = commit();
    let table = markdown_table(summaries);
    let stages = stages_table(summaries);
    let causes = pnp_causes_table(summaries, options.iterations);
    let mean_points =
        frames.iter().map(|f| f.map_points).sum::<usize>() as f64 / frames.len().max(1) as f64;
    let agreements: Vec<f64> = frames.iter().filter_map(|f| f.map_agreement_m).collect();
    let mean_agreement = mean(agreements.iter().copied());
    let map_text = if options.map_radius == 0 {
        "each frame's own scan".to_string()
    } else {
        format!(
            "local maps of up to {} scans (frames within {} of the frame{}, merged with the ground-truth poses); \
             the neighbouring scans lie a median {} m from the frame's own scan (nearest point within {} m, farther counted as {} m; mean over frames)",
            2 * options.map_radius + usize::from(!options.map_without_own_scan),
            options.map_radius,
            if options.map_without_own_scan {
                ", without the frame's own scan"
            } else {
                ""
            },
            mean_agreement.map_or("-".to_string(), |a| format!("{a:.3}")),
            crate::localization::pnp::MAP_AGREEMENT_RADIUS,
            crate::localization::pnp::MAP_AGREEMENT_RADIUS,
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
    let (solver_text, sections, gate_text) = match &options.solver {
        Solver::Pnp => (
            format!(
                "Each iteration renders the map at the current estimate, matches with {} (cross-checked), lifts the rendered keypoints to map points through the index map \
                 ({lift_text}), and solves PnP with RANSAC (OpenCV solvePnPRansac, {} px, from the current estimate) and Levenberg-Marquardt refinement; \
                 {} iterations.",
                detector_text(options),
                crate::localization::pnp::PNP_REPROJECTION_PX,
                options.iterations,
            ),
            format!(
                "What each stage keeps, per frame (means; \"correct\": the true pose projects the map point within 3 px of the image keypoint, a diagnostic the method never sees):\n\n{stages}\n\
                 Why PnP gave no pose (OpenCV's RANSAC found none; or fewer than 6 inliers; or the refinement was not finite; or the pose put inliers behind the camera):\n\n{causes}\n"
            ),
            gate_text,
        ),
        Solver::Align {
            blurs_px,
            grid_search,
            grid_climbs,
            grid_spread,
            grid_render,
            hold_ground,
            free_roll,
            relevel,
        } => (
            format!(
                "Each iteration renders the map at the current estimate and aligns it directly, without keypoints: every {}nd rendered pixel in each direction with a measured map point within {} px \
                 is lifted to its map point (through the densified rendered depth); a pose's score is the zero-normalised cross-correlation (NCC) of the rendered side's values at those pixels \
                 with the camera side's at their projections (0 out of view), both sides band-passed (a Gaussian blur less one {} times as wide), with at least {} samples in view; \
                 {}BFGS on central differences climbs it over {} through blurs of {} px (later iterations: the finer half); \
                 an answer that scores less than its start is not taken; {} iterations.",
                crate::localization::align::SAMPLE_STRIDE,
                crate::localization::align::SUPPORT_RADIUS_PX,
                crate::localization::align::BAND_PASS_RATIO,
                crate::localization::align::MIN_SAMPLES,
                if *grid_search {
                    let grid = if mount.is_some() {
                        format!(
                            "{} headings and {} lateral by {} forward positions over the priors' reach around the levelled prior",
                            crate::localization::align::LEVELLED_GRID_HEADINGS,
                            crate::localization::align::LEVELLED_GRID_TRANSLATIONS,
                            crate::localization::align::LEVELLED_GRID_TRANSLATIONS,
                        )
                    } else {
                        format!(
                            "{} rotations and {} translations per axis over the priors' reach",
                            crate::localization::align::GRID_ROTATIONS,
                            crate::localization::align::GRID_TRANSLATIONS,
                        )
                    };
                    let climbs = if *grid_render {
                        format!(
                            ", each position on the map rendered there (its rotations on the coarsest blur), and climbs from the {grid_climbs} best positions' best poses \
                             and from the start, each on its own rendering"
                        )
                    } else {
                        format!(
                            " and climbs from its {grid_climbs} best poses{} and the start",
                            if *grid_spread { " (at most one per position)" } else { "" },
                        )
                    };
                    format!(
                        "the map is rendered {render_margin_px} px beyond each side of the view; the first iteration first scores a grid of {grid}{climbs}; "
                    )
                } else {
                    String::new()
                },
                climbed_increments(
                    Freedom::of(*hold_ground && mount.is_some(), *free_roll),
                    *relevel
                ),
                blurs_px
                    .iter()
                    .map(|b| b.to_string())
                    .collect::<Vec<_>>()
                    .join(", "),
                options.iterations,
            ),
            format!(
                "Direct alignment per stage (means over the frames; NCC on the sharpest level of the schedule):\n\n{}\n",
                alignment_table(frames, options.iterations)
            ),
            match gate {
                Some(g) => format!(
                    "The plausibility gate bounds the search: poses more than {:.2} m or {:.1} deg from the prior are never considered (the \"gate\" column stays 0).",
                    g.max_translation_m, g.max_rotation_deg
                ),
                None => "No plausibility gate: the search is unbounded.".to_string(),
            },
        ),
    };
    let (levelled, levelled_t, levelled_r, levelled_within) = ground_summary(frames);
    let ground_text = match mount {
        None => String::new(),
        Some(m) => format!(
            "\n\nGround step (`--ground-prior`): the camera's mount on the road, measured on the own scans of {} of {} frames of the run's training sources (medians): \
             {:.3} m above the ground plane, the plane leaning {:.2} deg towards the optical axis and {:.2} deg sideways. \
             Before any method starts, each prior is levelled onto the map's ground plane fitted in front of it (RANSAC, points within {INLIER_M} m; a wide box, then one lane's width): \
             rotated about a horizontal axis and moved along the normal until the plane sits as the mount says, so that height, pitch and roll come from the map and the search keeps \
             the heading and the position along the road. {levelled} of {} frames were levelled (the rest start from the prior; `ground.csv`); \
             the levelled priors' median error is {} m / {} deg, {:.0} % of the frames within 0.5 m and 2 deg. Every method starts from the same levelled prior; the gate measures from the prior.",
            m.plane.inliers,
            m.frames_tried,
            m.plane.height_m,
            m.plane.pitch_deg(),
            m.plane.roll_deg(),
            frames.len(),
            opt(levelled_t, 3),
            opt(levelled_r, 2),
            100.0 * levelled_within,
        ),
    };
    let markdown = format!(
        "# commonrep localisation\n\n\
         {} on {} frames {test} of {}, backend {}. \
         Map: {map_text}, {mean_points:.0} points on average. \
         Priors: the true `camera_from_lidar` perturbed by a translation uniform in ±{} m and roll, pitch and yaw uniform in ±{} deg per axis (seed {}). \
         {solver_text} {gate_text}{ground_text}\n\n{table}\n{sections}\
         Translation error: distance between the estimated and the true camera centre; rotation error: angle of the rotation between them. \
         Medians and means are over the localised frames; a frame that has not been localised (too few matches lifted to map points, or no PnP pose) is counted as a failure, \
         and counts as outside the 0.5 m / 2 deg share. A later iteration that fails keeps the previous estimate. \
         The ground-truth-correspondence row pairs rendered pixels with their true projections: it measures the geometry, not a method.\n\n\
         Figures: `errors.png`, the share of frames (up) with an error up to x (right) for translation (left, 0 to {} m) and rotation (right, 0 to {} deg), \
         the prior in grey and after the last iteration the CR in blue, grey vs. depth in orange, Canny vs. depth edges in green, ground-truth correspondences in purple; \
         `localisation_panel.png`, the first frame's map rendered over its image at the prior (top), at the CR estimate (middle; left out when the CR failed) and at the true pose (bottom).\n\n\
         Commit {commit}.\n",
        run_sentence(run_dir, config),
        frames.len(),
        seq.name,
        options.backend,
        options.max_translation,
        options.max_rotation_deg,
        options.seed,
        figure_limit(options.max_translation),
        figure_limit(options.max_rotation_deg),
    );
    let json = report_json(
        run_dir,
        config,
        &commit,
        &seq.source,
        &test.to_string(),
        &options.backend.to_string(),
        [
            ("max_translation_m", options.max_translation.into()),
            ("max_rotation_deg", options.max_rotation_deg.into()),
            ("iterations", options.iterations.into()),
            ("detector", options.detector.name().into()),
            (
                "orb_features",
                options.detector_settings.orb_features.into(),
            ),
            (
                "orb_patch_size",
                options.detector_settings.orb_patch_size.into(),
            ),
            (
                "sift_contrast_threshold",
                options.detector_settings.sift_contrast_threshold.into(),
            ),
            ("seed", options.seed.into()),
            ("map_radius", options.map_radius.into()),
            ("map_without_own_scan", options.map_without_own_scan.into()),
            ("gate_factor", options.gate_factor.into()),
            ("gate_min_inliers", options.gate_min_inliers.into()),
            ("lifting", format!("{:?}", options.lifting).into()),
            (
                "solver",
                match options.solver {
                    Solver::Pnp => "pnp",
                    Solver::Align { .. } => "align",
                }
                .into(),
            ),
            (
                "align_blurs_px",
                match &options.solver {
                    Solver::Pnp => serde_json::Value::Null,
                    Solver::Align { blurs_px, .. } => serde_json::json!(blurs_px),
                },
            ),
            (
                "align_grid_search",
                matches!(
                    options.solver,
                    Solver::Align {
                        grid_search: true,
                        ..
                    }
                )
                .into(),
            ),
            (
                "align_grid_climbs",
                match options.solver {
                    Solver::Align {
                        grid_search: true,
                        grid_climbs,
                        ..
                    } => grid_climbs.into(),
                    _ => serde_json::Value::Null,
                },
            ),
            (
                "align_grid_spread",
                matches!(
                    options.solver,
                    Solver::Align {
                        grid_search: true,
                        grid_spread: true,
                        ..
                    }
                )
                .into(),
            ),
            (
                "align_grid_render",
                matches!(
                    options.solver,
                    Solver::Align {
                        grid_search: true,
                        grid_render: true,
                        ..
                    }
                )
                .into(),
            ),
            (
                "align_hold_ground",
                matches!(
                    options.solver,
                    Solver::Align {
                        hold_ground: true,
                        ..
                    }
                )
                .into(),
            ),
            (
                "align_free_roll",
                matches!(
                    options.solver,
                    Solver::Align {
                        hold_ground: true,
                        free_roll: true,
                        ..
                    }
                )
                .into(),
            ),
            (
                "align_relevel",
                matches!(
                    options.solver,
                    Solver::Align {
                        hold_ground: true,
                        relevel: true,
                        ..
                    }
                )
                .into(),
            ),
            ("render_margin_px", render_margin_px.into()),
            ("ground_prior", options.ground_prior.into()),
            (
                "ground_mount",
                mount.map_or(serde_json::Value::Null, |m| {
                    serde_json::json!({
                        "height_m": m.plane.height_m,
                        "pitch_deg": m.plane.pitch_deg(),
                        "roll_deg": m.plane.roll_deg(),
                        "frames": m.plane.inliers,
                        "frames_tried": m.frames_tried,
                    })
                }),
            ),
            (
                "ground_levelled",
                mount.map_or(serde_json::Value::Null, |_| {
                    serde_json::json!({
                        "frames": levelled,
                        "translation_median_m": levelled_t,
                        "rotation_median_deg": levelled_r,
                        "share_within": levelled_within,
                    })
                }),
            ),
            ("map_points_mean", mean_points.into()),
            ("map_agreement_m_mean", mean_agreement.into()),
            ("within_translation_m", WITHIN_TRANSLATION_M.into()),
            ("within_rotation_deg", WITHIN_ROTATION_DEG.into()),
            ("summaries", json_summaries(summaries)),
        ],
    )?;
    let figure = error_figure(
        frames,
        options.iterations,
        figure_limit(options.max_translation),
        figure_limit(options.max_rotation_deg),
    )?;
    write_folder_atomic(out, |tmp| -> Result<()> {
        crate::report::write_texts(tmp, &markdown, &json, "frames.csv", &frames_csv(frames))?;
        if mount.is_some() {
            write_atomic(&tmp.join("ground.csv"), ground_csv(frames).as_bytes())?;
        }
        save_rgb(&tmp.join("errors.png"), &figure)?;
        if let Some(panel) = panel {
            save_rgb(&tmp.join("localisation_panel.png"), panel)?;
        }
        Ok(())
    })?;
    Ok(markdown)
}

/// The x range of an error plot: the largest error a prior can have per axis, doubled so that
/// estimates worse than the prior stay visible (at least 1).
fn figure_limit(max_per_axis: f64) -> f64 {
    (2.0 * max_per_axis * 3f64.sqrt()).max(1.0).ceil()
}

/// The map rendered over the image at the prior, at the CR's estimate (`None`: it failed) and
/// at the truth, each under a caption with its error.
pub fn localisation_panel(
    camera: &commonrep_data::Camera,
    map: &crate::localization::pnp::LocalMap,
    grey: &ImageF32,
    prior: &Isometry3<f64>,
    estimate: Option<Isometry3<f64>>,
    range: &DepthRange,
) -> Result<RgbImage> {
    let base = grey_rgb(grey);
    let truth = map.camera_from_map;
    let error = |pose: &Isometry3<f64>| {
        let e = pose_error(&truth, pose);
        format!(
            "{:.2} m, {:.1} deg from the truth",
            e.translation_m, e.rotation_deg
        )
    };
    // A failed CR estimate gets no tile of its own: it would only repeat the prior's.
    let prior_caption = match estimate {
        Some(_) => format!("map at the prior: {}", error(prior)),
        None => format!(
            "map at the prior: {}; the CR estimate failed, the prior is kept",
            error(prior)
        ),
    };
    let mut poses = vec![(*prior, prior_caption)];
    if let Some(pose) = estimate {
        poses.push((pose, format!("map at the CR estimate: {}", error(&pose))));
    }
    poses.push((truth, "map at the true pose".to_string()));
    let mut tiles = Vec::new();
    for (pose, caption) in poses {
        let depth = render(camera, map, &pose, range)?.depth;
        tiles.push((overlay_depth(&base, &depth, range.max_depth)?, caption));
    }
    Ok(captioned_grid(&tiles, 1)?)
}

/// The detector as the report names it, with its settings where they are not OpenCV's.
fn detector_text(options: &LocalizeOptions) -> String {
    let settings = &options.detector_settings;
    match options.detector {
        _ if settings.is_default() => options.detector.name().to_string(),
        crate::matching::Detector::Orb => format!(
            "ORB ({} features, patch size {})",
            settings.orb_features, settings.orb_patch_size
        ),
        crate::matching::Detector::Sift => format!(
            "SIFT (contrast threshold {})",
            settings.sift_contrast_threshold
        ),
        crate::matching::Detector::Learned => options.detector.name().to_string(),
    }
}
