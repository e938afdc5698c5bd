//! The one error type of the eval crate. Options are named as the library's option structs
//! name them, not as command-line flags: the binary names its own flags.

use std::path::PathBuf;

/// Errors of the eval crate.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// An OpenCV call failed.
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
    /// An OpenCV matrix of another shape or type than the call promises.
    #[error("{0}")]
    Mat(String),
    /// Reading or writing `path` failed.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The underlying I/O error.
        #[source]
        source: std::io::Error,
    },
    /// An option out of its range.
    #[error("option `{option}`: {why}")]
    Option {
        /// The option's name, as the option struct names it.
        option: &'static str,
        /// What is wrong with its value.
        why: String,
    },
    /// A value that is none of the choices of `what`.
    #[error("{what} `{value}`: expected {choices}")]
    UnknownChoice {
        /// What is being chosen (`detector`, ...).
        what: &'static str,
        /// The value given.
        value: String,
        /// The accepted values, in words.
        choices: &'static str,
    },
    /// Two options that exclude each other.
    #[error("options `{0}` and `{1}` exclude each other")]
    Conflict(&'static str, &'static str),
    /// The test frames are too few for a single pair at the gap.
    #[error("{frames} test frames ({range}) give no pair at gap {gap}")]
    NoPairs {
        /// Test frames available.
        frames: usize,
        /// The test frame range.
        range: String,
        /// The frame gap k of the t vs t+k pairs.
        gap: usize,
    },
    /// The test frame range holds no frame of the data.
    #[error("{}: no test frame in {range}", data.display())]
    NoTestFrames {
        /// The test data's folder or manifest.
        data: PathBuf,
        /// The test frame range.
        range: String,
    },
    /// The run validates on several sources and the test data was not named.
    #[error(
        "the run validates on {count} sources; name the test data (a data source of its own, and its frames)"
    )]
    SeveralValidationSources {
        /// The run's validation sources.
        count: usize,
    },
    /// A training source that the run does not have.
    #[error("training source {index}: the run trains on {count} source(s), numbered from 0")]
    NoTrainingSource {
        /// The index asked for.
        index: usize,
        /// The run's training sources.
        count: usize,
    },
    /// A frame range given with a training source, which is tested on exactly its training range.
    #[error(
        "a training source is tested on exactly the frames the run trained on; give no frame range"
    )]
    TrainingSourceRange,
    /// The ground step found no ground plane in the training frames.
    #[error(
        "the ground prior needs the camera's mount on the road, and no ground plane was found in the {frames} frames tried of the run's {sources} training source(s)"
    )]
    NoGround {
        /// Frames tried.
        frames: usize,
        /// Training sources.
        sources: usize,
    },
    /// Localisation in a data set without a LiDAR.
    #[error("{sequence}: the data set has no LiDAR")]
    NoLidar {
        /// The sequence's name.
        sequence: String,
    },
    /// Map mode needs poses, and a frame of the map has none.
    #[error("{}: map mode needs poses, and frame {frame} has none", data.display())]
    MissingPose {
        /// The data's folder or manifest.
        data: PathBuf,
        /// The frame without a pose.
        frame: usize,
    },
    /// A localisation method called without the input it works on.
    #[error("the {method} method needs {what}")]
    MethodInput {
        /// The method's name.
        method: &'static str,
        /// The input it lacks.
        what: &'static str,
    },
    /// `report.json` could not be serialised.
    #[error("report.json: {0}")]
    Json(#[from] serde_json::Error),
    /// An error of the train crate (opening the run, generating CRs, drawing figures).
    #[error(transparent)]
    Train(#[from] commonrep_train::TrainError),
    /// An error of the data crate (opening and preparing the test data, writing files).
    #[error(transparent)]
    Data(#[from] commonrep_data::DataError),
}

/// The eval crate's result, with [`EvalError`] by default.
pub type Result<T, E = EvalError> = std::result::Result<T, E>;
