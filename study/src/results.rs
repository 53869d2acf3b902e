//! A study's results as data: `results.csv` (one row per job, the columns of [`RESULTS_COLUMNS`]) and
//! `summary.html` (the table, and the middle slice of every setting's volume of each input side by
//! side).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use base64::Engine as _;
use marus_engine::io::{ReadLimits, read_volume};

use super::job::{JobStatus, Row};

/// The columns of `results.csv`, in order (the fields of [`Row`]).
pub const RESULTS_COLUMNS: [&str; 25] = [
    "input",
    "input_path",
    "setting",
    "key",
    "status",
    "error",
    "method",
    "compounding",
    "accumulation",
    "spacing_mm",
    "fill_holes",
    "backend",
    "frames",
    "frames_compounded",
    "dims",
    "compound_s",
    "total_s",
    "peak_memory_mib",
    "coverage",
    "reference",
    "mae",
    "rmse",
    "within_2",
    "within_2_all",
    "volume",
];

/// A CSV field: quoted when it holds a comma, a quote or a line break (RFC 4180).
fn csv_field(value: &serde_json::Value) -> String {
    let text = match value {
        serde_json::Value::Null => String::new(),
        serde_json::Value::String(s) => s.clone(),
        other => other.to_string(),
    };
    if text.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", text.replace('"', "\"\""))
    } else {
        text
    }
}

/// Every row file in `output/rows/` (done or not), in file-name order.
pub fn read_rows(output: &Path) -> Vec<Row> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(output.join("rows"))
        .map(|dir| {
            dir.filter_map(Result::ok)
                .map(|e| e.path())
                .filter(|p| p.extension().is_some_and(|x| x == "json"))
                .collect()
        })
        .unwrap_or_default();
    paths.sort();
    paths
        .iter()
        .filter_map(|p| std::fs::read_to_string(p).ok())
        .filter_map(|text| serde_json::from_str(&text).ok())
        .collect()
}

/// Writes `output/results.csv` and `output/summary.html` from `rows`; returns their paths.
pub fn write_results(output: &Path, rows: &[Row]) -> std::io::Result<[PathBuf; 2]> {
    std::fs::create_dir_all(output)?;
    let mut csv = RESULTS_COLUMNS.join(",");
    csv.push('\n');
    for row in rows {
        let value = serde_json::to_value(row).map_err(std::io::Error::other)?;
        let fields: Vec<String> = RESULTS_COLUMNS.iter().map(|c| csv_field(&value[*c])).collect();
        csv.push_str(&fields.join(","));
        csv.push('\n');
    }
    let csv_path = output.join("results.csv");
    std::fs::write(&csv_path, csv)?;
    let html_path = output.join("summary.html");
    std::fs::write(&html_path, summary_html(output, rows))?;
    Ok([csv_path, html_path])
}

fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

fn figure(value: Option<f64>, digits: usize) -> String {
    value.map_or_else(|| "-".to_string(), |v| format!("{v:.digits$}"))
}

/// The middle axial slice of a volume file as a PNG data URI.
fn middle_slice(path: &Path) -> Option<String> {
    let volume = read_volume(path, &ReadLimits::default()).ok()?;
    let [nx, ny, nz] = volume.geometry.dims;
    let k = nz / 2;
    let mut image = image::GrayImage::new(nx, ny);
    for j in 0..ny {
        for i in 0..nx {
            image.put_pixel(i, j, image::Luma([volume.get(i, j, k).unwrap_or(0)]));
        }
    }
    let mut bytes = std::io::Cursor::new(Vec::new());
    image.write_to(&mut bytes, image::ImageFormat::Png).ok()?;
    Some(format!(
        "data:image/png;base64,{}",
        base64::engine::general_purpose::STANDARD.encode(bytes.into_inner())
    ))
}

fn summary_html(output: &Path, rows: &[Row]) -> String {
    let mut html = String::from(
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>marus study</title><style>body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:3px 6px;font-size:13px}figure{display:inline-block;margin:4px}img{image-rendering:pixelated;max-width:320px}</style></head><body><h1>Compounding study</h1>",
    );
    let done = rows.iter().filter(|r| r.status == JobStatus::Done).count();
    let _ = write!(
        html,
        "<p>{} jobs: {done} done, {} failed. The figures are in <code>results.csv</code>.</p><table><tr><th>input</th><th>setting</th><th>status</th><th>compound s</th><th>peak MiB</th><th>coverage</th><th>MAE</th><th>RMSE</th><th>within &plusmn;2</th></tr>",
        rows.len(),
        rows.len() - done
    );
    for r in rows {
        let status = match (&r.status, &r.error) {
            (JobStatus::Done, _) => "done".to_string(),
            (JobStatus::Error, e) => format!("error: {}", escape(e.as_deref().unwrap_or(""))),
        };
        let _ = write!(
            html,
            "<tr><td>{}</td><td>{}</td><td>{status}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            escape(&r.input),
            escape(&r.setting),
            figure(r.compound_s, 3),
            figure(r.peak_memory_mib, 0),
            figure(r.coverage, 3),
            figure(r.mae, 2),
            figure(r.rmse, 2),
            figure(r.within_2, 3),
        );
    }
    html.push_str("</table>");
    let mut inputs: Vec<&str> = rows.iter().map(|r| r.input.as_str()).collect();
    inputs.dedup();
    for input in inputs {
        let _ = write!(
            html,
            "<h2>{}</h2><p>Middle axial slice of each setting's volume.</p>",
            escape(input)
        );
        for r in rows.iter().filter(|r| r.input == input) {
            let Some(uri) = r.volume.as_ref().and_then(|v| middle_slice(&output.join(v))) else {
                continue;
            };
            let _ = write!(
                html,
                "<figure><img src=\"{uri}\"><figcaption>{}</figcaption></figure>",
                escape(&r.setting)
            );
        }
    }
    html.push_str("</body></html>");
    html
}
