#![no_main]
//! KITTI odometry pose files (`poses/NN.txt`, and a drive's `poses.txt`).
use libfuzzer_sys::fuzz_target;
use std::path::Path;

mod common;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(poses) = commonrep_data::calib::parse_poses(Path::new("poses/00.txt"), text) {
        for p in &poses {
            common::assert_finite("pose", p);
        }
    }
});
