//! `commonrep localize`: a camera's pose in a LiDAR map from a perturbed prior.

/// Direct alignment of the rendered side to the camera side, without keypoints.
pub mod align;
/// The command: priors, methods, the report folder and its figures.
pub mod command;
/// The road under the camera: a map's ground plane levels a prior.
pub mod ground;
/// The algorithm: priors, local maps, rendering, lifting, PnP, the gate and the iterations.
pub mod pnp;
/// The report: summaries, tables, CSV, JSON, figures and prose.
pub mod report;
