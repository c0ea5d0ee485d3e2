//! `open_recording(path)`: a recording (an EuRoC/TUM-VI ASL folder) with its rig, times and
//! stereo pairs, read one pair at a time.

use super::*;

/// A recording opened from one path: `rig`, `times` (s), and its stereo pairs by index
/// (`rec[i]` is `(left, right, time)`, the images as 2-D uint8 arrays; iterate with `for`).
/// `(left, right, time)` of one pair.
type RecordedItem<'py> = (Bound<'py, PyArray2<u8>>, Bound<'py, PyArray2<u8>>, f64);

#[pyclass(name = "Recording", module = "stereovo_rs", frozen)]
pub(super) struct PyRecording {
    pub(super) inner: crate::recording::Recording,
}

#[pymethods]
impl PyRecording {
    /// What the source was recognised as ("asl", "kitti" or "kitti_raw").
    #[getter]
    fn kind(&self) -> &'static str {
        self.inner.kind
    }
    /// The calibration that came with the recording.
    #[getter]
    fn rig(&self) -> PyStereoRig {
        PyStereoRig {
            inner: self.inner.rig,
        }
    }
    /// Time of each pair's left image (s).
    #[getter]
    fn times<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        let t: Vec<f64> = self.inner.pairs.iter().map(|p| p.time).collect();
        t.into_pyarray(py)
    }
    /// Frames without a partner in the other camera (left out), as "camN: stamp_ns".
    #[getter]
    fn unpaired(&self) -> Vec<String> {
        self.inner.unpaired.clone()
    }
    fn __len__(&self) -> usize {
        self.inner.pairs.len()
    }
    fn __getitem__<'py>(&self, py: Python<'py>, key: isize) -> PyResult<RecordedItem<'py>> {
        let i = key;
        let n = self.inner.pairs.len() as isize;
        let k = if i < 0 { i + n } else { i };
        if k < 0 || k >= n {
            return Err(pyo3::exceptions::PyIndexError::new_err(format!(
                "pair {i} of a recording of {n}"
            )));
        }
        let p = &self.inner.pairs[k as usize];
        let (l, r) = py
            .detach(|| {
                crate::image::load_gray(&p.left)
                    .and_then(|l| crate::image::load_gray(&p.right).map(|r| (l, r)))
            })
            .py()?;
        Ok((gray_to_np(py, &l)?, gray_to_np(py, &r)?, p.time))
    }
    fn __repr__(&self) -> String {
        format!(
            "Recording(kind={:?}, pairs={}, unpaired={})",
            self.inner.kind,
            self.inner.pairs.len(),
            self.inner.unpaired.len()
        )
    }
}

/// Opens the recording at `path`: an EuRoC/TUM-VI ASL folder (`mav0/` or its parent), a KITTI
/// odometry sequence folder (`calib.txt`, `image_0/` + `image_1/`, optional `times.txt`), or a
/// KITTI raw `_sync` drive (calibrated by `../calib_cam_to_cam.txt`).
#[pyfunction]
pub(super) fn open_recording(py: Python<'_>, path: std::path::PathBuf) -> PyResult<PyRecording> {
    let inner = py.detach(|| crate::recording::open_recording(&path)).py()?;
    Ok(PyRecording { inner })
}
