//! Camera models: pinhole and fisheye (Kannala-Brandt, as OpenCV's `cv::fisheye`), their
//! projection and unprojection, and the exact intrinsics of a resized-and-cropped view.
//!
//! Pixel convention (docs/architecture.md, "Conventions"): (0, 0) is the centre of the top-left pixel.

use nalgebra::{Point2, Point3, Vector3};

use crate::error::{DataError, Result};

/// Why a point did not project into an image. Returned instead of a silent `None` so callers can
/// count and explain what they dropped.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Rejection {
    /// The point is at or behind the camera's image plane (pinhole) or at its centre (fisheye).
    BehindCamera,
    /// Camera-frame depth below the configured minimum.
    TooNear,
    /// Camera-frame depth beyond the configured maximum.
    TooFar,
    /// The point projects, but outside the image.
    OutsideImage,
    /// The fisheye distortion polynomial cannot be inverted at this pixel.
    NotInvertible,
}

/// Pinhole intrinsics and image size, no skew.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pinhole {
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels (0 is the centre of the leftmost column).
    pub cx: f64,
    /// Principal point y, pixels (0 is the centre of the top row).
    pub cy: f64,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
}

/// Kannala-Brandt fisheye camera in OpenCV's `cv::fisheye` form:
/// `theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)`, applied to the angle
/// `theta` between the ray and the optical axis, then the intrinsics of `pinhole`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fisheye {
    /// K and image size, applied after the distortion.
    pub intrinsics: Pinhole,
    /// Distortion coefficients `[k1, k2, k3, k4]` of `theta_d`.
    pub k: [f64; 4],
}

/// A camera of any supported model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Camera {
    /// A pinhole camera without distortion.
    Pinhole(Pinhole),
    /// A Kannala-Brandt fisheye camera.
    Fisheye(Fisheye),
}

/// Newton iterations for inverting the fisheye polynomial; OpenCV uses 10 as well, and the
/// iteration converges quadratically well inside that.
const FISHEYE_NEWTON_ITERATIONS: usize = 20;
const FISHEYE_NEWTON_TOLERANCE: f64 = 1e-12;

impl Pinhole {
    /// Pinhole intrinsics from `fx`, `fy`, `cx`, `cy` (pixels) and the image size.
    pub fn new(fx: f64, fy: f64, cx: f64, cy: f64, width: u32, height: u32) -> Self {
        Pinhole {
            fx,
            fy,
            cx,
            cy,
            width,
            height,
        }
    }

