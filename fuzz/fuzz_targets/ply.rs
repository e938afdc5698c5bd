#![no_main]
//! PLY point clouds: ascii, binary little and big endian.
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let _ = commonrep_data::PointCloud::from_ply_bytes(Path::new("fuzz.ply"), data);
});
