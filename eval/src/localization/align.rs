//! Direct alignment: the pose that makes the rendered side, carried into 3-D, agree best with
//! the camera side, found without matching keypoints.
//!
//! Keypoint matching across a viewpoint change of up to 2 m and 10 degrees keeps almost no right
//! match on real drives (docs/results.md, "Localisation"), while the two CRs do draw many of the
//! same structures as soft bands. Alignment uses all of them at once, in the spirit of
//! Wolcott and Eustice (2014, visual localisation in LiDAR maps by maximising the agreement of
//! camera and rendered map images over the pose) and of edge-based camera-LiDAR registration
//! (Levinson and Thrun, 2013): every rendered pixel with measured support is lifted to its map
//! point; a candidate pose projects those points into the camera side, and the score is the
//! zero-normalised cross-correlation (NCC) of the rendered side's values at the pixels with the
//! camera side's values at the projections. NCC ignores the two sides' offset and scale, so the
//! same score serves the CRs and the no-learning baselines. BFGS over the six pose increments
//! climbs the score, coarse to fine: both sides band-passed around a blur of several pixels give
//! a wide basin first, around one pixel the precision last. The search stays within the
//! plausibility gate's reach of the prior.

use nalgebra::{Isometry3, Matrix6, Point3, Translation3, UnitQuaternion, Vector3, Vector6};

use commonrep_data::densify::densify_depth;
use commonrep_data::preprocess::gaussian_blur;
use commonrep_data::{Camera, ImageF32, Projection};

use crate::localization::pnp::{lift_densified, LocalMap};

/// Camera-side blurs of the coarse-to-fine schedule, pixels at the network size.
pub const DEFAULT_BLURS_PX: [f32; 4] = [8.0, 4.0, 2.0, 1.0];
/// Rendered pixels are sampled every this many pixels in each direction.
pub const SAMPLE_STRIDE: u32 = 2;
/// A sampled rendered pixel needs a measured map point within this many pixels (the densified
/// depth between scan lines is trusted only that close to a measurement).
pub const SUPPORT_RADIUS_PX: u32 = 3;
/// Fewer samples in view than this give no score.
pub const MIN_SAMPLES: usize = 200;
/// The grid search's offsets per rotation axis, spread evenly over the priors' reach (odd, so
/// that the prior itself is one of them).
pub const GRID_ROTATIONS: usize = 5;
/// The grid search's offsets per translation axis.
pub const GRID_TRANSLATIONS: usize = 3;
/// The levelled grid's offsets of the heading (rotation about the camera's y axis), when the
/// ground step has fixed height, pitch and roll (`--ground-prior`).
pub const LEVELLED_GRID_HEADINGS: usize = 9;
/// The levelled grid's offsets per translation axis along the road (lateral and forward).
pub const LEVELLED_GRID_TRANSLATIONS: usize = 5;
/// The grid's best offsets that climb, by default (`--align-grid-climbs`).
pub const GRID_CLIMBS: usize = 4;
/// The band pass's local mean is blurred this many times the level's blur.
pub const BAND_PASS_RATIO: f32 = 4.0;
/// The depth at which a translation step is sized to move a point as far as a rotation step:
/// a typical distance of the structures in a street view, metres.
const STEP_REFERENCE_DEPTH_M: f64 = 10.0;
/// The gradient's central differences step this many blur widths (search units, about pixels).
const GRADIENT_STEP: f64 = 0.5;
/// The first step of a level moves the image by about this many blur widths.
const FIRST_STEP: f64 = 1.0;
/// Blurs below this count as this for the step sizes, pixels.
const MIN_BLUR_PX: f32 = 0.5;
/// BFGS iterations per level at most.
const BFGS_MAX_ITERATIONS: usize = 40;
/// The line search's sufficient-increase constant.
const ARMIJO: f64 = 1e-4;
/// The line search gives up below this fraction of the proposed step.
const MIN_LINE_STEP: f64 = 1.0 / 64.0;
/// A level ends when a step moves less than this (search units, about pixels) ...
const MIN_MOVE_UNITS: f64 = 0.02;
/// ... or gains less NCC than this.
const MIN_GAIN: f64 = 1e-6;

