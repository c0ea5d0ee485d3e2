//! Trajectory files that `evo` reads: KITTI (12 numbers a line, row-major 3x4 pose of camera i
//! in camera 0) and TUM (`timestamp tx ty tz qx qy qz qw`). Writers flush line by line so a run
//! killed midway leaves a valid prefix.

use std::io::Write;
use std::path::Path;

use nalgebra::{Matrix3, Vector3};

use crate::base::error::{Error, Result};
use crate::geometry::pose::{iso_from_rt, quaternion_wxyz, Pose};

/// Trajectory file formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrajectoryFormat {
    /// 12 numbers a line: the row-major 3x4 pose of camera i in camera 0.
    Kitti,
    /// `t tx ty tz qx qy qz qw`.
    Tum,
}

impl std::str::FromStr for TrajectoryFormat {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "kitti" => Ok(Self::Kitti),
            "tum" => Ok(Self::Tum),
            o => Err(Error::param(
                "format",
                format!("unknown trajectory format `{o}` (kitti or tum)"),
            )),
        }
    }
}

/// One trajectory line.
pub fn format_pose(pose: &Pose, format: TrajectoryFormat, timestamp: f64) -> String {
    let m = pose.matrix();
    match format {
        TrajectoryFormat::Kitti => {
            let v: Vec<String> = (0..3)
                .flat_map(|i| (0..4).map(move |j| (i, j)))
                .map(|(i, j)| format!("{:.9e}", m[(i, j)]))
                .collect();
            v.join(" ")
        }
        TrajectoryFormat::Tum => {
            let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
            let q = quaternion_wxyz(&r);
            format!(
                "{:.6} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9}",
                timestamp,
                m[(0, 3)],
                m[(1, 3)],
                m[(2, 3)],
                q[1],
                q[2],
                q[3],
                q[0]
            )
        }
    }
}

/// Writes a whole trajectory; `timestamps` (TUM) default to the frame index.
pub fn save_trajectory(
    path: &Path,
    poses: &[Pose],
    format: TrajectoryFormat,
    timestamps: Option<&[f64]>,
) -> Result<()> {
    if let Some(t) = timestamps {
        if t.len() != poses.len() {
            return Err(Error::InvalidInput(format!(
                "{} timestamps for {} poses",
                t.len(),
                poses.len()
            )));
        }
        if let Some(i) = t.iter().position(|v| !v.is_finite()) {
            return Err(Error::param(
                "timestamps",
                format!("timestamp {i} is {}: times must be finite seconds", t[i]),
            ));
        }
    }
    if let Some(i) = poses
        .iter()
        .position(|p| p.matrix().iter().any(|v| !v.is_finite()))
    {
        return Err(Error::InvalidInput(format!(
            "pose {i} has a non-finite entry: a trajectory file holds finite poses"
        )));
    }
    let mut f = open_line_file(path, false)?;
    for (i, p) in poses.iter().enumerate() {
        let ts = timestamps.map_or(i as f64, |t| t[i]);
        writeln!(f, "{}", format_pose(p, format, ts)).map_err(|e| Error::io(path, e))?;
    }
    f.flush().map_err(|e| Error::io(path, e))
}

