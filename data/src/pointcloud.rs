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
    pub fn len(&self) -> usize {
        self.points.len()
    }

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
        if bytes.len() % KITTI_BIN_POINT_BYTES != 0 {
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

    pub fn load_pcd(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| DataError::io(path, e))?;
        Self::from_pcd_bytes(path, &bytes)
    }

    /// Parses the bytes of a PCD file; `path` only names the file in errors.
    pub fn from_pcd_bytes(path: &Path, bytes: &[u8]) -> Result<Self> {
        pcd::parse(path, bytes)?.validated(path)
    }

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

mod pcd {
    use super::*;

    struct Field {
        name: String,
        scalar: Scalar,
        count: usize,
        offset: usize,
    }

    fn scalar(path: &Path, line: usize, ty: &str, size: &str) -> Result<Scalar> {
        Ok(match (ty, size) {
            ("F", "4") => Scalar::F32,
            ("F", "8") => Scalar::F64,
            ("I", "1") => Scalar::I8,
            ("I", "2") => Scalar::I16,
            ("I", "4") => Scalar::I32,
            ("I", "8") => Scalar::I64,
            ("U", "1") => Scalar::U8,
            ("U", "2") => Scalar::U16,
            ("U", "4") => Scalar::U32,
            ("U", "8") => Scalar::U64,
            _ => {
                return Err(DataError::parse(
                    path,
                    line,
                    format!("unsupported field type {ty} of size {size}"),
                ))
            }
        })
    }

