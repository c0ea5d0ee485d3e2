//! `Camera` and `StereoRig`: pinhole cameras with optional distortion, a rig from two
//! cameras and their relative pose, or from a calibration file.

use super::*;

/// A pinhole camera.
#[pyclass(name = "Camera", module = "stereovo_rs", frozen, skip_from_py_object)]
#[derive(Clone)]
pub(super) struct PyCamera {
    pub(super) inner: Camera,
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
pub(super) struct PyStereoRig {
    pub(super) inner: StereoRig,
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
        let inner = crate::io::calib::load_rig(&path, fmt, image_size).py()?;
        // A principal point far from the centre: images of another size than calibrated?
        if let Some(w) = crate::io::calib::principal_point_check(&inner).py()? {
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
            inner: crate::io::calib::load_ros_pair(&left, &right).py()?,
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
        crate::io::calib::rig_to_toml(&self.inner)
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
