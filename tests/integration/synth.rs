//! The synthetic street generator: the two sensors agree with each other and with the poses,
//! runs are deterministic, the data is plausible, and bad arguments write nothing.

use std::collections::HashMap;
use std::path::Path;

use nalgebra::{Isometry3, Point3};

use commonrep_data::synth::appearance::SensorLook;
use commonrep_data::synth::geometry::{Ray, Vec3};
use commonrep_data::synth::render::render_camera;
use commonrep_data::synth::scene::Scene;
use commonrep_data::synth::{drive_name, generate, Appearance, Drive, SynthCamera, SynthConfig};
use commonrep_data::{project_scans, Camera, DepthRange, NetworkView, PointCloud, Sequence};

use crate::helpers::*;

fn config(frames: usize, seed: u64) -> SynthConfig {
    SynthConfig {
        frames,
        seed,
        ..SynthConfig::default()
    }
}

/// How the winning points of a projection relate to what the renderer sees.
#[derive(Debug, Default)]
struct Agreement {
    /// The renderer's depth along the point's own ray (its exact sub-pixel position) is the
    /// point's depth within 1 % (or the LiDAR's 3-sigma range noise, if larger).
    agree: usize,
    /// The renderer sees through the point (farther), or nothing: the point floats.
    disagree: usize,
    /// The renderer sees something nearer: a surface the LiDAR saw past (the sensors sit 0.27 m
    /// apart), i.e. an occlusion boundary.
    occluded: usize,
    /// Seen from the LiDAR origin the files imply, the point is not on a surface.
    off_surface: usize,
}

/// The LiDAR's range noise is 2 cm (1 sigma): within a few metres that alone exceeds 1 %.
const NOISE_FLOOR_M: f32 = 0.06;

impl Agreement {
    fn share(&self) -> f64 {
        self.agree as f64 / (self.agree + self.disagree).max(1) as f64
    }
}

/// Projects `cloud` through the written calibration and checks every winning point against the
/// renderer: the camera ray through the point must meet a surface at the point's depth.
fn agreement(
    scene: &Scene,
    camera: &Camera,
    world_from_camera: &Isometry3<f64>,
    camera_from_lidar: &Isometry3<f64>,
    cloud: &PointCloud,
) -> Agreement {
    let scan = commonrep_data::LidarScan {
        cloud,
        camera_from_lidar: *camera_from_lidar,
    };
    let proj = project_scans(camera, &[scan], &DepthRange::default()).unwrap();
    let to_vec = |p: &Point3<f64>| Vec3::new(p.x as f32, p.y as f32, p.z as f32);
    let camera_centre = to_vec(&Point3::from(world_from_camera.translation.vector));
    let lidar_centre = to_vec(&Point3::from(
        (world_from_camera * camera_from_lidar).translation.vector,
    ));
    let mut a = Agreement::default();
    for v in 0..camera.height() {
        for u in 0..camera.width() {
            let Some(r) = proj.point_at(u, v) else {
                continue;
            };
            let p = cloud.points[r.point];
            let world = to_vec(
                &(world_from_camera
                    * camera_from_lidar
                    * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64)),
            );
            let cast = |from: Vec3| {
                let d = world - from;
                let dist = d.norm();
                let hit = scene.cast(
                    &Ray {
                        origin: from,
                        direction: d / dist,
                    },
                    1000.0,
                );
                (dist, hit.map_or(f32::INFINITY, |h| h.t))
            };
            let (dist, t) = cast(lidar_centre);
            // Range noise is 2 cm (1 sigma) along the LiDAR ray.
            if (t - dist).abs() > (0.01 * dist).max(NOISE_FLOOR_M) {
                a.off_surface += 1;
                continue;
            }
            let to_point = world - camera_centre;
            let dist = to_point.norm();
            let Some(hit) = scene.cast(
                &Ray {
                    origin: camera_centre,
                    direction: to_point / dist,
                },
                1000.0,
            ) else {
                a.disagree += 1;
                continue;
            };
            let t = hit.t;
            if (t - dist).abs() <= (0.01 * dist).max(NOISE_FLOOR_M) {
                a.agree += 1;
            } else if t < dist {
                a.occluded += 1;
            } else {
                a.disagree += 1;
            }
        }
    }
    a
}