    pub(super) fn parse(path: &Path, bytes: &[u8]) -> Result<PointCloud> {
        let (lines, data_start) = split_header(path, bytes, |l| l.starts_with("DATA"))?;
        let mut names = Vec::new();
        let mut sizes = Vec::new();
        let mut types = Vec::new();
        let mut counts = Vec::new();
        let mut points: Option<usize> = None;
        let mut width: Option<usize> = None;
        let mut height: Option<usize> = None;
        let mut data = "";
        for (i, line) in lines.iter().enumerate() {
            let line_no = i + 1;
            let mut words = line.split_whitespace();
            let Some(key) = words.next() else { continue };
            let rest: Vec<&str> = words.collect();
            match key {
                k if k.starts_with('#') => {}
                "VERSION" | "VIEWPOINT" => {}
                "WIDTH" | "HEIGHT" => {
                    let v = rest.first().copied().unwrap_or("");
                    let v = Some(v.parse().map_err(|_| {
                        DataError::parse(path, line_no, format!("bad {key} `{v}`"))
                    })?);
                    if key == "WIDTH" {
                        width = v
                    } else {
                        height = v
                    }
                }
                "FIELDS" => names = rest.iter().map(|s| s.to_string()).collect(),
                "SIZE" => sizes = rest.iter().map(|s| s.to_string()).collect(),
                "TYPE" => types = rest.iter().map(|s| s.to_string()).collect(),
                "COUNT" => {
                    counts = rest
                        .iter()
                        .map(|s| match s.parse::<usize>() {
                            Ok(c) if c > 0 => Ok(c),
                            _ => Err(DataError::parse(path, line_no, format!("bad COUNT `{s}`"))),
                        })
                        .collect::<Result<_>>()?
                }
                "POINTS" => {
                    let n = rest.first().copied().unwrap_or("");
                    points = Some(n.parse().map_err(|_| {
                        DataError::parse(path, line_no, format!("bad POINTS `{n}`"))
                    })?)
                }
                "DATA" => data = rest.first().copied().unwrap_or(""),
                other => {
                    return Err(DataError::parse(
                        path,
                        line_no,
                        format!("unknown PCD header key `{other}`"),
                    ))
                }
            }
        }
        if counts.is_empty() {
            counts = vec![1; names.len()];
        }
        if names.is_empty()
            || sizes.len() != names.len()
            || types.len() != names.len()
            || counts.len() != names.len()
        {
            return Err(DataError::invalid(
                path,
                "FIELDS, SIZE, TYPE and COUNT must name the same number of fields",
            ));
        }
        // Every count in the header is checked arithmetic: a hostile header must not overflow.
        let overflow =
            |what: &str| DataError::invalid(path, format!("header sizes overflow ({what})"));
        let organised = match (width, height) {
            (Some(w), Some(h)) => Some((
                w,
                h,
                w.checked_mul(h)
                    .ok_or_else(|| overflow(&format!("WIDTH {w} x HEIGHT {h}")))?,
            )),
            _ => None,
        };
        let n = match (points, organised) {
            (Some(n), Some((w, h, wh))) if n != wh => {
                return Err(DataError::invalid(
                    path,
                    format!("WIDTH {w} x HEIGHT {h} = {wh} points, but POINTS says {n}"),
                ))
            }
            (Some(n), _) => n,
            (None, Some((_, _, wh))) => wh,
            (None, None) => return Err(DataError::invalid(path, "header has no POINTS line")),
        };
        let mut fields = Vec::new();
        let mut offset = 0usize;
        for i in 0..names.len() {
            let s = scalar(path, 0, &types[i], &sizes[i])?;
            fields.push(Field {
                name: names[i].clone(),
                scalar: s,
                count: counts[i],
                offset,
            });
            offset = s
                .size()
                .checked_mul(counts[i])
                .and_then(|b| offset.checked_add(b))
                .ok_or_else(|| overflow("record size"))?;
        }
        let record = offset;
        // Column index of each field's first value in an ascii line.
        let mut column = 0usize;
        let mut columns = Vec::new();
        for f in &fields {
            columns.push((f.name.clone(), (column, f)));
            column = column
                .checked_add(f.count)
                .ok_or_else(|| overflow("values per line"))?;
        }
        // The bytes `n` records take, when that is a number at all.
        let claimed = |n: usize| {
            n.checked_mul(record).ok_or_else(|| {
                DataError::invalid(
                    path,
                    format!("header claims {n} points of {record} bytes, more than any file holds"),
                )
            })
        };
        let xyz = find_xyz(path, &columns)?;
        let body = &bytes[data_start..];
        let header_lines = lines.len();
        let points = match data {
            "ascii" => {
                let text = std::str::from_utf8(body)
                    .map_err(|_| DataError::invalid(path, "ascii data is not text"))?;
                // A point takes at least one character and a separator per value, so the text
                // bounds the count however many points the header claims.
                let mut pts = Vec::with_capacity(n.min(body.len() / column.saturating_mul(2) + 1));
                for (i, line) in text.lines().enumerate() {
                    let line_no = header_lines + i + 1;
                    if line.trim().is_empty() {
                        continue;
                    }
                    let values: Vec<&str> = line.split_whitespace().collect();
                    if values.len() != column {
                        return Err(DataError::parse(
                            path,
                            line_no,
                            format!("{} values, the header declares {column}", values.len()),
                        ));
                    }
                    let get = |c: usize| parse_number(path, line_no, values[c]);
                    let intensity = match xyz.intensity {
                        Some((c, _)) => get(c)?,
                        None => 0.0,
                    };
                    pts.push([
                        get(xyz.x.0)? as f32,
                        get(xyz.y.0)? as f32,
                        get(xyz.z.0)? as f32,
                        intensity as f32,
                    ]);
                }
                pts
            }
            "binary" => {
                let need = claimed(n)?;
                if body.len() < need {
                    return Err(DataError::invalid(
                        path,
                        format!(
                            "binary data holds {} bytes, {n} points need {need}",
                            body.len()
                        ),
                    ));
                }
                let get = |rec: &[u8], f: &Field| f.scalar.read(&rec[f.offset..], true);
                body[..need]
                    .chunks_exact(record.max(1))
                    .map(|rec| {
                        [
                            get(rec, xyz.x.1) as f32,
                            get(rec, xyz.y.1) as f32,
                            get(rec, xyz.z.1) as f32,
                            xyz.intensity.map_or(0.0, |(_, f)| get(rec, f) as f32),
                        ]
                    })
                    .collect()
            }
            "binary_compressed" => {
                let raw = decompress_lzf_block(path, body, claimed(n)?)?;
                // Compressed PCD stores each field as a column: all x, then all y, ...
                let column_start = |f: &Field| f.offset * n;
                let get = |f: &Field, i: usize| {
                    let at = column_start(f) + i * f.scalar.size() * f.count;
                    f.scalar.read(&raw[at..], true)
                };
                (0..n)
                    .map(|i| {
                        [
                            get(xyz.x.1, i) as f32,
                            get(xyz.y.1, i) as f32,
                            get(xyz.z.1, i) as f32,
                            xyz.intensity.map_or(0.0, |(_, f)| get(f, i) as f32),
                        ]
                    })
                    .collect()
            }
            other => {
                return Err(DataError::invalid(
                    path,
                    format!("unknown DATA encoding `{other}`"),
                ))
            }
        };
        if points.len() != n {
            return Err(DataError::invalid(
                path,
                format!("header claims {n} points, file holds {}", points.len()),
            ));
        }
        Ok(PointCloud { points })
    }

