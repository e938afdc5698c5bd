//! Randomised appearance of the synthetic streets: surfaces whose textures have strong edges
//! that are not depth edges (bricks, stripes, tiles, checks, blotches, posters, road and kerb
//! paint), random colours per object, and a camera whose lighting, exposure, white balance,
//! gamma, blur and noise vary per drive. All of it is drawn from the drive's seed, so a data set
//! stays a function of its config.
//!
//! Why: a network pretrained on plain synthetic streets can learn "every strong image edge is a
//! depth edge", which real facades, paint and shadows break. With texture edges everywhere the
//! image network must learn which edges are geometric.

use std::str::FromStr;

use serde::{Deserialize, Serialize};

use super::scene::{hash01, value_noise};
use crate::error::DataError;
use crate::sampler::SplitMix64;

/// How much of what the camera sees the generator varies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Appearance {
    /// The original streets: six facade colours, bricks and windows, fixed lighting and camera.
    #[default]
    Plain,
    /// Random textures, colours, paint, scene furniture, lighting, camera response and rig
    /// height and pitch, per drive and per object.
    Randomised,
}

impl FromStr for Appearance {
    type Err = DataError;
    fn from_str(s: &str) -> Result<Self, DataError> {
        match s {
            "plain" => Ok(Appearance::Plain),
            "randomised" => Ok(Appearance::Randomised),
            _ => Err(DataError::UnknownChoice {
                what: "appearance",
                value: s.into(),
                choices: "plain or randomised",
            }),
        }
    }
}

impl std::fmt::Display for Appearance {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Appearance::Plain => "plain",
            Appearance::Randomised => "randomised",
        })
    }
}

/// A surface texture in surface coordinates (s along the surface, t up it), in metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pattern {
    /// The first colour only.
    Uniform,
    /// Running bond; `scale` is the brick length, courses are 0.4 of it.
    Bricks,
    /// Horizontal stripes of the two colours, each half a period high.
    HorizontalStripes,
    /// Vertical stripes of the two colours, each half a period wide.
    VerticalStripes,
    /// Square tiles with joints of the second colour.
    Tiles,
    /// A checkerboard of `scale`-sided squares of the two colours.
    Checker,
    /// Thresholded noise: foliage-, camouflage- or graffiti-like blotches with hard outlines.
    Blotches,
}

const PATTERNS: [Pattern; 7] = [
    Pattern::Uniform,
    Pattern::Bricks,
    Pattern::HorizontalStripes,
    Pattern::VerticalStripes,
    Pattern::Tiles,
    Pattern::Checker,
    Pattern::Blotches,
];

/// Windows of a facade: one row per floor above the ground floor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Windows {
    /// Floor height, metres; every floor above the ground floor has a row of windows.
    pub floor: f32,
    /// Horizontal spacing of the windows, metres.
    pub pitch: f32,
    /// Horizontal offset of the window columns, metres.
    pub phase: f32,
}

/// Posters and signs pasted flat on a surface: cells of `POSTER_CELL` metres, a share of them
/// holding a rectangle of two random colours.
const POSTER_CELL: [f32; 2] = [4.0, 3.0];

/// A randomised surface: colours, texture, optional windows and posters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Surface {
    /// The main colour, linear RGB in [0, 1].
    pub colour: [f32; 3],
    /// The pattern's second colour (joints, stripes, checks, blotches), linear RGB in [0, 1].
    pub colour2: [f32; 3],
    /// The texture.
    pub pattern: Pattern,
    /// Metres per pattern period.
    pub scale: f32,
    /// Rows of windows, for facades.
    pub windows: Option<Windows>,
    /// Share of poster cells that hold a poster.
    pub posters: f32,
    /// Seeds this surface's noise and posters, so no two surfaces look alike.
    pub salt: u64,
}

/// A colour of random hue, saturation and value (linear RGB in [0, 1]).
pub fn random_colour(rng: &mut SplitMix64, saturation: [f64; 2], value: [f64; 2]) -> [f32; 3] {
    hsv(
        rng.next_f64() as f32,
        rng.uniform(saturation[0], saturation[1]) as f32,
        rng.uniform(value[0], value[1]) as f32,
    )
}

