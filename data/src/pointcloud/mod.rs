//! Point clouds and their file formats: KITTI `.bin`, PCD (ascii, binary, binary_compressed) and
//! PLY (ascii, binary little and big endian).
//!
//! The PCD and PLY readers are our own rather than a crate's: the crates on offer (`pcd-rs`,
//! `ply-rs`) either go unmaintained or return generic records we would still have to validate
//! field by field, and we need every failure to name the file and the problem (docs/architecture.md, "Errors")
//! and to read clouds in the one layout projection wants. Both formats are small.

use std::path::Path;

use crate::error::{DataError, Result};

/// A point cloud in its sensor's frame: x, y, z in metres and reflectance (0 if the file has
/// none), packed as KITTI's `.bin` is so a scan loads with one copy.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointCloud {
    /// One `[x, y, z, reflectance]` per point, in the file's order.
    pub points: Vec<[f32; 4]>,
}

/// Bytes per point of a KITTI `.bin` scan: four little-endian `f32`.
const KITTI_BIN_POINT_BYTES: usize = 16;

/// The most bytes a PCD `binary_compressed` body may unpack to (1 GiB, some 67 million points of
/// x, y, z, intensity): the header's claim is checked against this before anything is
/// allocated, besides against what the compressed bytes present can expand to.
pub const MAX_PCD_DECOMPRESSED_BYTES: usize = 1 << 30;

/// The most output bytes LZF makes of one input byte: a back reference of 264 bytes takes 3.
const LZF_MAX_EXPANSION: usize = 88;

/// The position of a point record `[x, y, z, reflectance]` in double precision.
pub fn point_xyz(p: &[f32; 4]) -> nalgebra::Point3<f64> {
    nalgebra::Point3::new(p[0] as f64, p[1] as f64, p[2] as f64)
}

impl PointCloud {
    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether the cloud has no points.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Reads any supported format, chosen by the file extension.
    pub fn load(path: &Path) -> Result<Self> {
        let ext = path
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase())
            .unwrap_or_default();
        match ext.as_str() {
            "bin" => Self::load_kitti_bin(path),
            "pcd" => Self::load_pcd(path),
            "ply" => Self::load_ply(path),
            _ => Err(DataError::invalid(
                path,
                "unknown point-cloud format (expected .bin, .pcd or .ply)",
            )),
        }
    }

    /// Reads a KITTI Velodyne scan.
    pub fn load_kitti_bin(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| DataError::io(path, e))?;
        Self::from_kitti_bin_bytes(path, &bytes)
    }

    /// Parses the bytes of a KITTI Velodyne scan; `path` only names the file in errors.
    pub fn from_kitti_bin_bytes(path: &Path, bytes: &[u8]) -> Result<Self> {
        if !bytes.len().is_multiple_of(KITTI_BIN_POINT_BYTES) {
            return Err(DataError::invalid(
                path,
                format!(
                    "size {} bytes is not a multiple of {KITTI_BIN_POINT_BYTES} (x, y, z, reflectance as f32)",
                    bytes.len()
                ),
            ));
        }
        let points = bytes
            .chunks_exact(KITTI_BIN_POINT_BYTES)
            .map(|c| {
                let f = |i: usize| f32::from_le_bytes([c[i], c[i + 1], c[i + 2], c[i + 3]]);
                [f(0), f(4), f(8), f(12)]
            })
            .collect();
        PointCloud { points }.validated(path)
    }

    /// The scan in KITTI `.bin` layout.
    pub fn to_kitti_bin_bytes(&self) -> Vec<u8> {
        self.points
            .iter()
            .flat_map(|p| p.iter().flat_map(|v| v.to_le_bytes()))
            .collect()
    }

    /// Writes a KITTI `.bin` scan atomically.
    pub fn save_kitti_bin(&self, path: &Path) -> Result<()> {
        crate::image_io::write_atomic(path, &self.to_kitti_bin_bytes())
    }

    /// Rejects empty clouds and non-finite coordinates, naming the first bad point.
    fn validated(self, path: &Path) -> Result<Self> {
        if self.points.is_empty() {
            return Err(DataError::invalid(path, "point cloud is empty"));
        }
        if let Some(i) = self
            .points
            .iter()
            .position(|p| !(p[0].is_finite() && p[1].is_finite() && p[2].is_finite()))
        {
            let p = self.points[i];
            return Err(DataError::invalid(
                path,
                format!("point {i} is not finite: ({}, {}, {})", p[0], p[1], p[2]),
            ));
        }
        Ok(self)
    }

    /// Reads a PCD file (ascii, binary or binary_compressed).
    pub fn load_pcd(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| DataError::io(path, e))?;
        Self::from_pcd_bytes(path, &bytes)
    }

    /// Parses the bytes of a PCD file; `path` only names the file in errors.
    pub fn from_pcd_bytes(path: &Path, bytes: &[u8]) -> Result<Self> {
        pcd::parse(path, bytes)?.validated(path)
    }

    /// Reads a PLY file (ascii or binary, either byte order).
    pub fn load_ply(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| DataError::io(path, e))?;
        Self::from_ply_bytes(path, &bytes)
    }

    /// Parses the bytes of a PLY file; `path` only names the file in errors.
    pub fn from_ply_bytes(path: &Path, bytes: &[u8]) -> Result<Self> {
        ply::parse(path, bytes)?.validated(path)
    }
}

