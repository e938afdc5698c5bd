//! What a training step reports: its row of `metrics.csv`, its line of `train.log`, and progress
//! on stderr (a bar on a terminal, every twentieth line otherwise).

use std::io::IsTerminal;
use std::time::Instant;

use crate::error::Result;
use crate::network::LossTerms;
use crate::run_folder::RunFolder;

/// The figures of one finished step.
pub struct StepRecord<'a> {
    /// Steps completed, this one included.
    pub done: usize,
    /// Epochs completed: samples drawn so far over the training frames (fractional).
    pub epoch: f64,
    /// The learning rate of this step.
    pub learning_rate: f64,
    /// The step's training loss and its terms.
    pub terms: &'a LossTerms,
    /// The mean validation loss, when this step validated.
    pub validation: Option<f32>,
    /// Throughput of this step, batch assembly included, samples (pairs) per second.
    pub pairs_per_second: f64,
}

/// Reports each step of a run: its metrics row, its log line and progress on stderr.
pub struct StepReporter {
    first_step: usize,
    steps: usize,
    /// Print anything at all.
    progress: bool,
    /// A bar redrawn in place, rather than lines.
    terminal: bool,
    plain_every: usize,
    start: Instant,
}

impl StepReporter {
    /// For a run that trains steps `first_step..steps`.
    pub fn new(first_step: usize, steps: usize, progress: bool) -> Self {
        StepReporter {
            first_step,
            steps,
            progress,
            terminal: progress && std::io::stderr().is_terminal(),
            plain_every: (steps / 20).max(1),
            start: Instant::now(),
        }
    }

    /// Records step `r`: its row of `metrics.csv`, its line of `train.log`, and on stderr the bar,
    /// or the line at every twentieth of the run, at every validation and at the last step.
    pub fn report(&self, folder: &mut RunFolder, r: &StepRecord) -> Result<()> {
        let (done, steps, lr) = (r.done, self.steps, r.learning_rate);
        let terms = r.terms;
        let values: Vec<String> = terms.terms.iter().map(|(_, v)| format!("{v:.6}")).collect();
        folder.metrics_row(&format!(
            "{done},{:.3},{lr:.6e},{:.6},{},{},{:.2}",
            r.epoch,
            terms.total,
            values.join(","),
            r.validation.map(|v| format!("{v:.6}")).unwrap_or_default(),
            r.pairs_per_second
        ))?;
        let line = format!(
            "step {done}/{steps} loss {:.5} ({}){} lr {lr:.2e} {:.1} pairs/s",
            terms.total,
            terms
                .terms
                .iter()
                .map(|(n, v)| format!("{n} {v:.4}"))
                .collect::<Vec<_>>()
                .join(", "),
            r.validation
                .map(|v| format!(" validation {v:.5}"))
                .unwrap_or_default(),
            r.pairs_per_second
        );
        folder.log(&line)?;
        if self.terminal {
            let elapsed = self.start.elapsed().as_secs_f64();
            eprint!(
                "\r{}",
                progress_line(done, steps, terms.total, elapsed, done - self.first_step)
            );
        } else if self.progress
            && (done % self.plain_every == 0 || r.validation.is_some() || done == steps)
        {
            eprintln!("{line}");
        }
        Ok(())
    }

    /// Ends the bar's line.
    pub fn finish(&self) {
        if self.terminal {
            eprintln!();
        }
    }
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
