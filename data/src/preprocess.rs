//! Sample preparation: depth encoding for the network, Canny edges (OpenCV's algorithm, so the
//! Common Edges target is what `cv::Canny` would give), box downsampling and the Chebyshev
//! distance of the Double Siamese loss.

use image::GrayImage;

use crate::error::{DataError, Result};
use crate::projection::DepthRange;
use crate::raster::{unit_to_u8, DepthMap, ImageF32};

/// How a metric depth map becomes a network input in [0, 1]; empty pixels stay 0.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DepthEncoding {
    /// `depth / max_depth`.
    #[default]
    Linear,
    /// `min_depth / depth`: near points bright, resolution where it matters.
    Inverse,
}

/// The config's names, which also key the prepared-frame cache.
impl std::fmt::Display for DepthEncoding {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            DepthEncoding::Linear => "linear",
            DepthEncoding::Inverse => "inverse",
        })
    }
}

/// Encodes a depth map (metres, 0 = empty) for the network: each depth by `encoding` over
/// `range`, clamped to [0, 1]; empty pixels stay 0.
pub fn encode_depth(depth: &DepthMap, encoding: DepthEncoding, range: &DepthRange) -> ImageF32 {
    let data = depth
        .data
        .iter()
        .map(|&d| {
            if d <= 0.0 {
                0.0
            } else {
                let v = match encoding {
                    DepthEncoding::Linear => d / range.max_depth,
                    DepthEncoding::Inverse => range.min_depth / d,
                };
                v.clamp(0.0, 1.0)
            }
        })
        .collect();
    ImageF32 {
        width: depth.width,
        height: depth.height,
        data,
    }
}

/// The metric depth of an encoded depth map: the inverse of [`encode_depth`] for every depth
/// within `range` (clamped ones come back at the range's end); 0 stays empty. Resampled inputs
/// (a crop, a rendered map) decode the same way, so a CR made from depth edges needs no
/// metric depth beside the network's input.
pub fn decode_depth(encoded: &ImageF32, encoding: DepthEncoding, range: &DepthRange) -> DepthMap {
    let data = encoded
        .data
        .iter()
        .map(|&v| {
            if v <= 0.0 {
                0.0
            } else {
                match encoding {
                    DepthEncoding::Linear => v * range.max_depth,
                    DepthEncoding::Inverse => range.min_depth / v,
                }
            }
        })
        .collect();
    ImageF32 {
        width: encoded.width,
        height: encoded.height,
        data,
    }
}

/// Canny parameters; thresholds in grey levels (0-255) on the 3x3 Sobel L1 gradient magnitude,
/// as OpenCV's `Canny(img, low, high, 3, false)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CannyParams {
    /// Lower hysteresis threshold: weaker gradients are never edges.
    pub low: f32,
    /// Upper hysteresis threshold: stronger gradients are always edges.
    pub high: f32,
    /// Gaussian pre-blur sigma in pixels, 0 for none. The blur is our own (f32, reflected
    /// border), so with a blur the edges are no longer bit-identical to OpenCV's pipeline.
    pub blur_sigma: f32,
}

impl Default for CannyParams {
    fn default() -> Self {
        CannyParams {
            low: 50.0,
            high: 150.0,
            blur_sigma: 0.0,
        }
    }
}

/// tan(22.5 deg) in OpenCV's 15-bit fixed point.
const CANNY_TG22: i64 = 13573;
const CANNY_SHIFT: i64 = 15;