    /// The 3x3 intrinsic matrix K.
    pub fn k_matrix(&self) -> nalgebra::Matrix3<f64> {
        nalgebra::Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// Projects a camera-frame point; no image-bounds check.
    pub fn project(&self, p: &Point3<f64>) -> Result<Point2<f64>, Rejection> {
        if p.z <= 0.0 {
            return Err(Rejection::BehindCamera);
        }
        Ok(Point2::new(
            self.fx * p.x / p.z + self.cx,
            self.fy * p.y / p.z + self.cy,
        ))
    }

    /// The camera-frame point at pixel `uv` with camera-frame depth `z`.
    pub fn unproject(&self, uv: &Point2<f64>, z: f64) -> Point3<f64> {
        Point3::new(
            (uv.x - self.cx) / self.fx * z,
            (uv.y - self.cy) / self.fy * z,
            z,
        )
    }

    /// The intrinsics after scaling about pixel centres by `s` and cropping `offset` pixels.
    fn rescaled(&self, s: f64, offset_x: f64, offset_y: f64, width: u32, height: u32) -> Self {
        Pinhole {
            fx: s * self.fx,
            fy: s * self.fy,
            cx: (self.cx + 0.5) * s - 0.5 - offset_x,
            cy: (self.cy + 0.5) * s - 0.5 - offset_y,
            width,
            height,
        }
    }
}

impl Fisheye {
    /// `theta_d(theta)` and its derivative.
    fn distort(&self, theta: f64) -> (f64, f64) {
        let [k1, k2, k3, k4] = self.k;
        let t2 = theta * theta;
        let poly = 1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)));
        let dpoly = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)));
        (theta * poly, dpoly)
    }

    /// Projects a camera-frame point. Uses `atan2(r, z)`, which equals OpenCV's `atan(r / z)` in
    /// front of the camera and stays defined for lenses wider than 180 degrees.
    pub fn project(&self, p: &Point3<f64>) -> Result<Point2<f64>, Rejection> {
        let r = (p.x * p.x + p.y * p.y).sqrt();
        if r == 0.0 {
            if p.z > 0.0 {
                let k = &self.intrinsics;
                return Ok(Point2::new(k.cx, k.cy));
            }
            return Err(Rejection::BehindCamera);
        }
        let theta = r.atan2(p.z);
        let (theta_d, _) = self.distort(theta);
        let scale = theta_d / r;
        let k = &self.intrinsics;
        Ok(Point2::new(
            k.fx * p.x * scale + k.cx,
            k.fy * p.y * scale + k.cy,
        ))
    }

    /// Unit ray through pixel `uv`, by Newton's method on the distortion polynomial.
    pub fn unproject_ray(&self, uv: &Point2<f64>) -> Result<Vector3<f64>, Rejection> {
        let k = &self.intrinsics;
        let xd = (uv.x - k.cx) / k.fx;
        let yd = (uv.y - k.cy) / k.fy;
        let theta_d = (xd * xd + yd * yd).sqrt();
        if theta_d == 0.0 {
            return Ok(Vector3::new(0.0, 0.0, 1.0));
        }
        let mut theta = theta_d;
        let mut converged = false;
        for _ in 0..FISHEYE_NEWTON_ITERATIONS {
            let (f, df) = self.distort(theta);
            if df <= 0.0 {
                return Err(Rejection::NotInvertible);
            }
            let step = (f - theta_d) / df;
            theta -= step;
            if step.abs() < FISHEYE_NEWTON_TOLERANCE {
                converged = true;
                break;
            }
        }
        if !converged || !(0.0..std::f64::consts::PI).contains(&theta) {
            return Err(Rejection::NotInvertible);
        }
        let s = theta.sin() / theta_d;
        Ok(Vector3::new(xd * s, yd * s, theta.cos()))
    }

    /// The camera-frame point at pixel `uv` with camera-frame depth `z`.
    pub fn unproject(&self, uv: &Point2<f64>, z: f64) -> Result<Point3<f64>, Rejection> {
        let ray = self.unproject_ray(uv)?;
        if ray.z <= 0.0 {
            return Err(Rejection::BehindCamera);
        }
        Ok(Point3::from(ray * (z / ray.z)))
    }
}

/// How an image of `source` size maps onto a network size: scale about pixel centres by `scale`,
/// then crop `offset_x`, `offset_y` pixels (docs/architecture.md, "Conventions").
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitToSize {
    /// Scale factor `s = max(W / w, H / h)`, applied about pixel centres.
    pub scale: f64,
    /// Pixels cropped from the left of the scaled image, `(s w - W) / 2`.
    pub offset_x: f64,
    /// Pixels cropped from the top of the scaled image, `(s h - H) / 2`.
    pub offset_y: f64,
    /// Width of the source image, pixels.
    pub source_width: u32,
    /// Height of the source image, pixels.
    pub source_height: u32,
    /// Width of the fitted (network) image, pixels.
    pub width: u32,
    /// Height of the fitted (network) image, pixels.
    pub height: u32,
}

impl FitToSize {
    /// The fit of a `source_width` x `source_height` image to `width` x `height`; an error if
    /// any side is 0.
    pub fn new(source_width: u32, source_height: u32, width: u32, height: u32) -> Result<Self> {
        if source_width == 0 || source_height == 0 || width == 0 || height == 0 {
            return Err(DataError::ImageSize {
                text: format!("{source_width}x{source_height} to {width}x{height}"),
                why: "cannot fit an empty image, or to an empty size".into(),
            });
        }
        let sw = width as f64 / source_width as f64;
        let sh = height as f64 / source_height as f64;
        let scale = sw.max(sh);
        Ok(FitToSize {
            scale,
            offset_x: (scale * source_width as f64 - width as f64) / 2.0,
            offset_y: (scale * source_height as f64 - height as f64) / 2.0,
            source_width,
            source_height,
            width,
            height,
        })
    }

    /// Source pixel coordinate of a target pixel coordinate (inverse of `u' = (u+0.5)s - 0.5 - o`).
    pub fn to_source(&self, x: f64, y: f64) -> (f64, f64) {
        (
            (x + 0.5 + self.offset_x) / self.scale - 0.5,
            (y + 0.5 + self.offset_y) / self.scale - 0.5,
        )
    }

