//! Trajectory evaluation, and reading images and trajectory files.

use super::*;

/// Trajectory metrics (KITTI devkit, drift, RPE, ATE).
#[pyclass(name = "Evaluation", module = "stereovo_rs", frozen)]
pub(super) struct PyEvaluation {
    pub(super) inner: crate::io::eval::Evaluation,
}

#[pymethods]
impl PyEvaluation {
    #[getter]
    fn frames(&self) -> usize {
        self.inner.frames
    }
    #[getter]
    fn path_length(&self) -> f64 {
        self.inner.path_length
    }
    #[getter]
    fn final_drift_percent(&self) -> f64 {
        self.inner.final_drift_percent
    }
    #[getter]
    fn final_rotation_error_deg(&self) -> f64 {
        self.inner.final_rotation_error_deg
    }
    #[getter]
    fn mean_rpe_rotation_deg(&self) -> f64 {
        self.inner.mean_rpe_rotation_deg
    }
    #[getter]
    fn mean_rpe_translation(&self) -> f64 {
        self.inner.mean_rpe_translation
    }
    #[getter]
    fn max_rpe_rotation_deg(&self) -> f64 {
        self.inner.max_rpe_rotation_deg
    }
    #[getter]
    fn ate_rmse(&self) -> f64 {
        self.inner.ate_rmse
    }
    #[getter]
    fn kitti_translation_percent(&self) -> Option<f64> {
        self.inner.kitti_translation_percent
    }
    #[getter]
    fn kitti_rotation_deg_per_m(&self) -> Option<f64> {
        self.inner.kitti_rotation_deg_per_m
    }
    /// (N-1,) per-frame relative translation error; entry 0 is frame 0 -> 1.
    #[getter]
    fn rpe_translation<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        let v: Vec<f64> = self.inner.rpe.iter().map(|r| r.0).collect();
        v.into_pyarray(py)
    }
    /// (N-1,) per-frame relative rotation error (deg); entry 0 is frame 0 -> 1.
    #[getter]
    fn rpe_rotation_deg<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        let v: Vec<f64> = self.inner.rpe.iter().map(|r| r.1).collect();
        v.into_pyarray(py)
    }
    fn __repr__(&self) -> String {
        let e = &self.inner;
        format!(
            "Evaluation(frames={}, path_length={:.3}, final_drift_percent={:.4}, final_rotation_error_deg={:.4}, mean_rpe_rotation_deg={:.5}, ate_rmse={:.5})",
            e.frames, e.path_length, e.final_drift_percent, e.final_rotation_error_deg, e.mean_rpe_rotation_deg, e.ate_rmse
        )
    }
    fn __str__(&self) -> String {
        self.inner.to_string()
    }
}

/// Evaluates (N, 4, 4) estimated poses against (N, 4, 4) ground truth; with `start`/`end`,
/// only frames start..=end, both trajectories re-based on frame `start`.
#[pyfunction]
#[pyo3(signature = (gt, est, start = 0, end = None))]
pub(super) fn evaluate(
    gt: &Bound<'_, PyAny>,
    est: &Bound<'_, PyAny>,
    start: usize,
    end: Option<usize>,
) -> PyResult<PyEvaluation> {
    let g = poses_arg(gt, "gt")?;
    let e = poses_arg(est, "est")?;
    let inner = match (start, end) {
        (0, None) => crate::io::eval::evaluate(&g, &e),
        (s, end) => {
            crate::io::eval::evaluate_range(&g, &e, s, end.unwrap_or(g.len().saturating_sub(1)))
        }
    };
    Ok(PyEvaluation { inner: inner.py()? })
}

/// Reads a PNG, PGM, JPEG or TIFF image file as a 2-D uint8 array (colour converted to grey,
/// 16 bits scaled to 8).
#[pyfunction]
pub(super) fn load_image<'py>(
    py: Python<'py>,
    path: std::path::PathBuf,
) -> PyResult<Bound<'py, PyArray2<u8>>> {
    let img = py.detach(|| crate::base::image::load_gray(&path)).py()?;
    gray_into_np(py, img)
}

/// Reads a KITTI or TUM trajectory file as (N, 4, 4) poses.
#[pyfunction]
pub(super) fn load_trajectory<'py>(
    py: Python<'py>,
    path: std::path::PathBuf,
) -> PyResult<Bound<'py, PyArray3<f64>>> {
    let (p, _) = crate::io::trajectory::load_trajectory(&path).py()?;
    Ok(np_poses(py, &p))
}

/// (N, 4, 4) poses and, when the file has them, their times.
type PosesTimes<'py> = (Bound<'py, PyArray3<f64>>, Option<Bound<'py, PyArray1<f64>>>);

/// Reads a ground-truth file as `stereovo eval` does: (N, 4, 4) poses and their times (s), or
/// None for a KITTI file. EuRoC's `state_groundtruth_estimate0/data.csv` gives cam0's poses
/// through `mav0/cam0/sensor.yaml`'s `T_BS`; a TUM file its own times.
#[pyfunction]
pub(super) fn load_ground_truth<'py>(
    py: Python<'py>,
    path: std::path::PathBuf,
) -> PyResult<PosesTimes<'py>> {
    let (p, t) = py
        .detach(|| crate::io::recording::load_groundtruth(&path))
        .py()?;
    Ok((np_poses(py, &p), t.map(|t| t.into_pyarray(py))))
}

/// Writes (N, 4, 4) poses as a KITTI (12 numbers a line) or TUM (`t tx ty tz qx qy qz qw`)
/// trajectory file; TUM timestamps (s) default to the frame index.
#[pyfunction]
#[pyo3(signature = (path, poses, format = "kitti", timestamps = None))]
pub(super) fn save_trajectory(
    path: std::path::PathBuf,
    poses: &Bound<'_, PyAny>,
    format: &str,
    timestamps: Option<Vec<f64>>,
) -> PyResult<()> {
    let poses = poses_arg(poses, "poses")?;
    let f = format.parse().py()?;
    crate::io::trajectory::save_trajectory(&path, &poses, f, timestamps.as_deref()).py()
}
