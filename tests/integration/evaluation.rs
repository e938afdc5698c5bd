//! Evaluation: metrics on constructed cases, ground truth through poses on a synthetic pair,
//! the descriptor-distance normalisation, the report files, and bad input.

use image::GrayImage;

use commonrep_data::synth::{drive_name, generate, SynthConfig};
use commonrep_data::{project_scans, DepthRange, Sequence};
use commonrep_eval::evaluation::pairs::{evaluate_pair, gt_errors, EvalFrame, PairResult, Row};
use commonrep_eval::evaluation::report::summarise;
use commonrep_eval::matching::{
    detect, detect_with, match_features, mutual_nearest, ransac, Detector, DetectorSettings,
    Geometry,
};

use crate::helpers::*;

/// A textured synthetic frame (grey) and its sequence.
fn synthetic(dir: &std::path::Path, frames: usize) -> Sequence {
    let out = dir.join("s");
    generate(
        &out,
        &SynthConfig {
            frames,
            seed: 2,
            ..SynthConfig::default()
        },
    )
    .unwrap();
    Sequence::kitti_raw(&out.join(drive_name(0)), 2).unwrap()
}

fn grey(seq: &Sequence, f: usize) -> GrayImage {
    commonrep_data::image_io::rgb_to_gray(&seq.load_image(f).unwrap())
}

/// The CR rows' detector settings: the defaults are OpenCV's own (the same keypoints and
/// descriptors as `create_def`), a larger ORB budget and a lower SIFT threshold find more
/// keypoints, the image-vs-image row ignores them, and impossible values are rejected.
#[test]
fn detector_settings_reach_opencv_and_spare_the_reference_row() {
    use opencv::core::{KeyPoint, Mat, Vector};
    use opencv::features2d::{ORB, SIFT};
    use opencv::prelude::*;

    let dir = tempfile::tempdir().unwrap();
    let seq = synthetic(dir.path(), 1);
    let img = grey(&seq, 0);
    let mat = commonrep_eval::cv::gray_to_mat(&img).unwrap();
    for detector in [Detector::Orb, Detector::Sift] {
        let (mut keypoints, mut descriptors) = (Vector::<KeyPoint>::new(), Mat::default());
        match detector {
            Detector::Orb => ORB::create_def().unwrap().detect_and_compute_def(
                &mat,
                &Mat::default(),
                &mut keypoints,
                &mut descriptors,
            ),
            Detector::Sift => SIFT::create_def().unwrap().detect_and_compute_def(
                &mat,
                &Mat::default(),
                &mut keypoints,
                &mut descriptors,
            ),
            Detector::Learned => unreachable!("ORB and SIFT only"),
        }
        .unwrap();
        let ours = detect_with(detector, &DetectorSettings::default(), &img).unwrap();
        assert_eq!(ours.len(), keypoints.len(), "{}", detector.name());
        let same_points = ours
            .keypoints
            .iter()
            .zip(keypoints.iter())
            .all(|(a, b)| a.pt() == b.pt() && a.size() == b.size());
        assert!(same_points, "{}: keypoints differ", detector.name());
        let diff = opencv::core::norm2_def(&ours.descriptors, &descriptors).unwrap();
        assert_eq!(diff, 0.0, "{}: descriptors differ", detector.name());
    }
    let more = DetectorSettings {
        orb_features: 2000,
        sift_contrast_threshold: 0.01,
        ..DetectorSettings::default()
    };
    for detector in [Detector::Orb, Detector::Sift] {
        let base = detect(detector, &img).unwrap().len();
        let n = detect_with(detector, &more, &img).unwrap().len();
        assert!(
            n > base,
            "{}: {n} keypoints, defaults {base}",
            detector.name()
        );
    }
    // A smaller patch shrinks ORB's border: keypoints where the default finds none, the same
    // keypoints as OpenCV's ORB of that patch size and border.
    let small = DetectorSettings {
        orb_patch_size: 15,
        ..DetectorSettings::default()
    };
    let ours = detect_with(Detector::Orb, &small, &img).unwrap();
    let mut orb = ORB::create(
        500,
        1.2,
        8,
        15,
        0,
        2,
        opencv::features2d::ORB_ScoreType::HARRIS_SCORE,
        15,
        20,
    )
    .unwrap();
    let (mut keypoints, mut descriptors) = (Vector::<KeyPoint>::new(), Mat::default());
    orb.detect_and_compute_def(&mat, &Mat::default(), &mut keypoints, &mut descriptors)
        .unwrap();
    assert_eq!(ours.len(), keypoints.len());
    let (w, h) = (img.width() as f32, img.height() as f32);
    let near_border = |f: &commonrep_eval::matching::Features| {
        f.keypoints
            .iter()
            .filter(|k| {
                let p = k.pt();
                p.x < 31.0 || p.y < 31.0 || p.x > w - 32.0 || p.y > h - 32.0
            })
            .count()
    };
    let default_orb = detect_with(Detector::Orb, &DetectorSettings::default(), &img).unwrap();
    assert_eq!(near_border(&default_orb), 0);
    assert!(near_border(&ours) > 0);
    assert_eq!(
        Row::ImageVsImage.detector_settings(&more),
        DetectorSettings::default()
    );
    for row in [
        Row::CrVsCr,
        Row::CrVsCrSameFrame,
        Row::GreyVsDepth,
        Row::Control,
    ] {
        assert_eq!(row.detector_settings(&more), more);
    }
    for bad in [
        DetectorSettings {
            orb_features: 0,
            ..DetectorSettings::default()
        },
        DetectorSettings {
            sift_contrast_threshold: f64::NAN,
            ..DetectorSettings::default()
        },
        DetectorSettings {
            sift_contrast_threshold: 0.0,
            ..DetectorSettings::default()
        },
        DetectorSettings {
            orb_patch_size: 5,
            ..DetectorSettings::default()
        },
    ] {
        let e = detect_with(Detector::Orb, &bad, &img).err().unwrap();
        assert!(matches!(e, commonrep_eval::EvalError::Option { .. }), "{e}");
    }
}