    /// Target pixel coordinate of a source pixel coordinate.
    pub fn to_target(&self, u: f64, v: f64) -> (f64, f64) {
        (
            (u + 0.5) * self.scale - 0.5 - self.offset_x,
            (v + 0.5) * self.scale - 0.5 - self.offset_y,
        )
    }
}

impl Camera {
    /// Image width, pixels.
    pub fn width(&self) -> u32 {
        self.intrinsics().width
    }

    /// Image height, pixels.
    pub fn height(&self) -> u32 {
        self.intrinsics().height
    }

    /// The linear part (K and image size) of either model.
    pub fn intrinsics(&self) -> &Pinhole {
        match self {
            Camera::Pinhole(p) => p,
            Camera::Fisheye(f) => &f.intrinsics,
        }
    }

    /// Projects a camera-frame point to continuous pixel coordinates; no image-bounds check.
    pub fn project(&self, p: &Point3<f64>) -> Result<Point2<f64>, Rejection> {
        match self {
            Camera::Pinhole(c) => c.project(p),
            Camera::Fisheye(c) => c.project(p),
        }
    }

    /// The camera-frame point at pixel `uv` with camera-frame depth `z`.
    pub fn unproject(&self, uv: &Point2<f64>, z: f64) -> Result<Point3<f64>, Rejection> {
        match self {
            Camera::Pinhole(c) => Ok(c.unproject(uv, z)),
            Camera::Fisheye(c) => c.unproject(uv, z),
        }
    }

    /// The pixel `(round(u), round(v))` of a continuous coordinate, if it lies in the image.
    pub fn pixel(&self, uv: &Point2<f64>) -> Result<(u32, u32), Rejection> {
        let (w, h) = (self.width() as f64, self.height() as f64);
        // A coordinate rounds into the image exactly when it lies in [-0.5, size - 0.5).
        if uv.x >= -0.5 && uv.x < w - 0.5 && uv.y >= -0.5 && uv.y < h - 0.5 {
            let u = (uv.x + 0.5).floor() as u32;
            let v = (uv.y + 0.5).floor() as u32;
            Ok((u, v))
        } else {
            Err(Rejection::OutsideImage)
        }
    }

    /// The same camera on a canvas `margin_x` pixels wider on the left and on the right and
    /// `margin_y` taller at the top and at the bottom: every pixel of the original image keeps
    /// its ray, shifted by the margins, and the border sees what lies just outside the view.
    pub fn with_margin(&self, margin_x: u32, margin_y: u32) -> Camera {
        let k = self.intrinsics();
        let wide = Pinhole {
            cx: k.cx + margin_x as f64,
            cy: k.cy + margin_y as f64,
            width: k.width.saturating_add(margin_x.saturating_mul(2)),
            height: k.height.saturating_add(margin_y.saturating_mul(2)),
            ..*k
        };
        match self {
            Camera::Pinhole(_) => Camera::Pinhole(wide),
            Camera::Fisheye(f) => Camera::Fisheye(Fisheye {
                intrinsics: wide,
                k: f.k,
            }),
        }
    }

    /// The same camera for an image fitted to `width` x `height` (scale, then centre crop), with
    /// exact intrinsics. Both models scale the same way: the fisheye distortion acts before K.
    pub fn fit_to_size(&self, width: u32, height: u32) -> Result<(Camera, FitToSize)> {
        let fit = FitToSize::new(self.width(), self.height(), width, height)?;
        let k = self
            .intrinsics()
            .rescaled(fit.scale, fit.offset_x, fit.offset_y, width, height);
        let camera = match self {
            Camera::Pinhole(_) => Camera::Pinhole(k),
            Camera::Fisheye(f) => Camera::Fisheye(Fisheye {
                intrinsics: k,
                k: f.k,
            }),
        };
        Ok((camera, fit))
    }
}

/// The largest image or network side, in pixels, accepted from a user or a file header: sizes
/// come from command lines, configs, calibration files and image headers, and an unchecked one
/// allocates whatever it claims (a 65536 x 65536 network image alone is 22 GB of buffers).
pub const MAX_IMAGE_SIDE: u32 = 8192;