/// A rendered pixel lifted into the map.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// The map point, metres in the map frame.
    pub point: Point3<f64>,
    /// The rendered pixel it was lifted from.
    pub pixel: (u32, u32),
}

/// The view of a side at one level of the schedule: blurred by `blur`, less its local mean
/// (blurred by [`BAND_PASS_RATIO`] times as much), so that the score compares edges and not
/// where in the frame the edges are dense (a street view's layout alone correlates).
pub fn band_pass(image: &ImageF32, blur: f32) -> ImageF32 {
    let fine = gaussian_blur(image, blur);
    let coarse = gaussian_blur(image, BAND_PASS_RATIO * blur.max(MIN_BLUR_PX));
    ImageF32 {
        width: image.width,
        height: image.height,
        data: fine
            .data
            .iter()
            .zip(&coarse.data)
            .map(|(f, c)| f - c)
            .collect(),
    }
}

/// Lifts every [`SAMPLE_STRIDE`]-th rendered pixel with measured support within
/// [`SUPPORT_RADIUS_PX`] (through the densified rendered depth, as the lifting of matches).
pub fn lift_samples(
    camera: &Camera,
    projection: &Projection,
    map: &LocalMap,
    camera_from_map: &Isometry3<f64>,
) -> Vec<Sample> {
    let dense = densify_depth(&projection.depth);
    let (w, h) = (projection.depth.width, projection.depth.height);
    let mut out = Vec::new();
    for y in (0..h).step_by(SAMPLE_STRIDE as usize) {
        for x in (0..w).step_by(SAMPLE_STRIDE as usize) {
            let Some(point) = lift_densified(
                camera,
                projection,
                &dense,
                map,
                camera_from_map,
                x as f32,
                y as f32,
                SUPPORT_RADIUS_PX,
            ) else {
                continue;
            };
            out.push(Sample {
                point,
                pixel: (x, y),
            });
        }
    }
    out
}

/// The camera side's value at a continuous pixel coordinate, bilinear; `None` outside.
fn bilinear(image: &ImageF32, x: f64, y: f64) -> Option<f64> {
    let (w, h) = (image.width as f64, image.height as f64);
    if !(x >= 0.0 && y >= 0.0 && x <= w - 1.0 && y <= h - 1.0) {
        return None;
    }
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let (x0, y0) = (x0 as u32, y0 as u32);
    let x1 = (x0 + 1).min(image.width - 1);
    let y1 = (y0 + 1).min(image.height - 1);
    let at = |x, y| image.get(x, y) as f64;
    Some(
        (1.0 - fy) * ((1.0 - fx) * at(x0, y0) + fx * at(x1, y0))
            + fy * ((1.0 - fx) * at(x0, y1) + fx * at(x1, y1)),
    )
}

/// The NCC of the samples' rendered-side `values` with the camera side at their projections
/// under `camera_from_map`, and how many samples were in view; `None` with fewer than
/// [`MIN_SAMPLES`] in view or a side without variation.
///
/// A sample out of view counts with a camera-side value of 0, the band-passed side's mean:
/// the NCC is that of the rendered samples with the camera side extended by zeros, so a pose
/// neither gains by turning samples it agrees with badly out of view nor loses the samples a
/// wide rendering holds beyond the view.
pub fn score(
    camera: &Camera,
    camera_side: &ImageF32,
    samples: &[Sample],
    values: &[f64],
    camera_from_map: &Isometry3<f64>,
) -> Option<(f64, usize)> {
    let (mut in_view, mut sa, mut sb, mut sab, mut saa, mut sbb) =
        (0usize, 0.0, 0.0, 0.0, 0.0, 0.0);
    for (s, &b) in samples.iter().zip(values) {
        sb += b;
        sbb += b * b;
        let Ok(uv) = camera.project(&(camera_from_map * s.point)) else {
            continue;
        };
        let Some(a) = bilinear(camera_side, uv.x, uv.y) else {
            continue;
        };
        in_view += 1;
        sa += a;
        sab += a * b;
        saa += a * a;
    }
    if in_view < MIN_SAMPLES {
        return None;
    }
    let nf = samples.len() as f64;
    let var_a = nf * saa - sa * sa;
    let var_b = nf * sbb - sb * sb;
    if var_a <= f64::EPSILON * nf * saa.max(1.0) || var_b <= f64::EPSILON * nf * sbb.max(1.0) {
        return None;
    }
    Some(((nf * sab - sa * sb) / (var_a * var_b).sqrt(), in_view))
}