/// OpenCV's Canny on an 8-bit image: Sobel 3x3 with a replicated border, L1 magnitude, the
/// same fixed-point non-maximum suppression (including its `>` / `>=` asymmetry) and 8-connected
/// hysteresis. Returns 255 on edges, 0 elsewhere.
pub fn canny_u8(image: &GrayImage, low: f32, high: f32) -> GrayImage {
    let (w, h) = (image.width() as usize, image.height() as usize);
    let src = image.as_raw();
    let (mut low, mut high) = (low.floor() as i32, high.floor() as i32);
    if low > high {
        std::mem::swap(&mut low, &mut high);
    }
    let at = |x: isize, y: isize| -> i32 {
        let x = x.clamp(0, w as isize - 1) as usize;
        let y = y.clamp(0, h as isize - 1) as usize;
        src[y * w + x] as i32
    };
    let mut dx = vec![0i32; w * h];
    let mut dy = vec![0i32; w * h];
    // Magnitude with a one-pixel zero border, as OpenCV pads its magnitude rows.
    let mw = w + 2;
    let mut mag = vec![0i32; mw * (h + 2)];
    for y in 0..h as isize {
        for x in 0..w as isize {
            let gx = at(x + 1, y - 1) + 2 * at(x + 1, y) + at(x + 1, y + 1)
                - at(x - 1, y - 1)
                - 2 * at(x - 1, y)
                - at(x - 1, y + 1);
            let gy = at(x - 1, y + 1) + 2 * at(x, y + 1) + at(x + 1, y + 1)
                - at(x - 1, y - 1)
                - 2 * at(x, y - 1)
                - at(x + 1, y - 1);
            let i = y as usize * w + x as usize;
            dx[i] = gx;
            dy[i] = gy;
            mag[(y as usize + 1) * mw + x as usize + 1] = gx.abs() + gy.abs();
        }
    }
    const NOT_EDGE: u8 = 1;
    const WEAK: u8 = 0;
    const STRONG: u8 = 2;
    let mut map = vec![NOT_EDGE; mw * (h + 2)];
    let mut stack = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let mi = (y + 1) * mw + x + 1;
            let m = mag[mi];
            if m <= low {
                continue;
            }
            let (xs, ys) = (dx[y * w + x] as i64, dy[y * w + x] as i64);
            let ax = xs.abs();
            let ay = ys.abs() << CANNY_SHIFT;
            let tg22x = ax * CANNY_TG22;
            let is_max = if ay < tg22x {
                m > mag[mi - 1] && m >= mag[mi + 1]
            } else {
                let tg67x = tg22x + (ax << (CANNY_SHIFT + 1));
                if ay > tg67x {
                    m > mag[mi - mw] && m >= mag[mi + mw]
                } else {
                    let s: isize = if (xs ^ ys) < 0 { -1 } else { 1 };
                    m > mag[(mi as isize - mw as isize - s) as usize]
                        && m > mag[(mi as isize + mw as isize + s) as usize]
                }
            };
            if is_max {
                if m > high {
                    map[mi] = STRONG;
                    stack.push(mi);
                } else {
                    map[mi] = WEAK;
                }
            }
        }
    }
    while let Some(i) = stack.pop() {
        for n in [
            i - mw - 1,
            i - mw,
            i - mw + 1,
            i - 1,
            i + 1,
            i + mw - 1,
            i + mw,
            i + mw + 1,
        ] {
            if map[n] == WEAK {
                map[n] = STRONG;
                stack.push(n);
            }
        }
    }
    let raw = (0..h)
        .flat_map(|y| (0..w).map(move |x| (y, x)))
        .map(|(y, x)| {
            if map[(y + 1) * mw + x + 1] == STRONG {
                255
            } else {
                0
            }
        })
        .collect();
    GrayImage::from_raw(w as u32, h as u32, raw).expect("size matches by construction")
}

/// The index a reflected border (`dcb|abcd|cba`) reads for position `i` of a line of `n`.
pub fn reflect(i: isize, n: isize) -> usize {
    if n == 1 {
        return 0;
    }
    let period = 2 * (n - 1);
    let m = i.rem_euclid(period);
    (if m < n { m } else { period - m }) as usize
}

/// The normalised Gaussian kernel of `sigma`, radius `ceil(3 sigma)`.
fn gaussian_kernel(sigma: f32) -> Vec<f32> {
    let r = (3.0 * sigma).ceil() as isize;
    let kernel: Vec<f32> = (-r..=r)
        .map(|i| (-(i * i) as f32 / (2.0 * sigma * sigma)).exp())
        .collect();
    let sum: f32 = kernel.iter().sum();
    kernel.iter().map(|k| k / sum).collect()
}

