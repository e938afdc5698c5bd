//! `commonrep localize`: a trained run localises the test frames' cameras in their LiDAR maps
//! from perturbed priors, with the CR and the no-learning baselines, and writes a report folder
//! (Markdown, JSON, per-frame CSV, figures) that appears whole or not at all.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Mutex};
use std::thread;

use image::RgbImage;
use nalgebra::Isometry3;

use commonrep_data::image_io::check_new_folder;
use commonrep_data::preprocess::{CannyParams, DepthEncoding};
use commonrep_data::sampler::SplitMix64;
use commonrep_data::{Camera, DepthRange, FrameRange, ImageF32, Sequence};
use commonrep_train::config::DataSource;
use commonrep_train::data::{network_camera, open_source, prepare, PreparedFrame};
use commonrep_train::inference::Run;
use commonrep_train::{Backend, TrainConfig};

use crate::localization::align::PriorReach;
use crate::localization::ground::{
    frame_planes, level, mount_from_planes, spread_frames, GroundMount, Levelled,
};
use crate::localization::pnp::{
    build_map, draw_perturbation, localize_frame, perturbed_prior, pose_error, GroundRefit,
    Lifting, LocalMap, LocalizeInput, Method, PlausibilityGate, Solver, EMPTY_MAP_WHY,
};
use crate::localization::report::{
    localisation_panel, summarise, write_report, FrameResult, GroundStart, ReportInputs,
    StageSummary,
};
use crate::matching::{Detector, DetectorSettings};
use crate::run_data::{test_data, TestSplit};
use crate::{EvalError, Result};

/// docs/architecture.md, "Localisation metrics"'s default perturbation limits, per axis.
pub const DEFAULT_MAX_TRANSLATION_M: f64 = 2.0;
/// The default limit of roll, pitch and yaw, degrees.
pub const DEFAULT_MAX_ROTATION_DEG: f64 = 10.0;

/// Settings of `commonrep localize`.
#[derive(Debug, Clone)]
pub struct LocalizeOptions {
    /// Test frames (default: the run's validation split).
    pub range: Option<FrameRange>,
    /// Localise only the first N test frames; `None`: all.
    pub frames: Option<usize>,
    /// Another data source than the run's (same camera model and size expected).
    pub data: Option<DataSource>,
    /// The priors' translation limit per camera axis, metres.
    pub max_translation: f64,
    /// The priors' limit of roll, pitch and yaw, degrees, in [0, 180).
    pub max_rotation_deg: f64,
    /// Rounds of render, match, PnP (at least 1).
    pub iterations: usize,
    /// The feature detector of every method.
    pub detector: Detector,
    /// Its settings, the same for every method.
    pub detector_settings: DetectorSettings,
    /// Seed of the perturbations.
    pub seed: u64,
    /// Map mode: merge the scans of this many frames on each side (needs poses); 0: the
    /// frame's own scan.
    pub map_radius: usize,
    /// Map mode without the frame's own scans: the map holds only the neighbours' scans.
    pub map_without_own_scan: bool,
    /// The backend the CRs are computed on.
    pub backend: Backend,
    /// The plausibility gate's margin over the priors' reach (0: no gate).
    pub gate_factor: f64,
    /// The gate's least number of PnP inliers.
    pub gate_min_inliers: usize,
    /// How matched rendered keypoints become map points.
    pub lifting: Lifting,
    /// How each iteration turns the two sides into a pose.
    pub solver: Solver,
    /// Level each prior onto the map's ground with the camera's mount measured on the run's
    /// training frames, before any method starts ([`crate::localization::ground`]).
    pub ground_prior: bool,
    /// Frames localised side by side, each on a worker thread with its own copy of the run
    /// (at least 1; the results do not depend on it).
    pub jobs: usize,
}

/// The default of [`LocalizeOptions::jobs`]: one per core this process may use.
pub fn default_jobs() -> usize {
    thread::available_parallelism().map_or(1, |n| n.get())
}

/// The most frames localised side by side: each holds a copy of the run and its frame's map.
pub const MAX_JOBS: usize = 64;

/// The largest camera-side blur of direct alignment, pixels (a wider one spreads a network-size
/// image into a constant).
pub const MAX_ALIGN_BLUR_PX: f32 = 32.0;

