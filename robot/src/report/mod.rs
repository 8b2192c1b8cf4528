//! `teleop-robot report`: renders the stations' recordings into PNG plots and a text summary.
//!
//! - [`data`]: reads the recordings into series on one time axis (pure);
//! - [`summary`]: the text summary (switch list like the paper's Table 3, latency
//!   percentiles, safety events and stops; pure);
//! - [`plot`]: the PNGs (plotters): reference vs real vs shadow position, force–position,
//!   force in the hand, ISE per window with the switch instants, BF-PSO convergence, gains
//!   over time, RTT histogram, link and safety timeline; `plot/draw.rs` draws a panel.

pub mod data;
pub mod plot;
pub mod summary;

use std::path::{Path, PathBuf};

pub use data::{ReportData, ReportError};

/// What [`write_report`] produced.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportOutput {
    /// The summary's text (also in `summary.txt`).
    pub summary: String,
    /// Every file written, the summary last.
    pub files: Vec<PathBuf>,
    /// Plots not drawn, each with the reason.
    pub skipped: Vec<String>,
}

/// Reads `recordings` (the robot's and/or the operator's) and writes the plots and
/// `summary.txt` into `out_dir` (created if missing).
pub fn write_report(recordings: &[PathBuf], out_dir: &Path) -> Result<ReportOutput, ReportError> {
    let d = ReportData::read(recordings)?;
    std::fs::create_dir_all(out_dir).map_err(|e| ReportError::Output {
        path: out_dir.to_owned(),
        message: e.to_string(),
    })?;
    let (mut files, skipped) = plot::write_all(&d, out_dir)?;
    let mut summary = summary::summary(&d);
    if !skipped.is_empty() {
        summary.push_str("\n## Plots not drawn\n");
        for s in &skipped {
            summary.push_str(&format!("  {s}\n"));
        }
    }
    let path = out_dir.join("summary.txt");
    std::fs::write(&path, &summary).map_err(|e| ReportError::Output {
        path: path.clone(),
        message: e.to_string(),
    })?;
    files.push(path);
    Ok(ReportOutput {
        summary,
        files,
        skipped,
    })
}

#[cfg(test)]
mod tests;
