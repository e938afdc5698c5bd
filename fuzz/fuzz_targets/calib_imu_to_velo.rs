#![no_main]
//! KITTI raw `calib_imu_to_velo.txt`.
use commonrep_data::calib::KeyValueFile;
use libfuzzer_sys::fuzz_target;
use std::path::Path;

mod common;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(file) = KeyValueFile::parse(Path::new("calib_imu_to_velo.txt"), text) else {
        return;
    };
    if let Ok(t) = commonrep_data::oxts::velo_from_imu(&file) {
        common::assert_finite("velo_from_imu", &t);
    }
});
