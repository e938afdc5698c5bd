//! Conversions between the pipeline's 8-bit images and OpenCV `Mat`s. They copy, so a `Mat`
//! never borrows an image whose lifetime OpenCV cannot see.

use image::GrayImage;
use opencv::core::{Mat, CV_8UC1};
use opencv::prelude::*;

use crate::{EvalError, Result};

/// An 8-bit grey image as a `CV_8UC1` `Mat`.
pub fn gray_to_mat(image: &GrayImage) -> Result<Mat> {
    let rows =
        i32::try_from(image.height()).map_err(|_| EvalError::Mat("image too tall".into()))?;
    let cols = i32::try_from(image.width()).map_err(|_| EvalError::Mat("image too wide".into()))?;
    let view = Mat::new_rows_cols_with_data(rows, cols, image.as_raw().as_slice())?;
    Ok(view.try_clone()?)
}

/// A `CV_8UC1` `Mat` as an 8-bit grey image.
pub fn mat_to_gray(mat: &Mat) -> Result<GrayImage> {
    if mat.typ() != CV_8UC1 {
        return Err(EvalError::Mat(format!(
            "expected an 8-bit single-channel Mat, got type {}",
            mat.typ()
        )));
    }
    let owned;
    let mat = if mat.is_continuous() {
        mat
    } else {
        owned = mat.try_clone()?;
        &owned
    };
    let (w, h) = (mat.cols() as u32, mat.rows() as u32);
    GrayImage::from_raw(w, h, mat.data_bytes()?.to_vec())
        .ok_or_else(|| EvalError::Mat("Mat data does not match its size".into()))
}
