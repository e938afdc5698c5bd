//! What every report shares: the opening sentence and `report.json` header naming the run, the
//! table helpers, and writing the texts of a report folder.

use std::path::Path;

use commonrep_train::TrainConfig;

use crate::Result;

/// How a report names its run: folder, network and size.
pub fn run_sentence(run_dir: &Path, config: &TrainConfig) -> String {
    format!(
        "Run `{}` (a {} at {}x{})",
        run_dir.display(),
        config.model,
        config.data.width,
        config.data.height
    )
}

/// A `report.json`: the keys every report starts with (the run, the commit, the run's resolved
/// config, the test data and frames, and the backend), then the command's own `fields`.
pub fn report_json(
    run_dir: &Path,
    config: &TrainConfig,
    commit: &str,
    data: &Path,
    frames: &str,
    backend: &str,
    fields: impl IntoIterator<Item = (&'static str, serde_json::Value)>,
) -> Result<serde_json::Value> {
    let mut map = serde_json::Map::new();
    for (key, value) in [
        ("run", run_dir.display().to_string()),
        ("commit", commit.to_string()),
        ("config", config.to_toml()?),
        ("data", data.display().to_string()),
        ("frames", frames.to_string()),
        ("backend", backend.to_string()),
    ] {
        map.insert(key.into(), value.into());
    }
    map.extend(
        fields
            .into_iter()
            .map(|(key, value)| (key.to_string(), value)),
    );
    Ok(serde_json::Value::Object(map))
}

/// The mean of `values`, `None` when there are none.
pub fn mean(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (mut s, mut n) = (0.0, 0usize);
    for v in values {
        s += v;
        n += 1;
    }
    (n > 0).then(|| s / n as f64)
}

/// The median of `v` (the mean of the middle two for an even count), `None` when empty.
pub fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    })
}

/// A table cell: the value with `digits` decimals, or "-" when there is none.
pub fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "-".into(), |v| format!("{v:.digits$}"))
}

/// Writes a report folder's texts: `report.md`, `report.json` and the per-item CSV.
pub fn write_texts(
    dir: &std::path::Path,
    markdown: &str,
    json: &serde_json::Value,
    csv_name: &str,
    csv: &str,
) -> crate::Result<()> {
    use commonrep_data::image_io::write_atomic;
    write_atomic(&dir.join("report.md"), markdown.as_bytes())?;
    let json = serde_json::to_string_pretty(json)?;
    write_atomic(&dir.join("report.json"), json.as_bytes())?;
    write_atomic(&dir.join(csv_name), csv.as_bytes())?;
    Ok(())
}
