//! `estimate_pose`, `StereoOdometry` and their results (`PoseEstimate`, `SelfCheck`,
//! `CalibrationHealth`); `quest`. The work runs with the GIL released.

use super::*;

/// Motion of the left camera between two stereo frames: P_cur = R @ P_ref + t.
#[pyclass(name = "PoseEstimate", module = "stereovo_rs", frozen)]
pub(super) struct PyPoseEstimate {
    pub(super) inner: PoseEstimate,
}

#[pymethods]
impl PyPoseEstimate {
    /// 3x3 R with P_cur = R @ P_ref + t (physical left camera axes).
    #[getter]
    fn rotation<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let r = self.inner.motion.rotation();
        Array2::from_shape_fn((3, 3), |(i, j)| r[(i, j)]).into_pyarray(py)
    }
    #[getter]
    fn translation<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        self.inner
            .motion
            .translation()
            .iter()
            .copied()
            .collect::<Vec<_>>()
            .into_pyarray(py)
    }
    /// 4x4 pose of the current left camera in the reference left camera (inverse of the motion).
    #[getter]
    fn pose<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        np_mat(py, &self.inner.pose().matrix())
    }
    /// 4x4 motion [R t; 0 1] (maps reference-camera points into the current camera).
    #[getter]
    fn motion<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        np_mat(py, &self.inner.motion.0.to_homogeneous())
    }
    /// (w, x, y, z) of `rotation`.
    #[getter]
    fn quaternion(&self) -> (f64, f64, f64, f64) {
        let q = quaternion_wxyz(&self.inner.motion.rotation());
        (q[0], q[1], q[2], q[3])
    }
    /// (Θ, φ, ψ) in degrees about X, Y, Z with R = Rz(ψ) Ry(φ) Rx(Θ).
    #[getter]
    fn euler_deg(&self) -> (f64, f64, f64) {
        let e = euler_xyz_deg(&self.inner.motion.rotation());
        (e[0], e[1], e[2])
    }
    #[getter]
    fn ok(&self) -> bool {
        self.inner.ok()
    }
    /// "ok", "few_matches", "degenerate" or "lost".
    #[getter]
    fn status(&self) -> &'static str {
        self.inner.status.as_str()
    }
    #[getter]
    fn reason(&self) -> String {
        self.inner.reason.clone()
    }
    /// The kind of failure (`few_features`, `few_matches`, `few_inliers`, `no_hypothesis`,
    /// `rejected_by_check`, ...), `None` when `ok`.
    #[getter]
    fn failure(&self) -> Option<&'static str> {
        self.inner.failure.as_ref().map(|f| f.kind())
    }
    #[getter]
    fn num_features(&self) -> usize {
        self.inner.num_features
    }
    #[getter]
    fn num_matches(&self) -> usize {
        self.inner.num_matches
    }
    #[getter]
    fn num_inliers(&self) -> usize {
        self.inner.num_inliers
    }
    #[getter]
    fn rms_error(&self) -> f64 {
        self.inner.rms_error
    }
    /// (N, 3) inlier 3-D points in the current left camera frame.
    #[getter]
    fn points<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let p = &self.inner.points;
        Array2::from_shape_fn((p.len(), 3), |(i, j)| p[i][j]).into_pyarray(py)
    }
    /// Disparity offset (px) estimated with `motion.estimate_disparity_offset`, else 0.
    #[getter]
    fn disparity_offset(&self) -> f64 {
        self.inner.disparity_offset
    }
    /// (6, 6) covariance of ξ = (tx, ty, tz, rx, ry, rz), T_true = pose · exp(ξ), of the
    /// measurement against `reference_frame`; None when not ok or without the bundle adjustment.
    #[getter]
    fn covariance<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray2<f64>>> {
        self.inner
            .covariance
            .map(|c| Array2::from_shape_fn((6, 6), |(i, j)| c[(i, j)]).into_pyarray(py))
    }
    /// (6, 7) response of the motion to errors that are the same in every frame, at their
    /// spreads (columns: principal point in u, in v, baseline, rotation size, rotation drift
    /// about x, y, z; `motion.principal_point_sigma`, `baseline_sigma`, `rotation_sigma`,
    /// `rotation_drift_sigma`), in the perturbation of `covariance`, which leaves them out. A
    /// chain of motions sums these (moved by the adjoint) and adds G Gᵀ of the sum G. None
    /// when `covariance` is.
    #[getter]
    fn systematic_factor<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyArray2<f64>>> {
        self.inner.systematic_factor.map(|f| np_fixed(py, &f))
    }
    /// Mean inlier image motion from the reference frame (px).
    #[getter]
    fn mean_flow(&self) -> f64 {
        self.inner.mean_flow
    }
    /// Index of the (key) frame the motion was measured against.
    #[getter]
    fn reference_frame(&self) -> usize {
        self.inner.reference_frame
    }
    /// The pair repeated the previous frame's pixel for pixel: ok, zero motion, no
    /// covariance, the tracking state untouched.
    #[getter]
    fn repeated(&self) -> bool {
        self.inner.repeated
    }
    /// What the per-frame self-check of StereoOdometry found.
    #[getter]
    fn check(&self) -> PySelfCheck {
        PySelfCheck {
            inner: self.inner.check,
        }
    }
    fn __repr__(&self) -> String {
        let t = self.inner.motion.translation();
        let e = euler_xyz_deg(&self.inner.motion.rotation());
        format!(
            "PoseEstimate(status={:?}, translation=[{:.6}, {:.6}, {:.6}], euler_deg=[{:.5}, {:.5}, {:.5}], matches={}, inliers={}, rms_error={:.3})",
            self.inner.status.as_str(), t.x, t.y, t.z, e[0], e[1], e[2], self.inner.num_matches, self.inner.num_inliers, self.inner.rms_error
        )
    }
}

