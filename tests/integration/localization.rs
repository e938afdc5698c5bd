//! Localisation: PnP from ground-truth correspondences recovers a known perturbation (which
//! checks the lifting, the frames and the signs), iteration keeps a converged estimate, frames
//! without matches are failures, and the command's report and bad input.

use nalgebra::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};

use commonrep_data::preprocess::{canny_edges, encode_depth, CannyParams, DepthEncoding};
use commonrep_data::sampler::SplitMix64;
use commonrep_data::synth::{drive_name, generate, SynthConfig};
use commonrep_data::{Camera, DepthRange, ImageF32, Sequence};
use commonrep_eval::localization::align::{
    align, band_pass, grid_positions, grid_starts, lift_samples, sample_values, score, Alignment,
    Freedom, GridSearch, PriorReach, DEFAULT_BLURS_PX, GRID_CLIMBS,
};
use commonrep_eval::localization::command::render_margin;
use commonrep_eval::localization::ground::{
    fit_ground, frame_planes, level, mount_from_planes, PRIOR_REGION,
};
use commonrep_eval::localization::pnp::{
    build_map, draw_perturbation, ground_truth_correspondences, lift, lift_densified,
    localize_frame, perturbed_prior, pose_error, render, solve_pnp, Correspondence, Failure,
    GroundRefit, Lifting, LocalMap, LocalizeInput, Method, PlausibilityGate, PnpFailure, Solver,
};
use commonrep_eval::localization::report::{frames_csv, summarise, FrameResult};
use commonrep_eval::matching::Detector;

use crate::helpers::*;

/// A synthetic drive with poses, its camera fitted to 248x72, and the map of frame 1.
fn scene(dir: &std::path::Path) -> (Sequence, Camera, LocalMap) {
    let out = dir.join("s");
    generate(
        &out,
        &SynthConfig {
            frames: 3,
            seed: 4,
            ..SynthConfig::default()
        },
    )
    .unwrap();
    let seq = Sequence::kitti_raw(&out.join(drive_name(0)), 2).unwrap();
    let (camera, _) = seq.camera.fit_to_size(248, 72).unwrap();
    let map = build_map(&seq, 1, 0, true).unwrap();
    (seq, camera, map)
}

fn canny() -> CannyParams {
    CannyParams {
        low: 50.0,
        high: 150.0,
        blur_sigma: 0.0,
    }
}

fn range() -> DepthRange {
    DepthRange::new(1.0, 80.0).unwrap()
}

/// 0.6 m right, 0.2 m down, 1.1 m forward in the camera's axes, rotated 4, -3 and 6 degrees.
fn known_perturbation() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.6, 0.2, 1.1),
        UnitQuaternion::from_euler_angles(4f64.to_radians(), -3f64.to_radians(), 6f64.to_radians()),
    )
}

#[test]
fn ground_truth_correspondences_recover_a_known_perturbation() {
    let dir = tempfile::tempdir().unwrap();
    let (_, camera, map) = scene(dir.path());
    let perturbation = known_perturbation();
    let prior = perturbed_prior(&map.camera_from_map, &perturbation);
    // The prior's error is the drawn perturbation: |t| and the rotation's angle.
    let e = pose_error(&map.camera_from_map, &prior);
    let t: f64 = Vector3::new(0.6f64, 0.2, 1.1).norm();
    assert!((e.translation_m - t).abs() < 1e-9, "{e:?}");
    assert!((e.rotation_deg - perturbation.rotation.angle().to_degrees()).abs() < 1e-9);
    // Per camera axis: the translation as drawn, and a heading-only turn about the down axis
    // shows as a heading error alone.
    assert!((e.translation_camera_m - Vector3::new(0.6, 0.2, 1.1)).norm() < 1e-9);
    let turned = Isometry3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 3f64.to_radians()),
    );
    let heading = pose_error(
        &map.camera_from_map,
        &perturbed_prior(&map.camera_from_map, &turned),
    );
    assert!((heading.rotation_camera_deg - Vector3::new(0.0, 3.0, 0.0)).norm() < 1e-9);
    assert!(heading.translation_camera_m.norm() < 1e-9);

    // Lifting: a filled pixel's map point projects back onto that pixel under the render pose,
    // an empty pixel takes a neighbour within 2 px, and a pixel with none that near has none.
    let projection = render(&camera, &map, &prior, &range()).unwrap();
    let (w, h) = (projection.depth.width, projection.depth.height);
    let filled = (0..h)
        .flat_map(|y| (0..w).map(move |x| (x, y)))
        .find(|&(x, y)| projection.depth.get(x, y) > 0.0)
        .unwrap();
    let p = lift(&projection, &map, filled.0 as f32, filled.1 as f32).unwrap();
    let uv = camera.project(&(prior * p)).unwrap();
    assert!((uv.x - filled.0 as f64).abs() <= 0.5 && (uv.y - filled.1 as f64).abs() <= 0.5);
    let empty_near = (0..h)
        .flat_map(|y| (0..w).map(move |x| (x, y)))
        .find(|&(x, y)| {
            let at = |dx: i64, dy: i64| {
                let (px, py) = (x as i64 + dx, y as i64 + dy);
                px >= 0
                    && py >= 0
                    && px < w as i64
                    && py < h as i64
                    && projection.depth.get(px as u32, py as u32) > 0.0
            };
            // Only the right neighbour is at distance 1, so the nearest is unambiguous.
            !at(0, 0) && at(1, 0) && !at(-1, 0) && !at(0, -1) && !at(0, 1)
        })
        .unwrap();
    let q = lift(&projection, &map, empty_near.0 as f32, empty_near.1 as f32).unwrap();
    let uvq = camera.project(&(prior * q)).unwrap();
    assert!(
        (uvq.x - (empty_near.0 + 1) as f64).abs() <= 0.5,
        "{uvq:?} {empty_near:?}"
    );
    // Above the horizon of a street scene at the top row, nothing is within 2 px.
    let sky = (0..w).find(|&x| {
        (0..3).all(|y| {
            (x.saturating_sub(2)..(x + 3).min(w)).all(|xx| projection.depth.get(xx, y) == 0.0)
        })
    });
    if let Some(x) = sky {
        assert!(lift(&projection, &map, x as f32, 0.0).is_none());
    }

    let correspondences = ground_truth_correspondences(&camera, &projection, &map);
    assert!(correspondences.len() > 200, "{}", correspondences.len());
    let solution = solve_pnp(&camera, &correspondences, &prior)
        .unwrap()
        .expect("a pose from ground-truth correspondences");
    let e = pose_error(&map.camera_from_map, &solution.camera_from_map);
    assert!(e.translation_m < 0.02 && e.rotation_deg < 0.1, "{e:?}");
    assert!(solution.inliers * 10 >= correspondences.len() * 9);
    // Typed failures: too few correspondences, with the count; scrambled pairs give no pose.
    assert_eq!(
        solve_pnp(&camera, &correspondences[..5], &prior).unwrap(),
        Err(PnpFailure::TooFewCorrespondences { usable: 5 })
    );
    let n = correspondences.len();
    let scrambled: Vec<Correspondence> = (0..n)
        .map(|i| Correspondence {
            image: correspondences[(i * 7919 + 13) % n].image,
            map: correspondences[i].map,
        })
        .collect();
    let failure = solve_pnp(&camera, &scrambled, &prior).unwrap();
    assert!(
        matches!(
            failure,
            Err(PnpFailure::NoConsensus
                | PnpFailure::TooFewInliers { .. }
                | PnpFailure::BehindCamera { .. })
        ) || failure.is_ok_and(|s| s.inliers * 4 < n),
        "{failure:?}"
    );
    // A sign error in the prior (the inverse perturbation) is visibly wrong, so the test above
    // can fail.
    let wrong = perturbation * map.camera_from_map;
    let e_wrong = pose_error(&map.camera_from_map, &wrong);
    assert!((e_wrong.rotation_deg - e.rotation_deg).abs() > 1.0);
}

