//! The real KITTI raw sample in `../shared/data` (skipped, and saying so, when absent).

use nalgebra::{Matrix3, Matrix3x4, Matrix4, Point3, Vector3};

use commonrep_data::calib::KittiRawCalibration;
use commonrep_data::{project_scans, DepthRange, PointCloud, Sequence};

use crate::helpers::*;

/// Independent parse: the numbers after `key:` on its line.
fn numbers(text: &str, key: &str) -> Vec<f64> {
    let line = text
        .lines()
        .find(|l| l.starts_with(&format!("{key}:")))
        .unwrap();
    line[key.len() + 1..]
        .split_whitespace()
        .map(|v| v.parse().unwrap())
        .collect()
}

#[test]
fn calibration_reads_back_exactly() {
    let Some(dir) = kitti_sample() else { return };
    let calib = KittiRawCalibration::load(&dir).unwrap();
    let c2c = std::fs::read_to_string(dir.join("calib_cam_to_cam.txt")).unwrap();
    let v2c = std::fs::read_to_string(dir.join("calib_velo_to_cam.txt")).unwrap();
    for c in 0..4 {
        assert_eq!(
            calib.p_rect[c],
            Matrix3x4::from_row_slice(&numbers(&c2c, &format!("P_rect_0{c}")))
        );
        assert_eq!(calib.s_rect[c], (1242, 375));
    }
    assert_eq!(
        calib.r_rect_00,
        Matrix3::from_row_slice(&numbers(&c2c, "R_rect_00"))
    );
    assert_eq!(calib.velo_r, Matrix3::from_row_slice(&numbers(&v2c, "R")));
    assert_eq!(calib.velo_t, Vector3::from_row_slice(&numbers(&v2c, "T")));
    let k = calib.camera(2).unwrap();
    assert_eq!(
        (k.fx, k.fy, k.cx, k.cy),
        (7.215377e+02, 7.215377e+02, 6.095593e+02, 1.728540e+02)
    );
}

/// `P' * R_rect_00 * [R|T]` as plain 4x4 matrices straight from the file, with the fit-to-size
/// folded into P' by hand: the KITTI devkit's formula, independent of the crate's code path.
fn devkit_matrix(dir: &std::path::Path, w: u32, h: u32) -> Matrix3x4<f64> {
    let c2c = std::fs::read_to_string(dir.join("calib_cam_to_cam.txt")).unwrap();
    let v2c = std::fs::read_to_string(dir.join("calib_velo_to_cam.txt")).unwrap();
    let p = Matrix3x4::from_row_slice(&numbers(&c2c, "P_rect_02"));
    let mut rect = Matrix4::identity();
    rect.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&Matrix3::from_row_slice(&numbers(&c2c, "R_rect_00")));
    let mut tr = Matrix4::identity();
    tr.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&Matrix3::from_row_slice(&numbers(&v2c, "R")));
    tr.fixed_view_mut::<3, 1>(0, 3)
        .copy_from(&Vector3::from_row_slice(&numbers(&v2c, "T")));
    let s = (w as f64 / 1242.0).max(h as f64 / 375.0);
    let (ox, oy) = ((s * 1242.0 - w as f64) / 2.0, (s * 375.0 - h as f64) / 2.0);
    let fit = Matrix3::new(
        s,
        0.0,
        0.5 * s - 0.5 - ox,
        0.0,
        s,
        0.5 * s - 0.5 - oy,
        0.0,
        0.0,
        1.0,
    );
    fit * p * rect * tr
}

