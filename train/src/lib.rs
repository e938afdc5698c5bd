//! commonrep-train: configs, data loading into tensors, the training loop, checkpoints, metrics.
//!
//! The loop is our own rather than burn-train's `Learner`: resuming must give bit-for-bit the
//! run that was never interrupted, which needs the batch of every step to be a pure function of
//! (seed, step) and the checkpoint to hold exactly the model, the optimiser and the step; the
//! Learner's data loaders and checkpointer keep state of their own that we would have to mirror.

pub mod augment;
pub mod backend;
pub mod bench;
pub mod cache;
pub mod checkpoint;
pub mod config;
pub mod data;
pub mod descriptors;
pub mod error;
pub mod inference;
pub mod network;
pub mod plot;
pub mod pretrained;
pub mod progress;
pub mod run_folder;
pub mod sensor_edges;
pub mod training;

pub use backend::Backend;
pub use config::TrainConfig;
pub use error::{Result, TrainError};
pub use network::Network;
pub use training::{train, TrainOptions, TrainSummary};