/// The self-check's findings for one frame.
#[pyclass(name = "SelfCheck", module = "stereovo_rs", frozen)]
pub(super) struct PySelfCheck {
    pub(super) inner: crate::pipeline::SelfCheck,
}

#[pymethods]
impl PySelfCheck {
    /// Fewer inliers than check.min_inlier_fraction of the recent median.
    #[getter]
    fn weak_inliers(&self) -> bool {
        self.inner.weak_inliers
    }
    /// Inlier ratio below check.min_ratio_fraction of the recent median.
    #[getter]
    fn weak_ratio(&self) -> bool {
        self.inner.weak_ratio
    }
    /// The motion's change from the constant-velocity prediction exceeded the gate.
    #[getter]
    fn prediction(&self) -> bool {
        self.inner.prediction
    }
    /// The first measurement failed outright.
    #[getter]
    fn first_failed(&self) -> bool {
        self.inner.first_failed
    }
    /// The frame was measured again with the full search.
    #[getter]
    fn retried(&self) -> bool {
        self.inner.retried
    }
    /// Tracking from the re-match's motion, or from a seed, placed the frame.
    #[getter]
    fn guided(&self) -> bool {
        self.inner.guided
    }
    /// The check rejected the frame.
    #[getter]
    fn rejected(&self) -> bool {
        self.inner.rejected
    }
    /// The rejected matches agree on another motion, nearer the prediction.
    #[getter]
    fn rival(&self) -> bool {
        self.inner.rival
    }
    /// The translation rests on a few points: without the three inliers that inform it most
    /// its sigma exceeds a fortieth of the step (of the baseline, for shorter steps), or the
    /// rest put the motion far from it.
    #[getter]
    fn thin_translation(&self) -> bool {
        self.inner.thin_translation
    }
    /// Whether any check fired on the first measurement.
    #[getter]
    fn fired(&self) -> bool {
        self.inner.fired()
    }
    fn __repr__(&self) -> String {
        let c = &self.inner;
        format!(
            "SelfCheck(weak_inliers={}, weak_ratio={}, prediction={}, rival={}, thin_translation={}, first_failed={}, retried={}, guided={}, rejected={})",
            c.weak_inliers.py_repr(), c.weak_ratio.py_repr(), c.prediction.py_repr(), c.rival.py_repr(), c.thin_translation.py_repr(),
            c.first_failed.py_repr(), c.retried.py_repr(), c.guided.py_repr(), c.rejected.py_repr()
        )
    }
}

