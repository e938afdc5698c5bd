//! commonrep-train: configs, data loading into tensors, the training loop, checkpoints.
//!
//! Status: not built yet; DESIGN section 5 describes what arrives with the training issue.
