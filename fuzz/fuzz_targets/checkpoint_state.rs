#![no_main]
//! A checkpoint's `state.toml` (`CheckpointState::from_toml_str`, what `checkpoint::read_state`
//! calls); a state that parses must serialise as `checkpoint::save` does.
use commonrep_train_config::config::CheckpointState;
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(state) = CheckpointState::from_toml_str(Path::new("checkpoint/state.toml"), text) {
        let _ = toml::to_string_pretty(&state).expect("state serialises");
    }
});
