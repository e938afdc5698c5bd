//! Image files: reading camera images, grey conversion, depth maps as 16-bit PNG (KITTI
//! depth-completion convention), colour-mapped depth and point overlays (paper fig. 2 a/b).
//! Every write is atomic (temp file + rename), so an error never leaves half a file behind.

use std::io::Write;
use std::path::{Path, PathBuf};

use image::codecs::png::PngEncoder;
use image::{ColorType, DynamicImage, GrayImage, ImageBuffer, ImageEncoder, Luma, Rgb, RgbImage};

use crate::camera::{image_size_problem, MAX_IMAGE_SIDE};
use crate::error::{DataError, Result};
use crate::raster::{DepthMap, ImageF32};

/// KITTI depth-completion PNGs store `depth_m * 256` as `u16`.
pub const DEPTH_PNG_SCALE: f32 = 256.0;

/// The folder `path` lives in (`.` for a bare name).
pub fn parent_dir(path: &Path) -> PathBuf {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// A hidden name next to `path` for writing before a rename: `.NAME.TAG-PID`.
pub fn sibling_temp_path(path: &Path, tag: &str) -> Result<PathBuf> {
    let name = path
        .file_name()
        .ok_or_else(|| DataError::invalid(path, "not a file or folder path"))?;
    Ok(parent_dir(path).join(format!(
        ".{}.{tag}-{}",
        name.to_string_lossy(),
        std::process::id()
    )))
}

/// Fails unless `out` is absent or an empty folder, so generated data sets and reports never
/// mix with other files.
pub fn check_new_folder(out: &Path) -> Result<()> {
    if out.exists() {
        let mut entries = std::fs::read_dir(out).map_err(|e| DataError::io(out, e))?;
        if entries.next().is_some() {
            return Err(DataError::invalid(
                out,
                "output folder is not empty; give a new or empty folder",
            ));
        }
    }
    Ok(())
}

/// Builds the folder `out` as a whole: `fill` writes into a hidden sibling folder, which
/// replaces the (absent or empty) `out` when it succeeds and is removed when it fails, so a
/// failure leaves nothing behind.
pub fn write_folder_atomic<T, E: From<DataError>>(
    out: &Path,
    fill: impl FnOnce(&Path) -> std::result::Result<T, E>,
) -> std::result::Result<T, E> {
    let tmp = sibling_temp_path(out, "partial")?;
    let filled = std::fs::create_dir_all(&tmp)
        .map_err(|e| E::from(DataError::io(&tmp, e)))
        .and_then(|()| fill(&tmp));
    let value = match filled {
        Ok(v) => v,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e);
        }
    };
    if out.exists() {
        std::fs::remove_dir(out).map_err(|e| DataError::io(out, e))?;
    }
    std::fs::rename(&tmp, out).map_err(|e| DataError::io(out, e))?;
    Ok(value)
}

/// Writes `bytes` to `path` through a temp file in the same folder and a rename, so readers
/// never see a partial file and a failure leaves any previous file untouched.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = sibling_temp_path(path, "tmp")?;
    let result = (|| {
        let mut file = std::fs::File::create(&tmp)?;
        file.write_all(bytes)?;
        file.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    result.map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        DataError::io(path, e)
    })
}

/// PNG-encodes raw pixels in memory; `path` only names the file in errors.
fn png_bytes(
    path: &Path,
    raw: &[u8],
    width: u32,
    height: u32,
    color: ColorType,
) -> Result<Vec<u8>> {
    let mut bytes = Vec::new();
    PngEncoder::new(&mut bytes)
        .write_image(raw, width, height, color.into())
        .map_err(|source| DataError::Image {
            path: path.to_path_buf(),
            source,
        })?;
    Ok(bytes)
}

fn encode_png(path: &Path, raw: &[u8], width: u32, height: u32, color: ColorType) -> Result<()> {
    write_atomic(path, &png_bytes(path, raw, width, height, color)?)
}

