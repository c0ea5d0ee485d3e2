//! Python bindings (feature `python`): thin wrappers that validate numpy input through
//! rust-numpy's read-only views, release the GIL while Rust computes (`py.detach`), and map
//! the crate's error enum onto real exception classes. Results are small frozen classes.

use numpy::ndarray::{Array2, Array3};
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArray3, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn,
    PyUntypedArrayMethods,
};
use pyo3::create_exception;
use pyo3::exceptions::{PyOSError, PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;

use nalgebra::{Matrix3, Matrix4, Vector3};

use crate::camera::{Camera, StereoRig};
use crate::error::Error;
use crate::image::{rgb_to_gray, GrayImage};
use crate::pipeline::PoseEstimate;
use crate::pose::{euler_xyz_deg, quaternion_wxyz, Pose};

create_exception!(
    stereovo_rs,
    StereoVOError,
    PyRuntimeError,
    "Base class of stereovo's own errors."
);
create_exception!(
    stereovo_rs,
    EstimationError,
    StereoVOError,
    "Motion could not be estimated."
);
create_exception!(
    stereovo_rs,
    ParseError,
    StereoVOError,
    "A calibration or trajectory file could not be parsed."
);
create_exception!(
    stereovo_rs,
    ImageDecodeError,
    StereoVOError,
    "An image file could not be decoded."
);

fn to_py(e: Error) -> PyErr {
    let msg = e.to_string();
    match e {
        Error::InvalidImage(_)
        | Error::InvalidCalibration(_)
        | Error::InvalidParameter { .. }
        | Error::InvalidInput(_) => PyValueError::new_err(msg),
        Error::Parse { .. } => ParseError::new_err(msg),
        Error::Io { .. } => PyOSError::new_err(msg),
        Error::ImageDecode { .. } => ImageDecodeError::new_err(msg),
        Error::Estimation(_) => EstimationError::new_err(msg),
    }
}

trait IntoPyResult<T> {
    fn py(self) -> PyResult<T>;
}
impl<T> IntoPyResult<T> for crate::Result<T> {
    fn py(self) -> PyResult<T> {
        self.map_err(to_py)
    }
}

/// Reads a 2-D uint8 (or HxWx3/4 uint8, converted to grey) numpy array into an owned image.
fn image_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<GrayImage> {
    let arr = obj.cast::<PyArrayDyn<u8>>().map_err(|_| {
        let ty = obj
            .getattr("dtype")
            .map(|d| format!("a numpy array of dtype {d}"))
            .unwrap_or_else(|_| {
                obj.get_type()
                    .name()
                    .map(|n| n.to_string())
                    .unwrap_or_default()
            });
        PyTypeError::new_err(format!("{name} must be a uint8 numpy array, got {ty}"))
    })?;
    let ro: PyReadonlyArrayDyn<u8> = arr.readonly();
    let shape = ro.shape().to_vec();
    let view = ro.as_array();
    let data: Vec<u8> = match ro.as_slice() {
        Ok(s) => s.to_vec(),
        Err(_) => view.iter().copied().collect(), // non-contiguous: copy in logical order
    };
    match shape.as_slice() {
        [h, w] if *h > 0 && *w > 0 => GrayImage::from_vec(data, *w, *h).py(),
        [h, w, c] if *h > 0 && *w > 0 && (*c == 3 || *c == 4) => {
            rgb_to_gray(&data, *w, *h, *c).py()
        }
        _ => Err(PyValueError::new_err(format!(
            "{name} must be HxW or HxWx3 uint8, got shape {shape:?}"
        ))),
    }
}

fn mat3_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Matrix3<f64>> {
    let v: Vec<Vec<f64>> = obj
        .extract()
        .map_err(|_| PyTypeError::new_err(format!("{name} must be a 3x3 array of numbers")))?;
    if v.len() != 3 || v.iter().any(|r| r.len() != 3) {
        return Err(PyValueError::new_err(format!("{name} must be 3x3")));
    }
    Ok(Matrix3::from_fn(|i, j| v[i][j]))
}

fn mat4_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Matrix4<f64>> {
    let v: Vec<Vec<f64>> = obj
        .extract()
        .map_err(|_| PyTypeError::new_err(format!("{name} must be a 4x4 array of numbers")))?;
    if v.len() != 4 || v.iter().any(|r| r.len() != 4) {
        return Err(PyValueError::new_err(format!("{name} must be 4x4")));
    }
    Ok(Matrix4::from_fn(|i, j| v[i][j]))
}

fn vectors_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<Vector3<f64>>> {
    let v: Vec<Vec<f64>> = obj
        .extract()
        .map_err(|_| PyTypeError::new_err(format!("{name} must be an (N, 3) array of numbers")))?;
    v.iter()
        .map(|r| {
            if r.len() == 3 {
                Ok(Vector3::new(r[0], r[1], r[2]))
            } else {
                Err(PyValueError::new_err(format!(
                    "{name} must have shape (N, 3)"
                )))
            }
        })
        .collect()
}

fn np_mat<'py>(py: Python<'py>, m: &Matrix4<f64>) -> Bound<'py, PyArray2<f64>> {
    Array2::from_shape_fn((4, 4), |(i, j)| m[(i, j)]).into_pyarray(py)
}