/// The most grid poses that climb: each is followed through every iteration, at the cost of
/// a climb and a rendering (and a depth CR) per iteration.
pub const MAX_GRID_CLIMBS: usize = 64;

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
            detector_settings: DetectorSettings::default(),
            seed: 0,
            map_radius: 0,
            map_without_own_scan: false,
            backend: Backend::Flex,
            gate_factor: DEFAULT_GATE_FACTOR,
            gate_min_inliers: DEFAULT_GATE_MIN_INLIERS,
            lifting: Lifting::Nearest,
            solver: Solver::Pnp,
            ground_prior: false,
            jobs: default_jobs(),
        }
    }
}

/// What [`localize_run`] wrote into the report folder, for the caller to print.
pub struct LocalizeReport {
    /// Every frame's results.
    pub frames: Vec<FrameResult>,
    /// Every method and stage, summarised over the frames.
    pub summaries: Vec<StageSummary>,
    /// The text of `report.md`.
    pub markdown: String,
}

fn check_options(options: &LocalizeOptions) -> Result<()> {
    let bad = |option, why: String| Err(EvalError::Option { option, why });
    if options.iterations == 0 {
        return bad("iterations", "must be at least 1".into());
    }
    if !(options.gate_factor.is_finite() && options.gate_factor >= 0.0) {
        return bad(
            "gate_factor",
            format!(
                "{} must be a non-negative number (0: no gate)",
                options.gate_factor
            ),
        );
    }
    if !(options.max_translation.is_finite() && options.max_translation >= 0.0) {
        return bad(
            "max_translation",
            format!(
                "{} must be a non-negative number of metres",
                options.max_translation
            ),
        );
    }
    if !(options.max_rotation_deg.is_finite() && (0.0..180.0).contains(&options.max_rotation_deg)) {
        return bad(
            "max_rotation_deg",
            format!("{} must be in [0, 180) degrees", options.max_rotation_deg),
        );
    }
    if let Solver::Align {
        blurs_px,
        grid_search,
        grid_climbs,
        grid_spread,
        grid_render,
        hold_ground,
        free_roll,
        relevel,
    } = &options.solver
    {
        if blurs_px.is_empty()
            || !blurs_px
                .iter()
                .all(|b| b.is_finite() && (0.0..=MAX_ALIGN_BLUR_PX).contains(b))
        {
            return bad(
                "align_blurs",
                format!(
                    "{blurs_px:?} must be one or more blurs in [0, {MAX_ALIGN_BLUR_PX}] pixels"
                ),
            );
        }
        if *grid_search && !(1..=MAX_GRID_CLIMBS).contains(grid_climbs) {
            return bad(
                "align_grid_climbs",
                format!("{grid_climbs} must be in [1, {MAX_GRID_CLIMBS}]"),
            );
        }
        // Each option that refines another one, with the one it needs, in the order checked.
        for (on, needed, option, why) in [
            (
                *grid_spread,
                *grid_search,
                "align_grid_spread",
                "spreads the grid search's climbs: it needs the grid search",
            ),
            (
                *grid_render,
                *grid_search,
                "align_grid_render",
                "scores the grid search's positions on their own renderings: it needs the grid search",
            ),
            (
                *free_roll,
                *hold_ground,
                "align_free_roll",
                "frees the roll of a held ground: it needs --align-hold-ground",
            ),
            (
                *relevel,
                *hold_ground,
                "align_relevel",
                "re-levels the estimates of a held ground: it needs --align-hold-ground",
            ),
            (
                *hold_ground,
                options.ground_prior,
                "align_hold_ground",
                "holds a levelled prior's height, pitch and roll: it needs the ground step \
                 (--ground-prior) to level the prior first",
            ),
        ] {
            if on && !needed {
                return bad(option, why.into());
            }
        }
    }
    if options.map_without_own_scan && options.map_radius == 0 {
        return bad("map_without_own_scan", EMPTY_MAP_WHY.into());
    }
    if !(1..=MAX_JOBS).contains(&options.jobs) {
        return bad(
            "jobs",
            format!("{} must be in [1, {MAX_JOBS}]", options.jobs),
        );
    }
    if options.frames == Some(0) {
        return bad("frames", "must be at least 1".into());
    }
    Ok(())
}

