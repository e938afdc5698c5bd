//! Sensors of the synthetic scenes: a camera (pinhole or fisheye) rendered by ray casting with
//! Lambertian shading, sun shadows and sensor noise, and an HDL-64E-like LiDAR.

use image::RgbImage;
use nalgebra::{Isometry3, Point2, Point3, Translation3, UnitQuaternion, Vector3};

use super::appearance::SensorLook;
use super::geometry::{Ray, Vec3};
use super::scene::{hash01, Scene};
use crate::camera::Camera;
use crate::pointcloud::PointCloud;
use crate::raster::DepthMap;

/// Beams (rows) of the synthetic LiDAR, as the HDL-64E.
pub const LIDAR_BEAMS: usize = 64;
/// Elevation of the top beam, degrees.
pub const LIDAR_TOP_DEG: f64 = 2.0;
/// Elevation of the bottom beam, degrees.
pub const LIDAR_BOTTOM_DEG: f64 = -24.8;
/// Azimuth between columns of a revolution, degrees.
pub const LIDAR_AZIMUTH_STEP_DEG: f64 = 0.17;
/// Farthest return, metres: beams that hit nothing nearer return no point.
pub const LIDAR_MAX_RANGE: f32 = 120.0;
/// Returns closer than this are the sensor's own housing and are discarded, as the HDL-64E does.
pub const LIDAR_MIN_RANGE: f32 = 0.9;
/// Standard deviation of the range noise, metres.
pub const LIDAR_RANGE_NOISE: f32 = 0.02;
/// Probability that a beam returns no point.
pub const LIDAR_DROPOUT: f32 = 0.03;
/// Camera rays that hit nothing within this many metres see the sky.
pub const CAMERA_MAX_RANGE: f32 = 1000.0;

