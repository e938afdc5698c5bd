//! Pretrained encoder weights read from PyTorch files (`model.image_backbone.weights`).
//!
//! MobileNetV2's common PyTorch layout names its layers `features.0` (the stem: convolution
//! `.0`, batch norm `.1`) and `features.N.conv.K` for the inverted residuals, where K counts
//! the `nn.Sequential`'s members including the activations: 0, 1 (depthwise, its norm), 3, 4
//! (projection, its norm) without expansion, and 0, 1 (expansion), 3, 4 (depthwise), 6, 7
//! (projection) with it. The reader maps those names onto [`MobileNetV2`]'s fields and requires
//! every tensor of the kept blocks, each of the expected shape; later blocks and a classifier in
//! the file are ignored.

use std::path::Path;

use burn::store::{ModuleSnapshot, PytorchStore};
use commonrep_model::backbone::mobilenet_v2_block_shapes;
use commonrep_model::MobileNetV2;

use crate::error::{Result, TrainError};

/// The key renamings from the PyTorch layout to [`MobileNetV2`]'s fields, for `blocks` blocks.
fn renamings(blocks: usize) -> Vec<(String, String)> {
    let mut pairs = vec![
        (r"^features\.0\.0\.".to_string(), "stem.conv.".to_string()),
        (r"^features\.0\.1\.".to_string(), "stem.norm.".to_string()),
    ];
    for (i, (_, _, _, expansion)) in mobilenet_v2_block_shapes()
        .into_iter()
        .take(blocks)
        .enumerate()
    {
        let layers: &[(usize, &str)] = if expansion == 1 {
            &[
                (0, "depthwise.conv"),
                (1, "depthwise.norm"),
                (3, "project.conv"),
                (4, "project.norm"),
            ]
        } else {
            &[
                (0, "expand.conv"),
                (1, "expand.norm"),
                (3, "depthwise.conv"),
                (4, "depthwise.norm"),
                (6, "project.conv"),
                (7, "project.norm"),
            ]
        };
        for (k, field) in layers {
            pairs.push((
                format!(r"^features\.{}\.conv\.{k}\.", i + 1),
                format!("blocks.{i}.{field}."),
            ));
        }
    }
    pairs
}

/// Reads every weight and batch-norm statistic of `encoder`'s layers from the PyTorch file
/// `path`. A file that cannot be read, lacks one of the layers or holds a tensor of another
/// shape is an error naming the file, after which `encoder` may hold some of the file's
/// tensors: callers drop it.
pub fn load_mobilenet_v2(encoder: &mut MobileNetV2, path: &Path) -> Result<()> {
    let fail = |message: String| TrainError::ConfigFile {
        path: path.to_path_buf(),
        message: format!("`model.image_backbone.weights`: {message}"),
    };
    // The reader's own error for a missing file does not name it.
    std::fs::metadata(path).map_err(|e| TrainError::io(path, e))?;
    let mut store = PytorchStore::from_file(path)
        .map_indices_contiguous(false)
        // Shape errors and missing tensors come back in the result, so that they are reported
        // as one line each below rather than as the reader's boxed summary.
        .validate(false)
        .allow_partial(true);
    for (from, to) in renamings(encoder.blocks.len()) {
        store = store.with_key_remapping(from, to);
    }
    let result = encoder.load_from(&mut store).map_err(|e| {
        fail(format!(
            "not a readable PyTorch MobileNetV2 state dict: {e}"
        ))
    })?;
    if !result.errors.is_empty() {
        let errors: Vec<String> = result.errors.iter().map(|e| e.to_string()).collect();
        return Err(fail(format!(
            "tensors that do not fit MobileNetV2: {}",
            errors.join("; ")
        )));
    }
    if !result.missing.is_empty() {
        let missing: Vec<&str> = result.missing.iter().map(|(p, _)| p.as_str()).collect();
        return Err(fail(format!(
            "{} of MobileNetV2's tensors are not in the file (the first: {}); a MobileNetV2 \
             state dict with `features.N` keys is expected",
            missing.len(),
            missing
                .iter()
                .take(3)
                .copied()
                .collect::<Vec<_>>()
                .join(", ")
        )));
    }
    Ok(())
}
