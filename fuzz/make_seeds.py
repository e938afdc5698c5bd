#!/usr/bin/env python3
"""Writes the seed corpus, fuzz/seeds/<target>/, of small synthetic valid files (and a few
near-misses). Run from anywhere: `python3 fuzz/make_seeds.py`. No KITTI data: every value here
is made up. The PNGs are encoded by hand (zlib + CRC) with the layouts the project writes."""
import os, shutil, struct, zlib

ROOT = os.path.dirname(os.path.abspath(__file__))
SEEDS = os.path.join(ROOT, "seeds")
CONFIGS = os.path.join(ROOT, "..", "configs")


def put(target, name, data):
    d = os.path.join(SEEDS, target)
    os.makedirs(d, exist_ok=True)
    if isinstance(data, str):
        data = data.encode()
    with open(os.path.join(d, name), "wb") as f:
        f.write(data)


POINTS = [(1.0, 2.0, 3.0, 0.5), (-4.0, 5.5, 6.0, 0.25), (10.0, -1.0, 0.5, 1.0)]

# --- KITTI .bin
put("kitti_bin", "three.bin", b"".join(struct.pack("<4f", *p) for p in POINTS))
put("kitti_bin", "one.bin", struct.pack("<4f", 0.0, 0.0, 1.0, 0.0))

# --- PCD
def pcd_header(data, fields="x y z intensity", size="4 4 4 4", ty="F F F F", count="1 1 1 1", n=3):
    return (f"# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {fields}\nSIZE {size}\n"
            f"TYPE {ty}\nCOUNT {count}\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n")

put("pcd", "ascii.pcd", pcd_header("ascii") + "".join("%g %g %g %g\n" % p for p in POINTS))
put("pcd", "binary.pcd", pcd_header("binary").encode() + b"".join(struct.pack("<4f", *p) for p in POINTS))
# Mixed types and a COUNT > 1 field, binary.
mixed = pcd_header("binary", "x y z rgb normal", "8 8 8 4 4", "F F F U F", "1 1 1 1 3").encode()
for p in POINTS:
    mixed += struct.pack("<3dI3f", p[0], p[1], p[2], 0xFF8800, 0, 0, 1)
put("pcd", "binary_mixed.pcd", mixed)
def lzf_literal(raw):
    out = b""
    for i in range(0, len(raw), 32):
        chunk = raw[i:i + 32]
        out += bytes([len(chunk) - 1]) + chunk
    return out
cols = b"".join(struct.pack("<f", p[f]) for f in range(4) for p in POINTS)
lz = lzf_literal(cols)
put("pcd", "compressed.pcd", pcd_header("binary_compressed").encode() + struct.pack("<II", len(lz), len(cols)) + lz)
# A back reference: 8 equal points (literal run of one point, then copies).
one = struct.pack("<f", 2.0) * 8
cols2 = one * 3
# literal 4 bytes, then a back reference (distance 4) of 92 bytes: len field 7 + extra 83.
lz2 = bytes([3]) + one[:4] + bytes([(7 << 5) | 0, 92 - 2 - 7, 3])
put("pcd", "compressed_backref.pcd",
    pcd_header("binary_compressed", "x y z", "4 4 4", "F F F", "1 1 1", 8).encode()
    + struct.pack("<II", len(lz2), len(cols2)) + lz2)

# --- PLY
def ply_header(fmt):
    return (f"ply\nformat {fmt} 1.0\ncomment synthetic\nelement vertex {len(POINTS)}\nproperty float x\n"
            "property float y\nproperty double z\nproperty uchar red\nproperty float intensity\n"
            "element face 1\nproperty list uchar int vertex_indices\nend_header\n")
put("ply", "ascii.ply", ply_header("ascii") + "".join("%g %g %g 7 %g\n" % p for p in POINTS) + "3 0 1 2\n")
for fmt, e in [("binary_little_endian", "<"), ("binary_big_endian", ">")]:
    b = ply_header(fmt).encode()
    for p in POINTS:
        b += struct.pack(e + "ffdBf", p[0], p[1], p[2], 7, p[3])
    b += struct.pack(e + "B3i", 3, 0, 1, 2)
    put("ply", fmt + ".ply", b)
# An element before the vertices, with a list (binary walk).
b = ("ply\nformat binary_little_endian 1.0\nelement camera 1\nproperty list uchar float k\n"
     "element vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n").encode()
