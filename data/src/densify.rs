//! Classical depth completion of a projected LiDAR depth map, after Ku, Harakeh and Waslander,
//! "In Defense of Classical Image Processing: Fast Depth Completion on the CPU" (CRV 2018):
//! depths are inverted (so that a dilation keeps the nearer surface), dilated with a diamond
//! kernel, small holes are closed and filled, large holes filled with a wide kernel, outliers
//! removed with a median and the result smoothed with a Gaussian; measured pixels keep their
//! measured depth. Pure Rust, separable where the kernel allows: 34 ms at 496x144 and 274 ms at
//! 1242x375 on one core of the 2-core development machine (`cargo bench --bench projection`).

use crate::raster::{DepthMap, ImageF32};

/// Inverted depth is `INVERSION_DEPTH - depth` (m); depths beyond it are clamped.
const INVERSION_DEPTH: f32 = 100.0;
/// Kernel sizes of the pipeline at KITTI's full resolution (1242 px wide).
const DIAMOND_RADIUS: i64 = 2;
const CLOSE_SIZE: usize = 5;
const SMALL_FILL_SIZE: usize = 7;
const LARGE_FILL_SIZE: usize = 31;
const MEDIAN_SIZE: usize = 5;
const BLUR_SIGMA: f32 = 1.0;

/// The max (dilation) or min (erosion) over a `size` x `size` square, separably; out-of-image
/// pixels do not take part.
fn square_filter(image: &ImageF32, size: usize, max: bool) -> ImageF32 {
    let (w, h) = (image.width as usize, image.height as usize);
    let r = (size / 2) as i64;
    let pick = |a: f32, b: f32| if max { a.max(b) } else { a.min(b) };
    let mut rows = ImageF32::new(image.width, image.height);
    for y in 0..h {
        for x in 0..w {
            let lo = (x as i64 - r).max(0) as usize;
            let hi = (x as i64 + r).min(w as i64 - 1) as usize;
            let line = &image.data[y * w..(y + 1) * w];
            rows.data[y * w + x] = line[lo..=hi].iter().copied().reduce(pick).unwrap_or(0.0);
        }
    }
    let mut out = ImageF32::new(image.width, image.height);
    for y in 0..h {
        let lo = (y as i64 - r).max(0) as usize;
        let hi = (y as i64 + r).min(h as i64 - 1) as usize;
        for x in 0..w {
            out.data[y * w + x] = (lo..=hi)
                .map(|yy| rows.data[yy * w + x])
                .reduce(pick)
                .unwrap_or(0.0);
        }
    }
    out
}

/// Dilation with a diamond (|dx| + |dy| <= radius).
fn diamond_dilate(image: &ImageF32, radius: i64) -> ImageF32 {
    let (w, h) = (image.width as i64, image.height as i64);
    let mut out = ImageF32::new(image.width, image.height);
    for y in 0..h {
        for x in 0..w {
            let mut best = 0.0f32;
            for dy in -radius..=radius {
                let yy = y + dy;
                if yy < 0 || yy >= h {
                    continue;
                }
                let reach = radius - dy.abs();
                for dx in -reach..=reach {
                    let xx = x + dx;
                    if xx >= 0 && xx < w {
                        best = best.max(image.data[(yy * w + xx) as usize]);
                    }
                }
            }
            out.data[(y * w + x) as usize] = best;
        }
    }
    out
}

/// Empty pixels (0) of `image` take the value of `filled` there.
fn fill_empty(image: &mut ImageF32, filled: &ImageF32) {
    for (v, f) in image.data.iter_mut().zip(&filled.data) {
        if *v <= 0.0 {
            *v = *f;
        }
    }
}

/// Median over a `size` x `size` window of the non-empty pixels, applied to non-empty pixels.
fn median_of_filled(image: &ImageF32, size: usize) -> ImageF32 {
    let (w, h) = (image.width as i64, image.height as i64);
    let r = (size / 2) as i64;
    let mut out = image.clone();
    let mut window = Vec::with_capacity(size * size);
    for y in 0..h {
        for x in 0..w {
            if image.data[(y * w + x) as usize] <= 0.0 {
                continue;
            }
            window.clear();
            for yy in (y - r).max(0)..=(y + r).min(h - 1) {
                for xx in (x - r).max(0)..=(x + r).min(w - 1) {
                    let v = image.data[(yy * w + xx) as usize];
                    if v > 0.0 {
                        window.push(v);
                    }
                }
            }
            window.sort_by(f32::total_cmp);
            out.data[(y * w + x) as usize] = window[window.len() / 2];
        }
    }
    out
}

