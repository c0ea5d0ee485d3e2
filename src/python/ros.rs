//! `stereovo_rs._stereovo_rs._ros`: what the ROS 2 node (`stereovo_rs.ros2`) needs from the
//! core, on the messages' CDR bytes (`raw=True` subscriptions): image decoding by the bag
//! reader's decoders (with the GIL released), the rig of two `CameraInfo`s and the
//! left/right stamp pairer (`io::recording::live`).

use std::sync::Mutex;

use super::*;
use crate::io::odom;
use crate::io::recording::live;

/// `(stamp ns, image)` of a `sensor_msgs/Image` (or, with `compressed`, a
/// `sensor_msgs/CompressedImage`) in CDR bytes; the image as 2-D uint8 (grey).
#[pyfunction]
pub(super) fn decode_image<'py>(
    py: Python<'py>,
    data: &[u8],
    compressed: bool,
) -> PyResult<(i64, Bound<'py, PyArray2<u8>>)> {
    // A raw image is one copy (tens of µs): it keeps the GIL, since giving it up would make
    // the caller wait for it to come back, on a node often longer than the copy. A JPEG or
    // PNG takes milliseconds to decode, and decodes without it.
    let (t, img) = if compressed {
        py.detach(|| live::decode_image(data, compressed))
    } else {
        live::decode_image(data, compressed)
    }
    .py()?;
    Ok((t, gray_into_np(py, img)?))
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

type TwistTuple<'py> = ([f64; 3], [f64; 3], Bound<'py, PyArray1<f64>>);
type OdomTuple<'py> = (
    [f64; 3],
    [f64; 4],
    Bound<'py, PyArray1<f64>>,
    Option<TwistTuple<'py>>,
);

/// The numbers of the node's `nav_msgs/Odometry` (`io::odom`) for a sensor mounted at
/// `base_to_sensor` (4x4 `T_base_sensor`).
#[pyclass(name = "OdomFrame", module = "stereovo_rs", frozen)]
pub(super) struct PyOdomFrame {
    inner: odom::BaseFrame,
}

type StepArg<'a> = (PyReadonlyArray2<'a, f64>, PyReadonlyArray2<'a, f64>, f64);

impl PyOdomFrame {
    fn odometry(
        &self,
        t_sensor: &PyReadonlyArray2<'_, f64>,
        cov: &PyReadonlyArray2<'_, f64>,
        step: Option<&StepArg<'_>>,
    ) -> PyResult<odom::OdomFields> {
        let t = pose_arg(t_sensor, "t_sensor")?;
        let c = fixed_mat::<6, 6>(cov, "cov")?;
        let step = match step {
            Some((m, sc, dt)) => Some((
                pose_arg(m, "step motion")?,
                fixed_mat::<6, 6>(sc, "step covariance")?,
                *dt,
            )),
            None => None,
        };
        Ok(self.inner.odometry(
            &t,
            &c,
            step.as_ref().map(|(m, sc, dt)| odom::Step {
                motion: m,
                covariance: sc,
                dt: *dt,
            }),
        ))
    }
}

#[pymethods]
impl PyOdomFrame {
    #[new]
    fn new(base_to_sensor: PyReadonlyArray2<'_, f64>) -> PyResult<Self> {
        Ok(Self {
            inner: odom::BaseFrame::new(pose_arg(&base_to_sensor, "base_to_sensor")?),
        })
    }

