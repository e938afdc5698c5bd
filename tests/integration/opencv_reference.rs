//! The data crate against OpenCV 4.6 as the independent reference: pinhole and fisheye
//! projection, fisheye undistortion, grey conversion and Canny.

use image::GrayImage;
use nalgebra::{Point2, Point3};
use opencv::core::{Mat, Point2d, Point3d, Size, Vector};
use opencv::prelude::*;

use commonrep_data::preprocess::canny_u8;
use commonrep_data::raster::RemapTable;
use commonrep_data::{Fisheye, Pinhole};
use commonrep_eval::cv::{gray_to_mat, mat_to_gray};

use crate::helpers::*;

fn k_mat(k: &Pinhole) -> Mat {
    Mat::from_slice_2d(&[[k.fx, 0.0, k.cx], [0.0, k.fy, k.cy], [0.0, 0.0, 1.0]]).unwrap()
}

/// Points spread over a camera's field of view, 1-60 m deep.
fn test_points() -> Vec<Point3<f64>> {
    let mut v = Vec::new();
    for i in 0..25 {
        for j in 0..25 {
            let z = 1.0 + (i * 25 + j) as f64 * 0.095;
            v.push(Point3::new(
                (i as f64 - 12.0) * 0.08 * z,
                (j as f64 - 12.0) * 0.05 * z,
                z,
            ));
        }
    }
    v
}

fn to_cv(points: &[Point3<f64>]) -> Vector<Point3d> {
    points.iter().map(|p| Point3d::new(p.x, p.y, p.z)).collect()
}

#[test]
fn pinhole_matches_project_points_and_round_trips() {
    let k = Pinhole::new(721.5377, 718.2, 609.5593, 172.854, 1242, 375);
    let points = test_points();
    let zero = Mat::from_slice(&[0.0f64, 0.0, 0.0]).unwrap();
    let mut image_points = Vector::<Point2d>::new();
    opencv::calib3d::project_points_def(
        &to_cv(&points),
        &zero,
        &zero,
        &k_mat(&k),
        &Mat::default(),
        &mut image_points,
    )
    .unwrap();
    let mut worst = 0f64;
    for (p, cv) in points.iter().zip(image_points.iter()) {
        let uv = k.project(p).unwrap();
        worst = worst.max((uv.x - cv.x).abs()).max((uv.y - cv.y).abs());
        let back = k.unproject(&uv, p.z);
        assert!((back - p).norm() < 1e-9 * p.z.max(1.0));
    }
    assert!(
        worst < 1e-6,
        "pinhole differs from cv::projectPoints by {worst} px"
    );
}

fn test_fisheye() -> Fisheye {
    Fisheye {
        intrinsics: Pinhole::new(330.0, 328.0, 321.3, 239.1, 640, 480),
        k: [-0.013, 0.021, -0.0085, 0.0012],
    }
}

#[test]
fn fisheye_matches_fisheye_project_points_and_round_trips() {
    let f = test_fisheye();
    let points = test_points();
    let zero = Mat::from_slice(&[0.0f64, 0.0, 0.0]).unwrap();
    let d = Mat::from_slice(&f.k).unwrap();
    let mut image_points = Vector::<Point2d>::new();
    opencv::calib3d::fisheye_project_points_vec_def(
        &to_cv(&points),
        &mut image_points,
        &zero,
        &zero,
        &k_mat(&f.intrinsics),
        &d,
    )
    .unwrap();
    let mut worst = 0f64;
    for (p, cv) in points.iter().zip(image_points.iter()) {
        let uv = f.project(p).unwrap();
        worst = worst.max((uv.x - cv.x).abs()).max((uv.y - cv.y).abs());
        let back = f.unproject(&uv, p.z).unwrap();
        assert!((back - p).norm() < 1e-7 * p.z, "{p} -> {uv} -> {back}");
    }
    assert!(
        worst < 1e-6,
        "fisheye differs from cv::fisheye::projectPoints by {worst} px"
    );
}