/// The pose `delta * base`, with `delta` given in the search's units ([`Scaled`]).
fn pose_at(base: &Isometry3<f64>, x: &Vector6<f64>, units: &Scaled) -> Isometry3<f64> {
    let w = Vector3::new(x[0], x[1], x[2]) * units.rotation_rad;
    let t = Vector3::new(x[3], x[4], x[5] * FORWARD_UNIT_SCALE) * units.translation_m;
    Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_scaled_axis(w)) * base
}

/// A step along the optical axis moves a point at the reference depth by (its distance from
/// the principal point) / f times a lateral step's pixels, about half at a typical pixel: its
/// unit is this many lateral units, so that the six directions stay on one scale.
const FORWARD_UNIT_SCALE: f64 = 2.0;

/// The search's units: one unit of rotation about a camera axis, or of translation along one,
/// moves the image of a point at [`STEP_REFERENCE_DEPTH_M`] by about a pixel, so that the six
/// directions are on one scale.
struct Scaled {
    rotation_rad: f64,
    translation_m: f64,
}

/// A score below every NCC, for a pose that has none (too few samples in view).
const NO_SCORE: f64 = -2.0;

/// Which of the six pose increments a climb searches.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Freedom {
    /// Rotations about the camera's three axes and translations along them.
    Full,
    /// The heading (rotation about the camera's y axis, down) and the position along the road
    /// (translations along x and z): a start levelled onto the map's ground keeps its height,
    /// pitch and roll, which the image would only trade for a better chance agreement.
    OnGround,
    /// [`Freedom::OnGround`] and the roll (rotation about the optical axis): the levelled
    /// prior keeps its height and pitch, and the image corrects the roll, which the ground
    /// fit sets less well (a road's camber tilts the patch it fits).
    OnGroundWithRoll,
}

impl Freedom {
    /// What a climb searches: on the ground when the start was levelled and the ground is to
    /// be held, with the roll when it is freed; else everything.
    pub fn of(held_ground: bool, free_roll: bool) -> Freedom {
        match (held_ground, free_roll) {
            (true, false) => Freedom::OnGround,
            (true, true) => Freedom::OnGroundWithRoll,
            (false, _) => Freedom::Full,
        }
    }

    /// The increments searched, in [`pose_at`]'s order.
    fn axes(self) -> [bool; 6] {
        match self {
            Freedom::Full => [true; 6],
            Freedom::OnGround => [false, true, false, true, false, true],
            Freedom::OnGroundWithRoll => [false, true, true, true, false, true],
        }
    }
}

