//! CR ridges (`eval --cr-ridges F`): each CR thinned to the crests of its bright lines and
//! redrawn with the training target's edge profile before the detectors. The two networks draw
//! the same outline with different profiles (the image CR thin, the depth CR a soft band from
//! the scan lines), and a descriptor of a thin line and one of a band differ even where the
//! lines agree; redrawn, both sides have the target's one width. Applied to both CRs of every
//! row that scores a CR, the control included; the baselines are no CRs and stay as they are.

use commonrep_data::preprocess::gaussian_blur;
use commonrep_data::raster::quantile;
use commonrep_data::targets::soften;
use commonrep_data::ImageF32;

/// The smoothing of a CR before its crests are found: a crest of one pixel's noise is no line.
pub const RIDGE_SMOOTHING_SIGMA: f32 = 1.0;
/// The CR's value that a crest's threshold is a fraction of: a high quantile rather than the
/// maximum, so that one saturated pixel does not decide it.
pub const RIDGE_REFERENCE_QUANTILE: f32 = 0.995;

/// The pixels of `cr` on a crest: after smoothing, a negative curvature across the line, a value
/// at least `min_fraction` of the CR's [`RIDGE_REFERENCE_QUANTILE`], and no lower than either
/// neighbour across the line (higher than one of them, so that a flat crest is one pixel wide).
/// 1 on a crest, 0 elsewhere; the frame's outermost pixels are never crests.
pub fn ridge_lines(cr: &ImageF32, min_fraction: f32) -> ImageF32 {
    let mut out = ImageF32::new(cr.width, cr.height);
    let (w, h) = (cr.width as usize, cr.height as usize);
    if w < 3 || h < 3 {
        return out;
    }
    let s = gaussian_blur(cr, RIDGE_SMOOTHING_SIGMA);
    let reference = quantile(&s.data, RIDGE_REFERENCE_QUANTILE);
    if reference <= 0.0 {
        return out;
    }
    let threshold = min_fraction * reference;
    let at = |x: usize, y: usize| s.data[y * w + x];
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let v = at(x, y);
            if v < threshold || v <= 0.0 {
                continue;
            }
            let hxx = at(x + 1, y) - 2.0 * v + at(x - 1, y);
            let hyy = at(x, y + 1) - 2.0 * v + at(x, y - 1);
            let hxy =
                (at(x + 1, y + 1) - at(x + 1, y - 1) - at(x - 1, y + 1) + at(x - 1, y - 1)) / 4.0;
            let mean = (hxx + hyy) / 2.0;
            let across = mean - (((hxx - hyy) / 2.0).powi(2) + hxy * hxy).sqrt();
            if across >= 0.0 {
                continue;
            }
            // The eigenvector of the most negative curvature points across the line; of the two
            // forms of it, the longer is the better conditioned. The neighbours one pixel along
            // it are interpolated, as Canny's are: on a diagonal line the lattice neighbours of
            // an off-centre pixel would not lie across the crest.
            let (a, b) = ((hxy, across - hxx), (across - hyy, hxy));
            let (nx, ny) = if a.0.hypot(a.1) >= b.0.hypot(b.1) {
                a
            } else {
                b
            };
            let norm = nx.hypot(ny);
            if norm <= 0.0 {
                continue;
            }
            let (ux, uy) = (nx / norm, ny / norm);
            let (fx, fy) = (x as f32, y as f32);
            let ahead = bilinear(&s, fx + ux, fy + uy);
            let behind = bilinear(&s, fx - ux, fy - uy);
            if v >= ahead && v > behind {
                out.data[y * w + x] = 1.0;
            }
        }
    }
    out
}

/// The CR's crests ([`ridge_lines`]) drawn with the training target's profile ([`soften`] by
/// `soft_sigma`).
pub fn cr_ridges(cr: &ImageF32, min_fraction: f32, soft_sigma: f32) -> ImageF32 {
    soften(&ridge_lines(cr, min_fraction), soft_sigma)
}

