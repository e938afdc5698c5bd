//! The procedural street: layout, objects and materials, all drawn from a seed.
//!
//! World frame: x along the street, y to the left, z up; the ground is the plane z = 0. The
//! vehicle drives in the right-hand lane (negative y) towards +x.

use super::appearance::{
    painted_reflectance, random_colour, Appearance, Pattern, RoadLook, SensorLook, Surface,
};
use super::geometry::{Bvh, Hit, Ray, Shape, Vec3, RAY_EPSILON};
use crate::sampler::SplitMix64;

/// Width of each driving lane, metres; the centre line is at y = 0.
pub const LANE_WIDTH: f32 = 3.5;
/// Width of the parking lane outside each driving lane, metres.
pub const PARKING_WIDTH: f32 = 2.2;
/// Distance from the centre line to the kerb, metres.
pub const ROAD_HALF_WIDTH: f32 = LANE_WIDTH + PARKING_WIDTH;
/// Width of each sidewalk, metres.
pub const SIDEWALK_WIDTH: f32 = 3.5;
/// Height of sidewalks and kerbs above the road, metres.
pub const KERB_HEIGHT: f32 = 0.15;
/// Metres of street before the first frame and beyond the last one (the LiDAR sees 120 m).
pub const STREET_MARGIN_BEHIND: f32 = 60.0;
/// Metres of street beyond the last frame (see [`STREET_MARGIN_BEHIND`]).
pub const STREET_MARGIN_AHEAD: f32 = 160.0;
/// Length of the pieces long objects (sidewalks, kerbs) are cut into.
const SEGMENT_LENGTH: f32 = 20.0;

/// What a surface is made of: its colour (albedo) and LiDAR reflectance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Material {
    /// The plain street's road, with its lane markings.
    Asphalt,
    /// The plain street's sidewalk: 0.5 m paving slabs.
    Sidewalk,
    /// The plain street's kerb stones.
    Kerb,
    /// The plain street's ground beyond the road, seen past the sidewalks.
    Pavement,
    /// A plain building's facade with rows of windows, plastered or brick.
    Facade {
        /// Base colour, linear RGB in [0, 1].
        colour: [f32; 3],
        /// Whether the wall is 0.5 m x 0.2 m bricks rather than plaster.
        brick: bool,
        /// Floor height, metres; windows start on the first floor.
        floor: f32,
        /// Horizontal spacing of the windows, metres.
        window_pitch: f32,
        /// Horizontal offset of the window columns, metres.
        window_phase: f32,
    },
    /// Flat roof slabs.
    Roof,
    /// A parked car's body paint, linear RGB.
    Paint([f32; 3]),
    /// A parked car's windows.
    Glass,
    /// A parked car's tyres.
    Tyre,
    /// Tree trunks.
    Bark,
    /// Tree crowns, of the given leaf colour (linear RGB).
    Foliage([f32; 3]),
    /// Lamps, sign poles and metal fences.
    Metal,
    /// A randomised surface (appearance `randomised`).
    Surface(Surface),
    /// The randomised ground: road, paint and pavement.
    Ground(RoadLook),
}

/// Surface coordinates of a point: along the surface and up it (for horizontal faces, x and y).
fn surface_coordinates(p: &Vec3, n: &Vec3) -> (f32, f32) {
    let s = if n.x.abs() > 0.5 { p.y } else { p.x };
    let t = if n.z.abs() > 0.5 { p.y } else { p.z };
    (s, t)
}

impl Material {
    /// LiDAR reflectance in [0, 1].
    pub fn reflectance(&self, p: &Vec3, n: &Vec3) -> f32 {
        match self {
            Material::Surface(_) | Material::Ground(_) => painted_reflectance(self.albedo(p, n)),
            Material::Asphalt => {
                if lane_marking(p) {
                    0.75
                } else {
                    0.12
                }
            }
            Material::Sidewalk | Material::Pavement => 0.3,
            Material::Kerb => 0.35,
            Material::Facade { brick, .. } => {
                if *brick {
                    0.33
                } else {
                    0.5
                }
            }
            Material::Roof => 0.2,
            Material::Paint(_) => 0.55,
            Material::Glass => 0.06,
            Material::Tyre => 0.04,
            Material::Bark => 0.25,
            Material::Foliage(_) => 0.3,
            Material::Metal => 0.6,
        }
    }