fn np_poses<'py>(py: Python<'py>, poses: &[Pose]) -> Bound<'py, PyArray3<f64>> {
    Array3::from_shape_fn((poses.len(), 4, 4), |(k, i, j)| poses[k].matrix()[(i, j)])
        .into_pyarray(py)
}

fn poses_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<Pose>> {
    let v: Vec<Vec<Vec<f64>>> = obj
        .extract()
        .map_err(|_| PyTypeError::new_err(format!("{name} must be an (N, 4, 4) array")))?;
    v.iter()
        .enumerate()
        .map(|(k, m)| {
            if m.len() != 4 || m.iter().any(|r| r.len() != 4) {
                return Err(PyValueError::new_err(format!("{name}[{k}] must be 4x4")));
            }
            let mm = Matrix4::from_fn(|i, j| m[i][j]);
            crate::pose::iso_from_matrix4(&mm, &format!("{name}[{k}]"))
                .map(Pose)
                .py()
        })
        .collect()
}

/// A pinhole camera.
#[pyclass(name = "Camera", module = "stereovo_rs", frozen, skip_from_py_object)]
#[derive(Clone)]
struct PyCamera {
    inner: Camera,
}

#[pymethods]
impl PyCamera {
    #[new]
    #[pyo3(signature = (K, width, height))]
    #[allow(non_snake_case)]
    fn new(K: &Bound<'_, PyAny>, width: usize, height: usize) -> PyResult<Self> {
        Ok(Self {
            inner: Camera::from_k(&mat3_arg(K, "K")?, width, height).py()?,
        })
    }

    /// From physical values in one unit: focal length and pixel size (fx = f / pixel_width).
    #[staticmethod]
    #[pyo3(signature = (focal_length, pixel_width, pixel_height, width, height, principal_point=None))]
    fn from_physical(
        focal_length: f64,
        pixel_width: f64,
        pixel_height: f64,
        width: usize,
        height: usize,
        principal_point: Option<(f64, f64)>,
    ) -> PyResult<Self> {
        Ok(Self {
            inner: Camera::from_physical(
                focal_length,
                pixel_width,
                pixel_height,
                width,
                height,
                principal_point,
            )
            .py()?,
        })
    }

    #[getter]
    fn fx(&self) -> f64 {
        self.inner.fx
    }
    #[getter]
    fn fy(&self) -> f64 {
        self.inner.fy
    }
    #[getter]
    fn cx(&self) -> f64 {
        self.inner.cx
    }
    #[getter]
    fn cy(&self) -> f64 {
        self.inner.cy
    }
    #[getter]
    fn width(&self) -> usize {
        self.inner.width
    }
    #[getter]
    fn height(&self) -> usize {
        self.inner.height
    }
    #[getter(K)]
    fn k<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let k = self.inner.k();
        Array2::from_shape_fn((3, 3), |(i, j)| k[(i, j)]).into_pyarray(py)
    }
    fn __repr__(&self) -> String {
        let c = &self.inner;
        format!(
            "Camera(fx={:.4}, fy={:.4}, cx={:.4}, cy={:.4}, width={}, height={})",
            c.fx, c.fy, c.cx, c.cy, c.width, c.height
        )
    }
}

/// Two cameras and the right camera's pose relative to the left.
#[pyclass(
    name = "StereoRig",
    module = "stereovo_rs",
    frozen,
    skip_from_py_object
)]
#[derive(Clone)]
struct PyStereoRig {
    inner: StereoRig,
}

#[pymethods]
impl PyStereoRig {
    #[new]
    #[pyo3(signature = (left, right, T_right_left))]
    #[allow(non_snake_case)]
    fn new(
        left: PyRef<'_, PyCamera>,
        right: PyRef<'_, PyCamera>,
        T_right_left: &Bound<'_, PyAny>,
    ) -> PyResult<Self> {
        let t = mat4_arg(T_right_left, "T_right_left")?;
        Ok(Self {
            inner: StereoRig::new(left.inner, right.inner, &t).py()?,
        })
    }

    /// An already rectified pair sharing K, the right camera `baseline` to the right.
    #[staticmethod]
    #[pyo3(signature = (K, baseline, width, height))]
    #[allow(non_snake_case)]
    fn rectified(
        K: &Bound<'_, PyAny>,
        baseline: f64,
        width: usize,
        height: usize,
    ) -> PyResult<Self> {
        Ok(Self {
            inner: StereoRig::rectified(&mat3_arg(K, "K")?, baseline, width, height).py()?,
        })
    }