fn hsv(h: f32, s: f32, v: f32) -> [f32; 3] {
    let h6 = (h.rem_euclid(1.0)) * 6.0;
    let c = v * s;
    let x = c * (1.0 - ((h6 % 2.0) - 1.0).abs());
    let (r, g, b) = match h6 as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    [r + m, g + m, b + m]
}

/// Relative luminance of a linear RGB colour.
pub fn luminance(c: [f32; 3]) -> f32 {
    0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]
}

/// LiDAR reflectance of painted and textured surfaces: it follows the paint's brightness, as
/// retro-reflective and light paints return more.
pub fn painted_reflectance(albedo: [f32; 3]) -> f32 {
    (0.08 + 0.7 * luminance(albedo)).clamp(0.0, 1.0)
}

impl Surface {
    /// A random surface; facades get windows.
    pub fn random(rng: &mut SplitMix64, windows: bool) -> Surface {
        let colour = random_colour(rng, [0.05, 0.7], [0.2, 0.9]);
        let contrast = if rng.next_f64() < 0.5 {
            // A darker or lighter shade of the same colour.
            let k = rng.uniform(0.35, 1.8) as f32;
            colour.map(|c| (c * k).min(1.0))
        } else {
            random_colour(rng, [0.0, 0.8], [0.1, 0.95])
        };
        let pattern = PATTERNS[rng.below(PATTERNS.len())];
        let scale = match pattern {
            Pattern::Bricks => rng.uniform(0.3, 0.7),
            Pattern::Tiles | Pattern::Checker => rng.uniform(0.3, 1.5),
            Pattern::Blotches => rng.uniform(0.4, 2.5),
            _ => rng.uniform(0.2, 1.2),
        } as f32;
        let windows = windows.then(|| Windows {
            floor: rng.uniform(2.8, 3.8) as f32,
            pitch: rng.uniform(1.8, 3.6) as f32,
            phase: rng.uniform(0.0, 3.0) as f32,
        });
        Surface {
            colour,
            colour2: contrast,
            pattern,
            scale,
            windows,
            posters: if rng.next_f64() < 0.5 {
                rng.uniform(0.1, 0.5) as f32
            } else {
                0.0
            },
            salt: rng.next_u64(),
        }
    }

    /// Colour at surface coordinates (s along, t up).
    pub fn albedo(&self, s: f32, t: f32) -> [f32; 3] {
        if let Some(c) = self.poster(s, t) {
            return c;
        }
        if let Some(w) = &self.windows {
            let tf = t / w.floor;
            let (row, floor) = (tf.fract(), tf.floor());
            let sc = ((s + w.phase) / w.pitch).rem_euclid(1.0);
            if floor >= 1.0 && (0.3..0.8).contains(&row) && (0.25..0.75).contains(&sc) {
                let g = 0.08 + 0.06 * value_noise(s * 0.7, t * 0.7, self.salt ^ 7);
                return [g, g * 1.1, g * 1.3];
            }
        }
        let second = match self.pattern {
            Pattern::Uniform => false,
            Pattern::Bricks => {
                let course_height = 0.4 * self.scale;
                let course = (t / course_height).floor();
                let bs = s / self.scale + if course as i64 % 2 == 0 { 0.0 } else { 0.5 };
                (t / course_height).fract() < 0.12 || bs.rem_euclid(1.0) < 0.05
            }
            Pattern::HorizontalStripes => (t / self.scale).rem_euclid(1.0) < 0.5,
            Pattern::VerticalStripes => (s / self.scale).rem_euclid(1.0) < 0.5,
            Pattern::Tiles => {
                (s / self.scale).rem_euclid(1.0) < 0.08 || (t / self.scale).rem_euclid(1.0) < 0.08
            }
            Pattern::Checker => {
                ((s / self.scale).floor() as i64 + (t / self.scale).floor() as i64) % 2 == 0
            }
            Pattern::Blotches => value_noise(s / self.scale, t / self.scale, self.salt) > 0.2,
        };
        let base = if second { self.colour2 } else { self.colour };
        // Weathering: a slow, faint variation so that no surface is perfectly flat in colour.
        let v = 0.92 + 0.08 * value_noise(s * 0.5, t * 0.5, self.salt ^ 3);
        base.map(|c| c * v)
    }