fn assert_agreement(what: &str, a: &Agreement) {
    let total = a.agree + a.disagree + a.occluded + a.off_surface;
    assert!(a.agree > 2000, "{what}: only {a:?}");
    assert!(
        a.share() >= 0.99,
        "{what}: {:.2} % agree, {a:?}",
        a.share() * 100.0
    );
    assert!(
        a.off_surface * 100 <= total,
        "{what}: points off every surface, {a:?}"
    );
    assert!(
        a.occluded * 20 <= total,
        "{what}: too many occluded points, {a:?}"
    );
}

#[test]
fn scan_lands_on_the_surfaces_the_camera_sees() {
    let dir = tempfile::tempdir().unwrap();
    // Plain, and randomised with its own rig height and pitch and cropped scans.
    let randomised = SynthConfig {
        appearance: Appearance::Randomised,
        crop_scans: true,
        ..config(3, 11)
    };
    for (k, cfg) in [config(3, 11), randomised].into_iter().enumerate() {
        let out = dir.path().join(format!("synth{k}"));
        generate(&out, &cfg).unwrap();
        // Through the project's own reader and calibration files.
        let seq = Sequence::kitti_raw(&out.join(drive_name(0)), 2).unwrap();
        assert_eq!(seq.len(), 3);
        let drive = Drive::new(&cfg, 0);
        for f in 0..3 {
            let cloud = &seq.load_clouds(f).unwrap()[0];
            let pose = seq.frames[f].world_from_camera.expect("poses.txt is read");
            let a = agreement(
                &drive.scene,
                &seq.camera,
                &pose,
                &seq.lidars[0].camera_from_lidar,
                cloud,
            );
            assert_agreement(&format!("{:?} frame {f}", cfg.appearance), &a);
        }
    }
}

/// Mean distance from each point of `moving` (within 12 m, where the scan is dense) to its nearest neighbour in `fixed`.
fn mean_nn_distance(fixed: &[Point3<f64>], moving: &[Point3<f64>]) -> f64 {
    const CELL: f64 = 0.5;
    let key = |p: &Point3<f64>| {
        (
            (p.x / CELL).floor() as i64,
            (p.y / CELL).floor() as i64,
            (p.z / CELL).floor() as i64,
        )
    };
    let mut grid: HashMap<(i64, i64, i64), Vec<usize>> = HashMap::new();
    for (i, p) in fixed.iter().enumerate() {
        grid.entry(key(p)).or_default().push(i);
    }
    let (mut sum, mut n) = (0.0, 0usize);
    for p in moving.iter().filter(|p| p.coords.norm() < 12.0) {
        let (kx, ky, kz) = key(p);
        let mut best = CELL * 2.0; // cap: a point with nothing near counts as one metre off
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    for &i in grid
                        .get(&(kx + dx, ky + dy, kz + dz))
                        .map(Vec::as_slice)
                        .unwrap_or(&[])
                    {
                        best = best.min((fixed[i] - p).norm());
                    }
                }
            }
        }
        sum += best;
        n += 1;
    }
    sum / n as f64
}

#[test]
fn poses_align_consecutive_scans() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("synth");
    generate(&out, &config(3, 5)).unwrap();
    let seq = Sequence::kitti_raw(&out.join(drive_name(0)), 2).unwrap();
    let camera_from_lidar = seq.lidars[0].camera_from_lidar;
    let world_from_lidar = |f: usize| seq.frames[f].world_from_camera.unwrap() * camera_from_lidar;
    let points = |f: usize| -> Vec<Point3<f64>> {
        seq.load_clouds(f).unwrap()[0]
            .points
            .iter()
            .map(|p| Point3::new(p[0] as f64, p[1] as f64, p[2] as f64))
            .collect()
    };
    let (scan0, scan1) = (points(0), points(1));
    let lidar0_from_lidar1 = world_from_lidar(0).inverse() * world_from_lidar(1);
    let moved: Vec<Point3<f64>> = scan1.iter().map(|p| lidar0_from_lidar1 * p).collect();
    let right = mean_nn_distance(&scan0, &moved);
    // A wrong pose: 3 degrees of yaw and 0.5 m sideways off the true one.
    let wrong_pose = lidar0_from_lidar1
        * Isometry3::new(
            nalgebra::Vector3::new(0.0, 0.5, 0.0),
            nalgebra::Vector3::new(0.0, 0.0, 3f64.to_radians()),
        );
    let wrong: Vec<Point3<f64>> = scan1.iter().map(|p| wrong_pose * p).collect();
    let wrong = mean_nn_distance(&scan0, &wrong);
    // Ignoring the motion (about 1 m per frame, mostly along walls) is wrong too.
    let no_motion = mean_nn_distance(&scan0, &scan1);
    // With the true poses the residual is set by beam spacing and the 2 cm range noise.
    assert!(
        right < 0.08,
        "mean nearest-neighbour distance {right} m with the true poses"
    );
    assert!(
        wrong > 4.0 * right,
        "a pose 3 deg / 0.5 m off gives {wrong} m against {right} m"
    );
    assert!(
        no_motion > 2.0 * right,
        "ignoring the motion gives {no_motion} m against {right} m"
    );
}