/// A colour image as PNG bytes, for writers that make a whole folder atomic instead of each
/// file (the synthetic generator).
pub fn rgb_png_bytes(path: &Path, image: &RgbImage) -> Result<Vec<u8>> {
    png_bytes(
        path,
        image.as_raw(),
        image.width(),
        image.height(),
        ColorType::Rgb8,
    )
}

/// `reader` with its format guessed from the content and the image crate's default memory
/// limit, and with `strict`, each side held to [`MAX_IMAGE_SIDE`] too.
fn image_reader<R: std::io::BufRead + std::io::Seek>(
    path: &Path,
    reader: image::ImageReader<R>,
    strict: bool,
) -> Result<image::ImageReader<R>> {
    let mut reader = reader
        .with_guessed_format()
        .map_err(|e| DataError::io(path, e))?;
    let mut limits = image::Limits::default();
    if strict {
        limits.max_image_width = Some(MAX_IMAGE_SIDE);
        limits.max_image_height = Some(MAX_IMAGE_SIDE);
    }
    reader.limits(limits);
    Ok(reader)
}

/// Decodes an image after checking the size its header claims, so a hostile header is an error
/// naming the file and the limit before any pixel buffer is allocated.
fn open_image(path: &Path) -> Result<DynamicImage> {
    decode_checked(path, || {
        image::ImageReader::open(path).map_err(|e| DataError::io(path, e))
    })
}

/// [`open_image`] on an image's bytes; `path` only names the file in errors.
fn decode_image_bytes(path: &Path, bytes: &[u8]) -> Result<DynamicImage> {
    decode_checked(path, || {
        Ok(image::ImageReader::new(std::io::Cursor::new(bytes)))
    })
}

/// The size check and decoding of [`open_image`], on a reader `open` makes (called twice: once
/// for the header, once for the pixels).
fn decode_checked<R: std::io::BufRead + std::io::Seek>(
    path: &Path,
    open: impl Fn() -> Result<image::ImageReader<R>>,
) -> Result<DynamicImage> {
    let image_error = |source| DataError::Image {
        path: path.to_path_buf(),
        source,
    };
    let (width, height) = match image_reader(path, open()?, false)?.into_dimensions() {
        Ok(size) => size,
        // A header whose buffers are beyond the decoder's memory limit or its arithmetic.
        Err(image::ImageError::Limits(_)) => {
            return Err(DataError::invalid(
                path,
                format!(
                    "image header: size beyond the limit of {MAX_IMAGE_SIDE} x {MAX_IMAGE_SIDE} pixels (MAX_IMAGE_SIDE) and the decoder's memory limit"
                ),
            ))
        }
        Err(source) => return Err(image_error(source)),
    };
    if let Some(why) = image_size_problem(width as u64, height as u64) {
        return Err(DataError::invalid(path, format!("image header: {why}")));
    }
    image_reader(path, open()?, true)?
        .decode()
        .map_err(image_error)
}

/// Reads a camera image as 8-bit RGB (grey images are expanded).
pub fn load_rgb(path: &Path) -> Result<RgbImage> {
    to_rgb(path, open_image(path)?)
}

/// [`load_rgb`] on an image's bytes; `path` only names the file in errors.
pub fn decode_rgb(path: &Path, bytes: &[u8]) -> Result<RgbImage> {
    to_rgb(path, decode_image_bytes(path, bytes)?)
}

fn to_rgb(path: &Path, img: DynamicImage) -> Result<RgbImage> {
    match img {
        DynamicImage::ImageRgb8(i) => Ok(i),
        DynamicImage::ImageLuma8(_)
        | DynamicImage::ImageRgba8(_)
        | DynamicImage::ImageLumaA8(_) => Ok(img.to_rgb8()),
        other => Err(DataError::invalid(
            path,
            format!(
                "unsupported pixel format {:?} (expected 8-bit grey or colour)",
                other.color()
            ),
        )),
    }
}