/// Field names that carry reflectance / intensity in the wild.
const INTENSITY_NAMES: [&str; 4] = ["intensity", "reflectance", "i", "remission"];

/// A scalar type of a binary point-cloud field.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    I64,
    U64,
    F32,
    F64,
}

impl Scalar {
    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::I64 | Scalar::U64 | Scalar::F64 => 8,
        }
    }

    /// Reads one value; `bytes` holds at least `size()` bytes.
    fn read(self, bytes: &[u8], little_endian: bool) -> f64 {
        macro_rules! get {
            ($t:ty, $n:expr) => {{
                let mut a = [0u8; $n];
                a.copy_from_slice(&bytes[..$n]);
                if little_endian {
                    <$t>::from_le_bytes(a) as f64
                } else {
                    <$t>::from_be_bytes(a) as f64
                }
            }};
        }
        match self {
            Scalar::I8 => bytes[0] as i8 as f64,
            Scalar::U8 => bytes[0] as f64,
            Scalar::I16 => get!(i16, 2),
            Scalar::U16 => get!(u16, 2),
            Scalar::I32 => get!(i32, 4),
            Scalar::U32 => get!(u32, 4),
            Scalar::I64 => get!(i64, 8),
            Scalar::U64 => get!(u64, 8),
            Scalar::F32 => get!(f32, 4),
            Scalar::F64 => get!(f64, 8),
        }
    }
}

/// Where x, y, z and (optionally) intensity sit among a record's fields.
struct XyzFields<T> {
    x: T,
    y: T,
    z: T,
    intensity: Option<T>,
}

fn find_xyz<T: Copy>(path: &Path, names: &[(String, T)]) -> Result<XyzFields<T>> {
    let find = |n: &str| names.iter().find(|(name, _)| name == n).map(|(_, t)| *t);
    let need = |n: &str| {
        find(n).ok_or_else(|| DataError::invalid(path, format!("no `{n}` field in the header")))
    };
    Ok(XyzFields {
        x: need("x")?,
        y: need("y")?,
        z: need("z")?,
        intensity: INTENSITY_NAMES.iter().find_map(|n| find(n)),
    })
}

fn parse_number(path: &Path, line: usize, text: &str) -> Result<f64> {
    text.parse::<f64>()
        .map_err(|_| DataError::parse(path, line, format!("`{text}` is not a number")))
}

