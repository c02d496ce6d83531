//! Reports: PNG plots drawn by the crate itself (no plotting crates, no font files read at run
//! time: the fonts are compiled in), JSON and CSV writers and the CSV reader. Every file is written atomically
//! (`util::atomic`).
//!
//! - [`plot`]: [`LinePlot`] (several series, optional log x; e.g. cumulative error curves, PSNR vs
//!   wall time), [`ScatterPlot`] (2D positions, e.g. camera centres seen from above), [`BoxPlot`]
//!   (Tukey box plots, e.g. match counts per scene against eta), [`BarPlot`].
//! - [`panel`]: images side by side with captions, keypoints and match lines; colour maps.
//! - [`canvas`], [`axes`], [`font`]: the raster, axes and the text face underneath (DejaVu Sans
//!   rasterised at 11 and 18 px into the greymap BDF fonts of `src/report/fonts/`, with their
//!   licence).
//! - [`csv`] and [`write_json`].

pub mod axes;
pub mod canvas;
pub mod csv;
pub mod font;
pub mod panel;
pub mod plot;

pub use axes::LegendPos;
pub use canvas::{colors, Canvas, Color, Marker};
pub use panel::{ColorMap, Panel};
pub use plot::{box_stats, cumulative_curve, BarPlot, BoxPlot, BoxStats, LinePlot, ScatterPlot};

use std::path::{Path, PathBuf};

/// Errors of report writers.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("{path}: cannot write: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot encode PNG: {0}")]
    Encode(String),
    #[error("cannot serialise JSON for {path}: {msg}")]
    Json { path: PathBuf, msg: String },
    #[error("{what}: expected {expected}, got {got}")]
    Shape {
        what: String,
        expected: String,
        got: usize,
    },
    #[error("{path}: cannot read: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{what}:{line}: {msg}")]
    Csv {
        what: String,
        line: usize,
        msg: String,
    },
}

/// Writes `value` as pretty-printed JSON (with a final newline) atomically. Non-finite floats, which
/// JSON cannot hold, are written as `null` by serde_json.
pub fn write_json<T: serde::Serialize + ?Sized>(path: &Path, value: &T) -> Result<(), ReportError> {
    let mut s = serde_json::to_string_pretty(value).map_err(|e| ReportError::Json {
        path: path.to_path_buf(),
        msg: e.to_string(),
    })?;
    s.push('\n');
    crate::util::atomic::write_atomic(path, s.as_bytes()).map_err(|source| ReportError::Io {
        path: path.to_path_buf(),
        source,
    })
}