    /// Loads KITTI calib.txt or a stereovo rig file (.toml/.yaml). KITTI files need image_size.
    #[staticmethod]
    #[pyo3(signature = (path, format=None, image_size=None))]
    fn from_file(
        py: Python<'_>,
        path: std::path::PathBuf,
        format: Option<&str>,
        image_size: Option<(usize, usize)>,
    ) -> PyResult<Self> {
        let fmt = format.map(str::parse).transpose().py()?;
        let inner = crate::calib::load_rig(&path, fmt, image_size).py()?;
        // A principal point far from the centre: images of another size than calibrated?
        if let Some(w) = crate::calib::principal_point_check(&inner).py()? {
            let msg = std::ffi::CString::new(w).unwrap_or_default();
            let category = py.get_type::<pyo3::exceptions::PyUserWarning>();
            PyErr::warn(py, category.as_any(), &msg, 1)?;
        }
        Ok(Self { inner })
    }

    /// From the two ROS camera_info YAML files of a calibrated pair.
    #[staticmethod]
    fn from_ros(left: std::path::PathBuf, right: std::path::PathBuf) -> PyResult<Self> {
        Ok(Self {
            inner: crate::calib::load_ros_pair(&left, &right).py()?,
        })
    }

    #[getter]
    fn left(&self) -> PyCamera {
        PyCamera {
            inner: self.inner.left,
        }
    }
    #[getter]
    fn right(&self) -> PyCamera {
        PyCamera {
            inner: self.inner.right,
        }
    }
    #[getter(T_right_left)]
    fn t_right_left<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        np_mat(py, &self.inner.t_right_left.to_homogeneous())
    }
    #[getter]
    fn baseline(&self) -> f64 {
        self.inner.baseline()
    }
    #[getter]
    fn is_rectified(&self) -> bool {
        self.inner.is_rectified()
    }
    /// The rig in stereovo's TOML rig-file format.
    fn to_toml(&self) -> String {
        crate::calib::rig_to_toml(&self.inner)
    }
    fn __repr__(&self) -> String {
        format!(
            "StereoRig(baseline={:.6}, rectified={}, left={})",
            self.inner.baseline(),
            self.inner.is_rectified(),
            PyCamera {
                inner: self.inner.left
            }
            .__repr__()
        )
    }
}

/// A field value as Python writes it (`None`, `True`, `256`).
trait PyRepr {
    fn py_repr(&self) -> String;
}
macro_rules! py_repr_debug {
    ($($t:ty),*) => { $(impl PyRepr for $t { fn py_repr(&self) -> String { format!("{self:?}") } })* };
}
py_repr_debug!(usize, u64, f32, f64);
impl PyRepr for bool {
    fn py_repr(&self) -> String {
        if *self { "True" } else { "False" }.into()
    }
}
impl<T: PyRepr> PyRepr for Option<T> {
    fn py_repr(&self) -> String {
        self.as_ref().map_or_else(|| "None".into(), PyRepr::py_repr)
    }
}

/// Generates a parameter-section class with a property per field (defaults from Rust).
macro_rules! section {
    ($py:ident, $rust:ty, $name:literal, { $($field:ident : $t:ty),* $(,)? }) => {
        #[pyclass(name = $name, module = "stereovo_rs", skip_from_py_object)]
        #[derive(Clone)]
        struct $py { inner: $rust }
        paste::paste! {
            #[pymethods]
            impl $py {
                #[new]
                fn new() -> Self { Self { inner: <$rust>::default() } }
                $(
                    #[getter]
                    fn $field(&self) -> $t { self.inner.$field }
                    #[setter]
                    fn [<set_ $field>](&mut self, v: $t) { self.inner.$field = v; }
                )*
                fn to_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, pyo3::types::PyDict>> {
                    let d = pyo3::types::PyDict::new(py);
                    $( d.set_item(stringify!($field), self.inner.$field)?; )*
                    Ok(d)
                }
                fn __repr__(&self) -> String {
                    let parts: Vec<String> = vec![$(format!("{}={}", stringify!($field), self.inner.$field.py_repr())),*];
                    format!("{}({})", $name, parts.join(", "))
                }
            }
        }
    };
}

