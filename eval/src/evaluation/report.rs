//! The evaluation's report: pair results aggregated into the rows of `report.md` and
//! `report.json`, and `pairs.csv`.

use std::collections::HashMap;

use crate::evaluation::pairs::{PairResult, Row, CORRECT_PX};
use crate::matching::Detector;
use crate::report::{mean, median, opt};

/// One row of the report for one detector, averaged over pairs.
#[derive(Debug, Clone, PartialEq)]
pub struct RowSummary {
    /// The row.
    pub row: Row,
    /// The detector.
    pub detector: Detector,
    /// Pairs evaluated.
    pub pairs: usize,
    /// Pairs where the detector found no keypoint on a side (counted, not dropped).
    pub empty_pairs: usize,
    /// Mean cross-checked matches per pair.
    pub matches: f64,
    /// Mean RANSAC inliers per pair.
    pub inliers: f64,
    /// Mean over pairs of the mean descriptor distance of the matches.
    pub descriptor_distance: Option<f64>,
    /// `descriptor_distance` divided by the image-vs-image row's (paper table 1).
    pub descriptor_distance_normalised: Option<f64>,
    /// Mean over pairs of the mean reprojection error of the RANSAC inliers, pixels.
    pub reprojection_error: Option<f64>,
    /// Matches with a known ground-truth error.
    pub gt_matches: usize,
    /// Mean ground-truth error over the matches where it is known, pixels.
    pub gt_mean: Option<f64>,
    /// Median ground-truth error over the matches where it is known, pixels.
    pub gt_median: Option<f64>,
    /// Share of those matches with a ground-truth error under 3 px, in [0, 1].
    pub gt_share_correct: Option<f64>,
    /// The headline number: matches with ground-truth error under 3 px, per pair.
    pub correct_per_pair: Option<f64>,
}

/// Aggregates the pair results into one summary per detector and row, in report order.
pub fn summarise(results: &[PairResult]) -> Vec<RowSummary> {
    let mut out = Vec::new();
    let mut reference: HashMap<Detector, f64> = HashMap::new();
    for detector in [Detector::Orb, Detector::Sift, Detector::Learned] {
        for row in Row::every() {
            let rs: Vec<&PairResult> = results
                .iter()
                .filter(|r| r.row == row && r.detector == detector)
                .collect();
            if rs.is_empty() {
                continue;
            }
            let errors: Vec<f64> = rs
                .iter()
                .flat_map(|r| r.gt_errors.iter().copied())
                .collect();
            let gt_known = rs.iter().any(|r| !r.gt_errors.is_empty());
            let descriptor_distance = mean(rs.iter().filter_map(|r| r.mean_descriptor_distance));
            if row == Row::ImageVsImage {
                if let Some(d) = descriptor_distance {
                    reference.insert(detector, d);
                }
            }
            out.push(RowSummary {
                row,
                detector,
                pairs: rs.len(),
                empty_pairs: rs
                    .iter()
                    .filter(|r| r.keypoints.0 == 0 || r.keypoints.1 == 0)
                    .count(),
                matches: mean(rs.iter().map(|r| r.matches as f64)).unwrap_or(0.0),
                inliers: mean(rs.iter().map(|r| r.inliers as f64)).unwrap_or(0.0),
                descriptor_distance,
                descriptor_distance_normalised: descriptor_distance
                    .zip(reference.get(&detector).copied())
                    .map(|(d, r)| d / r),
                reprojection_error: mean(rs.iter().filter_map(|r| r.reprojection_error)),
                gt_matches: errors.len(),
                gt_mean: mean(errors.iter().copied()),
                gt_median: median(errors.clone()),
                gt_share_correct: (!errors.is_empty()).then(|| {
                    errors.iter().filter(|&&e| e < CORRECT_PX).count() as f64 / errors.len() as f64
                }),
                correct_per_pair: gt_known
                    .then(|| rs.iter().map(|r| r.correct() as f64).sum::<f64>() / rs.len() as f64),
            });
        }
    }
    out
}

fn csv_opt(v: Option<f64>) -> String {
    v.map(|x| format!("{x:.3}")).unwrap_or_default()
}

/// The headline table in the paper's layout (normalised distance, matches, reprojection error)
/// plus the columns the paper lacks.
pub fn markdown_table(rows: &[RowSummary]) -> String {
    let mut s = String::from("| detector | row | distance (norm.) | matches | RANSAC inliers | reproj. error (px) | GT error mean / median (px) | GT < 3 px | correct / pair | empty pairs |\n|---|---|---|---|---|---|---|---|---|---|\n");
    for r in rows {
        s += &format!(
            "| {} | {} | {} | {:.1} | {:.1} | {} | {} / {} | {} | {} | {} of {} |\n",
            r.detector.name(),
            r.row.label(),
            opt(r.descriptor_distance_normalised, 2),
            r.matches,
            r.inliers,
            opt(r.reprojection_error, 2),
            opt(r.gt_mean, 1),
            opt(r.gt_median, 1),
            r.gt_share_correct
                .map(|v| format!("{:.0} %", 100.0 * v))
                .unwrap_or_else(|| "-".into()),
            opt(r.correct_per_pair, 1),
            r.empty_pairs,
            r.pairs
        );
    }
    s
}

/// The rows as the `rows` array of `report.json`.
pub fn json_rows(rows: &[RowSummary]) -> serde_json::Value {
    serde_json::Value::Array(
        rows.iter()
            .map(|r| {
                serde_json::json!({
                    "row": r.row.key(),
                    "label": r.row.label(),
                    "detector": r.detector.name(),
                    "pairs": r.pairs,
                    "empty_pairs": r.empty_pairs,
                    "matches": r.matches,
                    "inliers": r.inliers,
                    "descriptor_distance": r.descriptor_distance,
                    "descriptor_distance_normalised": r.descriptor_distance_normalised,
                    "reprojection_error_px": r.reprojection_error,
                    "gt_matches": r.gt_matches,
                    "gt_error_mean_px": r.gt_mean,
                    "gt_error_median_px": r.gt_median,
                    "gt_share_under_3px": r.gt_share_correct,
                    "correct_per_pair": r.correct_per_pair,
                })
            })
            .collect(),
    )
}

/// `pairs.csv`: one line per pair, row and detector.
pub fn pairs_csv(results: &[PairResult]) -> String {
    let mut s = String::from("first,second,row,detector,keypoints_first,keypoints_second,matches,inliers,mean_descriptor_distance,reprojection_error_px,gt_matches,gt_error_mean_px,correct\n");
    for r in results {
        s += &format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
            r.first,
            r.second,
            r.row.key(),
            r.detector.name(),
            r.keypoints.0,
            r.keypoints.1,
            r.matches,
            r.inliers,
            csv_opt(r.mean_descriptor_distance),
            csv_opt(r.reprojection_error),
            r.gt_errors.len(),
            csv_opt(mean(r.gt_errors.iter().copied())),
            r.correct()
        );
    }
    s
}