fn all_files(root: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push((
                    p.strip_prefix(root).unwrap().display().to_string(),
                    std::fs::read(&p).unwrap(),
                ));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn deterministic_for_a_seed_different_across_seeds() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = SynthConfig {
        frames: 2,
        seed: 3,
        drives: 2,
        ..SynthConfig::default()
    };
    generate(&dir.path().join("a"), &cfg).unwrap();
    generate(&dir.path().join("b"), &cfg).unwrap();
    generate(
        &dir.path().join("c"),
        &SynthConfig {
            seed: 4,
            ..cfg.clone()
        },
    )
    .unwrap();
    let (a, b, c) = (
        all_files(&dir.path().join("a")),
        all_files(&dir.path().join("b")),
        all_files(&dir.path().join("c")),
    );
    assert_eq!(a.len(), 2 + 2 * (2 * 2 + 3)); // calib x2; per drive: 2 images, 2 scans, poses, timestamps, manifest
    assert!(a == b, "same seed, different files");
    let image = "synth_drive_0000/image_02/data/0000000000.png";
    let find = |v: &[(String, Vec<u8>)]| v.iter().find(|(n, _)| n == image).unwrap().1.clone();
    assert_ne!(find(&a), find(&c), "another seed gave the same image");
    // The second drive is another street, not a copy of the first.
    let second = "synth_drive_0001/image_02/data/0000000000.png";
    assert_ne!(find(&a), a.iter().find(|(n, _)| n == second).unwrap().1);
}

#[test]
fn plausible_scans_and_images() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("synth");
    generate(&out, &config(2, 21)).unwrap();
    let seq = Sequence::kitti_raw(&out.join(drive_name(0)), 2).unwrap();
    let cloud = &seq.load_clouds(1).unwrap()[0];
    assert!(
        (100_000..=135_000).contains(&cloud.len()),
        "{} points per scan",
        cloud.len()
    );
    let max_range = cloud
        .points
        .iter()
        .map(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt())
        .fold(0f32, f32::max);
    assert!(max_range <= 120.5, "a return at {max_range} m");
    let proj = project_scans(
        &seq.camera,
        &seq.scans(std::slice::from_ref(cloud)),
        &DepthRange::default(),
    )
    .unwrap();
    let covered = proj.stats.filled as f64 / (seq.camera.width() * seq.camera.height()) as f64;
    assert!(
        (0.12..=0.40).contains(&covered),
        "scan covers {:.1} % of the image",
        covered * 100.0
    );
    let grey = commonrep_data::image_io::rgb_to_gray(&seq.load_image(1).unwrap());
    let n = grey.as_raw().len() as f64;
    let mean = grey.as_raw().iter().map(|&v| v as f64).sum::<f64>() / n;
    let std = (grey
        .as_raw()
        .iter()
        .map(|&v| (v as f64 - mean).powi(2))
        .sum::<f64>()
        / n)
        .sqrt();
    let clipped = grey
        .as_raw()
        .iter()
        .filter(|&&v| v == 0 || v == 255)
        .count() as f64
        / n;
    assert!((60.0..=180.0).contains(&mean), "mean grey {mean}");
    assert!(
        std >= 25.0,
        "grey standard deviation {std}: too flat for feature matching"
    );
    assert!(clipped < 0.02, "{:.1} % clipped pixels", clipped * 100.0);
    // Texture edges the LiDAR cannot see: Canny finds many more edges in the image than in the
    // depth map (brick, windows, lane markings).
    let canny = commonrep_data::preprocess::CannyParams::default();
    let image_edges = commonrep_data::preprocess::canny_edges(
        &commonrep_data::ImageF32::from_gray8(&grey),
        &canny,
    )
    .count_nonzero();
    assert!(image_edges > 2000, "{image_edges} image edges");
}