section!(PyPreprocessParams, crate::preprocess::PreprocessParams, "PreprocessParams", { equalize_histogram: bool, denoise_sigma: f32 });
section!(PyHarrisParams, crate::harris::HarrisParams, "HarrisParams", {
    k: f32, sigma: f32, nms_radius: usize, quality: f32, bucket_size: Option<usize>, buckets: usize, max_per_bucket: usize, max_corners: usize, border: usize, subpixel: bool, half_resolution: bool
});
section!(PyStereoParams, crate::ncc::StereoParams, "StereoParams", {
    radius: usize, min_disparity: usize, max_disparity: Option<usize>, min_score: f32, uniqueness_margin: f32, lr_tolerance: f32, min_patch_std: f32, lr_search_radius: usize
});
section!(PyLkParams, crate::lk::LkParams, "LkParams", { radius: usize, max_iterations: usize, epsilon: f32, max_shift: f32 });
section!(PyTemporalParams, crate::temporal::TemporalParams, "TemporalParams", {
    radius: usize, search_radius: Option<usize>, search_radius_predicted: Option<usize>, min_score: f32, uniqueness_margin: f32, circular_tolerance: f32, scale_aware: bool, track: bool, track_max_shift: f32, new_per_bucket: usize
});
section!(PyMotionParams, crate::motion::MotionParams, "MotionParams", {
    ransac_iterations: usize, ransac_confidence: f64, inlier_threshold: f64, min_inliers: usize, seed: u64,
    uncertainty_weighting: bool, refine: bool, refine_iterations: usize, huber: f64, refine_structure: bool, estimate_disparity_offset: bool, adaptive_threshold: bool
});

section!(PyKeyframeParams, crate::params::KeyframeParams, "KeyframeParams", { min_flow_px: f64 });
section!(PySceneParams, crate::params::SceneParams, "SceneParams", { min_depth_baselines: f64, max_flow: f64, predicted_flow: f64 });
section!(PyCheckParams, crate::params::CheckParams, "CheckParams", {
    enabled: bool, min_inlier_fraction: f64, min_ratio_fraction: f64, prediction_gate: f64, min_step_change: f64, min_rotation_change_deg: f64, history: usize
});

/// All pipeline parameters, nested by stage. Defaults are Rust's `Params::default()`.
#[pyclass(name = "Params", module = "stereovo_rs")]
struct PyParams {
    #[pyo3(get, set)]
    preprocess: Py<PyPreprocessParams>,
    #[pyo3(get, set)]
    harris: Py<PyHarrisParams>,
    #[pyo3(get, set)]
    stereo: Py<PyStereoParams>,
    #[pyo3(get, set)]
    lk: Py<PyLkParams>,
    #[pyo3(get, set)]
    temporal: Py<PyTemporalParams>,
    #[pyo3(get, set)]
    motion: Py<PyMotionParams>,
    #[pyo3(get, set)]
    keyframe: Py<PyKeyframeParams>,
    #[pyo3(get, set)]
    scene: Py<PySceneParams>,
    #[pyo3(get, set)]
    check: Py<PyCheckParams>,
    /// Worker threads: 1 = single-threaded, 0 = all cores (results are identical).
    #[pyo3(get, set)]
    threads: usize,
}

impl PyParams {
    fn from_rust(py: Python<'_>, p: &crate::Params) -> PyResult<Self> {
        Ok(Self {
            preprocess: Py::new(
                py,
                PyPreprocessParams {
                    inner: p.preprocess,
                },
            )?,
            harris: Py::new(py, PyHarrisParams { inner: p.harris })?,
            stereo: Py::new(py, PyStereoParams { inner: p.stereo })?,
            lk: Py::new(py, PyLkParams { inner: p.lk })?,
            temporal: Py::new(py, PyTemporalParams { inner: p.temporal })?,
            motion: Py::new(py, PyMotionParams { inner: p.motion })?,
            keyframe: Py::new(py, PyKeyframeParams { inner: p.keyframe })?,
            scene: Py::new(py, PySceneParams { inner: p.scene })?,
            check: Py::new(py, PyCheckParams { inner: p.check })?,
            threads: p.threads,
        })
    }
    fn to_rust(&self, py: Python<'_>) -> crate::Params {
        crate::Params {
            preprocess: self.preprocess.borrow(py).inner,
            harris: self.harris.borrow(py).inner,
            stereo: self.stereo.borrow(py).inner,
            lk: self.lk.borrow(py).inner,
            temporal: self.temporal.borrow(py).inner,
            motion: self.motion.borrow(py).inner,
            keyframe: self.keyframe.borrow(py).inner,
            scene: self.scene.borrow(py).inner,
            check: self.check.borrow(py).inner,
            threads: self.threads,
        }
    }
}

