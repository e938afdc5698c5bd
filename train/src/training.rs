//! The training loop (docs/architecture.md, "Runs"): run directory, metrics, validation, checkpoints,
//! resume, progress.

use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::optim::decay::WeightDecayConfig;
use burn::optim::{AdamConfig, ModuleOptimizer};
use burn::prelude::Device;

use commonrep_data::image_io::{save_rgb, write_atomic};

use crate::backend::Backend;
use crate::cache::FrameSet;
use crate::checkpoint::{self, CheckpointState};
use crate::config::TrainConfig;
use crate::data::{edge_batch, pair_batch, prepare_splits, TRAIN_STREAM, VALIDATION_STREAM};
use crate::error::{Result, TrainError};
use crate::network::{term_names, Batch, LossSettings, LossTerms, Network};
use crate::plot::loss_curve;

pub const CONFIG_FILE: &str = "config.toml";
pub const METRICS_FILE: &str = "metrics.csv";
pub const LOG_FILE: &str = "train.log";
pub const CURVE_FILE: &str = "loss.png";
/// Fault injection for the resume tests: abort the process (as `kill -9` would) right after
/// this many steps have been logged.
pub const ABORT_ENV: &str = "COMMONREP_ABORT_AFTER_STEP";

#[derive(Debug, Clone, Default)]
pub struct TrainOptions {
    pub backend: Backend,
    pub resume: bool,
    /// Draw a progress bar (when stderr is a terminal) instead of plain lines.
    pub progress: bool,
}

#[derive(Debug, Clone)]
pub struct TrainSummary {
    pub run_dir: PathBuf,
    pub first_step: usize,
    pub steps: usize,
    pub final_loss: f32,
    pub validation_loss: Option<f32>,
    pub seconds: f64,
    pub pairs_per_second: f64,
    /// Loading and preparing every frame (images, projections, edges), seconds.
    pub prepare_seconds: f64,
    pub frames_prepared: usize,
    /// Assembling one batch from the prepared frames, milliseconds (the loader's share of a
    /// step: it must stay far below the step time).
    pub batch_ms: f64,
    /// The process's peak resident memory (Linux `VmHWM`), MiB.
    pub peak_resident_mib: Option<f64>,
}

/// The process's peak resident set size from `/proc/self/status` (`None` off Linux).
pub fn peak_resident_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

/// The Adam optimiser of a config. Epsilon 1e-8 as PyTorch's (Burn's default is 1e-5).
pub fn optimizer(config: &TrainConfig) -> ModuleOptimizer {
    let o = &config.optimizer;
    AdamConfig::new()
        .with_beta_1(o.beta1)
        .with_beta_2(o.beta2)
        .with_epsilon(1e-8)
        .with_weight_decay((o.weight_decay > 0.0).then(|| WeightDecayConfig::new(o.weight_decay)))
        .init()
}

/// Everything prepared for steps: frames of both splits, in the on-disk cache.
pub struct Prepared {
    pub train: FrameSet,
    pub validation: FrameSet,
}

pub fn prepare_data(config: &TrainConfig, progress: bool) -> Result<Prepared> {
    Ok(Prepared {
        train: prepare_splits(&config.data, &config.data.train_splits(), progress)?,
        validation: prepare_splits(&config.data, &config.data.validation_splits(), progress)?,
    })
}

/// The batch of `step` from `frames` for the config's architecture.
pub fn batch(
    config: &TrainConfig,
    frames: &FrameSet,
    step: u64,
    stream: u64,
    size: usize,
) -> Result<Batch> {
    let s = &config.data.sampler;
    Ok(if config.model.architecture == "common_edges" {
        let augment = (stream == TRAIN_STREAM && config.data.augment.is_active())
            .then_some(&config.data.augment);
        Batch::Edges(edge_batch(
            frames,
            size,
            config.training.seed,
            step,
            stream,
            augment,
        )?)
    } else {
        let sampler = s.pair_sampler(stream == VALIDATION_STREAM);
        Batch::Pairs(pair_batch(
            frames,
            &sampler,
            s.chebyshev_downsample,
            size,
            config.training.seed,
            step,
            stream,
        )?)
    })
}

