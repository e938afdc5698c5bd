//! docs/architecture.md, "Errors": each bad input gives one clear error naming the file and the problem, a
//! non-zero exit, no panic, and no output file.

use std::path::Path;

use crate::helpers::*;

/// Runs `project` on a fixture drive into `out/` and asserts a clean failure that wrote nothing.
fn project_fails(drive: &Path, out: &Path, extra: &[&str], needles: &[&str]) {
    std::fs::create_dir_all(out).unwrap();
    let depth = out.join("depth.png");
    let overlay = out.join("overlay.png");
    let mut args = vec![
        "project",
        "--kitti-raw",
        drive.to_str().unwrap(),
        "--size",
        "64x32",
        "--out",
        depth.to_str().unwrap(),
        "--overlay",
        overlay.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let o = commonrep(&args);
    assert_fails_with(&o, needles);
    assert!(
        files_in(out).is_empty(),
        "output left behind: {:?}",
        files_in(out)
    );
}

#[test]
fn the_fixture_itself_projects() {
    let dir = tempfile::tempdir().unwrap();
    let drive = write_kitti_fixture(dir.path(), 2);
    let out = dir.path().join("out");
    std::fs::create_dir_all(&out).unwrap();
    let depth = out.join("d.png");
    let o = commonrep(&[
        "project",
        "--kitti-raw",
        drive.to_str().unwrap(),
        "--size",
        "64x32",
        "--out",
        depth.to_str().unwrap(),
    ]);
    assert_ok(&o);
    assert!(
        stdout(&o).contains("filled pixels: 3 of 2048"),
        "{}",
        stdout(&o)
    );
    let d = commonrep_data::image_io::load_depth_png16(&depth).unwrap();
    // Hand-computed: (31.5, 15.5) rounds to (32, 16); (36.5, 13) to (37, 13); (26.5, 15.5) to (27, 16).
    assert_eq!(
        (d.get(32, 16), d.get(37, 13), d.get(27, 16)),
        (10.0, 10.0, 20.0)
    );
}

#[test]
fn kitti_bin_of_wrong_size() {
    let dir = tempfile::tempdir().unwrap();
    let drive = write_kitti_fixture(dir.path(), 1);
    std::fs::write(drive.join("velodyne_points/data/0000000000.bin"), [0u8; 30]).unwrap();
    project_fails(
        &drive,
        &dir.path().join("out"),
        &[],
        &["0000000000.bin", "not a multiple of 16"],
    );
}

#[test]
fn kitti_bin_with_nan_and_empty() {
    let dir = tempfile::tempdir().unwrap();
    let drive = write_kitti_fixture(dir.path(), 1);
    let bin = drive.join("velodyne_points/data/0000000000.bin");
    write_bin(
        &bin,
        &[[1.0, 2.0, 3.0, 0.0], [f32::INFINITY, 0.0, 0.0, 0.0]],
    );
    project_fails(
        &drive,
        &dir.path().join("out"),
        &[],
        &["0000000000.bin", "point 1 is not finite"],
    );
    std::fs::write(&bin, []).unwrap();
    project_fails(
        &drive,
        &dir.path().join("out"),
        &[],
        &["0000000000.bin", "empty"],
    );
}

#[test]
fn calibration_missing_key_and_malformed_number() {
    let dir = tempfile::tempdir().unwrap();
    let drive = write_kitti_fixture(dir.path(), 1);
    let calib = dir.path().join("calib_velo_to_cam.txt");
    std::fs::write(&calib, "R: 0 -1 0 0 0 -1 1 0 0\n").unwrap();
    project_fails(
        &drive,
        &dir.path().join("out"),
        &[],
        &["calib_velo_to_cam.txt", "missing calibration key `T`"],
    );
    std::fs::write(&calib, "R: 0 -1 0 0 0 -1 1 0 0\nT: 0 0.0.1 0\n").unwrap();
    project_fails(
        &drive,
        &dir.path().join("out"),
        &[],
        &["calib_velo_to_cam.txt", "line 2", "`0.0.1`"],
    );
    std::fs::write(&calib, "R: 1 2 3 4 5 6 7 8 9\nT: 0 0 0\n").unwrap();
    project_fails(
        &drive,
        &dir.path().join("out"),
        &[],
        &["calib_velo_to_cam.txt", "not a rotation"],
    );
}

#[test]
fn image_of_wrong_size_and_corrupt_png() {
    let dir = tempfile::tempdir().unwrap();
    let drive = write_kitti_fixture(dir.path(), 1);
    let png = drive.join("image_02/data/0000000000.png");
    image::RgbImage::new(10, 10).save(&png).unwrap();
    project_fails(
        &drive,
        &dir.path().join("out"),
        &[],
        &["0000000000.png", "10x10", "64x32"],
    );
    std::fs::write(&png, b"\x89PNG\r\n\x1a\ngarbage").unwrap();
    project_fails(
        &drive,
        &dir.path().join("out"),
        &[],
        &["0000000000.png", "cannot decode"],
    );
    image::GrayImage::new(64, 32).save(&png).unwrap();
    let o = commonrep(&[
        "project",
        "--kitti-raw",
        drive.to_str().unwrap(),
        "--size",
        "64x32",
        "--out",
        dir.path().join("ok.png").to_str().unwrap(),
        "--overlay",
        dir.path().join("ov.png").to_str().unwrap(),
    ]);
    assert_ok(&o); // a grey image is a valid camera image
}

#[test]
fn image_of_wrong_bit_depth() {
    let dir = tempfile::tempdir().unwrap();
    let drive = write_kitti_fixture(dir.path(), 1);
    let png = drive.join("image_02/data/0000000000.png");
    let deep: image::ImageBuffer<image::Rgb<u16>, Vec<u16>> =
        image::ImageBuffer::new(FIXTURE_WIDTH, FIXTURE_HEIGHT);
    deep.save(&png).unwrap();
    project_fails(
        &drive,
        &dir.path().join("out"),
        &[],
        &["0000000000.png", "unsupported pixel format"],
    );
}

#[test]
fn missing_frame_files_and_frame_out_of_range() {
    let dir = tempfile::tempdir().unwrap();
    let drive = write_kitti_fixture(dir.path(), 2);
    project_fails(
        &drive,
        &dir.path().join("out"),
        &["--frame", "5"],
        &["frame 5 does not exist (2 frames)"],
    );
    std::fs::remove_file(drive.join("velodyne_points/data/0000000001.bin")).unwrap();
    project_fails(
        &drive,
        &dir.path().join("out"),
        &[],
        &["0000000001.bin", "missing point cloud"],
    );
    let o = commonrep(&[
        "info",
        "--kitti-raw",
        dir.path().join("nope").to_str().unwrap(),
    ]);
    assert_fails_with(&o, &["nope/image_02/data"]);
    let o = commonrep(&[
        "info",
        "--kitti-raw",
        dir.path().join("a/b").to_str().unwrap(),
    ]);
    assert_fails_with(&o, &["a/calib_cam_to_cam.txt"]);
}

#[test]
fn bad_arguments() {
    let dir = tempfile::tempdir().unwrap();
    let drive = write_kitti_fixture(dir.path(), 1);
    let depth = dir.path().join("d.png");
    let args = [
        "project",
        "--kitti-raw",
        drive.to_str().unwrap(),
        "--size",
        "64",
        "--out",
        depth.to_str().unwrap(),
    ];
    assert_fails_with(&commonrep(&args), &["`64`", "WIDTHxHEIGHT"]);
    assert!(!depth.exists());
    project_fails(
        &drive,
        &dir.path().join("out"),
        &["--min-depth", "9", "--max-depth", "3"],
        &["min_depth < max_depth"],
    );
    project_fails(
        &drive,
        &dir.path().join("out"),
        &["--camera", "7"],
        &["cameras 0..3"],
    );
    let o = commonrep(&[
        "project",
        "--kitti-raw",
        drive.to_str().unwrap(),
        "--out",
        dir.path().join("no/such/dir/d.png").to_str().unwrap(),
    ]);
    assert_fails_with(&o, &["does not exist"]);
}

#[test]
fn depth_beyond_png_range_leaves_no_file() {
    let dir = tempfile::tempdir().unwrap();
    let drive = write_kitti_fixture(dir.path(), 1);
    write_bin(
        &drive.join("velodyne_points/data/0000000000.bin"),
        &[[300.0, 0.0, 0.0, 0.0]],
    );
    project_fails(
        &drive,
        &dir.path().join("out"),
        &["--max-depth", "400"],
        &["depth.png", "exceeds the 16-bit PNG range"],
    );
}

#[test]
fn a_data_command_without_a_source_or_with_two_fails_clearly() {
    let dir = tempfile::tempdir().unwrap();
    assert_fails_with(&commonrep(&["info"]), &["give one of --kitti-raw"]);
    let out = dir.path().join("d.png");
    assert_fails_with(
        &commonrep(&["project", "--out", out.to_str().unwrap()]),
        &["give one of --kitti-raw"],
    );
    assert!(!out.exists());
    assert_fails_with(
        &commonrep(&["info", "--kitti-raw", "a", "--manifest", "b"]),
        &["cannot be used with"],
    );
}

// Issue 14: hostile headers. Every size a file or a user claims is checked before it allocates;
// each case is a small file (or argument) that used to panic or abort.

/// A one-camera, one-LiDAR manifest over `cloud` (a file name in `dir`), for running the
/// binary's cloud readers on a hostile file.
fn manifest_over(dir: &Path, cloud: &str) -> std::path::PathBuf {
    image::RgbImage::new(64, 32)
        .save(dir.join("0.png"))
        .unwrap();
    let manifest = format!(
        r#"
name = "hostile"
[[camera]]
model = "pinhole"
width = 64
height = 32
fx = 50.0
fy = 50.0
cx = 31.5
cy = 15.5
[[lidar]]
name = "lidar"
camera_from_lidar = {{ translation = [0.0, 0.0, 0.0], rotation = [[0, -1, 0], [0, 0, -1], [1, 0, 0]] }}
[[frame]]
timestamp = 0.0
images = ["0.png"]
clouds = ["{cloud}"]
"#
    );
    let path = dir.join("manifest.toml");
    std::fs::write(&path, manifest).unwrap();
    path
}

/// `project --manifest` over the hostile `cloud` in `dir`: a clean failure naming it, no output.
fn project_cloud_fails(dir: &Path, cloud: &str, needles: &[&str]) {
    let manifest = manifest_over(dir, cloud);
    let out = dir.join("out");
    std::fs::create_dir_all(&out).unwrap();
    let depth = out.join("d.png");
    let o = commonrep(&[
        "project",
        "--manifest",
        manifest.to_str().unwrap(),
        "--size",
        "64x32",
        "--out",
        depth.to_str().unwrap(),
    ]);
    let mut all = vec![cloud];
    all.extend_from_slice(needles);
    assert_fails_with(&o, &all);
    assert!(files_in(&out).is_empty(), "{:?}", files_in(&out));
}

/// Loads `bytes` as the point cloud `dir/name` in-process and returns the error message, which
/// must name the file.
fn cloud_error(dir: &Path, name: &str, bytes: &[u8]) -> String {
    let path = dir.join(name);
    std::fs::write(&path, bytes).unwrap();
    let e = commonrep_data::PointCloud::load(&path)
        .expect_err("a hostile cloud must not load")
        .to_string();
    assert!(e.contains(name), "error does not name {name}: {e}");
    e
}

/// A PCD header of x, y, z, intensity as `f32` (16-byte records).
fn pcd_header(width: &str, height: &str, points: Option<&str>, data: &str) -> String {
    let points = points.map(|p| format!("POINTS {p}\n")).unwrap_or_default();
    format!(
        "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH {width}\nHEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\n{points}DATA {data}\n"
    )
}

/// A PCD `binary_compressed` file: the header, then compressed and uncompressed sizes (u32 LE)
/// and `lzf` (which may lie about both).
fn compressed_pcd(header: &str, compressed: u32, uncompressed: u32, lzf: &[u8]) -> Vec<u8> {
    let mut bytes = header.as_bytes().to_vec();
    bytes.extend_from_slice(&compressed.to_le_bytes());
    bytes.extend_from_slice(&uncompressed.to_le_bytes());
    bytes.extend_from_slice(lzf);
    bytes
}

#[test]
fn pcd_binary_compressed_with_huge_width_and_height() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // The reported file: 2e9 x 2e9 points of 16 bytes overflow any size.
    let lzf = [3u8, 0, 0, 0, 0];
    let header = pcd_header(
        "2000000000",
        "2000000000",
        Some("4000000000000000000"),
        "binary_compressed",
    );
    let e = cloud_error(d, "huge.pcd", &compressed_pcd(&header, 5, 16, &lzf));
    assert!(
        e.contains("header claims 4000000000000000000 points of 16 bytes"),
        "{e}"
    );
    // Without POINTS the product itself is the count; beyond 64 bits it overflows.
    let header = pcd_header("2000000000", "2000000000", None, "binary_compressed");
    let e = cloud_error(d, "nopoints.pcd", &compressed_pcd(&header, 5, 16, &lzf));
    assert!(
        e.contains("header claims 4000000000000000000 points"),
        "{e}"
    );
    let header = pcd_header("8589934592", "8589934592", None, "binary_compressed");
    let e = cloud_error(d, "overflow.pcd", &compressed_pcd(&header, 5, 16, &lzf));
    assert!(
        e.contains("overflow") && e.contains("WIDTH 8589934592 x HEIGHT 8589934592"),
        "{e}"
    );
    // WIDTH x HEIGHT must be POINTS.
    let header = pcd_header("2000000000", "2000000000", Some("1"), "binary_compressed");
    let e = cloud_error(d, "mismatch.pcd", &compressed_pcd(&header, 5, 16, &lzf));
    assert!(e.contains("POINTS says 1"), "{e}");
    // A size that fits in memory arithmetic but not under the limit: 100 million points.
    let header = pcd_header("100000000", "1", Some("100000000"), "binary_compressed");
    let e = cloud_error(
        d,
        "limit.pcd",
        &compressed_pcd(&header, 5, 1_600_000_000, &lzf),
    );
    assert!(
        e.contains("1600000000 bytes") && e.contains("limit of 1073741824"),
        "{e}"
    );
    // Under the limit, but more than 5 bytes of LZF can unpack to.
    let header = pcd_header("1000000", "1", Some("1000000"), "binary_compressed");
    let e = cloud_error(
        d,
        "ratio.pcd",
        &compressed_pcd(&header, 5, 16_000_000, &lzf),
    );
    assert!(
        e.contains("5 bytes of LZF data cannot unpack to the 16000000 bytes claimed"),
        "{e}"
    );
    // A compressed size beyond the file.
    let e = cloud_error(
        d,
        "short.pcd",
        &compressed_pcd(&header, 4_000_000_000, 16_000_000, &lzf),
    );
    assert!(
        e.contains("truncated: 4000000000 bytes claimed, 5 present"),
        "{e}"
    );
    // And the binary (uncompressed) encoding with the reported header.
    let header = pcd_header(
        "2000000000",
        "2000000000",
        Some("4000000000000000000"),
        "binary",
    );
    let e = cloud_error(d, "huge_binary.pcd", header.as_bytes());
    assert!(e.contains("more than any file holds"), "{e}");
    // Through the binary: a clean exit with the message, not a panic.
    let header = pcd_header(
        "2000000000",
        "2000000000",
        Some("4000000000000000000"),
        "binary_compressed",
    );
    std::fs::write(d.join("huge.pcd"), compressed_pcd(&header, 5, 16, &lzf)).unwrap();
    project_cloud_fails(d, "huge.pcd", &["header claims 4000000000000000000 points"]);
}