    /// PCD's binary_compressed body: compressed size, uncompressed size (u32 LE), LZF data.
    fn decompress_lzf_block(path: &Path, body: &[u8], expected: usize) -> Result<Vec<u8>> {
        if body.len() < 8 {
            return Err(DataError::invalid(path, "compressed data is truncated"));
        }
        if expected > MAX_PCD_DECOMPRESSED_BYTES {
            return Err(DataError::invalid(
                path,
                format!(
                    "header claims {expected} bytes of point data, more than the limit of {MAX_PCD_DECOMPRESSED_BYTES} for compressed data (MAX_PCD_DECOMPRESSED_BYTES)"
                ),
            ));
        }
        let compressed = u32::from_le_bytes([body[0], body[1], body[2], body[3]]) as usize;
        let uncompressed = u32::from_le_bytes([body[4], body[5], body[6], body[7]]) as usize;
        if uncompressed != expected {
            return Err(DataError::invalid(
                path,
                format!(
                    "compressed data unpacks to {uncompressed} bytes, the header needs {expected}"
                ),
            ));
        }
        let input = body.get(8..8 + compressed).ok_or_else(|| {
            DataError::invalid(
                path,
                format!(
                    "compressed data is truncated: {compressed} bytes claimed, {} present",
                    body.len() - 8
                ),
            )
        })?;
        if uncompressed > compressed.saturating_mul(LZF_MAX_EXPANSION) {
            return Err(DataError::invalid(
                path,
                format!(
                    "{compressed} bytes of LZF data cannot unpack to the {uncompressed} bytes claimed"
                ),
            ));
        }
        lzf_decompress(input, uncompressed)
            .ok_or_else(|| DataError::invalid(path, "compressed data is corrupt (LZF)"))
    }

    /// LZF (liblzf) decompression: literal runs and back references.
    pub(super) fn lzf_decompress(input: &[u8], out_len: usize) -> Option<Vec<u8>> {
        if out_len > input.len().saturating_mul(LZF_MAX_EXPANSION) {
            return None;
        }
        let mut out = Vec::with_capacity(out_len);
        let mut i = 0;
        while i < input.len() {
            let ctrl = input[i] as usize;
            i += 1;
            if ctrl < 32 {
                let run = ctrl + 1;
                out.extend_from_slice(input.get(i..i + run)?);
                i += run;
            } else {
                let mut len = ctrl >> 5;
                if len == 7 {
                    len += *input.get(i)? as usize;
                    i += 1;
                }
                let back = ((ctrl & 0x1f) << 8) + *input.get(i)? as usize + 1;
                i += 1;
                let start = out.len().checked_sub(back)?;
                for k in 0..len + 2 {
                    let b = out[start + k];
                    out.push(b);
                }
            }
            if out.len() > out_len {
                return None;
            }
        }
        (out.len() == out_len).then_some(out)
    }
}

mod ply {
    use super::*;

    enum Property {
        Scalar(String, Scalar),
        List(Scalar, Scalar),
    }

