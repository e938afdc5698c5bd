#![no_main]
//! KITTI raw `calib_cam_to_cam.txt` (with a valid `calib_velo_to_cam.txt`), and everything the
//! loader derives from it: the four rectified cameras, camera_from_lidar, a fit to a network size.
use commonrep_data::calib::{KeyValueFile, KittiRawCalibration};
use commonrep_data::Camera;
use libfuzzer_sys::fuzz_target;
use std::path::Path;

mod common;

const VELO_TO_CAM: &str = "R: 1 0 0 0 1 0 0 0 1\nT: 0 0 0\n";

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(c2c) = KeyValueFile::parse(Path::new("calib_cam_to_cam.txt"), text) else {
        return;
    };
    let v2c = KeyValueFile::parse(Path::new("calib_velo_to_cam.txt"), VELO_TO_CAM).unwrap();
    let Ok(calib) = KittiRawCalibration::from_files(&c2c, &v2c) else {
        return;
    };
    for c in 0..5 {
        if let Ok(k) = calib.camera(c) {
            common::assert_finite_pinhole("camera", &k);
            let _ = k.project(&nalgebra::Point3::new(1.0, -2.0, 10.0));
            let _ = Camera::Pinhole(k).fit_to_size(496, 144);
        }
        if let Ok(t) = calib.camera_from_lidar(c) {
            common::assert_finite("camera_from_lidar", &t);
        }
    }
});