#[test]
fn an_image_against_itself_and_against_a_shift() {
    let dir = tempfile::tempdir().unwrap();
    let seq = synthetic(dir.path(), 1);
    let img = grey(&seq, 0);
    for detector in [Detector::Orb, Detector::Sift] {
        let f = detect(detector, &img).unwrap();
        assert!(f.len() > 100, "{}: {} keypoints", detector.name(), f.len());
        let (_, matches) = match_features(detector, &f, &f).unwrap();
        assert!(
            matches.len() * 100 >= f.len() * 95,
            "{}: {} of {} matched",
            detector.name(),
            matches.len(),
            f.len()
        );
        assert!(matches
            .iter()
            .all(|m| m.first == m.second && m.distance == 0.0));
        let r = ransac(&matches, Geometry::Homography).unwrap();
        assert!(r.inliers.iter().all(|&i| i));
        assert!(r.reprojection_error.unwrap() < 1e-3);
        // Shifted by (7, 3) pixels: before RANSAC the typical error is the shift itself, after a
        // homography it is (nearly) zero.
        let shifted = GrayImage::from_fn(img.width(), img.height(), |x, y| {
            if x >= 7 && y >= 3 {
                *img.get_pixel(x - 7, y - 3)
            } else {
                image::Luma([0])
            }
        });
        let g = detect(detector, &shifted).unwrap();
        let (_, matches) = match_features(detector, &f, &g).unwrap();
        let mut d: Vec<f64> = matches
            .iter()
            .map(|m| {
                (((m.second.0 - m.first.0) as f64).powi(2)
                    + ((m.second.1 - m.first.1) as f64).powi(2))
                .sqrt()
            })
            .collect();
        d.sort_by(f64::total_cmp);
        let median = d[d.len() / 2];
        assert!(
            (median - 58f64.sqrt()).abs() < 0.5,
            "{}: median raw error {median}",
            detector.name()
        );
        let r = ransac(&matches, Geometry::Homography).unwrap();
        assert!(
            r.reprojection_error.unwrap() < 0.6,
            "{}: {:?}",
            detector.name(),
            r.reprojection_error
        );
    }
}

fn eval_frame(seq: &Sequence, f: usize) -> EvalFrame {
    let (camera, _) = seq
        .camera
        .fit_to_size(seq.camera.width(), seq.camera.height())
        .unwrap();
    let clouds = seq.load_clouds(f).unwrap();
    let depth = project_scans(&camera, &seq.scans(&clouds), &DepthRange::default())
        .unwrap()
        .depth;
    let g = commonrep_data::ImageF32::from_gray8(&grey(seq, f));
    EvalFrame {
        index: f,
        cr_image: g.clone(),
        cr_depth: g.clone(),
        target: g.clone(),
        image_edges: g.clone(),
        depth_edges: g.clone(),
        depth_input: g.clone(),
        grey: g,
        depth,
        world_from_camera: seq.frames[f].world_from_camera,
        learned: None,
    }
}

