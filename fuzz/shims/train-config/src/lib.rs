//! `commonrep_train::config` and `commonrep_train::error`, the very files, without the rest of
//! the train crate (which needs Burn). Fuzz targets use `config::TrainConfig::from_toml_str`
//! and `config::CheckpointState::from_toml_str` (what `checkpoint::read_state` calls).

#[allow(dead_code)]
#[path = "../../../../train/src/error.rs"]
pub mod error;

#[path = "../../../../train/src/config.rs"]
pub mod config;
