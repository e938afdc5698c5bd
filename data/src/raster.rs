//! In-memory images of the pipeline (`f32`, row-major, height x width) and the two resampling
//! operations the pipeline needs: fit-to-size (scale about pixel centres, centre crop) and the
//! fisheye undistortion remap.

use image::{GrayImage, RgbImage};
use nalgebra::Point2;

use crate::camera::{Fisheye, FitToSize, Pinhole};
use crate::error::{DataError, Result};
use crate::preprocess::reflect;

/// A single-channel `f32` image. Grey images live in [0, 1]; depth maps hold metres, 0 = none.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageF32 {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Pixels, row-major: pixel (x, y) at `y * width + x`.
    pub data: Vec<f32>,
}

/// Depth map in metres, `0` where no point projected.
pub type DepthMap = ImageF32;

impl ImageF32 {
    /// An all-zero image (an empty depth map).
    pub fn new(width: u32, height: u32) -> Self {
        ImageF32 {
            width,
            height,
            data: vec![0.0; width as usize * height as usize],
        }
    }

    /// An image of row-major `data`, which must hold `width * height` pixels.
    pub fn from_vec(width: u32, height: u32, data: Vec<f32>) -> Result<Self> {
        if data.len() != width as usize * height as usize {
            return Err(DataError::BufferLength {
                what: "an image's pixels",
                len: data.len(),
                expected: width as usize * height as usize,
            });
        }
        Ok(ImageF32 {
            width,
            height,
            data,
        })
    }

    /// The pixel at column `x`, row `y`; panics outside the image.
    #[inline]
    pub fn get(&self, x: u32, y: u32) -> f32 {
        self.data[y as usize * self.width as usize + x as usize]
    }

    /// Sets the pixel at column `x`, row `y`; panics outside the image.
    #[inline]
    pub fn set(&mut self, x: u32, y: u32, value: f32) {
        self.data[y as usize * self.width as usize + x as usize] = value;
    }

    /// Number of non-zero pixels (filled pixels of a depth map).
    pub fn count_nonzero(&self) -> usize {
        self.data.iter().filter(|&&v| v != 0.0).count()
    }

    /// From an 8-bit grey image, scaled to [0, 1].
    pub fn from_gray8(image: &GrayImage) -> Self {
        ImageF32 {
            width: image.width(),
            height: image.height(),
            data: image.as_raw().iter().map(|&v| v as f32 / 255.0).collect(),
        }
    }

    /// To an 8-bit grey image, clamping to [0, 1] and rounding.
    pub fn to_gray8(&self) -> GrayImage {
        let raw = self.data.iter().map(|&v| unit_to_u8(v)).collect();
        GrayImage::from_raw(self.width, self.height, raw).expect("size matches by construction")
    }

    /// The image with `margin` pixels on each side, reflected at its borders (`dcb|abcd|cba`).
    pub fn reflect_padded(&self, margin: usize) -> ImageF32 {
        let (w, h) = (self.width as usize, self.height as usize);
        if w == 0 || h == 0 {
            return self.clone();
        }
        let (pw, ph) = (w + 2 * margin, h + 2 * margin);
        let data = (0..ph)
            .flat_map(|y| {
                let sy = reflect(y as isize - margin as isize, h as isize);
                (0..pw).map(move |x| {
                    let sx = reflect(x as isize - margin as isize, w as isize);
                    self.data[sy * w + sx]
                })
            })
            .collect();
        ImageF32 {
            width: pw as u32,
            height: ph as u32,
            data,
        }
    }

    /// The red, green and blue planes of an 8-bit colour image, each scaled to [0, 1] as
    /// [`from_gray8`](Self::from_gray8) scales grey (so 8-bit values round-trip exactly).
    pub fn planes_of_rgb8(image: &RgbImage) -> [ImageF32; 3] {
        std::array::from_fn(|c| ImageF32 {
            width: image.width(),
            height: image.height(),
            data: image.pixels().map(|p| p.0[c] as f32 / 255.0).collect(),
        })
    }
}

#[inline]
pub(crate) fn unit_to_u8(v: f32) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0).round() as u8
}

/// One output sample of a separable resampling: first source index and normalised weights.
struct Taps {
    start: usize,
    weights: Vec<f32>,
}

/// Tent-filter taps for each output position. Downscaling widens the tent to `1 / scale` source
/// pixels so that every source pixel contributes (no aliasing); upscaling is plain bilinear.
fn tent_taps(out_len: u32, src_len: u32, scale: f64, offset: f64) -> Vec<Taps> {
    let radius = (1.0 / scale).max(1.0);
    (0..out_len)
        .map(|x| {
            let centre = (x as f64 + 0.5 + offset) / scale - 0.5;
            let lo = (centre - radius).floor() as i64;
            let hi = (centre + radius).ceil() as i64;
            // Samples beyond the border repeat the border pixel; fold their weights onto it.
            let last = src_len as i64 - 1;
            let first = lo.clamp(0, last);
            let end = hi.clamp(0, last);
            let mut weights = vec![0f64; (end - first + 1) as usize];
            for i in lo..=hi {
                let w = 1.0 - ((i as f64 - centre).abs() / radius);
                if w > 0.0 {
                    weights[(i.clamp(0, last) - first) as usize] += w;
                }
            }
            let sum: f64 = weights.iter().sum();
            Taps {
                start: first as usize,
                weights: weights.iter().map(|w| (w / sum) as f32).collect(),
            }
        })
        .collect()
}

