//! Training end to end on a tiny synthetic set: configs, loss reduction, metrics, checkpoints,
//! resume after a kill, architecture mismatch, inference, bench, backend parity.

use std::path::Path;

use commonrep_train::checkpoint::{self, MODEL_FILE};
use commonrep_train::inference::Run;
use commonrep_train::{Backend, TrainConfig};

use crate::helpers::*;

fn metrics(run: &Path) -> Vec<Vec<String>> {
    std::fs::read_to_string(run.join("metrics.csv"))
        .unwrap()
        .lines()
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect()
}

#[test]
fn config_errors_name_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let path = tiny_config(dir.path(), "double_siamese", 3);
    let text = std::fs::read_to_string(&path).unwrap();
    let bad = dir.path().join("bad.toml");
    std::fs::write(
        &bad,
        text.replace("norm = \"l1_mean\"", "norm = \"l1_mean\"\nsmoothing = 2"),
    )
    .unwrap();
    let e = TrainConfig::load(&bad, &[]).unwrap_err().to_string();
    assert!(e.contains("bad.toml") && e.contains("smoothing"), "{e}");
    let e = TrainConfig::load(&path, &["model.channels=[4, 0]".into()])
        .unwrap_err()
        .to_string();
    assert!(e.contains("model.channels"), "{e}");
    let e = TrainConfig::load(&path, &["data.width=62".into()])
        .unwrap_err()
        .to_string();
    assert!(e.contains("data.width") && e.contains("multiple"), "{e}");
    let e = TrainConfig::load(&path, &["model.architecture=\"gan\"".into()])
        .unwrap_err()
        .to_string();
    assert!(e.contains("model.architecture"), "{e}");
    // Typed values: the key, the bad value, and for a closed set the choices.
    for (set, needles) in [
        (
            "data.train_frames=\"9..3\"",
            &["data.train_frames", "9..3", "empty"][..],
        ),
        (
            "data.source.image_size=\"128by48\"",
            // A tagged source is read whole, so the path stops at its table.
            &["data.source", "image size", "128by48"][..],
        ),
        (
            "optimizer.schedule=\"step\"",
            &["optimizer.schedule", "constant", "cosine"][..],
        ),
        (
            "model.convolutions_per_level=0",
            &["model.convolutions_per_level", "1 to 4"][..],
        ),
        ("model.kernel_sise=5", &["model", "kernel_sise"][..]),
        (
            "model.image_cr=\"gated\"",
            &["model.image_cr", "gated", "network", "canny_gated"][..],
        ),
        (
            "model.depth_cr=\"edges\"",
            &["model.depth_cr", "edges", "network", "depth_edges"][..],
        ),
    ] {
        let e = TrainConfig::load(&path, &[set.into()])
            .unwrap_err()
            .to_string();
        for needle in needles {
            assert!(e.contains(needle), "{set}: {e}");
        }
    }
    let c = TrainConfig::load(
        &path,
        &[
            "training.steps=11".into(),
            "optimizer.schedule=cosine".into(),
        ],
    )
    .unwrap();
    assert_eq!(
        (c.training.steps, c.optimizer.schedule),
        (11, commonrep_train::config::Schedule::Cosine)
    );
    let o = commonrep(&["train", "--config", bad.to_str().unwrap()]);
    assert_fails_with(&o, &["bad.toml", "smoothing"]);
}

#[test]
fn training_reduces_the_loss_and_logs_validation() {
    let dir = tempfile::tempdir().unwrap();
    let config = tiny_config(dir.path(), "double_siamese", 30);
    let run = dir.path().join("run");
    let o = train_cli(&config, &run, &[]);
    assert_ok(&o);
    let rows = metrics(&run);
    assert_eq!(rows[0].join(","), "step,epoch,learning_rate,loss,cross_1,cross_2,image_pair,depth_pair,validation_loss,pairs_per_s");
    assert_eq!(rows.len(), 31);
    // The validation loss (fixed batches) of the initial weights against the trained ones.
    let cfg = TrainConfig::load(&run.join("config.toml"), &[]).unwrap();
    let data = commonrep_train::training::prepare_data(&cfg, false).unwrap();
    let device = Backend::Flex.device().autodiff();
    device.seed(cfg.training.seed);
    let initial = commonrep_train::Network::init(&cfg.model, &device);
    let before =
        commonrep_train::training::validate(&cfg, &initial, &data.validation, &device).unwrap();
    let trained = Run::open(&run, Backend::Flex).unwrap();
    let after = commonrep_train::training::validate(
        &cfg,
        &trained.network,
        &data.validation,
        &trained.device,
    )
    .unwrap();
    eprintln!("validation loss {before} -> {after}");
    assert!(
        after < 0.9 * before,
        "validation loss went from {before} to {after}"
    );
    let validations: Vec<f64> = rows[1..]
        .iter()
        .filter(|r| !r[8].is_empty())
        .map(|r| r[8].parse().unwrap())
        .collect();
    assert_eq!(validations.len(), 6, "validation every 5 steps");
    for f in [
        "config.toml",
        "train.log",
        "loss.png",
        "checkpoint/model.bpk",
        "checkpoint/optimizer.bpk",
        "checkpoint/state.toml",
    ] {
        assert!(run.join(f).is_file(), "{f} missing");
    }
    // A second run into the same folder without --resume is refused.
    let o = train_cli(&config, &run, &[]);
    assert_fails_with(&o, &["already holds a run"]);
}