#[pymethods]
impl PyParams {
    #[new]
    fn new(py: Python<'_>) -> PyResult<Self> {
        Self::from_rust(py, &crate::Params::default())
    }
    /// The paper's rig with its pixel ranges written out (what the defaults derive for it).
    #[staticmethod]
    fn paper_rig(py: Python<'_>) -> PyResult<Self> {
        Self::from_rust(py, &crate::Params::paper_rig())
    }
    /// The paper's pure QUEST (no uncertainty weighting, no reprojection refinement).
    #[staticmethod]
    fn paper_quest(py: Python<'_>) -> PyResult<Self> {
        Self::from_rust(py, &crate::Params::paper_quest())
    }
    /// Raises ValueError naming the first invalid field.
    fn validate(&self, py: Python<'_>) -> PyResult<()> {
        self.to_rust(py).validate().py()
    }
    fn __repr__(&self, py: Python<'_>) -> String {
        format!(
            "Params(\n  preprocess={},\n  harris={},\n  stereo={},\n  lk={},\n  temporal={},\n  motion={},\n  keyframe={},\n  scene={},\n  check={},\n  threads={})",
            self.preprocess.borrow(py).__repr__(),
            self.harris.borrow(py).__repr__(),
            self.stereo.borrow(py).__repr__(),
            self.lk.borrow(py).__repr__(),
            self.temporal.borrow(py).__repr__(),
            self.motion.borrow(py).__repr__(),
            self.keyframe.borrow(py).__repr__(),
            self.scene.borrow(py).__repr__(),
            self.check.borrow(py).__repr__(),
            self.threads
        )
    }
}

fn params_arg(py: Python<'_>, p: Option<PyRef<'_, PyParams>>) -> PyResult<crate::Params> {
    let p = p.map_or_else(crate::Params::default, |p| p.to_rust(py));
    p.validate().py()?;
    Ok(p)
}

/// Motion of the left camera between two stereo frames: P_cur = R @ P_ref + t.
#[pyclass(name = "PoseEstimate", module = "stereovo_rs", frozen)]
struct PyPoseEstimate {
    inner: PoseEstimate,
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
struct PySelfCheck {
    inner: crate::pipeline::SelfCheck,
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
    /// The check rejected the frame.
    #[getter]
    fn rejected(&self) -> bool {
        self.inner.rejected
    }
    /// Whether any check fired on the first measurement.
    #[getter]
    fn fired(&self) -> bool {
        self.inner.fired()
    }
    fn __repr__(&self) -> String {
        let c = &self.inner;
        format!(
            "SelfCheck(weak_inliers={}, weak_ratio={}, prediction={}, first_failed={}, retried={}, rejected={})",
            c.weak_inliers.py_repr(), c.weak_ratio.py_repr(), c.prediction.py_repr(),
            c.first_failed.py_repr(), c.retried.py_repr(), c.rejected.py_repr()
        )
    }
}

/// How well the calibration fits the images, measured on the first stereo pair.
#[pyclass(name = "CalibrationHealth", module = "stereovo_rs", frozen)]
struct PyCalibrationHealth {
    inner: crate::pipeline::CalibrationHealth,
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
    fn __repr__(&self) -> String {
        let h = &self.inner;
        format!(
            "CalibrationHealth(row_offset_px={:.3}, row_spread_px={:.3}, negative_fraction={:.3}, matches={}, sampled={}, warning={})",
            h.row_offset_px, h.row_spread_px, h.negative_fraction, h.matches, h.sampled,
            h.warning.as_ref().map_or("None".to_string(), |w| format!("{w:?}"))
        )
    }
}

/// Motion of the left camera from a reference stereo pair to a current one.
#[pyfunction]
#[pyo3(signature = (ref_left, ref_right, cur_left, cur_right, rig, params=None))]
fn estimate_pose(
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
    let p = params_arg(py, params)?;
    let rig = rig.inner;
    let est = py.detach(|| -> crate::Result<PoseEstimate> {
        crate::pipeline::estimate_pose(
            &imgs[0].view()?,
            &imgs[1].view()?,
            &imgs[2].view()?,
            &imgs[3].view()?,
            &rig,
            &p,
        )
    });
    Ok(PyPoseEstimate { inner: est.py()? })
}

/// QUEST: the quaternion (w, x, y, z) of R minimising Σ w_i |v_cur_i - R v_ref_i|².
#[pyfunction]
#[pyo3(signature = (v_cur, v_ref, weights=None))]
fn quest(
    v_cur: &Bound<'_, PyAny>,
    v_ref: &Bound<'_, PyAny>,
    weights: Option<Vec<f64>>,
) -> PyResult<(f64, f64, f64, f64)> {
    let a = vectors_arg(v_cur, "v_cur")?;
    let b = vectors_arg(v_ref, "v_ref")?;
    let q = crate::quest::quest(&a, &b, weights.as_deref()).py()?;
    Ok((q[0], q[1], q[2], q[3]))
}

/// Visual odometry over a sequence of stereo pairs.
#[pyclass(name = "StereoOdometry", module = "stereovo_rs")]
struct PyStereoOdometry {
    inner: crate::pipeline::StereoOdometry,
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
    fn process(
        &mut self,
        py: Python<'_>,
        left: &Bound<'_, PyAny>,
        right: &Bound<'_, PyAny>,
    ) -> PyResult<Option<PyPoseEstimate>> {
        let l = image_arg(left, "left")?;
        let r = image_arg(right, "right")?;
        let inner = &mut self.inner;
        let res = py.detach(|| -> crate::Result<Option<PoseEstimate>> {
            inner.process(&l.view()?, &r.view()?)
        });
        Ok(res.py()?.map(|inner| PyPoseEstimate { inner }))
    }

