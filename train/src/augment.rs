//! Training-time augmentation of Common Edges samples: where a sample is cut from its frame,
//! how it is magnified and mirrored, and how its image is jittered. Image, depth and target
//! always share one geometry, so they stay aligned.

use commonrep_data::raster::fit_gray;
use commonrep_data::sampler::SplitMix64;
use commonrep_data::{FitToSize, ImageF32};

use crate::config::AugmentConfig;
use crate::error::Result;

/// How one kind of map is carried into the sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Resample {
    /// Bilinear interpolation: the camera image and the soft edge target.
    Bilinear,
    /// The nearest pixel: a dense (densified) depth map, whose values must not blend across
    /// depth edges.
    Nearest,
    /// Each non-empty pixel moved to the sample pixel nearest its magnified position, the rest
    /// left empty: a sparse depth map, which stays one return per pixel and gets sparser under
    /// magnification, as the same scan would through a longer lens.
    Scatter,
}

/// Where and how one training sample is cut and changed.
#[derive(Debug, Clone, PartialEq)]
pub struct Augmentation {
    /// Top-left corner of a plain crop.
    x0: usize,
    y0: usize,
    /// Crop width and height.
    cw: usize,
    ch: usize,
    flip: bool,
    gain: f32,
    offset: f32,
    /// A zoomed sample: the frame scaled about pixel centres by the zoom factor, then cropped
    /// to the sample (the network fit's convention); `None`: a plain crop at (`x0`, `y0`).
    zoom: Option<FitToSize>,
    /// Exponent of the image intensities (1: off).
    gamma: f32,
    /// Noise standard deviation and the seed of its pixels (0: off).
    noise: f32,
    noise_seed: u64,
    /// A shadow cast over the sample's image, if it gets one.
    shadow: Option<Shadow>,
}

/// Plane waves whose sum decides where a cast shadow lies.
const SHADOW_WAVES: usize = 4;
/// Wavelengths of the shadow's waves, sample pixels: blotches from foliage size to a
/// building's.
const SHADOW_WAVELENGTHS: [f64; 2] = [12.0, 96.0];
/// The light a shadow keeps: shadow edges as strong as real ones in KITTI's street scenes.
const SHADOW_LIGHT: [f64; 2] = [0.3, 0.7];
/// Width of the shadow's edge in units of the wave sum: a penumbra of one or two pixels.
const SHADOW_SOFTNESS: f32 = 0.1;

/// A shadow cast over a sample's image, with no counterpart in its depth or target: the
/// region where a sum of random plane waves exceeds a threshold, darkened. Its edges are
/// image edges that are no depth edges, the kind the image network must learn to leave out.
#[derive(Debug, Clone, PartialEq)]
struct Shadow {
    /// Each wave's wave vector (radians per sample pixel, x and y) and phase.
    waves: [(f32, f32, f32); SHADOW_WAVES],
    /// The wave sum's mean above which a pixel is in shadow, in [-0.3, 0.3].
    threshold: f32,
    /// The factor of the intensities in full shadow.
    light: f32,
}

impl Shadow {
    fn draw(r: &mut SplitMix64) -> Shadow {
        let waves = std::array::from_fn(|_| {
            let [lo, hi] = SHADOW_WAVELENGTHS;
            let k = std::f64::consts::TAU / r.uniform(lo, hi);
            let theta = r.uniform(0.0, std::f64::consts::PI);
            let phase = r.uniform(0.0, std::f64::consts::TAU);
            (
                (k * theta.cos()) as f32,
                (k * theta.sin()) as f32,
                phase as f32,
            )
        });
        Shadow {
            waves,
            threshold: r.uniform(-0.3, 0.3) as f32,
            light: r.uniform(SHADOW_LIGHT[0], SHADOW_LIGHT[1]) as f32,
        }
    }

    /// The factor of the intensity at sample pixel (`x`, `y`): 1 in light, `light` in shadow.
    fn factor(&self, x: usize, y: usize) -> f32 {
        let (x, y) = (x as f32, y as f32);
        let sum: f32 = self
            .waves
            .iter()
            .map(|&(kx, ky, phase)| (kx * x + ky * y + phase).cos())
            .sum();
        let shade =
            ((sum / SHADOW_WAVES as f32 - self.threshold) / SHADOW_SOFTNESS + 0.5).clamp(0.0, 1.0);
        1.0 - shade * (1.0 - self.light)
    }
}

/// Pixel `i` of a sample row, mirrored when flipping.
fn column(i: usize, width: usize, flip: bool) -> usize {
    if flip {
        width - 1 - i
    } else {
        i
    }
}