/// A standard normal sample from a hash of its coordinates (Box-Muller), so every pixel's and
/// every beam's noise is fixed by the seed whatever the thread schedule.
fn gaussian(a: i64, b: i64, salt: u64) -> f32 {
    let u1 = hash01(a, b, salt).max(1e-7);
    let u2 = hash01(a, b, salt ^ 0xA5A5_A5A5);
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

fn to_vec3(v: &Vector3<f64>) -> Vec3 {
    Vec3::new(v.x as f32, v.y as f32, v.z as f32)
}

fn sky(look: &SensorLook, direction: &Vec3) -> [f32; 3] {
    let up = direction.z.clamp(0.0, 1.0).sqrt();
    std::array::from_fn(|c| look.sky_horizon[c] + (look.sky_zenith[c] - look.sky_horizon[c]) * up)
}

/// Renders one row of the camera image: linear RGB radiance and camera-frame depth (z), 0
/// where sky.
fn render_row(
    scene: &Scene,
    camera: &Camera,
    world_from_camera: &Isometry3<f64>,
    v: u32,
    radiance: &mut [[f32; 3]],
    depth: &mut [f32],
) {
    let origin = to_vec3(&world_from_camera.translation.vector);
    let rotation = world_from_camera.rotation.to_rotation_matrix();
    let look = &scene.look;
    for u in 0..camera.width() {
        let uv = Point2::new(u as f64, v as f64);
        let ray_cam = match camera {
            Camera::Pinhole(k) => k.unproject(&uv, 1.0).coords.normalize(),
            Camera::Fisheye(f) => match f.unproject_ray(&uv) {
                Ok(r) => r,
                Err(_) => {
                    // Outside the fisheye's image circle: no light reaches the sensor.
                    depth[u as usize] = 0.0;
                    radiance[u as usize] = [f32::NAN; 3];
                    continue;
                }
            },
        };
        let direction = to_vec3(&(rotation * ray_cam));
        let ray = Ray { origin, direction };
        radiance[u as usize] = match scene.cast(&ray, CAMERA_MAX_RANGE) {
            Some(hit) => {
                depth[u as usize] = hit.t * ray_cam.z as f32;
                let albedo = hit.material.albedo(&hit.point, &hit.normal);
                let lambert = hit.normal.dot(&scene.sun).max(0.0);
                let lit = if lambert > 0.0 && !scene.in_shadow(&hit.point, &hit.normal) {
                    lambert
                } else {
                    0.0
                };
                let light = look.ambient + look.sun * lit;
                albedo.map(|a| a * light)
            }
            None => {
                depth[u as usize] = 0.0;
                sky(look, &direction)
            }
        };
    }
}

/// Separable Gaussian blur of an RGB radiance image (edges clamped; pixels outside a fisheye's
/// image circle, NaN, count as black and stay outside).
fn blur(radiance: &mut [[f32; 3]], w: usize, h: usize, sigma: f32) {
    let radius = (3.0 * sigma).ceil() as isize;
    let kernel: Vec<f32> = (-radius..=radius)
        .map(|i| (-(i * i) as f32 / (2.0 * sigma * sigma)).exp())
        .collect();
    let total: f32 = kernel.iter().sum();
    let kernel: Vec<f32> = kernel.iter().map(|k| k / total).collect();
    let mut tmp = vec![[0f32; 3]; w * h];
    let clamp = |i: isize, n: usize| i.clamp(0, n as isize - 1) as usize;
    for y in 0..h {
        for x in 0..w {
            let mut acc = [0f32; 3];
            for (k, weight) in kernel.iter().enumerate() {
                let p = radiance[y * w + clamp(x as isize + k as isize - radius, w)];
                if !p[0].is_nan() {
                    (0..3).for_each(|c| acc[c] += weight * p[c]);
                }
            }
            tmp[y * w + x] = acc;
        }
    }
    for y in 0..h {
        for x in 0..w {
            let mut acc = [0f32; 3];
            for (k, weight) in kernel.iter().enumerate() {
                let p = tmp[clamp(y as isize + k as isize - radius, h) * w + x];
                (0..3).for_each(|c| acc[c] += weight * p[c]);
            }
            if !radiance[y * w + x][0].is_nan() {
                radiance[y * w + x] = acc;
            }
        }
    }
}

/// The camera image and the renderer's own depth buffer (camera-frame z, 0 = sky).
pub fn render_camera(
    scene: &Scene,
    camera: &Camera,
    world_from_camera: &Isometry3<f64>,
    noise_salt: u64,
) -> (RgbImage, DepthMap) {
    let (w, h) = (camera.width() as usize, camera.height() as usize);
    let look = &scene.look;
    let mut radiance = vec![[0f32; 3]; w * h];
    let mut depth = vec![0f32; w * h];
    for (v, (row, depth_row)) in radiance.chunks_mut(w).zip(depth.chunks_mut(w)).enumerate() {
        render_row(scene, camera, world_from_camera, v as u32, row, depth_row);
    }
    if look.blur_sigma > 0.0 {
        blur(&mut radiance, w, h, look.blur_sigma);
    }
    // Auto exposure: each frame's gain wanders a little around the drive's.
    let exposure = look.gain * (1.0 + look.exposure_jitter * gaussian(-1, -1, noise_salt));
    let mut rgb = vec![0u8; w * h * 3];
    for (i, colour) in radiance.iter().enumerate() {
        if colour[0].is_nan() {
            // Black, without sensor noise, as the plain renderer always wrote it.
            continue;
        }
        let pixel = ((i / w) as i64) << 20 | (i % w) as i64;
        for c in 0..3 {
            // Shading is linear; the sensor writes gamma-encoded values, noise on top.
            let exposed = (exposure * look.white_balance[c] * colour[c]).clamp(0.0, 1.0);
            let encoded = exposed.powf(1.0 / look.gamma);
            let n = look.noise * gaussian(pixel, c as i64, noise_salt);
            rgb[i * 3 + c] = ((encoded + n).clamp(0.0, 1.0) * 255.0).round() as u8;
        }
    }
    let image = RgbImage::from_raw(w as u32, h as u32, rgb).expect("size matches by construction");
    (
        image,
        DepthMap {
            width: w as u32,
            height: h as u32,
            data: depth,
        },
    )
}

/// Beam elevations, evenly spaced from the top to the bottom beam.
pub fn beam_elevations() -> Vec<f64> {
    (0..LIDAR_BEAMS)
        .map(|b| {
            (LIDAR_TOP_DEG
                + (LIDAR_BOTTOM_DEG - LIDAR_TOP_DEG) * b as f64 / (LIDAR_BEAMS - 1) as f64)
                .to_radians()
        })
        .collect()
}

/// One LiDAR revolution at `world_from_lidar`: x, y, z in the LiDAR frame and reflectance.
/// With `half_azimuth_deg`, only the columns within that angle of the LiDAR's forward axis are
/// scanned (as the shared KITTI drives' scans are cropped to the camera's view): the same
/// returns as the full scan there, a fraction of the rays and bytes.
pub fn scan_lidar(
    scene: &Scene,
    world_from_lidar: &Isometry3<f64>,
    noise_salt: u64,
    half_azimuth_deg: Option<f64>,
) -> PointCloud {
    let origin = to_vec3(&world_from_lidar.translation.vector);
    let rotation = world_from_lidar.rotation.to_rotation_matrix();
    let columns = (360.0 / LIDAR_AZIMUTH_STEP_DEG).round() as usize;
    let in_view = |col: usize| {
        half_azimuth_deg.is_none_or(|half| {
            let deg = col as f64 * LIDAR_AZIMUTH_STEP_DEG;
            deg.min(360.0 - deg) <= half
        })
    };
    let mut points = Vec::with_capacity(LIDAR_BEAMS * columns);
    for (beam, elevation) in beam_elevations().into_iter().enumerate() {
        let (se, ce) = elevation.sin_cos();
        for col in (0..columns).filter(|&c| in_view(c)) {
            let key = (beam as i64) << 20 | col as i64;
            if hash01(key, 0, noise_salt ^ 0xD0) < LIDAR_DROPOUT {
                continue;
            }
            let azimuth = (col as f64 * LIDAR_AZIMUTH_STEP_DEG).to_radians();
            let local = Vector3::new(ce * azimuth.cos(), ce * azimuth.sin(), se);
            let ray = Ray {
                origin,
                direction: to_vec3(&(rotation * local)),
            };
            let Some(hit) = scene.cast(&ray, LIDAR_MAX_RANGE) else {
                continue;
            };
            let range = hit.t + LIDAR_RANGE_NOISE * gaussian(key, 1, noise_salt);
            if range < LIDAR_MIN_RANGE {
                continue;
            }
            let reflectance = (hit.material.reflectance(&hit.point, &hit.normal)
                + 0.03 * gaussian(key, 2, noise_salt))
            .clamp(0.0, 1.0);
            let p = local * range as f64;
            points.push([p.x as f32, p.y as f32, p.z as f32, reflectance]);
        }
    }
    PointCloud { points }
}

/// Where the sensors sit on the vehicle (vehicle frame: x forward, y left, z up, origin on the
/// ground below the LiDAR), KITTI-like: LiDAR at 1.73 m, camera 0.27 m ahead of and 0.08 m
/// below it, pitched down by half a degree.
pub fn vehicle_from_lidar() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.0, 0.0, LIDAR_HEIGHT),
        UnitQuaternion::identity(),
    )
}

