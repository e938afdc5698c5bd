//! The one error type of the eval crate. Options are named as the library's option structs
//! name them, not as command-line flags: the binary names its own flags.

use std::path::PathBuf;

/// Errors of the eval crate.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
    /// An OpenCV matrix of another shape or type than the call promises.
    #[error("{0}")]
    Mat(String),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// An option out of its range.
    #[error("option `{option}`: {why}")]
    Option { option: &'static str, why: String },
    #[error("{what} `{value}`: expected {choices}")]
    UnknownChoice {
        what: &'static str,
        value: String,
        choices: &'static str,
    },
    /// Two options that exclude each other.
    #[error("options `{0}` and `{1}` exclude each other")]
    Conflict(&'static str, &'static str),
    #[error("{frames} test frames ({range}) give no pair at gap {gap}")]
    NoPairs {
        frames: usize,
        range: String,
        gap: usize,
    },
    #[error("{}: no test frame in {range}", data.display())]
    NoTestFrames { data: PathBuf, range: String },
    #[error(
        "the run validates on {count} sources; name the test data (a data source of its own, and its frames)"
    )]
    SeveralValidationSources { count: usize },
    #[error("training source {index}: the run trains on {count} source(s), numbered from 0")]
    NoTrainingSource { index: usize, count: usize },
    #[error("a training source is tested on exactly the frames the run trained on; give no frame range")]
    TrainingSourceRange,
    #[error("{sequence}: the data set has no LiDAR")]
    NoLidar { sequence: String },
    #[error("{}: map mode needs poses, and frame {frame} has none", data.display())]
    MissingPose { data: PathBuf, frame: usize },
    /// A localisation method called without the input it works on.
    #[error("the {method} method needs {what}")]
    MethodInput {
        method: &'static str,
        what: &'static str,
    },
    #[error("report.json: {0}")]
    Json(#[from] serde_json::Error),
    #[error(transparent)]
    Train(#[from] commonrep_train::TrainError),
    #[error(transparent)]
    Data(#[from] commonrep_data::DataError),
}

pub type Result<T, E = EvalError> = std::result::Result<T, E>;