b += struct.pack("<B2f", 2, 1.0, 2.0) + struct.pack("<6f", 1, 2, 3, 4, 5, 6)
put("ply", "element_before_vertex.ply", b)

# --- calibration (made-up values, KITTI's layout)
def row(vals):
    return " ".join("%.6e" % v for v in vals)
P = lambda tx: [700.0, 0, 600.0, tx, 0, 700.0, 180.0, 0, 0, 0, 1, 0]
c2c = "calib_time: 01-Jan-2000 00:00:00\ncorner_dist: 9.950000e-02\n"
for c in range(4):
    c2c += f"S_0{c}: {row([1392, 512])}\nK_0{c}: {row([900, 0, 690, 0, 900, 240, 0, 0, 1])}\n"
    c2c += f"D_0{c}: {row([-0.37, 0.2, 0.001, 0.0, -0.07])}\nR_0{c}: {row([1, 0, 0, 0, 1, 0, 0, 0, 1])}\n"
    c2c += f"T_0{c}: {row([-0.5 * c, 0, 0])}\nS_rect_0{c}: {row([1242, 375])}\n"
    c2c += f"R_rect_0{c}: {row([0.99998, 0.0059, -0.0027, -0.0059, 0.99998, -0.0005, 0.0027, 0.0005, 1.0])}\n"
    c2c += f"P_rect_0{c}: {row(P(-300.0 * c))}\n"
put("calib_cam_to_cam", "valid.txt", c2c)
put("calib_cam_to_cam", "small.txt", "".join(
    f"P_rect_0{c}: 100 0 50 0 0 100 20 0 0 0 1 0\nS_rect_0{c}: 96 40\n" for c in range(4)) + "R_rect_00: 1 0 0 0 1 0 0 0 1\n")
v2c = ("calib_time: 01-Jan-2000 00:00:00\nR: 0 -1 0 0 0 -1 1 0 0\nT: 0.0 -0.08 -0.27\n"
       "delta_f: 0 0\ndelta_c: 0 0\n")
put("calib_velo_to_cam", "valid.txt", v2c)
put("calib_velo_to_cam", "identity.txt", "R: 1 0 0 0 1 0 0 0 1\nT: 0 0 0\n")
put("calib_imu_to_velo", "valid.txt", "calib_time: 01-Jan-2000 00:00:00\nR: 1 0.0008 -0.002 -0.0008 1 -0.0002 0.002 0.0002 1\nT: -0.8 0.3 -0.8\n")
put("calib_imu_to_velo", "identity.txt", "R: 1 0 0 0 1 0 0 0 1\nT: 0 0 0\n")
odo = "".join(f"P{c}: {row(P(-350.0 * c))}\n" for c in range(4))
put("odometry_calib", "valid.txt", odo + "Tr: " + row([0, -1, 0, 0, 0, 0, -1, -0.08, 1, 0, 0, -0.27]) + "\n")
put("odometry_calib", "old_name.txt", odo + "Tr_velo_to_cam: " + row([1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0]) + "\n")

# --- OXTS, times, poses
ox = [49.0, 8.4, 110.0, 0.01, -0.02, 1.5, 1.0, 2.0, 3.0, 0.1, 0.0, 0.1, 0.2, 9.8, 0.0, 0.0, 9.8,
      0.0, 0.0, 0.01, 0.0, 0.0, 0.01, 0.5, 0.02, 4, 10, 4, 4, 0]
put("oxts", "record.txt", " ".join("%g" % v for v in ox) + "\n")
ox2 = list(ox); ox2[0] += 1e-4; ox2[5] = -3.0
put("oxts", "two_records.txt", " ".join("%g" % v for v in ox) + "\n" + " ".join("%g" % v for v in ox2) + "\n")
put("odometry_times", "times.txt", "0.000000e+00\n1.036224e-01\n2.072453e-01\n")
put("odometry_times", "timestamps.txt", "2000-01-01 13:02:25.964389445\n2000-01-01 13:02:26.068000000\n")
pose = lambda t: row([1, 0, 0, t, 0, 1, 0, 0, 0, 0, 1, 2 * t])
put("odometry_poses", "poses.txt", "\n".join(pose(t) for t in (0.0, 0.5, 1.25)) + "\n")
put("odometry_poses", "rotated.txt", row([0, -1, 0, 1, 1, 0, 0, 2, 0, 0, 1, 3]) + "\n")