/// Why `width` x `height` is not an acceptable image size (zero or beyond [`MAX_IMAGE_SIDE`]),
/// for callers to wrap in their own error with the file or key it came from.
pub fn image_size_problem(width: u64, height: u64) -> Option<String> {
    if width == 0 || height == 0 {
        Some(format!("size {width}x{height} is empty"))
    } else if width > MAX_IMAGE_SIDE as u64 || height > MAX_IMAGE_SIDE as u64 {
        Some(format!(
            "size {width}x{height} exceeds the limit of {MAX_IMAGE_SIDE} x {MAX_IMAGE_SIDE} pixels (MAX_IMAGE_SIDE)"
        ))
    } else {
        None
    }
}

/// An image size written `WxH` (e.g. `496x144`), each side at most [`MAX_IMAGE_SIDE`]: the
/// `--size` of the commands and `image_size` of synthetic sources.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct ImageSize {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
}

impl std::str::FromStr for ImageSize {
    type Err = DataError;
    fn from_str(text: &str) -> Result<Self> {
        let (width, height) = parse_size(text)?;
        Ok(ImageSize { width, height })
    }
}

impl TryFrom<String> for ImageSize {
    type Error = DataError;
    fn try_from(text: String) -> Result<Self> {
        text.parse()
    }
}

impl From<ImageSize> for String {
    fn from(size: ImageSize) -> String {
        size.to_string()
    }
}

impl std::fmt::Display for ImageSize {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}x{}", self.width, self.height)
    }
}

/// Parses `WxH` (e.g. `496x144`), each side at most [`MAX_IMAGE_SIDE`].
pub fn parse_size(text: &str) -> Result<(u32, u32)> {
    let bad = || DataError::ImageSize {
        text: text.into(),
        why: "not of the form WIDTHxHEIGHT".into(),
    };
    let (w, h) = text.split_once(['x', 'X']).ok_or_else(bad)?;
    // An absurd number is reported as too large, not as malformed: all-digit sides saturate.
    let side = |t: &str| {
        let t = t.trim();
        match t.parse::<u64>() {
            Ok(v) => Ok(v),
            Err(_) if !t.is_empty() && t.bytes().all(|b| b.is_ascii_digit()) => Ok(u64::MAX),
            Err(_) => Err(bad()),
        }
    };
    let (w, h) = (side(w)?, side(h)?);
    if w == 0 || h == 0 {
        return Err(bad());
    }
    if let Some(why) = image_size_problem(w, h) {
        return Err(DataError::ImageSize {
            text: text.into(),
            why,
        });
    }
    Ok((w as u32, h as u32))
}