    struct Element {
        name: String,
        count: usize,
        properties: Vec<Property>,
    }

    fn scalar(path: &Path, line: usize, name: &str) -> Result<Scalar> {
        Ok(match name {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => {
                return Err(DataError::parse(
                    path,
                    line,
                    format!("unknown PLY property type `{name}`"),
                ))
            }
        })
    }

    pub(super) fn parse(path: &Path, bytes: &[u8]) -> Result<PointCloud> {
        if !bytes.starts_with(b"ply") {
            return Err(DataError::invalid(path, "not a PLY file (no `ply` magic)"));
        }
        let (lines, data_start) = split_header(path, bytes, |l| l == "end_header")?;
        let mut format = None;
        let mut elements: Vec<Element> = Vec::new();
        for (i, line) in lines.iter().enumerate().skip(1) {
            let line_no = i + 1;
            let words: Vec<&str> = line.split_whitespace().collect();
            match words.as_slice() {
                [] | ["end_header"] => {}
                ["comment", ..] | ["obj_info", ..] => {}
                ["format", f, _version] => format = Some(f.to_string()),
                ["element", name, count] => elements.push(Element {
                    name: name.to_string(),
                    count: count.parse().map_err(|_| {
                        DataError::parse(path, line_no, format!("bad element count `{count}`"))
                    })?,
                    properties: Vec::new(),
                }),
                ["property", "list", count_ty, item_ty, _name] => {
                    let el = elements.last_mut().ok_or_else(|| {
                        DataError::parse(path, line_no, "property before any element")
                    })?;
                    el.properties.push(Property::List(
                        scalar(path, line_no, count_ty)?,
                        scalar(path, line_no, item_ty)?,
                    ));
                }
                ["property", ty, name] => {
                    let s = scalar(path, line_no, ty)?;
                    let el = elements.last_mut().ok_or_else(|| {
                        DataError::parse(path, line_no, "property before any element")
                    })?;
                    el.properties.push(Property::Scalar(name.to_string(), s));
                }
                _ => {
                    return Err(DataError::parse(
                        path,
                        line_no,
                        format!("cannot read header line `{line}`"),
                    ))
                }
            }
        }
        let little_endian = match format.as_deref() {
            Some("ascii") => None,
            Some("binary_little_endian") => Some(true),
            Some("binary_big_endian") => Some(false),
            Some(other) => {
                return Err(DataError::invalid(
                    path,
                    format!("unknown PLY format `{other}`"),
                ))
            }
            None => return Err(DataError::invalid(path, "PLY header has no format line")),
        };
        let vertex_index = elements
            .iter()
            .position(|e| e.name == "vertex")
            .ok_or_else(|| DataError::invalid(path, "PLY file has no vertex element"))?;
        let body = &bytes[data_start..];
        match little_endian {
            None => read_ascii(path, body, &elements, vertex_index, lines.len()),
            Some(le) => read_binary(path, body, &elements, vertex_index, le),
        }
    }

    /// Column of each named vertex property (ascii) or byte offset (binary; lists not allowed).
    fn vertex_columns(props: &[Property]) -> Vec<(String, usize)> {
        props
            .iter()
            .enumerate()
            .filter_map(|(i, p)| match p {
                Property::Scalar(name, _) => Some((name.clone(), i)),
                Property::List(..) => None,
            })
            .collect()
    }

