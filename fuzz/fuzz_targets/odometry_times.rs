#![no_main]
//! KITTI odometry `times.txt` and KITTI raw `timestamps.txt`.
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let _ = commonrep_data::dataset::parse_times(Path::new("times.txt"), text);
    let _ = commonrep_data::dataset::parse_kitti_timestamps(Path::new("timestamps.txt"), text);
});