    /// `(position, orientation xyzw, pose covariance (36,), twist)` of the base for the
    /// sensor pose `t_sensor` with covariance `cov`; `twist` is `(linear, angular,
    /// covariance (36,))` of `step = (T_ref_cur, its covariance, dt s)` when dt > 0, else None.
    #[pyo3(signature = (t_sensor, cov, step = None))]
    fn fields<'py>(
        &self,
        py: Python<'py>,
        t_sensor: PyReadonlyArray2<'_, f64>,
        cov: PyReadonlyArray2<'_, f64>,
        step: Option<StepArg<'_>>,
    ) -> PyResult<OdomTuple<'py>> {
        let f = self.odometry(&t_sensor, &cov, step.as_ref())?;
        let twist = f.twist.map(|tw| {
            (
                tw.linear,
                tw.angular,
                tw.covariance.to_vec().into_pyarray(py),
            )
        });
        Ok((
            f.position,
            f.orientation_xyzw,
            f.pose_covariance.to_vec().into_pyarray(py),
            twist,
        ))
    }

    /// `(message, position, orientation xyzw)`: the `nav_msgs/Odometry` of [`fields`] as CDR
    /// bytes (publishable as they are), with stamp `stamp_ns`, `frame_id` and
    /// `child_frame_id`, and the base's pose it holds.
    #[pyo3(signature = (stamp_ns, frame_id, child_frame_id, t_sensor, cov, step = None))]
    #[allow(clippy::too_many_arguments)]
    fn message<'py>(
        &self,
        py: Python<'py>,
        stamp_ns: i64,
        frame_id: &str,
        child_frame_id: &str,
        t_sensor: PyReadonlyArray2<'_, f64>,
        cov: PyReadonlyArray2<'_, f64>,
        step: Option<StepArg<'_>>,
    ) -> PyResult<(Bound<'py, pyo3::types::PyBytes>, [f64; 3], [f64; 4])> {
        let f = self.odometry(&t_sensor, &cov, step.as_ref())?;
        let bytes = odom::odometry_cdr(stamp_ns, frame_id, child_frame_id, &f);
        Ok((
            pyo3::types::PyBytes::new(py, &bytes),
            f.position,
            f.orientation_xyzw,
        ))
    }

    /// The chain state `(independent (6, 6), systematic (6, 7))` of a frame not measured with
    /// a covariance, after one with state `(independent, systematic)`: the independent part
    /// plus, in each component, the variance of ten times the step `rel` (4x4 `T_prev_cur`,
    /// or None), at least (1e-2)²; the systematic sum carried over (moved by `rel`).
    #[pyo3(signature = (independent, systematic, rel = None))]
    fn unmeasured<'py>(
        &self,
        py: Python<'py>,
        independent: PyReadonlyArray2<'_, f64>,
        systematic: PyReadonlyArray2<'_, f64>,
        rel: Option<PyReadonlyArray2<'_, f64>>,
    ) -> PyResult<ChainPair<'py>> {
        let rel = rel.map(|r| pose_arg(&r, "rel")).transpose()?;
        let c = chain_state(&independent, &systematic)?.unmeasured(rel.as_ref());
        Ok((np_fixed(py, &c.independent), np_fixed(py, &c.systematic)))
    }

    /// The chain state `(independent (6, 6), systematic (6, 7))` of a frame measured against
    /// a reference (`rel` = 4x4 `T_ref_cur`) whose state is `(independent_ref,
    /// systematic_ref)`: `Ad(rel⁻¹) S Ad(rel⁻¹)ᵀ + cov_meas` and `Ad(rel⁻¹) G + factor_meas`
    /// (the measurement's `systematic_factor`, None: zero). Its pose covariance is S + G Gᵀ.
    #[pyo3(signature = (rel, independent_ref, systematic_ref, cov_meas, factor_meas = None))]
    fn chain<'py>(
        &self,
        py: Python<'py>,
        rel: PyReadonlyArray2<'_, f64>,
        independent_ref: PyReadonlyArray2<'_, f64>,
        systematic_ref: PyReadonlyArray2<'_, f64>,
        cov_meas: PyReadonlyArray2<'_, f64>,
        factor_meas: Option<PyReadonlyArray2<'_, f64>>,
    ) -> PyResult<ChainPair<'py>> {
        let f = factor_meas
            .map(|f| fixed_mat::<6, 7>(&f, "factor_meas"))
            .transpose()?;
        let c = chain_state(&independent_ref, &systematic_ref)?.chain(
            &pose_arg(&rel, "rel")?,
            &fixed_mat::<6, 6>(&cov_meas, "cov_meas")?,
            f.as_ref(),
        );
        Ok((np_fixed(py, &c.independent), np_fixed(py, &c.systematic)))
    }
}

/// A chain state as the two arrays Python holds.
type ChainPair<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>);

fn chain_state(
    independent: &PyReadonlyArray2<'_, f64>,
    systematic: &PyReadonlyArray2<'_, f64>,
) -> PyResult<odom::ChainedCovariance> {
    Ok(odom::ChainedCovariance {
        independent: fixed_mat::<6, 6>(independent, "independent")?,
        systematic: fixed_mat::<6, 7>(systematic, "systematic")?,
    })
}