#[test]
fn ground_truth_through_poses_on_a_synthetic_pair() {
    let dir = tempfile::tempdir().unwrap();
    let seq = synthetic(dir.path(), 2);
    let (t, tk) = (eval_frame(&seq, 0), eval_frame(&seq, 1));
    for detector in [Detector::Orb, Detector::Sift] {
        let (fa, fb) = (
            detect(detector, &t.grey.to_gray8()).unwrap(),
            detect(detector, &tk.grey.to_gray8()).unwrap(),
        );
        let (_, matches) = match_features(detector, &fa, &fb).unwrap();
        let errors = gt_errors(Row::ImageVsImage, &matches, &t, &tk, &seq.camera);
        assert!(
            errors.len() > 20,
            "{}: only {} matches with depth",
            detector.name(),
            errors.len()
        );
        let correct = errors.iter().filter(|&&e| e < 3.0).count();
        // Image-to-image matching between consecutive frames is mostly right; with a wrong
        // relative pose (or wrong lifting) almost nothing would be under 3 px.
        assert!(
            correct * 2 > errors.len(),
            "{}: {correct} of {} correct",
            detector.name(),
            errors.len()
        );
        // A pose 2 degrees of yaw and 0.3 m off the true one.
        let mut wrong = tk.clone();
        let off = nalgebra::Isometry3::new(
            nalgebra::Vector3::new(0.3, 0.0, 0.0),
            nalgebra::Vector3::new(0.0, 2f64.to_radians(), 0.0),
        );
        wrong.world_from_camera = tk.world_from_camera.map(|p| p * off);
        let errors = gt_errors(Row::ImageVsImage, &matches, &t, &wrong, &seq.camera);
        let correct_wrong = errors.iter().filter(|&&e| e < 3.0).count();
        assert!(
            correct_wrong * 4 < correct,
            "{}: a wrong pose still gives {correct_wrong} correct against {correct}",
            detector.name()
        );
    }
    // Same frame: the pixel distance.
    let m = commonrep_eval::matching::Match {
        first: (10.0, 10.0),
        second: (13.0, 14.0),
        distance: 1.0,
    };
    assert_eq!(
        gt_errors(Row::CrVsCrSameFrame, &[m], &t, &t, &seq.camera),
        vec![5.0]
    );
}

fn result(row: Row, distance: f64, errors: Vec<f64>) -> PairResult {
    PairResult {
        first: 0,
        second: 1,
        row,
        detector: Detector::Orb,
        keypoints: (10, 10),
        matches: 4,
        inliers: 2,
        mean_descriptor_distance: Some(distance),
        reprojection_error: Some(1.0),
        gt_errors: errors,
    }
}

#[test]
fn descriptor_distance_is_normalised_by_the_image_row() {
    let rows = summarise(&[
        result(Row::ImageVsImage, 20.0, vec![]),
        result(Row::ImageVsImage, 40.0, vec![]),
        result(Row::CrVsCr, 45.0, vec![1.0, 5.0]),
    ]);
    assert_eq!(rows[0].descriptor_distance_normalised, Some(1.0));
    assert_eq!(rows[1].descriptor_distance_normalised, Some(1.5));
    assert_eq!(rows[1].correct_per_pair, Some(1.0));
    assert_eq!(rows[1].gt_share_correct, Some(0.5));
    assert_eq!(
        rows[0].correct_per_pair, None,
        "no ground truth is not zero correct"
    );
}

