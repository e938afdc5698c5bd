//! Shared helpers: running the binary, locating the shared KITTI sample, writing fixtures.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The largest absolute difference between two equally long outputs.
pub fn max_difference(a: &[f32], b: &[f32]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// The shared real KITTI sample, if this checkout sits next to `shared/`.
pub fn kitti_sample() -> Option<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = root.join("../shared/data/kitti-raw-2011_09_26");
    if dir.join("calib_cam_to_cam.txt").is_file() {
        Some(dir)
    } else {
        eprintln!(
            "SKIPPED: the shared KITTI sample ({}) is not present",
            dir.display()
        );
        None
    }
}

pub fn kitti_sample_drive() -> Option<PathBuf> {
    kitti_sample().map(|d| d.join("2011_09_26_drive_sample"))
}

/// Runs the `commonrep` binary.
pub fn commonrep(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_commonrep"))
        .args(args)
        .output()
        .expect("the commonrep binary runs")
}

pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Asserts the command succeeded, printing its output otherwise.
pub fn assert_ok(o: &Output) {
    assert!(
        o.status.success(),
        "failed:\nstdout:\n{}\nstderr:\n{}",
        stdout(o),
        stderr(o)
    );
}

/// Asserts a clean failure: non-zero exit (not a signal such as an allocation abort, not a
/// panic's 101), no panic, and every `needle` in the error message.
pub fn assert_fails_with(o: &Output, needles: &[&str]) {
    let err = stderr(o);
    assert!(
        !o.status.success(),
        "expected failure, got success:\n{}",
        stdout(o)
    );
    assert!(!err.contains("panicked"), "panicked:\n{err}");
    assert!(
        matches!(o.status.code(), Some(c) if c != 101),
        "expected a clean non-zero exit, got {} (101 is a panic, no code a signal):\n{err}",
        o.status
    );
    for n in needles {
        assert!(err.contains(n), "error message lacks `{n}`:\n{err}");
    }
}

