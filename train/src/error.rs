//! The one error type of the train crate.

use std::path::PathBuf;

/// An error of the train crate (docs/architecture.md, "Errors").
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// Reading or writing `path` failed.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The underlying I/O error.
        #[source]
        source: std::io::Error,
    },
    /// An invalid config value, override or request; the message names the key where there is one.
    #[error("config: {0}")]
    Config(String),
    /// A problem with a file or folder: a config file's value, a run folder that cannot take the
    /// run, a damaged cache file, a `training.init_from` without a checkpoint.
    #[error("{path}: {message}")]
    ConfigFile {
        /// The file or folder.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// An error of the data crate (reading sensor files, projecting, preparing frames).
    #[error(transparent)]
    Data(#[from] commonrep_data::DataError),
    /// A checkpoint that cannot be written, read, or used with this config's model.
    #[error("{path}: {message}")]
    Checkpoint {
        /// The checkpoint's file or folder, or the run folder without one.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The network refused its input (a wrong size, a batch of the other architecture) or its
    /// output could not be read.
    #[error("{0}")]
    Model(String),
    /// A figure could not be drawn.
    #[error("figure: {0}")]
    Plot(String),
    /// The device failed, e.g. reading the loss back.
    #[error("device: {0}")]
    Device(String),
}

impl TrainError {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        TrainError::Io {
            path: path.into(),
            source,
        }
    }
}

/// The train crate's result, with [`TrainError`] by default.
pub type Result<T, E = TrainError> = std::result::Result<T, E>;