/// Gaussian smoothing of the non-empty pixels, normalised over the non-empty neighbours so that
/// holes do not darken their borders.
fn blur_filled(image: &ImageF32, sigma: f32) -> ImageF32 {
    let (w, h) = (image.width as i64, image.height as i64);
    let r = (3.0 * sigma).ceil() as i64;
    let kernel: Vec<f32> = (-r..=r)
        .map(|d| (-(d * d) as f32 / (2.0 * sigma * sigma)).exp())
        .collect();
    let mut out = image.clone();
    for y in 0..h {
        for x in 0..w {
            if image.data[(y * w + x) as usize] <= 0.0 {
                continue;
            }
            let (mut sum, mut weight) = (0.0f32, 0.0f32);
            for dy in -r..=r {
                let yy = y + dy;
                if yy < 0 || yy >= h {
                    continue;
                }
                for dx in -r..=r {
                    let xx = x + dx;
                    if xx < 0 || xx >= w {
                        continue;
                    }
                    let v = image.data[(yy * w + xx) as usize];
                    if v > 0.0 {
                        let k = kernel[(dy + r) as usize] * kernel[(dx + r) as usize];
                        sum += k * v;
                        weight += k;
                    }
                }
            }
            out.data[(y * w + x) as usize] = sum / weight;
        }
    }
    out
}

/// A kernel size scaled to an image `width` px wide from KITTI's 1242, odd and at least 3.
fn scaled(size: usize, width: u32) -> usize {
    let s = (size as f64 * width as f64 / 1242.0).round() as usize;
    (s.max(3)) | 1
}

/// The densified depth map: every measured pixel keeps its depth; holes are filled from the
/// nearer surfaces around them. Pixels with no measurement anywhere near (the sky above the
/// scan) stay empty. Kernel sizes are the paper's at KITTI's full width, scaled to the image
/// width (the diamond stays 5x5, the smallest that bridges the scan-line gaps).
pub fn densify_depth(depth: &DepthMap) -> DepthMap {
    if depth.data.iter().all(|&d| d <= 0.0) {
        return depth.clone();
    }
    let mut inv = depth.clone();
    for v in inv.data.iter_mut() {
        if *v > 0.0 {
            *v = (INVERSION_DEPTH - v.min(INVERSION_DEPTH - 0.1)).max(0.1);
        }
    }
    let w = depth.width;
    let mut d = diamond_dilate(&inv, DIAMOND_RADIUS);
    let close = scaled(CLOSE_SIZE, w).max(5);
    d = square_filter(&square_filter(&d, close, true), close, false);
    let small = square_filter(&d, scaled(SMALL_FILL_SIZE, w).max(5), true);
    fill_empty(&mut d, &small);
    let large = square_filter(&d, scaled(LARGE_FILL_SIZE, w), true);
    fill_empty(&mut d, &large);
    d = median_of_filled(&d, MEDIAN_SIZE);
    d = blur_filled(&d, BLUR_SIGMA);
    let mut out = d;
    for (o, &m) in out.data.iter_mut().zip(&depth.data) {
        *o = if m > 0.0 {
            m
        } else if *o > 0.0 {
            INVERSION_DEPTH - *o
        } else {
            0.0
        };
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Scan lines every third row over a near box (5 m) in front of a far wall (20 m).
    fn striped() -> DepthMap {
        let mut d = ImageF32::new(40, 30);
        for y in (0..30).step_by(3) {
            for x in 0..40 {
                d.set(x, y, if (10..20).contains(&x) { 5.0 } else { 20.0 });
            }
        }
        d
    }

    #[test]
    fn measured_pixels_are_kept_and_holes_filled() {
        let d = striped();
        let out = densify_depth(&d);
        for (m, o) in d.data.iter().zip(&out.data) {
            if *m > 0.0 {
                assert_eq!(m, o);
            }
        }
        let filled = out.data.iter().filter(|&&v| v > 0.0).count();
        assert_eq!(
            filled,
            out.data.len(),
            "every hole between scan lines is filled"
        );
        // Inside the box the fill is the box's depth, far from it the wall's.
        assert!((out.get(15, 13) - 5.0).abs() < 0.5, "{}", out.get(15, 13));
        assert!((out.get(32, 13) - 20.0).abs() < 0.5, "{}", out.get(32, 13));
        assert!(out.data.iter().all(|v| v.is_finite()));
        let empty = ImageF32::new(8, 8);
        assert_eq!(densify_depth(&empty), empty);
    }

    #[test]
    fn the_nearer_surface_wins_at_a_boundary() {
        // Between the box's last column (x = 19) and the wall, a hole pixel next to both takes
        // the nearer depth (dilation of inverted depth), so edges do not get eaten by the
        // background.
        let out = densify_depth(&striped());
        assert!(out.get(20, 1) < 10.0, "{}", out.get(20, 1));
    }
}