/// The margin direct alignment's grid search renders beyond each side of the view: as far as
/// the priors' largest rotation turns the view (`f tan(rotation)`), at most the view's larger
/// side, rounded up to keep the wide canvas a multiple of the network's `size_multiple`.
/// Without the grid search, 0: the climb alone starts close enough for the view itself.
pub fn render_margin(
    solver: &Solver,
    camera: &Camera,
    reach: &PriorReach,
    size_multiple: u32,
) -> u32 {
    if !matches!(
        solver,
        Solver::Align {
            grid_search: true,
            ..
        }
    ) {
        return 0;
    }
    let k = camera.intrinsics();
    let largest = k.width.max(k.height) as f64;
    let turn = k.fx.max(k.fy) * reach.rotation_deg.to_radians().tan();
    let step = (size_multiple / 2).max(1) as f64;
    ((turn.clamp(0.0, largest) / step).ceil() * step) as u32
}

/// Seeds the ground fits' RANSAC apart from the priors' stream, so that the priors do not
/// depend on whether the ground step runs.
const GROUND_SEED: u64 = 0x6772_6f75_6e64;
/// Spreads the frames' re-levelling seeds apart (the golden-ratio increment of SplitMix64).
const REFIT_SEED_STRIDE: u64 = 0x9E37_79B9_7F4A_7C15;

/// The camera's mount on the road, measured on the own scans of up to
/// [`crate::localization::ground::MOUNT_FRAMES_PER_SOURCE`] frames of each of `config`'s
/// training sources.
pub fn measure_mount(config: &TrainConfig) -> Result<GroundMount> {
    let mut rng = SplitMix64::new(GROUND_SEED);
    let mut planes = Vec::new();
    let mut tried = 0;
    let splits = config.data.train_splits();
    for split in &splits {
        let seq = open_source(&split.source)?.split(split.frames)?;
        let frames = spread_frames(seq.frames.len());
        tried += frames.len();
        planes.extend(frame_planes(&seq, &frames, &mut rng)?);
    }
    mount_from_planes(&planes, tried).ok_or(EvalError::NoGround {
        frames: tried,
        sources: splits.len(),
    })
}

/// Localises the test frames of `run_dir` and writes the report into `out` (absent or empty).
pub fn localize_run(
    run_dir: &Path,
    options: &LocalizeOptions,
    out: &Path,
) -> Result<LocalizeReport> {
    check_new_folder(out)?;
    check_options(options)?;
    options.detector_settings.check()?;
    let run = Run::open(run_dir, options.backend)?;
    let (data, source, range) = test_data(
        &run,
        TestSplit::Validation(options.data.as_ref()),
        options.range,
    )?;
    let seq = open_source(&source)?;
    let camera = network_camera(&seq, &data, &source)?;
    let available = seq.split(range)?.len();
    // `frames` is "at most N", like the evaluation's pairs.
    let count = options.frames.map_or(available, |n| n.min(available));
    if count == 0 {
        return Err(EvalError::NoTestFrames {
            data: seq.source.clone(),
            range: range.to_string(),
        });
    }
    let test = FrameRange {
        start: range.start,
        end: Some(range.start + count),
    };
    let prepared = prepare(&seq, &data, &source, test)?;
    let depth_range = DepthRange::new(data.min_depth, data.max_depth)?;
    let encoding = data.depth_encoding;
    let canny = data.canny.params();
    let gate = (options.gate_factor > 0.0).then(|| {
        PlausibilityGate::for_priors(
            options.max_translation,
            options.max_rotation_deg,
            options.gate_factor,
            options.gate_min_inliers,
        )
    });
    let reach = PriorReach {
        translation_m: options.max_translation,
        rotation_deg: options.max_rotation_deg,
    };
    let render_margin_px = render_margin(&options.solver, &camera, &reach, run.size_multiple());
    let mount = if options.ground_prior {
        Some(measure_mount(&run.config)?)
    } else {
        None
    };
    let shared = FrameShared {
        run_dir,
        options,
        camera: &camera,
        prepared: &prepared,
        range: depth_range,
        encoding,
        densify: data.densify,
        canny,
        gate,
        reach,
        render_margin_px,
        mount: mount.as_ref(),
    };
    let (frames, figure_frame) = localize_frames(&seq, test.start, &shared)?;
    let summaries = summarise(&frames, options.iterations);
    let markdown = write_report(
        out,
        &ReportInputs {
            run_dir,
            config: &run.config,
            sequence: &seq,
            test,
            options,
            gate,
            render_margin_px,
            mount: mount.as_ref(),
        },
        &frames,
        &summaries,
        Some(&figure_frame),
    )?;
    Ok(LocalizeReport {
        frames,
        summaries,
        markdown,
    })
}