    /// (N, 4, 4) poses of left camera i in left camera 0.
    #[getter]
    fn trajectory<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray3<f64>> {
        np_poses(py, self.inner.trajectory())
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

    /// Warnings about the input so far (calibration that does not fit the images).
    #[getter]
    fn warnings(&self) -> Vec<String> {
        self.inner
            .calibration_health()
            .and_then(|h| h.warning.clone())
            .into_iter()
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
        crate::trajectory::save_trajectory(&path, self.inner.trajectory(), f, timestamps.as_deref())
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

/// Trajectory metrics (KITTI devkit, drift, RPE, ATE).
#[pyclass(name = "Evaluation", module = "stereovo_rs", frozen)]
struct PyEvaluation {
    inner: crate::eval::Evaluation,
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
fn evaluate(
    gt: &Bound<'_, PyAny>,
    est: &Bound<'_, PyAny>,
    start: usize,
    end: Option<usize>,
) -> PyResult<PyEvaluation> {
    let g = poses_arg(gt, "gt")?;
    let e = poses_arg(est, "est")?;
    let inner = match (start, end) {
        (0, None) => crate::eval::evaluate(&g, &e),
        (s, end) => {
            crate::eval::evaluate_range(&g, &e, s, end.unwrap_or(g.len().saturating_sub(1)))
        }
    };
    Ok(PyEvaluation { inner: inner.py()? })
}

/// Reads a PNG/PGM image file as a 2-D uint8 array (colour converted to grey).
#[pyfunction]
fn load_image<'py>(
    py: Python<'py>,
    path: std::path::PathBuf,
) -> PyResult<Bound<'py, PyArray2<u8>>> {
    let img = py.detach(|| crate::image::load_gray(&path)).py()?;
    gray_to_np(py, &img)
}

/// Reads a KITTI or TUM trajectory file as (N, 4, 4) poses.
#[pyfunction]
fn load_trajectory<'py>(
    py: Python<'py>,
    path: std::path::PathBuf,
) -> PyResult<Bound<'py, PyArray3<f64>>> {
    let (p, _) = crate::trajectory::load_trajectory(&path).py()?;
    Ok(np_poses(py, &p))
}

/// Runs the `stereovo` command line with argv (argv[0] is the program name); returns the exit code.
#[pyfunction]
fn _cli_main(py: Python<'_>, argv: Vec<String>) -> i32 {
    py.detach(|| crate::cli::main_with_args(argv))
}

/// A rendered synthetic sequence with ground truth.
#[pyclass(name = "SyntheticSequence", module = "stereovo_rs.synth", frozen)]
struct PySequence {
    inner: crate::synth::SyntheticSequence,
}

#[pymethods]
impl PySequence {
    #[getter]
    fn rig(&self) -> PyStereoRig {
        PyStereoRig {
            inner: self.inner.rig,
        }
    }
    /// Left images, a list of (H, W) uint8 arrays.
    #[getter]
    fn left<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyArray2<u8>>>> {
        self.inner.left.iter().map(|i| gray_to_np(py, i)).collect()
    }
    #[getter]
    fn right<'py>(&self, py: Python<'py>) -> PyResult<Vec<Bound<'py, PyArray2<u8>>>> {
        self.inner.right.iter().map(|i| gray_to_np(py, i)).collect()
    }
    /// (N, 4, 4) ground-truth poses of left camera i in left camera 0.
    #[getter]
    fn poses<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray3<f64>> {
        np_poses(py, &self.inner.poses)
    }
    fn __len__(&self) -> usize {
        self.inner.left.len()
    }
    fn __repr__(&self) -> String {
        format!(
            "SyntheticSequence(frames={}, size={}x{})",
            self.inner.left.len(),
            self.inner.rig.left.width,
            self.inner.rig.left.height
        )
    }
}

fn gray_to_np<'py>(py: Python<'py>, img: &GrayImage) -> PyResult<Bound<'py, PyArray2<u8>>> {
    let a = Array2::from_shape_vec((img.height(), img.width()), img.as_slice().to_vec())
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(a.into_pyarray(py))
}

/// The paper's toed-in rig (units cm).
#[pyfunction]
fn paper_rig() -> PyStereoRig {
    PyStereoRig {
        inner: crate::synth::paper_rig(),
    }
}

/// The paper's four motions: list of (name, 4x4 rover motion).
#[pyfunction]
fn paper_cases<'py>(py: Python<'py>) -> Vec<(&'static str, Bound<'py, PyArray2<f64>>)> {
    crate::synth::paper_cases()
        .into_iter()
        .map(|(n, m)| (n, np_mat(py, &m.to_homogeneous())))
        .collect()
}