#[test]
fn end_to_end_report_and_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path(), "double_siamese", 3);
    let out = dir.path().join("report");
    let o = report_cli("eval", &run, &out, &["--pairs", "3"]);
    assert_ok(&o);
    for f in [
        "report.md",
        "report.json",
        "pairs.csv",
        "cr_panel_0.png",
        "matches_orb.png",
        "matches_sift.png",
        "loss.png",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let json: serde_json::Value = read_json(&out.join("report.json"));
    let rows = json["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 12, "6 rows x 2 detectors");
    for d in ["ORB", "SIFT"] {
        assert_eq!(rows.iter().filter(|r| r["detector"] == d).count(), 6);
    }
    assert_eq!(
        std::fs::read_to_string(out.join("pairs.csv"))
            .unwrap()
            .lines()
            .count(),
        1 + 3 * 12
    );
    // `--pairs` is "at most N": 9 asked of the 5 pairs that 6 validation frames give evaluates
    // the 5, and the report says so.
    let out_all = dir.path().join("report_all");
    assert_ok(&report_cli("eval", &run, &out_all, &["--pairs", "9"]));
    let json = read_json(&out_all.join("report.json"));
    assert_eq!(
        (json["pairs"].as_u64(), json["pairs_asked"].as_u64()),
        (Some(5), Some(9))
    );
    let md = std::fs::read_to_string(out_all.join("report.md")).unwrap();
    assert!(
        md.contains("5 pairs") && md.contains("9 asked, 5 available"),
        "{md}"
    );
    assert_eq!(
        (
            json["orb_features"].as_u64(),
            json["sift_contrast_threshold"].as_f64()
        ),
        (Some(500), Some(0.04))
    );
    // Detector settings for the CR rows reach the report; impossible ones are refused by flag.
    let out_orb = dir.path().join("report_orb");
    assert_ok(&report_cli(
        "eval",
        &run,
        &out_orb,
        &["--pairs", "2", "--orb-features", "1500"],
    ));
    assert_eq!(
        read_json(&out_orb.join("report.json"))["orb_features"].as_u64(),
        Some(1500)
    );
    let md = std::fs::read_to_string(out_orb.join("report.md")).unwrap();
    assert!(
        md.contains("ORB 1500 features")
            && md.contains("OpenCV's defaults on the image-vs-image row"),
        "{md}"
    );
    let o = report_cli(
        "eval",
        &run,
        &dir.path().join("report_bad"),
        &["--sift-contrast-threshold", "0"],
    );
    assert_fails_with(&o, &["--sift-contrast-threshold", "above 0"]);
    assert!(!dir.path().join("report_bad").exists());
    // The run trained on own scans, scored against local maps of the neighbouring scans: the
    // report says so, and the depth side differs from the own-scan evaluation's.
    let out_map = dir.path().join("report_map");
    assert_ok(&report_cli(
        "eval",
        &run,
        &out_map,
        &[
            "--pairs",
            "9",
            "--local-map-radius",
            "1",
            "--local-map-without-own-scan",
        ],
    ));
    let json = read_json(&out_map.join("report.json"));
    assert_eq!(
        (
            json["local_map_radius"].as_u64(),
            json["local_map_own_scan"].as_bool()
        ),
        (Some(1), Some(false))
    );
    let md = std::fs::read_to_string(out_map.join("report.md")).unwrap();
    assert!(
        md.contains("depth input: local maps of the scans within 1 frames, without the own scan"),
        "{md}"
    );
    assert_ne!(
        std::fs::read(out_map.join("cr_panel_0.png")).unwrap(),
        std::fs::read(out_all.join("cr_panel_0.png")).unwrap()
    );
    assert_eq!(
        read_json(&out_all.join("report.json"))["local_map_radius"],
        0
    );
    for (args, needle) in [
        (
            vec!["--local-map-without-own-scan"],
            "--local-map-without-own-scan leaves an empty map",
        ),
        (
            vec!["--local-map-radius", "9"],
            "--local-map-radius 9 is more than 8",
        ),
    ] {
        let bad = dir.path().join("report_bad_map");
        assert_fails_with(&report_cli("eval", &run, &bad, &args), &[needle]);
        assert!(!bad.exists());
    }
    // A gap that leaves no pair: a clear error, no report folder.
    let out2 = dir.path().join("report2");
    let o = report_cli("eval", &run, &out2, &["--gap", "6"]);
    assert_fails_with(&o, &["give no pair at gap 6"]);
    assert!(!out2.exists());
    // No weights.
    std::fs::remove_dir_all(run.join("checkpoint")).unwrap();
    let o = report_cli("eval", &run, &out2, &[]);
    assert_fails_with(&o, &["no checkpoint"]);
    assert!(!out2.exists());
    assert!(files_in(dir.path()).iter().all(|f| !f.contains("partial")));
}

#[test]
fn a_common_edges_run_evaluates_with_every_row() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path(), "common_edges", 3);
    let out = dir.path().join("report");
    let o = report_cli("eval", &run, &out, &["--pairs", "2"]);
    assert_ok(&o);
    let json: serde_json::Value = read_json(&out.join("report.json"));
    assert!(json["config"]
        .as_str()
        .unwrap()
        .contains("architecture = \"common_edges\""));
    let rows = json["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 12, "6 rows x 2 detectors");
    assert!(rows.iter().all(|r| r["pairs"] == 2), "{rows:?}");
    assert!(
        rows.iter().any(|r| r["row"] == "control_far_frame"),
        "{rows:?}"
    );
    assert!(std::fs::read_to_string(out.join("report.md"))
        .unwrap()
        .contains("common_edges network"));
}

/// An evaluation of a tiny run with an opt-in `flag` holds the six standard rows and the two
/// rows `keys`, each for both detectors.
fn assert_opt_in_rows(flag: &str, keys: [&str; 2]) {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path(), "common_edges", 3);
    let out = dir.path().join("report");
    assert_ok(&report_cli("eval", &run, &out, &["--pairs", "2", flag]));
    let json: serde_json::Value = read_json(&out.join("report.json"));
    let rows = json["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 16, "8 rows x 2 detectors");
    for key in keys {
        assert_eq!(rows.iter().filter(|r| r["row"] == key).count(), 2, "{key}");
    }
}