/// How well the calibration fits the images, measured on the first stereo pair.
#[pyclass(name = "CalibrationHealth", module = "stereovo_rs", frozen)]
pub(super) struct PyCalibrationHealth {
    pub(super) inner: crate::pipeline::CalibrationHealth,
}

#[pymethods]
impl PyCalibrationHealth {
    /// Median vertical offset of the stereo matches after rectification (px).
    #[getter]
    fn row_offset_px(&self) -> f64 {
        self.inner.row_offset_px
    }
    /// Largest difference of that median between image halves (px).
    #[getter]
    fn row_spread_px(&self) -> f64 {
        self.inner.row_spread_px
    }
    /// Fraction of the matches with negative disparity.
    #[getter]
    fn negative_fraction(&self) -> f64 {
        self.inner.negative_fraction
    }
    /// Matches the row offset was measured on.
    #[getter]
    fn matches(&self) -> usize {
        self.inner.matches
    }
    /// Corners sampled.
    #[getter]
    fn sampled(&self) -> usize {
        self.inner.sampled
    }
    /// Why the calibration looks wrong for these images; None when it fits.
    #[getter]
    fn warning(&self) -> Option<String> {
        self.inner.warning.clone()
    }
    /// Corners matched on their own row (before any search across rows).
    #[getter]
    fn matched_on_rows(&self) -> usize {
        self.inner.matched_on_rows
    }
    /// Rows searched either side of each corner's when the rows are off (px).
    #[getter]
    fn row_band_px(&self) -> usize {
        self.inner.row_band_px
    }
    /// The rows' offsets fitted by a turn of the right camera and a shift of its rows, or
    /// None with too few matches.
    #[getter]
    fn row_fit(&self) -> Option<PyRowFit> {
        self.inner.row_fit.map(|inner| PyRowFit { inner })
    }
    fn __repr__(&self) -> String {
        let h = &self.inner;
        format!(
            "CalibrationHealth(row_offset_px={:.3}, row_spread_px={:.3}, negative_fraction={:.3}, matches={}, sampled={}, warning={})",
            h.row_offset_px, h.row_spread_px, h.negative_fraction, h.matches, h.sampled,
            h.warning.as_ref().map_or("None".to_string(), |w| format!("{w:?}"))
        )
    }
}

/// The rows' offsets of the first pair fitted by a small turn of the right camera (pitch,
/// yaw, roll, rectified axes) and a shift of its rows (a cy error).
#[pyclass(name = "RowFit", module = "stereovo_rs", frozen)]
pub(super) struct PyRowFit {
    pub(super) inner: crate::pipeline::RowFit,
}

#[pymethods]
impl PyRowFit {
    /// The turn (pitch, yaw, roll) in degrees.
    #[getter]
    fn rotation_deg(&self) -> (f64, f64, f64) {
        let [a, b, c] = self.inner.rotation.map(f64::to_degrees);
        (a, b, c)
    }
    /// Its sigmas (deg; infinite for a part not fitted).
    #[getter]
    fn sigma_deg(&self) -> (f64, f64, f64) {
        let [a, b, c] = self.inner.sigma.map(f64::to_degrees);
        (a, b, c)
    }
    /// The shift of the right rows (rectified px; 0 when not fitted).
    #[getter]
    fn shift_px(&self) -> f64 {
        self.inner.shift_px
    }
    /// Its sigma (px; infinite when not fitted).
    #[getter]
    fn shift_sigma_px(&self) -> f64 {
        self.inner.shift_sigma_px
    }
    /// RMS of the residuals (px).
    #[getter]
    fn residual_px(&self) -> f64 {
        self.inner.residual_px
    }
    /// Matches used.
    #[getter]
    fn used(&self) -> usize {
        self.inner.used
    }
    fn __repr__(&self) -> String {
        let f = &self.inner;
        let d = f.rotation.map(f64::to_degrees);
        format!(
            "RowFit(rotation_deg=({:.5}, {:.5}, {:.5}), shift_px={:.3}, residual_px={:.3}, used={})",
            d[0], d[1], d[2], f.shift_px, f.residual_px, f.used
        )
    }
}