/// The LiDAR's mounting height above the ground, KITTI's.
pub const LIDAR_HEIGHT: f64 = 1.73;

/// The rig's calibration: maps camera-frame points into the LiDAR frame (see
/// [`vehicle_from_lidar`] for where the camera sits).
pub fn lidar_from_camera() -> Isometry3<f64> {
    // Camera axes (x right, y down, z forward) in LiDAR axes (x forward, y left, z up).
    let axes = nalgebra::Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0);
    let pitch = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.5f64.to_radians());
    let rotation = pitch * UnitQuaternion::from_matrix(&axes);
    Isometry3::from_parts(Translation3::new(0.27, -0.01, -0.08), rotation)
}

/// The driven path: constant speed along +x in the right lane, weaving gently.
#[derive(Debug, Clone, Copy)]
pub struct Trajectory {
    /// Speed along the street, m/s.
    pub speed: f64,
    /// World y of the lane centre the vehicle follows, metres.
    pub lane_y: f64,
    /// Lateral amplitude of the weave, metres.
    pub weave_amplitude: f64,
    /// Period of the weave, seconds.
    pub weave_period: f64,
}

impl Trajectory {
    /// The vehicle's pose at `time` seconds: on the path, heading along its tangent.
    pub fn world_from_vehicle(&self, time: f64) -> Isometry3<f64> {
        let w = std::f64::consts::TAU / self.weave_period;
        let x = self.speed * time;
        let y = self.lane_y + self.weave_amplitude * (w * time).sin();
        let heading = (self.weave_amplitude * w * (w * time).cos()).atan2(self.speed);
        Isometry3::from_parts(
            Translation3::new(x, y, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), heading),
        )
    }
}

/// The point a camera-frame depth pixel shows, for checks against the renderer's depth buffer.
pub fn camera_point(camera: &Camera, u: u32, v: u32, z: f32) -> Option<Point3<f64>> {
    camera
        .unproject(&Point2::new(u as f64, v as f64), z as f64)
        .ok()
}
