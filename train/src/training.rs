//! The training loop (docs/architecture.md, "Runs"): run directory, metrics, validation, checkpoints,
//! resume, progress.

use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::optim::decay::WeightDecayConfig;
use burn::optim::{AdamConfig, ModuleOptimizer};
use burn::prelude::Device;

use crate::backend::Backend;
use crate::cache::FrameSet;
use crate::checkpoint::{self, CheckpointState};
use crate::config::{InitOnly, TrainConfig};
use crate::data::{edge_batch, pair_batch, prepare_splits, TRAIN_STREAM, VALIDATION_STREAM};
use crate::error::{Result, TrainError};
use crate::network::{Batch, Network};
use crate::progress::{StepRecord, StepReporter};
use crate::run_folder::{self, RunFolder};
use crate::sensor_edges::{DepthEdges, ImageGate};
use commonrep_model::Architecture;

pub use crate::run_folder::{CONFIG_FILE, CURVE_FILE, LOG_FILE, METRICS_FILE};
/// Fault injection for the resume tests: abort the process (as `kill -9` would) right after
/// this many steps have been logged.
pub const ABORT_ENV: &str = "COMMONREP_ABORT_AFTER_STEP";

/// How [`train`] runs, beside what the config says to train.
#[derive(Debug, Clone, Default)]
pub struct TrainOptions {
    /// The backend the steps run on.
    pub backend: Backend,
    /// Continue the run in the folder from its checkpoint instead of starting a new one.
    pub resume: bool,
    /// Draw a progress bar (when stderr is a terminal) instead of plain lines.
    pub progress: bool,
}

/// What one call of [`train`] did; its `Display` is what `commonrep train` prints.
#[derive(Debug, Clone)]
pub struct TrainSummary {
    /// The run folder.
    pub run_dir: PathBuf,
    /// The backend the steps ran on.
    pub backend: Backend,
    /// The step this call started from (0, or the checkpoint's step on a resume).
    pub first_step: usize,
    /// Steps trained by this call (0 when the run was already complete).
    pub steps: usize,
    /// Training loss of the last step (NaN when no step ran).
    pub final_loss: f32,
    /// The last validation loss, if this call validated.
    pub validation_loss: Option<f32>,
    /// Wall time of the steps, seconds (preparation excluded).
    pub seconds: f64,
    /// Samples (pairs) per second over the steps.
    pub pairs_per_second: f64,
    /// Loading and preparing every frame (images, projections, edges), seconds.
    pub prepare_seconds: f64,
    /// Frames of both splits, prepared or found in the cache.
    pub frames_prepared: usize,
    /// Assembling one batch from the prepared frames, milliseconds (the loader's share of a
    /// step: it must stay far below the step time).
    pub batch_ms: f64,
    /// The process's peak resident memory (Linux `VmHWM`), MiB.
    pub peak_resident_mib: Option<f64>,
}

/// What `commonrep train` prints when it finishes: the steps and their speed, the data's
/// preparation, and the run folder.
impl std::fmt::Display for TrainSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.steps == 0 {
            writeln!(
                f,
                "nothing to train: the run is complete at step {}",
                self.first_step
            )?;
        } else {
            writeln!(
                f,
                "trained steps {}..{} in {:.1} s ({:.1} pairs/s on {}); final loss {:.5}{}",
                self.first_step,
                self.first_step + self.steps,
                self.seconds,
                self.pairs_per_second,
                self.backend,
                self.final_loss,
                self.validation_loss
                    .map(|v| format!(", validation loss {v:.5}"))
                    .unwrap_or_default()
            )?;
        }
        writeln!(
            f,
            "data: {} frames prepared or found in the cache in {:.1} s ({:.1} frames/s); {:.2} ms per batch read from the cache{}",
            self.frames_prepared,
            self.prepare_seconds,
            self.frames_prepared as f64 / self.prepare_seconds.max(1e-9),
            self.batch_ms,
            self.peak_resident_mib
                .map(|m| format!("; peak resident memory {m:.0} MiB"))
                .unwrap_or_default()
        )?;
        write!(f, "run directory: {}", self.run_dir.display())
    }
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
    /// Frames of the training splits.
    pub train: FrameSet,
    /// Frames of the validation splits.
    pub validation: FrameSet,
}