/// The rows' correction the first pair led to: the right camera turned and its cy moved,
/// and the run rectified with the corrected rig.
#[pyclass(name = "RowCorrection", module = "stereovo_rs", frozen)]
pub(super) struct PyRowCorrection {
    pub(super) inner: crate::pipeline::RowCorrection,
}

#[pymethods]
impl PyRowCorrection {
    /// Turn applied about the rectified right camera's x axis (deg).
    #[getter]
    fn pitch_deg(&self) -> f64 {
        self.inner.pitch_deg
    }
    /// Its sigma (deg; infinite when not fitted).
    #[getter]
    fn pitch_sigma_deg(&self) -> f64 {
        self.inner.pitch_sigma_deg
    }
    /// The turn about its vertical axis the rows' xy term reads as (deg; reported, not
    /// applied: the disparity offset corrects the convergence).
    #[getter]
    fn yaw_from_rows_deg(&self) -> f64 {
        self.inner.yaw_from_rows_deg
    }
    /// Its sigma (deg).
    #[getter]
    fn yaw_from_rows_sigma_deg(&self) -> f64 {
        self.inner.yaw_from_rows_sigma_deg
    }
    /// Turn applied about its optical axis (deg).
    #[getter]
    fn roll_deg(&self) -> f64 {
        self.inner.roll_deg
    }
    /// Its sigma (deg).
    #[getter]
    fn roll_sigma_deg(&self) -> f64 {
        self.inner.roll_sigma_deg
    }
    /// Change applied to the right camera's cy (its px).
    #[getter]
    fn cy_px(&self) -> f64 {
        self.inner.cy_px
    }
    /// Its sigma (px; infinite when not fitted).
    #[getter]
    fn cy_sigma_px(&self) -> f64 {
        self.inner.cy_sigma_px
    }
    /// Whether the corrected rig was taken as an exactly rectified pair.
    #[getter]
    fn rectified(&self) -> bool {
        self.inner.rectified
    }
    /// Largest row offset before the correction (px).
    #[getter]
    fn rows_before_px(&self) -> f64 {
        self.inner.rows_before_px
    }
    /// Median row offset after it (px).
    #[getter]
    fn rows_after_px(&self) -> f64 {
        self.inner.rows_after_px
    }
    /// Matches the fit used.
    #[getter]
    fn matches(&self) -> usize {
        self.inner.matches
    }
    /// One line: the parts applied and the rows before and after.
    fn summary(&self) -> String {
        self.inner.summary()
    }
    fn __repr__(&self) -> String {
        let c = &self.inner;
        format!(
            "RowCorrection(pitch_deg={:.5}, roll_deg={:.5}, cy_px={:.3}, rectified={}, rows_before_px={:.3}, rows_after_px={:.3})",
            c.pitch_deg, c.roll_deg, c.cy_px, c.rectified.py_repr(), c.rows_before_px,
            c.rows_after_px
        )
    }
}

/// What the self-calibration knows of the disparity offset (see `StereoOdometry`).
#[pyclass(name = "CalibrationEstimate", module = "stereovo_rs", frozen)]
pub(super) struct PyCalibrationEstimate {
    pub(super) inner: crate::pipeline::CalibrationEstimate,
}

