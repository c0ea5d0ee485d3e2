//! Python bindings (feature `python`): thin wrappers that validate numpy input through
//! rust-numpy's read-only views, release the GIL while Rust computes (`py.detach`), and map
//! the crate's error enum onto real exception classes. Results are small frozen classes.
//!
//! One module per area: `errors`, `convert` (numpy), `rig`, `params`, `odometry`, `eval`,
//! `recording`, `synth` and the benchmark `stages`.

use numpy::ndarray::{Array2, Array3};
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArray3, PyArrayDyn, PyArrayMethods, PyReadonlyArray2,
    PyReadonlyArrayDyn, PyUntypedArrayMethods,
};
use pyo3::create_exception;
use pyo3::exceptions::{PyOSError, PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;

use nalgebra::{Matrix3, Matrix4, Vector3};

use crate::base::error::Error;
use crate::base::image::{rgb_to_gray, GrayImage, ImageView};
use crate::geometry::camera::{Camera, StereoRig};
use crate::geometry::pose::{euler_xyz_deg, quaternion_wxyz, Pose};
use crate::pipeline::PoseEstimate;

mod convert;
mod errors;
mod eval;
mod odometry;
mod params;
mod recording;
mod rig;
mod ros;
mod stages;
mod synth;

use convert::*;
use errors::*;
use eval::*;
use odometry::*;
use params::*;
use recording::*;
use rig::*;
use synth::*;

/// Runs `work` off the GIL, handing it a `stop` to ask between steps: `stop` says true once
/// the interpreter has a pending signal (Ctrl-C), and that signal's exception is then raised.
fn interruptible<T: Send>(
    py: Python<'_>,
    work: impl FnOnce(&dyn Fn() -> bool) -> T + Send,
) -> PyResult<T> {
    let raised: std::sync::Mutex<Option<PyErr>> = std::sync::Mutex::new(None);
    let out = py.detach(|| {
        let stop = || {
            let mut r = raised.lock().unwrap_or_else(|p| p.into_inner());
            if r.is_none() {
                *r = Python::attach(|py| py.check_signals().err());
            }
            r.is_some()
        };
        work(&stop)
    });
    match raised.into_inner().unwrap_or_else(|p| p.into_inner()) {
        Some(e) => Err(e),
        None => Ok(out),
    }
}

/// Runs the `stereovo` command line with argv (argv[0] is the program name); returns the exit code.
#[pyfunction]
fn _cli_main(py: Python<'_>, argv: Vec<String>) -> i32 {
    // Ctrl-C reaches the interpreter, which is asked between frames (a pending
    // KeyboardInterrupt stops the run as SIGINT stops the Rust binary).
    py.detach(|| {
        crate::cli::main_with_interrupt(argv, &|| Python::attach(|py| py.check_signals().is_err()))
    })
}

#[pymodule]
fn _stereovo_rs(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("StereoVOError", py.get_type::<StereoVOError>())?;
    m.add("EstimationError", py.get_type::<EstimationError>())?;
    m.add("ParseError", py.get_type::<ParseError>())?;
    m.add("ImageDecodeError", py.get_type::<ImageDecodeError>())?;
    m.add("BagError", py.get_type::<BagError>())?;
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
    m.add_class::<PyWindowParams>()?;
    m.add_class::<PySceneParams>()?;
    m.add_class::<PyCheckParams>()?;
    m.add_class::<PySelfCalParams>()?;
    m.add_class::<PyScaleSpaceParams>()?;
    m.add_class::<PySelfCheck>()?;
    m.add_class::<PyCalibrationHealth>()?;
    m.add_class::<PyCalibrationEstimate>()?;
    m.add_class::<PyRowFit>()?;
    m.add_class::<PyRowCorrection>()?;
    m.add_class::<PyPoseEstimate>()?;
    m.add_class::<PyStereoOdometry>()?;
    m.add_class::<PyEvaluation>()?;
    m.add_class::<PyRecording>()?;
    m.add_class::<PyRecordingIter>()?;
    // The one version: Cargo.toml's (pyproject.toml takes it from there too).
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(estimate_pose, m)?)?;
    m.add_function(wrap_pyfunction!(quest, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(load_trajectory, m)?)?;
    m.add_function(wrap_pyfunction!(load_ground_truth, m)?)?;
    m.add_function(wrap_pyfunction!(save_trajectory, m)?)?;
    m.add_function(wrap_pyfunction!(load_image, m)?)?;
    m.add_function(wrap_pyfunction!(open_recording, m)?)?;
    m.add_function(wrap_pyfunction!(_cli_main, m)?)?;
    let synth = PyModule::new(py, "synth")?;
    synth.add_class::<PySequence>()?;
    synth.add_function(wrap_pyfunction!(paper_rig, &synth)?)?;
    synth.add_function(wrap_pyfunction!(paper_cases, &synth)?)?;
    synth.add_function(wrap_pyfunction!(render_paper_scene, &synth)?)?;
    synth.add_function(wrap_pyfunction!(demo_sequence, &synth)?)?;
    synth.add_function(wrap_pyfunction!(paper_rover, &synth)?)?;
    synth.add_function(wrap_pyfunction!(car, &synth)?)?;
    m.add_submodule(&synth)?;
    let st = PyModule::new(py, "_stages")?;
    st.add_function(wrap_pyfunction!(stages::harris, &st)?)?;
    st.add_function(wrap_pyfunction!(stages::stereo_match, &st)?)?;
    st.add_function(wrap_pyfunction!(stages::rectify_maps, &st)?)?;
    st.add_function(wrap_pyfunction!(stages::rectify, &st)?)?;
    m.add_submodule(&st)?;
    let ros = PyModule::new(py, "_ros")?;
    ros.add_class::<ros::PyStampPairer>()?;
    ros.add_class::<ros::PyOdomFrame>()?;
    ros.add_function(wrap_pyfunction!(ros::decode_image, &ros)?)?;
    ros.add_function(wrap_pyfunction!(ros::header_stamp, &ros)?)?;
    ros.add_function(wrap_pyfunction!(ros::camera_info_size, &ros)?)?;
    ros.add_function(wrap_pyfunction!(ros::rig_from_camera_info, &ros)?)?;
    m.add_submodule(&ros)?;
    Ok(())
}