/// Separable Gaussian blur, reflected border (`dcb|abcd|cba`), kernel radius `ceil(3 sigma)`.
///
/// Each output pixel sums its taps in kernel order, as the direct convolution does, so the
/// result is the same to the bit; the taps are applied a whole row at a time (kernel outer,
/// pixels inner) so that the inner loop runs over contiguous memory and vectorises, which is
/// what keeps the wide blurs of direct alignment's band-pass (sigma 32: 193 taps) affordable.
pub fn gaussian_blur(image: &ImageF32, sigma: f32) -> ImageF32 {
    if sigma <= 0.0 || image.data.is_empty() {
        return image.clone();
    }
    let kernel = gaussian_kernel(sigma);
    let r = (kernel.len() / 2) as isize;
    let (w, h) = (image.width as usize, image.height as usize);
    let mut horizontal = vec![0f32; w * h];
    let mut padded = vec![0f32; w + 2 * r as usize];
    for (src, out) in image
        .data
        .chunks_exact(w)
        .zip(horizontal.chunks_exact_mut(w))
    {
        for (j, p) in padded.iter_mut().enumerate() {
            *p = src[reflect(j as isize - r, w as isize)];
        }
        for (k, &wgt) in kernel.iter().enumerate() {
            for (o, &v) in out.iter_mut().zip(&padded[k..k + w]) {
                *o += wgt * v;
            }
        }
    }
    let mut data = vec![0f32; w * h];
    for (y, out) in data.chunks_exact_mut(w).enumerate() {
        for (k, &wgt) in kernel.iter().enumerate() {
            let sy = reflect(y as isize + k as isize - r, h as isize);
            for (o, &v) in out.iter_mut().zip(&horizontal[sy * w..(sy + 1) * w]) {
                *o += wgt * v;
            }
        }
    }
    ImageF32 {
        width: image.width,
        height: image.height,
        data,
    }
}

/// The Common Edges target: Canny of a grey image in [0, 1], as 0/1.
pub fn canny_edges(image: &ImageF32, params: &CannyParams) -> ImageF32 {
    let blurred = gaussian_blur(image, params.blur_sigma);
    let u8_image = GrayImage::from_raw(
        image.width,
        image.height,
        blurred.data.iter().map(|&v| unit_to_u8(v)).collect(),
    )
    .expect("size matches by construction");
    let edges = canny_u8(&u8_image, params.low, params.high);
    ImageF32 {
        width: image.width,
        height: image.height,
        data: edges
            .as_raw()
            .iter()
            .map(|&v| if v > 0 { 1.0 } else { 0.0 })
            .collect(),
    }
}

/// Mean over `factor` x `factor` blocks; blocks cut by the border average what they hold.
pub fn box_downsample(image: &ImageF32, factor: u32) -> Result<ImageF32> {
    if factor == 0 {
        return Err(DataError::BufferLength {
            what: "box downsampling: pixels per block side",
            len: 0,
            expected: 1,
        });
    }
    if factor == 1 {
        return Ok(image.clone());
    }
    let ow = image.width.div_ceil(factor);
    let oh = image.height.div_ceil(factor);
    let mut sum = vec![0f32; (ow * oh) as usize];
    let mut count = vec![0u32; (ow * oh) as usize];
    for y in 0..image.height {
        for x in 0..image.width {
            let o = ((y / factor) * ow + x / factor) as usize;
            sum[o] += image.get(x, y);
            count[o] += 1;
        }
    }
    let data = sum.iter().zip(&count).map(|(s, &c)| s / c as f32).collect();
    ImageF32::from_vec(ow, oh, data)
}

