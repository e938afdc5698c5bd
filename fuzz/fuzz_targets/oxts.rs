#![no_main]
//! KITTI raw OXTS records: a one-record file, and every line as a record of a track whose poses
//! are derived as the devkit does.
use commonrep_data::oxts::{world_from_imu, OxtsRecord};
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let path = Path::new("oxts/data/0000000000.txt");
    if let Ok(r) = OxtsRecord::parse_file(path, text) {
        let _ = (r.rotation(), r.speed());
    }
    let records: Vec<OxtsRecord> = text
        .lines()
        .enumerate()
        .filter_map(|(i, l)| OxtsRecord::parse(path, i + 1, l).ok())
        .collect();
    let _ = world_from_imu(&records);
});