    fn read_ascii(
        path: &Path,
        body: &[u8],
        elements: &[Element],
        vertex_index: usize,
        header_lines: usize,
    ) -> Result<PointCloud> {
        let text = std::str::from_utf8(body)
            .map_err(|_| DataError::invalid(path, "ascii data is not text"))?;
        // One element instance per line; skip the instances of elements before the vertices.
        let skip = elements[..vertex_index]
            .iter()
            .try_fold(0usize, |sum, e| sum.checked_add(e.count))
            .ok_or_else(|| DataError::invalid(path, "element counts overflow"))?;
        let vertex = &elements[vertex_index];
        let cols = find_xyz(path, &vertex_columns(&vertex.properties))?;
        let mut lines = text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty())
            .skip(skip);
        // A vertex takes at least one line of two bytes, so the text bounds the count however
        // many vertices the header claims.
        let mut points = Vec::with_capacity(vertex.count.min(text.len() / 2 + 1));
        for k in 0..vertex.count {
            let (i, line) = lines.next().ok_or_else(|| {
                DataError::invalid(
                    path,
                    format!("header claims {} vertices, file holds {k}", vertex.count),
                )
            })?;
            let line_no = header_lines + i + 1;
            let values: Vec<&str> = line.split_whitespace().collect();
            if values.len() < vertex.properties.len() {
                return Err(DataError::parse(
                    path,
                    line_no,
                    format!(
                        "{} values, the header declares {}",
                        values.len(),
                        vertex.properties.len()
                    ),
                ));
            }
            let get = |c: usize| parse_number(path, line_no, values[c]);
            points.push([
                get(cols.x)? as f32,
                get(cols.y)? as f32,
                get(cols.z)? as f32,
                match cols.intensity {
                    Some(c) => get(c)? as f32,
                    None => 0.0,
                },
            ]);
        }
        Ok(PointCloud { points })
    }

    fn read_binary(
        path: &Path,
        body: &[u8],
        elements: &[Element],
        vertex_index: usize,
        le: bool,
    ) -> Result<PointCloud> {
        let truncated = || DataError::invalid(path, "binary data is truncated");
        let mut pos = 0usize;
        let take = |pos: &mut usize, n: usize| -> Result<&[u8]> {
            let end = pos.checked_add(n).ok_or_else(truncated)?;
            let s = body.get(*pos..end).ok_or_else(truncated)?;
            *pos = end;
            Ok(s)
        };
        // Walk past the elements before the vertices; list properties make their size variable.
        // Every instance of an element with properties takes at least a byte, so the walk ends
        // with the data; one without properties takes none and has nothing to walk.
        for el in elements[..vertex_index]
            .iter()
            .filter(|e| !e.properties.is_empty())
        {
            for _ in 0..el.count {
                for p in &el.properties {
                    match p {
                        Property::Scalar(_, s) => {
                            take(&mut pos, s.size())?;
                        }
                        Property::List(count_ty, item_ty) => {
                            let n = count_ty.read(take(&mut pos, count_ty.size())?, le);
                            if !(n >= 0.0 && n.fract() == 0.0) {
                                return Err(DataError::invalid(
                                    path,
                                    format!("list of {n} items in element `{}`", el.name),
                                ));
                            }
                            // Saturating: a count beyond the data fails as truncated.
                            take(&mut pos, (n as usize).saturating_mul(item_ty.size()))?;
                        }
                    }
                }
            }
        }
        let vertex = &elements[vertex_index];
        let mut offsets = Vec::new();
        let mut record = 0;
        for p in &vertex.properties {
            match p {
                Property::Scalar(name, s) => {
                    offsets.push((name.clone(), (record, *s)));
                    record += s.size();
                }
                Property::List(..) => {
                    return Err(DataError::invalid(
                        path,
                        "vertex element with a list property is not supported",
                    ))
                }
            }
        }
        let f = find_xyz(path, &offsets)?;
        let present = body.len() - pos.min(body.len());
        let data = vertex
            .count
            .checked_mul(record)
            .and_then(|need| body.get(pos..pos.checked_add(need)?))
            .ok_or_else(|| {
                DataError::invalid(
                    path,
                    format!(
                        "binary data is truncated: header claims {} vertices of {record} bytes, file holds {}",
                        vertex.count,
                        present / record
                    ),
                )
            })?;
        let get = |rec: &[u8], (off, s): (usize, Scalar)| s.read(&rec[off..], le) as f32;
        let points = data
            .chunks_exact(record.max(1))
            .map(|rec| {
                [
                    get(rec, f.x),
                    get(rec, f.y),
                    get(rec, f.z),
                    f.intensity.map_or(0.0, |i| get(rec, i)),
                ]
            })
            .collect();
        Ok(PointCloud { points })
    }
}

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
