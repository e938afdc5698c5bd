//! Edge targets for Common Edges training that both sensors can see. The paper's target is the
//! image's Canny edges, which hold brick courses, paint and shadows that no depth sensor sees;
//! the alternatives here are depth discontinuities (computable from the depth alone), image
//! Canny edges confirmed by a nearby depth discontinuity ("common edges"), or the union, each
//! optionally softened to a profile of one width for both networks.

use crate::preprocess::{canny_edges, gaussian_blur, CannyParams};
use crate::raster::{DepthMap, ImageF32};

/// Which edges the networks are trained to draw.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EdgeTarget {
    /// Canny edges of the grey image (the paper).
    #[default]
    Canny,
    /// Depth discontinuities of the (densified) depth.
    Depth,
    /// Canny edges within `radius` px of a depth discontinuity.
    Common,
    /// Canny edges or depth discontinuities.
    Union,
}

impl EdgeTarget {
    /// The config's name.
    pub fn key(&self) -> &'static str {
        match self {
            EdgeTarget::Canny => "canny",
            EdgeTarget::Depth => "depth",
            EdgeTarget::Common => "common",
            EdgeTarget::Union => "union",
        }
    }
}

/// Settings of the edge target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EdgeTargetParams {
    /// Which edges make the target.
    pub kind: EdgeTarget,
    /// A depth step counts as a discontinuity when the farther pixel is this fraction farther
    /// than the nearer one (and at least `MIN_DEPTH_STEP_M`).
    pub depth_step: f32,
    /// How far (px) a Canny edge may lie from a depth discontinuity and still be common.
    pub common_radius: u32,
    /// Gaussian softening of the binary target (px); 0 keeps it binary.
    pub soft_sigma: f32,
}

impl Default for EdgeTargetParams {
    fn default() -> Self {
        EdgeTargetParams {
            kind: EdgeTarget::Canny,
            depth_step: 0.15,
            common_radius: 2,
            soft_sigma: 0.0,
        }
    }
}

/// Steps smaller than this (m) are never discontinuities: range noise on near surfaces.
pub const MIN_DEPTH_STEP_M: f32 = 0.5;

/// Depth discontinuities: 1 on the nearer pixel of every 4-neighbour pair of measured pixels
/// whose depths differ by more than `step` (relative to the nearer) and `MIN_DEPTH_STEP_M`;
/// the nearer side is the object's outline in the image. Empty pixels take no part (the top of
/// the scan's field of view is not an edge of the world).
pub fn depth_discontinuities(depth: &DepthMap, step: f32) -> ImageF32 {
    let (w, h) = (depth.width as usize, depth.height as usize);
    let mut out = ImageF32::new(depth.width, depth.height);
    let mut mark = |a: usize, b: usize| {
        let (da, db) = (depth.data[a], depth.data[b]);
        if da <= 0.0 || db <= 0.0 {
            return;
        }
        let (near, far, at) = if da < db { (da, db, a) } else { (db, da, b) };
        if far - near > (step * near).max(MIN_DEPTH_STEP_M) {
            out.data[at] = 1.0;
        }
    };
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if x + 1 < w {
                mark(i, i + 1);
            }
            if y + 1 < h {
                mark(i, i + w);
            }
        }
    }
    out
}

/// 1 wherever a non-zero pixel of `mask` lies within `radius` (Chebyshev) px.
fn dilate(mask: &ImageF32, radius: u32) -> ImageF32 {
    let (w, h) = (mask.width as i64, mask.height as i64);
    let r = radius as i64;
    let mut out = ImageF32::new(mask.width, mask.height);
    for y in 0..h {
        for x in 0..w {
            if mask.data[(y * w + x) as usize] <= 0.0 {
                continue;
            }
            for yy in (y - r).max(0)..=(y + r).min(h - 1) {
                for xx in (x - r).max(0)..=(x + r).min(w - 1) {
                    out.data[(yy * w + xx) as usize] = 1.0;
                }
            }
        }
    }
    out
}

/// A binary edge map softened by a Gaussian and rescaled so that a one-pixel line keeps a
/// peak of 1 (the 1-D kernel's peak is `1 / (sqrt(2 pi) sigma)`): the profile of every edge of
/// the training target.
pub fn soften(edges: &ImageF32, sigma: f32) -> ImageF32 {
    if sigma <= 0.0 {
        return edges.clone();
    }
    let peak = 1.0 / ((2.0 * std::f32::consts::PI).sqrt() * sigma);
    let mut out = gaussian_blur(edges, sigma);
    for v in out.data.iter_mut() {
        *v = (*v / peak.min(1.0)).min(1.0);
    }
    out
}

/// The training target from the image's Canny edges and the metric depth (densified when the
/// run densifies), both at the network size.
pub fn edge_target(canny: &ImageF32, depth: &DepthMap, params: &EdgeTargetParams) -> ImageF32 {
    let binary = match params.kind {
        EdgeTarget::Canny => canny.clone(),
        EdgeTarget::Depth => depth_discontinuities(depth, params.depth_step),
        EdgeTarget::Common => {
            let near = dilate(
                &depth_discontinuities(depth, params.depth_step),
                params.common_radius,
            );
            let mut out = canny.clone();
            for (o, n) in out.data.iter_mut().zip(&near.data) {
                if *n <= 0.0 {
                    *o = 0.0;
                }
            }
            out
        }
        EdgeTarget::Union => {
            let d = depth_discontinuities(depth, params.depth_step);
            let mut out = canny.clone();
            for (o, e) in out.data.iter_mut().zip(&d.data) {
                *o = o.max(*e);
            }
            out
        }
    };
    soften(&binary, params.soft_sigma)
}

