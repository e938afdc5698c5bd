#![no_main]
//! Camera images (`load_rgb`, which `load_gray` and every dataset use).
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    if let Ok(rgb) = commonrep_data::image_io::decode_rgb(Path::new("image.png"), data) {
        let _ = commonrep_data::image_io::rgb_to_gray(&rgb);
    }
});
