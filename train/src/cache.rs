//! Prepared frames on disk, so that a data set larger than memory trains with bounded memory:
//! every frame is prepared once (in parallel), written atomically into one file named by a hash
//! of everything that affects it, and read back on demand by the batches. A changed input file,
//! calibration, pose or preparation setting gives another key, so stale frames are never
//! reused; the full key is stored in the file and compared on every read, so a hash collision
//! cannot hand back the wrong frame either.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use nalgebra::{Isometry3, Matrix4};
use rayon::prelude::*;

use commonrep_data::image_io::write_atomic;
use commonrep_data::sampler::{DrawGroup, FrameDraw, FrameId};
use commonrep_data::targets::edge_share;
use commonrep_data::{FrameRange, ImageF32, Sequence};

use crate::data::PreparedFrame;
use crate::error::{Result, TrainError};

const MAGIC: &[u8; 4] = b"CRPF";
/// Bump when preparation or the file layout changes: old files then stop matching.
/// Layout: magic, version, key length, key, edge share (f32), width, height, four images
/// (f32), pose flag and pose, colour flag and for a colour frame (`data.colour`) the red, green
/// and blue planes as 8-bit values (the fitted camera image's own, so exact). The
/// header up to the edge share is all that a freshness check and the edge-share log read.
const FORMAT_VERSION: u32 = 3;
/// Bounds what a damaged header can make a reader allocate.
const MAX_KEY_BYTES: usize = 1 << 16;
const MAX_SIDE: u32 = 1 << 14;

/// 64-bit FNV-1a: stable across platforms and Rust versions (std's hasher is neither promised).
fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= *b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// What identifies an input file: its path, size and modification time.
fn file_identity(path: &Path) -> Result<String> {
    let meta = std::fs::metadata(path).map_err(|e| TrainError::io(path, e))?;
    let modified = meta
        .modified()
        .ok()
        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
        .map_or(0, |d| d.as_nanos());
    let canonical = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf());
    Ok(format!(
        "{}:{}:{}",
        canonical.display(),
        meta.len(),
        modified
    ))
}

/// The frames of one split: per source sequence, the cache file of every frame.
#[derive(Debug, Clone)]
pub struct FrameSet {
    /// The sequences of the split, indexed by `FrameId::sequence`.
    pub sequences: Vec<CachedSequence>,
    /// How batches draw from `sequences`, fixed with them in [`FrameSet::new`].
    draw: FrameDraw,
}

/// The cache files of one source sequence's frames in a split.
#[derive(Debug, Clone)]
pub struct CachedSequence {
    /// The source sequence's name.
    pub name: String,
    /// The cache file of each frame, in frame order (indexed by `FrameId::frame`).
    pub files: Vec<PathBuf>,
    /// The key stored in each file, checked on every read.
    keys: Vec<String>,
    /// The edge share of each frame's target (`targets::edge_share`), from the file headers.
    edge_shares: Vec<f32>,
}

impl FrameSet {
    /// Frames per sequence, in order (what the samplers draw from).
    pub fn lengths(&self) -> Vec<usize> {
        self.sequences.iter().map(|s| s.files.len()).collect()
    }

    /// The set of `splits`, each a share of the draws (`None`: a part of the rest, by frames)
    /// with its sequences; an error names the problem when the shares cannot be drawn from
    /// these frames (`FrameDraw::shared`).
    pub fn new(splits: Vec<(Option<f64>, Vec<CachedSequence>)>) -> Result<Self> {
        let groups: Vec<DrawGroup> = splits
            .iter()
            .map(|(share, sequences)| DrawGroup {
                share: *share,
                lengths: sequences.iter().map(|s| s.files.len()).collect(),
            })
            .collect();
        Ok(FrameSet {
            draw: FrameDraw::shared(&groups)?,
            sequences: splits.into_iter().flat_map(|(_, s)| s).collect(),
        })
    }

    /// How batches draw frames from the set: by the splits' shares, else uniformly.
    pub fn draw(&self) -> &FrameDraw {
        &self.draw
    }

    /// Frames over all sequences.
    pub fn len(&self) -> usize {
        self.sequences.iter().map(|s| s.files.len()).sum()
    }

    /// Whether the set holds no frame.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Reads one prepared frame back from its cache file.
    pub fn load(&self, id: FrameId) -> Result<PreparedFrame> {
        let seq = self.sequences.get(id.sequence).ok_or_else(|| {
            TrainError::Config(format!("frame set has no sequence {}", id.sequence))
        })?;
        let (path, key) = seq
            .files
            .get(id.frame)
            .zip(seq.keys.get(id.frame))
            .ok_or_else(|| {
                TrainError::Config(format!("sequence {} has no frame {}", seq.name, id.frame))
            })?;
        read_frame(path)?
            .filter(|(k, _)| k == key)
            .map(|(_, f)| f)
            .ok_or_else(|| TrainError::ConfigFile {
                path: path.clone(),
                message: "prepared-frame cache file changed or damaged during the run (delete it and restart)".into(),
            })
    }

