//! `open_recording(path, ...)`: a recording (an ASL or KITTI folder, a ROS bag or an MCAP file)
//! with its rig, times and stereo pairs, read in order by iterating or one pair by index.

use std::sync::Mutex;

use super::*;

/// `(left, right, time)` of one pair.
type RecordedItem<'py> = (Bound<'py, PyArray2<u8>>, Bound<'py, PyArray2<u8>>, f64);

/// A recording opened from one path: `rig`, `times` (s), and its stereo pairs by index
/// (`rec[i]` is `(left, right, time)`, the images as 2-D uint8 arrays; iterate with `for`).
#[pyclass(name = "Recording", module = "stereovo_rs", frozen)]
pub(super) struct PyRecording {
    pub(super) inner: crate::io::recording::Recording,
}

/// Iterates a recording's pairs in order (a bag is decoded on a second thread).
#[pyclass(name = "RecordingIterator", module = "stereovo_rs", frozen)]
pub(super) struct PyRecordingIter {
    reader: Mutex<crate::io::recording::PairReader>,
    times: Vec<f64>,
    next: Mutex<usize>,
}

#[pymethods]
impl PyRecordingIter {
    fn __iter__(slf: PyRef<'_, Self>) -> PyRef<'_, Self> {
        slf
    }
    fn __next__<'py>(&self, py: Python<'py>) -> PyResult<Option<RecordedItem<'py>>> {
        let got = py.detach(|| {
            let mut r = self
                .reader
                .lock()
                .map_err(|_| "reader poisoned".to_string())?;
            Ok::<_, String>(r.next())
        });
        let item = got.map_err(pyo3::exceptions::PyRuntimeError::new_err)?;
        let Some(item) = item else { return Ok(None) };
        let (l, r) = item.py()?;
        let mut k = self
            .next
            .lock()
            .map_err(|_| pyo3::exceptions::PyRuntimeError::new_err("iterator poisoned"))?;
        let t = self.times.get(*k).copied().unwrap_or(f64::NAN);
        *k += 1;
        Ok(Some((gray_into_np(py, l)?, gray_into_np(py, r)?, t)))
    }
}

#[pymethods]
impl PyRecording {
    /// What the source was recognised as: "asl", "kitti", "kitti_raw", "rosbag1",
    /// "rosbag2_sqlite3", "rosbag2_mcap" or "mcap".
    #[getter]
    fn kind(&self) -> &'static str {
        self.inner.kind
    }
    /// The calibration that came with the recording (or the one given as `calib`).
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
    /// Frames without a partner in the other camera (left out), as "camera: stamp_ns".
    #[getter]
    fn unpaired(&self) -> Vec<String> {
        self.inner.unpaired.clone()
    }
    fn __len__(&self) -> usize {
        self.inner.pairs.len()
    }
    fn __iter__(&self) -> PyRecordingIter {
        PyRecordingIter {
            reader: Mutex::new(self.inner.read_pairs(0)),
            times: self.inner.pairs.iter().map(|p| p.time).collect(),
            next: Mutex::new(0),
        }
    }
    fn __getitem__<'py>(&self, py: Python<'py>, key: isize) -> PyResult<RecordedItem<'py>> {
        let n = self.inner.pairs.len() as isize;
        let k = if key < 0 { key + n } else { key };
        if k < 0 || k >= n {
            return Err(pyo3::exceptions::PyIndexError::new_err(format!(
                "pair {key} of a recording of {n}"
            )));
        }
        let k = k as usize;
        let (l, r) = py.detach(|| self.inner.read_pair(k)).py()?;
        Ok((
            gray_into_np(py, l)?,
            gray_into_np(py, r)?,
            self.inner.pairs[k].time,
        ))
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
/// odometry sequence folder (`calib.txt`, `image_0/` + `image_1/`, optional `times.txt`), a
/// KITTI raw `_sync` or `_extract` drive (calibrated by `../calib_cam_to_cam.txt`), a ROS 1
/// `.bag`, a ROS 2 bag folder (`metadata.yaml`, sqlite3 or MCAP) or a `.mcap` file. For bags:
/// `left_topic` / `right_topic` (default: the one pair of left/right image topics),
/// `max_stamp_diff` (s, default half the median frame period); `calib` replaces the
/// recording's calibration (a bag's `CameraInfo`).
#[pyfunction]
#[pyo3(signature = (path, *, left_topic=None, right_topic=None, max_stamp_diff=None, calib=None))]
pub(super) fn open_recording(
    py: Python<'_>,
    path: std::path::PathBuf,
    left_topic: Option<String>,
    right_topic: Option<String>,
    max_stamp_diff: Option<f64>,
    calib: Option<std::path::PathBuf>,
) -> PyResult<PyRecording> {
    let opts = crate::io::recording::RecordingOptions {
        left_topic,
        right_topic,
        max_stamp_diff,
        calib: calib.map(crate::io::recording::CalibOverride::new),
    };
    let inner = py
        .detach(|| crate::io::recording::open_recording_with(&path, &opts))
        .py()?;
    Ok(PyRecording { inner })
}
