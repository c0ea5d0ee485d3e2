//! `Params` and one class per section. Every field's default comes from Rust's
//! `Params::default()`; the field lists below are checked against the Rust structs at compile
//! time (a destructuring without `..`), so a Rust field cannot be missing here.

use super::*;

/// A field value as Python writes it (`None`, `True`, `256`).
pub(super) trait PyRepr {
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
        pub(super) struct $py { pub(super) inner: $rust }
        impl $py {
            /// Never called: compiles only while the list above names every field of the Rust
            /// struct (no `..`), so a field added in Rust must be added here too.
            #[allow(dead_code)]
            fn every_field_is_listed(p: &$rust) {
                type S = $rust;
                let S { $($field: _),* } = p;
            }
        }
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

section!(PyPreprocessParams, crate::features::preprocess::PreprocessParams, "PreprocessParams", { equalize_histogram: bool, denoise_sigma: f32 });
section!(PyHarrisParams, crate::features::harris::HarrisParams, "HarrisParams", {
    k: f32, sigma: f32, truncate: f32, nms_radius: usize, quality: f32, bucket_size: Option<usize>, buckets: usize, max_per_bucket: usize, max_corners: usize, border: usize, subpixel: bool, half_resolution: bool
});
section!(PyStereoParams, crate::features::ncc::StereoParams, "StereoParams", {
    radius: usize, min_disparity: usize, max_disparity: Option<usize>, min_score: f32, uniqueness_margin: f32, lr_tolerance: f32, min_patch_std: f32, lr_search_radius: usize, local_ranges: bool
});
section!(PyLkParams, crate::features::lk::LkParams, "LkParams", { radius: usize, max_iterations: usize, epsilon: f32, max_shift: f32 });
section!(PyTemporalParams, crate::features::temporal::TemporalParams, "TemporalParams", {
    radius: usize, search_radius: Option<usize>, search_radius_predicted: Option<usize>, min_score: f32, uniqueness_margin: f32, circular_tolerance: f32, scale_aware: bool, track: bool, track_max_shift: f32, new_per_bucket: usize
});
section!(PyMotionParams, crate::motion::MotionParams, "MotionParams", {
    ransac_iterations: usize, ransac_confidence: f64, inlier_threshold: f64, min_inliers: usize, seed: u64,
    uncertainty_weighting: bool, refine: bool, refine_iterations: usize, huber: f64, refine_structure: bool, estimate_disparity_offset: bool, adaptive_threshold: bool,
    principal_point_sigma: f64, baseline_sigma: f64, rotation_sigma: f64, rotation_drift_sigma: f64
});

section!(PyKeyframeParams, crate::params::KeyframeParams, "KeyframeParams", { min_flow_px: f64 });
section!(PyWindowParams, crate::params::WindowParams, "WindowParams", {
    size: usize, parallax: f64, min_tracked_fraction: f64, max_frames: usize, landmarks: usize, iterations: usize, huber: f64, odometry_edges: bool, edge_weight: f64, gate_px: f64, gate_spread: f64, affine: bool
});
section!(PySceneParams, crate::params::SceneParams, "SceneParams", { min_depth_baselines: f64, max_flow: f64, predicted_flow: f64 });
section!(PyCheckParams, crate::params::CheckParams, "CheckParams", {
    enabled: bool, min_inlier_fraction: f64, min_ratio_fraction: f64, prediction_gate: f64, min_step_change: f64, min_rotation_change_deg: f64, history: usize
});
section!(PySelfCalParams, crate::params::SelfCalParams, "SelfCalParams", {
    enabled: bool, prior_sigma_deg: f64, max_pair_sigma_deg: f64, min_pairs: usize, apply_sigmas: f64, min_correction_deg: f64, converged_sigma_deg: f64, min_row_correction_px: f64
});

section!(PyScaleSpaceParams, crate::features::scale_space::ScaleSpaceParams, "ScaleSpaceParams", {
    enabled: bool, levels: usize, max_level_step: usize
});

/// All pipeline parameters, nested by stage. Defaults are Rust's `Params::default()`.
#[pyclass(name = "Params", module = "stereovo_rs")]
pub(super) struct PyParams {
    #[pyo3(get, set)]
    pub(super) preprocess: Py<PyPreprocessParams>,
    #[pyo3(get, set)]
    pub(super) harris: Py<PyHarrisParams>,
    #[pyo3(get, set)]
    pub(super) stereo: Py<PyStereoParams>,
    #[pyo3(get, set)]
    pub(super) lk: Py<PyLkParams>,
    #[pyo3(get, set)]
    pub(super) temporal: Py<PyTemporalParams>,
    #[pyo3(get, set)]
    pub(super) motion: Py<PyMotionParams>,
    #[pyo3(get, set)]
    pub(super) keyframe: Py<PyKeyframeParams>,
    #[pyo3(get, set)]
    pub(super) window: Py<PyWindowParams>,
    #[pyo3(get, set)]
    pub(super) scene: Py<PySceneParams>,
    #[pyo3(get, set)]
    pub(super) check: Py<PyCheckParams>,
    #[pyo3(get, set)]
    pub(super) selfcal: Py<PySelfCalParams>,
    #[pyo3(get, set)]
    pub(super) scale_space: Py<PyScaleSpaceParams>,
    /// Worker threads: 1 = single-threaded, 0 = all cores (results are identical).
    #[pyo3(get, set)]
    pub(super) threads: usize,
}

impl PyParams {
    pub(super) fn from_rust(py: Python<'_>, p: &crate::Params) -> PyResult<Self> {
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
            window: Py::new(py, PyWindowParams { inner: p.window })?,
            scene: Py::new(py, PySceneParams { inner: p.scene })?,
            check: Py::new(py, PyCheckParams { inner: p.check })?,
            selfcal: Py::new(py, PySelfCalParams { inner: p.selfcal })?,
            scale_space: Py::new(
                py,
                PyScaleSpaceParams {
                    inner: p.scale_space,
                },
            )?,
            threads: p.threads,
        })
    }
    pub(super) fn to_rust(&self, py: Python<'_>) -> crate::Params {
        crate::Params {
            preprocess: self.preprocess.borrow(py).inner,
            harris: self.harris.borrow(py).inner,
            stereo: self.stereo.borrow(py).inner,
            lk: self.lk.borrow(py).inner,
            temporal: self.temporal.borrow(py).inner,
            motion: self.motion.borrow(py).inner,
            keyframe: self.keyframe.borrow(py).inner,
            window: self.window.borrow(py).inner,
            scene: self.scene.borrow(py).inner,
            check: self.check.borrow(py).inner,
            selfcal: self.selfcal.borrow(py).inner,
            scale_space: self.scale_space.borrow(py).inner,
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
    /// The parameters as TOML, each field under its description (what `stereovo params`
    /// prints); pixel ranges left unset are written commented out.
    fn to_toml(&self, py: Python<'_>) -> String {
        self.to_rust(py).to_toml()
    }
    /// Parameters from TOML text: missing fields keep their defaults; an unknown key or a wrong
    /// type raises ParseError naming the line and the field.
    #[staticmethod]
    fn from_toml(py: Python<'_>, text: &str) -> PyResult<Self> {
        let p = crate::Params::from_toml(text).py()?;
        Self::from_rust(py, &p)
    }
    /// Parameters from a TOML file (for example `configs/paper_rig.toml`).
    #[staticmethod]
    fn from_file(py: Python<'_>, path: std::path::PathBuf) -> PyResult<Self> {
        let p = crate::Params::from_file(&path).py()?;
        Self::from_rust(py, &p)
    }
    /// Every field's dotted name (`threads`, `stereo.max_disparity`, ...).
    #[staticmethod]
    fn field_names() -> Vec<String> {
        crate::Params::field_names()
    }
    fn __eq__(&self, py: Python<'_>, other: PyRef<'_, PyParams>) -> bool {
        self.to_rust(py) == other.to_rust(py)
    }
    /// Raises ValueError naming the first invalid field.
    fn validate(&self, py: Python<'_>) -> PyResult<()> {
        self.to_rust(py).validate().py()
    }
    fn __repr__(&self, py: Python<'_>) -> String {
        format!(
            "Params(\n  preprocess={},\n  harris={},\n  stereo={},\n  lk={},\n  temporal={},\n  motion={},\n  keyframe={},\n  window={},\n  scene={},\n  check={},\n  selfcal={},\n  scale_space={},\n  threads={})",
            self.preprocess.borrow(py).__repr__(),
            self.harris.borrow(py).__repr__(),
            self.stereo.borrow(py).__repr__(),
            self.lk.borrow(py).__repr__(),
            self.temporal.borrow(py).__repr__(),
            self.motion.borrow(py).__repr__(),
            self.keyframe.borrow(py).__repr__(),
            self.window.borrow(py).__repr__(),
            self.scene.borrow(py).__repr__(),
            self.check.borrow(py).__repr__(),
            self.selfcal.borrow(py).__repr__(),
            self.scale_space.borrow(py).__repr__(),
            self.threads
        )
    }
}

pub(super) fn params_arg(
    py: Python<'_>,
    p: Option<PyRef<'_, PyParams>>,
) -> PyResult<crate::Params> {
    let p = p.map_or_else(crate::Params::default, |p| p.to_rust(py));
    p.validate().py()?;
    Ok(p)
}