#[test]
fn pcd_ascii_claiming_billions_of_points() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let text = format!(
        "{}1 2 3 0.5\n",
        pcd_header("3000000000", "1", Some("3000000000"), "ascii")
    );
    let e = cloud_error(d, "billions.pcd", text.as_bytes());
    assert!(
        e.contains("header claims 3000000000 points, file holds 1"),
        "{e}"
    );
    // Zero-count fields would read the next field's bytes (or past the record).
    let zero = text.replace("COUNT 1 1 1 1", "COUNT 1 1 1 0");
    let e = cloud_error(d, "zero.pcd", zero.as_bytes());
    assert!(e.contains("bad COUNT `0`"), "{e}");
    // Counts whose record size overflows.
    let wide = text.replace("COUNT 1 1 1 1", "COUNT 1 1 1 18446744073709551615");
    let e = cloud_error(d, "wide.pcd", wide.as_bytes());
    assert!(e.contains("overflow"), "{e}");
    let bad = text.replace("WIDTH 3000000000", "WIDTH -3");
    let e = cloud_error(d, "negative.pcd", bad.as_bytes());
    assert!(e.contains("bad WIDTH `-3`"), "{e}");
    std::fs::write(d.join("billions.pcd"), &text).unwrap();
    project_cloud_fails(
        d,
        "billions.pcd",
        &["header claims 3000000000 points, file holds 1"],
    );
}