#[test]
fn ground_truth_correspondences_recover_a_perturbation_on_the_kitti_sample() {
    let Some(drive) = kitti_sample_drive() else {
        return;
    };
    // The real calibration chain (velo -> cam0 -> rect -> cam2) and a real 114k-point scan.
    let seq = Sequence::kitti_raw(&drive, 2).unwrap();
    let (camera, _) = seq.camera.fit_to_size(496, 144).unwrap();
    let map = build_map(&seq, 0, 0, true).unwrap();
    let prior = perturbed_prior(&map.camera_from_map, &known_perturbation());
    let projection = render(&camera, &map, &prior, &range()).unwrap();
    let correspondences = ground_truth_correspondences(&camera, &projection, &map);
    assert!(correspondences.len() > 500, "{}", correspondences.len());
    let solution = solve_pnp(&camera, &correspondences, &prior)
        .unwrap()
        .expect("a pose from ground-truth correspondences");
    let e = pose_error(&map.camera_from_map, &solution.camera_from_map);
    assert!(e.translation_m < 0.02 && e.rotation_deg < 0.1, "{e:?}");
}

#[test]
fn perturbations_stay_within_their_limits() {
    let mut rng = SplitMix64::new(3);
    let (mut max_t, mut max_r) = (0f64, 0f64);
    for _ in 0..500 {
        let p = draw_perturbation(&mut rng, 2.0, 10.0);
        let t = p.translation.vector;
        assert!(t.iter().all(|v| v.abs() <= 2.0));
        let (roll, pitch, yaw) = p.rotation.euler_angles();
        for a in [roll, pitch, yaw] {
            assert!(a.abs().to_degrees() <= 10.0 + 1e-9);
            max_r = max_r.max(a.abs().to_degrees());
        }
        max_t = max_t.max(t.amax());
    }
    // Uniform per axis: the limits are approached.
    assert!(max_t > 1.9 && max_r > 9.5, "{max_t} {max_r}");
}

fn input<'a>(
    camera: &'a Camera,
    grey: &'a ImageF32,
    map: &'a LocalMap,
    cr_image: Option<&'a ImageF32>,
    depth_cr: Option<commonrep_eval::localization::pnp::DepthGenerator<'a>>,
) -> LocalizeInput<'a> {
    LocalizeInput {
        camera,
        grey,
        map,
        range: range(),
        encoding: DepthEncoding::Linear,
        densify: false,
        gate: None,
        lifting: Lifting::Nearest,
        solver: Solver::Pnp,
        canny: canny(),
        detector: Detector::Orb,
        detector_settings: Default::default(),
        cr_image,
        depth_cr,
        reach: PriorReach {
            translation_m: 2.0,
            rotation_deg: 10.0,
        },
        render_margin_px: 0,
        levelled_prior: None,
        ground_refit: None,
    }
}

/// The map's depth seen from `pose`, densified and encoded: a camera side of the same modality
/// as the rendered side, so that the true pose is where the two agree best.
fn dense_depth_view(camera: &Camera, map: &LocalMap, pose: &Isometry3<f64>) -> ImageF32 {
    let p = render(camera, map, pose, &range()).unwrap();
    encode_depth(
        &commonrep_data::view::network_depth(&p.depth, true),
        DepthEncoding::Linear,
        &range(),
    )
}

/// Canny edges of [`dense_depth_view`]: an edge map, like a CR.
fn depth_edge_view(camera: &Camera, map: &LocalMap, pose: &Isometry3<f64>) -> ImageF32 {
    canny_edges(&dense_depth_view(camera, map, pose), &canny())
}

/// 0.3 m right, 0.1 m up, 0.4 m forward, rotated 1.5, -2 and 2.5 degrees.
fn small_perturbation() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.3, -0.1, 0.4),
        UnitQuaternion::from_euler_angles(
            1.5f64.to_radians(),
            -2f64.to_radians(),
            2.5f64.to_radians(),
        ),
    )
}

#[test]
fn direct_alignment_recovers_a_perturbation_and_keeps_the_truth() {
    let dir = tempfile::tempdir().unwrap();
    let (_, camera, map) = scene(dir.path());
    let truth = map.camera_from_map;
    let camera_side = depth_edge_view(&camera, &map, &truth);
    let prior = perturbed_prior(&truth, &small_perturbation());
    let prior_error = pose_error(&truth, &prior);

    // Samples lifted from the rendering at the prior land on their own pixels under that pose.
    let projection = render(&camera, &map, &prior, &range()).unwrap();
    let rendered = depth_edge_view(&camera, &map, &prior);
    let samples = lift_samples(&camera, &projection, &map, &prior);
    assert!(samples.len() > 1000, "{}", samples.len());
    // At the prior the samples are the rendered side itself (up to the measured points' sub-pixel
    // offsets), so the score against it is near 1.
    let view = band_pass(&rendered, 1.0);
    let values = sample_values(&view, &samples);
    let (own, _) = score(&camera, &view, &samples, &values, &prior).unwrap();
    assert!(own > 0.9, "{own}");

    let anywhere = |_: &Isometry3<f64>| true;
    let a = align(
        &camera,
        &camera_side,
        &rendered,
        &samples,
        &prior,
        &DEFAULT_BLURS_PX,
        None,
        Freedom::Full,
        &anywhere,
    )
    .unwrap();
    // Measured: 0.20 m / 0.59 degrees from 0.51 m / 3.55 degrees in one alignment.
    let e = pose_error(&truth, &a.camera_from_map);
    assert!(
        e.translation_m < 0.25 && e.rotation_deg < 0.75,
        "{e:?} from {prior_error:?}"
    );
    assert!(a.score > a.start_score.unwrap());

    // Started at the truth, it stays there (within a fraction of a pixel's worth).
    let projection = render(&camera, &map, &truth, &range()).unwrap();
    let samples = lift_samples(&camera, &projection, &map, &truth);
    let a = align(
        &camera,
        &camera_side,
        &camera_side,
        &samples,
        &truth,
        &DEFAULT_BLURS_PX,
        None,
        Freedom::Full,
        &anywhere,
    )
    .unwrap();
    let e = pose_error(&truth, &a.camera_from_map);
    assert!(e.translation_m < 0.05 && e.rotation_deg < 0.2, "{e:?}");

    // Too few samples in view give no answer, not a pose.
    assert_eq!(
        align(
            &camera,
            &camera_side,
            &camera_side,
            &samples[..10],
            &truth,
            &DEFAULT_BLURS_PX,
            None,
            Freedom::Full,
            &anywhere
        ),
        None
    );
}

