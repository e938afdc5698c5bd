//! commonrep-eval: evaluation through OpenCV (ORB/SIFT matching, RANSAC, PnP).
//!
//! Status: only the bridge between the pipeline's images and OpenCV matrices exists so far; the
//! matching rows, metrics, reports and localisation of DESIGN sections 6-7 are not built yet.

pub mod cv;

/// Errors of the eval crate.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
    #[error("{0}")]
    Mat(String),
}

pub type Result<T, E = EvalError> = std::result::Result<T, E>;
