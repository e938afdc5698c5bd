//! The manifest format: TOML, paths relative to the manifest's folder, unknown keys rejected.
//!
//! ```toml
//! name = "updrive-0001"
//! [[camera]]
//! model = "fisheye"          # or "pinhole"
//! width = 1280
//! height = 800
//! fx = 420.0
//! fy = 420.0
//! cx = 640.0
//! cy = 400.0
//! distortion = [0.05, -0.01, 0.0, 0.0]   # k1..k4, fisheye only
//! [[lidar]]
//! name = "front"
//! camera_from_lidar = { translation = [0.0, -0.2, 0.3], rotation = [[0, -1, 0], [0, 0, -1], [1, 0, 0]] }
//! [[frame]]
//! timestamp = 0.0
//! images = ["images/000000.png"]         # one per camera
//! clouds = ["front/000000.pcd"]          # one per lidar
//! world_from_camera = { translation = [0, 0, 0], quaternion = [1, 0, 0, 0] }   # optional, w x y z
//! ```

use super::*;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Manifest {
    name: Option<String>,
    #[serde(rename = "camera")]
    cameras: Vec<CameraSpec>,
    #[serde(rename = "lidar")]
    lidars: Vec<LidarSpec>,
    #[serde(rename = "frame")]
    frames: Vec<FrameSpec>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "lowercase")]
enum Model {
    Pinhole,
    Fisheye,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CameraSpec {
    model: Model,
    width: u32,
    height: u32,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    distortion: Option<Vec<f64>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct LidarSpec {
    name: String,
    camera_from_lidar: TransformSpec,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TransformSpec {
    translation: [f64; 3],
    rotation: Option<[[f64; 3]; 3]>,
    quaternion: Option<[f64; 4]>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct FrameSpec {
    timestamp: Option<f64>,
    images: Vec<PathBuf>,
    clouds: Vec<PathBuf>,
    world_from_camera: Option<TransformSpec>,
}

fn transform(path: &Path, what: &str, t: &TransformSpec) -> Result<Isometry3<f64>> {
    let err = |m: String| DataError::Manifest {
        path: path.to_path_buf(),
        message: format!("{what}: {m}"),
    };
    if t.translation.iter().any(|v| !v.is_finite()) {
        return Err(err("translation is not finite".into()));
    }
    let translation = Vector3::from(t.translation);
    match (&t.rotation, &t.quaternion) {
        (Some(r), None) => {
            let m = Matrix3::from_fn(|i, j| r[i][j]);
            isometry_from_rt(path, what, &m, &translation)
        }
        (None, Some([w, x, y, z])) => {
            let q = Quaternion::new(*w, *x, *y, *z);
            let n = q.norm();
            if !n.is_finite() || (n - 1.0).abs() > 1e-3 {
                return Err(err(format!("quaternion has norm {n}, expected 1")));
            }
            Ok(Isometry3::from_parts(
                translation.into(),
                UnitQuaternion::from_quaternion(q),
            ))
        }
        _ => Err(err(
            "give exactly one of `rotation` (3x3 rows) and `quaternion` (w x y z)".into(),
        )),
    }
}

fn camera_model(path: &Path, index: usize, c: &CameraSpec) -> Result<Camera> {
    let err = |m: &str| DataError::Manifest {
        path: path.to_path_buf(),
        message: format!("camera {index}: {m}"),
    };
    let values = [c.fx, c.fy, c.cx, c.cy];
    if values.iter().any(|v| !v.is_finite()) || c.fx <= 0.0 || c.fy <= 0.0 {
        return Err(err("fx, fy must be positive and fx, fy, cx, cy finite"));
    }
    if c.width == 0 || c.height == 0 {
        return Err(err("width and height must be positive"));
    }
    if let Some(why) = crate::camera::image_size_problem(c.width as u64, c.height as u64) {
        return Err(err(&why));
    }
    let k = Pinhole::new(c.fx, c.fy, c.cx, c.cy, c.width, c.height);
    match (&c.model, &c.distortion) {
        (Model::Pinhole, None) => Ok(Camera::Pinhole(k)),
        (Model::Pinhole, Some(_)) => Err(err("a pinhole camera takes no `distortion`")),
        (Model::Fisheye, Some(d)) if d.len() == 4 && d.iter().all(|v| v.is_finite()) => {
            Ok(Camera::Fisheye(Fisheye {
                intrinsics: k,
                k: [d[0], d[1], d[2], d[3]],
            }))
        }
        (Model::Fisheye, _) => Err(err(
            "a fisheye camera needs `distortion = [k1, k2, k3, k4]`",
        )),
    }
}

pub(super) fn load(path: &Path, camera: usize) -> Result<Sequence> {
    let text = std::fs::read_to_string(path).map_err(|e| DataError::io(path, e))?;
    parse(path, &text, camera)
}

/// The sequence a manifest's text describes, camera `camera` by index; `path` names the
/// file in errors and its folder is the root of the relative paths (which must exist).
pub fn parse(path: &Path, text: &str, camera: usize) -> Result<Sequence> {
    let m: Manifest = toml::from_str(text).map_err(|e| DataError::Manifest {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    let merr = |message: String| DataError::Manifest {
        path: path.to_path_buf(),
        message,
    };
    let spec = m.cameras.get(camera).ok_or_else(|| {
        merr(format!(
            "camera {camera} requested, the manifest has {}",
            m.cameras.len()
        ))
    })?;
    let cam = camera_model(path, camera, spec)?;
    if m.lidars.is_empty() {
        return Err(merr("no [[lidar]]".into()));
    }
    if m.frames.is_empty() {
        return Err(merr("no [[frame]]".into()));
    }
    let mut lidars = Vec::new();
    for (i, l) in m.lidars.iter().enumerate() {
        lidars.push(LidarMount {
            name: l.name.clone(),
            camera_from_lidar: transform(
                path,
                &format!("lidar {i} camera_from_lidar"),
                &l.camera_from_lidar,
            )?,
        });
    }
    let root = path.parent().unwrap_or(Path::new("."));
    let mut frames = Vec::new();
    for (i, f) in m.frames.iter().enumerate() {
        if f.images.len() != m.cameras.len() || f.clouds.len() != m.lidars.len() {
            return Err(merr(format!(
                "frame {i} lists {} images and {} clouds, expected {} and {}",
                f.images.len(),
                f.clouds.len(),
                m.cameras.len(),
                m.lidars.len()
            )));
        }
        if f.timestamp.is_some_and(|t| !t.is_finite()) {
            return Err(merr(format!("frame {i}: timestamp is not finite")));
        }
        let image = root.join(&f.images[camera]);
        let clouds: Vec<PathBuf> = f.clouds.iter().map(|c| root.join(c)).collect();
        for file in std::iter::once(&image).chain(&clouds) {
            if !file.is_file() {
                return Err(merr(format!("frame {i}: missing file {}", file.display())));
            }
        }
        let pose = match &f.world_from_camera {
            Some(t) => Some(transform(path, &format!("frame {i} world_from_camera"), t)?),
            None => None,
        };
        frames.push(FrameRecord {
            timestamp: f.timestamp,
            image,
            clouds,
            world_from_camera: pose,
        });
    }
    Ok(Sequence {
        name: m.name.unwrap_or_else(|| {
            path.file_stem()
                .unwrap_or_default()
                .to_string_lossy()
                .into_owned()
        }),
        source: path.to_path_buf(),
        camera: cam,
        lidars,
        pose_source: if frames.iter().any(|f| f.world_from_camera.is_some()) {
            PoseSource::Manifest
        } else {
            PoseSource::None
        },
        frames,
    })
}
