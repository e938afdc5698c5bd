//! The network's view of a camera: the camera at network size with exact intrinsics, and how a
//! camera image becomes that view (fisheye undistortion into a virtual pinhole, then
//! fit-to-size). Depth maps are rendered directly in this view, never downsampled.

use image::RgbImage;

use crate::camera::{Camera, FitToSize};
use crate::error::Result;
use crate::raster::{fit_rgb, RemapTable};

#[derive(Debug, Clone)]
pub struct NetworkView {
    /// The camera whose pixels the network sees.
    pub camera: Camera,
    pub fit: FitToSize,
    /// Present when a fisheye image is undistorted first.
    pub undistort: Option<RemapTable>,
}

impl NetworkView {
    /// `undistort`: a fisheye camera is first remapped into the virtual pinhole with the
    /// fisheye's own K and image size (paper fig. 2 b); ignored for pinhole cameras.
    pub fn new(camera: &Camera, undistort: bool, width: u32, height: u32) -> Result<Self> {
        let (source, undistort) = match camera {
            Camera::Fisheye(f) if undistort => (
                Camera::Pinhole(f.intrinsics),
                Some(RemapTable::fisheye_to_pinhole(f, &f.intrinsics)),
            ),
            _ => (*camera, None),
        };
        let (camera, fit) = source.fit_to_size(width, height)?;
        Ok(NetworkView {
            camera,
            fit,
            undistort,
        })
    }

    /// The camera image as the network sees it.
    pub fn image(&self, image: &RgbImage) -> Result<RgbImage> {
        match &self.undistort {
            Some(table) => fit_rgb(&table.apply_rgb(image)?, &self.fit),
            None => fit_rgb(image, &self.fit),
        }
    }
}
