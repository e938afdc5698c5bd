//! DESIGN section 9: each bad input gives one clear error naming the file and the problem, a
//! non-zero exit, no panic, and no output file.

use std::path::Path;

use crate::helpers::*;

/// Runs `project` on a fixture drive into `out/` and asserts a clean failure that wrote nothing.
fn project_fails(drive: &Path, out: &Path, extra: &[&str], needles: &[&str]) {
    std::fs::create_dir_all(out).unwrap();
    let depth = out.join("depth.png");
    let overlay = out.join("overlay.png");
    let mut args = vec![
        "project",
        "--kitti-raw",
        drive.to_str().unwrap(),
        "--size",
        "64x32",
        "--out",
        depth.to_str().unwrap(),
        "--overlay",
        overlay.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let o = commonrep(&args);
    assert_fails_with(&o, needles);
    assert!(
        files_in(out).is_empty(),
        "output left behind: {:?}",
        files_in(out)
    );
}

#[test]
fn the_fixture_itself_projects() {
    let dir = tempfile::tempdir().unwrap();
    let drive = write_kitti_fixture(dir.path(), 2);
    let out = dir.path().join("out");
    std::fs::create_dir_all(&out).unwrap();
    let depth = out.join("d.png");
    let o = commonrep(&[
        "project",
        "--kitti-raw",
        drive.to_str().unwrap(),
        "--size",
        "64x32",
        "--out",
        depth.to_str().unwrap(),
    ]);
    assert_ok(&o);
    assert!(
        stdout(&o).contains("filled pixels: 3 of 2048"),
        "{}",
        stdout(&o)
    );
    let d = commonrep_data::image_io::load_depth_png16(&depth).unwrap();
    // Hand-computed: (31.5, 15.5) rounds to (32, 16); (36.5, 13) to (37, 13); (26.5, 15.5) to (27, 16).
    assert_eq!(
        (d.get(32, 16), d.get(37, 13), d.get(27, 16)),
        (10.0, 10.0, 20.0)
    );
}

#[test]
fn kitti_bin_of_wrong_size() {
    let dir = tempfile::tempdir().unwrap();
    let drive = write_kitti_fixture(dir.path(), 1);
    std::fs::write(drive.join("velodyne_points/data/0000000000.bin"), [0u8; 30]).unwrap();
    project_fails(
        &drive,
        &dir.path().join("out"),
        &[],
        &["0000000000.bin", "not a multiple of 16"],
    );
}

#[test]
fn kitti_bin_with_nan_and_empty() {
    let dir = tempfile::tempdir().unwrap();
    let drive = write_kitti_fixture(dir.path(), 1);
    let bin = drive.join("velodyne_points/data/0000000000.bin");
    write_bin(
        &bin,
        &[[1.0, 2.0, 3.0, 0.0], [f32::INFINITY, 0.0, 0.0, 0.0]],
    );
    project_fails(
        &drive,
        &dir.path().join("out"),
        &[],
        &["0000000000.bin", "point 1 is not finite"],
    );
    std::fs::write(&bin, []).unwrap();
    project_fails(
        &drive,
        &dir.path().join("out"),
        &[],
        &["0000000000.bin", "empty"],
    );
}

#[test]
fn calibration_missing_key_and_malformed_number() {
    let dir = tempfile::tempdir().unwrap();
    let drive = write_kitti_fixture(dir.path(), 1);
    let calib = dir.path().join("calib_velo_to_cam.txt");
    std::fs::write(&calib, "R: 0 -1 0 0 0 -1 1 0 0\n").unwrap();
    project_fails(
        &drive,
        &dir.path().join("out"),
        &[],
        &["calib_velo_to_cam.txt", "missing calibration key `T`"],
    );
    std::fs::write(&calib, "R: 0 -1 0 0 0 -1 1 0 0\nT: 0 0.0.1 0\n").unwrap();
    project_fails(
        &drive,
        &dir.path().join("out"),
        &[],
        &["calib_velo_to_cam.txt", "line 2", "`0.0.1`"],
    );
    std::fs::write(&calib, "R: 1 2 3 4 5 6 7 8 9\nT: 0 0 0\n").unwrap();
    project_fails(
        &drive,
        &dir.path().join("out"),
        &[],
        &["calib_velo_to_cam.txt", "not a rotation"],
    );
}

#[test]
fn image_of_wrong_size_and_corrupt_png() {
    let dir = tempfile::tempdir().unwrap();
    let drive = write_kitti_fixture(dir.path(), 1);
    let png = drive.join("image_02/data/0000000000.png");
    image::RgbImage::new(10, 10).save(&png).unwrap();
    project_fails(
        &drive,
        &dir.path().join("out"),
        &[],
        &["0000000000.png", "10x10", "64x32"],
    );
    std::fs::write(&png, b"\x89PNG\r\n\x1a\ngarbage").unwrap();
    project_fails(
        &drive,
        &dir.path().join("out"),
        &[],
        &["0000000000.png", "cannot decode"],
    );
    image::GrayImage::new(64, 32).save(&png).unwrap();
    let o = commonrep(&[
        "project",
        "--kitti-raw",
        drive.to_str().unwrap(),
        "--size",
        "64x32",
        "--out",
        dir.path().join("ok.png").to_str().unwrap(),
        "--overlay",
        dir.path().join("ov.png").to_str().unwrap(),
    ]);
    assert_ok(&o); // a grey image is a valid camera image
}

#[test]
fn image_of_wrong_bit_depth() {
    let dir = tempfile::tempdir().unwrap();
    let drive = write_kitti_fixture(dir.path(), 1);
    let png = drive.join("image_02/data/0000000000.png");
    let deep: image::ImageBuffer<image::Rgb<u16>, Vec<u16>> =
        image::ImageBuffer::new(FIXTURE_WIDTH, FIXTURE_HEIGHT);
    deep.save(&png).unwrap();
    project_fails(
        &drive,
        &dir.path().join("out"),
        &[],
        &["0000000000.png", "unsupported pixel format"],
    );
}

#[test]
fn missing_frame_files_and_frame_out_of_range() {
    let dir = tempfile::tempdir().unwrap();
    let drive = write_kitti_fixture(dir.path(), 2);
    project_fails(
        &drive,
        &dir.path().join("out"),
        &["--frame", "5"],
        &["frame 5 does not exist (2 frames)"],
    );
    std::fs::remove_file(drive.join("velodyne_points/data/0000000001.bin")).unwrap();
    project_fails(
        &drive,
        &dir.path().join("out"),
        &[],
        &["0000000001.bin", "missing point cloud"],
    );
    let o = commonrep(&[
        "info",
        "--kitti-raw",
        dir.path().join("nope").to_str().unwrap(),
    ]);
    assert_fails_with(&o, &["nope/image_02/data"]);
    let o = commonrep(&[
        "info",
        "--kitti-raw",
        dir.path().join("a/b").to_str().unwrap(),
    ]);
    assert_fails_with(&o, &["a/calib_cam_to_cam.txt"]);
}

#[test]
fn bad_arguments() {
    let dir = tempfile::tempdir().unwrap();
    let drive = write_kitti_fixture(dir.path(), 1);
    let depth = dir.path().join("d.png");
    let args = [
        "project",
        "--kitti-raw",
        drive.to_str().unwrap(),
        "--size",
        "64",
        "--out",
        depth.to_str().unwrap(),
    ];
    assert_fails_with(&commonrep(&args), &["`64`", "WIDTHxHEIGHT"]);
    assert!(!depth.exists());
    project_fails(
        &drive,
        &dir.path().join("out"),
        &["--min-depth", "9", "--max-depth", "3"],
        &["min_depth < max_depth"],
    );
    project_fails(
        &drive,
        &dir.path().join("out"),
        &["--camera", "7"],
        &["cameras 0..3"],
    );
    let o = commonrep(&[
        "project",
        "--kitti-raw",
        drive.to_str().unwrap(),
        "--out",
        dir.path().join("no/such/dir/d.png").to_str().unwrap(),
    ]);
    assert_fails_with(&o, &["does not exist"]);
}

#[test]
fn depth_beyond_png_range_leaves_no_file() {
    let dir = tempfile::tempdir().unwrap();
    let drive = write_kitti_fixture(dir.path(), 1);
    write_bin(
        &drive.join("velodyne_points/data/0000000000.bin"),
        &[[300.0, 0.0, 0.0, 0.0]],
    );
    project_fails(
        &drive,
        &dir.path().join("out"),
        &["--max-depth", "400"],
        &["depth.png", "exceeds the 16-bit PNG range"],
    );
}

#[test]
fn a_data_command_without_a_source_or_with_two_fails_clearly() {
    let dir = tempfile::tempdir().unwrap();
    assert_fails_with(&commonrep(&["info"]), &["give one of --kitti-raw"]);
    let out = dir.path().join("d.png");
    assert_fails_with(
        &commonrep(&["project", "--out", out.to_str().unwrap()]),
        &["give one of --kitti-raw"],
    );
    assert!(!out.exists());
    assert_fails_with(
        &commonrep(&["info", "--kitti-raw", "a", "--manifest", "b"]),
        &["cannot be used with"],
    );
}
