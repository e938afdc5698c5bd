//! Figures with text: line charts (title, labelled axes with numbers, a legend) and captioned
//! image panels. Text is drawn with DejaVu Sans compiled into the binary
//! (`assets/DejaVuSans.ttf`, licence beside it), so no system font is needed.

use std::ops::Range;
use std::sync::OnceLock;

use image::{imageops, Rgb, RgbImage};
use plotters::prelude::*;
use plotters::style::FontStyle;

use crate::{Result, TrainError};

const FONT_NAME: &str = "sans-serif";
const FONT_BYTES: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");
/// Height of the strip above each captioned tile, pixels.
const CAPTION_HEIGHT: u32 = 24;
const CAPTION_SIZE: u32 = 16;
const GAP: u32 = 4;
const WHITE: Rgb<u8> = Rgb([255, 255, 255]);

/// Figures are at least this wide: a 160x80 CR is upscaled to it without smoothing.
pub const MIN_PANEL_WIDTH: u32 = 496;
/// Training loss (blue) and validation loss (orange), as in every loss figure.
pub const TRAIN_COLOUR: Rgb<u8> = Rgb([40, 90, 200]);
/// Validation loss: orange.
pub const VALIDATION_COLOUR: Rgb<u8> = Rgb([240, 130, 20]);

fn font_registered() -> Result<()> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font(FONT_NAME, FontStyle::Normal, FONT_BYTES).is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(TrainError::Plot("the bundled font did not load".into()))
    }
}

fn plot_error(e: impl std::fmt::Display) -> TrainError {
    TrainError::Plot(e.to_string())
}

fn colour(c: Rgb<u8>) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

/// One curve of a chart.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend text (no legend is drawn when every series' label is empty).
    pub label: String,
    /// Line colour.
    pub colour: Rgb<u8>,
    /// (x, y) in data units; points with a non-finite coordinate are skipped.
    pub points: Vec<(f64, f64)>,
}

/// A line chart: every field is drawn, so a figure explains itself without the README.
#[derive(Debug, Clone)]
pub struct Chart {
    /// Caption above the chart.
    pub title: String,
    /// Horizontal axis label.
    pub x_label: String,
    /// Vertical axis label.
    pub y_label: String,
    /// Horizontal axis range, data units (an end not past the start becomes start + 1).
    pub x_range: Range<f64>,
    /// Vertical axis range, data units (an end not past the start becomes start + 1).
    pub y_range: Range<f64>,
    /// The curves, with a legend at the upper right.
    pub series: Vec<Series>,
}

impl Chart {
    fn draw<DB: DrawingBackend>(&self, area: &DrawingArea<DB, plotters::coord::Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let x = self.x_range.start..finite_end(&self.x_range);
        let y = self.y_range.start..finite_end(&self.y_range);
        let mut chart = ChartBuilder::on(area)
            .caption(&self.title, (FONT_NAME, 18))
            .margin(10)
            .margin_right(24)
            .x_label_area_size(40)
            .y_label_area_size(56)
            .build_cartesian_2d(x, y)
            .map_err(plot_error)?;
        chart
            .configure_mesh()
            .x_desc(self.x_label.as_str())
            .y_desc(self.y_label.as_str())
            .label_style((FONT_NAME, 13))
            .axis_desc_style((FONT_NAME, 14))
            .light_line_style(RGBColor(235, 235, 235))
            .x_label_formatter(&|v| tick_label(*v))
            .y_label_formatter(&|v| tick_label(*v))
            .draw()
            .map_err(plot_error)?;
        for s in &self.series {
            let c = colour(s.colour);
            let style = c.stroke_width(2);
            let points = s
                .points
                .iter()
                .copied()
                .filter(|(a, b)| a.is_finite() && b.is_finite());
            chart
                .draw_series(LineSeries::new(points, style))
                .map_err(plot_error)?
                .label(s.label.as_str())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                });
        }
        if self.series.iter().any(|s| !s.label.is_empty()) {
            chart
                .configure_series_labels()
                .label_font((FONT_NAME, 13))
                .background_style(WHITE_RGBA)
                .border_style(RGBColor(160, 160, 160))
                .position(SeriesLabelPosition::UpperRight)
                .draw()
                .map_err(plot_error)?;
        }
        Ok(())
    }
}

/// A tick's number with at most three decimals and no trailing zeros ("50", "0.25").
fn tick_label(v: f64) -> String {
    let text = format!("{v:.3}");
    let text = text.trim_end_matches('0').trim_end_matches('.');
    if text == "-0" {
        "0".into()
    } else {
        text.into()
    }
}