/// Prepares the frames of both splits into the on-disk cache (reusing what is there).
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
    Ok(if config.model.architecture == Architecture::CommonEdges {
        let augment = (stream == TRAIN_STREAM && config.data.augment.is_active())
            .then_some(&config.data.augment);
        let mut b = edge_batch(
            frames,
            size,
            config.training.seed,
            step,
            stream,
            augment,
            !config.data.densify,
        )?;
        // Made from the samples the networks see (cropped, zoomed, jittered), as inference
        // makes them from the networks' inputs.
        let (h, w) = match augment {
            Some(_) => config.train_size(),
            None => (config.data.height as usize, config.data.width as usize),
        };
        if let Some(gate) = ImageGate::of(config) {
            b.image_gate = gate.of_samples(&b.image, w, h)?;
        }
        if let Some(edges) = DepthEdges::of(config)? {
            b.depth_cr = edges.of_samples(&b.depth, w, h)?;
        }
        Batch::Edges(b)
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
        sum += valid.evaluate(&b, (h, w), config.loss, &device)?.total;
    }
    Ok(sum / config.training.validation_batches as f32)
}

/// The network and optimiser a run starts from, and the steps already done: fresh from the
/// seed, from another run's weights (`training.init_from`, a fine-tuning run's first start), or
/// from the run's own checkpoint on a resume.
fn starting_point(
    config: &TrainConfig,
    device: &Device,
    resume_from: Option<&Path>,
) -> Result<(Network, ModuleOptimizer, usize)> {
    let net = Network::init(&config.model, device);
    let optim = optimizer(config);
    if let Some(dir) = resume_from {
        let (net, state) = checkpoint::load_network(dir, &config.model, net)?;
        // The optimiser's state is keyed by parameter ids, which the model record restores:
        // model first, then optimiser.
        let optim = checkpoint::load_optimizer(dir, optim)?;
        return Ok((net, optim, state.step));
    }
    let weights = config
        .model
        .image_backbone
        .as_ref()
        .and_then(|b| b.weights.as_ref());
    let fresh = |net: Network| match weights {
        Some(path) => net.with_image_encoder_weights(path),
        None => Ok(net),
    };
    let Some(source) = &config.training.init_from else {
        return Ok((fresh(net)?, optim, 0));
    };
    let dir = checkpoint::find(source).ok_or_else(|| TrainError::ConfigFile {
        path: source.clone(),
        message: "`training.init_from`: no complete checkpoint in this run folder".into(),
    })?;
    let init_error = |e: TrainError| TrainError::ConfigFile {
        path: source.clone(),
        message: format!("`training.init_from`: {e}"),
    };
    let net = match config.training.init_only {
        None => {
            checkpoint::load_network(&dir, &config.model, net)
                .map_err(init_error)?
                .0
        }
        Some(InitOnly::Depth) => {
            let state = checkpoint::read_state(&dir).map_err(init_error)?;
            let (theirs, ours) = (&state.model, &config.model);
            if !ours.same_depth_network(theirs) {
                return Err(TrainError::ConfigFile {
                    path: source.clone(),
                    message: format!(
                        "`training.init_only = \"depth\"`: the checkpoint's depth generator is \
                         of a {theirs}; the config asks for a {ours}"
                    ),
                });
            }
            let template = Network::init(theirs, device);
            let (source_net, _) =
                checkpoint::load_network(&dir, theirs, template).map_err(init_error)?;
            fresh(net)?.with_depth_generator_of(source_net)?
        }
    };
    Ok((net, optim, 0))
}

/// Whether a checkpoint is written after `done` steps: every `checkpoint_interval` and at the end.
fn checkpoint_due(config: &TrainConfig, done: usize) -> bool {
    done.is_multiple_of(config.training.checkpoint_interval) || done == config.training.steps
}

/// Writes the checkpoint of `done` steps, with the metrics it covers flushed first and the loss
/// figure redrawn.
fn save_checkpoint(
    folder: &mut RunFolder,
    config: &TrainConfig,
    net: &Network,
    optim: &ModuleOptimizer,
    done: usize,
) -> Result<()> {
    folder.flush()?;
    checkpoint::save(
        folder.dir(),
        net,
        optim,
        &CheckpointState {
            step: done,
            model: config.model.clone(),
        },
    )?;
    folder.draw_curve()
}

/// Trains per `config` into `run_dir` (created; with `resume`, continued from its checkpoint).
pub fn train(config: &TrainConfig, run_dir: &Path, options: &TrainOptions) -> Result<TrainSummary> {
    options
        .backend
        .run(|| train_on_this_thread(config, run_dir, options))
}

