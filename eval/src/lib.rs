//! commonrep-eval, through OpenCV: the evaluation (ORB/SIFT matching, RANSAC, descriptor
//! distances, reprojection and ground-truth errors) and localisation in a LiDAR map (PnP on CR
//! matches from a perturbed prior), each an algorithm module and a command module, with their
//! reports and figures. Metrics: docs/architecture.md.

pub mod cv;
pub mod error;
pub mod evaluation;
pub mod localization;
pub mod matching;
pub mod report;
pub mod ridges;
pub mod run_data;

pub use error::{EvalError, Result};