#[test]
fn target_checks_add_two_rows_that_score_each_cr_against_the_target() {
    assert_opt_in_rows(
        "--target-checks",
        ["image_cr_vs_target", "depth_cr_vs_target"],
    );
    // A CR that were its target matches it exactly: every match lies on the identity.
    let dir2 = tempfile::tempdir().unwrap();
    let seq = synthetic(dir2.path(), 2);
    let mut frame = eval_frame(&seq, 0);
    frame.cr_image = commonrep_data::ImageF32::from_gray8(&grey(&seq, 1));
    let camera = seq
        .camera
        .fit_to_size(seq.camera.width(), seq.camera.height())
        .unwrap()
        .0;
    let canny = commonrep_data::preprocess::CannyParams::default();
    let settings = DetectorSettings::default();
    let eval = |row| {
        evaluate_pair(
            row,
            Detector::Orb,
            &settings,
            &frame,
            &frame,
            &camera,
            &canny,
        )
        .unwrap()
    };
    let same = eval(Row::DepthCrVsTarget);
    assert!(
        same.matches > 50 && same.correct() == same.matches,
        "{same:?}"
    );
    let other = eval(Row::ImageCrVsTarget);
    assert!(other.correct() < same.correct(), "{other:?}");
}

#[test]
fn one_side_fixed_rows_match_each_cr_against_the_other_sensors_own_edges() {
    assert_opt_in_rows(
        "--one-side-fixed",
        ["image_edges_vs_depth_cr", "image_cr_vs_depth_edges"],
    );
    // Each side's edges come from its own sensor only: a brightness step with no depth gives
    // image edges and no depth edges, a depth step on a flat image the reverse.
    let (w, h) = (24u32, 16u32);
    let mut step_image = commonrep_data::ImageF32::new(w, h);
    let mut flat_depth = commonrep_data::DepthMap::new(w, h);
    let mut step_depth = commonrep_data::DepthMap::new(w, h);
    for y in 0..h {
        for x in 0..w {
            let i = (y * w + x) as usize;
            step_image.data[i] = if x < 12 { 0.1 } else { 0.9 };
            flat_depth.data[i] = 10.0;
            step_depth.data[i] = if x < 12 { 5.0 } else { 20.0 };
        }
    }
    let flat_image = commonrep_data::ImageF32::new(w, h);
    let canny = commonrep_data::preprocess::CannyParams::default();
    let target = commonrep_data::targets::EdgeTargetParams {
        kind: commonrep_data::targets::EdgeTarget::Common,
        soft_sigma: 1.0,
        ..Default::default()
    };
    let sum = |i: &commonrep_data::ImageF32| i.data.iter().sum::<f32>();
    let (image_edges, depth_edges) = commonrep_eval::evaluation::pairs::one_sensor_edges(
        &step_image,
        &flat_depth,
        &canny,
        &target,
    );
    assert!(sum(&image_edges) > 10.0 && sum(&depth_edges) == 0.0);
    let (image_edges, depth_edges) = commonrep_eval::evaluation::pairs::one_sensor_edges(
        &flat_image,
        &step_depth,
        &canny,
        &target,
    );
    assert!(sum(&image_edges) == 0.0 && sum(&depth_edges) > 10.0);
    // Softened as the target is: the depth edge spreads beyond its one-pixel line.
    let touched = depth_edges.data.iter().filter(|&&v| v > 0.0).count();
    assert!(touched > 2 * h as usize, "{touched}");
}

#[test]
fn training_frame_evaluation_reads_only_the_training_frames() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path(), "common_edges", 2);
    let held_out = dir.path().join("held_out");
    assert_ok(&report_cli("eval", &run, &held_out, &["--pairs", "2"]));
    assert_eq!(read_json(&held_out.join("report.json"))["frames"], "18..24");
    let fit = dir.path().join("fit");
    let o = report_cli(
        "eval",
        &run,
        &fit,
        &["--pairs", "all", "--training-source", "0"],
    );
    assert_ok(&o);
    let json = read_json(&fit.join("report.json"));
    assert_eq!(json["frames"], "0..18");
    assert!(json["split"].as_str().unwrap().contains("trained on"));
    // Every pair, control rows included, lies inside the training range 0..18.
    let csv = std::fs::read_to_string(fit.join("pairs.csv")).unwrap();
    let mut lines = 0;
    for line in csv.lines().skip(1) {
        let mut fields = line.split(',');
        for _ in 0..2 {
            let frame: usize = fields.next().unwrap().parse().unwrap();
            assert!(frame < 18, "frame {frame} is not a training frame: {line}");
        }
        lines += 1;
    }
    assert_eq!(lines, 17 * 12, "17 pairs x 6 rows x 2 detectors");
    // A source the run does not have, a frame range or a data override next to it: errors.
    let bad = dir.path().join("bad");
    let o = report_cli("eval", &run, &bad, &["--training-source", "1"]);
    assert_fails_with(&o, &["--training-source 1", "1 source(s)"]);
    let o = report_cli(
        "eval",
        &run,
        &bad,
        &["--training-source", "0", "--frames", "0..4"],
    );
    assert_fails_with(&o, &["drop --frames"]);
    assert!(!bad.exists());
}