    fn poster(&self, s: f32, t: f32) -> Option<[f32; 3]> {
        if self.posters <= 0.0 || t < 0.3 {
            return None;
        }
        let (cs, ct) = ((s / POSTER_CELL[0]).floor(), (t / POSTER_CELL[1]).floor());
        let (i, j) = (cs as i64, ct as i64);
        if hash01(i, j, self.salt ^ 0x9057) >= self.posters {
            return None;
        }
        let (fs, ft) = (s / POSTER_CELL[0] - cs, t / POSTER_CELL[1] - ct);
        let w = 0.3 + 0.5 * hash01(i, j, self.salt ^ 0x11);
        let h = 0.3 + 0.5 * hash01(i, j, self.salt ^ 0x12);
        let (s0, t0) = (0.1, 0.15);
        if !(s0..s0 + w).contains(&fs) || !(t0..t0 + h).contains(&ft) {
            return None;
        }
        // Two colours split by a band or a block: print-like hard edges inside the poster.
        let a = hsv(hash01(i, j, self.salt ^ 0x21), 0.8, 0.9);
        let b = hsv(hash01(i, j, self.salt ^ 0x22), 0.5, 0.25);
        let split = 0.3 + 0.4 * hash01(i, j, self.salt ^ 0x23);
        Some(if (ft - t0) / h < split { a } else { b })
    }
}

/// The ground of a randomised street: asphalt shade, lane paint, crossings, repair patches,
/// pavement colour.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RoadLook {
    /// Grey level of the asphalt, linear in [0, 1].
    pub asphalt: f32,
    /// Colour of lane lines and zebra crossings (white or yellow), linear RGB.
    pub lane_paint: [f32; 3],
    /// Metres between zebra crossings, and where the first one is.
    pub crossing_period: f32,
    /// x of the first zebra crossing's start, metres.
    pub crossing_phase: f32,
    /// Share of 3 m x 2 m cells with a repair patch of another shade.
    pub patches: f32,
    /// Colour of the pavement beyond the road, linear RGB.
    pub pavement: [f32; 3],
    /// Seeds the ground's noise and patches.
    pub salt: u64,
}

impl RoadLook {
    /// A random road look drawn from `rng`.
    pub fn random(rng: &mut SplitMix64) -> RoadLook {
        let white = rng.next_f64() < 0.75;
        RoadLook {
            asphalt: rng.uniform(0.08, 0.3) as f32,
            lane_paint: if white {
                [0.85, 0.85, 0.82]
            } else {
                [0.85, 0.7, 0.15]
            },
            crossing_period: rng.uniform(50.0, 160.0) as f32,
            crossing_phase: rng.uniform(0.0, 50.0) as f32,
            patches: rng.uniform(0.0, 0.25) as f32,
            pavement: random_colour(rng, [0.0, 0.3], [0.25, 0.6]),
            salt: rng.next_u64(),
        }
    }

    /// Colour of the ground at (x, y); `road_half_width` separates road and pavement and
    /// `lane_marking` says whether (x, y) is on a lane line.
    pub fn albedo(&self, x: f32, y: f32, road_half_width: f32, lane_marking: bool) -> [f32; 3] {
        if y.abs() > road_half_width {
            let v = 0.85 + 0.15 * value_noise(x * 0.7, y * 0.7, self.salt ^ 1);
            return self.pavement.map(|c| c * v);
        }
        let in_crossing = (x - self.crossing_phase).rem_euclid(self.crossing_period) < 4.0;
        if lane_marking || (in_crossing && (y / 0.5).rem_euclid(2.0) < 1.0) {
            return self.lane_paint;
        }
        let (cx, cy) = ((x / 3.0).floor() as i64, (y / 2.0).floor() as i64);
        let shade = if hash01(cx, cy, self.salt ^ 2) < self.patches {
            self.asphalt * (0.5 + 1.2 * hash01(cx, cy, self.salt ^ 3))
        } else {
            self.asphalt
        };
        let g = shade * (1.0 + 0.3 * value_noise(x * 4.0, y * 4.0, self.salt ^ 4));
        [g, g, g * 1.04]
    }
}