/// `delta = max_p |a(p) - b(p)|` after box downsampling both by `downsample` (docs/architecture.md, "Conventions";
/// 1 is the paper's raw per-pixel distance).
pub fn chebyshev_distance(a: &ImageF32, b: &ImageF32, downsample: u32) -> Result<f32> {
    if (a.width, a.height) != (b.width, b.height) {
        return Err(DataError::SizeMismatch {
            what: "Chebyshev distance: both images of one size",
            expected: (a.width, a.height),
            found: (b.width, b.height),
        });
    }
    let a = box_downsample(a, downsample)?;
    let b = box_downsample(b, downsample)?;
    Ok(a.data
        .iter()
        .zip(&b.data)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_encodings() {
        let d = ImageF32::from_vec(3, 1, vec![0.0, 2.0, 40.0]).unwrap();
        let r = DepthRange::new(1.0, 80.0).unwrap();
        assert_eq!(
            encode_depth(&d, DepthEncoding::Linear, &r).data,
            vec![0.0, 0.025, 0.5]
        );
        assert_eq!(
            encode_depth(&d, DepthEncoding::Inverse, &r).data,
            vec![0.0, 0.5, 0.025]
        );
        // Decoding gives back every depth in range; the empty pixel stays empty.
        for encoding in [DepthEncoding::Linear, DepthEncoding::Inverse] {
            let back = decode_depth(&encode_depth(&d, encoding, &r), encoding, &r);
            assert_eq!(back.data[0], 0.0);
            assert!((back.data[1] - 2.0).abs() < 1e-5 && (back.data[2] - 40.0).abs() < 1e-4);
        }
        use serde::de::{value::StrDeserializer, Deserialize};
        let name =
            |s| DepthEncoding::deserialize(StrDeserializer::<serde::de::value::Error>::new(s));
        assert!(name("log").is_err());
        assert_eq!(name("inverse").unwrap(), DepthEncoding::Inverse);
    }

    #[test]
    fn chebyshev_by_hand() {
        let a = ImageF32::from_vec(4, 2, vec![0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]).unwrap();
        let b = ImageF32::new(4, 2);
        assert_eq!(chebyshev_distance(&a, &b, 1).unwrap(), 1.0);
        // 2x2 blocks: the lone 1 averages to 0.25.
        assert_eq!(chebyshev_distance(&a, &b, 2).unwrap(), 0.25);
        assert_eq!(chebyshev_distance(&a, &a, 1).unwrap(), 0.0);
        // A 3-wide image in 2x2 blocks: the last block holds one column.
        let c = ImageF32::from_vec(3, 2, vec![0.0, 0.0, 1.0, 0.0, 0.0, 1.0]).unwrap();
        let down = box_downsample(&c, 2).unwrap();
        assert_eq!(
            (down.width, down.height, down.data.clone()),
            (2, 1, vec![0.0, 1.0])
        );
        assert!(chebyshev_distance(&a, &c, 1).is_err());
    }

    #[test]
    fn canny_finds_a_step_and_ignores_flat() {
        let mut img = GrayImage::new(12, 8);
        for y in 0..8 {
            for x in 6..12 {
                img.put_pixel(x, y, image::Luma([200]));
            }
        }
        let e = canny_u8(&img, 50.0, 150.0);
        // Sobel peaks on both sides of the step; NMS keeps the left one (strict `>` on the left).
        for y in 0..8 {
            let row: Vec<u8> = (0..12).map(|x| e.get_pixel(x, y)[0]).collect();
            assert_eq!(
                row.iter().filter(|&&v| v == 255).count(),
                1,
                "row {y}: {row:?}"
            );
            assert_eq!(row[5], 255);
        }
        let flat = GrayImage::from_pixel(8, 8, image::Luma([90]));
        assert!(canny_u8(&flat, 50.0, 150.0)
            .as_raw()
            .iter()
            .all(|&v| v == 0));
    }

    /// The direct convolution, tap by tap per pixel: what [`gaussian_blur`] must equal.
    fn direct_blur(image: &ImageF32, sigma: f32) -> Vec<f32> {
        let kernel = gaussian_kernel(sigma);
        let r = (kernel.len() / 2) as isize;
        let (w, h) = (image.width as isize, image.height as isize);
        let pass = |src: &[f32], horizontal: bool| -> Vec<f32> {
            let mut out = vec![0f32; src.len()];
            for y in 0..h {
                for x in 0..w {
                    let mut acc = 0f32;
                    for (k, wgt) in kernel.iter().enumerate() {
                        let o = k as isize - r;
                        let (sx, sy) = if horizontal {
                            (reflect(x + o, w), y as usize)
                        } else {
                            (x as usize, reflect(y + o, h))
                        };
                        acc += wgt * src[sy * w as usize + sx];
                    }
                    out[(y * w + x) as usize] = acc;
                }
            }
            out
        };
        pass(&pass(&image.data, true), false)
    }

    #[test]
    fn blur_equals_the_direct_convolution_to_the_bit() {
        let mut state = 7u32;
        for (w, h, sigma) in [
            (17, 9, 1.5),
            (40, 12, 8.0),
            (5, 3, 32.0),
            (1, 6, 2.0),
            (6, 1, 0.7),
        ] {
            let data = (0..w * h)
                .map(|_| {
                    state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                    (state >> 8) as f32 / (1u32 << 24) as f32
                })
                .collect();
            let img = ImageF32::from_vec(w, h, data).unwrap();
            assert_eq!(
                gaussian_blur(&img, sigma).data,
                direct_blur(&img, sigma),
                "{w}x{h}, sigma {sigma}"
            );
        }
    }

    #[test]
    fn blur_preserves_mean_of_constant() {
        let img = ImageF32::from_vec(5, 4, vec![0.5; 20]).unwrap();
        let b = gaussian_blur(&img, 1.5);
        assert!(b.data.iter().all(|v| (v - 0.5).abs() < 1e-6));
    }
}
