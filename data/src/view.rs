//! The network's view of a camera: the camera at network size with exact intrinsics, and how a
//! camera image becomes that view (fisheye undistortion into a virtual pinhole, then
//! fit-to-size). Depth maps are rendered directly in this view, never downsampled.

use std::borrow::Cow;

use image::RgbImage;

use crate::camera::{Camera, FitToSize};
use crate::dataset::Sequence;
use crate::densify::densify_depth;
use crate::error::Result;
use crate::projection::{project_scans, DepthRange, Projection};
use crate::raster::{fit_rgb, DepthMap, RemapTable};

/// A camera as the network sees it: at network size, with exact intrinsics, optionally
/// undistorted into a virtual pinhole first.
#[derive(Debug, Clone)]
pub struct NetworkView {
    /// The camera whose pixels the network sees.
    pub camera: Camera,
    /// How the (undistorted) camera image maps onto the network size.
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

/// The network's depth view of a projected depth map: densified when the run densifies (the
/// same function for training, evaluation and localisation's rendered depth).
pub fn network_depth(depth: &DepthMap, densify: bool) -> Cow<'_, DepthMap> {
    if densify {
        Cow::Owned(densify_depth(depth))
    } else {
        Cow::Borrowed(depth)
    }
}

/// One frame's scans projected into a network view: what `project` writes and `infer` feeds
/// the depth generator.
#[derive(Debug, Clone)]
pub struct FrameProjection {
    /// The raw projection in the view: depth map, index map and statistics.
    pub projection: Projection,
    /// The depth the network sees: the projection's, densified when asked.
    pub depth: DepthMap,
    /// Whether `depth` was densified.
    pub densified: bool,
    /// Points over all the frame's scans, and the number of scans.
    pub points: usize,
    /// The number of scans (LiDARs) projected.
    pub scans: usize,
    /// The depth range the projection accepted, metres.
    pub range: DepthRange,
}

/// Projects the scans of `frame` of `seq` into `view`.
pub fn project_frame(
    seq: &Sequence,
    frame: usize,
    view: &NetworkView,
    range: &DepthRange,
    densify: bool,
) -> Result<FrameProjection> {
    let clouds = seq.load_clouds(frame)?;
    let projection = project_scans(&view.camera, &seq.scans(&clouds), range)?;
    let depth = network_depth(&projection.depth, densify).into_owned();
    Ok(FrameProjection {
        depth,
        densified: densify,
        points: clouds.iter().map(|c| c.len()).sum(),
        scans: clouds.len(),
        range: *range,
        projection,
    })
}

impl std::fmt::Display for FrameProjection {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let s = &self.projection.stats;
        let pixels = self.depth.width as usize * self.depth.height as usize;
        let share = |n: usize| 100.0 * n as f64 / pixels.max(1) as f64;
        writeln!(
            f,
            "points: {} in {} scan(s); filled pixels: {} of {pixels} ({:.1} %)",
            self.points,
            self.scans,
            s.filled,
            share(s.filled)
        )?;
        if self.densified {
            let dense = self.depth.count_nonzero();
            writeln!(
                f,
                "densified: {dense} of {pixels} pixels filled ({:.1} %), measured pixels kept",
                share(dense)
            )?;
        }
        write!(
            f,
            "rejected: behind camera {}, nearer than {} m {}, beyond {} m {}, outside image {}, occluded {}",
            s.behind_camera,
            self.range.min_depth,
            s.too_near,
            self.range.max_depth,
            s.too_far,
            s.outside_image,
            s.occluded
        )
    }
}