/// How light becomes pixels: lighting, exposure, white balance, response curve, optics blur and
/// sensor noise. One per drive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorLook {
    /// Ambient light, added to every lit and shadowed surface.
    pub ambient: f32,
    /// Strength of the sun on a surface facing it, on top of `ambient`.
    pub sun: f32,
    /// Exposure gain from radiance to sensor value.
    pub gain: f32,
    /// Per-channel (RGB) gains.
    pub white_balance: [f32; 3],
    /// Response curve: the sensor writes `value^(1 / gamma)`.
    pub gamma: f32,
    /// Gaussian blur of the optics, in pixels (0: none).
    pub blur_sigma: f32,
    /// Standard deviation of the sensor noise per channel, in [0, 1] units.
    pub noise: f32,
    /// Frame-to-frame exposure variation (auto exposure), relative.
    pub exposure_jitter: f32,
    /// Sky colour at the horizon, linear RGB.
    pub sky_horizon: [f32; 3],
    /// Sky colour straight up, linear RGB.
    pub sky_zenith: [f32; 3],
}

impl SensorLook {
    /// The plain streets' camera (the generator's original constants).
    pub const PLAIN: SensorLook = SensorLook {
        ambient: 0.25,
        sun: 0.85,
        gain: 1.0,
        white_balance: [1.0, 1.0, 1.0],
        gamma: 2.2,
        blur_sigma: 0.0,
        noise: 0.012,
        exposure_jitter: 0.0,
        sky_horizon: [0.86, 0.89, 0.93],
        sky_zenith: [0.42, 0.58, 0.86],
    };

    /// A random camera and lighting drawn from `rng`: overcast or sunny, and its own response.
    pub fn random(rng: &mut SplitMix64) -> SensorLook {
        // Overcast days: much ambient light, little sun, soft shadows; sunny days the reverse.
        let overcast = rng.next_f64() as f32;
        let grey_sky = 0.6 + 0.35 * overcast;
        SensorLook {
            ambient: 0.12 + 0.4 * overcast,
            sun: 1.05 - 0.8 * overcast,
            gain: rng.uniform(0.65, 1.5) as f32,
            white_balance: std::array::from_fn(|_| rng.uniform(0.85, 1.15) as f32),
            gamma: rng.uniform(1.8, 2.6) as f32,
            blur_sigma: if rng.next_f64() < 0.5 {
                0.0
            } else {
                rng.uniform(0.3, 1.2) as f32
            },
            noise: rng.uniform(0.004, 0.03) as f32,
            exposure_jitter: rng.uniform(0.0, 0.12) as f32,
            sky_horizon: [grey_sky, grey_sky + 0.02, grey_sky + 0.04],
            sky_zenith: [
                0.42 + 0.4 * overcast,
                0.58 + 0.25 * overcast,
                0.86 - 0.05 * overcast,
            ],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colours_stay_in_range_and_surfaces_have_edges() {
        let mut rng = SplitMix64::new(3);
        let mut two_tone = 0;
        for _ in 0..200 {
            let s = Surface::random(&mut rng, true);
            let mut seen = Vec::new();
            for i in 0..400 {
                let c = s.albedo(i as f32 * 0.037, (i % 40) as f32 * 0.21);
                assert!(c.iter().all(|v| (0.0..=1.0).contains(v)), "{c:?}");
                seen.push(luminance(c));
            }
            let (lo, hi) = seen
                .iter()
                .fold((f32::MAX, f32::MIN), |(a, b), &v| (a.min(v), b.max(v)));
            two_tone += (hi - lo > 0.05) as usize;
        }
        // Nearly every surface shows texture, windows or posters.
        assert!(two_tone > 180, "{two_tone} of 200 textured");
    }

    #[test]
    fn appearance_parses_and_names_itself() {
        for a in [Appearance::Plain, Appearance::Randomised] {
            assert_eq!(a.to_string().parse::<Appearance>().unwrap(), a);
        }
        assert!("random".parse::<Appearance>().is_err());
    }
}
