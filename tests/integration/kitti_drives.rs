//! The real KITTI raw drives 0009 and 0013 with OXTS poses (skipped, and saying so, when the
//! shared data is absent), checked against independent evidence: the OXTS records' own
//! velocities, the agreement of consecutive scans, and a hand-run of the devkit's formulas.
//! The bad-input cases run on a synthetic drive, so they never skip.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

use commonrep_data::neighbours::{median_nearest_distance, VoxelGrid};
use commonrep_data::oxts::OxtsTrack;
use commonrep_data::pointcloud::point_xyz;
use commonrep_data::{PointCloud, PoseSource, Sequence};

use crate::helpers::*;

const DRIVES: [&str; 3] = [
    "2011_09_26_drive_0009_sync",
    "2011_09_26_drive_0013_sync",
    "2011_09_26_drive_sample",
];

fn drive(name: &str) -> Option<std::path::PathBuf> {
    kitti_sample().map(|d| d.join(name))
}

fn stems(seq: &Sequence) -> Vec<String> {
    seq.frames
        .iter()
        .map(|f| f.image.file_stem().unwrap().to_string_lossy().into_owned())
        .collect()
}

#[test]
fn speed_between_oxts_poses_agrees_with_the_recorded_velocity() {
    for name in DRIVES {
        let Some(dir) = drive(name) else { return };
        let seq = Sequence::kitti_raw(&dir, 2).unwrap();
        assert!(
            matches!(seq.pose_source, PoseSource::Oxts { .. }),
            "{:?}",
            seq.pose_source
        );
        let track = OxtsTrack::load(&dir, &stems(&seq)).unwrap().unwrap();
        let times = track.timestamps.clone().unwrap();
        let mut ratios = Vec::new();
        for t in 0..seq.len() - 1 {
            let (a, b) = (
                seq.frames[t].world_from_camera.unwrap(),
                seq.frames[t + 1].world_from_camera.unwrap(),
            );
            let dt = times[t + 1] - times[t];
            let speed = (b.translation.vector - a.translation.vector).norm() / dt;
            let recorded = 0.5 * (track.records[t].speed() + track.records[t + 1].speed());
            if recorded > 0.5 {
                ratios.push(speed / recorded);
            }
        }
        ratios.sort_by(f64::total_cmp);
        let median = ratios[ratios.len() / 2];
        let mut deviations: Vec<f64> = ratios.iter().map(|r| (r - 1.0).abs()).collect();
        deviations.sort_by(f64::total_cmp);
        let p90 = deviations[deviations.len() * 9 / 10];
        eprintln!(
            "{name}: {} frame pairs, speed / recorded speed median {median:.4}, 90 % within {:.2} %",
            ratios.len(),
            100.0 * p90
        );
        assert!((median - 1.0).abs() < 0.02, "{name}: median ratio {median}");
        assert!(p90 < 0.05, "{name}: 90th percentile deviation {p90}");
    }
}

/// Points above the road (the LiDAR sits 1.73 m up): the ground, like a facade along the road,
/// slides along itself under forward motion and would hide a wrong pose.
const ABOVE_GROUND_M: f64 = -1.3;

fn above_ground(cloud: &PointCloud) -> Vec<Point3<f64>> {
    cloud
        .points
        .iter()
        .map(point_xyz)
        .filter(|p| p.z > ABOVE_GROUND_M)
        .collect()
}

/// Scan `t + 1` moved into scan `t`'s LiDAR frame by `lidar_t_from_lidar_t1`, against scan `t`,
/// both above the ground: the median nearest-neighbour distance (1 m search radius; farther
/// counts as 1 m).
fn scan_agreement(grid: &VoxelGrid, next: &[Point3<f64>], t_from_t1: &Isometry3<f64>) -> f64 {
    let step = (next.len() / 4000).max(1);
    let queries: Vec<Point3<f64>> = next.iter().step_by(step).map(|p| t_from_t1 * p).collect();
    median_nearest_distance(grid, &queries).unwrap()
}