/// Direct alignment of the depth-edge view rendered at `prior` to `camera_side`, unbounded.
fn aligned_from_rendering(
    camera: &Camera,
    camera_side: &ImageF32,
    map: &LocalMap,
    prior: &Isometry3<f64>,
    freedom: Freedom,
) -> Alignment {
    let projection = render(camera, map, prior, &range()).unwrap();
    let rendered = depth_edge_view(camera, map, prior);
    let samples = lift_samples(camera, &projection, map, prior);
    let anywhere = |_: &Isometry3<f64>| true;
    align(
        camera,
        camera_side,
        &rendered,
        &samples,
        prior,
        &DEFAULT_BLURS_PX,
        None,
        freedom,
        &anywhere,
    )
    .unwrap()
}

#[test]
fn direct_alignment_on_the_ground_moves_only_heading_and_position_along_the_road() {
    let dir = tempfile::tempdir().unwrap();
    let (_, camera, map) = scene(dir.path());
    let truth = map.camera_from_map;
    let camera_side = depth_edge_view(&camera, &map, &truth);
    // Off in what a levelled prior keeps: 0.3 m right, 0.4 m forward, 2 degrees of heading.
    let off = Isometry3::from_parts(
        Translation3::new(0.3, 0.0, 0.4),
        UnitQuaternion::from_euler_angles(0.0, 2f64.to_radians(), 0.0),
    );
    let prior = perturbed_prior(&truth, &off);
    let a = aligned_from_rendering(&camera, &camera_side, &map, &prior, Freedom::OnGround);
    let e = pose_error(&truth, &a.camera_from_map);
    assert!(e.translation_m < 0.25 && e.rotation_deg < 0.75, "{e:?}");
    // The move from the prior, in the prior camera's axes, has no height and turns about the
    // camera's y axis alone: height, pitch and roll are the prior's.
    let moved = a.camera_from_map * prior.inverse();
    assert!(moved.translation.vector.y.abs() < 1e-9, "{moved:?}");
    let axis = moved.rotation.scaled_axis();
    assert!(axis.x.abs() < 1e-9 && axis.z.abs() < 1e-9, "{axis:?}");
    assert!(axis.y.abs() > 0.5f64.to_radians(), "{axis:?}");

    // Freeing the roll: a prior also rolled 1.5 degrees is corrected about the optical axis
    // too, still at the prior's height and pitch.
    let rolled = Isometry3::from_parts(
        Translation3::new(0.3, 0.0, 0.4),
        UnitQuaternion::from_euler_angles(0.0, 2f64.to_radians(), 1.5f64.to_radians()),
    );
    let prior = perturbed_prior(&truth, &rolled);
    let solve = |freedom| aligned_from_rendering(&camera, &camera_side, &map, &prior, freedom);
    let with_roll = solve(Freedom::OnGroundWithRoll);
    let held = solve(Freedom::OnGround);
    let e_roll = pose_error(&truth, &with_roll.camera_from_map);
    let e_held = pose_error(&truth, &held.camera_from_map);
    assert!(e_roll.rotation_camera_deg.z.abs() < 0.5, "{e_roll:?}");
    assert!(e_held.rotation_camera_deg.z.abs() > 1.0, "{e_held:?}");
    // Each level climbs in the axes of the camera it starts from, so a roll of the first
    // level tilts the next level's moves by as much: height and pitch change by no more.
    let moved = with_roll.camera_from_map * prior.inverse();
    assert!(moved.translation.vector.y.abs() < 0.01, "{moved:?}");
    assert!(
        moved.rotation.scaled_axis().x.abs() < 0.1f64.to_radians(),
        "{moved:?}"
    );
}

#[test]
fn re_levelling_a_held_estimate_corrects_the_roll_the_first_fit_left() {
    let dir = tempfile::tempdir().unwrap();
    let (seq, camera, map) = scene(dir.path());
    let planes = frame_planes(&seq, &[0, 1, 2], &mut SplitMix64::new(0)).unwrap();
    let mount = mount_from_planes(&planes, 3).unwrap();
    let truth = map.camera_from_map;
    let camera_side = depth_edge_view(&camera, &map, &truth);
    // A levelled start whose ground fit left 3 degrees of roll and 4 cm of height, which
    // holding the ground alone keeps.
    let start = perturbed_prior(
        &truth,
        &Isometry3::from_parts(
            Translation3::new(0.2, 0.04, 0.3),
            UnitQuaternion::from_euler_angles(0.0, 1f64.to_radians(), 3f64.to_radians()),
        ),
    );
    let mut inp = input(&camera, &camera_side, &map, None, None);
    inp.levelled_prior = Some(start);
    // As `localize` always has: without a gate, a climb that cannot fix the roll wanders.
    inp.gate = Some(PlausibilityGate {
        max_translation_m: 2.0,
        max_rotation_deg: 10.0,
        min_inliers: 6,
    });
    inp.ground_refit = Some(GroundRefit {
        mount: &mount,
        seed: 5,
    });
    let solver = |relevel| Solver::Align {
        blurs_px: DEFAULT_BLURS_PX.to_vec(),
        grid_search: false,
        grid_climbs: 0,
        grid_spread: false,
        grid_render: false,
        hold_ground: true,
        free_roll: false,
        relevel,
    };
    inp.solver = solver(false);
    let held = localize_frame(&inp, Method::EdgesVsDepthEdges, &start, 2).unwrap();
    let held = held.error_after(2).unwrap();
    assert!(held.rotation_camera_deg.z.abs() > 2.5, "{held:?}");
    inp.solver = solver(true);
    let refit = localize_frame(&inp, Method::EdgesVsDepthEdges, &start, 2).unwrap();
    // The first iteration holds the start's roll; the second starts from the ground under
    // the estimate, where the mount puts the camera level and at its height.
    let first = refit.error_after(1).unwrap();
    assert!(first.rotation_camera_deg.z.abs() > 2.5, "{first:?}");
    let second = refit.error_after(2).unwrap();
    assert!(second.rotation_camera_deg.z.abs() < 0.5, "{second:?}");
    assert!(second.translation_camera_m.y.abs() < 0.02, "{second:?}");
}