/// Renders the paper's scene through the paper's rig with the rover at each of `rover_poses`
/// ((N, 4, 4), pose of the rover in the scene frame; identity is the reference).
#[pyfunction]
#[pyo3(signature = (rover_poses, supersample=2, noise_sigma=0.0, seed=1))]
fn render_paper_scene(
    py: Python<'_>,
    rover_poses: &Bound<'_, PyAny>,
    supersample: usize,
    noise_sigma: f64,
    seed: u64,
) -> PyResult<PySequence> {
    let poses: Vec<_> = poses_arg(rover_poses, "rover_poses")?
        .into_iter()
        .map(|p| p.0)
        .collect();
    if supersample == 0 || supersample > 8 {
        return Err(PyValueError::new_err("supersample must be in 1..=8"));
    }
    let rp = crate::synth::RenderParams {
        supersample,
        noise_sigma,
        noise_seed: seed,
    };
    let seq = py.detach(|| {
        let rig = crate::synth::paper_rig();
        let (t_rl, _) = crate::synth::paper_mounts();
        crate::synth::render_sequence(&crate::synth::paper_scene(), &rig, &t_rl, &poses, &rp)
    });
    Ok(PySequence { inner: seq })
}

/// The embedded demo sequence (`stereovo demo`).
#[pyfunction]
#[pyo3(signature = (frames=16))]
fn demo_sequence(py: Python<'_>, frames: usize) -> PyResult<PySequence> {
    if frames < 2 {
        return Err(PyValueError::new_err("frames must be >= 2"));
    }
    Ok(PySequence {
        inner: py.detach(|| crate::synth::demo_sequence(frames)),
    })
}

