//! The one error type of the data crate. Every variant that concerns a file names it, so a user
//! can find and fix the offending input without a debugger.

use std::path::PathBuf;

/// Errors of the data crate.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: line {line}: {message}")]
    Parse {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{path}: missing calibration key `{key}`")]
    MissingKey { path: PathBuf, key: String },
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
    #[error("{path}: cannot decode image: {source}")]
    Image {
        path: PathBuf,
        #[source]
        source: image::ImageError,
    },
    #[error("{path}: {message}")]
    Manifest { path: PathBuf, message: String },
    #[error("frame range `{text}` {why}")]
    FrameRange { text: String, why: &'static str },
    #[error("image size `{text}`: {why}")]
    ImageSize { text: String, why: String },
    #[error("depth range needs 0 < min_depth < max_depth, got {min_depth}..{max_depth}")]
    DepthRange { min_depth: f32, max_depth: f32 },
    #[error("KITTI has cameras 0..3, not {camera}")]
    KittiCamera { camera: usize },
    #[error("{what}: expected {}x{}, got {}x{}", expected.0, expected.1, found.0, found.1)]
    SizeMismatch {
        what: &'static str,
        expected: (u32, u32),
        found: (u32, u32),
    },
    #[error("{what}: {len} values where {expected} are needed")]
    BufferLength {
        what: &'static str,
        len: usize,
        expected: usize,
    },
    #[error("{points} points are more than an index map can number")]
    TooManyPoints { points: usize },
    #[error("{what} `{value}`: expected {choices}")]
    UnknownChoice {
        what: &'static str,
        value: String,
        choices: &'static str,
    },
    #[error("pair sampler: {0}")]
    Sampler(String),
    /// A setting of the synthetic generator out of range, named as `SynthConfig` names it.
    #[error("synthetic streets: `{option}` {why}")]
    Synth { option: &'static str, why: String },
}

impl DataError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        DataError::Io {
            path: path.into(),
            source,
        }
    }

    pub(crate) fn invalid(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        DataError::Invalid {
            path: path.into(),
            message: message.into(),
        }
    }

    pub(crate) fn parse(path: impl Into<PathBuf>, line: usize, message: impl Into<String>) -> Self {
        DataError::Parse {
            path: path.into(),
            line,
            message: message.into(),
        }
    }
}

pub type Result<T, E = DataError> = std::result::Result<T, E>;
