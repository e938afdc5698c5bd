#![no_main]
//! The dataset manifest (TOML), cameras 0 and 1, in a folder where the files the seeds name
//! exist (so the frames' poses are read too).
use libfuzzer_sys::fuzz_target;
use std::path::PathBuf;
use std::sync::OnceLock;

mod common;

fn manifest_path() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        // One fixed folder, reused by every run (libFuzzer exits without cleaning up).
        let dir = std::env::temp_dir().join("commonrep-fuzz-manifest");
        for f in [
            "images/000000.png",
            "images/000001.png",
            "cam1/000000.png",
            "front/000000.pcd",
            "front/000001.pcd",
            "rear/000000.bin",
        ] {
            let p = dir.join(f);
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(&p, b"").unwrap();
        }
        dir.join("manifest.toml")
    })
}

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let path = manifest_path();
    for camera in 0..2 {
        let Ok(seq) = commonrep_data::dataset::manifest::parse(path, text, camera) else {
            continue;
        };
        common::assert_finite_pinhole("camera", seq.camera.intrinsics());
        for l in &seq.lidars {
            common::assert_finite("camera_from_lidar", &l.camera_from_lidar);
        }
        for p in seq
            .frames
            .iter()
            .filter_map(|f| f.world_from_camera.as_ref())
        {
            common::assert_finite("world_from_camera", p);
        }
    }
});