#[test]
fn a_data_override_is_tested_on_all_its_frames_by_default() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path(), "common_edges", 2);
    // The run's own drive, named as another data set: its 24 frames, not the run's 18..24.
    let drive = std::fs::read_dir(dir.path().join("cache"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.join("synth_drive_0000").is_dir())
        .expect("the synthetic cache")
        .join("synth_drive_0000");
    let out = dir.path().join("override");
    let o = report_cli(
        "eval",
        &run,
        &out,
        &["--pairs", "all", "--kitti-raw", drive.to_str().unwrap()],
    );
    assert_ok(&o);
    let json = read_json(&out.join("report.json"));
    assert_eq!(json["frames"], "0..");
    assert_eq!(json["pairs_available"], 23);
    let localised = dir.path().join("localised");
    let o = report_cli(
        "localize",
        &run,
        &localised,
        &[
            "--frames",
            "2",
            "--iterations",
            "1",
            "--kitti-raw",
            drive.to_str().unwrap(),
        ],
    );
    assert_ok(&o);
    assert_eq!(read_json(&localised.join("report.json"))["frames"], "0..2");
}

#[test]
fn an_ensemble_and_flip_averaging_are_reported() {
    let dir = tempfile::tempdir().unwrap();
    let (first, second) = two_tiny_runs(dir.path(), 3);
    let plain = dir.path().join("plain");
    assert_ok(&report_cli("eval", &first, &plain, &["--pairs", "2"]));
    let json = read_json(&plain.join("report.json"));
    assert_eq!(json["ensemble"], serde_json::json!([]));
    assert_eq!(json["flip_average"], false);
    assert!(std::fs::read_to_string(plain.join("report.md"))
        .unwrap()
        .contains("CRs: the run's networks."));

    let averaged = dir.path().join("averaged");
    let member = second.to_str().unwrap();
    assert_ok(&report_cli(
        "eval",
        &first,
        &averaged,
        &["--pairs", "2", "--ensemble", member, "--flip-average"],
    ));
    let json = read_json(&averaged.join("report.json"));
    assert_eq!(json["ensemble"], serde_json::json!([member]));
    assert_eq!(json["flip_average"], true);
    let md = std::fs::read_to_string(averaged.join("report.md")).unwrap();
    assert!(
        md.contains(&format!(
            "CRs: the mean of 2 runs' networks (this run and {member}), each averaged with its \
             mirrored input's mirrored CR."
        )),
        "{md}"
    );

    let missing = dir.path().join("missing");
    let refused = dir.path().join("refused");
    let o = report_cli(
        "eval",
        &first,
        &refused,
        &["--pairs", "2", "--ensemble", missing.to_str().unwrap()],
    );
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("missing"), "{err}");
    assert!(!refused.exists());
}

#[test]
fn batch_norm_adaptation_is_reported_and_refused_without_batch_norm() {
    let dir = tempfile::tempdir().unwrap();
    let plain = tiny_run(dir.path(), "common_edges", 2);
    let refused = dir.path().join("refused");
    let o = report_cli(
        "eval",
        &plain,
        &refused,
        &["--pairs", "2", "--adapt-batch-norm"],
    );
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("--adapt-batch-norm needs networks with batch norm"),
        "{err}"
    );
    assert!(!refused.exists());

    let dir2 = tempfile::tempdir().unwrap();
    let config = tiny_config(dir2.path(), "common_edges", 2);
    let normed = dir2.path().join("run");
    assert_ok(&train_cli(
        &config,
        &normed,
        &["--set", "model.batch_norm=true"],
    ));
    let mut reports = Vec::new();
    for extra in [&[][..], &["--adapt-batch-norm"][..]] {
        let out = dir2.path().join(format!("report{}", reports.len()));
        let mut args = vec!["--pairs", "2"];
        args.extend_from_slice(extra);
        assert_ok(&report_cli("eval", &normed, &out, &args));
        reports.push((
            read_json(&out.join("report.json")),
            std::fs::read_to_string(out.join("report.md")).unwrap(),
        ));
    }
    assert_eq!(reports[0].0["adapt_batch_norm"], false);
    assert!(reports[0].1.contains("batch norm statistics: the run's"));
    assert_eq!(reports[1].0["adapt_batch_norm"], true);
    assert!(reports[1]
        .1
        .contains("recomputed from the inputs of these 6 test frames"));
}