#[test]
fn spread_grid_starts_take_one_rotation_per_position() {
    // A score that rises towards one position and, less steeply, one heading: the best offsets
    // are that position's headings, then its neighbours'.
    let mut objective = |x: &nalgebra::Vector6<f64>| {
        -((x[3] - 1.0).powi(2) + x[5].powi(2)) - 0.01 * (x[1] - 2.0).abs()
    };
    let counts = [1, 9, 1, 5, 1, 5];
    let plain = grid_starts(&mut objective, 4.0, 2.0, counts, 4, false);
    let position = |x: &nalgebra::Vector6<f64>| (x[3], x[4], x[5]);
    // The four best share the position (1, 0, 0), then the start is added.
    assert_eq!(plain.len(), 5);
    assert!(
        plain[..4].iter().all(|x| position(x) == (1.0, 0.0, 0.0)),
        "{plain:?}"
    );
    let spread = grid_starts(&mut objective, 4.0, 2.0, counts, 4, true);
    assert_eq!(spread.len(), 5);
    for (i, a) in spread[..4].iter().enumerate() {
        assert!(
            spread[..4]
                .iter()
                .skip(i + 1)
                .all(|b| position(a) != position(b)),
            "{spread:?}"
        );
    }
    // Best first: the peak's position with its best heading.
    assert_eq!(position(&spread[0]), (1.0, 0.0, 0.0));
    assert_eq!(spread[0][1], 2.0);
    assert!(spread.contains(&nalgebra::Vector6::zeros()));
}

#[test]
fn direct_alignment_in_localize_frame_is_gated_and_iterates() {
    let dir = tempfile::tempdir().unwrap();
    let (_, camera, map) = scene(dir.path());
    let truth = map.camera_from_map;
    let camera_side = dense_depth_view(&camera, &map, &truth);
    let prior = perturbed_prior(&truth, &small_perturbation());
    let mut inp = input(&camera, &camera_side, &map, None, None);
    inp.densify = true;
    inp.solver = Solver::Align {
        blurs_px: DEFAULT_BLURS_PX.to_vec(),
        grid_search: false,
        grid_climbs: 0,
        grid_spread: false,
        grid_render: false,
        hold_ground: false,
        free_roll: false,
        relevel: false,
    };
    // From 0.51 m and 3.6 degrees off, every iteration's estimate is within 0.25 m and 0.75
    // degrees, and the last within 0.1 m (measured: 0.20 m / 0.59 degrees after the first,
    // 0.03, 0.10 and 0.06 m after the next; the 248x72 view limits the precision).
    let r = localize_frame(&inp, Method::EdgesVsDepthEdges, &prior, 4).unwrap();
    assert!(r.error_after(4).unwrap().translation_m < 0.1);
    for k in 1..=4 {
        let e = r.error_after(k).unwrap();
        assert!(
            e.translation_m < 0.25 && e.rotation_deg < 0.75,
            "{k}: {e:?}"
        );
        let a = r.iterations[k - 1].alignment_score.unwrap();
        assert!(a.answer >= a.start.unwrap(), "{a:?}");
        // The truth, scored on the same samples, is reported beside them.
        assert!(a.truth.is_some_and(|t| t > 0.5), "{a:?}");
    }
    // The gate bounds the search: with one that admits nothing farther than 5 cm and 0.5
    // degrees from the prior, every estimate stays that close to the prior.
    inp.gate = Some(PlausibilityGate {
        max_translation_m: 0.05,
        max_rotation_deg: 0.5,
        min_inliers: 6,
    });
    let r = localize_frame(&inp, Method::EdgesVsDepthEdges, &prior, 2).unwrap();
    for it in &r.iterations {
        let from_prior = pose_error(&prior, &it.estimate.unwrap_or(prior));
        assert!(
            from_prior.translation_m <= 0.05 + 1e-9 && from_prior.rotation_deg <= 0.5 + 1e-9,
            "{from_prior:?}"
        );
    }
}

/// 1.8 m left, 0.6 m down, 1.5 m back, rotated 9, -9.5 and 8 degrees: near the corner of
/// the 2 m / 10 degree priors.
fn large_perturbation() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(-1.8, 0.6, -1.5),
        UnitQuaternion::from_euler_angles(
            9f64.to_radians(),
            -9.5f64.to_radians(),
            8f64.to_radians(),
        ),
    )
}

#[test]
fn the_grid_search_reaches_a_prior_the_climb_alone_does_not() {
    let dir = tempfile::tempdir().unwrap();
    let (_, camera, map) = scene(dir.path());
    let truth = map.camera_from_map;
    let camera_side = dense_depth_view(&camera, &map, &truth);
    let prior = perturbed_prior(&truth, &large_perturbation());
    let prior_error = pose_error(&truth, &prior);
    let mut inp = input(&camera, &camera_side, &map, None, None);
    inp.densify = true;
    let reach = inp.reach;
    inp.solver = Solver::Align {
        blurs_px: DEFAULT_BLURS_PX.to_vec(),
        grid_search: true,
        grid_climbs: GRID_CLIMBS,
        grid_spread: false,
        grid_render: false,
        hold_ground: false,
        free_roll: false,
        relevel: false,
    };
    inp.render_margin_px = render_margin(&inp.solver, &camera, &reach, 16);
    // f tan(10 deg) of the 248x72 view, rounded up to a multiple of 8.
    let f = camera.intrinsics().fx;
    assert_eq!(inp.render_margin_px % 8, 0);
    assert!(inp.render_margin_px as f64 >= f * 10f64.to_radians().tan());
    assert!((inp.render_margin_px as f64) < f * 10f64.to_radians().tan() + 8.0);
    let searched = localize_frame(&inp, Method::EdgesVsDepthEdges, &prior, 3).unwrap();
    let e = searched.error_after(3).unwrap();

    let climb_only = Solver::Align {
        blurs_px: DEFAULT_BLURS_PX.to_vec(),
        grid_search: false,
        grid_climbs: 0,
        grid_spread: false,
        grid_render: false,
        hold_ground: false,
        free_roll: false,
        relevel: false,
    };
    assert_eq!(render_margin(&climb_only, &camera, &reach, 16), 0);
    inp.solver = climb_only;
    inp.render_margin_px = 0;
    let climbed = localize_frame(&inp, Method::EdgesVsDepthEdges, &prior, 3).unwrap();
    let c = climbed.error_after(3).unwrap();
    // Measured: 0.26 m and 0.45 degrees from 2.42 m and 15.7 degrees; the climb alone, with
    // no gate to bound it, ends 13 m and 28 degrees off.
    assert!(
        e.rotation_deg < 1.0 && e.translation_m < 0.5,
        "{e:?} from {prior_error:?}"
    );
    assert!(c.rotation_deg > 2.0, "{c:?}");
}

