#![no_main]
//! KITTI odometry `calib.txt`: the four cameras and camera_from_lidar.
use commonrep_data::calib::{KeyValueFile, KittiOdometryCalibration};
use libfuzzer_sys::fuzz_target;
use std::path::Path;

mod common;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(file) = KeyValueFile::parse(Path::new("calib.txt"), text) else {
        return;
    };
    let Ok(calib) = KittiOdometryCalibration::from_file(&file) else {
        return;
    };
    for c in 0..5 {
        if let Ok(k) = calib.camera(c, 1241, 376) {
            common::assert_finite_pinhole("camera", &k);
        }
        if let Ok(t) = calib.camera_from_lidar(c) {
            common::assert_finite("camera_from_lidar", &t);
        }
    }
});