/// Maximises `objective` from `x0` over the increments `axes` admits by BFGS on
/// central-difference gradients (step `h`), with a backtracking line search; returns the best
/// point and its value. The other increments keep `x0`'s values: their gradient and inverse
/// Hessian rows stay zero, which the BFGS update preserves.
fn bfgs_ascent(
    objective: &mut dyn FnMut(&Vector6<f64>) -> f64,
    x0: Vector6<f64>,
    h: f64,
    first_step: f64,
    axes: [bool; 6],
) -> (Vector6<f64>, f64) {
    let mask = Matrix6::from_diagonal(&Vector6::from_fn(|i, _| f64::from(u8::from(axes[i]))));
    let gradient = |objective: &mut dyn FnMut(&Vector6<f64>) -> f64, x: &Vector6<f64>| {
        let mut g = Vector6::zeros();
        for i in (0..6).filter(|&i| axes[i]) {
            let mut e = Vector6::zeros();
            e[i] = h;
            g[i] = (objective(&(x + e)) - objective(&(x - e))) / (2.0 * h);
        }
        g
    };
    let mut x = x0;
    let mut fx = objective(&x);
    let mut g = gradient(objective, &x);
    let fresh = |g: &Vector6<f64>| mask * (first_step / g.norm().max(1e-12));
    let mut inverse_hessian = fresh(&g);
    for _ in 0..BFGS_MAX_ITERATIONS {
        let mut p = inverse_hessian * g;
        if g.dot(&p) <= 0.0 {
            inverse_hessian = fresh(&g);
            p = inverse_hessian * g;
        }
        let slope = g.dot(&p);
        let mut alpha = 1.0;
        let accepted = loop {
            let candidate = x + p * alpha;
            let fc = objective(&candidate);
            if fc >= fx + ARMIJO * alpha * slope {
                break Some((candidate, fc));
            }
            alpha /= 2.0;
            if alpha < MIN_LINE_STEP {
                break None;
            }
        };
        let Some((x_new, f_new)) = accepted else {
            break;
        };
        let g_new = gradient(objective, &x_new);
        let s = x_new - x;
        // The curvature pair of the minimised function, -objective.
        let y = g - g_new;
        let sy = s.dot(&y);
        if sy > 1e-12 {
            let rho = 1.0 / sy;
            let i = Matrix6::identity();
            inverse_hessian = mask
                * ((i - s * y.transpose() * rho) * inverse_hessian * (i - y * s.transpose() * rho)
                    + s * s.transpose() * rho)
                * mask;
        }
        let gain = f_new - fx;
        x = x_new;
        fx = f_new;
        g = g_new;
        if s.norm() < MIN_MOVE_UNITS || gain < MIN_GAIN {
            break;
        }
    }
    (x, fx)
}

/// How far a prior may lie from the truth, per axis, as the priors were drawn: the reach of
/// the grid search that precedes the first climb.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PriorReach {
    /// Along each camera axis, metres.
    pub translation_m: f64,
    /// About each camera axis, degrees.
    pub rotation_deg: f64,
}

/// A grid search before the climbs: over the priors' `reach`, keeping the `climbs` best poses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridSearch {
    /// How far the priors may lie from the truth.
    pub reach: PriorReach,
    /// How many of the grid's best poses climb (besides the start).
    pub climbs: usize,
    /// The start was levelled onto the ground (`ground`): the grid spans only the heading and
    /// the position along the road, more finely.
    pub levelled: bool,
    /// At most one climb per position of the grid (its best rotation): scored on the start's
    /// rendering, a position's parallax is wrong, so climbs, each re-rendered later, should
    /// start from different positions rather than from several headings at one.
    pub spread: bool,
    /// Score each position of the grid on the map rendered there ([`grid_positions`],
    /// [`best_rotation`]), so that its parallax is right, and climb from the best positions'
    /// own renderings: one climb per position.
    pub rendered: bool,
}

impl GridSearch {
    /// Offsets per axis: rotations about the camera's x, y, z, then translations along them.
    pub fn axis_counts(&self) -> [usize; 6] {
        if self.levelled {
            let (h, t) = (LEVELLED_GRID_HEADINGS, LEVELLED_GRID_TRANSLATIONS);
            [1, h, 1, t, 1, t]
        } else {
            let (r, t) = (GRID_ROTATIONS, GRID_TRANSLATIONS);
            [r, r, r, t, t, t]
        }
    }
}

/// `count` offsets spread evenly over `[-reach, reach]`; the single offset 0 for a count of 1.
fn grid_axis(count: usize, reach: f64) -> Vec<f64> {
    if count <= 1 {
        return vec![0.0];
    }
    (0..count)
        .map(|i| reach * (2.0 * i as f64 / (count - 1) as f64 - 1.0))
        .collect()
}