#[test]
fn projection_agrees_with_the_devkit_formula() {
    let Some(drive) = kitti_sample_drive() else {
        return;
    };
    let (w, h) = (496u32, 144u32);
    let seq = Sequence::kitti_raw(&drive, 2).unwrap();
    assert_eq!(seq.len(), 40);
    let (camera, _) = seq.camera.fit_to_size(w, h).unwrap();
    let cloud = PointCloud::load(&seq.frames[0].clouds[0]).unwrap();
    assert!(
        (100_000..130_000).contains(&cloud.len()),
        "{} points",
        cloud.len()
    );
    let range = DepthRange::default();
    let proj = project_scans(&camera, &seq.scans(std::slice::from_ref(&cloud)), &range).unwrap();

    let m = devkit_matrix(drive.parent().unwrap(), w, h);
    let mut reference = vec![f64::INFINITY; (w * h) as usize];
    let mut max_uv_error = 0f64;
    for p in &cloud.points {
        let x = m * nalgebra::Vector4::new(p[0] as f64, p[1] as f64, p[2] as f64, 1.0);
        let z = x.z; // P_rect_02's third row makes this camera 2's z.
        if !(1.0..=80.0).contains(&z) {
            continue;
        }
        let (u, v) = (x.x / z, x.y / z);
        // The crate's continuous projection of the same point, in f64.
        let c =
            seq.lidars[0].camera_from_lidar * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
        let uv = camera.project(&c).unwrap();
        max_uv_error = max_uv_error.max((uv.x - u).abs()).max((uv.y - v).abs());
        let (ur, vr) = (u.round(), v.round());
        if ur < 0.0 || vr < 0.0 || ur >= w as f64 || vr >= h as f64 {
            continue;
        }
        let i = (vr as u32 * w + ur as u32) as usize;
        reference[i] = reference[i].min(z);
    }
    assert!(
        max_uv_error < 1e-3,
        "continuous projection differs by {max_uv_error} px"
    );
    let mut filled = 0;
    let mut disagree = 0;
    for (i, r) in reference.iter().enumerate() {
        let d = proj.depth.data[i] as f64;
        if r.is_finite() {
            filled += 1;
        }
        let same = if r.is_finite() {
            (d - r).abs() < 1e-3
        } else {
            d == 0.0
        };
        if !same {
            disagree += 1;
        }
    }
    assert_eq!(filled, proj.stats.filled);
    // f32 arithmetic and a rotation snapped to exact orthonormality may flip a point lying within
    // ~1e-4 px of a pixel boundary; anything beyond a handful of pixels is a real difference.
    assert!(
        disagree * 1000 <= filled,
        "{disagree} of {filled} pixels disagree"
    );
    assert!(filled > 5000, "only {filled} pixels filled");
}

#[test]
fn cli_info_and_project_with_overlay() {
    let Some(drive) = kitti_sample_drive() else {
        return;
    };
    let o = commonrep(&["info", "--kitti-raw", drive.to_str().unwrap()]);
    assert_ok(&o);
    let out = stdout(&o);
    assert!(out.contains("frames: 40"), "{out}");
    assert!(out.contains("1242x375 pinhole, fx 721.5377"), "{out}");
    assert!(out.contains("points in frame 0:"), "{out}");

    let dir = tempfile::tempdir().unwrap();
    let depth = dir.path().join("depth.png");
    let overlay = dir.path().join("overlay.png");
    let o = commonrep(&[
        "project",
        "--kitti-raw",
        drive.to_str().unwrap(),
        "--frame",
        "3",
        "--size",
        "496x144",
        "--out",
        depth.to_str().unwrap(),
        "--overlay",
        overlay.to_str().unwrap(),
    ]);
    assert_ok(&o);
    assert!(
        stdout(&o).contains("intrinsics at 496x144"),
        "{}",
        stdout(&o)
    );
    let d = commonrep_data::image_io::load_depth_png16(&depth).unwrap();
    assert_eq!((d.width, d.height), (496, 144));
    let ov = image::open(&overlay).unwrap().to_rgb8();
    assert_eq!(ov.dimensions(), (496, 144));
    // Filled pixels are drawn in colour over a dimmed image: the overlay is not the plain image.
    let coloured = ov
        .pixels()
        .filter(|p| p.0.iter().max().unwrap() - p.0.iter().min().unwrap() > 100)
        .count();
    assert!(coloured > 1000, "{coloured} coloured overlay pixels");
}
