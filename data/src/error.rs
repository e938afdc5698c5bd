//! The one error type of the data crate. Every variant that concerns a file names it, so a user
//! can find and fix the offending input without a debugger.

use std::path::PathBuf;

/// Errors of the data crate.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A line of a text file or header is malformed.
    #[error("{path}: line {line}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The line, counting from 1.
        line: usize,
        /// What is wrong with it.
        message: String,
    },
    /// A calibration file lacks a key that is needed.
    #[error("{path}: missing calibration key `{key}`")]
    MissingKey {
        /// The calibration file.
        path: PathBuf,
        /// The key it lacks.
        key: String,
    },
    /// A file parses but its content is unusable (not a rotation, a singular K, out of range).
    #[error("{path}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong with its content.
        message: String,
    },
    /// An image file cannot be decoded.
    #[error("{path}: cannot decode image: {source}")]
    Image {
        /// The file.
        path: PathBuf,
        /// The decoder's error.
        #[source]
        source: image::ImageError,
    },
    /// A dataset manifest is malformed or inconsistent.
    #[error("{path}: {message}")]
    Manifest {
        /// The manifest.
        path: PathBuf,
        /// What is wrong with it.
        message: String,
    },
    /// A frame range is malformed or empty.
    #[error("frame range `{text}` {why}")]
    FrameRange {
        /// The range as written.
        text: String,
        /// What is wrong with it.
        why: &'static str,
    },
    /// An image size is malformed, empty or beyond [`crate::camera::MAX_IMAGE_SIDE`].
    #[error("image size `{text}`: {why}")]
    ImageSize {
        /// The size as written (or the two sizes of a fit).
        text: String,
        /// What is wrong with it.
        why: String,
    },
    /// A depth range that is not `0 < min_depth < max_depth` with `max_depth` finite (metres).
    #[error("depth range needs 0 < min_depth < max_depth, got {min_depth}..{max_depth}")]
    DepthRange {
        /// The nearest depth given, metres.
        min_depth: f32,
        /// The farthest depth given, metres.
        max_depth: f32,
    },
    /// A KITTI camera index beyond 3.
    #[error("KITTI has cameras 0..3, not {camera}")]
    KittiCamera {
        /// The camera index given.
        camera: usize,
    },
    /// An image or map of the wrong size for the operation.
    #[error("{what}: expected {}x{}, got {}x{}", expected.0, expected.1, found.0, found.1)]
    SizeMismatch {
        /// The operation and the image concerned.
        what: &'static str,
        /// The size needed, `(width, height)` in pixels.
        expected: (u32, u32),
        /// The size given, `(width, height)` in pixels.
        found: (u32, u32),
    },
    /// A pixel or value buffer of the wrong length for its size.
    #[error("{what}: {len} values where {expected} are needed")]
    BufferLength {
        /// The buffer concerned.
        what: &'static str,
        /// Its length.
        len: usize,
        /// The length its size needs.
        expected: usize,
    },
    /// More points in a frame than a `u32` index map can number.
    #[error("{points} points are more than an index map can number")]
    TooManyPoints {
        /// Points in all the frame's scans together.
        points: usize,
    },
    /// A name that is not one of a closed set of choices (a camera model, a scene kind).
    #[error("{what} `{value}`: expected {choices}")]
    UnknownChoice {
        /// What was being chosen.
        what: &'static str,
        /// The name given.
        value: String,
        /// The names accepted, as prose.
        choices: &'static str,
    },
    /// The pair sampler's settings are out of range or do not fit the sequences' lengths.
    #[error("pair sampler: {0}")]
    Sampler(String),
    /// A setting of the synthetic generator out of range, named as `SynthConfig` names it.
    #[error("synthetic streets: `{option}` {why}")]
    Synth {
        /// The setting, as `SynthConfig` names it (`size` for the width and height).
        option: &'static str,
        /// What is wrong with its value.
        why: String,
    },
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

/// The data crate's result, with [`DataError`] by default.
pub type Result<T, E = DataError> = std::result::Result<T, E>;