/// The samples (and their values) on a grid `step` pixels wide: a coarse level's blur
/// makes its neighbours redundant, and the grid search scores thousands of poses.
fn thinned(samples: &[Sample], values: &[f64], step: u32) -> (Vec<Sample>, Vec<f64>) {
    samples
        .iter()
        .zip(values)
        .filter(|(s, _)| s.pixel.0 % step == 0 && s.pixel.1 % step == 0)
        .map(|(s, &v)| (*s, v))
        .unzip()
}

/// The grid's offsets (search units) per axis, in [`pose_at`]'s order: `counts` offsets over
/// the rotation reach for the rotations, over the translation reach for the translations.
fn grid_axes(counts: [usize; 6], rotation_units: f64, translation_units: f64) -> Vec<Vec<f64>> {
    counts
        .iter()
        .enumerate()
        .map(|(i, &n)| {
            let reach = match i {
                0..=2 => rotation_units,
                // The forward unit is FORWARD_UNIT_SCALE lateral ones: the same reach in metres.
                5 => translation_units / FORWARD_UNIT_SCALE,
                _ => translation_units,
            };
            grid_axis(n, reach)
        })
        .collect()
}

/// The offsets (search units) to climb from: the `climbs` best of a grid over the
/// priors' reach (`counts` offsets per axis, as [`GridSearch::axis_counts`]), best first, and
/// the start itself (offset 0) if it is not among them; with `one_per_position`, at most one
/// offset per translation of the grid ([`GridSearch::spread`]). Offsets the `objective` gives
/// no score are never chosen.
pub fn grid_starts(
    objective: &mut dyn FnMut(&Vector6<f64>) -> f64,
    rotation_units: f64,
    translation_units: f64,
    counts: [usize; 6],
    climbs: usize,
    one_per_position: bool,
) -> Vec<Vector6<f64>> {
    let axes = grid_axes(counts, rotation_units, translation_units);
    let mut scored = Vec::new();
    let total: usize = axes.iter().map(Vec::len).product();
    for mut k in 0..total {
        let mut x = Vector6::zeros();
        for (i, axis) in axes.iter().enumerate().rev() {
            x[i] = axis[k % axis.len()];
            k /= axis.len();
        }
        let value = objective(&x);
        if value > NO_SCORE {
            scored.push((value, x));
        }
    }
    scored.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut starts: Vec<Vector6<f64>> = Vec::with_capacity(climbs + 1);
    for (_, x) in &scored {
        if starts.len() == climbs {
            break;
        }
        let position = |v: &Vector6<f64>| (v[3], v[4], v[5]);
        if one_per_position && starts.iter().any(|s| position(s) == position(x)) {
            continue;
        }
        starts.push(*x);
    }
    if !starts.contains(&Vector6::zeros()) {
        starts.push(Vector6::zeros());
    }
    starts
}

/// What an alignment found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Alignment {
    /// The best pose found.
    pub camera_from_map: Isometry3<f64>,
    /// Its score on the sharp camera side (the last level's blur).
    pub score: f64,
    /// The starting pose's score on the same side; `None` where it had none.
    pub start_score: Option<f64>,
    /// Samples in view at the answer.
    pub in_view: usize,
}

/// The samples' values on a level's view of the rendered side.
pub fn sample_values(rendered: &ImageF32, samples: &[Sample]) -> Vec<f64> {
    samples
        .iter()
        .map(|s| rendered.get(s.pixel.0, s.pixel.1) as f64)
        .collect()
}

/// One level of the schedule: the band-passed camera side and the samples' values on the
/// band-passed rendered side.
pub struct Level {
    blur: f32,
    side: ImageF32,
    values: Vec<f64>,
}

impl Level {
    /// The level of `blur` from the camera side already band-passed at that blur (it does not
    /// depend on where the map is rendered) and the rendered side, sampled at `samples`.
    pub fn new(
        blur: f32,
        camera_band: ImageF32,
        rendered_side: &ImageF32,
        samples: &[Sample],
    ) -> Self {
        Level {
            blur,
            side: camera_band,
            values: sample_values(&band_pass(rendered_side, blur), samples),
        }
    }