    /// The mean edge share of the frames' targets, from the file headers (no frame is read).
    pub fn edge_share(&self) -> f64 {
        let sum: f64 = self
            .sequences
            .iter()
            .flat_map(|s| s.edge_shares.iter())
            .map(|&v| v as f64)
            .sum();
        sum / self.len().max(1) as f64
    }
}

/// The cache key of frame `i` of `split` prepared with `settings` (the preparation's own
/// description of everything else that affects it).
fn frame_key(split: &Sequence, i: usize, settings: &str) -> Result<String> {
    let record = &split.frames[i];
    let mut key = format!(
        "v{FORMAT_VERSION}|{settings}|image {}",
        file_identity(&record.image)?
    );
    for (cloud, mount) in record.clouds.iter().zip(&split.lidars) {
        key += &format!(
            "|cloud {} at {:?}",
            file_identity(cloud)?,
            mount.camera_from_lidar.to_homogeneous().as_slice()
        );
    }
    key += &format!(
        "|camera {:?}|pose {:?}",
        split.camera,
        record
            .world_from_camera
            .map(|p| p.to_homogeneous().as_slice().to_vec())
    );
    Ok(key)
}

/// Prepares the frames of `range` of `seq` into `cache_dir` (reusing the files that match),
/// in parallel, printing progress to stderr when `progress` is set.
pub fn prepare_cached(
    seq: &Sequence,
    range: FrameRange,
    settings: &str,
    cache_dir: &Path,
    progress: bool,
    prepare_one: impl Fn(&Sequence, usize) -> Result<PreparedFrame> + Sync,
) -> Result<CachedSequence> {
    let split = seq.split(range)?;
    std::fs::create_dir_all(cache_dir).map_err(|e| TrainError::io(cache_dir, e))?;
    let keys: Vec<String> = (0..split.len())
        .map(|i| frame_key(&split, i, settings))
        .collect::<Result<_>>()?;
    let files: Vec<PathBuf> = keys
        .iter()
        .map(|k| cache_dir.join(format!("{:016x}.crpf", fnv1a(k.as_bytes()))))
        .collect();
    let done = AtomicUsize::new(0);
    let total = split.len();
    let step = (total / 10).max(1);
    let edge_shares = (0..total)
        .into_par_iter()
        .map(|i| -> Result<f32> {
            let share = match read_header(&files[i]) {
                Ok(Some((k, share))) if k == keys[i] => share,
                _ => {
                    let frame = prepare_one(&split, i)?;
                    write_atomic(&files[i], &encode(&keys[i], &frame))?;
                    edge_share(&frame.edges)
                }
            };
            let n = done.fetch_add(1, Ordering::Relaxed) + 1;
            if progress && (n.is_multiple_of(step) || n == total) {
                eprintln!("preparing {}: {n}/{total} frames", seq.name);
            }
            Ok(share)
        })
        .collect::<Result<Vec<f32>>>()?;
    Ok(CachedSequence {
        name: seq.name.clone(),
        files,
        keys,
        edge_shares,
    })
}

fn put_image(out: &mut Vec<u8>, image: &ImageF32) {
    for v in &image.data {
        out.extend_from_slice(&v.to_le_bytes());
    }
}

fn encode(key: &str, f: &PreparedFrame) -> Vec<u8> {
    let (w, h) = (f.image.width, f.image.height);
    let mut out = Vec::with_capacity(64 + key.len() + 16 * (w * h) as usize + 129);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    out.extend_from_slice(&(key.len() as u32).to_le_bytes());
    out.extend_from_slice(key.as_bytes());
    out.extend_from_slice(&edge_share(&f.edges).to_le_bytes());
    out.extend_from_slice(&w.to_le_bytes());
    out.extend_from_slice(&h.to_le_bytes());
    for image in [&f.image, &f.depth, &f.edges, &f.metric_depth] {
        put_image(&mut out, image);
    }
    match f.world_from_camera {
        Some(p) => {
            out.push(1);
            for v in p.to_homogeneous().as_slice() {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
        None => out.push(0),
    }
    out.push(f.colour.is_some() as u8);
    for plane in f.colour.iter().flatten() {
        out.extend_from_slice(plane.to_gray8().as_raw());
    }
    out
}

struct Reader<'a> {
    bytes: &'a [u8],
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        if self.bytes.len() < n {
            return None;
        }
        let (head, rest) = self.bytes.split_at(n);
        self.bytes = rest;
        Some(head)
    }

    fn u32(&mut self) -> Option<u32> {
        Some(u32::from_le_bytes(self.take(4)?.try_into().ok()?))
    }

    fn image(&mut self, w: u32, h: u32) -> Option<ImageF32> {
        let n = w as usize * h as usize;
        let data = self
            .take(4 * n)?
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        ImageF32::from_vec(w, h, data).ok()
    }
}

/// The key and frame of a cache file; `Ok(None)` when it is missing or not a valid cache file
/// (the caller then prepares the frame again).
fn read_frame(path: &Path) -> Result<Option<(String, PreparedFrame)>> {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(TrainError::io(path, e)),
    };
    Ok(decode(&bytes))
}