/// RGB to grey as OpenCV 4's `cvtColor(RGB2GRAY)` does it for 8-bit images: the weights
/// (0.299, 0.587, 0.114) in 15-bit fixed point with rounding, so grey images here and in OpenCV
/// agree to the bit (checked against OpenCV in the integration tests).
pub fn rgb_to_gray(image: &RgbImage) -> GrayImage {
    const R: u32 = 9798;
    const G: u32 = 19235;
    const B: u32 = 3735;
    const SHIFT: u32 = 15;
    let raw = image
        .as_raw()
        .chunks_exact(3)
        .map(|p| {
            ((p[0] as u32 * R + p[1] as u32 * G + p[2] as u32 * B + (1 << (SHIFT - 1))) >> SHIFT)
                as u8
        })
        .collect();
    GrayImage::from_raw(image.width(), image.height(), raw).expect("size matches by construction")
}

/// Reads a camera image as grey `f32` in [0, 1].
pub fn load_gray(path: &Path) -> Result<ImageF32> {
    Ok(ImageF32::from_gray8(&rgb_to_gray(&load_rgb(path)?)))
}

/// Writes an 8-bit colour image as a PNG, atomically.
pub fn save_rgb(path: &Path, image: &RgbImage) -> Result<()> {
    encode_png(
        path,
        image.as_raw(),
        image.width(),
        image.height(),
        ColorType::Rgb8,
    )
}

/// Writes an 8-bit grey image as a PNG, atomically.
pub fn save_gray8(path: &Path, image: &GrayImage) -> Result<()> {
    encode_png(
        path,
        image.as_raw(),
        image.width(),
        image.height(),
        ColorType::L8,
    )
}

/// Writes a grey `f32` image in [0, 1] as an 8-bit PNG.
pub fn save_gray(path: &Path, image: &ImageF32) -> Result<()> {
    save_gray8(path, &image.to_gray8())
}

/// Writes a depth map as a 16-bit PNG, `value = round(depth_m * 256)`, 0 = none. Depths beyond
/// the format's 255.99 m are an error rather than a silent clamp.
pub fn save_depth_png16(path: &Path, depth: &DepthMap) -> Result<()> {
    let mut raw = Vec::with_capacity(depth.data.len());
    for &d in &depth.data {
        if !d.is_finite() || d < 0.0 {
            return Err(DataError::invalid(
                path,
                format!("depth {d} cannot be stored"),
            ));
        }
        let v = (d * DEPTH_PNG_SCALE).round();
        if v > u16::MAX as f32 {
            return Err(DataError::invalid(
                path,
                format!("depth {d} m exceeds the 16-bit PNG range (255.99 m)"),
            ));
        }
        // A positive depth that rounds to 0 would read back as "no return".
        raw.push(if d > 0.0 { (v as u16).max(1) } else { 0 });
    }
    let img: ImageBuffer<Luma<u16>, Vec<u16>> =
        ImageBuffer::from_raw(depth.width, depth.height, raw)
            .expect("size matches by construction");
    let bytes: Vec<u8> = img.as_raw().iter().flat_map(|v| v.to_ne_bytes()).collect();
    encode_png(path, &bytes, depth.width, depth.height, ColorType::L16)
}

/// Reads a 16-bit KITTI-convention depth PNG back into metres.
pub fn load_depth_png16(path: &Path) -> Result<DepthMap> {
    to_depth(path, open_image(path)?)
}

/// [`load_depth_png16`] on an image's bytes; `path` only names the file in errors.
pub fn decode_depth_png16(path: &Path, bytes: &[u8]) -> Result<DepthMap> {
    to_depth(path, decode_image_bytes(path, bytes)?)
}

fn to_depth(path: &Path, img: DynamicImage) -> Result<DepthMap> {
    match img {
        DynamicImage::ImageLuma16(img) => ImageF32::from_vec(
            img.width(),
            img.height(),
            img.as_raw()
                .iter()
                .map(|&v| v as f32 / DEPTH_PNG_SCALE)
                .collect(),
        ),
        other => Err(DataError::invalid(
            path,
            format!(
                "a depth PNG must be 16-bit grey, this one is {:?}",
                other.color()
            ),
        )),
    }
}

