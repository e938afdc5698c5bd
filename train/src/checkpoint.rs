//! Checkpoints: the model, the optimiser state and the step, written as a folder that replaces
//! the previous one by renames, so a crash at any moment leaves a complete checkpoint (the new
//! or the old one) behind.

use std::path::{Path, PathBuf};

use burn::optim::ModuleOptimizer;

use commonrep_data::image_io::write_atomic;

use crate::config::ModelConfig;
use crate::error::{Result, TrainError};
use crate::network::Network;

/// The checkpoint folder inside a run folder.
pub const CHECKPOINT: &str = "checkpoint";
const NEW: &str = "checkpoint.new";
const OLD: &str = "checkpoint.old";
/// The network's weights (Burn record bytes), inside the checkpoint folder.
pub const MODEL_FILE: &str = "model.bpk";
/// The optimiser's state, inside the checkpoint folder.
pub const OPTIMIZER_FILE: &str = "optimizer.bpk";
/// The step and the model config ([`CheckpointState`]) as TOML, inside the checkpoint folder.
pub const STATE_FILE: &str = "state.toml";

/// What a checkpoint says about itself (defined beside the config, whose `ModelConfig` it holds,
/// so its parser builds without Burn: the fuzz targets compile `config.rs` alone).
pub use crate::config::CheckpointState;

fn io(path: &Path) -> impl Fn(std::io::Error) -> TrainError + '_ {
    move |e| TrainError::io(path, e)
}

fn record_error(path: &Path, e: burn::store::RecordError) -> TrainError {
    TrainError::Checkpoint {
        path: path.to_path_buf(),
        message: format!("cannot load: {e}"),
    }
}

/// Writes the checkpoint of `net`, `optim` and `state` into `run_dir`, replacing the previous
/// one by renames (see the module docs).
pub fn save(
    run_dir: &Path,
    net: &Network,
    optim: &ModuleOptimizer,
    state: &CheckpointState,
) -> Result<()> {
    let new = run_dir.join(NEW);
    if new.exists() {
        std::fs::remove_dir_all(&new).map_err(io(&new))?;
    }
    std::fs::create_dir_all(&new).map_err(io(&new))?;
    let model = new.join(MODEL_FILE);
    // Batch norm's running statistics hold the last step's update pending until the next
    // forward or an explicit sync (Burn's `RunningState`), and a record reads the synced value
    // only: `valid()` syncs them (into the training network too, whose state it shares), so
    // the checkpoint holds the statistics of every step it covers and a resume is exact.
    let bytes = net.valid().to_bytes().map_err(|e| TrainError::Checkpoint {
        path: model.clone(),
        message: e.to_string(),
    })?;
    write_atomic(&model, &bytes)?;
    let optimizer = new.join(OPTIMIZER_FILE);
    let bytes = optim.into_bytes().map_err(|e| TrainError::Checkpoint {
        path: optimizer.clone(),
        message: e.to_string(),
    })?;
    write_atomic(&optimizer, &bytes)?;
    let state_path = new.join(STATE_FILE);
    let text = toml::to_string_pretty(state).map_err(|e| TrainError::Checkpoint {
        path: state_path.clone(),
        message: format!("the state does not serialise: {e}"),
    })?;
    write_atomic(&state_path, text.as_bytes())?;
    let (current, old) = (run_dir.join(CHECKPOINT), run_dir.join(OLD));
    if current.exists() {
        if old.exists() {
            std::fs::remove_dir_all(&old).map_err(io(&old))?;
        }
        std::fs::rename(&current, &old).map_err(io(&current))?;
    }
    std::fs::rename(&new, &current).map_err(io(&current))?;
    if old.exists() {
        std::fs::remove_dir_all(&old).map_err(io(&old))?;
    }
    Ok(())
}

/// The complete checkpoint folder of a run, if any (the old one if a crash hit the swap).
pub fn find(run_dir: &Path) -> Option<PathBuf> {
    [CHECKPOINT, OLD]
        .iter()
        .map(|d| run_dir.join(d))
        .find(|d| d.join(STATE_FILE).is_file() && d.join(MODEL_FILE).is_file())
}

/// Reads `state.toml` of the checkpoint folder `dir`.
pub fn read_state(dir: &Path) -> Result<CheckpointState> {
    let path = dir.join(STATE_FILE);
    let text = std::fs::read_to_string(&path).map_err(io(&path))?;
    CheckpointState::from_toml_str(&path, &text)
}

/// Loads the weights into `template` (built from `model`), refusing a checkpoint of another
/// architecture with an error that says what differs.
pub fn load_network(
    dir: &Path,
    model: &ModelConfig,
    template: Network,
) -> Result<(Network, CheckpointState)> {
    let state = read_state(dir)?;
    if !state.model.same_networks(model) {
        return Err(TrainError::Checkpoint {
            path: dir.join(STATE_FILE),
            message: format!(
                "the checkpoint is a {}; the config asks for a {model}",
                state.model
            ),
        });
    }
    let path = dir.join(MODEL_FILE);
    let bytes = std::fs::read(&path).map_err(io(&path))?;
    let net = template
        .load_bytes(bytes)
        .map_err(|e| record_error(&path, e))?;
    Ok((net, state))
}

/// Loads the optimiser state of the checkpoint folder `dir` into `template`. The state is keyed
/// by parameter ids, which the network's record restores: load the network first.
pub fn load_optimizer(dir: &Path, template: ModuleOptimizer) -> Result<ModuleOptimizer> {
    let path = dir.join(OPTIMIZER_FILE);
    let bytes = std::fs::read(&path).map_err(io(&path))?;
    template
        .from_bytes(burn::tensor::Bytes::from_bytes_vec(bytes))
        .map_err(|e| record_error(&path, e))
}
