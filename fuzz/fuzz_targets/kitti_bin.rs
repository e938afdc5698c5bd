#![no_main]
//! KITTI Velodyne `.bin` scans.
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let _ = commonrep_data::PointCloud::from_kitti_bin_bytes(Path::new("fuzz.bin"), data);
});