#[test]
fn fisheye_undistorts_into_a_consistent_pinhole_view() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("fish");
    let cfg = SynthConfig {
        frames: 1,
        seed: 9,
        width: 320,
        height: 240,
        camera: SynthCamera::Fisheye,
        ..SynthConfig::default()
    };
    generate(&out, &cfg).unwrap();
    // KITTI calibration files cannot hold a fisheye: the drive is described by its manifest.
    assert!(!out.join("calib_cam_to_cam.txt").exists());
    let seq = Sequence::manifest(&out.join(drive_name(0)).join("manifest.toml"), 0).unwrap();
    assert!(matches!(seq.camera, Camera::Fisheye(_)));
    let drive = Drive::new(&cfg, 0);
    let pose = seq.frames[0].world_from_camera.unwrap();
    let cloud = &seq.load_clouds(0).unwrap()[0];
    let camera_from_lidar = seq.lidars[0].camera_from_lidar;
    // In the fisheye image itself, and in the undistorted pinhole view.
    assert_agreement(
        "fisheye",
        &agreement(&drive.scene, &seq.camera, &pose, &camera_from_lidar, cloud),
    );
    let view = NetworkView::new(&seq.camera, true, 320, 240).unwrap();
    assert_agreement(
        "undistorted",
        &agreement(&drive.scene, &view.camera, &pose, &camera_from_lidar, cloud),
    );
    // The undistorted image looks like a pinhole render from the same pose.
    let (pin_image, _) = render_camera(&drive.scene, &view.camera, &pose, 0);
    let undistorted = view.image(&seq.load_image(0).unwrap()).unwrap();
    let (a, b) = (
        commonrep_data::image_io::rgb_to_gray(&undistorted),
        commonrep_data::image_io::rgb_to_gray(&pin_image),
    );
    let mad = a
        .as_raw()
        .iter()
        .zip(b.as_raw())
        .map(|(x, y)| (*x as f64 - *y as f64).abs())
        .sum::<f64>()
        / a.as_raw().len() as f64;
    assert!(
        mad < 12.0,
        "undistorted fisheye differs from the pinhole render by {mad} grey levels on average"
    );
}

#[test]
fn bad_arguments_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("s");
    let o = commonrep(&["synth", "--out", out.to_str().unwrap(), "--frames", "0"]);
    assert_fails_with(&o, &["--frames must be at least 1"]);
    let o = commonrep(&["synth", "--out", out.to_str().unwrap(), "--size", "500x144"]);
    assert_fails_with(&o, &["500x144", "multiple of 16"]);
    // Counts that would allocate without bound are refused before anything is built.
    let o = commonrep(&[
        "synth",
        "--out",
        out.to_str().unwrap(),
        "--frames",
        "999999999999",
    ]);
    assert_fails_with(&o, &["--frames 999999999999", "limit of 100000 frames"]);
    let o = commonrep(&[
        "synth",
        "--out",
        out.to_str().unwrap(),
        "--drives",
        "4000000000",
    ]);
    assert_fails_with(&o, &["--drives 4000000000", "limit of 10000 drives"]);
    assert!(
        files_in(dir.path()).is_empty(),
        "{:?}",
        files_in(dir.path())
    );
    std::fs::create_dir(&out).unwrap();
    std::fs::write(out.join("notes.txt"), "mine").unwrap();
    let o = commonrep(&["synth", "--out", out.to_str().unwrap(), "--frames", "1"]);
    assert_fails_with(&o, &["not empty"]);
    assert_eq!(files_in(&out), vec!["notes.txt".to_string()]);
    assert_eq!(files_in(dir.path()), vec!["s".to_string()]);
    let o = commonrep(&[
        "synth",
        "--out",
        out.to_str().unwrap(),
        "--camera",
        "orthographic",
    ]);
    assert_fails_with(&o, &["orthographic"]);
}