#[test]
fn the_rendered_grid_search_scores_each_position_on_its_own_rendering_and_reaches_the_prior() {
    let dir = tempfile::tempdir().unwrap();
    let (_, camera, map) = scene(dir.path());
    let truth = map.camera_from_map;
    let camera_side = dense_depth_view(&camera, &map, &truth);
    let prior = perturbed_prior(&truth, &large_perturbation());
    let prior_error = pose_error(&truth, &prior);
    let mut inp = input(&camera, &camera_side, &map, None, None);
    inp.densify = true;
    let reach = inp.reach;
    // The grid's positions: 3 per axis over the priors' reach, the start's rotation kept.
    let grid = GridSearch {
        reach,
        climbs: GRID_CLIMBS,
        levelled: false,
        spread: false,
        rendered: true,
    };
    let positions = grid_positions(&camera, &grid, &prior);
    assert_eq!(positions.len(), 27);
    assert!(positions.contains(&prior));
    for p in &positions {
        let moved = p * prior.inverse();
        assert!(moved.rotation.angle() < 1e-12, "{moved:?}");
        let t = moved.translation.vector;
        for axis in 0..3 {
            let d = t[axis].abs();
            assert!(d < 1e-9 || (d - reach.translation_m).abs() < 1e-9, "{t}");
        }
    }
    inp.solver = Solver::Align {
        blurs_px: DEFAULT_BLURS_PX.to_vec(),
        grid_search: true,
        grid_climbs: GRID_CLIMBS,
        grid_spread: false,
        grid_render: true,
        hold_ground: false,
        free_roll: false,
        relevel: false,
    };
    inp.render_margin_px = render_margin(&inp.solver, &camera, &reach, 16);
    let searched = localize_frame(&inp, Method::EdgesVsDepthEdges, &prior, 3).unwrap();
    let e = searched.error_after(3).unwrap();
    assert!(
        e.rotation_deg < 1.0 && e.translation_m < 0.5,
        "{e:?} from {prior_error:?}"
    );
}

#[test]
fn a_training_local_map_holds_the_points_of_the_localisation_map() {
    let dir = tempfile::tempdir().unwrap();
    let (seq, _, _) = scene(dir.path());
    // The two neighbours of frame 1, carried into its camera: the same points, in the same
    // camera, as localisation's map without the own scan.
    let clouds = seq.local_map_clouds(1, 1, false).unwrap();
    assert_eq!(clouds.len(), 2 * seq.lidars.len());
    let map = build_map(&seq, 1, 1, false).unwrap();
    let in_camera: Vec<_> = clouds
        .iter()
        .flat_map(|(cloud, camera_from_lidar)| {
            cloud.points.iter().map(move |p| {
                camera_from_lidar * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64)
            })
        })
        .collect();
    assert_eq!(in_camera.len(), map.cloud.points.len());
    for (a, p) in in_camera.iter().zip(&map.cloud.points) {
        let b = map.camera_from_map * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
        assert!((a - b).norm() < 1e-4, "{a} {b}");
    }
    // With the own scan and radius 0: the frame's scans through their mounts alone.
    let own = seq.local_map_clouds(1, 0, true).unwrap();
    assert_eq!(own.len(), seq.lidars.len());
    assert_eq!(own[0].1, seq.lidars[0].camera_from_lidar);
    assert_eq!(own[0].0, seq.load_clouds(1).unwrap()[0]);
    // The first frame has one neighbour; nothing at all is an error naming the source.
    assert_eq!(
        seq.local_map_clouds(0, 1, false).unwrap().len(),
        seq.lidars.len()
    );
    let e = seq.local_map_clouds(1, 0, false).unwrap_err().to_string();
    assert!(
        e.contains(&seq.source.display().to_string()) && e.contains("no scan"),
        "{e}"
    );
    // A neighbour without a pose is an error naming the source and the frame.
    let mut no_pose = seq.clone();
    no_pose.frames[2].world_from_camera = None;
    let e = no_pose
        .local_map_clouds(1, 1, false)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains(&seq.source.display().to_string()) && e.contains("frame 2 has no pose"),
        "{e}"
    );
    assert!(no_pose.local_map_clouds(1, 0, true).is_ok());
}

#[test]
fn iteration_does_not_make_a_converged_estimate_worse() {
    let dir = tempfile::tempdir().unwrap();
    let (_, camera, map) = scene(dir.path());
    let grey = ImageF32::new(camera.width(), camera.height());
    let prior = perturbed_prior(&map.camera_from_map, &known_perturbation());
    // Ground-truth correspondences: converged after the first iteration and staying there.
    let inp = input(&camera, &grey, &map, None, None);
    let r = localize_frame(&inp, Method::GroundTruth, &prior, 4).unwrap();
    let errors: Vec<_> = (1..=4).map(|k| r.error_after(k).unwrap()).collect();
    for e in &errors {
        assert!(e.translation_m < 0.02 && e.rotation_deg < 0.1, "{errors:?}");
    }
    let r = localize_frame(&inp, Method::GroundTruth, &map.camera_from_map, 3).unwrap();
    assert!(r.error_after(3).unwrap().translation_m < 1e-3);

    // Real feature matching, with the camera image replaced by the map's depth seen from the
    // true pose (one modality, so matches are good): starting at the truth, the estimate must
    // stay near it over the iterations.
    let truth_depth = render(&camera, &map, &map.camera_from_map, &range()).unwrap();
    let same_modality = encode_depth(&truth_depth.depth, DepthEncoding::Linear, &range());
    let inp = input(&camera, &same_modality, &map, None, None);
    let r = localize_frame(&inp, Method::GreyVsDepth, &map.camera_from_map, 3).unwrap();
    for k in 1..=3 {
        let it = &r.iterations[k - 1];
        assert!(it.failure.is_none(), "iteration {k}: {it:?}");
        let e = r.error_after(k).unwrap();
        assert!(
            e.translation_m < 0.1 && e.rotation_deg < 0.5,
            "iteration {k}: {e:?} ({} inliers of {})",
            it.inliers,
            it.correspondences
        );
    }
}

#[test]
fn lifting_through_the_densified_depth_lands_on_the_surface() {
    let dir = tempfile::tempdir().unwrap();
    let (_, camera, map) = scene(dir.path());
    let pose = map.camera_from_map;
    let projection = render(&camera, &map, &pose, &range()).unwrap();
    let dense = commonrep_data::densify::densify_depth(&projection.depth);
    let grid = commonrep_data::neighbours::VoxelGrid::new(
        map.cloud
            .points
            .iter()
            .map(commonrep_data::pointcloud::point_xyz),
        1.0,
    );
    let (w, h) = (projection.depth.width, projection.depth.height);
    let (mut lifted, mut nearest_only, mut off_surface) = (0, 0, Vec::new());
    for y in 0..h {
        for x in 0..w {
            if projection.point_at(x, y).is_some() {
                continue;
            }
            let near = lift(&projection, &map, x as f32, y as f32).is_some();
            let Some(p) = lift_densified(
                &camera,
                &projection,
                &dense,
                &map,
                &pose,
                x as f32,
                y as f32,
                4,
            ) else {
                continue;
            };
            lifted += 1;
            nearest_only += near as usize;
            // Back on its own pixel under the render pose, and on the scanned surface.
            let uv = camera.project(&(pose * p)).unwrap();
            assert!((uv.x - x as f64).abs() < 1e-6 && (uv.y - y as f64).abs() < 1e-6);
            off_surface.push(grid.nearest(&p).unwrap_or(1.0));
        }
    }
    off_surface.sort_by(f64::total_cmp);
    let median = off_surface[off_surface.len() / 2];
    eprintln!("{lifted} empty pixels lifted through the densified depth ({nearest_only} also within 2 px of a point); median distance to the nearest map point {median:.3} m");
    assert!(
        lifted > nearest_only,
        "the densified lifting reaches farther"
    );
    assert!(median < 0.25, "{median}");
    // Without a measured pixel within the radius there is nothing to lift.
    let lonely = (0..w).find(|&x| {
        (0..5).all(|y| {
            (x.saturating_sub(4)..(x + 5).min(w)).all(|xx| projection.point_at(xx, y).is_none())
        })
    });
    if let Some(x) = lonely {
        assert!(
            lift_densified(&camera, &projection, &dense, &map, &pose, x as f32, 0.0, 4).is_none()
        );
    }
}

