#![no_main]
//! The training config (`TrainConfig::from_toml_str`); after a NUL byte, one `--set` override a
//! line. A config that validates must also save and load back (what a run does with it).
use commonrep_train_config::config::TrainConfig;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let (config, overrides) = text.split_once('\0').unwrap_or((text, ""));
    let overrides: Vec<String> = overrides.lines().map(str::to_string).collect();
    let Ok(c) = TrainConfig::from_toml_str(config, &overrides) else {
        return;
    };
    let saved = c.to_toml();
    if let Err(e) = TrainConfig::from_toml_str(&saved, &[]) {
        panic!("a validated config does not load back: {e}\n{saved}");
    }
    let _ = c.train_size();
    for step in [0, 1, c.training.steps / 2, c.training.steps] {
        let _ = c.learning_rate(step);
    }
    let _ = c.data.sampler.pair_sampler(true);
    let _ = c.data.target.params();
    for s in c
        .data
        .train_splits()
        .iter()
        .chain(&c.data.validation_splits())
    {
        let _ = s.range();
    }
});