    /// Surface colour (linear RGB in [0, 1]) at world point `p` with outward normal `n`.
    pub fn albedo(&self, p: &Vec3, n: &Vec3) -> [f32; 3] {
        match *self {
            Material::Asphalt => {
                if lane_marking(p) {
                    let g = 0.78 + 0.08 * value_noise(p.x * 3.0, p.y * 3.0, 11);
                    [g, g, g * 0.97]
                } else {
                    let g = 0.16
                        + 0.06 * value_noise(p.x * 4.0, p.y * 4.0, 1)
                        + 0.04 * value_noise(p.x * 0.3, p.y * 0.3, 2);
                    [g, g, g * 1.04]
                }
            }
            Material::Sidewalk => {
                // 0.5 m paving slabs with darker joints.
                let joint = (p.x * 2.0).fract().abs() < 0.05 || (p.y * 2.0).fract().abs() < 0.05;
                let g = if joint {
                    0.32
                } else {
                    0.55 + 0.05 * value_noise(p.x * 2.0, p.y * 2.0, 3)
                };
                [g, g * 0.98, g * 0.95]
            }
            Material::Kerb => [0.62, 0.62, 0.6],
            Material::Pavement => {
                let g = 0.42 + 0.06 * value_noise(p.x, p.y, 4);
                [g * 0.95, g, g * 0.9]
            }
            Material::Facade {
                colour,
                brick,
                floor,
                window_pitch,
                window_phase,
            } => {
                // Facade coordinates: s along the wall, z up.
                let s = if n.x.abs() > 0.5 { p.y } else { p.x };
                facade_colour(colour, brick, floor, window_pitch, window_phase, s, p.z)
            }
            Material::Roof => [0.3, 0.27, 0.26],
            Material::Paint(c) => c,
            Material::Glass => [0.08, 0.1, 0.13],
            Material::Tyre => [0.05, 0.05, 0.05],
            Material::Bark => {
                let g = 0.8 + 0.2 * value_noise(p.z * 6.0, (p.x + p.y) * 6.0, 5);
                [0.3 * g, 0.22 * g, 0.15 * g]
            }
            Material::Foliage(c) => {
                let g = 0.7 + 0.5 * value_noise(p.x * 3.0 + p.z * 2.0, p.y * 3.0 - p.z, 6);
                [c[0] * g, c[1] * g, c[2] * g]
            }
            Material::Metal => [0.45, 0.47, 0.5],
            Material::Surface(surface) => {
                let (s, t) = surface_coordinates(p, n);
                surface.albedo(s, t)
            }
            Material::Ground(road) => road.albedo(p.x, p.y, ROAD_HALF_WIDTH, lane_marking(p)),
        }
    }
}

/// Dashed centre line and solid lines at the lane / parking boundary.
fn lane_marking(p: &Vec3) -> bool {
    const LINE: f32 = 0.075;
    let centre = p.y.abs() < LINE && (p.x / 9.0).rem_euclid(1.0) < 0.33;
    let edge = (p.y.abs() - LANE_WIDTH).abs() < LINE;
    centre || edge
}

fn facade_colour(
    colour: [f32; 3],
    brick: bool,
    floor: f32,
    pitch: f32,
    phase: f32,
    s: f32,
    z: f32,
) -> [f32; 3] {
    // Windows: one row per floor above the ground floor's door height, one per pitch.
    let zf = z / floor;
    let in_row = zf.fract();
    let floor_index = zf.floor();
    let sc = ((s + phase) / pitch).rem_euclid(1.0);
    let window = floor_index >= 1.0 && (0.3..0.8).contains(&in_row) && (0.25..0.75).contains(&sc);
    let frame = floor_index >= 1.0 && (0.27..0.83).contains(&in_row) && (0.22..0.78).contains(&sc);
    if window {
        let reflect = 0.1 + 0.06 * value_noise(s * 0.7, z * 0.7, 7);
        return [reflect, reflect * 1.1, reflect * 1.3];
    }
    if frame {
        return [0.85, 0.85, 0.82];
    }
    if brick {
        // 0.5 m x 0.2 m bricks, every other course offset by half a brick, 2 cm mortar.
        let course = (z / 0.2).floor();
        let bs = s / 0.5 + if course as i64 % 2 == 0 { 0.0 } else { 0.5 };
        let mortar = (z / 0.2).fract() < 0.1 || bs.rem_euclid(1.0) < 0.04;
        if mortar {
            return [0.7, 0.68, 0.64];
        }
        let v = 0.8 + 0.35 * hash01(bs.floor() as i64, course as i64, 8);
        return [colour[0] * v, colour[1] * v, colour[2] * v];
    }
    let v = 0.9 + 0.1 * value_noise(s * 0.8, z * 0.8, 9) + 0.04 * value_noise(s * 6.0, z * 6.0, 10);
    [colour[0] * v, colour[1] * v, colour[2] * v]
}

