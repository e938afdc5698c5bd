#![no_main]
//! 16-bit depth PNGs (`load_depth_png16`).
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let _ = commonrep_data::image_io::decode_depth_png16(Path::new("depth.png"), data);
});