#[test]
fn cr_ridges_are_reported_and_an_out_of_range_fraction_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path(), "common_edges", 3);
    let plain = dir.path().join("plain");
    assert_ok(&report_cli("eval", &run, &plain, &["--pairs", "2"]));
    assert_eq!(
        read_json(&plain.join("report.json"))["cr_ridges"],
        serde_json::Value::Null
    );

    let thinned = dir.path().join("thinned");
    assert_ok(&report_cli(
        "eval",
        &run,
        &thinned,
        &["--pairs", "2", "--cr-ridges", "0.25"],
    ));
    let json = read_json(&thinned.join("report.json"));
    assert_eq!(json["cr_ridges"], 0.25);
    let md = std::fs::read_to_string(thinned.join("report.md")).unwrap();
    assert!(
        md.contains("each CR thinned to its crests above 0.25 of its 0.995 quantile"),
        "{md}"
    );

    for bad in ["0", "1.5", "NaN"] {
        let refused = dir.path().join(format!("refused{bad}"));
        let o = report_cli(
            "eval",
            &run,
            &refused,
            &["--pairs", "2", "--cr-ridges", bad],
        );
        assert_fails_with(&o, &["--cr-ridges", "above 0 and below 1"]);
        assert!(!refused.exists());
    }
}

/// `pairs.csv` as (row, detector, first) -> (keypoints first, keypoints second).
fn keypoints_by_row(
    csv: &str,
) -> std::collections::HashMap<(String, String, String), (String, String)> {
    csv.lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (
                (f[2].to_string(), f[3].to_string(), f[0].to_string()),
                (f[4].to_string(), f[5].to_string()),
            )
        })
        .collect()
}

/// `commonrep descriptors` on a tiny run: small crops and batches, `steps` steps, then `extra`.
fn train_head(run: &std::path::Path, steps: &str, extra: &[&str]) -> std::process::Output {
    let mut args = vec![
        "descriptors",
        "--run",
        run.to_str().unwrap(),
        "--steps",
        steps,
        "--crop",
        "16",
        "--anchors",
        "32",
        "--batch-size",
        "4",
    ];
    args.extend_from_slice(extra);
    commonrep(&args)
}

#[test]
fn a_descriptor_head_trains_into_the_run_and_adds_a_learned_column() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path(), "common_edges", 3);
    let train = |steps: &str| train_head(&run, steps, &[]);
    // Settings that would allocate without bound are refused by name, before any work.
    let o = commonrep(&[
        "descriptors",
        "--run",
        run.to_str().unwrap(),
        "--batch-size",
        "100",
        "--anchors",
        "100",
    ]);
    assert_fails_with(&o, &["`batch_size` times `anchors` must be at most 4096"]);
    assert!(!run.join("descriptors").exists());
    assert_ok(&train("150"));
    let head = run.join("descriptors");
    assert_eq!(
        files_in(&head),
        ["descriptors.json", "head.bpk", "loss.csv"]
    );
    let record = read_json(&head.join("descriptors.json"));
    let (first, last) = (
        record["first_loss"].as_f64().unwrap(),
        record["last_loss"].as_f64().unwrap(),
    );
    assert!(first.is_finite() && last < first, "loss {first} -> {last}");
    assert_eq!(record["frames"], 18);

    // A second head is refused and the first stays as it was.
    let weights = std::fs::read(head.join("head.bpk")).unwrap();
    assert_fails_with(
        &train("2"),
        &["already has a descriptor head", "descriptors"],
    );
    assert_eq!(std::fs::read(head.join("head.bpk")).unwrap(), weights);

    let out = dir.path().join("report");
    assert_ok(&report_cli("eval", &run, &out, &["--pairs", "3"]));
    let json = read_json(&out.join("report.json"));
    assert_eq!(json["descriptor_head"]["frames"], 18);
    let learned_rows: Vec<&str> = json["rows"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["detector"] == "learned")
        .map(|r| r["row"].as_str().unwrap())
        .collect();
    assert_eq!(
        learned_rows,
        ["cr_vs_cr", "cr_vs_cr_same_frame", "control_far_frame"]
    );
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("Learned: ORB's keypoints of each CR"), "{md}");
    // The learned column describes ORB's own keypoints: the same counts on every pair.
    let csv = keypoints_by_row(&std::fs::read_to_string(out.join("pairs.csv")).unwrap());
    let learned: Vec<_> = csv.keys().filter(|k| k.1 == "learned").collect();
    assert_eq!(learned.len(), 3 * learned_rows.len());
    for (row, _, first) in learned {
        let key = |d: &str| (row.clone(), d.to_string(), first.clone());
        assert_eq!(
            csv[&key("learned")],
            csv[&key("ORB")],
            "{row}, pair {first}"
        );
    }

    // A damaged head is an error naming its file, and no report is written.
    std::fs::write(head.join("head.bpk"), &weights[..weights.len() / 2]).unwrap();
    let refused = dir.path().join("refused");
    let o = report_cli("eval", &run, &refused, &["--pairs", "3"]);
    assert_fails_with(&o, &["head.bpk"]);
    assert!(!refused.exists());
}