#[test]
fn cli_writes_a_drive_the_other_commands_read() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("s");
    let o = commonrep(&[
        "synth",
        "--out",
        out.to_str().unwrap(),
        "--frames",
        "2",
        "--seed",
        "4",
    ]);
    assert_ok(&o);
    let drive = out.join(drive_name(0));
    let o = commonrep(&["info", "--kitti-raw", drive.to_str().unwrap()]);
    assert_ok(&o);
    assert!(
        stdout(&o).contains("frames: 2") && stdout(&o).contains("poses: 2 of 2"),
        "{}",
        stdout(&o)
    );
}

#[test]
fn randomised_appearance_is_deterministic_and_varies_the_streets() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = SynthConfig {
        frames: 2,
        seed: 3,
        drives: 3,
        appearance: Appearance::Randomised,
        ..SynthConfig::default()
    };
    generate(&dir.path().join("a"), &cfg).unwrap();
    generate(&dir.path().join("b"), &cfg).unwrap();
    let plain = SynthConfig {
        appearance: Appearance::Plain,
        ..cfg.clone()
    };
    generate(&dir.path().join("p"), &plain).unwrap();
    let (a, b, p) = (
        all_files(&dir.path().join("a")),
        all_files(&dir.path().join("b")),
        all_files(&dir.path().join("p")),
    );
    assert!(a == b, "same seed, different files");
    let image = |v: &[(String, Vec<u8>)], k: usize| {
        let name = format!("{}/image_02/data/0000000000.png", drive_name(k));
        v.iter().find(|(n, _)| *n == name).unwrap().1.clone()
    };
    assert_ne!(image(&a, 0), image(&p, 0), "randomised equals plain");
    // Each drive has its own camera response and lighting; the plain streets keep the original.
    let looks: Vec<SensorLook> = (0..3).map(|k| Drive::new(&cfg, k).scene.look).collect();
    assert!(looks[0] != looks[1] && looks[1] != looks[2], "{looks:?}");
    assert!((0..3).all(|k| Drive::new(&plain, k).scene.look == SensorLook::PLAIN));
    // The rig's pose on the vehicle changes per drive; its calibration does not.
    let (d0, d1) = (Drive::new(&cfg, 0), Drive::new(&cfg, 1));
    assert_ne!(d0.vehicle_from_lidar, d1.vehicle_from_lidar);
    assert_eq!(d0.camera_from_lidar, d1.camera_from_lidar);
    assert_eq!(
        Drive::new(&plain, 1).vehicle_from_lidar,
        Drive::new(&plain, 0).vehicle_from_lidar
    );
}

#[test]
fn cropped_scans_keep_exactly_the_returns_in_view() {
    let dir = tempfile::tempdir().unwrap();
    let full = config(1, 8);
    let cropped = SynthConfig {
        crop_scans: true,
        ..full.clone()
    };
    let scan = |cfg: &SynthConfig, name: &str| {
        let out = dir.path().join(name);
        generate(&out, cfg).unwrap();
        PointCloud::load_kitti_bin(
            &out.join(drive_name(0))
                .join("velodyne_points/data/0000000000.bin"),
        )
        .unwrap()
        .points
    };
    let (full, cropped) = (scan(&full, "full"), scan(&cropped, "cropped"));
    let key = |p: &[f32; 4]| p.map(f32::to_bits);
    let azimuth = |p: &[f32; 4]| (p[1] as f64).atan2(p[0] as f64).to_degrees().abs();
    let full_set: std::collections::HashSet<[u32; 4]> = full.iter().map(key).collect();
    let cropped_set: std::collections::HashSet<[u32; 4]> = cropped.iter().map(key).collect();
    assert!(
        cropped.iter().all(|p| full_set.contains(&key(p))),
        "a return that the full scan lacks"
    );
    // The camera sees 41 degrees either side; 10 degrees of margin are kept.
    assert!(cropped.iter().all(|p| azimuth(p) < 52.0));
    let in_view = full.iter().filter(|p| azimuth(p) < 50.0);
    assert!(in_view.clone().all(|p| cropped_set.contains(&key(p))));
    assert!(in_view.count() > 10_000);
    assert!(
        cropped.len() * 2 < full.len(),
        "{} of {}",
        cropped.len(),
        full.len()
    );
}
