//! Evaluation throughput: 100 pairs, every row with ORB and SIFT (docs/architecture.md, "Evaluation metrics"), pairs in
//! parallel as `commonrep eval` runs them, at the quickstart network size (160x80) and at the
//! KITTI config's (496x144). Frames come from the synthetic generator through the training data
//! pipeline; the CRs are stand-ins (the grey image and the encoded depth) so that no training is
//! needed: their texture gives the detectors at least as much work as a trained CR's. Data
//! preparation is outside the timing.

// criterion's `criterion_group!` and `criterion_main!` generate public functions without docs.
#![allow(missing_docs)]

use std::path::Path;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};

use commonrep_data::preprocess::CannyParams;
use commonrep_data::FrameRange;
use commonrep_eval::evaluation::pairs::{evaluate_pairs, EvalFrame, Row};
use commonrep_train::data::{network_camera, open_source, prepare};
use commonrep_train::TrainConfig;

const PAIRS: usize = 100;

fn frames(cache: &Path, width: u32, height: u32) -> (Vec<EvalFrame>, commonrep_data::Camera) {
    let config_path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/quickstart.toml");
    let overrides = [
        format!("data.source.frames={}", PAIRS + 1),
        format!("data.source.cache_dir=\"{}\"", cache.display()),
        format!("data.width={width}"),
        format!("data.height={height}"),
    ];
    let config = TrainConfig::load(&config_path, &overrides).expect("quickstart config");
    let source = config.data.source.clone().expect("a one-source config");
    let seq = open_source(&source).expect("synthetic data");
    let camera = network_camera(&seq, &config.data, &source).expect("camera");
    let range = FrameRange {
        start: 0,
        end: Some(PAIRS + 1),
    };
    let prepared = prepare(&seq, &config.data, &source, range).expect("prepared frames");
    let frames = prepared
        .into_iter()
        .enumerate()
        .map(|(index, p)| EvalFrame {
            index,
            cr_image: p.image.clone(),
            cr_depth: p.depth.clone(),
            image_edges: p.edges.clone(),
            depth_edges: p.edges.clone(),
            target: p.edges,
            grey: p.image,
            depth_input: p.depth,
            depth: p.metric_depth,
            world_from_camera: p.world_from_camera,
            // No descriptor head: the bench times the ORB and SIFT rows.
            learned: None,
        })
        .collect();
    (frames, camera)
}

fn bench(c: &mut Criterion) {
    let cache = tempfile::tempdir().expect("temp dir");
    let canny = CannyParams {
        low: 50.0,
        high: 150.0,
        blur_sigma: 0.0,
    };
    let mut group = c.benchmark_group("evaluate");
    group.sample_size(10);
    group.throughput(Throughput::Elements(PAIRS as u64));
    for (w, h) in [(160, 80), (496, 144)] {
        let (frames, camera) = frames(cache.path(), w, h);
        group.bench_function(format!("{PAIRS}_pairs_all_rows_orb_sift_{w}x{h}"), |b| {
            b.iter(|| {
                evaluate_pairs(
                    &frames,
                    PAIRS,
                    1,
                    &Row::ALL,
                    &camera,
                    &canny,
                    &Default::default(),
                )
                .expect("evaluates")
                .len()
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
