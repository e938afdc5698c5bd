//! What both report commands need from a run: its test frames, the commit for the report, and
//! grey images as figures.

use image::{Rgb, RgbImage};

use commonrep_data::FrameRange;
use commonrep_train::config::{DataConfig, DataSource};
use commonrep_train::inference::Run;

use crate::{EvalError, Result};

/// A [0, 1] grey image as an RGB image, for figures.
pub fn grey_rgb(image: &commonrep_data::ImageF32) -> RgbImage {
    let g = image.to_gray8();
    RgbImage::from_fn(g.width(), g.height(), |x, y| {
        let v = g.get_pixel(x, y)[0];
        Rgb([v, v, v])
    })
}

/// The commit of the working tree, for reports ("unknown" outside a git checkout).
pub fn commit() -> String {
    std::process::Command::new("git")
        .args(["rev-parse", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_else(|| "unknown".into())
}

/// Which frames a run is tested on.
#[derive(Debug, Clone, Copy)]
pub enum TestSplit<'a> {
    /// The run's validation split, or with a data override that source (frames: `range` or
    /// all of them).
    Validation(Option<&'a DataSource>),
    /// The frames of the run's training source with this index, exactly its training range.
    Training(usize),
}

/// The data an evaluation or localisation tests on: the run's data settings (network size,
/// depth encoding, edges), the test source and its frames. A run that validates on several
/// sources names none of them by default.
pub fn test_data(
    run: &Run,
    split: TestSplit,
    range: Option<FrameRange>,
) -> Result<(DataConfig, DataSource, FrameRange)> {
    let data = run.config.data.clone();
    let (splits, which) = match split {
        TestSplit::Validation(Some(source)) => {
            let range = range.unwrap_or(FrameRange::ALL);
            return Ok((data, source.clone(), range));
        }
        TestSplit::Validation(None) => (data.validation_splits(), None),
        TestSplit::Training(k) => {
            if range.is_some() {
                return Err(EvalError::TrainingSourceRange);
            }
            (data.train_splits(), Some(k))
        }
    };
    let chosen = match (which, splits.as_slice()) {
        (None, [split]) => split,
        (None, _) => {
            return Err(EvalError::SeveralValidationSources {
                count: splits.len(),
            })
        }
        (Some(k), _) => splits.get(k).ok_or_else(|| EvalError::NoTrainingSource {
            index: k,
            count: splits.len(),
        })?,
    };
    let range = range.unwrap_or(chosen.frames);
    Ok((data, chosen.source.clone(), range))
}
