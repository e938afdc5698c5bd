//! commonrep-eval, through OpenCV: the evaluation (ORB/SIFT matching, RANSAC, descriptor
//! distances, reprojection and ground-truth errors) and localisation in a LiDAR map (PnP on CR
//! matches from a perturbed prior), each an algorithm module and a command module, with their
//! reports and figures. Metrics: docs/architecture.md.

use std::path::PathBuf;

pub mod cv;
pub mod evaluation;
pub mod localization;
pub mod matching;
pub mod report;
pub mod run_data;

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