    /// The score of `camera_from_map` on this level.
    pub fn score(
        &self,
        camera: &Camera,
        samples: &[Sample],
        camera_from_map: &Isometry3<f64>,
    ) -> Option<f64> {
        score(camera, &self.side, samples, &self.values, camera_from_map).map(|(s, _)| s)
    }
}

/// The levels of the blur schedule `blurs_px` for samples lifted from `rendered_side`.
pub fn levels(
    camera_side: &ImageF32,
    rendered_side: &ImageF32,
    samples: &[Sample],
    blurs_px: &[f32],
) -> Vec<Level> {
    blurs_px
        .iter()
        .map(|&blur| Level::new(blur, band_pass(camera_side, blur), rendered_side, samples))
        .collect()
}

/// Climbs from `start` moved by `first_offset` (search units) through every level, each
/// level from the previous one's answer; `None` when no level scores its starting pose.
/// Returns the answer, its score and samples in view on the last level climbed.
#[allow(clippy::too_many_arguments)]
fn climb(
    camera: &Camera,
    samples: &[Sample],
    levels: &[Level],
    start: &Isometry3<f64>,
    first_offset: Vector6<f64>,
    units: &Scaled,
    freedom: Freedom,
    admissible: &dyn Fn(&Isometry3<f64>) -> bool,
) -> Option<(Isometry3<f64>, f64, usize)> {
    let mut current = pose_at(start, &first_offset, units);
    let mut last = None;
    for level in levels {
        if score(camera, &level.side, samples, &level.values, &current).is_none() {
            continue;
        }
        let base = current;
        let mut objective = |x: &Vector6<f64>| {
            let pose = pose_at(&base, x, units);
            if !admissible(&pose) {
                return NO_SCORE;
            }
            score(camera, &level.side, samples, &level.values, &pose).map_or(NO_SCORE, |(s, _)| s)
        };
        let width = level.blur.max(MIN_BLUR_PX) as f64;
        let (x, _) = bfgs_ascent(
            &mut objective,
            Vector6::zeros(),
            GRADIENT_STEP * width,
            FIRST_STEP * width,
            freedom.axes(),
        );
        current = pose_at(&base, &x, units);
        let (best, in_view) = score(camera, &level.side, samples, &level.values, &current)?;
        last = Some((current, best, in_view));
    }
    last
}

/// Aligns the samples (lifted from `rendered_side`) to the camera side from `start` through the
/// blur schedule `blurs_px` (coarse to fine), searching only the increments `freedom` admits
/// and poses `admissible` admits: the best of [`climbs`] on the schedule's [`levels`].
#[allow(clippy::too_many_arguments)]
pub fn align(
    camera: &Camera,
    camera_side: &ImageF32,
    rendered_side: &ImageF32,
    samples: &[Sample],
    start: &Isometry3<f64>,
    blurs_px: &[f32],
    grid: Option<&GridSearch>,
    freedom: Freedom,
    admissible: &dyn Fn(&Isometry3<f64>) -> bool,
) -> Option<Alignment> {
    let levels = levels(camera_side, rendered_side, samples, blurs_px);
    climbs(camera, samples, &levels, start, grid, freedom, admissible)
        .into_iter()
        .next()
}

/// The search's units for `camera` ([`Scaled`]).
fn search_units(camera: &Camera) -> Scaled {
    let f = camera.intrinsics().fx.max(f64::EPSILON);
    Scaled {
        rotation_rad: 1.0 / f,
        translation_m: STEP_REFERENCE_DEPTH_M / f,
    }
}

/// The grid search's objective: the score on the `coarse` level of `start` moved by an offset
/// (search units), on the samples thinned to the level's blur; [`NO_SCORE`] for a pose that is
/// not `admissible` or has no score.
fn coarse_objective<'a>(
    camera: &'a Camera,
    samples: &[Sample],
    coarse: &'a Level,
    start: &'a Isometry3<f64>,
    admissible: &'a dyn Fn(&Isometry3<f64>) -> bool,
) -> impl FnMut(&Vector6<f64>) -> f64 + 'a {
    let units = search_units(camera);
    let step = SAMPLE_STRIDE * ((coarse.blur / 2.0).round() as u32 / SAMPLE_STRIDE).max(1);
    let (few, few_values) = thinned(samples, &coarse.values, step);
    move |x| {
        let pose = pose_at(start, x, &units);
        if !admissible(&pose) {
            return NO_SCORE;
        }
        score(camera, &coarse.side, &few, &few_values, &pose).map_or(NO_SCORE, |(s, _)| s)
    }
}