#[pymethods]
impl PyCalibrationEstimate {
    /// Estimated disparity offset δ (px, rectified): observed disparities are the true ones
    /// plus δ + κ·x_r² (x_r the right column's normalised x).
    #[getter]
    fn disparity_offset_px(&self) -> f64 {
        self.inner.disparity_offset_px
    }
    /// Its standard deviation (px).
    #[getter]
    fn disparity_offset_sigma_px(&self) -> f64 {
        self.inner.disparity_offset_sigma_px
    }
    /// Estimated growth κ of the offset towards the image's sides (px).
    #[getter]
    fn disparity_curvature_px(&self) -> f64 {
        self.inner.disparity_curvature_px
    }
    /// Its standard deviation (px).
    #[getter]
    fn disparity_curvature_sigma_px(&self) -> f64 {
        self.inner.disparity_curvature_sigma_px
    }
    /// κ as the right camera's convergence (deg, its turn about its vertical axis): the
    /// calibration's is this much too small.
    #[getter]
    fn convergence_deg(&self) -> f64 {
        self.inner.convergence_deg
    }
    /// Its standard deviation (deg).
    #[getter]
    fn convergence_sigma_deg(&self) -> f64 {
        self.inner.convergence_sigma_deg
    }
    /// The rest of the offset, δ - κ, as the right camera's cx: told this much too large
    /// (rectified px).
    #[getter]
    fn cx_error_px(&self) -> f64 {
        self.inner.cx_error_px
    }
    /// Its standard deviation (px).
    #[getter]
    fn cx_error_sigma_px(&self) -> f64 {
        self.inner.cx_error_sigma_px
    }
    /// The offset the pipeline works with now (px); 0 until the first correction.
    #[getter]
    fn applied_px(&self) -> f64 {
        self.inner.applied_px
    }
    /// The growth of it the pipeline works with now (px); 0 until the first correction and
    /// while the convergence is not confirmed (the offset then applied as a constant).
    #[getter]
    fn applied_curvature_px(&self) -> f64 {
        self.inner.applied_curvature_px
    }
    /// The convergence the first pair's rows read (deg; their x·y term), or None.
    #[getter]
    fn convergence_from_rows_deg(&self) -> Option<f64> {
        self.inner.convergence_from_rows_deg
    }
    /// Its sigma (deg; NaN without it).
    #[getter]
    fn convergence_from_rows_sigma_deg(&self) -> f64 {
        self.inner.convergence_from_rows_sigma_deg
    }
    /// Whether the rows read the convergence the disparities' growth reads: only then is the
    /// growth applied.
    #[getter]
    fn convergence_confirmed(&self) -> bool {
        self.inner.convergence_confirmed
    }
    /// Frame at which the correction was last applied, or None.
    #[getter]
    fn applied_at(&self) -> Option<usize> {
        self.inner.applied_at
    }
    /// Frame at which a correction was first applied, or None.
    #[getter]
    fn first_applied_at(&self) -> Option<usize> {
        self.inner.first_applied_at
    }
    /// The first frame whose step took the first correction's scale, or None: the frames
    /// before it carry the calibration's error (with the sliding window, the frames after
    /// its fixed keyframe were rescaled with the correction; 1: every frame).
    #[getter]
    fn rescaled_from(&self) -> Option<usize> {
        self.inner.rescaled_from
    }
    /// Corrections applied so far.
    #[getter]
    fn corrections(&self) -> usize {
        self.inner.corrections
    }
    /// Pairs whose measurement was used.
    #[getter]
    fn frames_used(&self) -> usize {
        self.inner.frames_used
    }
    /// `ok` pairs that could not tell the offset from the scale (held).
    #[getter]
    fn frames_held(&self) -> usize {
        self.inner.frames_held
    }
    /// Whether the sigma is below `selfcal.converged_sigma_deg`.
    #[getter]
    fn converged(&self) -> bool {
        self.inner.converged
    }
    /// Whether enough pairs measured it to correct or confirm the calibration.
    #[getter]
    fn observed(&self) -> bool {
        self.inner.observed
    }
    /// Why no correction is applied whatever the estimate (the rows are off), or None.
    #[getter]
    fn blocked(&self) -> Option<&'static str> {
        self.inner.blocked
    }
    /// What a user must know (a correction applied, an offset not observable), or None.
    #[getter]
    fn warning(&self) -> Option<String> {
        self.inner.warning()
    }
    /// The rows' correction made before the run started (the right camera's pitch, yaw,
    /// roll and cy), or None.
    #[getter]
    fn rows(&self) -> Option<PyRowCorrection> {
        self.inner.rows.map(|inner| PyRowCorrection { inner })
    }
    /// One line: what was estimated and applied, and how sure.
    fn summary(&self) -> String {
        self.inner.summary()
    }
    fn __repr__(&self) -> String {
        let e = &self.inner;
        format!(
            "CalibrationEstimate(disparity_offset_px={:.4}, disparity_offset_sigma_px={:.4}, disparity_curvature_px={:.4}, convergence_deg={:.5}, cx_error_px={:.4}, applied_px={:.4}, applied_curvature_px={:.4}, frames_used={}, converged={})",
            e.disparity_offset_px, e.disparity_offset_sigma_px, e.disparity_curvature_px,
            e.convergence_deg, e.cx_error_px, e.applied_px, e.applied_curvature_px,
            e.frames_used, e.converged.py_repr()
        )
    }
}

