//! The loss-curve figure of a run: training loss (blue) and validation loss (orange) against
//! the step, linear axes from 0, with tick marks at tenths of each axis. It carries no text (no
//! font dependency); the numbers are in `metrics.csv` and the log.

use image::{Rgb, RgbImage};

const WIDTH: u32 = 640;
const HEIGHT: u32 = 360;
const MARGIN: u32 = 30;
const TRAIN: Rgb<u8> = Rgb([40, 90, 200]);
const VALIDATION: Rgb<u8> = Rgb([240, 130, 20]);
const AXIS: Rgb<u8> = Rgb([60, 60, 60]);

/// A line about two pixels wide, clipped to the image.
pub fn line(img: &mut RgbImage, (x0, y0): (f32, f32), (x1, y1): (f32, f32), colour: Rgb<u8>) {
    let steps = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as usize).max(1);
    for i in 0..=steps {
        let t = i as f32 / steps as f32;
        let (x, y) = (x0 + (x1 - x0) * t, y0 + (y1 - y0) * t);
        for (dx, dy) in [(0, 0), (1, 0), (0, 1)] {
            let (px, py) = (x.round() as i64 + dx, y.round() as i64 + dy);
            if px >= 0 && py >= 0 && (px as u32) < img.width() && (py as u32) < img.height() {
                img.put_pixel(px as u32, py as u32, colour);
            }
        }
    }
}

/// `train` and `validation` are (step, loss) series.
pub fn loss_curve(train: &[(usize, f32)], validation: &[(usize, f32)]) -> RgbImage {
    let mut img = RgbImage::from_pixel(WIDTH, HEIGHT, Rgb([255, 255, 255]));
    let max_step = train
        .iter()
        .chain(validation)
        .map(|p| p.0)
        .max()
        .unwrap_or(1)
        .max(1) as f32;
    let max_loss = train
        .iter()
        .chain(validation)
        .map(|p| p.1)
        .filter(|v| v.is_finite())
        .fold(0f32, f32::max)
        .max(1e-6)
        * 1.05;
    let (x0, y0) = (MARGIN as f32, (HEIGHT - MARGIN) as f32);
    let (x1, y1) = ((WIDTH - MARGIN) as f32, MARGIN as f32);
    let to_px = |(s, l): (usize, f32)| {
        (
            x0 + (x1 - x0) * s as f32 / max_step,
            y0 - (y0 - y1) * l / max_loss,
        )
    };
    line(&mut img, (x0, y0), (x1, y0), AXIS);
    line(&mut img, (x0, y0), (x0, y1), AXIS);
    for k in 0..=10 {
        let x = x0 + (x1 - x0) * k as f32 / 10.0;
        let y = y0 - (y0 - y1) * k as f32 / 10.0;
        line(&mut img, (x, y0), (x, y0 + 5.0), AXIS);
        line(&mut img, (x0 - 5.0, y), (x0, y), AXIS);
    }
    for (series, colour) in [(train, TRAIN), (validation, VALIDATION)] {
        for w in series.windows(2) {
            line(&mut img, to_px(w[0]), to_px(w[1]), colour);
        }
        if series.len() == 1 {
            let p = to_px(series[0]);
            line(&mut img, (p.0 - 2.0, p.1), (p.0 + 2.0, p.1), colour);
        }
    }
    img
}