/// What every frame's localisation shares: the run, the options and the test frames.
struct FrameShared<'a> {
    run_dir: &'a Path,
    options: &'a LocalizeOptions,
    camera: &'a Camera,
    prepared: &'a [PreparedFrame],
    range: DepthRange,
    encoding: DepthEncoding,
    densify: bool,
    canny: CannyParams,
    gate: Option<PlausibilityGate>,
    reach: PriorReach,
    render_margin_px: u32,
    mount: Option<&'a GroundMount>,
}

/// One frame, ready to localise: its map and its prior, drawn in frame order.
struct FrameJob {
    /// Position among the test frames.
    position: usize,
    /// Frame index in the sequence.
    index: usize,
    map: LocalMap,
    prior: Isometry3<f64>,
    /// The ground step's outcome (`None`: no ground step; `Some(None)`: no plane found).
    levelled: Option<Option<Levelled>>,
}

/// The worker threads of [`localize_frames`]: the options' jobs, at most one per frame.
fn worker_count(options: &LocalizeOptions, frames: usize) -> usize {
    options.jobs.min(frames).max(1)
}

/// Localises every test frame, [`LocalizeOptions::jobs`] at a time, and returns their
/// results in frame order with the figure of the first frame.
///
/// Maps, priors and levelled priors are made on this thread in frame order (the priors and the
/// ground fits draw from one stream each, so a frame's prior never depends on the number of
/// workers); each worker opens its own copy of the run, so results are the same for every
/// number of jobs. At most `jobs` frames wait for a worker, which bounds the maps in memory.
fn localize_frames(
    seq: &Sequence,
    first: usize,
    shared: &FrameShared<'_>,
) -> Result<(Vec<FrameResult>, RgbImage)> {
    let options = shared.options;
    let count = shared.prepared.len();
    let workers = worker_count(options, count);
    let (sender, receiver) = mpsc::sync_channel::<FrameJob>(workers);
    let receiver = Mutex::new(receiver);
    let results: Mutex<Vec<Option<FrameResult>>> = Mutex::new(vec![None; count]);
    let figure: Mutex<Option<RgbImage>> = Mutex::new(None);
    let failed = AtomicBool::new(false);
    let (produced, worked) = thread::scope(|scope| {
        let handles: Vec<_> = (0..workers)
            .map(|_| {
                scope.spawn(|| -> Result<()> {
                    let outcome = frame_worker(shared, &receiver, &results, &figure);
                    if outcome.is_err() {
                        failed.store(true, Ordering::Relaxed);
                    }
                    outcome
                })
            })
            .collect();
        let produced = produce_jobs(seq, first, count, shared, &sender, &failed);
        // Workers leave once the queue is empty and closed.
        drop(sender);
        let worked: Vec<Result<()>> = handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|panic| std::panic::resume_unwind(panic))
            })
            .collect();
        (produced, worked)
    });
    // A worker's error is the first cause; the producer only stops because of it.
    for outcome in worked {
        outcome?;
    }
    produced?;
    // Every worker and the producer finished without error: every frame was queued and
    // localised, the first included.
    let frames = results
        .into_inner()
        .unwrap_or_else(|e| e.into_inner())
        .into_iter()
        .collect::<Option<Vec<_>>>()
        .expect("every queued frame has its result");
    let figure = figure
        .into_inner()
        .unwrap_or_else(|e| e.into_inner())
        .expect("the first frame has its figure");
    Ok((frames, figure))
}