const WHITE_RGBA: RGBAColor = RGBAColor(255, 255, 255, 0.85);

/// An axis end that is finite and past its start (plotters needs a non-empty range).
fn finite_end(range: &Range<f64>) -> f64 {
    if range.end.is_finite() && range.end > range.start {
        range.end
    } else {
        range.start + 1.0
    }
}

/// Charts side by side, each `panel` pixels.
pub fn charts_figure(charts: &[Chart], panel: (u32, u32)) -> Result<RgbImage> {
    font_registered()?;
    let (w, h) = (panel.0 * charts.len().max(1) as u32, panel.1);
    let mut buffer = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buffer, (w, h)).into_drawing_area();
        let areas = root.split_evenly((1, charts.len().max(1)));
        for (chart, area) in charts.iter().zip(&areas) {
            chart.draw(area)?;
        }
        root.present().map_err(plot_error)?;
    }
    RgbImage::from_raw(w, h, buffer).ok_or_else(|| TrainError::Plot("figure buffer size".into()))
}

/// The loss figure of a run: `train` and `validation` are (step, loss) series.
pub fn loss_curve(train: &[(usize, f32)], validation: &[(usize, f32)]) -> Result<RgbImage> {
    let max_step = train
        .iter()
        .chain(validation)
        .map(|p| p.0)
        .max()
        .unwrap_or(1)
        .max(1);
    let max_loss = train
        .iter()
        .chain(validation)
        .map(|p| p.1)
        .filter(|v| v.is_finite())
        .fold(0f32, f32::max)
        .max(1e-6)
        * 1.05;
    let series = |label: &str, colour, points: &[(usize, f32)]| Series {
        label: label.into(),
        colour,
        points: points.iter().map(|&(s, l)| (s as f64, l as f64)).collect(),
    };
    let chart = Chart {
        title: "Loss per step".into(),
        x_label: "training step".into(),
        y_label: "loss".into(),
        x_range: 0.0..max_step as f64,
        y_range: 0.0..max_loss as f64,
        series: vec![
            series("training (per step)", TRAIN_COLOUR, train),
            series("validation", VALIDATION_COLOUR, validation),
        ],
    };
    charts_figure(&[chart], (720, 420))
}

/// Draws each `(text, (x, y))` onto `image` (top left of the text), in black, in one pass.
pub fn draw_texts(image: RgbImage, texts: &[(&str, (i32, i32))], size: u32) -> Result<RgbImage> {
    font_registered()?;
    let (w, h) = image.dimensions();
    let mut buffer = image.into_raw();
    {
        let root = BitMapBackend::with_buffer(&mut buffer, (w, h)).into_drawing_area();
        let style = (FONT_NAME, size).into_font().color(&BLACK);
        for (text, position) in texts {
            root.draw_text(text, &style, *position)
                .map_err(plot_error)?;
        }
        root.present().map_err(plot_error)?;
    }
    RgbImage::from_raw(w, h, buffer).ok_or_else(|| TrainError::Plot("figure buffer size".into()))
}

/// Upscaling stops before a tile's side passes this, so a tall network size cannot make a
/// figure of gigabytes.
pub const MAX_UPSCALED_SIDE: u32 = 4096;

/// The integer factor that makes a `width` x `height` tile at least [`MIN_PANEL_WIDTH`] wide,
/// unless that would take a side past [`MAX_UPSCALED_SIDE`] (never below 1).
pub fn upscale_factor(width: u32, height: u32) -> u32 {
    let wanted = MIN_PANEL_WIDTH.div_ceil(width.max(1));
    let allowed = MAX_UPSCALED_SIDE / width.max(height).max(1);
    wanted.min(allowed).max(1)
}

/// `image` scaled by an integer factor without smoothing, so that pixels stay pixels.
pub fn upscaled(image: &RgbImage, factor: u32) -> RgbImage {
    if factor <= 1 {
        return image.clone();
    }
    let (w, h) = image.dimensions();
    imageops::resize(image, w * factor, h * factor, imageops::FilterType::Nearest)
}

/// Tiles in a grid of `columns`, each upscaled to at least [`MIN_PANEL_WIDTH`] wide and under a
/// caption; tiles of one figure share a size.
pub fn captioned_grid(tiles: &[(RgbImage, String)], columns: usize) -> Result<RgbImage> {
    let factor = tiles.first().map_or(1, |(first, _)| {
        upscale_factor(first.width(), first.height())
    });
    grid(tiles, columns, factor)
}

