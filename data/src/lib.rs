//! commonrep-data: sensors, geometry, point-cloud and dataset I/O, projection and sample
//! preparation. Pure Rust (no Burn, no OpenCV), so data preparation needs no native library.
//!
//! Data flow: sensor (`camera`, `calib`, `pointcloud`) -> `projection` -> sample (`preprocess`,
//! `sampler`); `dataset` ties files to frames; `raster` and `image_io` hold the images.

pub mod calib;
pub mod camera;
pub mod dataset;
pub mod densify;
pub mod error;
pub mod image_io;
pub mod neighbours;
pub mod oxts;
pub mod pointcloud;
pub mod preprocess;
pub mod projection;
pub mod raster;
pub mod sampler;
pub mod synth;
pub mod targets;
pub mod view;

pub use camera::{Camera, Fisheye, FitToSize, Pinhole, Rejection};
pub use dataset::{FrameRange, FrameRecord, LidarMount, PoseSource, Sequence};
pub use error::{DataError, Result};
pub use pointcloud::PointCloud;
pub use projection::{project_scans, DepthRange, LidarScan, Projection};
pub use raster::{DepthMap, ImageF32};
pub use view::{project_frame, FrameProjection, NetworkView};