impl Augmentation {
    /// Draws one sample's augmentation for a `w` x `h` frame. Draws happen in a fixed order and
    /// the later options draw only when on, so a config without them draws exactly as before
    /// they existed.
    pub fn draw(r: &mut SplitMix64, augment: &AugmentConfig, w: usize, h: usize) -> Self {
        let (cw, ch) = augment
            .crop
            .map_or((w, h), |[cw, ch]| (cw as usize, ch as usize));
        let x0 = r.below(w - cw + 1);
        let y0 = r.below(h - ch + 1);
        let flip = augment.flip && r.next_f64() < 0.5;
        let b = augment.brightness as f64;
        let gain = r.uniform(1.0 - b, 1.0 + b) as f32;
        let offset = r.uniform(-b / 2.0, b / 2.0) as f32;
        let zoom = augment.zoom.map(|[lo, hi]| {
            let factor = r.uniform(lo as f64, hi as f64).max(1.0);
            let (sw, sh) = (cw as f64 / factor, ch as f64 / factor);
            // The source window's top-left corner, in frame pixels (pixel edges).
            let left = r.uniform(0.0, w as f64 - sw);
            let top = r.uniform(0.0, h as f64 - sh);
            FitToSize {
                scale: factor,
                offset_x: left * factor,
                offset_y: top * factor,
                source_width: w as u32,
                source_height: h as u32,
                width: cw as u32,
                height: ch as u32,
            }
        });
        let gamma = if augment.gamma > 0.0 {
            (1.0 + augment.gamma as f64).powf(r.uniform(-1.0, 1.0)) as f32
        } else {
            1.0
        };
        let noise_seed = if augment.noise > 0.0 { r.next_u64() } else { 0 };
        let shadow = (augment.shadows > 0.0 && r.next_f64() < augment.shadows as f64)
            .then(|| Shadow::draw(r));
        Augmentation {
            x0,
            y0,
            cw,
            ch,
            flip,
            gain,
            offset,
            zoom,
            gamma,
            noise: augment.noise,
            noise_seed,
            shadow,
        }
    }

    /// Appends the sample of `map` (crop, zoom and mirror) to `out`; an error if `map` is not
    /// the size the augmentation was drawn for.
    pub fn cut(&self, map: &ImageF32, out: &mut Vec<f32>, how: Resample) -> Result<()> {
        let w = map.width as usize;
        let Some(fit) = self.zoom else {
            for y in self.y0..self.y0 + self.ch {
                let row = &map.data[y * w + self.x0..y * w + self.x0 + self.cw];
                if self.flip {
                    out.extend(row.iter().rev());
                } else {
                    out.extend_from_slice(row);
                }
            }
            return Ok(());
        };
        let start = out.len();
        match how {
            Resample::Bilinear => {
                // Upscaling, the network fit's tent filter is bilinear.
                let sample = fit_gray(map, &fit)?;
                for row in sample.data.chunks_exact(self.cw) {
                    if self.flip {
                        out.extend(row.iter().rev());
                    } else {
                        out.extend_from_slice(row);
                    }
                }
            }
            Resample::Nearest => {
                out.resize(start + self.cw * self.ch, 0.0);
                let h = map.height as usize;
                for j in 0..self.ch {
                    for i in 0..self.cw {
                        let (sx, sy) = fit.to_source(i as f64, j as f64);
                        let x = (sx.round().max(0.0) as usize).min(w - 1);
                        let y = (sy.round().max(0.0) as usize).min(h - 1);
                        out[start + j * self.cw + column(i, self.cw, self.flip)] =
                            map.data[y * w + x];
                    }
                }
            }
            Resample::Scatter => {
                out.resize(start + self.cw * self.ch, 0.0);
                let h = map.height as usize;
                // The frame pixels that can land in the sample: its corners mapped back.
                let (x_lo, y_lo) = fit.to_source(-0.5, -0.5);
                let (x_hi, y_hi) = fit.to_source(self.cw as f64 - 0.5, self.ch as f64 - 0.5);
                let xs = x_lo.floor().max(0.0) as usize..(x_hi.ceil().max(0.0) as usize + 1).min(w);
                let ys = y_lo.floor().max(0.0) as usize..(y_hi.ceil().max(0.0) as usize + 1).min(h);
                for y in ys {
                    for x in xs.clone() {
                        let v = map.data[y * w + x];
                        let (ti, tj) = fit.to_target(x as f64, y as f64);
                        let (i, j) = (ti.round(), tj.round());
                        if v > 0.0
                            && (0.0..self.cw as f64).contains(&i)
                            && (0.0..self.ch as f64).contains(&j)
                        {
                            // With a factor of at least 1, neighbouring returns land on
                            // distinct pixels, so no return overwrites another.
                            out[start
                                + j as usize * self.cw
                                + column(i as usize, self.cw, self.flip)] = v;
                        }
                    }
                }
            }
        }
        Ok(())
    }