/// The grey image's own Canny edges softened as the target is: the profile every edge of the
/// common-edge target has, made from the image alone (the one-side-fixed rows of the evaluation,
/// and the gate of a Canny-gated image CR).
pub fn soft_canny(grey: &ImageF32, canny: &CannyParams, soft_sigma: f32) -> ImageF32 {
    soften(&canny_edges(grey, canny), soft_sigma)
}

/// The depth discontinuities of `depth` softened as the target is: the depth's own edges, made
/// from the depth alone (the one-side-fixed rows of the evaluation, and the depth CR of a run
/// whose depth CR is its depth edges).
pub fn soft_depth_edges(depth: &DepthMap, depth_step: f32, soft_sigma: f32) -> ImageF32 {
    soften(&depth_discontinuities(depth, depth_step), soft_sigma)
}

/// The share of pixels on an edge (the mean of the target).
pub fn edge_share(target: &ImageF32) -> f32 {
    target.data.iter().sum::<f32>() / target.data.len().max(1) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A near box (5 m, columns 8..12) in front of a wall (20 m), fully measured.
    fn step() -> DepthMap {
        let mut d = ImageF32::new(20, 10);
        for y in 0..10 {
            for x in 0..20 {
                d.set(x, y, if (8..12).contains(&x) { 5.0 } else { 20.0 });
            }
        }
        d
    }

    #[test]
    fn soft_canny_is_the_images_canny_edges_with_the_targets_profile() {
        let mut grey = ImageF32::new(20, 10);
        for y in 0..10 {
            for x in 10..20 {
                grey.set(x, y, 0.9);
            }
        }
        let canny = CannyParams {
            low: 50.0,
            high: 150.0,
            blur_sigma: 0.0,
        };
        let binary = canny_edges(&grey, &canny);
        assert_eq!(soft_canny(&grey, &canny, 0.0), binary);
        let edge_x = (0..20).find(|&x| binary.get(x, 5) > 0.0).unwrap();
        assert!((9..=10).contains(&edge_x), "{edge_x}");
        let soft = soft_canny(&grey, &canny, 1.0);
        // The line keeps its peak of 1, falls off beside it and is 0 far from the step.
        assert!((soft.get(edge_x, 5) - 1.0).abs() < 1e-3);
        let last_x = (0..20).rev().find(|&x| binary.get(x, 5) > 0.0).unwrap();
        let beside = soft.get(last_x + 2, 5);
        assert!(beside > 0.05 && beside < 0.5, "{beside}");
        assert!(soft.get(2, 5) < 1e-6 && soft.get(18, 5) < 1e-6);
    }

    #[test]
    fn soft_depth_edges_are_the_discontinuities_with_the_targets_profile() {
        let depth = step();
        assert_eq!(
            soft_depth_edges(&depth, 0.15, 0.0),
            depth_discontinuities(&depth, 0.15)
        );
        let soft = soft_depth_edges(&depth, 0.15, 1.0);
        assert!((soft.get(8, 5) - 1.0).abs() < 1e-3 && (soft.get(11, 5) - 1.0).abs() < 1e-3);
        assert!(soft.get(5, 5) > 0.0 && soft.get(5, 5) < 0.05);
        assert!(soft.get(0, 5) < 1e-6 && soft.get(19, 5) < 1e-6);
    }

    #[test]
    fn discontinuities_mark_the_nearer_side_only() {
        let e = depth_discontinuities(&step(), 0.15);
        for y in 0..10 {
            for x in 0..20 {
                let expected = if x == 8 || x == 11 { 1.0 } else { 0.0 };
                assert_eq!(e.get(x, y), expected, "({x}, {y})");
            }
        }
        // A gentle slope (ground) and small steps are not edges; empty pixels take no part.
        let mut ramp = ImageF32::new(10, 10);
        for y in 0..10 {
            for x in 0..10 {
                ramp.set(x, y, if x == 5 { 0.0 } else { 10.0 + 0.1 * y as f32 });
            }
        }
        assert_eq!(edge_share(&depth_discontinuities(&ramp, 0.15)), 0.0);
    }

    #[test]
    fn common_edges_keep_only_canny_edges_near_depth_edges() {
        let mut canny = ImageF32::new(20, 10);
        for y in 0..10 {
            canny.set(7, y, 1.0); // next to the box's outline: kept
            canny.set(16, y, 1.0); // paint on the wall: dropped
        }
        let p = EdgeTargetParams {
            kind: EdgeTarget::Common,
            ..Default::default()
        };
        let t = edge_target(&canny, &step(), &p);
        assert_eq!(t.get(7, 4), 1.0);
        assert_eq!(t.get(16, 4), 0.0);
        assert!((edge_share(&t) - 0.05).abs() < 1e-6);
        let union = edge_target(
            &canny,
            &step(),
            &EdgeTargetParams {
                kind: EdgeTarget::Union,
                ..p
            },
        );
        assert_eq!(edge_share(&union), 0.2);
        assert_eq!(
            edge_target(&canny, &step(), &EdgeTargetParams::default()),
            canny
        );
    }

    #[test]
    fn softening_keeps_a_line_at_one() {
        let mut line = ImageF32::new(21, 9);
        for y in 0..9 {
            line.set(10, y, 1.0);
        }
        let soft = soften(&line, 1.0);
        assert!((soft.get(10, 4) - 1.0).abs() < 0.02, "{}", soft.get(10, 4));
        assert!(soft.get(11, 4) > 0.5 && soft.get(11, 4) < 0.7);
        assert!(soft.get(15, 4) < 0.01);
    }
}