#[pymodule]
fn _stereovo_rs(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("StereoVOError", py.get_type::<StereoVOError>())?;
    m.add("EstimationError", py.get_type::<EstimationError>())?;
    m.add("ParseError", py.get_type::<ParseError>())?;
    m.add("ImageDecodeError", py.get_type::<ImageDecodeError>())?;
    m.add_class::<PyCamera>()?;
    m.add_class::<PyStereoRig>()?;
    m.add_class::<PyParams>()?;
    m.add_class::<PyPreprocessParams>()?;
    m.add_class::<PyHarrisParams>()?;
    m.add_class::<PyStereoParams>()?;
    m.add_class::<PyLkParams>()?;
    m.add_class::<PyTemporalParams>()?;
    m.add_class::<PyMotionParams>()?;
    m.add_class::<PyKeyframeParams>()?;
    m.add_class::<PySceneParams>()?;
    m.add_class::<PyCheckParams>()?;
    m.add_class::<PySelfCheck>()?;
    m.add_class::<PyCalibrationHealth>()?;
    m.add_class::<PyPoseEstimate>()?;
    m.add_class::<PyStereoOdometry>()?;
    m.add_class::<PyEvaluation>()?;
    m.add_function(wrap_pyfunction!(estimate_pose, m)?)?;
    m.add_function(wrap_pyfunction!(quest, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(load_trajectory, m)?)?;
    m.add_function(wrap_pyfunction!(load_image, m)?)?;
    m.add_function(wrap_pyfunction!(_cli_main, m)?)?;
    let synth = PyModule::new(py, "synth")?;
    synth.add_class::<PySequence>()?;
    synth.add_function(wrap_pyfunction!(paper_rig, &synth)?)?;
    synth.add_function(wrap_pyfunction!(paper_cases, &synth)?)?;
    synth.add_function(wrap_pyfunction!(render_paper_scene, &synth)?)?;
    synth.add_function(wrap_pyfunction!(demo_sequence, &synth)?)?;
    m.add_submodule(&synth)?;
    let st = PyModule::new(py, "_stages")?;
    st.add_function(wrap_pyfunction!(stages::harris, &st)?)?;
    st.add_function(wrap_pyfunction!(stages::stereo_match, &st)?)?;
    st.add_function(wrap_pyfunction!(stages::rectify_maps, &st)?)?;
    st.add_function(wrap_pyfunction!(stages::rectify, &st)?)?;
    m.add_submodule(&st)?;
    Ok(())
}

/// Stage kernels for side-by-side benchmarks (`benches/compare_opencv.py`); not a stable API.
/// Each runs its kernel `repeats` times with reused buffers, as the pipeline does.
mod stages {
    use super::*;

    /// A rectified (left, right) pair as two uint8 arrays.
    type ImagePair<'py> = (Bound<'py, PyArray2<u8>>, Bound<'py, PyArray2<u8>>);

    /// Harris response + NMS + bucketing with one reused detector: (N, 3) array of
    /// (x, y, response) of the last run; sub-pixel refinement off.
    #[pyfunction]
    #[pyo3(signature = (img, max_corners=1500, bucket_size=50, repeats=1))]
    pub fn harris<'py>(
        py: Python<'py>,
        img: &Bound<'py, PyAny>,
        max_corners: usize,
        bucket_size: usize,
        repeats: usize,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let im = image_arg(img, "img")?;
        let p = crate::harris::HarrisParams {
            max_corners,
            bucket_size: Some(bucket_size),
            subpixel: false,
            ..Default::default()
        };
        let corners = py
            .detach(|| -> crate::Result<Vec<crate::harris::Corner>> {
                let mut det = crate::harris::HarrisDetector::new(p)?;
                let v = im.view()?;
                let mut out = Vec::new();
                for _ in 0..repeats.max(1) {
                    det.detect_into(&v, &mut out);
                }
                Ok(out)
            })
            .py()?;
        let a = Array2::from_shape_fn((corners.len(), 3), |(i, j)| match j {
            0 => corners[i].ix as f64,
            1 => corners[i].iy as f64,
            _ => corners[i].response as f64,
        });
        Ok(a.into_pyarray(py))
    }

    /// Row-search NCC stereo matching of integer points (N, 2): disparities (NaN = no match).
    /// The matcher's set-up (integral images of the pair) is part of every repetition.
    #[pyfunction]
    #[pyo3(signature = (left, right, points, max_disparity=256, radius=5, lr_check=true, repeats=1))]
    #[allow(clippy::too_many_arguments)]
    pub fn stereo_match<'py>(
        py: Python<'py>,
        left: &Bound<'py, PyAny>,
        right: &Bound<'py, PyAny>,
        points: Vec<(usize, usize)>,
        max_disparity: usize,
        radius: usize,
        lr_check: bool,
        repeats: usize,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let (l, r) = (image_arg(left, "left")?, image_arg(right, "right")?);
        let mut p = crate::ncc::StereoParams {
            max_disparity: Some(max_disparity),
            radius,
            ..Default::default()
        };
        if !lr_check {
            p.lr_tolerance = -1.0;
        }
        let out = py
            .detach(|| -> crate::Result<Vec<f64>> {
                let mut m = crate::ncc::StereoMatcher::new(p)?;
                let (lv, rv) = (l.view()?, r.view()?);
                let mut out = Vec::new();
                for _ in 0..repeats.max(1) {
                    m.set_images(&lv, &rv);
                    out = points
                        .iter()
                        .map(|&(x, y)| m.match_point(x, y).map_or(f64::NAN, |d| d.disparity as f64))
                        .collect();
                }
                Ok(out)
            })
            .py()?;
        Ok(out.into_pyarray(py))
    }

    /// A rig's rectification: [map_x_left, map_y_left, map_x_right, map_y_right] float32 maps
    /// (source coordinates per rectified pixel, -1 outside), or None for a rectified rig.
    #[pyfunction]
    pub fn rectify_maps<'py>(
        py: Python<'py>,
        rig: PyRef<'py, PyStereoRig>,
    ) -> PyResult<Option<Vec<Bound<'py, PyArray2<f32>>>>> {
        let r = crate::rectify::Rectifier::new(&rig.inner).py()?;
        let Some((ml, mr)) = r.maps() else {
            return Ok(None);
        };
        let mut out = Vec::new();
        for m in [ml, mr] {
            let (x, y) = m.to_float_maps();
            for v in [x, y] {
                let a = Array2::from_shape_vec((m.height(), m.width()), v)
                    .map_err(|e| PyValueError::new_err(e.to_string()))?;
                out.push(a.into_pyarray(py));
            }
        }
        Ok(Some(out))
    }

    /// Builds the rig's maps once, then rectifies the raw pair `repeats` times; returns the
    /// last pair.
    #[pyfunction]
    #[pyo3(signature = (rig, left, right, repeats=1))]
    pub fn rectify<'py>(
        py: Python<'py>,
        rig: PyRef<'py, PyStereoRig>,
        left: &Bound<'py, PyAny>,
        right: &Bound<'py, PyAny>,
        repeats: usize,
    ) -> PyResult<ImagePair<'py>> {
        let (l, r) = (image_arg(left, "left")?, image_arg(right, "right")?);
        let rect = crate::rectify::Rectifier::new(&rig.inner).py()?;
        let (a, b) = py
            .detach(|| -> crate::Result<(GrayImage, GrayImage)> {
                let (mut a, mut b) = (GrayImage::default(), GrayImage::default());
                for _ in 0..repeats.max(1) {
                    rect.rectify_into(&l.view()?, &r.view()?, &mut a, &mut b)?;
                }
                Ok((a, b))
            })
            .py()?;
        Ok((gray_to_np(py, &a)?, gray_to_np(py, &b)?))
    }
}