    /// Appends the sample of the camera image `grey`, jittered: a cast shadow (on the light,
    /// before the camera's response), gamma, then gain and offset, then noise, clamped to
    /// [0, 1].
    pub fn cut_image(&self, grey: &ImageF32, out: &mut Vec<f32>) -> Result<()> {
        self.cut_jittered(grey, out, self.noise_seed)
    }

    /// Appends the samples of a colour image's red, green and blue planes, jittered as
    /// [`cut_image`](Self::cut_image) jitters grey: one geometry, shadow, gamma, gain and offset
    /// for the three (a change of light, not of hue), sensor noise of its own in each.
    pub fn cut_colour(&self, planes: &[ImageF32; 3], out: &mut Vec<f32>) -> Result<()> {
        for (c, plane) in planes.iter().enumerate() {
            let seed = self.noise_seed ^ (c as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
            self.cut_jittered(plane, out, seed)?;
        }
        Ok(())
    }

    fn cut_jittered(&self, grey: &ImageF32, out: &mut Vec<f32>, noise_seed: u64) -> Result<()> {
        let start = out.len();
        self.cut(grey, out, Resample::Bilinear)?;
        let mut noise = (self.noise > 0.0).then(|| SplitMix64::new(noise_seed));
        for (i, v) in out[start..].iter_mut().enumerate() {
            let mut x = *v;
            if let Some(shadow) = &self.shadow {
                x *= shadow.factor(i % self.cw, i / self.cw);
            }
            if self.gamma != 1.0 {
                x = x.max(0.0).powf(self.gamma);
            }
            x = x * self.gain + self.offset;
            if let Some(r) = noise.as_mut() {
                x += self.noise * standard_normal(r);
            }
            *v = x.clamp(0.0, 1.0);
        }
        Ok(())
    }
}

/// A standard normal draw (Box-Muller).
fn standard_normal(r: &mut SplitMix64) -> f32 {
    let u1 = r.next_f64().max(f64::MIN_POSITIVE);
    let u2 = r.next_f64();
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every pixel holds its own coordinates, `x + 1000 y`.
    fn coordinates(w: u32, h: u32) -> ImageF32 {
        let data = (0..h)
            .flat_map(|y| (0..w).map(move |x| (x + 1000 * y) as f32))
            .collect();
        ImageF32::from_vec(w, h, data).unwrap()
    }

    fn crop_config(zoom: Option<[f32; 2]>) -> AugmentConfig {
        AugmentConfig {
            crop: Some([16, 8]),
            flip: true,
            zoom,
            ..AugmentConfig::default()
        }
    }

    #[test]
    fn crops_keep_image_depth_and_target_aligned() {
        let augment = crop_config(None);
        let frame = coordinates(48, 20);
        let mut r = SplitMix64::new(5);
        let mut flipped = 0;
        for _ in 0..50 {
            let a = Augmentation::draw(&mut r, &augment, 48, 20);
            assert!(a.x0 + 16 <= 48 && a.y0 + 8 <= 20);
            flipped += a.flip as usize;
            let (mut image, mut depth, mut edges) = (Vec::new(), Vec::new(), Vec::new());
            a.cut(&frame, &mut image, Resample::Bilinear).unwrap();
            a.cut(&frame, &mut depth, Resample::Scatter).unwrap();
            a.cut(&frame, &mut edges, Resample::Bilinear).unwrap();
            assert_eq!(image, depth);
            assert_eq!(image, edges);
            for j in 0..8 {
                for i in 0..16 {
                    let x = if a.flip { a.x0 + 15 - i } else { a.x0 + i };
                    let expected = (x + 1000 * (a.y0 + j)) as f32;
                    assert_eq!(
                        image[j * 16 + i],
                        expected,
                        "({i}, {j}) of {:?}",
                        (a.x0, a.y0, a.flip)
                    );
                }
            }
        }
        assert!((10..40).contains(&flipped), "{flipped} of 50 flipped");
    }

    /// Under zoom the image and target sample the frame where the sample's pixel centres map
    /// back to, and a sparse depth map's returns land on the sample pixel nearest their
    /// magnified position: each return holds the coordinates of a frame pixel within half a
    /// sample pixel of where the bilinear image says that sample pixel looks.
    #[test]
    fn zoomed_samples_keep_image_depth_and_target_aligned() {
        let augment = crop_config(Some([1.3, 2.5]));
        let (w, h) = (48u32, 20u32);
        let plane = |f: fn(u32, u32) -> f32| {
            ImageF32::from_vec(
                w,
                h,
                (0..h).flat_map(|y| (0..w).map(move |x| f(x, y))).collect(),
            )
            .unwrap()
        };
        let (xs, ys) = (plane(|x, _| x as f32), plane(|_, y| y as f32));
        // A sparse map: every third pixel of every second row holds a return, coded with its
        // position.
        let sparse = plane(|x, y| {
            if y % 2 == 0 && x % 3 == 0 {
                (x + 1000 * y) as f32 + 1.0
            } else {
                0.0
            }
        });
        let mut r = SplitMix64::new(9);
        for _ in 0..50 {
            let a = Augmentation::draw(&mut r, &augment, w as usize, h as usize);
            let fit = a.zoom.unwrap();
            let factor = fit.scale;
            let (left, top) = (fit.offset_x / factor, fit.offset_y / factor);
            assert!((1.3..=2.5).contains(&factor));
            let (mut image_x, mut image_y, mut depth) = (Vec::new(), Vec::new(), Vec::new());
            a.cut(&xs, &mut image_x, Resample::Bilinear).unwrap();
            a.cut(&ys, &mut image_y, Resample::Bilinear).unwrap();
            a.cut(&sparse, &mut depth, Resample::Scatter).unwrap();
            assert_eq!(image_x.len(), 16 * 8);
            let mut returns = 0;
            for j in 0..8 {
                for i in 0..16 {
                    // The sample pixel's centre mapped back to the frame.
                    let fi = if a.flip { 15 - i } else { i };
                    let ex = left + (fi as f64 + 0.5) / factor - 0.5;
                    let ey = top + (j as f64 + 0.5) / factor - 0.5;
                    let (sx, sy) = (image_x[j * 16 + i] as f64, image_y[j * 16 + i] as f64);
                    assert!((sx - ex.clamp(0.0, 47.0)).abs() < 1e-3, "x {sx} vs {ex}");
                    assert!((sy - ey.clamp(0.0, 19.0)).abs() < 1e-3, "y {sy} vs {ey}");
                    let d = depth[j * 16 + i];
                    if d > 0.0 {
                        returns += 1;
                        let d = d as f64 - 1.0;
                        let (dx, dy) = (d % 1000.0, (d / 1000.0).floor());
                        assert!(
                            (dx - ex).abs() <= 0.5 / factor + 1e-9
                                && (dy - ey).abs() <= 0.5 / factor + 1e-9,
                            "return from ({dx}, {dy}) on sample pixel mapping to ({ex}, {ey})"
                        );
                    }
                }
            }
            // Every return inside the window lands once: about one in six of its pixels.
            let window = (16.0 / factor) * (8.0 / factor);
            assert!(
                (returns as f64) >= window / 6.0 - 8.0 && (returns as f64) <= window / 6.0 + 8.0,
                "{returns} returns from a window of {window:.0} pixels"
            );
        }
    }

    #[test]
    fn jittered_images_stay_in_range_and_are_reproducible() {
        let augment = AugmentConfig {
            brightness: 0.5,
            gamma: 1.0,
            noise: 0.2,
            ..AugmentConfig::default()
        };
        let grey = ImageF32::from_vec(4, 2, vec![0.0, 0.3, 0.7, 1.0, 0.5, 0.5, 0.5, 0.5]).unwrap();
        let mut r = SplitMix64::new(3);
        let mut gammas = Vec::new();
        for _ in 0..20 {
            let a = Augmentation::draw(&mut r, &augment, 4, 2);
            gammas.push(a.gamma);
            let (mut out, mut again) = (Vec::new(), Vec::new());
            a.cut_image(&grey, &mut out).unwrap();
            a.cut_image(&grey, &mut again).unwrap();
            assert_eq!(out, again);
            assert!(out.iter().all(|v| (0.0..=1.0).contains(v)));
            assert!(
                out[4..].iter().any(|&v| v != out[4]),
                "noise varies per pixel"
            );
        }
        assert!(gammas.iter().all(|g| (0.5..=2.0).contains(g)));
        assert!(gammas.iter().any(|&g| g < 0.9) && gammas.iter().any(|&g| g > 1.1));
    }

    #[test]
    fn colour_planes_share_the_grey_geometry_and_light_with_noise_of_their_own() {
        let frame = coordinates(48, 20);
        let scaled = |k: f32| {
            ImageF32::from_vec(
                48,
                20,
                frame.data.iter().map(|v| v * k / 20_000.0).collect(),
            )
            .unwrap()
        };
        let planes = [scaled(1.0), scaled(0.5), scaled(0.25)];
        let geometry = AugmentConfig {
            zoom: Some([1.0, 1.5]),
            brightness: 0.3,
            shadows: 1.0,
            ..crop_config(None)
        };
        let noisy = AugmentConfig {
            noise: 0.1,
            ..geometry.clone()
        };
        let mut r = SplitMix64::new(11);
        for _ in 0..20 {
            let a = Augmentation::draw(&mut r, &geometry, 48, 20);
            let mut colour = Vec::new();
            a.cut_colour(&planes, &mut colour).unwrap();
            assert_eq!(colour.len(), 3 * 16 * 8);
            for (c, plane) in planes.iter().enumerate() {
                let mut alone = Vec::new();
                a.cut_image(plane, &mut alone).unwrap();
                assert_eq!(&colour[c * 128..(c + 1) * 128], &alone[..], "plane {c}");
            }
            let a = Augmentation::draw(&mut r, &noisy, 48, 20);
            let (mut colour, mut again) = (Vec::new(), Vec::new());
            a.cut_colour(
                &[planes[0].clone(), planes[0].clone(), planes[0].clone()],
                &mut colour,
            )
            .unwrap();
            a.cut_colour(
                &[planes[0].clone(), planes[0].clone(), planes[0].clone()],
                &mut again,
            )
            .unwrap();
            assert_eq!(colour, again, "reproducible");
            assert_ne!(
                colour[..128],
                colour[128..256],
                "each plane draws its own noise"
            );
        }
    }

    #[test]
    fn shadows_darken_only_the_image_in_soft_edged_regions_reproducibly() {
        let augment = AugmentConfig {
            shadows: 1.0,
            ..AugmentConfig::default()
        };
        let (w, h) = (64usize, 48usize);
        let grey = ImageF32::from_vec(w as u32, h as u32, vec![0.8; w * h]).unwrap();
        let mut r = SplitMix64::new(5);
        let mut shaded_shares = Vec::new();
        for _ in 0..20 {
            let a = Augmentation::draw(&mut r, &augment, w, h);
            let (mut out, mut again, mut depth) = (Vec::new(), Vec::new(), Vec::new());
            a.cut_image(&grey, &mut out).unwrap();
            a.cut_image(&grey, &mut again).unwrap();
            assert_eq!(out, again);
            // The depth (and the target) are cut as without shadows.
            a.cut(&grey, &mut depth, Resample::Nearest).unwrap();
            assert!(depth.iter().all(|&v| v == 0.8));
            let light = a.shadow.as_ref().unwrap().light;
            assert!((0.3..=0.7).contains(&light));
            // Light keeps the intensity, full shadow scales it by `light`, the edge between.
            assert!(out
                .iter()
                .all(|&v| v <= 0.8 + 1e-6 && v >= 0.8 * light - 1e-6));
            let shaded = out.iter().filter(|&&v| v < 0.8 * light + 1e-4).count();
            shaded_shares.push(shaded as f64 / out.len() as f64);
            let edge = out
                .iter()
                .filter(|&&v| v > 0.8 * light + 1e-4 && v < 0.8 - 1e-4)
                .count();
            assert!(
                edge < out.len() / 3,
                "{edge} of {} pixels on a shadow edge",
                out.len()
            );
        }
        // Some samples mostly lit, some mostly shaded, most a mix.
        assert!(shaded_shares.iter().any(|&s| s < 0.3) && shaded_shares.iter().any(|&s| s > 0.5));
        // Off, nothing is drawn: the next draws are those of a config without the option.
        let (mut a, mut b) = (SplitMix64::new(9), SplitMix64::new(9));
        let off = AugmentConfig {
            shadows: 0.0,
            ..augment.clone()
        };
        let plain = Augmentation::draw(&mut a, &AugmentConfig::default(), w, h);
        assert_eq!(Augmentation::draw(&mut b, &off, w, h), plain);
        assert_eq!(a.next_u64(), b.next_u64());
        assert!(plain.shadow.is_none());
    }
}
