//! The per-frame log of `stereovo run`: CSV, or JSON Lines for a `.json`/`.jsonl` path.

use std::path::{Path, PathBuf};

use crate::base::error::{Error, Result};

/// Per-frame CSV log, flushed per line.
pub(super) struct TrajectoryLog {
    w: std::io::BufWriter<std::fs::File>,
    path: PathBuf,
    /// JSON Lines (one object per frame) for a `.json`/`.jsonl` path, else CSV.
    json: bool,
}

impl TrajectoryLog {
    pub(super) fn create(path: &Path, append: bool) -> Result<Self> {
        let w = crate::io::trajectory::open_line_file(path, append)?;
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .unwrap_or("")
            .to_ascii_lowercase();
        Ok(Self {
            w,
            path: path.to_path_buf(),
            json: ext == "json" || ext == "jsonl",
        })
    }
    fn line(&mut self, s: &str) -> Result<()> {
        use std::io::Write;
        writeln!(self.w, "{s}")
            .and_then(|_| self.w.flush())
            .map_err(|e| Error::io(&self.path, e))
    }
    pub(super) fn header(&mut self) -> Result<()> {
        if self.json {
            return Ok(());
        }
        self.line("frame,status,features,matches,inliers,rms_px,sigma_t,sigma_r_deg,ms")
    }
    /// A frame whose image could not be read.
    pub(super) fn unreadable(&mut self, i: usize) -> Result<()> {
        if self.json {
            self.line(&format!("{{\"frame\": {i}, \"status\": \"unreadable\"}}"))
        } else {
            self.line(&format!("{i},unreadable,,,,,,,"))
        }
    }
    pub(super) fn row(&mut self, i: usize, e: Option<&crate::PoseEstimate>, ms: f64) -> Result<()> {
        // One-sigma sizes of the motion's covariance: translation (calibration units) and
        // rotation (deg), each the root of its block's trace.
        let (st, sr) = match e.and_then(|e| e.covariance) {
            Some(c) => {
                let t = (c[(0, 0)] + c[(1, 1)] + c[(2, 2)]).sqrt();
                let r = (c[(3, 3)] + c[(4, 4)] + c[(5, 5)]).sqrt().to_degrees();
                (format!("{t:.3e}"), format!("{r:.3e}"))
            }
            None if self.json => ("null".into(), "null".into()),
            None => (String::new(), String::new()),
        };
        let line = match (e, self.json) {
            (Some(e), false) if e.repeated => format!("{i},repeated,,,,,,,{ms:.2}"),
            (Some(e), false) => format!(
                "{i},{},{},{},{},{:.4},{st},{sr},{ms:.2}",
                e.status, e.num_features, e.num_matches, e.num_inliers, e.rms_error
            ),
            (None, false) => format!("{i},first,,,,,,,{ms:.2}"),
            (Some(e), true) => {
                let rms = if e.rms_error.is_finite() {
                    format!("{:.4}", e.rms_error)
                } else {
                    "null".into()
                };
                let failure = e
                    .failure
                    .as_ref()
                    .map_or("null".to_string(), |f| format!("\"{}\"", f.kind()));
                format!(
                    "{{\"frame\": {i}, \"status\": \"{}\", \"features\": {}, \"matches\": {}, \"inliers\": {}, \"rms_px\": {rms}, \"sigma_t\": {st}, \"sigma_r_deg\": {sr}, \"ms\": {ms:.2}, \"reason\": {:?}, \"failure\": {failure}, \"repeated\": {}}}",
                    e.status, e.num_features, e.num_matches, e.num_inliers, e.reason, e.repeated
                )
            }
            (None, true) => format!("{{\"frame\": {i}, \"status\": \"first\", \"ms\": {ms:.2}}}"),
        };
        self.line(&line)
    }
}