fn loss(config: &TrainConfig) -> LossSettings {
    LossSettings::of(&config.loss)
}

/// Mean validation loss over the configured number of fixed batches.
pub fn validate(
    config: &TrainConfig,
    net: &Network,
    frames: &FrameSet,
    device: &Device,
) -> Result<f32> {
    let valid = net.valid();
    let device = device.clone().without_autodiff();
    let (h, w) = (config.data.height as usize, config.data.width as usize);
    let mut sum = 0.0;
    for k in 0..config.training.validation_batches {
        let b = batch(
            config,
            frames,
            k as u64,
            VALIDATION_STREAM,
            config.training.batch_size,
        )?;
        sum += valid.evaluate(&b, h, w, loss(config), &device).total;
    }
    Ok(sum / config.training.validation_batches as f32)
}

struct RunFiles {
    metrics: PathBuf,
    log: std::fs::File,
}

impl RunFiles {
    fn log(&mut self, line: &str) -> Result<()> {
        writeln!(self.log, "{line}").map_err(|e| TrainError::io(LOG_FILE, e))
    }
}

fn metrics_header(config: &TrainConfig) -> String {
    let terms = term_names(&config.model.architecture).join(",");
    format!("step,epoch,learning_rate,loss,{terms},validation_loss,pairs_per_s")
}

/// Keeps the header and the rows of steps `<= step` (rows past a checkpoint belong to work the
/// resumed run redoes).
fn truncate_metrics(path: &Path, step: usize) -> Result<()> {
    let text = std::fs::read_to_string(path).map_err(|e| TrainError::io(path, e))?;
    let mut kept = String::new();
    for (i, line) in text.lines().enumerate() {
        let row_step = line.split(',').next().and_then(|s| s.parse::<usize>().ok());
        if i == 0 || row_step.is_some_and(|s| s <= step) {
            kept.push_str(line);
            kept.push('\n');
        }
    }
    Ok(write_atomic(path, kept.as_bytes())?)
}

/// (step, loss) and (step, validation loss) series from `metrics.csv`.
/// Draws the run's loss figure from its metrics file.
fn write_curve(run_dir: &Path, metrics: &Path) -> Result<()> {
    let (train_curve, val_curve) = read_curves(metrics);
    save_rgb(
        &run_dir.join(CURVE_FILE),
        &loss_curve(&train_curve, &val_curve)?,
    )?;
    Ok(())
}

fn read_curves(path: &Path) -> (Vec<(usize, f32)>, Vec<(usize, f32)>) {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let (mut train, mut validation) = (Vec::new(), Vec::new());
    for line in text.lines().skip(1) {
        let cols: Vec<&str> = line.split(',').collect();
        let n = cols.len();
        let Some(step) = cols.first().and_then(|s| s.parse().ok()) else {
            continue;
        };
        if let Some(l) = cols.get(3).and_then(|s| s.parse().ok()) {
            train.push((step, l));
        }
        if let Some(v) = n
            .checked_sub(2)
            .and_then(|i| cols.get(i))
            .and_then(|s| s.parse().ok())
        {
            validation.push((step, v));
        }
    }
    (train, validation)
}

fn progress_line(step: usize, steps: usize, loss: f32, elapsed: f64, done_here: usize) -> String {
    const BAR: usize = 30;
    let filled = BAR * step / steps.max(1);
    let eta = if done_here > 0 {
        elapsed / done_here as f64 * (steps - step) as f64
    } else {
        0.0
    };
    format!(
        "[{}{}] {step}/{steps} loss {loss:.4} eta {:.0}m{:02.0}s",
        "=".repeat(filled),
        " ".repeat(BAR - filled),
        (eta / 60.0).floor(),
        eta % 60.0
    )
}