#[test]
fn ply_binary_with_maximal_vertex_count() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let ply = |fmt: &str, before: &str, vertices: &str| {
        format!("ply\nformat {fmt} 1.0\n{before}element vertex {vertices}\nproperty float x\nproperty float y\nproperty float z\nend_header\n")
    };
    let mut bytes = ply("binary_little_endian", "", "18446744073709551615").into_bytes();
    for v in [1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0] {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    let e = cloud_error(d, "max.ply", &bytes);
    assert!(
        e.contains("header claims 18446744073709551615 vertices of 12 bytes, file holds 2"),
        "{e}"
    );
    let e = cloud_error(
        d,
        "big.ply",
        &[
            ply("binary_big_endian", "", "1000000000").as_bytes(),
            &[0u8; 24],
        ]
        .concat(),
    );
    assert!(
        e.contains("header claims 1000000000 vertices of 12 bytes, file holds 2"),
        "{e}"
    );
    // Elements before the vertices: a maximal count of property-less instances (once a
    // practically endless loop) and a list whose length is far beyond the data.
    let empty = ply(
        "binary_little_endian",
        "element junk 18446744073709551615\n",
        "1",
    );
    let junk = d.join("junk.ply");
    std::fs::write(&junk, [empty.as_bytes(), &[0u8; 12]].concat()).unwrap();
    // Nothing to read for them, and the one vertex is there: it loads.
    assert_eq!(
        commonrep_data::PointCloud::load(&junk).unwrap().points,
        vec![[0.0; 4]]
    );
    let list = ply(
        "binary_little_endian",
        "element face 1\nproperty list uint double vertex_indices\n",
        "1",
    );
    let e = cloud_error(
        d,
        "list.ply",
        &[list.as_bytes(), &u32::MAX.to_le_bytes(), &[0u8; 12]].concat(),
    );
    assert!(e.contains("truncated"), "{e}");
    let e = cloud_error(
        d,
        "ascii.ply",
        format!("{}1 2 3\n", ply("ascii", "", "18446744073709551615")).as_bytes(),
    );
    assert!(
        e.contains("header claims 18446744073709551615 vertices, file holds 1"),
        "{e}"
    );
    let e = cloud_error(
        d,
        "sum.ply",
        format!(
            "{}1 2 3\n",
            ply(
                "ascii",
                "element a 18446744073709551615\nproperty float w\nelement b 2\nproperty float w\n",
                "1"
            )
        )
        .as_bytes(),
    );
    assert!(e.contains("element counts overflow"), "{e}");
    std::fs::write(d.join("max.ply"), &bytes).unwrap();
    project_cloud_fails(
        d,
        "max.ply",
        &["header claims 18446744073709551615 vertices"],
    );
}

