//! A manifest-described recording: fisheye camera, two LiDARs in PCD and PLY, optional poses.

use std::path::Path;

use commonrep_data::Sequence;

use crate::helpers::*;

const MANIFEST: &str = r#"
name = "two-lidar"
[[camera]]
model = "fisheye"
width = 80
height = 60
fx = 30.0
fy = 30.0
cx = 40.0
cy = 30.0
distortion = [0.0, 0.0, 0.0, 0.0]

[[lidar]]
name = "front"
camera_from_lidar = { translation = [0.0, 0.0, 0.0], rotation = [[0, -1, 0], [0, 0, -1], [1, 0, 0]] }
[[lidar]]
name = "rear"
camera_from_lidar = { translation = [0.0, 0.0, -2.0], quaternion = [0.5, 0.5, -0.5, 0.5] }

[[frame]]
timestamp = 0.0
images = ["img/0.png"]
clouds = ["front/0.pcd", "rear/0.ply"]
world_from_camera = { translation = [1.0, 2.0, 3.0], quaternion = [1, 0, 0, 0] }
"#;

fn write_dataset(dir: &Path, manifest: &str) -> std::path::PathBuf {
    for sub in ["img", "front", "rear"] {
        std::fs::create_dir_all(dir.join(sub)).unwrap();
    }
    image::RgbImage::from_pixel(80, 60, image::Rgb([90, 90, 90]))
        .save(dir.join("img/0.png"))
        .unwrap();
    std::fs::write(
        dir.join("front/0.pcd"),
        "VERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n10 0 0 1\n",
    )
    .unwrap();
    std::fs::write(
        dir.join("rear/0.ply"),
        "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n6 0 0\n",
    )
    .unwrap();
    let path = dir.join("manifest.toml");
    std::fs::write(&path, manifest).unwrap();
    path
}

#[test]
fn fisheye_two_lidars_load_and_merge() {
    let dir = tempfile::tempdir().unwrap();
    let path = write_dataset(dir.path(), MANIFEST);
    let seq = Sequence::manifest(&path, 0).unwrap();
    assert_eq!((seq.len(), seq.lidars.len()), (1, 2));
    assert!(seq.frames[0].world_from_camera.is_some());
    // Both mounts map LiDAR x (forward) onto camera z; the rear one sits 2 m further back, so
    // its point at 6 m is 4 m deep and wins the principal-point pixel over the front's 10 m.
    let out = dir.path().join("d.png");
    let o = commonrep(&[
        "project",
        "--manifest",
        path.to_str().unwrap(),
        "--size",
        "80x60",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_ok(&o);
    assert!(stdout(&o).contains("fisheye"), "{}", stdout(&o));
    assert!(
        stdout(&o).contains("in 2 scan(s); filled pixels: 1 of 4800"),
        "{}",
        stdout(&o)
    );
    let d = commonrep_data::image_io::load_depth_png16(&out).unwrap();
    assert_eq!(d.get(40, 30), 4.0);
    let o = commonrep(&[
        "project",
        "--manifest",
        path.to_str().unwrap(),
        "--undistort",
        "--size",
        "80x60",
        "--out",
        out.to_str().unwrap(),
        "--overlay",
        dir.path().join("o.png").to_str().unwrap(),
    ]);
    assert_ok(&o);
    assert!(stdout(&o).contains("pinhole"), "{}", stdout(&o));
    let o = commonrep(&["info", "--manifest", path.to_str().unwrap()]);
    assert_ok(&o);
    assert!(
        stdout(&o).contains("lidar rear") && stdout(&o).contains("poses: 1 of 1"),
        "{}",
        stdout(&o)
    );
}

#[test]
fn manifest_errors_name_file_and_key() {
    let dir = tempfile::tempdir().unwrap();
    let path = write_dataset(
        dir.path(),
        &MANIFEST.replace("timestamp = 0.0", "timestamp = 0.0\nexposure = 3"),
    );
    let o = commonrep(&["info", "--manifest", path.to_str().unwrap()]);
    assert_fails_with(&o, &["manifest.toml", "exposure"]);
    let path = write_dataset(dir.path(), &MANIFEST.replace("rear/0.ply", "rear/1.ply"));
    let o = commonrep(&["info", "--manifest", path.to_str().unwrap()]);
    assert_fails_with(&o, &["manifest.toml", "frame 0: missing file", "1.ply"]);
    let path = write_dataset(
        dir.path(),
        &MANIFEST.replace("distortion = [0.0, 0.0, 0.0, 0.0]", ""),
    );
    let o = commonrep(&["info", "--manifest", path.to_str().unwrap()]);
    assert_fails_with(&o, &["manifest.toml", "fisheye camera needs `distortion"]);
    let path = write_dataset(
        dir.path(),
        &MANIFEST.replace(
            "quaternion = [0.5, 0.5, -0.5, 0.5]",
            "quaternion = [2, 0, 0, 0]",
        ),
    );
    let o = commonrep(&["info", "--manifest", path.to_str().unwrap()]);
    assert_fails_with(&o, &["manifest.toml", "lidar 1", "norm"]);
}