# --- manifest (the files it names exist in the target's folder)
man = '''name = "synthetic"
[[camera]]
model = "fisheye"
width = 640
height = 400
fx = 210.0
fy = 210.0
cx = 320.0
cy = 200.0
distortion = [0.05, -0.01, 0.0, 0.0]
[[camera]]
model = "pinhole"
width = 640
height = 400
fx = 400.0
fy = 400.0
cx = 320.0
cy = 200.0
[[lidar]]
name = "front"
camera_from_lidar = { translation = [0.0, -0.2, 0.3], rotation = [[0, -1, 0], [0, 0, -1], [1, 0, 0]] }
[[lidar]]
name = "rear"
camera_from_lidar = { translation = [0.0, 0.0, -1.0], quaternion = [0.5, -0.5, 0.5, -0.5] }
[[frame]]
timestamp = 0.0
images = ["images/000000.png", "cam1/000000.png"]
clouds = ["front/000000.pcd", "rear/000000.bin"]
world_from_camera = { translation = [0, 0, 0], quaternion = [1, 0, 0, 0] }
[[frame]]
timestamp = 0.1
images = ["images/000001.png", "cam1/000000.png"]
clouds = ["front/000001.pcd", "rear/000000.bin"]
world_from_camera = { translation = [0, 0, 1.0], rotation = [[1, 0, 0], [0, 1, 0], [0, 0, 1]] }
'''
put("manifest", "two_cameras.toml", man)
put("manifest", "minimal.toml", '''[[camera]]
model = "pinhole"
width = 64
height = 32
fx = 50.0
fy = 50.0
cx = 32.0
cy = 16.0
[[lidar]]
name = "front"
camera_from_lidar = { translation = [0, 0, 0], quaternion = [1, 0, 0, 0] }
[[frame]]
images = ["images/000000.png"]
clouds = ["front/000000.pcd"]
''')

# --- training configs: the project's own, and one with overrides after a NUL
for name in sorted(os.listdir(CONFIGS)):
    if name.endswith(".toml"):
        put("train_config", name, open(os.path.join(CONFIGS, name), "rb").read())
put("train_config", "quickstart_with_overrides.toml",
    open(os.path.join(CONFIGS, "quickstart.toml")).read() + "\0training.steps=7\nmodel.channels=[8, 16]\ndata.augment.crop=[64, 32]\n")

# --- checkpoint state.toml (what checkpoint::save writes)
put("checkpoint_state", "state.toml", '''step = 120

[model]
architecture = "common_edges"
channels = [16, 32, 64]
kernel_size = 3
batch_norm = true
skip_connections = true
transposed_convolution = false
''')
put("checkpoint_state", "minimal.toml", 'step = 0\n[model]\narchitecture = "double_siamese"\nchannels = [8]\n')

# --- PNGs
def png(width, height, bit_depth, colour, rows, interlace=0, palette=None):
    def chunk(kind, body):
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF)
    raw = b"".join(b"\0" + r for r in rows)
    out = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, bit_depth, colour, 0, 0, interlace))
    if palette:
        out += chunk(b"PLTE", palette)
    return out + chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b"")

W, H = 8, 4
depth_rows = [b"".join(struct.pack(">H", (x * 97 + y * 1000) if (x + y) % 3 else 0) for x in range(W)) for y in range(H)]
put("depth_png16", "depth.png", png(W, H, 16, 0, depth_rows))
put("depth_png16", "grey8.png", png(W, H, 8, 0, [bytes((x * 30 + y) % 256 for x in range(W)) for y in range(H)]))
rgb_rows = [bytes(v for x in range(W) for v in (x * 30, y * 60, 128)) for y in range(H)]
put("image_rgb", "rgb8.png", png(W, H, 8, 2, rgb_rows))
put("image_rgb", "grey8.png", png(W, H, 8, 0, [bytes((x * 30 + y) % 256 for x in range(W)) for y in range(H)]))
put("image_rgb", "rgba8.png", png(W, H, 8, 6, [bytes(v for x in range(W) for v in (x * 30, y * 60, 128, 200)) for y in range(H)]))
put("image_rgb", "grey_alpha8.png", png(W, H, 8, 4, [bytes(v for x in range(W) for v in (x * 30, 255)) for y in range(H)]))
put("image_rgb", "palette.png", png(W, H, 8, 3, [bytes(x % 4 for x in range(W)) for y in range(H)], palette=bytes(range(12))))
put("image_rgb", "interlaced.png", png(W, H, 8, 2, rgb_rows, interlace=1))
put("image_rgb", "depth16.png", png(W, H, 16, 0, depth_rows))