#[test]
fn consecutive_scans_align_with_the_oxts_poses() {
    for name in &DRIVES[..2] {
        let Some(dir) = drive(name) else { return };
        let seq = Sequence::kitti_raw(&dir, 2).unwrap();
        let camera_from_lidar = seq.lidars[0].camera_from_lidar;
        let perturbation = Isometry3::from_parts(
            Translation3::new(0.5 / 2f64.sqrt(), 0.5 / 2f64.sqrt(), 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 1f64.to_radians()),
        );
        let (mut aligned, mut identity, mut perturbed) = (Vec::new(), Vec::new(), Vec::new());
        for t in (0..seq.len() - 1).step_by(10) {
            let world_from_lidar =
                |i: usize| seq.frames[i].world_from_camera.unwrap() * camera_from_lidar;
            let t_from_t1 = world_from_lidar(t).inverse() * world_from_lidar(t + 1);
            let this = above_ground(&PointCloud::load(&seq.frames[t].clouds[0]).unwrap());
            let next = above_ground(&PointCloud::load(&seq.frames[t + 1].clouds[0]).unwrap());
            let grid = VoxelGrid::new(this, 1.0);
            aligned.push(scan_agreement(&grid, &next, &t_from_t1));
            identity.push(scan_agreement(&grid, &next, &Isometry3::identity()));
            perturbed.push(scan_agreement(&grid, &next, &(perturbation * t_from_t1)));
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let (a, i, p) = (mean(&aligned), mean(&identity), mean(&perturbed));
        eprintln!(
            "{name}: median nearest-neighbour distance between consecutive scans, mean over {} pairs: OXTS poses {a:.3} m, identity {i:.3} m, poses perturbed by 0.5 m / 1 deg {p:.3} m",
            aligned.len()
        );
        assert!(a < 0.6 * i && a < 0.6 * p, "{name}: {a} vs {i} / {p}");
        assert!(aligned.iter().all(|&d| d < 0.2), "{name}: {aligned:?}");
    }
}

#[test]
fn one_frame_matches_a_hand_run_of_the_devkit() {
    let Some(dir) = drive("2011_09_26_drive_0009_sync") else {
        return;
    };
    let seq = Sequence::kitti_raw(&dir, 2).unwrap();
    // world_from_camera_2 of frames 0 and 10, computed outside the crate from the files with
    // the devkit's formulas (convertOxtsToPose: Mercator at the first latitude's scale,
    // Rz(yaw) Ry(pitch) Rx(roll), world = first IMU frame; then * inv(velo_from_imu) *
    // inv(P_rect_02's translation * R_rect_00 * velo_to_cam)), in double precision.
    let expected = [
        (
            0,
            [
                [0.000998747, 0.008416902, 0.999964049, 1.080499346],
                [-0.999990382, -0.004250821, 0.001034553, -0.250044560],
                [0.004259378, -0.999955570, 0.008412575, 0.729283922],
            ],
        ),
        (
            10,
            [
                [0.002234364, 0.002484072, 0.999994389, 12.220977776],
                [-0.999956785, -0.009013316, 0.002256669, -0.282435980],
                [0.009018873, -0.999956321, 0.002463825, 0.711381742],
            ],
        ),
    ];
    for (frame, rows) in expected {
        let m = seq.frames[frame]
            .world_from_camera
            .unwrap()
            .to_homogeneous();
        for (r, row) in rows.iter().enumerate() {
            for (c, v) in row.iter().enumerate() {
                assert!(
                    (m[(r, c)] - v).abs() < 2e-6,
                    "frame {frame} ({r}, {c}): {} vs {v}",
                    m[(r, c)]
                );
            }
        }
    }
    // By hand: frame 10 is 11.14 m ahead of frame 0 along the first camera's optical axis.
    let (a, b) = (
        seq.frames[0].world_from_camera.unwrap(),
        seq.frames[10].world_from_camera.unwrap(),
    );
    let ahead = (a.inverse() * b).translation.vector;
    assert!(
        (ahead.z - 11.14).abs() < 0.01 && ahead.x.abs() < 0.1,
        "{ahead}"
    );
}

#[test]
fn info_reports_the_pose_source() {
    let Some(dir) = drive("2011_09_26_drive_0009_sync") else {
        return;
    };
    let o = commonrep(&["info", "--kitti-raw", dir.to_str().unwrap()]);
    assert_ok(&o);
    let out = stdout(&o);
    assert!(out.contains("poses: 51 of 51"), "{out}");
    assert!(
        out.contains("pose source: OXTS records") && out.contains("calib_imu_to_velo.txt"),
        "{out}"
    );
    assert!(out.contains("camera path: 54.9"), "{out}");
}

/// A three-frame synthetic drive turned into an OXTS drive: its poses.txt removed, OXTS records
/// and an IMU calibration written. Returns the drive folder.
fn oxts_fixture(root: &std::path::Path) -> std::path::PathBuf {
    let config = commonrep_data::synth::SynthConfig {
        frames: 3,
        width: 64,
        height: 32,
        ..Default::default()
    };
    commonrep_data::synth::generate(root, &config).unwrap();
    let drive = root.join(commonrep_data::synth::drive_name(0));
    std::fs::remove_file(drive.join("poses.txt")).unwrap();
    let data = drive.join("oxts/data");
    std::fs::create_dir_all(&data).unwrap();
    for f in 0..3 {
        let mut values = vec!["0".to_string(); 30];
        values[0] = format!("{}", 49.0 + f as f64 * 1e-5);
        values[1] = "8.4".into();
        values[8] = "10".into();
        std::fs::write(data.join(format!("{f:010}.txt")), values.join(" ") + "\n").unwrap();
    }
    std::fs::write(
        root.join("calib_imu_to_velo.txt"),
        "R: 1 0 0 0 1 0 0 0 1\nT: -0.8 0.3 -0.8\n",
    )
    .unwrap();
    drive
}

#[test]
fn oxts_drive_errors_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let drive = oxts_fixture(dir.path());
    let seq = Sequence::kitti_raw(&drive, 2).unwrap();
    assert!(matches!(seq.pose_source, PoseSource::Oxts { .. }));
    let step = seq.frames[1].world_from_camera.unwrap().translation.vector
        - seq.frames[0].world_from_camera.unwrap().translation.vector;
    // 1e-5 degrees of latitude is 1.11 m.
    assert!((step.norm() - 1.112).abs() < 0.01, "{step}");

    let fails = |needles: &[&str]| {
        let o = commonrep(&["info", "--kitti-raw", drive.to_str().unwrap()]);
        assert_fails_with(&o, needles);
    };
    let record = drive.join("oxts/data/0000000001.txt");
    let good = std::fs::read_to_string(&record).unwrap();
    std::fs::write(&record, "49.0 8.4 1 2 3\n").unwrap();
    fails(&["0000000001.txt", "line 1", "5 values"]);
    std::fs::write(&record, good.replace("8.4", "eight")).unwrap();
    fails(&["0000000001.txt", "`eight`"]);
    std::fs::remove_file(&record).unwrap();
    fails(&["oxts/data", "2 OXTS records", "3 frames"]);
    std::fs::write(drive.join("oxts/data/0000000007.txt"), &good).unwrap();
    fails(&["0000000001.txt", "missing OXTS record"]);
    std::fs::remove_file(drive.join("oxts/data/0000000007.txt")).unwrap();
    std::fs::write(&record, &good).unwrap();
    std::fs::remove_file(dir.path().join("calib_imu_to_velo.txt")).unwrap();
    fails(&["calib_imu_to_velo.txt", "missing"]);
    // Without OXTS and without poses.txt, a drive simply has no poses.
    std::fs::remove_dir_all(drive.join("oxts")).unwrap();
    let seq = Sequence::kitti_raw(&drive, 2).unwrap();
    assert_eq!(seq.pose_source, PoseSource::None);
    assert!(seq.frames.iter().all(|f| f.world_from_camera.is_none()));
}
