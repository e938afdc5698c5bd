//! The KITTI odometry reader: calibration per camera, times and poses converted to the camera.

use commonrep_data::Sequence;

use crate::helpers::*;

#[test]
fn sequence_with_times_and_poses_for_camera_2() {
    let dir = tempfile::tempdir().unwrap();
    let seq_dir = write_odometry_fixture(dir.path(), 3);
    let seq = Sequence::kitti_odometry(&seq_dir, 2).unwrap();
    assert_eq!(seq.len(), 3);
    assert_eq!(
        (seq.camera.width(), seq.camera.height()),
        (FIXTURE_WIDTH, FIXTURE_HEIGHT)
    );
    assert_eq!(seq.frames[2].timestamp, Some(0.2));
    // camera_from_lidar = [I | K^-1 P2[:, 3]] * Tr: the LiDAR origin sits at x = +0.06 m in
    // camera 2's frame.
    let t = seq.lidars[0].camera_from_lidar.translation.vector;
    assert!(
        (t.x - 0.06).abs() < 1e-12 && t.y.abs() < 1e-12 && t.z.abs() < 1e-12,
        "{t}"
    );
    // Poses are camera 0's; camera 2's centre is 0.06 m to its left, and frame 2 is 2 m ahead.
    let pose = seq.frames[2].world_from_camera.unwrap();
    let c = pose.translation.vector;
    assert!(
        (c.x + 0.06).abs() < 1e-12 && c.y.abs() < 1e-12 && (c.z - 2.0).abs() < 1e-12,
        "{c}"
    );
    let o = commonrep(&["info", "--kitti-odometry", seq_dir.to_str().unwrap()]);
    assert_ok(&o);
    assert!(
        stdout(&o).contains("frames: 3") && stdout(&o).contains("poses: 3 of 3"),
        "{}",
        stdout(&o)
    );
}

#[test]
fn odometry_errors_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let seq_dir = write_odometry_fixture(dir.path(), 2);
    std::fs::write(dir.path().join("poses/07.txt"), "1 0 0 0 0 1 0 0 0 0 1 0\n").unwrap();
    let o = commonrep(&["info", "--kitti-odometry", seq_dir.to_str().unwrap()]);
    assert_fails_with(&o, &["07.txt", "1 poses, but the sequence has 2 frames"]);
    std::fs::write(seq_dir.join("calib.txt"), "P0: 1 0 0 0 0 1 0 0 0 0 1 0\n").unwrap();
    let o = commonrep(&["info", "--kitti-odometry", seq_dir.to_str().unwrap()]);
    assert_fails_with(&o, &["calib.txt", "missing calibration key `P1`"]);
}