/// The "turbo"-like colour of `t` in [0, 1] (near = red, far = blue), by a 5-stop ramp.
pub fn depth_colour(t: f32) -> Rgb<u8> {
    const STOPS: [[f32; 3]; 5] = [
        [230.0, 30.0, 30.0],
        [250.0, 200.0, 40.0],
        [60.0, 220.0, 80.0],
        [40.0, 170.0, 230.0],
        [60.0, 40.0, 170.0],
    ];
    let t = t.clamp(0.0, 1.0) * (STOPS.len() - 1) as f32;
    let i = (t.floor() as usize).min(STOPS.len() - 2);
    let f = t - i as f32;
    let c = |k: usize| (STOPS[i][k] * (1.0 - f) + STOPS[i + 1][k] * f).round() as u8;
    Rgb([c(0), c(1), c(2)])
}

/// Colour-maps a depth map (black where empty), depth scaled by `max_depth`.
pub fn colorize_depth(depth: &DepthMap, max_depth: f32) -> RgbImage {
    RgbImage::from_fn(depth.width, depth.height, |x, y| {
        let d = depth.get(x, y);
        if d > 0.0 {
            depth_colour(d / max_depth)
        } else {
            Rgb([0, 0, 0])
        }
    })
}

/// Draws every filled depth pixel onto a copy of `image` (same size) in its depth colour, as the
/// point-over-image overlays of paper fig. 2 a/b.
pub fn overlay_depth(image: &RgbImage, depth: &DepthMap, max_depth: f32) -> Result<RgbImage> {
    if (image.width(), image.height()) != (depth.width, depth.height) {
        return Err(DataError::SizeMismatch {
            what: "overlay: the depth map has the image's size",
            expected: (image.width(), image.height()),
            found: (depth.width, depth.height),
        });
    }
    // Dim the image so the points stand out.
    let mut out = RgbImage::from_fn(image.width(), image.height(), |x, y| {
        let p = image.get_pixel(x, y).0;
        Rgb([p[0] / 2, p[1] / 2, p[2] / 2])
    });
    for y in 0..depth.height {
        for x in 0..depth.width {
            let d = depth.get(x, y);
            if d > 0.0 {
                out.put_pixel(x, y, depth_colour(d / max_depth));
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_png_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.png");
        let depth = ImageF32::from_vec(3, 1, vec![0.0, 1.5, 80.0]).unwrap();
        save_depth_png16(&path, &depth).unwrap();
        let back = load_depth_png16(&path).unwrap();
        assert_eq!(back.data, vec![0.0, 1.5, 80.0]);
        // Raw values are the KITTI convention.
        let raw = image::open(&path).unwrap().into_luma16();
        assert_eq!(raw.as_raw(), &vec![0u16, 384, 20480]);
    }

    #[test]
    fn depth_png_rejects_out_of_range_and_leaves_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.png");
        let depth = ImageF32::from_vec(1, 1, vec![300.0]).unwrap();
        let err = save_depth_png16(&path, &depth).unwrap_err().to_string();
        assert!(err.contains("d.png") && err.contains("exceeds"), "{err}");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    }

    #[test]
    fn gray_weights_match_opencv_fixed_point() {
        let img =
            RgbImage::from_raw(4, 1, vec![255, 0, 0, 0, 255, 0, 10, 20, 30, 25, 37, 29]).unwrap();
        let g = rgb_to_gray(&img);
        // (255*9798 + 16384) >> 15 = 76, (255*19235 + 16384) >> 15 = 150.
        // (25, 37, 29) is where 14-bit weights would give 32 instead of OpenCV's 33.
        assert_eq!(g.as_raw(), &vec![76, 150, 18, 33]);
    }

    #[test]
    fn corrupt_png_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.png");
        std::fs::write(&path, b"\x89PNG\r\n\x1a\nnot really").unwrap();
        let err = load_rgb(&path).unwrap_err().to_string();
        assert!(err.contains("bad.png"), "{err}");
        let err = load_depth_png16(&dir.path().join("missing.png"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("missing.png"), "{err}");
    }
}
