//! Every command with its defaults (only the required arguments) on what `make demo` writes: a
//! synthetic street from `synth` and a run of `configs/quickstart.toml` (shortened to a few
//! steps, caches in a temporary folder). One test per command, over one shared fixture.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use crate::helpers::{assert_ok, commonrep, files_in, read_json, report_cli, stdout, train_cli};

struct Demo {
    _dir: tempfile::TempDir,
    root: PathBuf,
    drive: PathBuf,
    run: PathBuf,
}

const QUICKSTART: &str = "configs/quickstart.toml";

fn demo() -> &'static Demo {
    static DEMO: OnceLock<Demo> = OnceLock::new();
    DEMO.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().to_path_buf();
        let synth = root.join("synth");
        assert_ok(&commonrep(&["synth", "--out", synth.to_str().unwrap()]));
        let run = root.join("run");
        let cache = format!("data.source.cache_dir=\"{}\"", root.join("cache").display());
        let prepared = format!(
            "data.prepared_cache=\"{}\"",
            root.join("prepared").display()
        );
        assert_ok(&train_cli(
            Path::new(QUICKSTART),
            &run,
            &[
                "--set",
                "training.steps=2",
                "--set",
                &cache,
                "--set",
                &prepared,
            ],
        ));
        Demo {
            drive: synth.join("synth_drive_0000"),
            _dir: dir,
            root,
            run,
        }
    })
}

fn fresh(name: &str) -> PathBuf {
    let path = demo().root.join(name);
    assert!(!path.exists(), "{name} used twice");
    path
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn synth_with_its_defaults_writes_40_frames() {
    let drive = demo().drive.join("velodyne_points/data");
    assert_eq!(files_in(&drive).len(), 40);
}

#[test]
fn info_with_its_defaults() {
    let o = commonrep(&["info", "--kitti-raw", s(&demo().drive)]);
    assert_ok(&o);
    assert!(stdout(&o).contains("frames: 40"), "{}", stdout(&o));
}

#[test]
fn project_with_its_defaults() {
    let out = fresh("depth.png");
    assert_ok(&commonrep(&[
        "project",
        "--kitti-raw",
        s(&demo().drive),
        "--out",
        s(&out),
    ]));
    assert_eq!(image::image_dimensions(&out).unwrap(), (496, 144));
}

#[test]
fn train_with_its_defaults_saved_a_run() {
    for f in ["config.toml", "metrics.csv", "loss.png", "train.log"] {
        assert!(demo().run.join(f).is_file(), "{f} missing");
    }
    assert!(demo().run.join("checkpoint/model.bpk").is_file());
}

#[test]
fn infer_with_its_defaults() {
    let image = demo().drive.join("image_02/data/0000000010.png");
    let out = fresh("cr_image.png");
    assert_ok(&commonrep(&[
        "infer",
        "--run",
        s(&demo().run),
        "--image",
        s(&image),
        "--out",
        s(&out),
    ]));
    let out = fresh("cr_depth.png");
    assert_ok(&commonrep(&[
        "infer",
        "--run",
        s(&demo().run),
        "--kitti-raw",
        s(&demo().drive),
        "--out",
        s(&out),
    ]));
    assert_eq!(image::image_dimensions(&out).unwrap(), (160, 80));
}

#[test]
fn bench_with_its_defaults() {
    let o = commonrep(&["bench", "--config", QUICKSTART]);
    assert_ok(&o);
    let json: serde_json::Value = serde_json::from_str(stdout(&o).trim()).unwrap();
    assert!(json["train_pairs_per_s"].as_f64().unwrap() > 0.0, "{json}");
}

#[test]
fn eval_with_its_defaults() {
    // `--pairs` defaults to 100, "at most": the 16 validation frames give 15.
    let out = fresh("report");
    assert_ok(&report_cli("eval", &demo().run, &out, &[]));
    let json = read_json(&out.join("report.json"));
    assert_eq!(json["pairs"], 15);
    assert_eq!(json["pairs_asked"], 100);
    for f in [
        "report.md",
        "pairs.csv",
        "cr_panel_0.png",
        "matches_orb.png",
        "loss.png",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    // Panels are upscaled to at least 496 pixels per tile.
    for figure in ["cr_panel_0.png", "matches_orb.png", "matches_sift.png"] {
        let (width, _) = image::image_dimensions(out.join(figure)).unwrap();
        assert!(width >= 2 * 496, "{figure}: {width} px wide");
    }
}

#[test]
fn localize_with_its_defaults() {
    let out = fresh("localize");
    assert_ok(&report_cli("localize", &demo().run, &out, &[]));
    let json = read_json(&out.join("report.json"));
    assert!(json.to_string().contains("ground_truth_correspondences"));
    for f in [
        "report.md",
        "frames.csv",
        "errors.png",
        "localisation_panel.png",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}

#[test]
fn descriptors_with_its_defaults() {
    // On a copy of the demo run, so that the other commands' reports keep no learned column;
    // shortened to a few steps as the demo's training is.
    let run = fresh("descriptors_run");
    copy_dir(&demo().run, &run);
    let o = commonrep(&["descriptors", "--run", s(&run), "--steps", "2"]);
    assert_ok(&o);
    assert!(
        stdout(&o).contains("2 steps of 8 crops of 64x64 px"),
        "{}",
        stdout(&o)
    );
    assert_eq!(
        files_in(&run.join("descriptors")),
        ["descriptors.json", "head.bpk", "loss.csv"]
    );
}

#[test]
fn every_command_has_an_example_in_its_help() {
    for command in [
        "info",
        "project",
        "synth",
        "train",
        "infer",
        "bench",
        "eval",
        "localize",
        "descriptors",
    ] {
        let o = commonrep(&[command, "--help"]);
        assert_ok(&o);
        assert!(
            stdout(&o).contains(&format!("Example:\n  commonrep {command} ")),
            "{command}: {}",
            stdout(&o)
        );
    }
    let o = commonrep(&["--help"]);
    assert!(
        stdout(&o).contains("commonrep synth --out"),
        "{}",
        stdout(&o)
    );
}