#[test]
fn project_with_a_size_beyond_the_limit_fails_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let drive = write_kitti_fixture(dir.path(), 1);
    // The two reported sizes (an allocation abort and 22 GB); parse_size's unit test has more.
    for size in ["99999999x99999999", "65536x65536"] {
        let depth = dir.path().join("d.png");
        let o = commonrep(&[
            "project",
            "--kitti-raw",
            drive.to_str().unwrap(),
            "--size",
            size,
            "--out",
            depth.to_str().unwrap(),
        ]);
        assert_fails_with(&o, &[size, "limit of 8192 x 8192"]);
        assert!(!depth.exists());
    }
    let synth = dir.path().join("synth");
    let o = commonrep(&[
        "synth",
        "--out",
        synth.to_str().unwrap(),
        "--size",
        "65536x65536",
    ]);
    assert_fails_with(&o, &["65536x65536", "limit of 8192 x 8192"]);
    assert!(!synth.exists());
}

#[test]
fn sizes_beyond_the_limit_in_config_and_generator() {
    use commonrep_data::camera::MAX_IMAGE_SIDE;
    assert_eq!(MAX_IMAGE_SIDE, 8192);
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(tiny_config(dir.path(), "double_siamese", 1)).unwrap();
    for (from, to, key) in [
        ("width = 64\n", "width = 65536\n", "`data.width`"),
        ("height = 32\n", "height = 16384\n", "`data.height`"),
    ] {
        assert!(text.contains(from));
        let e = commonrep_train::config::TrainConfig::from_toml_str(&text.replace(from, to), &[])
            .expect_err("an oversized network must be refused")
            .to_string();
        assert!(e.contains(key) && e.contains("limit of 8192"), "{e}");
    }
    let config = commonrep_data::synth::SynthConfig {
        width: 65536,
        height: 65536,
        ..Default::default()
    };
    let e = config.validate().unwrap_err().to_string();
    assert!(
        e.contains("65536x65536") && e.contains("limit of 8192"),
        "{e}"
    );
}

