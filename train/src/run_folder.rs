//! A run's folder (docs/architecture.md, "Runs"): its resolved config, metrics, log and loss
//! figure, created for a new run or reopened to resume one.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use commonrep_data::image_io::{save_rgb, write_atomic};

use crate::checkpoint;
use crate::config::TrainConfig;
use crate::error::{Result, TrainError};
use crate::plot::loss_curve;

/// The run's resolved config.
pub const CONFIG_FILE: &str = "config.toml";
/// One row per step: loss, its terms, learning rate, validation loss, throughput.
pub const METRICS_FILE: &str = "metrics.csv";
/// The run's log: a line per step, and lines at the start and the end of each training call.
pub const LOG_FILE: &str = "train.log";
/// The loss figure, redrawn at every checkpoint.
pub const CURVE_FILE: &str = "loss.png";

/// The open files of a run: `metrics.csv` and `train.log`, both appended to.
pub struct RunFolder {
    dir: PathBuf,
    metrics_path: PathBuf,
    metrics: File,
    log: File,
}

/// Checks that `dir` may take this run before any work is done: a new run needs a folder that
/// holds none, a resume needs the run's own config. Returns the checkpoint a resume continues
/// from (`None` for a new run, or a resume of a run that never reached one).
pub fn check(dir: &Path, config: &TrainConfig, resume: bool) -> Result<Option<PathBuf>> {
    let config_path = dir.join(CONFIG_FILE);
    let existing = checkpoint::find(dir);
    if resume {
        let saved = TrainConfig::load(&config_path, &[])?;
        if &saved != config {
            return Err(TrainError::ConfigFile {
                path: config_path,
                message: "--resume needs the run's own config; the given one differs (use the run's config.toml or a new --out)".into(),
            });
        }
        Ok(existing)
    } else if config_path.exists() || existing.is_some() {
        Err(TrainError::ConfigFile {
            path: config_path,
            message: "the output folder already holds a run; pass --resume to continue it or choose another --out".into(),
        })
    } else {
        Ok(None)
    }
}

impl RunFolder {
    /// Creates the folder and writes its config. A new run (`resumed_at` = `None`) starts
    /// `metrics.csv` with its header; a resume keeps the rows up to its checkpoint's step, since
    /// later rows belong to work the resumed run redoes.
    pub fn open(dir: &Path, config: &TrainConfig, resumed_at: Option<usize>) -> Result<RunFolder> {
        std::fs::create_dir_all(dir).map_err(|e| TrainError::io(dir, e))?;
        write_atomic(&dir.join(CONFIG_FILE), config.to_toml()?.as_bytes())?;
        let metrics_path = dir.join(METRICS_FILE);
        match resumed_at {
            Some(step) => truncate_metrics(&metrics_path, step)?,
            None => write_atomic(
                &metrics_path,
                format!("{}\n", metrics_header(config)).as_bytes(),
            )?,
        }
        let append = |path: &Path, create: bool| {
            std::fs::OpenOptions::new()
                .create(create)
                .append(true)
                .open(path)
                .map_err(|e| TrainError::io(path, e))
        };
        Ok(RunFolder {
            dir: dir.to_path_buf(),
            metrics: append(&metrics_path, false)?,
            log: append(&dir.join(LOG_FILE), true)?,
            metrics_path,
        })
    }

    /// The run folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// One line of `train.log`.
    pub fn log(&mut self, line: &str) -> Result<()> {
        writeln!(self.log, "{line}").map_err(|e| TrainError::io(self.dir.join(LOG_FILE), e))
    }

    /// One row of `metrics.csv`, in the order of `metrics_header`.
    pub fn metrics_row(&mut self, row: &str) -> Result<()> {
        writeln!(self.metrics, "{row}").map_err(|e| TrainError::io(&self.metrics_path, e))
    }

    /// Writes buffered metrics out, as a checkpoint or an abort needs.
    pub fn flush(&mut self) -> Result<()> {
        self.metrics
            .flush()
            .map_err(|e| TrainError::io(&self.metrics_path, e))
    }

    /// Draws `loss.png` from `metrics.csv`.
    pub fn draw_curve(&self) -> Result<()> {
        let (train_curve, val_curve) = read_curves(&self.metrics_path);
        save_rgb(
            &self.dir.join(CURVE_FILE),
            &loss_curve(&train_curve, &val_curve)?,
        )?;
        Ok(())
    }
}

fn metrics_header(config: &TrainConfig) -> String {
    let terms = config.model.architecture.term_names().join(",");
    format!("step,epoch,learning_rate,loss,{terms},validation_loss,pairs_per_s")
}

/// Keeps the header and the rows of steps `<= step`.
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

/// (step, value) points of one series.
type Curve = Vec<(usize, f32)>;

/// (step, loss) and (step, validation loss) series from `metrics.csv`.
fn read_curves(path: &Path) -> (Curve, Curve) {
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