/// Reads a KITTI or TUM trajectory (format detected from the number of columns: 12 or 8).
/// Returns the poses and, for TUM, the timestamps.
pub fn load_trajectory(path: &Path) -> Result<(Vec<Pose>, Option<Vec<f64>>)> {
    let text = crate::base::file::read_text(path)?;
    let name = path.display().to_string();
    let mut poses = Vec::new();
    let mut stamps = Vec::new();
    let mut tum = None;
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let perr = |r: String| Error::Parse {
            path: name.clone(),
            line: i + 1,
            field: "pose".into(),
            reason: r,
        };
        let v: Vec<f64> = line
            .split_whitespace()
            .map(|t| {
                t.parse::<f64>()
                    .map_err(|_| perr(format!("`{t}` is not a number")))
            })
            .collect::<Result<_>>()?;
        if v.iter().any(|x| !x.is_finite()) {
            return Err(perr("non-finite value".into()));
        }
        let is_tum = match v.len() {
            12 => false,
            8 => true,
            n => {
                return Err(perr(format!(
                    "expected 12 (KITTI) or 8 (TUM) numbers, found {n}"
                )))
            }
        };
        if *tum.get_or_insert(is_tum) != is_tum {
            return Err(perr("mixes KITTI and TUM lines".into()));
        }
        if is_tum {
            stamps.push(v[0]);
            let r = crate::geometry::pose::rotation_from_wxyz([v[7], v[4], v[5], v[6]]);
            poses.push(Pose(iso_from_rt(&r, &Vector3::new(v[1], v[2], v[3]))));
        } else {
            let r = Matrix3::new(v[0], v[1], v[2], v[4], v[5], v[6], v[8], v[9], v[10]);
            // Ground-truth files carry rounding; re-orthonormalise rather than reject.
            let svd = r.svd(true, true);
            let (Some(u), Some(vt)) = (svd.u, svd.v_t) else {
                return Err(perr("rotation is degenerate".into()));
            };
            let mut rr = u * vt;
            if rr.determinant() < 0.0 {
                return Err(perr("rotation is a reflection".into()));
            }
            if (rr - r).amax() > 1e-3 {
                return Err(perr("rotation part is not orthonormal".into()));
            }
            rr = u * vt;
            poses.push(Pose(iso_from_rt(&rr, &Vector3::new(v[3], v[7], v[11]))));
        }
    }
    Ok((
        poses,
        if tum == Some(true) {
            Some(stamps)
        } else {
            None
        },
    ))
}

/// Opens a text file for line-by-line writing: appended to (resume) or truncated; a symbolic
/// link is never followed (see [`crate::io::output::open_output`]).
pub fn open_line_file(path: &Path, append: bool) -> Result<std::io::BufWriter<std::fs::File>> {
    crate::io::output::open_output(path, append)
}

/// Appends poses to a file as they come, flushing each line (for interrupted runs).
pub struct TrajectoryWriter {
    file: std::io::BufWriter<std::fs::File>,
    path: std::path::PathBuf,
    format: TrajectoryFormat,
}

impl TrajectoryWriter {
    /// Opens `path` for writing (appending to it with `append`).
    pub fn create(path: &Path, format: TrajectoryFormat, append: bool) -> Result<Self> {
        Ok(Self {
            file: open_line_file(path, append)?,
            path: path.to_path_buf(),
            format,
        })
    }
    /// Creates `path`, which must not exist yet (`O_EXCL`, no symbolic link followed).
    pub fn create_new(path: &Path, format: TrajectoryFormat) -> Result<Self> {
        Ok(Self {
            file: crate::io::output::create_new(path)?,
            path: path.to_path_buf(),
            format,
        })
    }
    /// Writes one pose (the timestamp is used by TUM only) and flushes.
    pub fn write(&mut self, pose: &Pose, timestamp: f64) -> Result<()> {
        writeln!(self.file, "{}", format_pose(pose, self.format, timestamp))
            .map_err(|e| Error::io(&self.path, e))?;
        self.file.flush().map_err(|e| Error::io(&self.path, e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::pose::from_euler_xyz_deg;

    #[test]
    fn roundtrip_both_formats() {
        let poses: Vec<Pose> = (0..5)
            .map(|i| {
                Pose(iso_from_rt(
                    &from_euler_xyz_deg(i as f64, -2.0 * i as f64, 0.5),
                    &Vector3::new(i as f64, 0.1, -3.0),
                ))
            })
            .collect();
        let dir = std::env::temp_dir().join(format!("stereovo-traj-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for fmt in [TrajectoryFormat::Kitti, TrajectoryFormat::Tum] {
            let p = dir.join(format!("{fmt:?}.txt"));
            save_trajectory(&p, &poses, fmt, None).unwrap();
            let (back, ts) = load_trajectory(&p).unwrap();
            assert_eq!(back.len(), 5);
            assert_eq!(ts.is_some(), fmt == TrajectoryFormat::Tum);
            for (a, b) in poses.iter().zip(&back) {
                assert!((a.matrix() - b.matrix()).amax() < 1e-8);
            }
        }
    }
}
