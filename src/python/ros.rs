//! `stereovo_rs._stereovo_rs._ros`: what the ROS 2 node (`stereovo_rs.ros2`) needs from the
//! core, on the messages' CDR bytes (`raw=True` subscriptions): image decoding by the bag
//! reader's decoders (with the GIL released), the rig of two `CameraInfo`s and the
//! left/right stamp pairer (`io::recording::live`).

use std::sync::Mutex;

use super::*;
use crate::io::recording::live;

/// `(stamp ns, image)` of a `sensor_msgs/Image` (or, with `compressed`, a
/// `sensor_msgs/CompressedImage`) in CDR bytes; the image as 2-D uint8 (grey).
#[pyfunction]
pub(super) fn decode_image<'py>(
    py: Python<'py>,
    data: &[u8],
    compressed: bool,
) -> PyResult<(i64, Bound<'py, PyArray2<u8>>)> {
    let (t, img) = py.detach(|| live::decode_image(data, compressed)).py()?;
    Ok((t, gray_to_np(py, &img)?))
}

/// The header stamp (ns) of a message in CDR bytes that starts with a `std_msgs/Header`.
#[pyfunction]
pub(super) fn header_stamp(data: &[u8]) -> PyResult<i64> {
    live::header_stamp(data).py()
}

/// `(width, height)` of a `sensor_msgs/CameraInfo` in CDR bytes.
#[pyfunction]
pub(super) fn camera_info_size(data: &[u8]) -> PyResult<(usize, usize)> {
    live::camera_info_size(data).py()
}

/// The rig of a left and a right `sensor_msgs/CameraInfo` in CDR bytes (for `rectified`
/// images from the P matrices alone), as the bag reader makes it.
#[pyfunction]
#[pyo3(signature = (left, right, rectified = false))]
pub(super) fn rig_from_camera_info(
    left: &[u8],
    right: &[u8],
    rectified: bool,
) -> PyResult<PyStereoRig> {
    Ok(PyStereoRig {
        inner: live::rig_from_camera_info(left, right, rectified).py()?,
    })
}

/// Pairs left and right messages by header stamp as they arrive (see
/// `io::recording::live::StampPairer`). `push(side, stamp_ns, id)` with side "left" or
/// "right" returns `(pair, dropped, out_of_order)`: `pair` is `(left stamp, left id, right
/// id)` or None, `dropped` the ids that will never pair.
#[pyclass(name = "StampPairer", module = "stereovo_rs", frozen)]
pub(super) struct PyStampPairer {
    inner: Mutex<live::StampPairer>,
}

type PushResult = (Option<(i64, u64, u64)>, Vec<u64>, bool);

#[pymethods]
impl PyStampPairer {
    #[new]
    #[pyo3(signature = (tolerance_s = None, capacity = 4))]
    fn new(tolerance_s: Option<f64>, capacity: usize) -> PyResult<Self> {
        let tol = match tolerance_s {
            Some(s) if s.is_finite() && s >= 0.0 => Some((s * 1e9).round() as i64),
            Some(s) => {
                return Err(PyValueError::new_err(format!(
                    "max_stamp_diff must be a finite number of seconds >= 0, got {s}"
                )))
            }
            None => None,
        };
        Ok(Self {
            inner: Mutex::new(live::StampPairer::new(tol, capacity)),
        })
    }

    fn push(&self, side: &str, stamp_ns: i64, id: u64) -> PyResult<PushResult> {
        let side = match side {
            "left" => live::Side::Left,
            "right" => live::Side::Right,
            s => {
                return Err(PyValueError::new_err(format!(
                    "side must be \"left\" or \"right\", got {s:?}"
                )))
            }
        };
        let mut p = self.lock()?;
        let ev = p.push(side, stamp_ns, id);
        Ok((ev.pair, ev.dropped, ev.out_of_order))
    }

    /// The tolerance now in force (s).
    #[getter]
    fn tolerance_s(&self) -> PyResult<f64> {
        Ok(self.lock()?.tolerance() as f64 * 1e-9)
    }

    /// Forgets every waiting message; returns their ids.
    fn clear(&self) -> PyResult<Vec<u64>> {
        Ok(self.lock()?.clear())
    }
}

impl PyStampPairer {
    fn lock(&self) -> PyResult<std::sync::MutexGuard<'_, live::StampPairer>> {
        self.inner
            .lock()
            .map_err(|_| pyo3::exceptions::PyRuntimeError::new_err("pairer poisoned"))
    }
}