/// The key and edge share of a cache file from its header alone; `Ok(None)` when the file is
/// missing or its header is not a cache file's.
fn read_header(path: &Path) -> Result<Option<(String, f32)>> {
    use std::io::Read;
    let file = match std::fs::File::open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(TrainError::io(path, e)),
    };
    let limit = (HEADER_FIXED_BYTES + MAX_KEY_BYTES + 4) as u64;
    let mut bytes = Vec::new();
    file.take(limit)
        .read_to_end(&mut bytes)
        .map_err(|e| TrainError::io(path, e))?;
    Ok(header(&mut Reader { bytes: &bytes }))
}

/// Magic, version and key length.
const HEADER_FIXED_BYTES: usize = 12;

fn header(r: &mut Reader) -> Option<(String, f32)> {
    if r.take(4)? != MAGIC || r.u32()? != FORMAT_VERSION {
        return None;
    }
    let key_len = r.u32()? as usize;
    if key_len > MAX_KEY_BYTES {
        return None;
    }
    let key = String::from_utf8(r.take(key_len)?.to_vec()).ok()?;
    let share = f32::from_le_bytes(r.take(4)?.try_into().ok()?);
    Some((key, share))
}

fn decode(bytes: &[u8]) -> Option<(String, PreparedFrame)> {
    let mut r = Reader { bytes };
    let (key, _) = header(&mut r)?;
    let (w, h) = (r.u32()?, r.u32()?);
    if w == 0 || h == 0 || w > MAX_SIDE || h > MAX_SIDE {
        return None;
    }
    let image = r.image(w, h)?;
    let depth = r.image(w, h)?;
    let edges = r.image(w, h)?;
    let metric_depth = r.image(w, h)?;
    let world_from_camera = match r.take(1)?[0] {
        0 => None,
        1 => {
            let v: Vec<f64> = r
                .take(128)?
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().unwrap_or_default()))
                .collect();
            let m = Matrix4::from_column_slice(&v);
            Some(nalgebra::try_convert::<Matrix4<f64>, Isometry3<f64>>(m)?)
        }
        _ => return None,
    };
    let colour = match r.take(1)?[0] {
        0 => None,
        1 => {
            let n = w as usize * h as usize;
            let mut plane = || {
                let bytes = r.take(n)?.to_vec();
                Some(ImageF32::from_gray8(&image::GrayImage::from_raw(
                    w, h, bytes,
                )?))
            };
            Some([plane()?, plane()?, plane()?])
        }
        _ => return None,
    };
    if !r.bytes.is_empty() {
        return None;
    }
    Some((
        key,
        PreparedFrame {
            image,
            colour,
            depth,
            edges,
            metric_depth,
            world_from_camera,
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(v: f32, pose: bool, colour: bool) -> PreparedFrame {
        let img = |k: f32| ImageF32::from_vec(3, 2, (0..6).map(|i| v + k + i as f32).collect());
        let eighths = |c: usize| {
            ImageF32::from_vec(
                3,
                2,
                (0..6).map(|i| ((i + c) * 36) as f32 / 255.0).collect(),
            )
        };
        PreparedFrame {
            image: img(0.0).unwrap(),
            colour: colour.then(|| std::array::from_fn(|c| eighths(c).unwrap())),
            depth: img(10.0).unwrap(),
            edges: img(20.0).unwrap(),
            metric_depth: img(30.0).unwrap(),
            world_from_camera: pose.then(|| {
                Isometry3::new(
                    nalgebra::Vector3::new(1.0, 2.0, 3.0),
                    nalgebra::Vector3::new(0.1, -0.2, 0.3),
                )
            }),
        }
    }

    #[test]
    fn frames_round_trip_and_damage_is_detected() {
        for (pose, colour) in [(false, false), (true, false), (false, true), (true, true)] {
            let f = frame(0.5, pose, colour);
            let bytes = encode("key", &f);
            let (k, g) = decode(&bytes).unwrap();
            assert_eq!(k, "key");
            let (hk, share) = header(&mut Reader { bytes: &bytes }).unwrap();
            assert_eq!((hk.as_str(), share), ("key", edge_share(&f.edges)));
            assert_eq!(g.image, f.image);
            assert_eq!(g.metric_depth, f.metric_depth);
            assert_eq!(g.colour, f.colour, "colour planes round-trip exactly");
            match (g.world_from_camera, f.world_from_camera) {
                (Some(a), Some(b)) => {
                    assert!((a.to_homogeneous() - b.to_homogeneous()).abs().max() < 1e-12)
                }
                (None, None) => {}
                other => panic!("pose changed: {other:?}"),
            }
            // Truncated at every length, or with a byte appended: never a frame.
            for n in 0..bytes.len() {
                assert!(decode(&bytes[..n]).is_none(), "truncated to {n}");
            }
            let mut longer = bytes.clone();
            longer.push(0);
            assert!(decode(&longer).is_none());
        }
        assert_ne!(fnv1a(b"a"), fnv1a(b"b"));
    }
}