#[test]
fn common_edges_trains_and_infers() {
    let dir = tempfile::tempdir().unwrap();
    let config = tiny_config(dir.path(), "common_edges", 4);
    let run = dir.path().join("run");
    assert_ok(&train_cli(&config, &run, &[]));
    assert_eq!(
        metrics(&run)[0][4..7].join(","),
        "cross,image_edge,depth_edge"
    );
    let drive = dir
        .path()
        .join("cache/synth-24f-seed1-128x48/synth_drive_0000");
    let out = dir.path().join("cr.png");
    let o = commonrep(&[
        "infer",
        "--run",
        run.to_str().unwrap(),
        "--image",
        drive.join("image_02/data/0000000003.png").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_ok(&o);
    assert_eq!(image::open(&out).unwrap().to_luma8().dimensions(), (64, 32));
    let o = commonrep(&[
        "infer",
        "--run",
        run.to_str().unwrap(),
        "--kitti-raw",
        drive.to_str().unwrap(),
        "--frame",
        "2",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_ok(&o);
    let o = commonrep(&[
        "infer",
        "--run",
        dir.path().to_str().unwrap(),
        "--image",
        "x.png",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_fails_with(&o, &["config.toml"]);
}

/// Trains `config` into `run` with the process aborted (as `kill -9` would) right after `step`
/// steps are logged; the run must fail.
fn train_killed_after(config: &Path, run: &Path, step: usize) {
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_commonrep"))
        .args(["train", "--config", config.to_str().unwrap()])
        .args(["--out", run.to_str().unwrap()])
        .env(commonrep_train::training::ABORT_ENV, step.to_string())
        .output()
        .unwrap();
    assert!(!o.status.success());
}

#[test]
fn resume_after_kill_equals_an_uninterrupted_run() {
    let dir = tempfile::tempdir().unwrap();
    let config = tiny_config(dir.path(), "double_siamese", 10);
    let straight = dir.path().join("straight");
    assert_ok(&train_cli(&config, &straight, &[]));
    // Killed (abort, no clean-up) after step 6: the checkpoint holds step 4, rows 5-6 are
    // logged but belong to work the resumed run redoes.
    let killed = dir.path().join("killed");
    train_killed_after(&config, &killed, 6);
    assert_eq!(
        checkpoint::read_state(&killed.join("checkpoint"))
            .unwrap()
            .step,
        4
    );
    let o = train_cli(&killed.join("config.toml"), &killed, &["--resume"]);
    assert_ok(&o);
    assert!(stdout(&o).contains("trained steps 4..10"), "{}", stdout(&o));
    // Same weights: the CRs of both runs agree bit for bit (the files differ only in parameter
    // ids, which are random per process).
    let (a, b) = (
        Run::open(&straight, Backend::Flex).unwrap(),
        Run::open(&killed, Backend::Flex).unwrap(),
    );
    let image = image::RgbImage::from_fn(64, 32, |x, y| {
        image::Rgb([(x * 4) as u8, (y * 8) as u8, 90])
    });
    assert_eq!(
        a.image_cr(&image).unwrap().data,
        b.image_cr(&image).unwrap().data,
        "image generators differ"
    );
    let depth =
        commonrep_data::ImageF32::from_vec(64, 32, (0..64 * 32).map(|i| (i % 50) as f32).collect())
            .unwrap();
    assert_eq!(
        a.depth_cr(&depth).unwrap().data,
        b.depth_cr(&depth).unwrap().data,
        "depth generators differ"
    );
    let (ma, mb) = (metrics(&straight), metrics(&killed));
    assert_eq!(ma.len(), mb.len());
    for (ra, rb) in ma.iter().zip(&mb).skip(1) {
        assert_eq!(ra[..9], rb[..9], "metrics rows differ"); // all but the throughput
    }
    // Resuming a finished run trains nothing, says so, and redraws the loss figure.
    std::fs::remove_file(killed.join("loss.png")).unwrap();
    let o = train_cli(&killed.join("config.toml"), &killed, &["--resume"]);
    assert_ok(&o);
    assert!(
        stdout(&o).contains("nothing to train: the run is complete at step 10"),
        "{}",
        stdout(&o)
    );
    assert!(killed.join("loss.png").is_file());
    assert_eq!(metrics(&killed).len(), mb.len());
}

#[test]
fn checkpoint_round_trip_and_architecture_mismatch() {
    let dir = tempfile::tempdir().unwrap();
    let config = tiny_config(dir.path(), "double_siamese", 4);
    let run = dir.path().join("run");
    assert_ok(&train_cli(&config, &run, &[]));
    let opened = Run::open(&run, Backend::Flex).unwrap();
    let bytes = opened.network.to_bytes().unwrap();
    assert!(
        bytes == std::fs::read(run.join("checkpoint").join(MODEL_FILE)).unwrap(),
        "weights changed on a load/save round trip"
    );
    // A config asking for another architecture refuses the checkpoint and says why.
    let text = std::fs::read_to_string(run.join("config.toml")).unwrap();
    std::fs::write(
        run.join("config.toml"),
        text.replace(
            "channels = [\n    4,\n    8,\n]",
            "channels = [\n    4,\n    16,\n]",
        ),
    )
    .unwrap();
    let e = Run::open(&run, Backend::Flex)
        .err()
        .expect("mismatch refused")
        .to_string();
    assert!(
        e.contains("state.toml") && e.contains("[4, 8]") && e.contains("[4, 16]"),
        "{e}"
    );
    let out = dir.path().join("cr.png");
    let o = commonrep(&[
        "infer",
        "--run",
        run.to_str().unwrap(),
        "--image",
        "nope.png",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_fails_with(&o, &["[4, 16]"]);
    assert!(!out.exists());
}

#[test]
fn bench_prints_one_json_line() {
    let dir = tempfile::tempdir().unwrap();
    let config = tiny_config(dir.path(), "double_siamese", 4);
    let o = commonrep(&[
        "bench",
        "--config",
        config.to_str().unwrap(),
        "--steps",
        "2",
    ]);
    assert_ok(&o);
    let line = stdout(&o);
    assert!(line.starts_with("{\"backend\": \"flex\", \"width\": 64, \"height\": 32, \"channels\": [4, 8], \"batch\": 4, \"train_pairs_per_s\": "), "{line}");
    assert!(line.contains("\"infer_ms_per_image\": "));
    assert!(line.contains("\"infer_batch\": 8, \"infer_batched_ms_per_image\": "));
}

#[test]
fn every_shipped_config_loads() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
    let mut loaded = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let config =
                TrainConfig::load(&path, &[]).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            assert!(config.training.steps > 0, "{}", path.display());
            loaded += 1;
        }
    }
    assert!(loaded >= 5, "{loaded} configs");
}

/// A config over two synthetic drives in KITTI raw layout: all of drive 0 and the first half of
/// drive 1 for training, the second half of drive 1 for validation.
fn two_drive_config(dir: &Path, prepared: &Path) -> std::path::PathBuf {
    let config = commonrep_data::synth::SynthConfig {
        frames: 24,
        width: 128,
        height: 48,
        drives: 2,
        seed: 3,
        ..Default::default()
    };
    let data = dir.join("synth");
    commonrep_data::synth::generate(&data, &config).unwrap();
    let drive = |k| data.join(commonrep_data::synth::drive_name(k));
    let text = format!(
        r#"
[data]
width = 64
height = 32
prepared_cache = "{prepared}"
[data.sampler]
p_similar = 0.5
similar_window = [1, 3]
dissimilar_gap = 8
validation_dissimilar_gap = 3
chebyshev_downsample = 8
[data.canny]
low = 50.0
high = 150.0
blur_sigma = 0.0
[[data.train]]
source = {{ kind = "kitti_raw", drive = "{d0}" }}
[[data.train]]
frames = "0..12"
source = {{ kind = "kitti_raw", drive = "{d1}" }}
[[data.validation]]
frames = "12.."
source = {{ kind = "kitti_raw", drive = "{d1}" }}
[model]
architecture = "double_siamese"
channels = [4, 8]
[loss]
norm = "l1_mean"
[optimizer]
learning_rate = 0.01
[training]
batch_size = 4
steps = 4
validation_interval = 2
validation_batches = 1
checkpoint_interval = 2
seed = 7
output_dir = "{out}"
"#,
        prepared = prepared.display(),
        d0 = drive(0).display(),
        d1 = drive(1).display(),
        out = dir.join("run").display()
    );
    let path = dir.join("two_drives.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn cache_files(dir: &Path) -> usize {
    std::fs::read_dir(dir)
        .map(|d| {
            d.filter(|e| {
                e.as_ref()
                    .is_ok_and(|e| e.path().extension().is_some_and(|x| x == "crpf"))
            })
            .count()
        })
        .unwrap_or(0)
}

#[test]
fn several_sources_train_through_the_prepared_frame_cache() {
    let dir = tempfile::tempdir().unwrap();
    let prepared = dir.path().join("prepared");
    let config = two_drive_config(dir.path(), &prepared);
    let cfg = TrainConfig::load(&config, &[]).unwrap();
    let train = cfg.data.train_splits();
    assert_eq!(train.len(), 2);
    assert_eq!(
        (train[0].frames.to_string(), train[1].frames.to_string()),
        ("0..".to_string(), "0..12".to_string())
    );
    // The saved config reads back equal (resume compares them).
    assert_eq!(
        TrainConfig::from_toml_str(&cfg.to_toml().unwrap(), &[]).unwrap(),
        cfg
    );

    let run = dir.path().join("run");
    let o = train_cli(&config, &run, &[]);
    assert_ok(&o);
    let log = std::fs::read_to_string(run.join("train.log")).unwrap();
    assert!(log.contains("36 train / 12 validation frames"), "{log}");
    assert!(
        stderr(&o).contains("preparing synth_drive_0001: 12/12 frames"),
        "{}",
        stderr(&o)
    );
    assert_eq!(cache_files(&prepared), 48);
    let data = commonrep_train::training::prepare_data(&cfg, false).unwrap();
    assert_eq!(data.train.lengths(), vec![24, 12]);
    // Frames read back from the cache equal a fresh in-memory preparation.
    let source = &train[1].source;
    let seq = commonrep_train::data::open_source(source).unwrap();
    let fresh =
        commonrep_train::data::prepare(&seq, &cfg.data, source, "0..12".parse().unwrap()).unwrap();
    let cached = data
        .train
        .load(commonrep_data::sampler::FrameId {
            sequence: 1,
            frame: 5,
        })
        .unwrap();
    assert_eq!(cached.image, fresh[5].image);
    assert_eq!(cached.depth, fresh[5].depth);
    assert_eq!(cached.edges, fresh[5].edges);
    let (a, b) = (
        cached.world_from_camera.unwrap(),
        fresh[5].world_from_camera.unwrap(),
    );
    assert!((a.to_homogeneous() - b.to_homogeneous()).abs().max() < 1e-12);

    // A second run reuses every cached frame; a changed setting prepares new ones.
    assert_ok(&train_cli(&config, &dir.path().join("run2"), &[]));
    assert_eq!(cache_files(&prepared), 48);
    assert_ok(&train_cli(
        &config,
        &dir.path().join("run3"),
        &["--set", "data.canny.low=40"],
    ));
    assert_eq!(cache_files(&prepared), 96);
    // Same seed and steps over the same frames, prepared or reused: the same losses.
    let losses =
        |run: &Path| -> Vec<String> { metrics(run)[1..].iter().map(|r| r[3].clone()).collect() };
    assert_eq!(losses(&run), losses(&dir.path().join("run2")));
}

#[test]
fn a_local_map_depth_input_comes_from_the_neighbouring_scans() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(tiny_config(dir.path(), "common_edges", 1)).unwrap();
    let with_map = |table: &str| {
        let cfg = TrainConfig::from_toml_str(&format!("{text}\n{table}"), &[]).unwrap();
        let source = cfg.data.source.clone().unwrap();
        let seq = commonrep_train::data::open_source(&source).unwrap();
        commonrep_train::data::prepare(&seq, &cfg.data, &source, "0..3".parse().unwrap()).unwrap()
    };
    let filled = |d: &commonrep_data::DepthMap| d.data.iter().filter(|&&z| z > 0.0).count();
    let own = with_map("");
    let merged = with_map("[data.local_map]\nradius = 1\n");
    let neighbours = with_map("[data.local_map]\nradius = 1\nown_scan = false\n");
    // The image is the frame's own in every case; the depth is not.
    assert_eq!(own[1].image, neighbours[1].image);
    assert_ne!(own[1].depth, neighbours[1].depth);
    // A map holding the own scan and its neighbours fills every pixel the own scan fills, and
    // more: the nearest point of more points.
    let (a, b) = (&own[1].metric_depth, &merged[1].metric_depth);
    assert!(a
        .data
        .iter()
        .zip(&b.data)
        .all(|(&x, &y)| x == 0.0 || y > 0.0));
    assert!(filled(b) > filled(a), "{} {}", filled(b), filled(a));
    assert!(filled(&neighbours[1].metric_depth) > 0);
}

#[test]
fn a_projected_target_depth_keeps_the_sparse_target_under_a_densified_input() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(tiny_config(dir.path(), "common_edges", 1)).unwrap();
    let prepared = |set: &[&str]| {
        let set: Vec<String> = set.iter().map(|s| s.to_string()).collect();
        let cfg = TrainConfig::from_toml_str(&text, &set).unwrap();
        let source = cfg.data.source.clone().unwrap();
        let seq = commonrep_train::data::open_source(&source).unwrap();
        commonrep_train::data::prepare(&seq, &cfg.data, &source, "0..2".parse().unwrap()).unwrap()
    };
    let common = "data.target.kind=common";
    let sparse = prepared(&[common]);
    let dense = prepared(&[common, "data.densify=true"]);
    let mixed = prepared(&[common, "data.densify=true", "data.target.depth=projected"]);
    // The network sees the densified depth; the target is the one the scans alone give.
    assert_ne!(dense[1].depth, sparse[1].depth);
    assert_eq!(mixed[1].depth, dense[1].depth);
    assert_ne!(dense[1].edges, sparse[1].edges);
    assert_eq!(mixed[1].edges, sparse[1].edges);
    // Without densification the projected scans are the input: nothing changes.
    let plain = prepared(&[common, "data.target.depth=projected"]);
    assert_eq!(plain[1].edges, sparse[1].edges);
    assert_eq!(plain[1].depth, sparse[1].depth);
    // A run's config keeps the choice.
    let cfg = TrainConfig::from_toml_str(
        &text,
        &[
            "data.densify=true".into(),
            "data.target.depth=projected".into(),
        ],
    )
    .unwrap();
    let again = TrainConfig::from_toml_str(&cfg.to_toml().unwrap(), &[]).unwrap();
    assert_eq!(again.data.target, cfg.data.target);
    let e = TrainConfig::from_toml_str(&text, &["data.target.depth=dense".into()])
        .unwrap_err()
        .to_string();
    assert!(e.contains("data.target.depth"), "{e}");
}

#[test]
fn source_lists_and_one_source_do_not_mix() {
    let dir = tempfile::tempdir().unwrap();
    let config = tiny_config(dir.path(), "double_siamese", 3);
    let text = std::fs::read_to_string(&config).unwrap();
    let both = text.replace(
        "[model]",
        "[[data.train]]\nsource = { kind = \"kitti_raw\", drive = \"x\" }\n[model]",
    );
    let e = TrainConfig::from_toml_str(&both, &[])
        .unwrap_err()
        .to_string();
    assert!(e.contains("either `source`"), "{e}");
    // An override of one key of an absent table takes the defaults for the rest.
    let set = [
        "data.target.kind=common".to_string(),
        "data.canny.low=30".to_string(),
    ];
    let c = TrainConfig::from_toml_str(&text, &set).unwrap();
    assert_eq!(
        (c.data.target.kind.key(), c.data.target.common_radius),
        ("common", 2)
    );
    assert_eq!((c.data.canny.low, c.data.canny.high), (30.0, 150.0));
    // The method options' bad values name their keys (augmentation is for Common Edges only).
    let edges_text = std::fs::read_to_string(tiny_config(dir.path(), "common_edges", 3)).unwrap();
    let cropped = format!("{edges_text}\n[data.augment]\ncrop = [32, 16]\n");
    for (config, set, key) in [
        (&text, "data.target.kind=edgy", "data.target.kind"),
        (&text, "loss.edge_loss=hinge", "loss.edge_loss"),
        (&text, "loss.cross_weight=-1", "loss.cross_weight"),
        (
            &text,
            "data.augment.flip=true",
            "`common_edges` training only",
        ),
        (
            &edges_text,
            "data.augment.crop=[30, 16]",
            "data.augment.crop",
        ),
        (
            &edges_text,
            "data.augment.crop=[128, 16]",
            "data.augment.crop",
        ),
        (
            &edges_text,
            "data.augment.brightness=0.9",
            "data.augment.brightness",
        ),
        (
            &edges_text,
            "data.augment.zoom=[1.0, 1.5]",
            "needs data.augment.crop",
        ),
        (
            &cropped,
            "data.augment.zoom=[0.5, 1.5]",
            "data.augment.zoom",
        ),
        (
            &cropped,
            "data.augment.zoom=[2.0, 1.5]",
            "data.augment.zoom",
        ),
        (
            &cropped,
            "data.augment.zoom=[1.0, 9.0]",
            "data.augment.zoom",
        ),
        (&edges_text, "data.augment.gamma=1.5", "data.augment.gamma"),
        (&edges_text, "data.augment.noise=-0.1", "data.augment.noise"),
        (
            &edges_text,
            "data.augment.shadows=1.5",
            "data.augment.shadows",
        ),
        (
            &edges_text,
            "data.augment.shadows=-0.1",
            "data.augment.shadows",
        ),
        (
            &text,
            "data.augment.noise=0.01",
            "`common_edges` training only",
        ),
        (
            &text,
            "data.augment.shadows=0.5",
            "`common_edges` training only",
        ),
    ] {
        let e = TrainConfig::from_toml_str(config, &[set.to_string()])
            .unwrap_err()
            .to_string();
        assert!(e.contains(key), "{set}: {e}");
    }
    let augmented = TrainConfig::from_toml_str(
        &cropped,
        &[
            "data.augment.zoom=[1.0, 2.0]".to_string(),
            "data.augment.gamma=0.3".to_string(),
            "data.augment.noise=0.02".to_string(),
            "data.augment.shadows=0.5".to_string(),
        ],
    )
    .unwrap();
    assert_eq!(augmented.data.augment.zoom, Some([1.0, 2.0]));
    assert_eq!(augmented.data.augment.shadows, 0.5);
    let none = text.replace("validation_frames = \"18..24\"\n", "");
    let e = TrainConfig::from_toml_str(&none, &[])
        .unwrap_err()
        .to_string();
    assert!(e.contains("data.validation_frames"), "{e}");
}

#[test]
fn init_from_starts_from_another_runs_weights_and_rejects_another_network() {
    let dir = tempfile::tempdir().unwrap();
    let source = tiny_run(dir.path(), "common_edges", 3);
    let config = tiny_config(dir.path(), "common_edges", 3);
    let init = format!("training.init_from={}", toml_string(&source));
    // One step at a learning rate of 1e-12 moves no weight measurably: the fine-tuning run's
    // CRs equal the source run's.
    let tuned = dir.path().join("tuned");
    assert_ok(&train_cli(
        &config,
        &tuned,
        &[
            "--set",
            &init,
            "--set",
            "training.steps=1",
            "--set",
            "optimizer.learning_rate=1e-12",
        ],
    ));
    let (a, b) = (
        Run::open(&source, Backend::Flex).unwrap(),
        Run::open(&tuned, Backend::Flex).unwrap(),
    );
    let input = commonrep_data::ImageF32::from_vec(
        64,
        32,
        (0..64 * 32)
            .map(|i| ((i * 37) % 101) as f32 / 100.0)
            .collect(),
    )
    .unwrap();
    for image_side in [true, false] {
        let (x, y) = (
            a.generate(&input, image_side).unwrap(),
            b.generate(&input, image_side).unwrap(),
        );
        let diff = max_difference(&x.data, &y.data);
        assert!(diff < 1e-5, "outputs differ by {diff}");
    }
    // A fresh run differs from it (the check above can fail).
    let fresh = dir.path().join("fresh");
    assert_ok(&train_cli(
        &config,
        &fresh,
        &["--set", "training.steps=1", "--set", "training.seed=99"],
    ));
    let c = Run::open(&fresh, Backend::Flex).unwrap();
    assert_ne!(
        a.generate(&input, true).unwrap().data,
        c.generate(&input, true).unwrap().data
    );
    // Another network, or a folder without a checkpoint: errors naming what is wrong.
    let o = train_cli(
        &config,
        &dir.path().join("bad"),
        &["--set", &init, "--set", "model.channels=[4, 16]"],
    );
    assert_fails_with(&o, &["init_from", "channels [4, 8]", "[4, 16]"]);
    let o = train_cli(
        &config,
        &dir.path().join("bad2"),
        &[
            "--set",
            &format!("training.init_from={}", toml_string(dir.path())),
        ],
    );
    assert_fails_with(&o, &["init_from", "no complete checkpoint"]);
    // Found before any frame is prepared.
    assert!(!stderr(&o).contains("preparing"), "{}", stderr(&o));
}

fn toml_string(p: &Path) -> String {
    format!("\"{}\"", p.display())
}

#[test]
fn a_synthetic_source_of_several_drives_gives_one_sequence_per_drive() {
    let dir = tempfile::tempdir().unwrap();
    let config = tiny_config(dir.path(), "common_edges", 2);
    let text = std::fs::read_to_string(&config).unwrap().replace(
        "frames = 24\n",
        "frames = 24\ndrives = 2\nappearance = \"randomised\"\ncrop_scans = true\n",
    );
    let cfg = TrainConfig::from_toml_str(&text, &[]).unwrap();
    let data = commonrep_train::training::prepare_data(&cfg, false).unwrap();
    assert_eq!(data.train.lengths(), vec![18, 18]);
    assert_eq!(data.validation.lengths(), vec![6, 6]);
    // The data set's folder names everything that changes it.
    let folders: Vec<String> = std::fs::read_dir(dir.path().join("cache"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        folders.contains(&"synth-24f-seed1-128x48-2drives-randomised-cropped".to_string()),
        "{folders:?}"
    );
}

#[test]
fn overrides_enter_lists_of_sources_by_index() {
    let dir = tempfile::tempdir().unwrap();
    let prepared = dir.path().join("prepared");
    let text = std::fs::read_to_string(two_drive_config(dir.path(), &prepared)).unwrap();
    let set = |s: &str| TrainConfig::from_toml_str(&text, &[s.to_string()]);
    let c = set("data.train.1.frames=\"3..9\"").unwrap();
    assert_eq!(c.data.train_splits()[1].frames.to_string(), "3..9");
    assert_eq!(c.data.train_splits()[0].frames.to_string(), "0..");
    for (spec, needle) in [
        (
            "data.train.2.frames=\"0..\"",
            "`data.train` has 2 elements, element 2 asked",
        ),
        (
            "data.train.frames=\"0..\"",
            "`data.train` is a list; name an element by its index",
        ),
    ] {
        let e = set(spec).unwrap_err().to_string();
        assert!(e.contains(needle), "{spec}: {e}");
    }
}

#[test]
fn split_shares_weight_the_training_draws_and_bad_shares_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let prepared = dir.path().join("prepared");
    let text = std::fs::read_to_string(two_drive_config(dir.path(), &prepared)).unwrap();
    let set = |s: &[&str]| {
        let sets: Vec<String> = s.iter().map(|v| v.to_string()).collect();
        TrainConfig::from_toml_str(&text, &sets)
    };
    // The 12 frames of the second split take 80 % of the draws beside the first's 24.
    let cfg = set(&["data.train.1.share=0.8"]).unwrap();
    assert_eq!(cfg.data.train_splits()[1].share, Some(0.8));
    assert_eq!(
        TrainConfig::from_toml_str(&cfg.to_toml().unwrap(), &[]).unwrap(),
        cfg
    );
    let data = commonrep_train::training::prepare_data(&cfg, false).unwrap();
    let p = data.train.draw().sequence_probabilities();
    assert!(
        (p[0] - 0.2).abs() < 1e-12 && (p[1] - 0.8).abs() < 1e-12,
        "{p:?}"
    );
    // Without shares every frame is equally likely, as before shares existed.
    let plain = commonrep_train::training::prepare_data(&set(&[]).unwrap(), false).unwrap();
    let p = plain.train.draw().sequence_probabilities();
    assert!((p[0] - 24.0 / 36.0).abs() < 1e-12, "{p:?}");
    for (overrides, needle) in [
        (
            vec!["data.train.0.share=0.0"],
            "`data.train.0.share`: 0 is not in (0, 1]",
        ),
        (
            vec!["data.train.1.share=1.5"],
            "`data.train.1.share`: 1.5 is not in (0, 1]",
        ),
        (
            vec!["data.train.0.share=0.6", "data.train.1.share=0.7"],
            "shares sum to 1.300, more than 1",
        ),
        (
            vec!["data.validation.0.share=0.5"],
            "validation splits take none",
        ),
    ] {
        let e = set(&overrides).unwrap_err().to_string();
        assert!(e.contains(needle), "{overrides:?}: {e}");
    }
    // What only the frames can tell is refused once they are prepared, naming the problem.
    let all = set(&["data.train.0.share=0.5", "data.train.1.share=0.3"]).unwrap();
    let e = match commonrep_train::training::prepare_data(&all, false) {
        Ok(_) => panic!("shares of 0.8 in all were accepted"),
        Err(e) => e.to_string(),
    };
    assert!(e.contains("must sum to 1"), "{e}");
}

/// The shipped synthetic-pretrained KITTI weights (weights/README.md).
const SHIPPED_WEIGHTS: &str = "weights/synth_pretrain_kitti";

#[test]
fn the_shipped_weights_load_and_give_a_cr() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join(SHIPPED_WEIGHTS);
    let run = Run::open(&dir, Backend::Flex).unwrap();
    assert_eq!((run.config.data.width, run.config.data.height), (496, 144));
    assert_eq!(
        run.config.model.architecture,
        commonrep_train::config::Architecture::CommonEdges
    );
    // A vertical step in both inputs: the CRs are finite, in [0, 1], and not constant.
    let data = (0..144)
        .flat_map(|_| (0..496).map(|x| if x < 248 { 0.2 } else { 0.8 }))
        .collect();
    let input = commonrep_data::ImageF32::from_vec(496, 144, data).unwrap();
    for image_side in [true, false] {
        let cr = run.generate(&input, image_side).unwrap();
        assert!(cr
            .data
            .iter()
            .all(|v| v.is_finite() && (0.0..=1.0).contains(v)));
        let (lo, hi) = cr
            .data
            .iter()
            .fold((f32::MAX, f32::MIN), |(a, b), &v| (a.min(v), b.max(v)));
        assert!(hi - lo > 0.05, "a flat CR: {lo}..{hi}");
    }
}

#[test]
fn a_batch_of_inputs_gives_the_crs_of_one_input_at_a_time() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join(SHIPPED_WEIGHTS);
    let run = Run::open(&dir, Backend::Flex).unwrap();
    let input = |k: usize| {
        let data = (0..144 * 496)
            .map(|i| (((i * (7 + k)) % 97) as f32 / 96.0) * if i % 496 < 200 { 0.3 } else { 1.0 })
            .collect();
        commonrep_data::ImageF32::from_vec(496, 144, data).unwrap()
    };
    let inputs: Vec<_> = (0..3).map(input).collect();
    let batch_of: Vec<_> = inputs.iter().collect();
    for image_side in [true, false] {
        let batch = run.generate_batch(&batch_of, image_side).unwrap();
        assert_eq!(batch.len(), 3);
        for (one, input) in batch.iter().zip(&inputs) {
            let alone = run.generate(input, image_side).unwrap();
            let worst = max_difference(&alone.data, &one.data);
            assert!(worst < 1e-5, "batched CR off by {worst}");
        }
        assert_ne!(batch[0].data, batch[1].data);
    }
    let small = commonrep_data::ImageF32::from_vec(256, 144, vec![0.5; 256 * 144]).unwrap();
    let e = run
        .generate_batch(&[&inputs[0], &small], true)
        .unwrap_err()
        .to_string();
    assert!(e.contains("mixes 496x144 and 256x144"), "{e}");
    let none: [&commonrep_data::ImageF32; 0] = [];
    assert!(run.generate_batch(&none, true).unwrap().is_empty());
}

/// An input with structure in both directions, so that a mirror changes it.
fn lopsided_input(seed: usize, width: u32, height: u32) -> commonrep_data::ImageF32 {
    let w = width as usize;
    let data = (0..w * height as usize)
        .map(|i| {
            let (x, y) = (i % w, i / w);
            (((x * x + 3 * y + seed * 11) % 53) as f32 / 52.0) * if x < 20 { 0.4 } else { 1.0 }
        })
        .collect();
    commonrep_data::ImageF32::from_vec(width, height, data).unwrap()
}

/// The pixelwise mean of two CRs.
fn mean_of(a: &[f32], b: &[f32]) -> Vec<f32> {
    a.iter().zip(b).map(|(x, y)| (x + y) / 2.0).collect()
}

fn mirrored(image: &commonrep_data::ImageF32) -> commonrep_data::ImageF32 {
    let (w, h) = (image.width as usize, image.height as usize);
    let data = (0..w * h)
        .map(|i| image.data[(i / w) * w + (w - 1 - i % w)])
        .collect();
    commonrep_data::ImageF32::from_vec(image.width, image.height, data).unwrap()
}

#[test]
fn an_ensemble_averages_its_members_crs_and_refuses_other_inputs() {
    let dir = tempfile::tempdir().unwrap();
    let (first, second) = two_tiny_runs(dir.path(), 8);
    let input = lopsided_input(0, 64, 32);
    for image_side in [true, false] {
        let a = Run::open(&first, Backend::Flex).unwrap();
        let b = Run::open(&second, Backend::Flex).unwrap();
        let (cr_a, cr_b) = (
            a.generate(&input, image_side).unwrap(),
            b.generate(&input, image_side).unwrap(),
        );
        assert!(
            max_difference(&cr_a.data, &cr_b.data) > 1e-3,
            "the seeds agree"
        );

        // An ensemble's CR is the members' mean; a run with itself is the run alone.
        let mut pair = Run::open(&first, Backend::Flex).unwrap();
        pair.add_member(&second).unwrap();
        assert_eq!(pair.ensemble_size(), 2);
        let mean = mean_of(&cr_a.data, &cr_b.data);
        let worst = max_difference(&pair.generate(&input, image_side).unwrap().data, &mean);
        assert!(worst < 1e-6, "the ensemble's CR is off the mean by {worst}");
        let mut twice = Run::open(&first, Backend::Flex).unwrap();
        twice.add_member(&first).unwrap();
        assert_eq!(twice.generate(&input, image_side).unwrap().data, cr_a.data);
    }

    // A member whose inputs are prepared otherwise is refused, naming it and the setting.
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join(SHIPPED_WEIGHTS);
    let mut run = Run::open(&first, Backend::Flex).unwrap();
    let e = run.add_member(&shipped).unwrap_err().to_string();
    assert!(e.contains("synth_pretrain_kitti"), "{e}");
    assert!(
        e.contains("its data.width is 496, the first run's is 64"),
        "{e}"
    );
    assert_eq!(run.ensemble_size(), 1);
}

/// A flat grey input with one bright box: Canny edges on the box's outline only.
fn box_input(width: u32, height: u32) -> commonrep_data::ImageF32 {
    let w = width as usize;
    let data = (0..w * height as usize)
        .map(|i| {
            let (x, y) = (i % w, i / w);
            if (30..46).contains(&x) && (8..24).contains(&y) {
                0.9
            } else {
                0.3
            }
        })
        .collect();
    commonrep_data::ImageF32::from_vec(width, height, data).unwrap()
}

#[test]
fn a_canny_gated_image_cr_is_the_networks_cr_times_the_images_soft_edges() {
    let dir = tempfile::tempdir().unwrap();
    let source = tiny_run(dir.path(), "common_edges", 2);
    let config = tiny_config(dir.path(), "common_edges", 2);
    // Fine-tuning with the gate from ungated weights (the gate has none), one step at a
    // learning rate that moves no weight measurably, through the gated batches and validation.
    let gated = dir.path().join("gated");
    let init = format!("training.init_from={}", toml_string(&source));
    assert_ok(&train_cli(
        &config,
        &gated,
        &[
            "--set",
            &init,
            "--set",
            "model.image_cr=\"canny_gated\"",
            "--set",
            "data.target.soft_sigma=1.0",
            "--set",
            "training.steps=1",
            "--set",
            "optimizer.learning_rate=1e-12",
        ],
    ));
    let (plain, gated) = (
        Run::open(&source, Backend::Flex).unwrap(),
        Run::open(&gated, Backend::Flex).unwrap(),
    );
    let input = box_input(64, 32);
    let gate = commonrep_data::targets::soft_canny(
        &input,
        &commonrep_data::preprocess::CannyParams {
            low: 50.0,
            high: 150.0,
            blur_sigma: 0.0,
        },
        1.0,
    );
    assert!(gate.data.contains(&1.0) && gate.data.contains(&0.0));
    let cr = plain.generate(&input, true).unwrap();
    let expected: Vec<f32> = cr.data.iter().zip(&gate.data).map(|(c, g)| c * g).collect();
    let worst = max_difference(&gated.generate(&input, true).unwrap().data, &expected);
    assert!(worst < 1e-5, "the gated CR is off by {worst}");
    // Away from the box the gated CR is 0 where the network's is not; the depth CR is ungated.
    assert!(cr.data[0] > 1e-3);
    assert_eq!(gated.generate(&input, true).unwrap().data[0], 0.0);
    let worst = max_difference(
        &gated.generate(&input, false).unwrap().data,
        &plain.generate(&input, false).unwrap().data,
    );
    assert!(worst < 1e-5, "the depth CR changed by {worst}");

    // Ungated and gated runs make no ensemble; Double Siamese has no gate.
    let mut run = Run::open(&source, Backend::Flex).unwrap();
    let e = run
        .add_member(&dir.path().join("gated"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("its model.image_cr is canny_gated, the first run's is network"),
        "{e}"
    );
    let siamese = tiny_config(dir.path(), "double_siamese", 1);
    let o = train_cli(
        &siamese,
        &dir.path().join("bad"),
        &["--set", "model.image_cr=\"canny_gated\""],
    );
    assert_fails_with(&o, &["model.image_cr", "common_edges"]);
}

#[test]
fn a_depth_cr_of_depth_edges_is_the_inputs_soft_discontinuities_without_a_network() {
    let dir = tempfile::tempdir().unwrap();
    let config = tiny_config(dir.path(), "common_edges", 2);
    let run_dir = dir.path().join("edges");
    assert_ok(&train_cli(
        &config,
        &run_dir,
        &[
            "--set",
            "model.depth_cr=\"depth_edges\"",
            "--set",
            "data.target.soft_sigma=1.0",
        ],
    ));
    let run = Run::open(&run_dir, Backend::Flex).unwrap();
    let described = run.config.model.to_string();
    assert!(
        described.contains("the depth CR the depth's own edges"),
        "{described}"
    );
    // A box 5 m away (columns 30..46) before a wall at 20 m, encoded as the run encodes depth.
    let d = &run.config.data;
    let range = commonrep_data::DepthRange::new(d.min_depth, d.max_depth).unwrap();
    let mut metric = commonrep_data::ImageF32::new(64, 32);
    for y in 0..32 {
        for x in 0..64 {
            metric.set(x, y, if (30..46).contains(&x) { 5.0 } else { 20.0 });
        }
    }
    let input = commonrep_data::preprocess::encode_depth(&metric, d.depth_encoding, &range);
    let cr = run.generate(&input, false).unwrap();
    // The box's outline (its nearer side: columns 30 and 45) at the softened peak of 1,
    // nothing far from it.
    for y in [0, 16, 31] {
        assert!((cr.get(30, y) - 1.0).abs() < 1e-3 && (cr.get(45, y) - 1.0).abs() < 1e-3);
        assert!(cr.get(10, y) < 1e-6 && cr.get(38, y) < 1e-6 && cr.get(60, y) < 1e-6);
    }
    let expected = commonrep_data::targets::soft_depth_edges(&metric, d.target.depth_step, 1.0);
    assert!(max_difference(&cr.data, &expected.data) < 1e-5);
    // The image side is still the image network's, trained.
    let image_cr = run.generate(&box_input(64, 32), true).unwrap();
    assert!(image_cr.data.iter().all(|v| v.is_finite()));
    assert!(max_difference(&image_cr.data, &vec![image_cr.data[0]; 64 * 32]) > 1e-4);
    // The evaluation runs on it and says how its depth CR is made.
    let out = dir.path().join("report");
    assert_ok(&report_cli("eval", &run_dir, &out, &["--pairs", "2"]));
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        md.contains("the depth CR is the depth input's own soft discontinuities, no network"),
        "{md}"
    );
}

#[test]
fn flip_averaging_is_mirror_equivariant_and_the_mean_of_both_passes() {
    // The shipped weights: a tiny run's CR after a few steps can be constant, which no mirror
    // changes.
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join(SHIPPED_WEIGHTS);
    let a = Run::open(&shipped, Backend::Flex).unwrap();
    let input = lopsided_input(1, 496, 144);
    for image_side in [true, false] {
        let cr_a = a.generate(&input, image_side).unwrap();
        // Flip averaging: the CR of the mirrored input is exactly the mirrored CR, and it is
        // the mean of the plain CR and the mirrored input's mirrored CR.
        let mut flipped = Run::open(&shipped, Backend::Flex).unwrap();
        flipped.set_flip_average(true);
        assert!(flipped.flip_average());
        let cr = flipped.generate(&input, image_side).unwrap();
        let of_mirror = flipped.generate(&mirrored(&input), image_side).unwrap();
        assert_eq!(mirrored(&of_mirror).data, cr.data);
        let back = mirrored(&a.generate(&mirrored(&input), image_side).unwrap());
        let mean = mean_of(&cr_a.data, &back.data);
        assert!(max_difference(&cr.data, &mean) < 1e-6);
        let spread = max_difference(&cr.data, &cr_a.data);
        assert!(spread > 1e-5, "flip averaging changed nothing: {spread}");
    }
}

/// The names the code writes for a choice (`key()`, `Display`) are the names the config reads
/// (serde's): the prepared-frame cache is keyed by the former, so a drift between them would
/// silently invalidate or, worse, confuse caches.
#[test]
fn choice_names_are_the_config_names() {
    use commonrep_data::preprocess::DepthEncoding;
    use commonrep_data::targets::EdgeTarget;
    use commonrep_train::config::Architecture;

    let serde_name = |v: serde_json::Value| v.as_str().unwrap().to_string();
    for a in [Architecture::DoubleSiamese, Architecture::CommonEdges] {
        assert_eq!(serde_name(serde_json::to_value(a).unwrap()), a.key());
    }
    for t in [
        EdgeTarget::Canny,
        EdgeTarget::Depth,
        EdgeTarget::Common,
        EdgeTarget::Union,
    ] {
        assert_eq!(serde_name(serde_json::to_value(t).unwrap()), t.key());
    }
    for e in [DepthEncoding::Linear, DepthEncoding::Inverse] {
        assert_eq!(serde_name(serde_json::to_value(e).unwrap()), e.to_string());
    }
}

/// Batch norm's running statistics, and the MobileNetV2 image generator, whose encoder steps
/// with an optimiser step of its own (a learning rate of its own): a killed and resumed run
/// still equals the uninterrupted one.
#[test]
fn resume_with_batch_norm_and_the_image_backbone_equals_an_uninterrupted_run() {
    for (name, extra) in [
        ("batch_norm", ""),
        (
            "backbone",
            "[model.image_backbone]\nkind = \"mobilenet_v2\"\nlearning_rate_factor = 0.5\n",
        ),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let config = tiny_config(dir.path(), "common_edges", 6);
        let text = std::fs::read_to_string(&config)
            .unwrap()
            .replace("channels = [4, 8]", "channels = [4, 8]\nbatch_norm = true")
            + extra;
        std::fs::write(&config, text).unwrap();
        let straight = dir.path().join("straight");
        assert_ok(&train_cli(&config, &straight, &[]));
        let killed = dir.path().join("killed");
        train_killed_after(&config, &killed, 5);
        let o = train_cli(&killed.join("config.toml"), &killed, &["--resume"]);
        assert_ok(&o);
        assert!(stdout(&o).contains("trained steps 4..6"), "{}", stdout(&o));
        let (a, b) = (
            Run::open(&straight, Backend::Flex).unwrap(),
            Run::open(&killed, Backend::Flex).unwrap(),
        );
        let image = image::RgbImage::from_fn(64, 32, |x, y| {
            image::Rgb([(x * 4) as u8, (y * 8) as u8, 90])
        });
        let (ca, cb) = (
            a.image_cr(&image).unwrap().data,
            b.image_cr(&image).unwrap().data,
        );
        assert!(
            ca == cb,
            "{name}: image generators differ by {}",
            max_difference(&ca, &cb)
        );
        let (ma, mb) = (metrics(&straight), metrics(&killed));
        for (ra, rb) in ma.iter().zip(&mb).skip(1) {
            // All but the throughput, the last column.
            let n = ra.len() - 1;
            assert_eq!(ra[..n], rb[..n], "{name}: metrics rows differ");
        }
    }
}

/// `training.init_only = "depth"` takes the depth generator of a run without a backbone into a
/// run with one; a depth generator of other settings is refused with both networks named.
#[test]
fn init_only_depth_takes_the_depth_generator_into_a_backbone_run() {
    let dir = tempfile::tempdir().unwrap();
    let source = tiny_run(dir.path(), "common_edges", 2);
    let config = tiny_config(dir.path(), "common_edges", 1);
    let base = std::fs::read_to_string(&config).unwrap();
    // One step at a vanishing rate: Adam moves every weight by about the rate, so the depth
    // CR stays the source's to far below the tolerance.
    let text = base.replace("learning_rate = 0.01", "learning_rate = 1e-12")
        + &format!(
            "init_from = \"{}\"\ninit_only = \"depth\"\n[model.image_backbone]\nkind = \"mobilenet_v2\"\n",
            source.display()
        );
    std::fs::write(&config, &text).unwrap();
    let tuned = dir.path().join("tuned");
    assert_ok(&train_cli(&config, &tuned, &[]));
    let (a, b) = (
        Run::open(&source, Backend::Flex).unwrap(),
        Run::open(&tuned, Backend::Flex).unwrap(),
    );
    assert!(b.network.generators().0.backbone().is_some());
    let depth =
        commonrep_data::ImageF32::from_vec(64, 32, (0..64 * 32).map(|i| (i % 50) as f32).collect())
            .unwrap();
    let (da, db) = (
        a.depth_cr(&depth).unwrap().data,
        b.depth_cr(&depth).unwrap().data,
    );
    assert!(
        max_difference(&da, &db) < 1e-4,
        "{}",
        max_difference(&da, &db)
    );

    let other = text.replace("channels = [4, 8]", "channels = [4, 8, 16]");
    std::fs::write(&config, other).unwrap();
    let o = train_cli(&config, &dir.path().join("refused"), &[]);
    assert_fails_with(&o, &["init_only", "[4, 8]", "[4, 8, 16]"]);
}