#[test]
fn the_plausibility_gate_rejects_answers_beyond_the_prior_bounds() {
    let dir = tempfile::tempdir().unwrap();
    let (_, camera, map) = scene(dir.path());
    let grey = ImageF32::new(camera.width(), camera.height());
    // The prior is 1.27 m from the truth; PnP from ground-truth
    // correspondences answers the truth. A gate that admits answers within 0.5 m of the prior
    // must call that answer implausible (a failure, the estimate stays the prior), one that
    // admits 2 m must take it, and one that asks for more inliers than there are must not.
    let prior = perturbed_prior(&map.camera_from_map, &known_perturbation());
    let e = pose_error(&map.camera_from_map, &prior);
    assert!((e.translation_m - 1.269).abs() < 0.001, "{e:?}");
    let gated = |gate: PlausibilityGate| {
        let mut inp = input(&camera, &grey, &map, None, None);
        inp.gate = Some(gate);
        localize_frame(&inp, Method::GroundTruth, &prior, 2).unwrap()
    };
    let tight = gated(PlausibilityGate {
        max_translation_m: 0.5,
        max_rotation_deg: 20.0,
        min_inliers: 6,
    });
    assert!(tight
        .iterations
        .iter()
        .all(|it| it.failure == Some(Failure::Implausible)));
    assert_eq!(tight.error_after(2), None);
    assert_eq!(tight.failure_after(2), Some(Failure::Implausible));
    let wide = gated(PlausibilityGate::for_priors(2.0, 10.0, 1.25, 10));
    assert!(wide.error_after(1).unwrap().translation_m < 0.02);
    // The true pose explains every ground-truth correspondence: the "correct" diagnostic.
    let first = &wide.iterations[0];
    assert!(first.correspondences > 100);
    assert_eq!(first.correct, first.correspondences);
    let few = gated(PlausibilityGate {
        max_translation_m: 10.0,
        max_rotation_deg: 90.0,
        min_inliers: 1_000_000,
    });
    assert_eq!(few.failure_after(2), Some(Failure::Implausible));
    // The gate for 2 m / 10 degree priors reaches sqrt(3) x 1.25 x the bounds.
    let g = PlausibilityGate::for_priors(2.0, 10.0, 1.25, 10);
    assert!(
        (g.max_translation_m - 4.330).abs() < 1e-3 && (g.max_rotation_deg - 21.65).abs() < 0.01
    );
}

#[test]
fn frames_without_matches_are_failures_not_zero_error() {
    let dir = tempfile::tempdir().unwrap();
    let (_, camera, map) = scene(dir.path());
    let grey = ImageF32::new(camera.width(), camera.height());
    // A collapsed network: constant CRs have no keypoints at all.
    let flat = ImageF32::new(camera.width(), camera.height());
    let constant = |d: &ImageF32| Ok(ImageF32::new(d.width, d.height));
    let inp = input(&camera, &grey, &map, Some(&flat), Some(&constant));
    let prior = perturbed_prior(&map.camera_from_map, &known_perturbation());
    let r = localize_frame(&inp, Method::Cr, &prior, 2).unwrap();
    assert_eq!(r.iterations[0].failure, Some(Failure::TooFewMatches));
    assert_eq!(
        (r.iterations[0].correspondences, r.iterations[0].correct),
        (0, 0)
    );
    assert_eq!(r.error_after(2), None);
    assert_eq!(r.failure_after(2), Some(Failure::TooFewMatches));
    let frames = vec![FrameResult {
        frame: 1,
        map_points: map.cloud.len(),
        map_scans: 1,
        map_agreement_m: None,
        ground: None,
        results: vec![r],
    }];
    let s = summarise(&frames, 2);
    let after = s.iter().find(|s| s.stage == 2).unwrap();
    assert_eq!((after.localised, after.too_few_matches), (0, 1));
    assert_eq!(after.translation_median, None);
    assert_eq!(after.share_within, 0.0);
    let prior_row = s.iter().find(|s| s.stage == 0).unwrap();
    assert_eq!(prior_row.localised, 1);
    let csv = frames_csv(&frames);
    assert!(
        csv.lines()
            .any(|l| l.ends_with(",too_few_matches,,,,,,,,,,") && l.contains(",cr,2,,,")),
        "{csv}"
    );
}

#[test]
fn map_mode_merges_neighbouring_scans_into_one_frame() {
    let dir = tempfile::tempdir().unwrap();
    let (seq, camera, single) = scene(dir.path());
    let merged = build_map(&seq, 1, 1, true).unwrap();
    assert_eq!(merged.scans, 3);
    let clouds: usize = (0..3).map(|f| seq.load_clouds(f).unwrap()[0].len()).sum();
    assert_eq!(merged.cloud.len(), clouds);
    // The scans line up: the merged map rendered at the truth fills more pixels, and where the
    // single scan has depth the merged map's depth agrees (the nearest of several returns).
    let a = render(&camera, &single, &single.camera_from_map, &range()).unwrap();
    let b = render(&camera, &merged, &merged.camera_from_map, &range()).unwrap();
    assert!(b.stats.filled > a.stats.filled);
    let (mut agree, mut both) = (0, 0);
    for y in 0..a.depth.height {
        for x in 0..a.depth.width {
            let (da, db) = (a.depth.get(x, y), b.depth.get(x, y));
            if da > 0.0 && db > 0.0 {
                both += 1;
                agree += usize::from((da - db).abs() < 0.05 * da + 0.1);
            }
        }
    }
    assert!(agree * 10 >= both * 9, "{agree} of {both}");
    // Without the frame's own scan the map holds exactly the neighbours' points, and it still
    // says how far they lie from the own scan; with radius 0 nothing would be left.
    let others = build_map(&seq, 1, 1, false).unwrap();
    assert_eq!(others.scans, 2);
    assert_eq!(
        others.cloud.len(),
        clouds - seq.load_clouds(1).unwrap()[0].len()
    );
    assert_eq!(others.agreement_m, merged.agreement_m);
    assert_eq!(
        others.cloud.points[0], merged.cloud.points[0],
        "frame 0's scan comes first in both"
    );
    let e = build_map(&seq, 1, 0, false).unwrap_err().to_string();
    assert!(e.contains("empty map"), "{e}");
    // A data set without poses refuses map mode.
    let fixture = write_kitti_fixture(dir.path(), 3);
    let no_poses = Sequence::kitti_raw(&fixture, 2).unwrap();
    let e = build_map(&no_poses, 1, 1, true).unwrap_err().to_string();
    assert!(e.contains("needs poses"), "{e}");
}