#[test]
fn a_cr_refiner_trains_into_the_run_and_eval_scores_its_refined_crs() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path(), "common_edges", 3);
    let refused = dir.path().join("refused");
    let o = report_cli("eval", &run, &refused, &["--pairs", "2", "--refined"]);
    assert_fails_with(&o, &["no CR refiner", "--patch 13"]);
    assert!(!refused.exists());

    let train = |extra: &[&str]| train_head(&run, "120", extra);
    // A refiner is one channel: another dimension is refused by name before any work.
    assert_fails_with(
        &train(&["--patch", "3", "--dimension", "8"]),
        &["`dimension` must be 1 for a refiner"],
    );
    assert!(!run.join("refiner").exists());
    assert_ok(&train(&["--patch", "3", "--patch-stride", "2"]));
    let refiner = run.join("refiner");
    assert_eq!(
        files_in(&refiner),
        ["descriptors.json", "head.bpk", "loss.csv"]
    );
    assert!(!run.join("descriptors").exists());
    let record = read_json(&refiner.join("descriptors.json"));
    assert_eq!(record["training"]["patch"]["side"], 3);
    assert_eq!(record["training"]["head"]["dimension"], 1);
    // The tiny run's CRs are near flat, so the loss need not fall here (the refiner's unit
    // test trains on textured CRs); it must stay finite.
    assert!(record["last_loss"].as_f64().unwrap().is_finite());

    let out = dir.path().join("refined");
    assert_ok(&report_cli(
        "eval",
        &run,
        &out,
        &["--pairs", "2", "--refined"],
    ));
    let json = read_json(&out.join("report.json"));
    assert_eq!(json["refiner"]["training"]["patch"]["stride"], 2);
    assert_eq!(json["descriptor_head"], serde_json::Value::Null);
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        md.contains("each CR then passed through the run's CR refiner"),
        "{md}"
    );
    // Without the flag the CRs are scored as drawn and the report names no refiner.
    let plain = dir.path().join("plain");
    assert_ok(&report_cli("eval", &run, &plain, &["--pairs", "2"]));
    assert_eq!(
        read_json(&plain.join("report.json"))["refiner"],
        serde_json::Value::Null
    );

    // A damaged record is an error naming the file, and no report is written.
    let settings = std::fs::read(refiner.join("descriptors.json")).unwrap();
    std::fs::write(refiner.join("descriptors.json"), b"{\"training\": ").unwrap();
    let o = report_cli("eval", &run, &refused, &["--pairs", "2", "--refined"]);
    assert_fails_with(
        &o,
        &["descriptors.json", "not a descriptor head's settings"],
    );
    assert!(!refused.exists());
    // A refiner where a descriptor head belongs is refused as one, not read as a head.
    std::fs::write(refiner.join("descriptors.json"), settings).unwrap();
    std::fs::rename(&refiner, run.join("descriptors")).unwrap();
    let o = report_cli("eval", &run, &refused, &["--pairs", "2"]);
    assert_fails_with(&o, &["describes a CR refiner", "not a descriptor head"]);
    assert!(!refused.exists());
}

#[test]
fn mutual_nearest_neighbours_match_opencvs_cross_checked_matcher() {
    use opencv::core::{DMatch, Vector, NORM_L2};
    use opencv::features2d::BFMatcher;
    use opencv::prelude::*;

    let dir = tempfile::tempdir().unwrap();
    let seq = synthetic(dir.path(), 4);
    let (a, b) = (
        detect(Detector::Sift, &grey(&seq, 0)).unwrap(),
        detect(Detector::Sift, &grey(&seq, 3)).unwrap(),
    );
    assert!(
        a.len() > 20 && b.len() > 20,
        "{} and {} keypoints",
        a.len(),
        b.len()
    );
    let mut reference = Vector::<DMatch>::new();
    BFMatcher::create(NORM_L2, true)
        .unwrap()
        .train_match_def(&a.descriptors, &b.descriptors, &mut reference)
        .unwrap();
    let rows = |m: &opencv::core::Mat| m.data_typed::<f32>().unwrap().to_vec();
    let ours = mutual_nearest(&rows(&a.descriptors), &rows(&b.descriptors), 128);
    assert!(!ours.is_empty());
    assert_eq!(ours.len(), reference.len());
    for (m, r) in ours.iter().zip(reference.iter()) {
        assert_eq!((m.0, m.1), (r.query_idx as usize, r.train_idx as usize));
        assert!(
            (m.2 - r.distance).abs() <= 1e-3 * r.distance.max(1.0),
            "{} vs {}",
            m.2,
            r.distance
        );
    }
}