/// The grid's positions around `start` (its translations, without rotation), for a grid
/// search that scores each position on the map rendered there ([`GridSearch::rendered`]).
pub fn grid_positions(
    camera: &Camera,
    grid: &GridSearch,
    start: &Isometry3<f64>,
) -> Vec<Isometry3<f64>> {
    let units = search_units(camera);
    let mut counts = grid.axis_counts();
    counts[..3].fill(1);
    let axes = grid_axes(counts, 0.0, grid.reach.translation_m / units.translation_m);
    let mut out = Vec::new();
    for &tx in &axes[3] {
        for &ty in &axes[4] {
            for &tz in &axes[5] {
                out.push(pose_at(
                    start,
                    &Vector6::new(0.0, 0.0, 0.0, tx, ty, tz),
                    &units,
                ));
            }
        }
    }
    out
}

/// The best of the grid's rotations at `position` on the `coarse` level (samples lifted from
/// the map rendered at `position`), with its score; `None` when none is admissible and scored.
pub fn best_rotation(
    camera: &Camera,
    samples: &[Sample],
    coarse: &Level,
    position: &Isometry3<f64>,
    grid: &GridSearch,
    admissible: &dyn Fn(&Isometry3<f64>) -> bool,
) -> Option<(Isometry3<f64>, f64)> {
    let units = search_units(camera);
    let mut counts = grid.axis_counts();
    counts[3..].fill(1);
    let mut objective = coarse_objective(camera, samples, coarse, position, admissible);
    let best = *grid_starts(
        &mut objective,
        grid.reach.rotation_deg.to_radians() / units.rotation_rad,
        0.0,
        counts,
        1,
        false,
    )
    .first()?;
    let value = objective(&best);
    (value > NO_SCORE).then(|| (pose_at(position, &best, &units), value))
}

/// Every climb through `levels` from `start` over the increments `freedom` admits, best score
/// first; empty when the start has no
/// score at any level (too few samples in view). Without a `grid`, the one climb from the
/// start. With one, a grid of poses over its reach is scored first on the coarsest level
/// ([`grid_starts`]), and the best few and the start each climb through the whole schedule,
/// ranked by their score on the sharpest level (the coarse levels' wide basins also let wrong
/// poses score well; the sharp level tells them apart best).
#[allow(clippy::too_many_arguments)]
pub fn climbs(
    camera: &Camera,
    samples: &[Sample],
    levels: &[Level],
    start: &Isometry3<f64>,
    grid: Option<&GridSearch>,
    freedom: Freedom,
    admissible: &dyn Fn(&Isometry3<f64>) -> bool,
) -> Vec<Alignment> {
    let units = search_units(camera);
    let Some(sharpest) = levels.last() else {
        return Vec::new();
    };
    let starts = match (grid, levels.first()) {
        (Some(grid), Some(coarse)) => {
            let mut objective = coarse_objective(camera, samples, coarse, start, admissible);
            grid_starts(
                &mut objective,
                grid.reach.rotation_deg.to_radians() / units.rotation_rad,
                grid.reach.translation_m / units.translation_m,
                grid.axis_counts(),
                grid.climbs,
                grid.spread,
            )
        }
        _ => vec![Vector6::zeros()],
    };
    let start_score = sharpest.score(camera, samples, start);
    let mut found: Vec<Alignment> = starts
        .into_iter()
        .filter_map(|x0| {
            climb(
                camera, samples, levels, start, x0, &units, freedom, admissible,
            )
        })
        .map(|(answer, best, in_view)| Alignment {
            camera_from_map: answer,
            score: best,
            start_score,
            in_view,
        })
        .collect();
    found.sort_by(|a, b| b.score.total_cmp(&a.score));
    found
}