#[test]
fn localize_command_writes_a_report_and_rejects_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path(), "common_edges", 3);
    let out = dir.path().join("loc");
    let o = report_cli(
        "localize",
        &run,
        &out,
        &["--frames", "2", "--iterations", "2", "--map-radius", "1"],
    );
    assert_ok(&o);
    for f in [
        "report.md",
        "report.json",
        "frames.csv",
        "errors.png",
        "localisation_panel.png",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let json: serde_json::Value = read_json(&out.join("report.json"));
    let rows = json["summaries"].as_array().unwrap();
    assert_eq!(rows.len(), 4 * 3, "4 methods x (prior + 2 iterations)");
    let gt = rows
        .iter()
        .find(|r| r["method"] == "ground_truth_correspondences" && r["after_iteration"] == 2)
        .unwrap();
    assert_eq!(gt["localised"], 2);
    assert!(gt["translation_median_m"].as_f64().unwrap() < 0.05, "{gt}");
    let csv = std::fs::read_to_string(out.join("frames.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 2 * 4 * 3);
    assert_eq!(json["solver"], "pnp");

    // Direct alignment: its own stage table and scores, the solver named in the JSON.
    let aligned = dir.path().join("aligned");
    let o = report_cli(
        "localize",
        &run,
        &aligned,
        &["--frames", "1", "--iterations", "2", "--solver", "align"],
    );
    assert_ok(&o);
    let md = std::fs::read_to_string(aligned.join("report.md")).unwrap();
    assert!(md.contains("Direct alignment per stage"), "{md}");
    assert!(!md.contains("Why PnP gave no pose"));
    let json: serde_json::Value = read_json(&aligned.join("report.json"));
    assert_eq!(json["solver"], "align");
    assert_eq!(
        json["align_blurs_px"],
        serde_json::json!([8.0, 4.0, 2.0, 1.0])
    );
    let csv = std::fs::read_to_string(aligned.join("frames.csv")).unwrap();
    // The grey-vs-depth baseline's first iteration has an NCC at its answer, in [-1, 1] (the
    // three-step run's CR may be too flat to score).
    let column = |name: &str| {
        csv.lines()
            .next()
            .unwrap()
            .split(',')
            .position(|c| c == name)
            .unwrap()
    };
    let first = csv
        .lines()
        .find(|l| l.contains(",grey_vs_depth,1,"))
        .unwrap();
    let ncc: f64 = first
        .split(',')
        .nth(column("ncc_answer"))
        .unwrap()
        .parse()
        .unwrap();
    assert!((-1.0..=1.0).contains(&ncc), "{first}");
    assert_eq!(json["align_grid_search"], false);
    assert_eq!(json["render_margin_px"], 0);
    // The grid search renders beyond the view, and the run's depth network runs on the wider
    // canvas (a multiple of its size multiple).
    let searched = dir.path().join("searched");
    let o = report_cli(
        "localize",
        &run,
        &searched,
        &[
            "--frames",
            "1",
            "--iterations",
            "1",
            "--solver",
            "align",
            "--align-grid-search",
        ],
    );
    assert_ok(&o);
    let json: serde_json::Value = read_json(&searched.join("report.json"));
    assert_eq!(json["align_grid_search"], true);
    assert_eq!(json["align_grid_climbs"], GRID_CLIMBS);
    let margin = json["render_margin_px"].as_u64().unwrap();
    assert!(margin > 0, "{json}");
    let md = std::fs::read_to_string(searched.join("report.md")).unwrap();
    assert!(
        md.contains(&format!("rendered {margin} px beyond each side")),
        "{md}"
    );

    let bad = dir.path().join("bad");
    for (args, needle) in [
        (vec!["--iterations", "0"], "at least 1"),
        (vec!["--frames", "0"], "--frames must be at least 1"),
        (vec!["--max-rotation", "200"], "[0, 180)"),
        (vec!["--detector", "surf"], "orb or sift"),
        (vec!["--jobs", "0"], "--jobs 0 must be in [1, 64]"),
        (
            vec!["--map-without-own-scan"],
            "--map-without-own-scan leaves an empty map: it needs a map radius of at least 1",
        ),
        (
            vec![
                "--solver",
                "align",
                "--align-grid-search",
                "--align-grid-climbs",
                "0",
            ],
            "--align-grid-climbs 0 must be in [1, 64]",
        ),
        (
            vec!["--solver", "align", "--align-grid-spread"],
            "--align-grid-spread spreads the grid search's climbs: it needs the grid search",
        ),
        (
            vec!["--solver", "align", "--align-grid-render"],
            "--align-grid-render scores the grid search's positions on their own renderings: it needs the grid search",
        ),
        (
            vec!["--solver", "align", "--align-hold-ground"],
            "--align-hold-ground holds a levelled prior's height, pitch and roll: it needs the ground step (--ground-prior)",
        ),
        (
            vec!["--solver", "align", "--align-relevel"],
            "--align-relevel re-levels the estimates of a held ground: it needs --align-hold-ground",
        ),
        (
            vec!["--solver", "align", "--align-free-roll"],
            "--align-free-roll frees the roll of a held ground: it needs --align-hold-ground",
        ),
        (
            vec!["--solver", "align", "--align-blurs", "8,100"],
            "--align-blurs [8.0, 100.0] must be one or more blurs in [0, 32] pixels",
        ),
    ] {
        assert_fails_with(&report_cli("localize", &run, &bad, &args), &[needle]);
        assert!(!bad.exists());
    }
    // Map mode on data without poses (a data override), and a run without weights.
    let fixture = write_kitti_fixture(dir.path(), 4);
    let o = report_cli(
        "localize",
        &run,
        &bad,
        &[
            "--kitti-raw",
            fixture.to_str().unwrap(),
            "--range",
            "0..4",
            "--map-radius",
            "1",
        ],
    );
    assert_fails_with(&o, &["needs poses"]);
    std::fs::remove_dir_all(run.join("checkpoint")).unwrap();
    let o = report_cli("localize", &run, &bad, &[]);
    assert_fails_with(&o, &["no checkpoint"]);
    assert!(!bad.exists());
    assert!(files_in(dir.path()).iter().all(|f| !f.contains("partial")));
}

/// Points on the plane through `origin` with unit `normal`, on a 0.1 m grid of `half` m around
/// it, in the frame of `normal` and `origin`.
fn plane_points(origin: Vector3<f64>, normal: Vector3<f64>, half: f64) -> Vec<Point3<f64>> {
    let u = normal.cross(&Vector3::z()).normalize();
    let v = normal.cross(&u);
    let n = (half / 0.1) as i32;
    let mut out = Vec::new();
    for i in -n..=n {
        for j in -n..=n {
            out.push(Point3::from(
                origin + u * (i as f64 * 0.1) + v * (j as f64 * 0.1),
            ));
        }
    }
    out
}

#[test]
fn ground_fit_recovers_a_tilted_plane_among_walls_and_refuses_a_wall_alone() {
    // The road 1.6 m below a point 9 m ahead of a camera (y down), tilted 3 degrees forward and 2 sideways, with a
    // wall of as many points at the right and clutter above the road.
    let normal = (UnitQuaternion::from_euler_angles(3f64.to_radians(), 0.0, 2f64.to_radians())
        * Vector3::new(0.0, -1.0, 0.0))
    .normalize();
    let origin = Vector3::new(0.0, 0.0, 9.0) - normal * 1.6;
    let road = plane_points(origin, normal, 5.0);
    let wall = plane_points(Vector3::new(2.5, 1.0, 9.0), Vector3::x(), 3.0);
    let mut rng = SplitMix64::new(3);
    let clutter: Vec<Point3<f64>> = (0..2000)
        .map(|_| {
            Point3::new(
                rng.uniform(-3.0, 3.0),
                rng.uniform(-1.0, 1.2),
                rng.uniform(4.0, 14.0),
            )
        })
        .collect();
    let all: Vec<Point3<f64>> = road.iter().chain(&wall).chain(&clutter).copied().collect();
    let plane = fit_ground(all.iter().copied(), &PRIOR_REGION, &mut SplitMix64::new(1)).unwrap();
    assert!(
        plane
            .normal
            .angle(&Unit::new_normalize(normal))
            .to_degrees()
            < 0.01,
        "{plane:?}"
    );
    // The camera's distance from the plane: 1.6 m below a point 9 m ahead, the plane tilted.
    assert!(
        (plane.height_m + normal.dot(&origin)).abs() < 1e-3,
        "{plane:?}"
    );
    assert!(plane.pitch_deg().abs() > 1.0 && plane.roll_deg().abs() > 1.0);
    // A wall is never the ground, however many points it has.
    let e = fit_ground(wall.iter().copied(), &PRIOR_REGION, &mut SplitMix64::new(1));
    assert_eq!(e, None);
}

#[test]
fn levelling_fixes_height_pitch_and_roll_from_the_map_and_keeps_heading_and_position() {
    let dir = tempfile::tempdir().unwrap();
    let (seq, _, map) = scene(dir.path());
    // The mount measured on the drive's own scans: the synthetic rig's camera sits 1.65 m
    // above the flat ground (LiDAR 1.73 m, camera 8 cm below it).
    let planes = frame_planes(&seq, &[0, 1, 2], &mut SplitMix64::new(0)).unwrap();
    assert_eq!(planes.len(), 3);
    let mount = mount_from_planes(&planes, 3).unwrap();
    assert!((mount.plane.height_m - 1.65).abs() < 0.02, "{mount:?}");
    // A prior 0.8 m too high, pitched 6, rolled -5 and turned 7 degrees, 1 m to the side.
    let truth = map.camera_from_map;
    let perturbation = Isometry3::from_parts(
        Translation3::new(1.0, -0.8, 0.5),
        UnitQuaternion::from_euler_angles(6f64.to_radians(), 7f64.to_radians(), -5f64.to_radians()),
    );
    let prior = perturbed_prior(&truth, &perturbation);
    let levelled = level(&prior, &map.cloud, &mount, &mut SplitMix64::new(0))
        .unwrap()
        .camera_from_map;
    // The map frame is the frame's LiDAR, whose z is up on the synthetic rig.
    let up = Vector3::z();
    let tilt = |p: &Isometry3<f64>, q: &Isometry3<f64>| {
        (p.rotation * up).angle(&(q.rotation * up)).to_degrees()
    };
    let centre = |p: &Isometry3<f64>| p.inverse().translation.vector;
    let heading = |p: &Isometry3<f64>| {
        let forward = p.inverse().rotation * Vector3::z();
        forward.y.atan2(forward.x).to_degrees()
    };
    assert!(tilt(&prior, &truth) > 5.0);
    assert!(tilt(&levelled, &truth) < 0.2, "{}", tilt(&levelled, &truth));
    assert!((centre(&levelled).z - centre(&truth).z).abs() < 0.03);
    assert!((centre(&prior).z - centre(&truth).z).abs() > 0.5);
    let along = |p: &Isometry3<f64>| centre(p).xy();
    assert!((along(&levelled) - along(&prior)).norm() < 0.3);
    assert!((heading(&levelled) - heading(&prior)).abs() < 0.5);
    assert!((heading(&levelled) - heading(&truth)).abs() > 5.0);
}

#[test]
fn localize_with_the_ground_prior_measures_the_mount_and_levels_every_prior() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path(), "common_edges", 3);
    let levelled_with = |out: &std::path::Path, jobs: &str| {
        report_cli(
            "localize",
            &run,
            out,
            &[
                "--frames",
                "2",
                "--iterations",
                "1",
                "--ground-prior",
                "--jobs",
                jobs,
            ],
        )
    };
    let out = dir.path().join("ground");
    assert_ok(&levelled_with(&out, "2"));
    // One worker gives the same priors, levelled priors and results as two side by side.
    let alone = dir.path().join("alone");
    assert_ok(&levelled_with(&alone, "1"));
    for f in ["frames.csv", "ground.csv", "report.json", "report.md"] {
        let side_by_side = std::fs::read_to_string(out.join(f)).unwrap();
        assert_eq!(
            side_by_side,
            std::fs::read_to_string(alone.join(f)).unwrap(),
            "{f}"
        );
    }
    let json: serde_json::Value = read_json(&out.join("report.json"));
    assert_eq!(json["ground_prior"], true);
    let height = json["ground_mount"]["height_m"].as_f64().unwrap();
    assert!((height - 1.65).abs() < 0.03, "{json}");
    assert_eq!(json["ground_levelled"]["frames"], 2);
    let csv = std::fs::read_to_string(out.join("ground.csv")).unwrap();
    assert_eq!(csv.lines().count(), 3);
    assert!(csv.lines().skip(1).all(|l| l.contains(",true,")), "{csv}");
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("Ground step"), "{md}");
    // Direct alignment holding the levelled ground, with the rendered grid, says so in both
    // reports.
    let held = dir.path().join("held");
    let o = report_cli(
        "localize",
        &run,
        &held,
        &[
            "--frames",
            "1",
            "--iterations",
            "1",
            "--ground-prior",
            "--solver",
            "align",
            "--align-hold-ground",
            "--align-relevel",
            "--align-grid-search",
            "--align-grid-render",
        ],
    );
    assert_ok(&o);
    let json = read_json(&held.join("report.json"));
    assert_eq!(json["align_hold_ground"], true);
    assert_eq!(json["align_relevel"], true);
    assert_eq!(json["align_free_roll"], false);
    assert_eq!(json["align_grid_render"], true);
    let md = std::fs::read_to_string(held.join("report.md")).unwrap();
    assert!(
        md.contains("height, pitch and roll held from the prior levelled onto the ground, and each later iteration's start levelled again"),
        "{md}"
    );
    assert!(
        md.contains("each position on the map rendered there"),
        "{md}"
    );
    // Without the flag there is neither the file nor a mount.
    let plain = dir.path().join("plain");
    assert_ok(&report_cli(
        "localize",
        &run,
        &plain,
        &["--frames", "1", "--iterations", "1"],
    ));
    assert!(!plain.join("ground.csv").exists());
    assert_eq!(
        read_json(&plain.join("report.json"))["ground_mount"],
        serde_json::Value::Null
    );
}