fn train_on_this_thread(
    config: &TrainConfig,
    run_dir: &Path,
    options: &TrainOptions,
) -> Result<TrainSummary> {
    let resume_from = run_folder::check(run_dir, config, options.resume)?;
    // The starting weights before the data, so that a missing `init_from` run or weights file
    // stops the run before minutes of preparation (preparation draws no random numbers).
    let device = options.backend.device().autodiff();
    device.seed(config.training.seed);
    let (mut net, mut optim, first_step) = starting_point(config, &device, resume_from.as_deref())?;

    let prepare_start = Instant::now();
    let prepared = prepare_data(config, options.progress)?;
    let prepare_seconds = prepare_start.elapsed().as_secs_f64();
    let frames_prepared = prepared.train.len() + prepared.validation.len();

    let mut folder = RunFolder::open(run_dir, config, resume_from.map(|_| first_step))?;

    let steps = config.training.steps;
    let abort_after: Option<usize> = std::env::var(ABORT_ENV).ok().and_then(|v| v.parse().ok());
    let (h, w) = config.train_size();
    let bs = config.training.batch_size;
    folder.log(&format!(
        "{} {} on {}: {} train / {} validation frames at {w}x{h}, steps {first_step}..{steps}, batch {bs}",
        if first_step > 0 { "resuming" } else { "training" },
        config.model.architecture,
        options.backend,
        prepared.train.len(),
        prepared.validation.len()
    ))?;
    if config.model.architecture == Architecture::CommonEdges {
        let share = prepared.train.edge_share();
        let line = format!(
            "edge target `{}`: {:.2} % of the training pixels on an edge",
            config.data.target.kind.key(),
            100.0 * share
        );
        folder.log(&line)?;
        if options.progress {
            eprintln!("{line}");
        }
    }
    let reporter = StepReporter::new(first_step, steps, options.progress);
    let start = Instant::now();
    let mut last_loss = f32::NAN;
    let mut last_validation = None;
    let mut batch_seconds = 0.0;
    for step in first_step..steps {
        let t0 = Instant::now();
        let b = batch(config, &prepared.train, step as u64, TRAIN_STREAM, bs)?;
        batch_seconds += t0.elapsed().as_secs_f64();
        let lr = config.learning_rate(step);
        let (next, terms) = net.step(
            &b,
            (h, w),
            config.loss,
            lr,
            config.model.backbone_lr_factor(),
            &mut optim,
            &device,
        )?;
        net = next;
        let pairs_per_second = bs as f64 / t0.elapsed().as_secs_f64();
        let done = step + 1;
        let validation = if done % config.training.validation_interval == 0 || done == steps {
            let v = validate(config, &net, &prepared.validation, &device)?;
            last_validation = Some(v);
            Some(v)
        } else {
            None
        };
        reporter.report(
            &mut folder,
            &StepRecord {
                done,
                epoch: done as f64 * bs as f64 / prepared.train.len() as f64,
                learning_rate: lr,
                terms: &terms,
                validation,
                pairs_per_second,
            },
        )?;
        last_loss = terms.total;
        if checkpoint_due(config, done) {
            save_checkpoint(&mut folder, config, &net, &optim, done)?;
        }
        if abort_after == Some(done) {
            folder.flush()?;
            std::process::abort();
        }
    }
    reporter.finish();
    if first_step >= steps {
        // A resume of a finished run trains nothing; it redraws the figure from metrics.csv,
        // so a run trained with an older build gets the current figure.
        folder.draw_curve()?;
    }
    let seconds = start.elapsed().as_secs_f64();
    let run_steps = steps.saturating_sub(first_step);
    let batch_ms = 1000.0 * batch_seconds / run_steps.max(1) as f64;
    let peak = peak_resident_mib();
    folder.log(&format!(
        "done in {seconds:.1} s; data: {frames_prepared} frames prepared in {prepare_seconds:.1} s, {batch_ms:.2} ms per batch; peak resident memory {}",
        peak.map_or("unknown".to_string(), |m| format!("{m:.0} MiB"))
    ))?;
    Ok(TrainSummary {
        run_dir: run_dir.to_path_buf(),
        backend: options.backend,
        first_step,
        steps: run_steps,
        final_loss: last_loss,
        validation_loss: last_validation,
        seconds,
        pairs_per_second: (run_steps * bs) as f64 / seconds.max(1e-9),
        prepare_seconds,
        frames_prepared,
        batch_ms,
        peak_resident_mib: peak,
    })
}
