//! Projection throughput: a real ~120k-point KITTI scan (the shared sample, when present; else a
//! synthetic scan of the same size, and the benchmark says so) into 496x144 and 1242x375, and
//! the densification of the projected depth at both sizes.

// criterion's `criterion_group!` and `criterion_main!` generate public functions without docs.
#![allow(missing_docs)]

use std::path::Path;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};

use commonrep_data::{project_scans, DepthRange, PointCloud, Sequence};

fn scan_and_sequence() -> (PointCloud, Option<Sequence>) {
    // The data crate sits one level below the checkout, which sits next to `shared/`.
    let drive = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data/kitti-raw-2011_09_26/2011_09_26_drive_sample");
    if let Ok(seq) = Sequence::kitti_raw(&drive, 2) {
        let cloud = PointCloud::load(&seq.frames[0].clouds[0]).expect("sample scan loads");
        return (cloud, Some(seq));
    }
    eprintln!("shared KITTI sample not found: benchmarking a synthetic 120k-point scan");
    // 64 rings x 1875 azimuths, like an HDL-64E revolution, on a 10 m cylinder.
    let points = (0..64)
        .flat_map(|ring| {
            (0..1875).map(move |a| {
                let az = a as f32 / 1875.0 * std::f32::consts::TAU;
                let el = (2.0 - ring as f32 * 0.42).to_radians();
                let r = 10.0 + (a % 7) as f32;
                [r * az.cos(), r * az.sin(), r * el.tan(), 0.5]
            })
        })
        .collect();
    (PointCloud { points }, None)
}

fn bench(c: &mut Criterion) {
    let (cloud, seq) = scan_and_sequence();
    let (camera, camera_from_lidar) = match &seq {
        Some(s) => (s.camera, s.lidars[0].camera_from_lidar),
        None => {
            let k = commonrep_data::Pinhole::new(721.5, 721.5, 609.6, 172.9, 1242, 375);
            let r = nalgebra::Matrix3::new(0.0, -1.0, 0.0, 0.0, 0.0, -1.0, 1.0, 0.0, 0.0);
            (
                commonrep_data::Camera::Pinhole(k),
                nalgebra::Isometry3::from_parts(
                    Default::default(),
                    nalgebra::UnitQuaternion::from_matrix(&r),
                ),
            )
        }
    };
    let scan = [commonrep_data::LidarScan {
        cloud: &cloud,
        camera_from_lidar,
    }];
    let range = DepthRange::default();
    let mut group = c.benchmark_group("projection");
    group.throughput(Throughput::Elements(cloud.len() as u64));
    for (w, h) in [(496, 144), (1242, 375)] {
        let (cam, _) = camera.fit_to_size(w, h).expect("valid size");
        group.bench_function(format!("{}k_points_{w}x{h}", cloud.len() / 1000), |b| {
            b.iter(|| project_scans(&cam, &scan, &range).expect("projects"))
        });
    }
    group.finish();
    // Densification of the projected depth (data.densify), one core, per depth map.
    let mut group = c.benchmark_group("densify");
    for (w, h) in [(496, 144), (1242, 375)] {
        let (cam, _) = camera.fit_to_size(w, h).expect("valid size");
        let depth = project_scans(&cam, &scan, &range).expect("projects").depth;
        group.bench_function(format!("{w}x{h}"), |b| {
            b.iter(|| commonrep_data::densify::densify_depth(&depth))
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
