#![no_main]
//! PCD point clouds: ascii, binary and binary_compressed (LZF).
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let _ = commonrep_data::PointCloud::from_pcd_bytes(Path::new("fuzz.pcd"), data);
});
