#![no_main]
//! KITTI raw `calib_velo_to_cam.txt` (with a valid `calib_cam_to_cam.txt`) and camera_from_lidar.
use commonrep_data::calib::{KeyValueFile, KittiRawCalibration};
use libfuzzer_sys::fuzz_target;
use std::path::Path;

mod common;

const CAM_TO_CAM: &str = include_str!("../seeds/calib_cam_to_cam/valid.txt");

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(v2c) = KeyValueFile::parse(Path::new("calib_velo_to_cam.txt"), text) else {
        return;
    };
    let c2c = KeyValueFile::parse(Path::new("calib_cam_to_cam.txt"), CAM_TO_CAM).unwrap();
    let Ok(calib) = KittiRawCalibration::from_files(&c2c, &v2c) else {
        return;
    };
    for c in 0..4 {
        if let Ok(t) = calib.camera_from_lidar(c) {
            common::assert_finite("camera_from_lidar", &t);
        }
    }
});
