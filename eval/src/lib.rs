//! commonrep-eval: evaluation through OpenCV (DESIGN section 6): ORB/SIFT matching, RANSAC,
//! descriptor distances, reprojection and ground-truth errors, reports and figures.
//! Localisation in a LiDAR map (DESIGN section 7): PnP on CR matches from a perturbed prior.

use std::path::PathBuf;

pub mod cv;
pub mod evaluate;
pub mod localization;
pub mod localize;
pub mod matching;
pub mod pipeline;
pub mod report;

/// Errors of the eval crate.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
    #[error("{0}")]
    Mat(String),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{0}")]
    Input(String),
    #[error(transparent)]
    Train(#[from] commonrep_train::TrainError),
    #[error(transparent)]
    Data(#[from] commonrep_data::DataError),
}

pub type Result<T, E = EvalError> = std::result::Result<T, E>;
