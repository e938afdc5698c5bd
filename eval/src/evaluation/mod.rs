//! `commonrep eval`: cross-modal matching scored against ground truth.

/// The command: a run on its test frames, the report folder.
pub mod command;
/// The algorithm: the rows, their matching and ground-truth errors per pair.
pub mod pairs;
/// The report: rows aggregated over pairs, `report.md`, `report.json` and `pairs.csv`.
pub mod report;