/// Files in a folder (for "nothing was written" checks).
pub fn files_in(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .map(|rd| {
            rd.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

pub const FIXTURE_WIDTH: u32 = 64;
pub const FIXTURE_HEIGHT: u32 = 32;

/// A tiny KITTI raw drive: `<root>/calib_*.txt` and `<root>/drive/{image_02,velodyne_points}`,
/// with K = [50 0 31.5; 0 50 15.5; 0 0 1] for every camera, no rectification, the Velodyne at
/// the camera (axes swapped only), and `frames` frames of 3 points straight ahead.
pub fn write_kitti_fixture(root: &Path, frames: usize) -> PathBuf {
    let mut c2c = String::from("calib_time: 01-Jan-2020 00:00:00\ncorner_dist: 1.0\n");
    for c in 0..4 {
        c2c += &format!("S_rect_0{c}: {FIXTURE_WIDTH} {FIXTURE_HEIGHT}\n");
        c2c += &format!("P_rect_0{c}: 50 0 31.5 0 0 50 15.5 0 0 0 1 0\n");
    }
    c2c += "R_rect_00: 1 0 0 0 1 0 0 0 1\n";
    std::fs::write(root.join("calib_cam_to_cam.txt"), c2c).unwrap();
    std::fs::write(
        root.join("calib_velo_to_cam.txt"),
        "R: 0 -1 0 0 0 -1 1 0 0\nT: 0 0 0\n",
    )
    .unwrap();
    let drive = root.join("drive");
    let images = drive.join("image_02/data");
    let velo = drive.join("velodyne_points/data");
    std::fs::create_dir_all(&images).unwrap();
    std::fs::create_dir_all(&velo).unwrap();
    for f in 0..frames {
        let img = image::RgbImage::from_fn(FIXTURE_WIDTH, FIXTURE_HEIGHT, |x, y| {
            image::Rgb([(x * 4) as u8, (y * 8) as u8, 100])
        });
        img.save(images.join(format!("{f:010}.png"))).unwrap();
        write_bin(
            &velo.join(format!("{f:010}.bin")),
            &[
                [10.0, 0.0, 0.0, 0.5],
                [10.0, -1.0, 0.5, 0.5],
                [20.0, 2.0, 0.0, 0.1],
            ],
        );
    }
    drive
}

pub fn write_bin(path: &Path, points: &[[f32; 4]]) {
    let bytes: Vec<u8> = points
        .iter()
        .flat_map(|p| p.iter().flat_map(|v| v.to_le_bytes()))
        .collect();
    std::fs::write(path, bytes).unwrap();
}

/// A tiny KITTI odometry sequence `<root>/sequences/07` with `frames` frames and
/// `<root>/poses/07.txt` (camera 0 moving 1 m forward per frame). Camera 2 sits 0.06 m to the
/// left of camera 0 (`P2[0, 3] = fx * 0.06`), as in KITTI.
pub fn write_odometry_fixture(root: &Path, frames: usize) -> PathBuf {
    let seq = root.join("sequences/07");
    std::fs::create_dir_all(seq.join("image_2")).unwrap();
    std::fs::create_dir_all(seq.join("velodyne")).unwrap();
    std::fs::create_dir_all(root.join("poses")).unwrap();
    let mut calib = String::new();
    for c in 0..4 {
        let tx = if c == 2 { 50.0 * 0.06 } else { 0.0 };
        calib += &format!("P{c}: 50 0 31.5 {tx} 0 50 15.5 0 0 0 1 0\n");
    }
    calib += "Tr: 0 -1 0 0 0 0 -1 0 1 0 0 0\n";
    std::fs::write(seq.join("calib.txt"), calib).unwrap();
    let mut times = String::new();
    let mut poses = String::new();
    for f in 0..frames {
        image::RgbImage::from_pixel(FIXTURE_WIDTH, FIXTURE_HEIGHT, image::Rgb([80, 90, 100]))
            .save(seq.join(format!("image_2/{f:06}.png")))
            .unwrap();
        write_bin(
            &seq.join(format!("velodyne/{f:06}.bin")),
            &[[10.0, 0.0, 0.0, 0.5]],
        );
        times += &format!("{:.6e}\n", f as f64 * 0.1);
        poses += &format!("1 0 0 0 0 1 0 0 0 0 1 {}\n", f as f64);
    }
    std::fs::write(seq.join("times.txt"), times).unwrap();
    std::fs::write(root.join("poses/07.txt"), poses).unwrap();
    seq
}

/// A tiny Double Siamese config over 24 synthetic frames at 64x32, data cached in `dir`.
pub fn tiny_config(dir: &Path, architecture: &str, steps: usize) -> PathBuf {
    let text = format!(
        r#"
[data]
width = 64
height = 32
train_frames = "0..18"
validation_frames = "18..24"
prepared_cache = "{prepared}"
[data.source]
kind = "synthetic"
frames = 24
seed = 1
image_size = "128x48"
cache_dir = "{cache}"
[data.sampler]
p_similar = 0.5
similar_window = [1, 3]
dissimilar_gap = 8
validation_dissimilar_gap = 3
chebyshev_downsample = 8
[model]
architecture = "{architecture}"
channels = [4, 8]
[loss]
norm = "l1_mean"
[optimizer]
learning_rate = 0.01
[training]
batch_size = 4
steps = {steps}
validation_interval = 5
validation_batches = 2
checkpoint_interval = 4
seed = 7
output_dir = "{out}"
"#,
        cache = dir.join("cache").display(),
        prepared = dir.join("cache").join("prepared").display(),
        out = dir.join("run").display()
    );
    let path = dir.join(format!("{architecture}.toml"));
    std::fs::write(&path, text).unwrap();
    path
}

pub fn train_cli(config: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    let mut args = vec![
        "train",
        "--config",
        config.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    commonrep(&args)
}

/// A run of the tiny config trained for `steps` steps into `dir/run`.
pub fn tiny_run(dir: &Path, architecture: &str, steps: usize) -> PathBuf {
    let config = tiny_config(dir, architecture, steps);
    let run = dir.join("run");
    assert_ok(&train_cli(&config, &run, &[]));
    run
}

/// Two runs of the tiny Common Edges config, `dir/a` with its seed and `dir/b` with `seed`:
/// independently trained networks whose inputs are prepared alike (an ensemble).
pub fn two_tiny_runs(dir: &Path, seed: u64) -> (PathBuf, PathBuf) {
    let config = tiny_config(dir, "common_edges", 2);
    let (first, second) = (dir.join("a"), dir.join("b"));
    assert_ok(&train_cli(&config, &first, &[]));
    let seed = format!("training.seed={seed}");
    assert_ok(&train_cli(&config, &second, &["--set", &seed]));
    (first, second)
}

pub fn read_json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// `commonrep <command> --run RUN --out OUT <extra>` (eval and localize).
pub fn report_cli(command: &str, run: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        command,
        "--run",
        run.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    commonrep(&args)
}