/// Trains per `config` into `run_dir` (created; with `resume`, continued from its checkpoint).
pub fn train(config: &TrainConfig, run_dir: &Path, options: &TrainOptions) -> Result<TrainSummary> {
    let config_path = run_dir.join(CONFIG_FILE);
    let existing = checkpoint::find(run_dir);
    if options.resume {
        let saved = TrainConfig::load(&config_path, &[])?;
        if &saved != config {
            return Err(TrainError::ConfigFile {
                path: config_path,
                message: "--resume needs the run's own config; the given one differs (use the run's config.toml or a new --out)".into(),
            });
        }
    } else if config_path.exists() || existing.is_some() {
        return Err(TrainError::ConfigFile {
            path: config_path,
            message: "the output folder already holds a run; pass --resume to continue it or choose another --out".into(),
        });
    }
    let prepare_start = Instant::now();
    let prepared = prepare_data(config, options.progress)?;
    let prepare_seconds = prepare_start.elapsed().as_secs_f64();
    let frames_prepared = prepared.train.len() + prepared.validation.len();
    std::fs::create_dir_all(run_dir).map_err(|e| TrainError::io(run_dir, e))?;
    write_atomic(&config_path, config.to_toml().as_bytes())?;

    let device = options.backend.device().autodiff();
    device.seed(config.training.seed);
    let mut net = Network::init(&config.model, &device);
    let mut optim = optimizer(config);
    let mut first_step = 0;
    let metrics = run_dir.join(METRICS_FILE);
    let resume_from = existing.as_ref().filter(|_| options.resume);
    if let (None, Some(source)) = (resume_from, &config.training.init_from) {
        let dir = checkpoint::find(source).ok_or_else(|| TrainError::ConfigFile {
            path: source.clone(),
            message: "`training.init_from`: no complete checkpoint in this run folder".into(),
        })?;
        net = checkpoint::load_network(&dir, &config.model, net)
            .map_err(|e| TrainError::ConfigFile {
                path: config_path.clone(),
                message: format!("`training.init_from` = {}: {e}", source.display()),
            })?
            .0;
    }
    if let Some(dir) = resume_from {
        let (loaded, state) = checkpoint::load_network(dir, &config.model, net)?;
        net = loaded;
        // The optimiser's state is keyed by parameter ids, which the model record restores:
        // model first, then optimiser.
        optim = checkpoint::load_optimizer(dir, optim)?;
        first_step = state.step;
        truncate_metrics(&metrics, first_step)?;
    } else {
        write_atomic(&metrics, format!("{}\n", metrics_header(config)).as_bytes())?;
    }
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(run_dir.join(LOG_FILE))
        .map_err(|e| TrainError::io(run_dir.join(LOG_FILE), e))?;
    let mut files = RunFiles {
        metrics: metrics.clone(),
        log,
    };
    let mut metrics_out = std::fs::OpenOptions::new()
        .append(true)
        .open(&files.metrics)
        .map_err(|e| TrainError::io(&metrics, e))?;

    let steps = config.training.steps;
    let abort_after: Option<usize> = std::env::var(ABORT_ENV).ok().and_then(|v| v.parse().ok());
    let terminal = options.progress && std::io::stderr().is_terminal();
    let (h, w) = config.train_size();
    let loss_settings = loss(config);
    let bs = config.training.batch_size;
    files.log(&format!(
        "{} {} on {}: {} train / {} validation frames at {w}x{h}, steps {first_step}..{steps}, batch {bs}",
        if first_step > 0 { "resuming" } else { "training" },
        config.model.architecture,
        options.backend,
        prepared.train.len(),
        prepared.validation.len()
    ))?;
    if config.model.architecture == "common_edges" {
        let share = prepared.train.edge_share();
        let line = format!(
            "edge target `{}`: {:.2} % of the training pixels on an edge",
            config.data.target.kind,
            100.0 * share
        );
        files.log(&line)?;
        if options.progress {
            eprintln!("{line}");
        }
    }
    let start = Instant::now();
    let mut last = LossTerms {
        total: f32::NAN,
        terms: Vec::new(),
    };
    let mut last_validation = None;
    let plain_every = (steps / 20).max(1);
    let mut batch_seconds = 0.0;
    for step in first_step..steps {
        let t0 = Instant::now();
        let b = batch(config, &prepared.train, step as u64, TRAIN_STREAM, bs)?;
        batch_seconds += t0.elapsed().as_secs_f64();
        let lr = config.learning_rate(step);
        let (next, terms) = net.step(&b, h, w, loss_settings, lr, &mut optim, &device);
        net = next;
        let pairs_per_s = bs as f64 / t0.elapsed().as_secs_f64();
        let done = step + 1;
        let validation = if done % config.training.validation_interval == 0 || done == steps {
            let v = validate(config, &net, &prepared.validation, &device)?;
            last_validation = Some(v);
            Some(v)
        } else {
            None
        };
        let epoch = done as f64 * bs as f64 / prepared.train.len() as f64;
        let term_values: Vec<String> = terms.terms.iter().map(|(_, v)| format!("{v:.6}")).collect();
        writeln!(
            metrics_out,
            "{done},{epoch:.3},{lr:.6e},{:.6},{},{},{pairs_per_s:.2}",
            terms.total,
            term_values.join(","),
            validation.map(|v| format!("{v:.6}")).unwrap_or_default()
        )
        .map_err(|e| TrainError::io(&metrics, e))?;
        let line = format!(
            "step {done}/{steps} loss {:.5} ({}){} lr {lr:.2e} {pairs_per_s:.1} pairs/s",
            terms.total,
            terms
                .terms
                .iter()
                .map(|(n, v)| format!("{n} {v:.4}"))
                .collect::<Vec<_>>()
                .join(", "),
            validation
                .map(|v| format!(" validation {v:.5}"))
                .unwrap_or_default()
        );
        files.log(&line)?;
        if terminal {
            let elapsed = start.elapsed().as_secs_f64();
            eprint!(
                "\r{}",
                progress_line(done, steps, terms.total, elapsed, done - first_step)
            );
        } else if options.progress
            && (done % plain_every == 0 || validation.is_some() || done == steps)
        {
            eprintln!("{line}");
        }
        last = terms;
        if done % config.training.checkpoint_interval == 0 || done == steps {
            metrics_out
                .flush()
                .map_err(|e| TrainError::io(&metrics, e))?;
            checkpoint::save(
                run_dir,
                &net,
                &optim,
                &CheckpointState {
                    step: done,
                    model: config.model.clone(),
                },
            )?;
            write_curve(run_dir, &metrics)?;
        }
        if abort_after == Some(done) {
            metrics_out
                .flush()
                .map_err(|e| TrainError::io(&metrics, e))?;
            std::process::abort();
        }
    }
    if terminal {
        eprintln!();
    }
    if first_step >= steps {
        // A resume of a finished run trains nothing; it redraws the figure from metrics.csv,
        // so a run trained with an older build gets the current figure.
        write_curve(run_dir, &metrics)?;
    }
    let seconds = start.elapsed().as_secs_f64();
    let run_steps = steps.saturating_sub(first_step);
    let batch_ms = 1000.0 * batch_seconds / run_steps.max(1) as f64;
    let peak = peak_resident_mib();
    files.log(&format!(
        "done in {seconds:.1} s; data: {frames_prepared} frames prepared in {prepare_seconds:.1} s, {batch_ms:.2} ms per batch; peak resident memory {}",
        peak.map_or("unknown".to_string(), |m| format!("{m:.0} MiB"))
    ))?;
    Ok(TrainSummary {
        run_dir: run_dir.to_path_buf(),
        first_step,
        steps: run_steps,
        final_loss: last.total,
        validation_loss: last_validation,
        seconds,
        pairs_per_second: (run_steps * bs) as f64 / seconds.max(1e-9),
        prepare_seconds,
        frames_prepared,
        batch_ms,
        peak_resident_mib: peak,
    })
}