/// `WxH model, fx fy cx cy`, as `commonrep info` and `project` print a camera.
impl std::fmt::Display for Camera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let k = self.intrinsics();
        let model = match self {
            Camera::Pinhole(_) => "pinhole".to_string(),
            Camera::Fisheye(fisheye) => format!("fisheye k = {:?}", fisheye.k),
        };
        write!(
            f,
            "{}x{} {model}, fx {:.4} fy {:.4} cx {:.4} cy {:.4}",
            k.width, k.height, k.fx, k.fy, k.cx, k.cy
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kitti_like() -> Pinhole {
        Pinhole::new(721.5377, 721.5377, 609.5593, 172.854, 1242, 375)
    }

    #[test]
    fn principal_point_and_offsets() {
        let c = kitti_like();
        let uv = c.project(&Point3::new(0.0, 0.0, 10.0)).unwrap();
        assert_eq!((uv.x, uv.y), (c.cx, c.cy));
        // 1 m right and 0.5 m down at 10 m: fx / 10 and fy / 20 pixels from the centre.
        let uv = c.project(&Point3::new(1.0, 0.5, 10.0)).unwrap();
        assert!((uv.x - (609.5593 + 72.15377)).abs() < 1e-9);
        assert!((uv.y - (172.854 + 36.076885)).abs() < 1e-9);
        assert_eq!(
            c.project(&Point3::new(1.0, 0.0, -1.0)),
            Err(Rejection::BehindCamera)
        );
        assert_eq!(
            c.project(&Point3::new(1.0, 0.0, 0.0)),
            Err(Rejection::BehindCamera)
        );
    }

    #[test]
    fn pixel_rounding_and_bounds() {
        let cam = Camera::Pinhole(Pinhole::new(1.0, 1.0, 0.0, 0.0, 4, 3));
        assert_eq!(cam.pixel(&Point2::new(-0.5, 0.0)), Ok((0, 0)));
        assert_eq!(
            cam.pixel(&Point2::new(-0.51, 0.0)),
            Err(Rejection::OutsideImage)
        );
        assert_eq!(cam.pixel(&Point2::new(3.49, 2.49)), Ok((3, 2)));
        assert_eq!(
            cam.pixel(&Point2::new(3.5, 0.0)),
            Err(Rejection::OutsideImage)
        );
        assert_eq!(cam.pixel(&Point2::new(1.5, 0.5)), Ok((2, 1)));
    }

    #[test]
    fn fit_to_size_matches_design_formula() {
        let cam = Camera::Pinhole(kitti_like());
        let (fitted, fit) = cam.fit_to_size(496, 144).unwrap();
        let s = (496.0f64 / 1242.0).max(144.0 / 375.0);
        assert_eq!(fit.scale, s);
        let k = fitted.intrinsics();
        assert!((k.fx - s * 721.5377).abs() < 1e-12);
        let cx = (609.5593 + 0.5) * s - 0.5 - (s * 1242.0 - 496.0) / 2.0;
        let cy = (172.854 + 0.5) * s - 0.5 - (s * 375.0 - 144.0) / 2.0;
        assert!((k.cx - cx).abs() < 1e-12 && (k.cy - cy).abs() < 1e-12);
        // A 3-D point lands where the full-size projection, mapped through the fit, lands.
        let p = Point3::new(2.0, -0.3, 15.0);
        let full = cam.project(&p).unwrap();
        let small = fitted.project(&p).unwrap();
        let (u, v) = fit.to_target(full.x, full.y);
        assert!((u - small.x).abs() < 1e-9 && (v - small.y).abs() < 1e-9);
        let (su, sv) = fit.to_source(u, v);
        assert!((su - full.x).abs() < 1e-9 && (sv - full.y).abs() < 1e-9);
    }

    #[test]
    fn a_margin_shifts_every_pixel_and_widens_the_view() {
        let fisheye = Camera::Fisheye(Fisheye {
            intrinsics: Pinhole::new(400.0, 410.0, 640.0, 400.0, 1280, 800),
            k: [0.05, -0.01, 0.002, -0.0003],
        });
        for cam in [Camera::Pinhole(kitti_like()), fisheye] {
            let wide = cam.with_margin(24, 8);
            assert_eq!(
                (wide.width(), wide.height()),
                (cam.width() + 48, cam.height() + 16)
            );
            let p = Point3::new(1.5, -0.4, 12.0);
            let (a, b) = (cam.project(&p).unwrap(), wide.project(&p).unwrap());
            assert!((b.x - a.x - 24.0).abs() < 1e-9 && (b.y - a.y - 8.0).abs() < 1e-9);
            // Just left of the original view: outside it, inside the wide one.
            let k = cam.intrinsics();
            let left = cam.unproject(&Point2::new(-10.0, k.cy), 5.0).unwrap();
            assert!(cam.pixel(&cam.project(&left).unwrap()).is_err());
            assert_eq!(wide.pixel(&wide.project(&left).unwrap()).unwrap().0, 14);
        }
    }

    #[test]
    fn fisheye_round_trip() {
        let f = Fisheye {
            intrinsics: Pinhole::new(400.0, 410.0, 640.0, 400.0, 1280, 800),
            k: [0.05, -0.01, 0.002, -0.0003],
        };
        for &(x, y, z) in &[
            (0.0, 0.0, 5.0),
            (1.0, 2.0, 3.0),
            (-4.0, 1.0, 2.0),
            (3.0, -3.0, 0.5),
        ] {
            let p = Point3::new(x, y, z);
            let uv = f.project(&p).unwrap();
            let back = f.unproject(&uv, z).unwrap();
            assert!((back - p).norm() < 1e-9, "{p} -> {uv} -> {back}");
        }
    }

    #[test]
    fn parse_size_rejects_garbage() {
        assert_eq!(parse_size("496x144").unwrap(), (496, 144));
        assert!(parse_size("496").is_err());
        assert!(parse_size("0x144").is_err());
        assert!(parse_size("ax144").is_err());
        assert_eq!(parse_size("8192x8192").unwrap(), (8192, 8192));
        for huge in ["8193x16", "99999999x99999999", "16x99999999999999999999"] {
            let e = parse_size(huge).unwrap_err().to_string();
            assert!(e.contains(huge) && e.contains("limit of 8192"), "{e}");
        }
    }
}