/// Resamples an interleaved `channels`-channel `f32` raster onto the fit's target grid.
fn fit_planar(src: &[f32], channels: usize, fit: &FitToSize) -> Vec<f32> {
    let (sw, sh) = (fit.source_width as usize, fit.source_height as usize);
    let (tw, th) = (fit.width as usize, fit.height as usize);
    let cols = tent_taps(fit.width, fit.source_width, fit.scale, fit.offset_x);
    let rows = tent_taps(fit.height, fit.source_height, fit.scale, fit.offset_y);
    // Horizontal pass over every source row, then the vertical pass.
    let mut horizontal = vec![0f32; sh * tw * channels];
    for y in 0..sh {
        let src_row = &src[y * sw * channels..(y + 1) * sw * channels];
        let out_row = &mut horizontal[y * tw * channels..(y + 1) * tw * channels];
        for (x, taps) in cols.iter().enumerate() {
            for c in 0..channels {
                let mut acc = 0f32;
                for (i, w) in taps.weights.iter().enumerate() {
                    acc += w * src_row[(taps.start + i) * channels + c];
                }
                out_row[x * channels + c] = acc;
            }
        }
    }
    let mut out = vec![0f32; th * tw * channels];
    for (y, taps) in rows.iter().enumerate() {
        let out_row = &mut out[y * tw * channels..(y + 1) * tw * channels];
        for (i, w) in taps.weights.iter().enumerate() {
            let in_row = &horizontal[(taps.start + i) * tw * channels..][..tw * channels];
            for (o, v) in out_row.iter_mut().zip(in_row) {
                *o += w * v;
            }
        }
    }
    out
}

fn check_fit_source(width: u32, height: u32, fit: &FitToSize) -> Result<()> {
    if (width, height) != (fit.source_width, fit.source_height) {
        return Err(DataError::SizeMismatch {
            what: "fitting an image to the network size",
            expected: (fit.source_width, fit.source_height),
            found: (width, height),
        });
    }
    Ok(())
}

/// Fits a grey image to the network size (docs/architecture.md, "Conventions").
pub fn fit_gray(image: &ImageF32, fit: &FitToSize) -> Result<ImageF32> {
    check_fit_source(image.width, image.height, fit)?;
    ImageF32::from_vec(fit.width, fit.height, fit_planar(&image.data, 1, fit))
}

/// Fits a colour image to the network size (docs/architecture.md, "Conventions").
pub fn fit_rgb(image: &RgbImage, fit: &FitToSize) -> Result<RgbImage> {
    check_fit_source(image.width(), image.height(), fit)?;
    let src: Vec<f32> = image.as_raw().iter().map(|&v| v as f32).collect();
    let out = fit_planar(&src, 3, fit)
        .into_iter()
        .map(|v| v.round().clamp(0.0, 255.0) as u8)
        .collect();
    Ok(RgbImage::from_raw(fit.width, fit.height, out).expect("size matches by construction"))
}

/// For every pixel of a target view, the source pixel coordinate to sample (NaN: none).
#[derive(Debug, Clone)]
pub struct RemapTable {
    /// Width of the target view, pixels.
    pub width: u32,
    /// Height of the target view, pixels.
    pub height: u32,
    /// Width of the source image, pixels.
    pub source_width: u32,
    /// Height of the source image, pixels.
    pub source_height: u32,
    /// Per target pixel, row-major: the source coordinate `[x, y]` in pixels, NaN for none.
    pub coords: Vec<[f32; 2]>,
}

impl RemapTable {
    /// The table that undistorts a fisheye image into the virtual pinhole view `target`
    /// (paper fig. 2 b/c): each target pixel's ray, projected through the fisheye model.
    pub fn fisheye_to_pinhole(fisheye: &Fisheye, target: &Pinhole) -> Self {
        let mut coords = Vec::with_capacity(target.width as usize * target.height as usize);
        for v in 0..target.height {
            for u in 0..target.width {
                let p = target.unproject(&Point2::new(u as f64, v as f64), 1.0);
                coords.push(match fisheye.project(&p) {
                    Ok(uv) => [uv.x as f32, uv.y as f32],
                    Err(_) => [f32::NAN, f32::NAN],
                });
            }
        }
        RemapTable {
            width: target.width,
            height: target.height,
            source_width: fisheye.intrinsics.width,
            source_height: fisheye.intrinsics.height,
            coords,
        }
    }