#[test]
fn fisheye_undistortion_matches_undistort_image() {
    let f = test_fisheye();
    let (w, h) = (f.intrinsics.width, f.intrinsics.height);
    // Smooth content: OpenCV's remap interpolates in 1/32-pixel fixed point, which on sharp
    // edges alone would differ from an exact bilinear sample by more than a grey level.
    let src = GrayImage::from_fn(w, h, |x, y| {
        let (x, y) = (x as f64, y as f64);
        image::Luma([(127.5 + 100.0 * (x / 37.0).sin() * (y / 29.0).cos()).round() as u8])
    });
    // The virtual pinhole: a narrower view so the whole target lies inside the fisheye image.
    let target = Pinhole::new(250.0, 250.0, 319.5, 239.5, w, h);
    let table = RemapTable::fisheye_to_pinhole(&f, &target);
    let ours = table.apply_gray(&src).unwrap();
    let mut theirs = Mat::default();
    let d = Mat::from_slice(&f.k).unwrap();
    opencv::calib3d::fisheye_undistort_image(
        &gray_to_mat(&src).unwrap(),
        &mut theirs,
        &k_mat(&f.intrinsics),
        &d,
        &k_mat(&target),
        Size::new(w as i32, h as i32),
    )
    .unwrap();
    let theirs = mat_to_gray(&theirs).unwrap();
    // OpenCV samples in 1/32-pixel fixed point; where the bilinear footprint reaches the black
    // border, that quantisation alone moves a pixel by up to 255/64 grey levels. Compare the
    // pixels whose footprint lies inside the source image.
    let inside = |i: usize| {
        let [x, y] = table.coords[i];
        x >= 1.0 && y >= 1.0 && x <= (w - 2) as f32 && y <= (h - 2) as f32
    };
    let compared = (0..table.coords.len()).filter(|&i| inside(i)).count();
    assert!(
        compared * 10 > table.coords.len() * 9,
        "only {compared} pixels compared"
    );
    let mut worst = (0i32, 0u32, 0u32);
    let mut over = 0;
    for (i, (a, b)) in ours.as_raw().iter().zip(theirs.as_raw()).enumerate() {
        if !inside(i) {
            continue;
        }
        let d = (*a as i32 - *b as i32).abs();
        if d > 1 {
            over += 1;
        }
        if d > worst.0 {
            worst = (d, i as u32 % w, i as u32 / w);
        }
    }
    assert!(
        worst.0 <= 1,
        "undistorted images differ by {} grey levels at ({}, {}); {over} pixels by more than 1",
        worst.0,
        worst.1,
        worst.2
    );
    // And the geometry: a target pixel's ray lands where cv::fisheye::distortPoints puts it.
    let uv = Point2::new(100.0, 400.0);
    let ray = target.unproject(&uv, 1.0);
    let ours = f.project(&ray).unwrap();
    let normalised: Vector<Point2d> = [Point2d::new(ray.x, ray.y)].into_iter().collect();
    let mut distorted = Vector::<Point2d>::new();
    opencv::calib3d::fisheye_distort_points_def(
        &normalised,
        &mut distorted,
        &k_mat(&f.intrinsics),
        &d,
    )
    .unwrap();
    let cv = distorted.get(0).unwrap();
    assert!((ours.x - cv.x).abs() < 1e-6 && (ours.y - cv.y).abs() < 1e-6);
}

/// A real camera image when the sample is present, else a synthetic one with texture.
fn test_image() -> image::RgbImage {
    if let Some(drive) = kitti_sample_drive() {
        let seq = commonrep_data::Sequence::kitti_raw(&drive, 2).unwrap();
        return seq.load_image(5).unwrap();
    }
    image::RgbImage::from_fn(320, 120, |x, y| {
        let v = ((x / 9 + y / 7) % 3) as u8 * 70 + ((x * y) % 17) as u8;
        image::Rgb([v, v.wrapping_mul(3), 255 - v])
    })
}

#[test]
fn grey_and_canny_match_opencv() {
    let rgb = test_image();
    let grey = commonrep_data::image_io::rgb_to_gray(&rgb);
    let rgb_mat = Mat::new_rows_cols_with_data(
        rgb.height() as i32,
        (rgb.width() * 3) as i32,
        rgb.as_raw().as_slice(),
    )
    .unwrap();
    let rgb_mat = rgb_mat
        .reshape(3, rgb.height() as i32)
        .unwrap()
        .try_clone()
        .unwrap();
    let mut cv_grey = Mat::default();
    opencv::imgproc::cvt_color_def(&rgb_mat, &mut cv_grey, opencv::imgproc::COLOR_RGB2GRAY)
        .unwrap();
    let cv_grey = mat_to_gray(&cv_grey).unwrap();
    let differ: Vec<(u8, u8, [u8; 3])> = cv_grey
        .as_raw()
        .iter()
        .zip(grey.as_raw())
        .zip(rgb.pixels())
        .filter(|((a, b), _)| a != b)
        .map(|((a, b), p)| (*a, *b, p.0))
        .take(8)
        .collect();
    assert!(
        differ.is_empty(),
        "grey differs from cvtColor (opencv, ours, rgb): {differ:?}"
    );

    for (low, high) in [(50.0, 150.0), (20.0, 60.0), (100.0, 101.0)] {
        let ours = canny_u8(&grey, low, high);
        let mut theirs = Mat::default();
        opencv::imgproc::canny(
            &gray_to_mat(&grey).unwrap(),
            &mut theirs,
            low as f64,
            high as f64,
            3,
            false,
        )
        .unwrap();
        let theirs = mat_to_gray(&theirs).unwrap();
        let differ = ours
            .as_raw()
            .iter()
            .zip(theirs.as_raw())
            .filter(|(a, b)| a != b)
            .count();
        let edges = theirs.as_raw().iter().filter(|&&v| v > 0).count();
        assert!(
            edges > 100,
            "too few edges ({edges}) for a meaningful comparison"
        );
        assert_eq!(
            differ, 0,
            "Canny({low}, {high}) differs from OpenCV on {differ} pixels of {edges} edges"
        );
    }
}