/// A hash of two integers and a salt to [0, 1).
pub fn hash01(x: i64, y: i64, salt: u64) -> f32 {
    let mut h = (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ salt.wrapping_mul(0x1656_67B1_9E37_79F9);
    h ^= h >> 31;
    h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h ^= h >> 29;
    (h >> 40) as f32 / (1u64 << 24) as f32
}

/// Smooth value noise in [-1, 1].
pub fn value_noise(x: f32, y: f32, salt: u64) -> f32 {
    let (xi, yi) = (x.floor(), y.floor());
    let (fx, fy) = (x - xi, y - yi);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let (xi, yi) = (xi as i64, yi as i64);
    let h = |dx: i64, dy: i64| hash01(xi + dx, yi + dy, salt);
    let top = h(0, 0) + (h(1, 0) - h(0, 0)) * sx;
    let bottom = h(0, 1) + (h(1, 1) - h(0, 1)) * sx;
    2.0 * (top + (bottom - top) * sy) - 1.0
}

/// What a ray met.
#[derive(Debug, Clone, Copy)]
pub struct SurfaceHit {
    /// Distance along the ray, metres.
    pub t: f32,
    /// The world point hit.
    pub point: Vec3,
    /// Outward unit normal there.
    pub normal: Vec3,
    /// The surface's material.
    pub material: Material,
}

/// The street: objects with their materials and the hierarchy over them. The ground plane is
/// handled analytically.
pub struct Scene {
    shapes: Vec<Shape>,
    materials: Vec<Material>,
    bvh: Bvh,
    /// Unit vector towards the sun.
    pub sun: Vec3,
    /// The randomised ground, or none for the plain one.
    road: Option<RoadLook>,
    /// How the camera renders this street.
    pub look: SensorLook,
}

impl Scene {
    fn ground_material(&self, p: &Vec3) -> Material {
        if let Some(road) = self.road {
            Material::Ground(road)
        } else if p.y.abs() <= ROAD_HALF_WIDTH {
            Material::Asphalt
        } else {
            Material::Pavement
        }
    }

    /// Nearest surface along the ray within `t_max`.
    pub fn cast(&self, ray: &Ray, t_max: f32) -> Option<SurfaceHit> {
        let mut best: Option<(f32, Vec3, Material)> = None;
        if ray.direction.z < -1e-6 {
            let t = -ray.origin.z / ray.direction.z;
            if t > RAY_EPSILON && t < t_max {
                let p = ray.origin + ray.direction * t;
                best = Some((t, Vec3::new(0.0, 0.0, 1.0), self.ground_material(&p)));
            }
        }
        let limit = best.map_or(t_max, |b| b.0);
        if let Some(Hit {
            t,
            normal,
            primitive,
        }) = self.bvh.intersect(&self.shapes, ray, limit)
        {
            best = Some((t, normal, self.materials[primitive as usize]));
        }
        best.map(|(t, normal, material)| SurfaceHit {
            t,
            point: ray.origin + ray.direction * t,
            normal,
            material,
        })
    }

    /// Whether the sun is blocked from `p` (ground included, it cannot block upward rays).
    pub fn in_shadow(&self, p: &Vec3, n: &Vec3) -> bool {
        let ray = Ray {
            origin: p + n * 0.01,
            direction: self.sun,
        };
        self.bvh.occluded(&self.shapes, &ray, 500.0)
    }

    /// Number of objects (shapes) in the street; the analytic ground plane is not one.
    pub fn object_count(&self) -> usize {
        self.shapes.len()
    }

    /// A street from `x_start` to `x_end`, varied by `seed`; with `Appearance::Randomised`,
    /// its textures, colours, furniture, lighting and camera response are drawn too.
    pub fn street(seed: u64, x_start: f32, x_end: f32, appearance: Appearance) -> Scene {
        let mut rng = SplitMix64::new(seed ^ 0x5EED_57EE7);
        let randomised = appearance == Appearance::Randomised;
        let mut b = Builder::default();
        let sidewalk_outer = ROAD_HALF_WIDTH + SIDEWALK_WIDTH;
        // The plain street draws nothing here, so its scenes are those of earlier versions.
        let road = randomised.then(|| RoadLook::random(&mut rng));
        for side in [-1.0f32, 1.0] {
            let (sidewalk, kerb) = if randomised {
                random_sidewalk(&mut rng)
            } else {
                (Material::Sidewalk, Material::Kerb)
            };
            // Sidewalk slab with its kerb face towards the road.
            let (y0, y1) = if side > 0.0 {
                (ROAD_HALF_WIDTH, sidewalk_outer)
            } else {
                (-sidewalk_outer, -ROAD_HALF_WIDTH)
            };
            let ky = side * ROAD_HALF_WIDTH;
            // In segments: one box the length of the street would make every node of the
            // hierarchy as long as the street, and every ray would test it.
            let mut x = x_start;
            while x < x_end {
                let x1 = (x + SEGMENT_LENGTH).min(x_end);
                b.add(
                    Shape::Cuboid {
                        min: Vec3::new(x, y0, 0.0),
                        max: Vec3::new(x1, y1, KERB_HEIGHT),
                    },
                    sidewalk,
                );
                b.add(
                    Shape::Cuboid {
                        min: Vec3::new(x, ky.min(ky + side * 0.2), 0.0),
                        max: Vec3::new(x1, ky.max(ky + side * 0.2), KERB_HEIGHT + 0.005),
                    },
                    kerb,
                );
                x = x1;
            }
            if randomised {
                add_random_buildings(&mut b, &mut rng, side, x_start, x_end, sidewalk_outer);
                add_random_furniture(&mut b, &mut rng, side, x_start, x_end);
            } else {
                add_buildings(&mut b, &mut rng, side, x_start, x_end, sidewalk_outer);
                add_street_furniture(&mut b, &mut rng, side, x_start, x_end);
            }
            add_parked_cars(&mut b, &mut rng, side, x_start, x_end, randomised);
        }
        let elevation = rng.uniform(30.0, 60.0).to_radians() as f32;
        let azimuth = rng.uniform(0.0, 360.0).to_radians() as f32;
        let sun = Vec3::new(
            elevation.cos() * azimuth.cos(),
            elevation.cos() * azimuth.sin(),
            elevation.sin(),
        );
        let look = if randomised {
            SensorLook::random(&mut rng)
        } else {
            SensorLook::PLAIN
        };
        let bvh = Bvh::build(&b.shapes);
        Scene {
            shapes: b.shapes,
            materials: b.materials,
            bvh,
            sun,
            road,
            look,
        }
    }
}

/// Sidewalk slabs of a random colour and tile size; kerbs grey or painted in stripes.
fn random_sidewalk(rng: &mut SplitMix64) -> (Material, Material) {
    let colour = random_colour(rng, [0.0, 0.25], [0.3, 0.7]);
    let sidewalk = Surface {
        colour,
        colour2: colour.map(|c| c * 0.6),
        pattern: Pattern::Tiles,
        scale: rng.uniform(0.3, 0.9) as f32,
        windows: None,
        posters: 0.0,
        salt: rng.next_u64(),
    };
    let painted = rng.next_f64() < 0.3;
    let kerb = Surface {
        colour: [0.62, 0.62, 0.6],
        colour2: if rng.next_f64() < 0.5 {
            [0.7, 0.1, 0.08]
        } else {
            [0.08, 0.08, 0.08]
        },
        pattern: if painted {
            Pattern::VerticalStripes
        } else {
            Pattern::Uniform
        },
        scale: rng.uniform(0.8, 2.0) as f32,
        windows: None,
        posters: 0.0,
        salt: rng.next_u64(),
    };
    (Material::Surface(sidewalk), Material::Surface(kerb))
}

/// Buildings of random textures with shop fronts standing proud of some facades, and open
/// plots between them, fenced, walled or empty.
fn add_random_buildings(
    b: &mut Builder,
    rng: &mut SplitMix64,
    side: f32,
    x_start: f32,
    x_end: f32,
    sidewalk_outer: f32,
) {
    let open_share = rng.uniform(0.05, 0.4);
    let mut x = x_start + rng.uniform(-5.0, 0.0) as f32;
    while x < x_end {
        if rng.next_f64() < open_share {
            let gap = rng.uniform(6.0, 25.0) as f32;
            let line = side * (sidewalk_outer + rng.uniform(0.0, 1.0) as f32);
            match rng.below(3) {
                0 => add_fence(b, rng, x, x + gap, line),
                1 => {
                    let height = rng.uniform(0.8, 2.2) as f32;
                    let (y0, y1) = (line.min(line + side * 0.3), line.max(line + side * 0.3));
                    b.add(
                        Shape::Cuboid {
                            min: Vec3::new(x, y0, 0.0),
                            max: Vec3::new(x + gap, y1, height),
                        },
                        Material::Surface(Surface::random(rng, false)),
                    );
                }
                _ => {}
            }
            x += gap;
            continue;
        }
        let width = rng.uniform(6.0, 26.0) as f32;
        let height = rng.uniform(4.0, 30.0) as f32;
        let depth = rng.uniform(8.0, 16.0) as f32;
        let setback = rng.uniform(0.0, 5.0) as f32;
        let near = side * (sidewalk_outer + setback);
        let far = side * (sidewalk_outer + setback + depth);
        b.add(
            Shape::Cuboid {
                min: Vec3::new(x, near.min(far), 0.0),
                max: Vec3::new(x + width, near.max(far), height),
            },
            Material::Surface(Surface::random(rng, true)),
        );
        b.add(
            Shape::Cuboid {
                min: Vec3::new(x - 0.2, near.min(far) - 0.2, height),
                max: Vec3::new(x + width + 0.2, near.max(far) + 0.2, height + 0.3),
            },
            Material::Roof,
        );
        if setback > 1.0 && rng.next_f64() < 0.35 {
            // A shop front: a lower box standing proud of the facade, its own surface.
            let proud = side * rng.uniform(0.4, setback.min(2.0) as f64) as f32;
            let top = rng.uniform(2.8, 4.2).min(height as f64) as f32;
            b.add(
                Shape::Cuboid {
                    min: Vec3::new(x + 0.3, (near - proud).min(near), 0.0),
                    max: Vec3::new(x + width - 0.3, (near - proud).max(near), top),
                },
                Material::Surface(Surface::random(rng, false)),
            );
        }
        let gap = if rng.next_f64() < 0.3 {
            rng.uniform(1.0, 6.0) as f32
        } else {
            0.0
        };
        x += width + gap;
    }
}

/// A fence along x at `y`: posts and two rails.
fn add_fence(b: &mut Builder, rng: &mut SplitMix64, x0: f32, x1: f32, y: f32) {
    let height = rng.uniform(1.0, 2.0) as f32;
    let pitch = rng.uniform(1.5, 3.0) as f32;
    let material = if rng.next_f64() < 0.5 {
        Material::Metal
    } else {
        Material::Surface(Surface::random(rng, false))
    };
    let mut x = x0;
    while x <= x1 {
        b.add(
            Shape::Cuboid {
                min: Vec3::new(x, y - 0.04, 0.0),
                max: Vec3::new(x + 0.08, y + 0.04, height),
            },
            material,
        );
        x += pitch;
    }
    for level in [0.3, 0.9] {
        let z = height * level;
        b.add(
            Shape::Cuboid {
                min: Vec3::new(x0, y - 0.025, z - 0.04),
                max: Vec3::new(x1, y + 0.025, z + 0.04),
            },
            material,
        );
    }
}

/// Lamps, trees, bollards and signs at random spacings and shares.
fn add_random_furniture(
    b: &mut Builder,
    rng: &mut SplitMix64,
    side: f32,
    x_start: f32,
    x_end: f32,
) {
    let kerb_offset = side * (ROAD_HALF_WIDTH + 0.6);
    let spacing = rng.uniform(15.0, 40.0) as f32;
    let tree_share = rng.uniform(0.2, 0.9);
    let mut x = x_start + rng.uniform(0.0, 10.0) as f32;
    while x < x_end {
        let height = rng.uniform(5.0, 9.0) as f32;
        b.add(
            Shape::Cylinder {
                base: Vec3::new(x, kerb_offset, KERB_HEIGHT),
                radius: rng.uniform(0.06, 0.16) as f32,
                height,
            },
            Material::Metal,
        );
        let tx = x + spacing * rng.uniform(0.3, 0.6) as f32;
        if tx < x_end && rng.next_f64() < tree_share {
            let ty = side * (ROAD_HALF_WIDTH + rng.uniform(1.2, 2.5) as f32);
            let trunk = rng.uniform(1.5, 3.5) as f32;
            let trunk_radius = rng.uniform(0.12, 0.35) as f32;
            let r = rng.uniform(1.2, 3.2) as f32;
            let leaves = [
                rng.uniform(0.08, 0.45) as f32,
                rng.uniform(0.2, 0.5) as f32,
                rng.uniform(0.04, 0.2) as f32,
            ];
            let crown = Vec3::new(r, r * rng.uniform(0.8, 1.2) as f32, r * 0.85);
            add_tree(b, Vec3::new(tx, ty, trunk), trunk_radius, crown, leaves);
        }
        if rng.next_f64() < 0.25 {
            // A row of bollards at the kerb.
            let material = Material::Surface(Surface::random(rng, false));
            let (count, gap) = (2 + rng.below(6), rng.uniform(1.2, 2.0) as f32);
            let bx = x + spacing * rng.uniform(0.6, 0.8) as f32;
            for k in 0..count {
                b.add(
                    Shape::Cylinder {
                        base: Vec3::new(bx + k as f32 * gap, side * (ROAD_HALF_WIDTH + 0.35), 0.0),
                        radius: rng.uniform(0.06, 0.12) as f32,
                        height: rng.uniform(0.7, 1.1) as f32,
                    },
                    material,
                );
            }
        }
        if rng.next_f64() < 0.3 {
            // A sign: a thin pole and a plate facing the traffic.
            let sx = x + spacing * rng.uniform(0.1, 0.3) as f32;
            let pole = rng.uniform(2.0, 3.0) as f32;
            let sy = side * (ROAD_HALF_WIDTH + 0.45);
            b.add(
                Shape::Cylinder {
                    base: Vec3::new(sx, sy, KERB_HEIGHT),
                    radius: 0.04,
                    height: pole,
                },
                Material::Metal,
            );
            let half = rng.uniform(0.3, 0.5) as f32;
            b.add(
                Shape::Cuboid {
                    min: Vec3::new(sx - 0.05, sy - half, pole - 0.1),
                    max: Vec3::new(sx, sy + half, pole - 0.1 + 2.0 * half),
                },
                Material::Surface(Surface::random(rng, false)),
            );
        }
        x += spacing * rng.uniform(0.7, 1.3) as f32;
    }
}

#[derive(Default)]
struct Builder {
    shapes: Vec<Shape>,
    materials: Vec<Material>,
}

impl Builder {
    fn add(&mut self, shape: Shape, material: Material) {
        self.shapes.push(shape);
        self.materials.push(material);
    }
}

const FACADE_COLOURS: [[f32; 3]; 6] = [
    [0.55, 0.25, 0.18], // red brick
    [0.62, 0.42, 0.3],  // yellow-brown brick
    [0.85, 0.82, 0.74], // white plaster
    [0.78, 0.7, 0.52],  // ochre
    [0.6, 0.66, 0.7],   // grey-blue
    [0.82, 0.62, 0.58], // pink
];

fn add_buildings(
    b: &mut Builder,
    rng: &mut SplitMix64,
    side: f32,
    x_start: f32,
    x_end: f32,
    sidewalk_outer: f32,
) {
    let mut x = x_start + rng.uniform(-5.0, 0.0) as f32;
    while x < x_end {
        let width = rng.uniform(8.0, 24.0) as f32;
        let height = rng.uniform(6.0, 24.0) as f32;
        let depth = rng.uniform(10.0, 16.0) as f32;
        let setback = rng.uniform(0.0, 3.0) as f32;
        let colour = FACADE_COLOURS[rng.below(FACADE_COLOURS.len())];
        let brick = colour[0] > colour[2] * 1.6 && rng.next_f64() < 0.8;
        let facade = Material::Facade {
            colour,
            brick,
            floor: rng.uniform(2.9, 3.6) as f32,
            window_pitch: rng.uniform(2.2, 3.4) as f32,
            window_phase: rng.uniform(0.0, 3.0) as f32,
        };
        let near = side * (sidewalk_outer + setback);
        let far = side * (sidewalk_outer + setback + depth);
        b.add(
            Shape::Cuboid {
                min: Vec3::new(x, near.min(far), 0.0),
                max: Vec3::new(x + width, near.max(far), height),
            },
            facade,
        );
        // A flat roof slab slightly overhanging, so roofs have a colour of their own.
        b.add(
            Shape::Cuboid {
                min: Vec3::new(x - 0.2, near.min(far) - 0.2, height),
                max: Vec3::new(x + width + 0.2, near.max(far) + 0.2, height + 0.3),
            },
            Material::Roof,
        );
        let gap = if rng.next_f64() < 0.3 {
            rng.uniform(2.0, 8.0) as f32
        } else {
            0.0
        };
        x += width + gap;
    }
}

fn add_street_furniture(
    b: &mut Builder,
    rng: &mut SplitMix64,
    side: f32,
    x_start: f32,
    x_end: f32,
) {
    let kerb_offset = side * (ROAD_HALF_WIDTH + 0.6);
    let mut x = x_start + rng.uniform(0.0, 10.0) as f32;
    while x < x_end {
        // A street lamp: pole plus an arm over the road with a lamp head.
        let height = rng.uniform(6.0, 8.0) as f32;
        b.add(
            Shape::Cylinder {
                base: Vec3::new(x, kerb_offset, KERB_HEIGHT),
                radius: 0.1,
                height,
            },
            Material::Metal,
        );
        let arm_end = kerb_offset - side * 1.6;
        b.add(
            Shape::Cuboid {
                min: Vec3::new(x - 0.05, arm_end.min(kerb_offset), height - 0.1),
                max: Vec3::new(x + 0.05, arm_end.max(kerb_offset), height),
            },
            Material::Metal,
        );
        b.add(
            Shape::Cuboid {
                min: Vec3::new(x - 0.3, arm_end - 0.15, height - 0.3),
                max: Vec3::new(x + 0.3, arm_end + 0.15, height - 0.05),
            },
            Material::Metal,
        );
        // Trees between lamps.
        let tx = x + rng.uniform(8.0, 14.0) as f32;
        if tx < x_end && rng.next_f64() < 0.7 {
            let ty = side * (ROAD_HALF_WIDTH + rng.uniform(1.2, 2.5) as f32);
            let trunk = rng.uniform(2.0, 3.5) as f32;
            let trunk_radius = rng.uniform(0.15, 0.3) as f32;
            let r = rng.uniform(1.5, 2.8) as f32;
            let green = [
                0.18 + 0.1 * rng.next_f64() as f32,
                0.35 + 0.15 * rng.next_f64() as f32,
                0.12,
            ];
            add_tree(
                b,
                Vec3::new(tx, ty, trunk),
                trunk_radius,
                Vec3::new(r, r, r * 0.85),
                green,
            );
        }
        x += rng.uniform(20.0, 30.0) as f32;
    }
}

/// A tree at `at` (x, y on the sidewalk, z the trunk's height above the kerb): a trunk and an
/// ellipsoid crown of `crown` radii resting on it.
fn add_tree(b: &mut Builder, at: Vec3, trunk_radius: f32, crown: Vec3, leaves: [f32; 3]) {
    b.add(
        Shape::Cylinder {
            base: Vec3::new(at.x, at.y, KERB_HEIGHT),
            radius: trunk_radius,
            height: at.z + 0.5,
        },
        Material::Bark,
    );
    b.add(
        Shape::Ellipsoid {
            centre: Vec3::new(at.x, at.y, KERB_HEIGHT + at.z + crown.x * 0.8),
            radii: crown,
        },
        Material::Foliage(leaves),
    );
}

const CAR_COLOURS: [[f32; 3]; 7] = [
    [0.7, 0.7, 0.72],
    [0.1, 0.1, 0.12],
    [0.55, 0.08, 0.08],
    [0.12, 0.2, 0.45],
    [0.85, 0.85, 0.85],
    [0.3, 0.32, 0.3],
    [0.2, 0.35, 0.25],
];

/// Parked cars along the parking lane; randomised streets draw how full the lane is and paint
/// each car a random colour.
fn add_parked_cars(
    b: &mut Builder,
    rng: &mut SplitMix64,
    side: f32,
    x_start: f32,
    x_end: f32,
    randomised: bool,
) {
    let centre = side * (LANE_WIDTH + PARKING_WIDTH / 2.0);
    let occupancy = if randomised {
        rng.uniform(0.15, 0.85)
    } else {
        0.55
    };
    let mut x = x_start;
    while x < x_end {
        let length = rng.uniform(3.8, 4.8) as f32;
        if rng.next_f64() < occupancy {
            let width = rng.uniform(1.7, 1.9) as f32;
            let (y0, y1) = (centre - width / 2.0, centre + width / 2.0);
            let paint = Material::Paint(if randomised {
                random_colour(rng, [0.0, 0.9], [0.05, 0.9])
            } else {
                CAR_COLOURS[rng.below(CAR_COLOURS.len())]
            });
            let body_top = rng.uniform(0.9, 1.1) as f32;
            b.add(
                Shape::Cuboid {
                    min: Vec3::new(x, y0, 0.3),
                    max: Vec3::new(x + length, y1, body_top),
                },
                paint,
            );
            let cabin_top = body_top + rng.uniform(0.4, 0.55) as f32;
            b.add(
                Shape::Cuboid {
                    min: Vec3::new(x + length * 0.25, y0 + 0.08, body_top),
                    max: Vec3::new(x + length * 0.8, y1 - 0.08, cabin_top),
                },
                Material::Glass,
            );
            for (wx, wy) in [(0.15, y0), (0.15, y1 - 0.25), (0.7, y0), (0.7, y1 - 0.25)] {
                let wx = x + length * wx;
                b.add(
                    Shape::Cuboid {
                        min: Vec3::new(wx, wy, 0.0),
                        max: Vec3::new(wx + 0.6, wy + 0.25, 0.45),
                    },
                    Material::Tyre,
                );
            }
        }
        x += length + rng.uniform(0.8, 3.0) as f32;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_bounded_and_deterministic() {
        for i in 0..1000 {
            let v = value_noise(i as f32 * 0.37, i as f32 * -0.11, 3);
            assert!((-1.0..=1.0).contains(&v));
            assert_eq!(v, value_noise(i as f32 * 0.37, i as f32 * -0.11, 3));
        }
    }

    #[test]
    fn street_has_buildings_on_both_sides_and_the_ground() {
        let s = Scene::street(1, -50.0, 150.0, Appearance::Plain);
        assert!(s.object_count() > 100, "{} objects", s.object_count());
        // Looking left and right from the lane hits a facade (or something in front of one).
        for dir in [Vec3::new(0.0, 1.0, 0.05), Vec3::new(0.0, -1.0, 0.05)] {
            let hit = s
                .cast(
                    &Ray {
                        origin: Vec3::new(20.0, -1.75, 1.7),
                        direction: dir.normalize(),
                    },
                    200.0,
                )
                .unwrap();
            assert!(hit.t < 40.0);
        }
        let down = s
            .cast(
                &Ray {
                    origin: Vec3::new(20.0, -1.75, 1.7),
                    direction: Vec3::new(0.3, 0.0, -1.0).normalize(),
                },
                200.0,
            )
            .unwrap();
        assert_eq!(down.material, Material::Asphalt);
        assert!((down.point.z).abs() < 1e-4);
    }
}