/// Splits a file into its text header lines (up to and including the line `is_last` accepts) and
/// the byte offset of the data that follows.
fn split_header<'a>(
    path: &Path,
    bytes: &'a [u8],
    is_last: impl Fn(&str) -> bool,
) -> Result<(Vec<&'a str>, usize)> {
    let mut lines = Vec::new();
    let mut pos = 0;
    while pos < bytes.len() {
        let end = bytes[pos..]
            .iter()
            .position(|&b| b == b'\n')
            .map(|i| pos + i)
            .unwrap_or(bytes.len());
        let line = std::str::from_utf8(&bytes[pos..end])
            .map_err(|_| DataError::parse(path, lines.len() + 1, "header is not text"))?
            .trim_end_matches('\r');
        lines.push(line);
        pos = (end + 1).min(bytes.len());
        if is_last(line.trim()) {
            return Ok((lines, pos));
        }
    }
    Err(DataError::invalid(path, "file ends inside its header"))
}

mod pcd;
mod ply;

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, bytes: &[u8]) -> std::path::PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, bytes).unwrap();
        p
    }

    const EXPECTED: [[f32; 4]; 2] = [[1.0, 2.0, 3.0, 0.5], [-4.0, 5.5, 6.0, 0.25]];

    #[test]
    fn kitti_bin_round_trip_and_errors() {
        let dir = tempfile::tempdir().unwrap();
        let cloud = PointCloud {
            points: EXPECTED.to_vec(),
        };
        let p = dir.path().join("a.bin");
        cloud.save_kitti_bin(&p).unwrap();
        assert_eq!(PointCloud::load(&p).unwrap(), cloud);

        let bad = write(dir.path(), "short.bin", &[0u8; 20]);
        let e = PointCloud::load(&bad).unwrap_err().to_string();
        assert!(
            e.contains("short.bin") && e.contains("multiple of 16"),
            "{e}"
        );
        let empty = write(dir.path(), "empty.bin", &[]);
        assert!(PointCloud::load(&empty)
            .unwrap_err()
            .to_string()
            .contains("empty"));
        let mut nan = Vec::new();
        for v in [1.0f32, f32::NAN, 0.0, 0.0] {
            nan.extend_from_slice(&v.to_le_bytes());
        }
        let nan = write(dir.path(), "nan.bin", &nan);
        let e = PointCloud::load(&nan).unwrap_err().to_string();
        assert!(
            e.contains("nan.bin") && e.contains("point 0 is not finite"),
            "{e}"
        );
    }

    #[test]
    fn pcd_ascii_binary_compressed() {
        let dir = tempfile::tempdir().unwrap();
        let header = |data: &str| {
            format!("# .PCD v0.7\nVERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA {data}\n")
        };
        let ascii = format!("{}1 2 3 0.5\n-4 5.5 6 0.25\n", header("ascii"));
        let p = write(dir.path(), "a.pcd", ascii.as_bytes());
        assert_eq!(PointCloud::load(&p).unwrap().points, EXPECTED.to_vec());

        let mut bin = header("binary").into_bytes();
        for pt in EXPECTED {
            for v in pt {
                bin.extend_from_slice(&v.to_le_bytes());
            }
        }
        let p = write(dir.path(), "b.pcd", &bin);
        assert_eq!(PointCloud::load(&p).unwrap().points, EXPECTED.to_vec());

        // binary_compressed with an all-literal LZF stream of the column-major data.
        let mut columns = Vec::new();
        for f in 0..4 {
            for pt in EXPECTED {
                columns.extend_from_slice(&pt[f].to_le_bytes());
            }
        }
        let mut lzf = Vec::new();
        for chunk in columns.chunks(32) {
            lzf.push((chunk.len() - 1) as u8);
            lzf.extend_from_slice(chunk);
        }
        let mut comp = header("binary_compressed").into_bytes();
        comp.extend_from_slice(&(lzf.len() as u32).to_le_bytes());
        comp.extend_from_slice(&(columns.len() as u32).to_le_bytes());
        comp.extend_from_slice(&lzf);
        let p = write(dir.path(), "c.pcd", &comp);
        assert_eq!(PointCloud::load(&p).unwrap().points, EXPECTED.to_vec());

        let truncated = write(dir.path(), "t.pcd", &bin[..bin.len() - 3]);
        let e = PointCloud::load(&truncated).unwrap_err().to_string();
        assert!(
            e.contains("t.pcd") && e.contains("binary data holds"),
            "{e}"
        );
        let bad = format!("{}1 2 x 0.5\n-4 5.5 6 0.25\n", header("ascii"));
        let p = write(dir.path(), "bad.pcd", bad.as_bytes());
        let e = PointCloud::load(&p).unwrap_err().to_string();
        assert!(
            e.contains("bad.pcd") && e.contains("line 12") && e.contains("`x`"),
            "{e}"
        );
        let noz = ascii.replace("FIELDS x y z", "FIELDS x y w");
        let p = write(dir.path(), "noz.pcd", noz.as_bytes());
        assert!(PointCloud::load(&p)
            .unwrap_err()
            .to_string()
            .contains("no `z` field"));
    }

    #[test]
    fn lzf_back_reference() {
        // Literal "ab", then a back reference of length 4 at distance 2: "ababab".
        let input = [1u8, b'a', b'b', (2 << 5) as u8, 1];
        assert_eq!(pcd::lzf_decompress(&input, 6).unwrap(), b"ababab");
        assert!(pcd::lzf_decompress(&[(2 << 5) as u8, 9], 4).is_none());
    }

    #[test]
    fn ply_ascii_and_binary() {
        let dir = tempfile::tempdir().unwrap();
        let header = |fmt: &str| {
            format!("ply\nformat {fmt} 1.0\ncomment test\nelement vertex 2\nproperty float x\nproperty float y\nproperty double z\nproperty uchar red\nproperty float intensity\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n")
        };
        let ascii = format!("{}1 2 3 255 0.5\n-4 5.5 6 0 0.25\n", header("ascii"));
        let p = write(dir.path(), "a.ply", ascii.as_bytes());
        assert_eq!(PointCloud::load(&p).unwrap().points, EXPECTED.to_vec());

        for (fmt, le) in [("binary_little_endian", true), ("binary_big_endian", false)] {
            let mut bin = header(fmt).into_bytes();
            for pt in EXPECTED {
                let f = |v: f32| if le { v.to_le_bytes() } else { v.to_be_bytes() };
                bin.extend_from_slice(&f(pt[0]));
                bin.extend_from_slice(&f(pt[1]));
                let z = pt[2] as f64;
                bin.extend_from_slice(&if le { z.to_le_bytes() } else { z.to_be_bytes() });
                bin.push(7);
                bin.extend_from_slice(&f(pt[3]));
            }
            let p = write(dir.path(), "b.ply", &bin);
            assert_eq!(
                PointCloud::load(&p).unwrap().points,
                EXPECTED.to_vec(),
                "{fmt}"
            );
            let p = write(dir.path(), "t.ply", &bin[..bin.len() - 1]);
            let e = PointCloud::load(&p).unwrap_err().to_string();
            assert!(e.contains("t.ply") && e.contains("truncated"), "{e}");
        }
        let p = write(
            dir.path(),
            "x.ply",
            b"plyx\nformat ascii 1.0\nelement vertex 1\nproperty blob x\nend_header\n",
        );
        let e = PointCloud::load(&p).unwrap_err().to_string();
        assert!(
            e.contains("x.ply") && e.contains("line 4") && e.contains("blob"),
            "{e}"
        );
        let p = write(
            dir.path(),
            "h.ply",
            b"ply\nformat ascii 1.0\nelement vertex 1\n",
        );
        assert!(PointCloud::load(&p)
            .unwrap_err()
            .to_string()
            .contains("ends inside its header"));
    }
}