/// Motion of the left camera from a reference stereo pair to a current one. C-contiguous 2-D
/// uint8 arrays are read in place, as in `StereoOdometry.process`.
#[pyfunction]
#[pyo3(signature = (ref_left, ref_right, cur_left, cur_right, rig, params=None))]
pub(super) fn estimate_pose(
    py: Python<'_>,
    ref_left: &Bound<'_, PyAny>,
    ref_right: &Bound<'_, PyAny>,
    cur_left: &Bound<'_, PyAny>,
    cur_right: &Bound<'_, PyAny>,
    rig: PyRef<'_, PyStereoRig>,
    params: Option<PyRef<'_, PyParams>>,
) -> PyResult<PyPoseEstimate> {
    let imgs = [
        image_arg(ref_left, "ref_left")?,
        image_arg(ref_right, "ref_right")?,
        image_arg(cur_left, "cur_left")?,
        image_arg(cur_right, "cur_right")?,
    ];
    let [a, b, c, d] = [
        imgs[0].view()?,
        imgs[1].view()?,
        imgs[2].view()?,
        imgs[3].view()?,
    ];
    let p = params_arg(py, params)?;
    let rig = rig.inner;
    let est = py.detach(|| crate::pipeline::estimate_pose(&a, &b, &c, &d, &rig, &p));
    Ok(PyPoseEstimate { inner: est.py()? })
}

/// QUEST: the quaternion (w, x, y, z) of R minimising Σ w_i |v_cur_i - R v_ref_i|².
#[pyfunction]
#[pyo3(signature = (v_cur, v_ref, weights=None))]
pub(super) fn quest(
    v_cur: &Bound<'_, PyAny>,
    v_ref: &Bound<'_, PyAny>,
    weights: Option<Vec<f64>>,
) -> PyResult<(f64, f64, f64, f64)> {
    let a = vectors_arg(v_cur, "v_cur")?;
    let b = vectors_arg(v_ref, "v_ref")?;
    let q = crate::geometry::quest::quest(&a, &b, weights.as_deref()).py()?;
    Ok((q[0], q[1], q[2], q[3]))
}

/// Visual odometry over a sequence of stereo pairs.
#[pyclass(name = "StereoOdometry", module = "stereovo_rs")]
pub(super) struct PyStereoOdometry {
    pub(super) inner: crate::pipeline::StereoOdometry,
}

#[pymethods]
impl PyStereoOdometry {
    #[new]
    #[pyo3(signature = (rig, params=None))]
    fn new(
        py: Python<'_>,
        rig: PyRef<'_, PyStereoRig>,
        params: Option<PyRef<'_, PyParams>>,
    ) -> PyResult<Self> {
        let p = params_arg(py, params)?;
        Ok(Self {
            inner: crate::pipeline::StereoOdometry::new(&rig.inner, &p).py()?,
        })
    }

    /// Processes the next pair; None for the first frame, else the motion from the previous one.
    /// A C-contiguous 2-D uint8 array is read in place while the call runs, with the GIL
    /// released: another thread must not write to it meanwhile. Other layouts are copied.
    fn process(
        &mut self,
        py: Python<'_>,
        left: &Bound<'_, PyAny>,
        right: &Bound<'_, PyAny>,
    ) -> PyResult<Option<PyPoseEstimate>> {
        let (l, r) = (image_arg(left, "left")?, image_arg(right, "right")?);
        let (lv, rv) = (l.view()?, r.view()?);
        let inner = &mut self.inner;
        let res = py.detach(|| inner.process(&lv, &rv));
        Ok(res.py()?.map(|inner| PyPoseEstimate { inner }))
    }