/// `image` at (x, y) by bilinear interpolation, inside the frame.
fn bilinear(image: &ImageF32, x: f32, y: f32) -> f32 {
    let (w, h) = (image.width as usize, image.height as usize);
    let x = x.clamp(0.0, (w - 1) as f32);
    let y = y.clamp(0.0, (h - 1) as f32);
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (tx, ty) = (x - x0 as f32, y - y0 as f32);
    let at = |x: usize, y: usize| image.data[y * w + x];
    let top = at(x0, y0) * (1.0 - tx) + at(x1, y0) * tx;
    let bottom = at(x0, y1) * (1.0 - tx) + at(x1, y1) * tx;
    top * (1.0 - ty) + bottom * ty
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A bright band across the frame: a Gaussian profile of `sigma` around column `centre`.
    fn vertical_band(width: u32, height: u32, centre: f32, sigma: f32, peak: f32) -> ImageF32 {
        let mut img = ImageF32::new(width, height);
        for y in 0..height {
            for x in 0..width {
                let d = x as f32 - centre;
                img.data[(y * width + x) as usize] = peak * (-d * d / (2.0 * sigma * sigma)).exp();
            }
        }
        img
    }

    #[test]
    fn a_wide_band_thins_to_one_pixel_at_its_centre() {
        let band = vertical_band(40, 20, 17.0, 3.0, 0.8);
        let ridges = ridge_lines(&band, 0.25);
        for y in 1..19u32 {
            let on: Vec<u32> = (0..40)
                .filter(|&x| ridges.data[(y * 40 + x) as usize] > 0.0)
                .collect();
            assert_eq!(on, vec![17], "row {y}");
        }
        // The frame's outermost rows are never crests.
        assert!((0..40).all(|x| ridges.data[x as usize] == 0.0));
    }

    #[test]
    fn a_diagonal_line_keeps_one_crest_per_row() {
        let (w, h) = (48u32, 48u32);
        let mut img = ImageF32::new(w, h);
        for y in 0..h {
            for x in 0..w {
                // Distance to the line x = y, a band of sigma 2.
                let d = (x as f32 - y as f32) / 2f32.sqrt();
                img.data[(y * w + x) as usize] = (-d * d / 8.0).exp();
            }
        }
        let ridges = ridge_lines(&img, 0.25);
        for y in 3..h - 3 {
            let on: Vec<u32> = (0..w)
                .filter(|&x| ridges.data[(y * w + x) as usize] > 0.0)
                .collect();
            assert_eq!(on, vec![y], "row {y}");
        }
    }

    #[test]
    fn crests_under_the_threshold_and_flat_images_give_nothing() {
        let mut img = vertical_band(40, 20, 10.0, 2.0, 1.0);
        let weak = vertical_band(40, 20, 30.0, 2.0, 0.1);
        for (v, wv) in img.data.iter_mut().zip(&weak.data) {
            *v += wv;
        }
        let ridges = ridge_lines(&img, 0.25);
        assert!((0..20u32).all(|y| ridges.data[(y * 40 + 30) as usize] == 0.0));
        assert!((1..19u32).all(|y| ridges.data[(y * 40 + 10) as usize] == 1.0));
        let mut flat = ImageF32::new(40, 20);
        flat.data.iter_mut().for_each(|v| *v = 0.5);
        assert!(ridge_lines(&flat, 0.25).data.iter().all(|&v| v == 0.0));
        assert!(ridge_lines(&ImageF32::new(40, 20), 0.25)
            .data
            .iter()
            .all(|&v| v == 0.0));
    }

    #[test]
    fn redrawn_ridges_have_the_targets_profile() {
        let band = vertical_band(40, 20, 17.0, 3.0, 0.6);
        let redrawn = cr_ridges(&band, 0.25, 1.0);
        let row = |x: u32| redrawn.data[(10 * 40 + x) as usize];
        assert!((row(17) - 1.0).abs() < 1e-3, "peak {}", row(17));
        // A Gaussian of sigma 1, rescaled to a peak of 1: exp(-1/2) one pixel away.
        assert!((row(16) - (-0.5f32).exp()).abs() < 0.02, "{}", row(16));
        assert!(row(12) < 1e-3);
    }
}