/// Makes each frame's map and prior in frame order and queues it, until every frame is queued,
/// a worker failed, or the workers are gone.
fn produce_jobs(
    seq: &Sequence,
    first: usize,
    count: usize,
    shared: &FrameShared<'_>,
    sender: &mpsc::SyncSender<FrameJob>,
    failed: &AtomicBool,
) -> Result<()> {
    let options = shared.options;
    let mut ground_rng = SplitMix64::new(GROUND_SEED ^ options.seed);
    let mut rng = SplitMix64::new(options.seed);
    for position in 0..count {
        if failed.load(Ordering::Relaxed) {
            return Ok(());
        }
        let index = first + position;
        let map = build_map(
            seq,
            index,
            options.map_radius,
            !options.map_without_own_scan,
        )?;
        let perturbation =
            draw_perturbation(&mut rng, options.max_translation, options.max_rotation_deg);
        let prior = perturbed_prior(&map.camera_from_map, &perturbation);
        let levelled = shared
            .mount
            .map(|m| level(&prior, &map.cloud, m, &mut ground_rng));
        let job = FrameJob {
            position,
            index,
            map,
            prior,
            levelled,
        };
        if sender.send(job).is_err() {
            return Ok(());
        }
    }
    Ok(())
}

/// One worker: its own copy of the run, then frames from the queue until it is closed.
fn frame_worker(
    shared: &FrameShared<'_>,
    receiver: &Mutex<mpsc::Receiver<FrameJob>>,
    results: &Mutex<Vec<Option<FrameResult>>>,
    figure: &Mutex<Option<RgbImage>>,
) -> Result<()> {
    let run = Run::open(shared.run_dir, shared.options.backend)?;
    loop {
        // The lock is held only while taking a job, so that the workers localise side by side.
        let next = receiver.lock().unwrap_or_else(|e| e.into_inner()).recv();
        let Ok(job) = next else {
            return Ok(());
        };
        let (result, panel) = localize_job(&run, shared, &job)?;
        if let Some(panel) = panel {
            *figure.lock().unwrap_or_else(|e| e.into_inner()) = Some(panel);
        }
        results.lock().unwrap_or_else(|e| e.into_inner())[job.position] = Some(result);
    }
}

/// Every method on one frame, and the figure when it is the first.
fn localize_job(
    run: &Run,
    shared: &FrameShared<'_>,
    job: &FrameJob,
) -> Result<(FrameResult, Option<RgbImage>)> {
    let options = shared.options;
    let frame = &shared.prepared[job.position];
    let grey = &frame.image;
    let map = &job.map;
    let generate_depth = |d: &ImageF32| -> Result<ImageF32> { Ok(run.generate(d, false)?) };
    let cr_image = run.generate(frame.camera_input(), true)?;
    let input = LocalizeInput {
        camera: shared.camera,
        grey,
        map,
        range: shared.range,
        encoding: shared.encoding,
        densify: shared.densify,
        gate: shared.gate,
        lifting: options.lifting,
        canny: shared.canny,
        detector: options.detector,
        detector_settings: options.detector_settings,
        cr_image: Some(&cr_image),
        depth_cr: Some(&generate_depth),
        solver: options.solver.clone(),
        reach: shared.reach,
        render_margin_px: shared.render_margin_px,
        levelled_prior: job.levelled.flatten().map(|l| l.camera_from_map),
        ground_refit: shared.mount.map(|mount| GroundRefit {
            mount,
            seed: GROUND_SEED ^ options.seed ^ (job.index as u64).wrapping_mul(REFIT_SEED_STRIDE),
        }),
    };
    let mut results = Vec::with_capacity(Method::ALL.len());
    for method in Method::ALL {
        results.push(localize_frame(
            &input,
            method,
            &job.prior,
            options.iterations,
        )?);
    }
    let panel = if job.position == 0 {
        Some(localisation_panel(
            shared.camera,
            map,
            grey,
            &job.prior,
            results
                .iter()
                .find(|r| r.method == Method::Cr)
                .and_then(|r| r.iterations.last())
                .and_then(|it| it.estimate),
            &shared.range,
        )?)
    } else {
        None
    };
    let result = FrameResult {
        frame: job.index,
        map_points: map.cloud.len(),
        map_scans: map.scans,
        map_agreement_m: map.agreement_m,
        ground: job.levelled.map(|l| GroundStart {
            levelled: l.map(|l| {
                (
                    pose_error(&map.camera_from_map, &l.camera_from_map),
                    l.plane.inliers,
                )
            }),
        }),
        results,
    };
    Ok((result, panel))
}