    /// Bilinear remap of an interleaved 8-bit image. Neighbours outside the source count as 0,
    /// as OpenCV's `remap` with a constant black border does (what `fisheye::undistortImage` uses).
    pub fn apply_u8(&self, src: &[u8], channels: usize) -> Result<Vec<u8>> {
        let (sw, sh) = (self.source_width as i64, self.source_height as i64);
        if src.len() != (sw * sh) as usize * channels {
            return Err(DataError::BufferLength {
                what: "the remap source's bytes",
                len: src.len(),
                expected: (sw * sh) as usize * channels,
            });
        }
        let mut out = vec![0u8; self.coords.len() * channels];
        for (i, &[x, y]) in self.coords.iter().enumerate() {
            if !x.is_finite() || !y.is_finite() {
                continue;
            }
            let (x0, y0) = (x.floor() as i64, y.floor() as i64);
            let (fx, fy) = (x - x0 as f32, y - y0 as f32);
            let taps = [
                (x0, y0, (1.0 - fx) * (1.0 - fy)),
                (x0 + 1, y0, fx * (1.0 - fy)),
                (x0, y0 + 1, (1.0 - fx) * fy),
                (x0 + 1, y0 + 1, fx * fy),
            ];
            for c in 0..channels {
                let mut acc = 0f32;
                for &(px, py, w) in &taps {
                    if px >= 0 && py >= 0 && px < sw && py < sh {
                        acc += w * src[((py * sw + px) as usize) * channels + c] as f32;
                    }
                }
                out[i * channels + c] = acc.round().clamp(0.0, 255.0) as u8;
            }
        }
        Ok(out)
    }

    /// Bilinear remap of a colour image (black where the source has nothing).
    pub fn apply_rgb(&self, image: &RgbImage) -> Result<RgbImage> {
        let out = self.apply_u8(image.as_raw(), 3)?;
        Ok(RgbImage::from_raw(self.width, self.height, out).expect("size matches by construction"))
    }

    /// Bilinear remap of a grey image (black where the source has nothing).
    pub fn apply_gray(&self, image: &GrayImage) -> Result<GrayImage> {
        let out = self.apply_u8(image.as_raw(), 1)?;
        Ok(
            GrayImage::from_raw(self.width, self.height, out)
                .expect("size matches by construction"),
        )
    }
}

/// The `q` quantile of the finite `values` (nearest rank; 0 for none).
pub fn quantile(values: &[f32], q: f32) -> f32 {
    let mut finite: Vec<f32> = values.iter().copied().filter(|v| v.is_finite()).collect();
    if finite.is_empty() {
        return 0.0;
    }
    let k = ((finite.len() - 1) as f32 * q.clamp(0.0, 1.0)).round() as usize;
    let (_, v, _) = finite.select_nth_unstable_by(k, f32::total_cmp);
    *v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reflect_padding_by_hand() {
        let image = ImageF32::from_vec(3, 2, vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]).unwrap();
        let padded = image.reflect_padded(2);
        assert_eq!((padded.width, padded.height), (7, 6));
        // Rows -2..4 read rows 0, 1, 0, 1, 0, 1; columns -2..5 read 2, 1, 0, 1, 2, 1, 0.
        let row = |r: [f32; 3]| vec![r[2], r[1], r[0], r[1], r[2], r[1], r[0]];
        let (top, bottom) = (row([1.0, 2.0, 3.0]), row([4.0, 5.0, 6.0]));
        let expected: Vec<f32> = [&top, &bottom, &top, &bottom, &top, &bottom]
            .into_iter()
            .flatten()
            .copied()
            .collect();
        assert_eq!(padded.data, expected);
        assert_eq!(image.reflect_padded(0), image);
    }

    #[test]
    fn fit_identity_is_exact() {
        let img = ImageF32::from_vec(4, 2, vec![0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7]).unwrap();
        let fit = FitToSize::new(4, 2, 4, 2).unwrap();
        let out = fit_gray(&img, &fit).unwrap();
        for (a, b) in out.data.iter().zip(&img.data) {
            assert!((a - b).abs() < 1e-6);
        }
    }

    #[test]
    fn fit_halving_averages_and_crops_centre() {
        // A horizontal ramp 0..8: halving maps target pixel x to source coordinate 2x + 0.5.
        let img = ImageF32::from_vec(8, 4, (0..32).map(|i| (i % 8) as f32).collect()).unwrap();
        let fit = FitToSize::new(8, 4, 4, 2).unwrap();
        let out = fit_gray(&img, &fit).unwrap();
        for x in 1..3 {
            assert!((out.get(x, 0) - (2.0 * x as f32 + 0.5)).abs() < 1e-5);
        }
        // Crop: 8x4 into 2x2 scales by 0.5 to 4x2 and keeps the middle two columns.
        let fit = FitToSize::new(8, 4, 2, 2).unwrap();
        assert_eq!(fit.offset_x, 1.0);
        let out = fit_gray(&img, &fit).unwrap();
        assert!((out.get(0, 0) - 2.5).abs() < 1e-5 && (out.get(1, 0) - 4.5).abs() < 1e-5);
    }

    #[test]
    fn fit_rejects_wrong_source() {
        let img = ImageF32::new(5, 5);
        let fit = FitToSize::new(4, 4, 2, 2).unwrap();
        assert!(fit_gray(&img, &fit).is_err());
    }
}