#[test]
fn a_local_map_without_scans_or_too_wide_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(tiny_config(dir.path(), "common_edges", 1)).unwrap();
    for (table, needle) in [
        (
            "[data.local_map]\nown_scan = false\n",
            "`data.local_map.own_scan`",
        ),
        ("[data.local_map]\nradius = 9\n", "`data.local_map.radius`"),
        ("[data.local_map]\nradius = 1\nscans = 2\n", "scans"),
    ] {
        let e =
            commonrep_train::config::TrainConfig::from_toml_str(&format!("{text}\n{table}"), &[])
                .expect_err(table)
                .to_string();
        assert!(e.contains(needle), "{table}: {e}");
    }
    let ok = format!("{text}\n[data.local_map]\nradius = 1\nown_scan = false\n");
    let config = commonrep_train::config::TrainConfig::from_toml_str(&ok, &[]).unwrap();
    assert_eq!(config.data.local_map.radius, 1);
    assert!(!config.data.local_map.own_scan);
}

/// CRC-32 (PNG's, ISO-HDLC) for hand-made chunks.
fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in bytes {
        crc ^= b as u32;
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xEDB8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

/// A PNG whose header claims `width` x `height` 16-bit grey pixels, with a token IDAT.
fn hostile_png(width: u32, height: u32) -> Vec<u8> {
    let chunk = |kind: &[u8], data: &[u8]| {
        let mut c = (data.len() as u32).to_be_bytes().to_vec();
        let body = [kind, data].concat();
        c.extend_from_slice(&body);
        c.extend_from_slice(&crc32(&body).to_be_bytes());
        c
    };
    let mut ihdr = width.to_be_bytes().to_vec();
    ihdr.extend_from_slice(&height.to_be_bytes());
    ihdr.extend_from_slice(&[16, 0, 0, 0, 0]);
    [
        b"\x89PNG\r\n\x1a\n".to_vec(),
        chunk(b"IHDR", &ihdr),
        chunk(b"IDAT", &[0x78, 0x9c, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01]),
        chunk(b"IEND", &[]),
    ]
    .concat()
}

#[test]
fn image_headers_beyond_the_size_limit() {
    let dir = tempfile::tempdir().unwrap();
    for (w, h) in [(2_000_000_000, 2_000_000_000), (100_000, 1), (1, 9000)] {
        let path = dir.path().join(format!("depth_{w}x{h}.png"));
        std::fs::write(&path, hostile_png(w, h)).unwrap();
        let e = commonrep_data::image_io::load_depth_png16(&path)
            .expect_err("a hostile PNG must not load")
            .to_string();
        assert!(
            e.contains(&format!("depth_{w}x{h}.png")) && e.contains("limit of 8192"),
            "{e}"
        );
    }
    // A camera image beyond the limit, and a calibration claiming one.
    let drive = write_kitti_fixture(dir.path(), 1);
    let png = drive.join("image_02/data/0000000000.png");
    std::fs::write(&png, hostile_png(100_000, 100_000)).unwrap();
    project_fails(
        &drive,
        &dir.path().join("out"),
        &[],
        &["0000000000.png", "100000x100000", "limit of 8192"],
    );
    let calib = dir.path().join("calib_cam_to_cam.txt");
    let text = std::fs::read_to_string(&calib).unwrap();
    std::fs::write(
        &calib,
        text.replace("S_rect_02: 64 32", "S_rect_02: 64 4000000000"),
    )
    .unwrap();
    project_fails(
        &drive,
        &dir.path().join("out"),
        &[],
        &["calib_cam_to_cam.txt", "`S_rect_02`", "limit of 8192"],
    );
}

// Inputs from the fuzzing of issue 14 (fuzz/README.md).

/// `calib_cam_to_cam.txt` whose values are each finite but whose camera offset `K^-1 p4`
/// overflows (a focal length of 1e-150 under an offset of 1e300): it used to load and give an
/// infinite camera_from_lidar, which then poisoned every projection. Found by a hand-made input
/// to the `calib_cam_to_cam` target's finiteness check, not by the fuzzer's own mutations.
#[test]
fn calibration_that_overflows_to_an_infinite_transform() {
    use commonrep_data::calib::{KittiOdometryCalibration, KittiRawCalibration};
    let dir = tempfile::tempdir().unwrap();
    let p = |c: usize| {
        if c == 0 {
            "1e-150 0 50 1e300 0 1e-150 20 0 0 0 1 0"
        } else {
            "100 0 50 0 0 100 20 0 0 0 1 0"
        }
    };
    let mut c2c = String::new();
    for c in 0..4 {
        c2c += &format!("P_rect_0{c}: {}\nS_rect_0{c}: 96 40\n", p(c));
    }
    c2c += "R_rect_00: 1 0 0 0 1 0 0 0 1\n";
    std::fs::write(dir.path().join("calib_cam_to_cam.txt"), &c2c).unwrap();
    std::fs::write(
        dir.path().join("calib_velo_to_cam.txt"),
        "R: 1 0 0 0 1 0 0 0 1\nT: 0 0 0\n",
    )
    .unwrap();
    let calib = KittiRawCalibration::load(dir.path()).unwrap();
    let e = calib.camera_from_lidar(0).unwrap_err().to_string();
    assert!(
        e.contains("calib_cam_to_cam.txt") && e.contains("P_rect_00") && e.contains("not finite"),
        "{e}"
    );
    // Finite parts that sum to infinity: the offset of camera 1 plus a huge Velodyne translation.
    std::fs::write(
        dir.path().join("calib_velo_to_cam.txt"),
        "R: 1 0 0 0 1 0 0 0 1\nT: 1.7e308 0 0\n",
    )
    .unwrap();
    let c2c = c2c.replace(p(0), "1 0 50 1.7e308 0 1 20 0 0 0 1 0");
    std::fs::write(dir.path().join("calib_cam_to_cam.txt"), &c2c).unwrap();
    let calib = KittiRawCalibration::load(dir.path()).unwrap();
    let e = calib.camera_from_lidar(0).unwrap_err().to_string();
    assert!(
        e.contains("calib_velo_to_cam.txt")
            && e.contains("camera_from_lidar of camera 0 is not finite"),
        "{e}"
    );

    let odo = dir.path().join("calib.txt");
    let mut text = String::new();
    for c in 0..4 {
        text += &format!("P{c}: {}\n", p(c));
    }
    text += "Tr: 1 0 0 0 0 1 0 0 0 0 1 0\n";
    std::fs::write(&odo, text).unwrap();
    let calib = KittiOdometryCalibration::load(&odo).unwrap();
    let e = calib.camera_from_lidar(0).unwrap_err().to_string();
    assert!(
        e.contains("calib.txt") && e.contains("P0") && e.contains("not finite"),
        "{e}"
    );
}