fn grid(tiles: &[(RgbImage, String)], columns: usize, factor: u32) -> Result<RgbImage> {
    let Some((first, _)) = tiles.first() else {
        return Err(TrainError::Plot("a figure without tiles".into()));
    };
    let (tw, th) = (first.width() * factor, first.height() * factor);
    let columns = columns.clamp(1, tiles.len()) as u32;
    let rows = (tiles.len() as u32).div_ceil(columns);
    let (cell_w, cell_h) = (tw + GAP, th + CAPTION_HEIGHT + GAP);
    let mut out = RgbImage::from_pixel(columns * cell_w - GAP, rows * cell_h - GAP, WHITE);
    let mut captions = Vec::with_capacity(tiles.len());
    for (i, (tile, caption)) in tiles.iter().enumerate() {
        let (cx, cy) = ((i as u32 % columns) * cell_w, (i as u32 / columns) * cell_h);
        imageops::replace(
            &mut out,
            &upscaled(tile, factor),
            cx as i64,
            (cy + CAPTION_HEIGHT) as i64,
        );
        captions.push((caption.as_str(), (cx as i32 + 4, cy as i32 + 3)));
    }
    draw_texts(out, &captions, CAPTION_SIZE)
}

/// A drawing of several images side by side (each `part_width` pixels wide) under a one-line
/// title, upscaled so that each part is at least [`MIN_PANEL_WIDTH`] wide.
pub fn titled(image: &RgbImage, title: &str, part_width: u32) -> Result<RgbImage> {
    grid(
        &[(image.clone(), title.to_string())],
        1,
        upscale_factor(part_width, image.height()),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dark_pixels(img: &RgbImage, rows: Range<u32>) -> usize {
        rows.flat_map(|y| (0..img.width()).map(move |x| (x, y)))
            .filter(|&(x, y)| img.get_pixel(x, y)[0] < 100)
            .count()
    }

    #[test]
    fn tick_labels_drop_trailing_zeros() {
        assert_eq!(tick_label(50.0), "50");
        assert_eq!(tick_label(0.25), "0.25");
        assert_eq!(tick_label(0.0), "0");
        assert_eq!(tick_label(-0.0), "0");
        assert_eq!(tick_label(1.5), "1.5");
    }

    #[test]
    fn text_is_drawn_with_the_bundled_font() {
        let blank = RgbImage::from_pixel(200, 40, WHITE);
        let img = draw_texts(blank, &[("validation 0.5", (4, 4))], 16).unwrap();
        assert!(dark_pixels(&img, 0..40) > 50, "no text pixels");
    }

    #[test]
    fn a_loss_figure_has_its_title_and_both_curves() {
        let train: Vec<_> = (1..=10).map(|s| (s * 10, 1.0 / s as f32)).collect();
        let img = loss_curve(&train, &[(50, 0.4), (100, 0.3)]).unwrap();
        assert_eq!(img.dimensions(), (720, 420));
        assert!(dark_pixels(&img, 0..30) > 50, "no title");
        let has = |c: Rgb<u8>| img.pixels().filter(|p| **p == c).count() > 20;
        assert!(has(TRAIN_COLOUR) && has(VALIDATION_COLOUR));
    }

    #[test]
    fn small_tiles_are_upscaled_without_smoothing_under_captions() {
        let mut tile = RgbImage::from_pixel(160, 80, Rgb([0, 0, 0]));
        tile.put_pixel(1, 1, Rgb([255, 0, 0]));
        let grid = captioned_grid(&[(tile.clone(), "a".into()), (tile, "b".into())], 2).unwrap();
        let factor = upscale_factor(160, 80);
        assert_eq!(factor, 4);
        assert_eq!(upscale_factor(496, 144), 1);
        assert_eq!(
            upscale_factor(16, 4096),
            1,
            "a tall tile is not upscaled past the cap"
        );
        assert_eq!(upscale_factor(16, 1024), 4);
        assert_eq!(grid.width(), 2 * 640 + GAP);
        assert_eq!(grid.height(), 320 + CAPTION_HEIGHT);
        // The red pixel becomes a 4x4 block of pure red.
        for dy in 0..4 {
            for dx in 0..4 {
                let p = grid.get_pixel(4 + dx, CAPTION_HEIGHT + 4 + dy);
                assert_eq!(*p, Rgb([255, 0, 0]));
            }
        }
        assert!(dark_pixels(&grid, 0..CAPTION_HEIGHT) > 5, "no caption");
    }
}