    /// (N, 4, 4) poses of left camera i in left camera 0. With the sliding window
    /// (`params.window.size > 0`) the poses of frames still in it are refined as later frames arrive: read
    /// them again, or take only the first `final_frames`.
    #[getter]
    fn trajectory<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray3<f64>> {
        np_poses(py, self.inner.trajectory())
    }

    /// 4x4 pose of left camera `index` (negative: from the end) in left camera 0, without
    /// copying the whole trajectory.
    #[pyo3(signature = (index = -1), text_signature = "(self, index=-1)")]
    fn pose<'py>(&self, py: Python<'py>, index: isize) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let t = self.inner.trajectory();
        let i = if index < 0 {
            t.len() as isize + index
        } else {
            index
        };
        let p = usize::try_from(i)
            .ok()
            .and_then(|i| t.get(i))
            .ok_or_else(|| {
                pyo3::exceptions::PyIndexError::new_err(format!(
                    "frame {index} of a trajectory of {} frames",
                    t.len()
                ))
            })?;
        Ok(np_mat(py, &p.0.to_homogeneous()))
    }

    /// How many of the first frames are final: their poses in `trajectory` no longer change.
    /// With the sliding window (`params.window.size > 0`) a frame's pose is
    /// refined while its keyframe is in the window; with `size = 0` every frame is final at
    /// once.
    #[getter]
    fn final_frames(&self) -> usize {
        self.inner.final_frames()
    }

    /// Status of each processed frame.
    #[getter]
    fn statuses(&self) -> Vec<&'static str> {
        self.inner.statuses().iter().map(|s| s.as_str()).collect()
    }

    /// The parameters in use: the given ones with every pixel range derived from the rig.
    #[getter]
    fn params(&self, py: Python<'_>) -> PyResult<PyParams> {
        PyParams::from_rust(py, self.inner.params())
    }

    /// How well the calibration fits the images (measured on the first pair; None before).
    #[getter]
    fn calibration_health(&self) -> Option<PyCalibrationHealth> {
        self.inner
            .calibration_health()
            .map(|h| PyCalibrationHealth { inner: h.clone() })
    }

    /// What the self-calibration knows of the disparity offset; None with
    /// `selfcal.enabled = False`.
    #[getter]
    fn calibration_estimate(&self) -> Option<PyCalibrationEstimate> {
        self.inner
            .calibration_estimate()
            .map(|e| PyCalibrationEstimate { inner: e })
    }

    /// The rig as given with the self-calibration's disparity offset moved into the right
    /// camera's cx: the rig to give a later run with `selfcal.enabled = False`.
    fn refined_rig(&self) -> PyStereoRig {
        PyStereoRig {
            inner: self.inner.refined_rig(),
        }
    }

    /// Warnings about the input so far: a calibration that does not fit the images (first
    /// pair), and what the self-calibration corrected or could not observe.
    #[getter]
    fn warnings(&self) -> Vec<String> {
        self.inner
            .calibration_health()
            .and_then(|h| h.warning.clone())
            .into_iter()
            .chain(self.inner.calibration_estimate().and_then(|e| e.warning()))
            .collect()
    }

    /// Records an input frame that could not be read: its pose is extrapolated at constant
    /// velocity and its status is "lost", so the trajectory keeps one pose per input frame.
    fn skip_frame(&mut self) {
        self.inner.skip_frame();
    }

    /// Writes the trajectory as KITTI (12 numbers a line) or TUM (t tx ty tz qx qy qz qw).
    #[pyo3(signature = (path, format="kitti", timestamps=None))]
    fn save_trajectory(
        &self,
        path: std::path::PathBuf,
        format: &str,
        timestamps: Option<Vec<f64>>,
    ) -> PyResult<()> {
        let f = format.parse().py()?;
        crate::io::trajectory::save_trajectory(
            &path,
            self.inner.trajectory(),
            f,
            timestamps.as_deref(),
        )
        .py()
    }

    /// Forgets the reference frame; the next frame re-initialises tracking.
    fn reset(&mut self) {
        self.inner.reset();
    }

    fn __len__(&self) -> usize {
        self.inner.trajectory().len()
    }

    fn __repr__(&self) -> String {
        format!("StereoOdometry(frames={})", self.inner.trajectory().len())
    }
}
